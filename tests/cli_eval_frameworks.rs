//! `tog dataset mini` and `tog eval --framework PRESET` through the binary:
//! the three frameworks of the paper over the synthetic mini dataset with
//! the tiny test checkpoints of their networks.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde_json::Value;

use common::frameworks::{eval, framework_flags, fx, lines, mini};
use common::{fails_with, ok, p, read_json_file, snapshot, tog};

fn read(path: PathBuf) -> Vec<u8> {
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn mini_dataset_is_byte_identical_across_runs_and_rejects_tiny_images() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    mini(a.path());
    mini(b.path());
    let sa = snapshot(a.path());
    assert_eq!(sa, snapshot(b.path()));
    for f in [
        "intrinsics.json",
        "reference/annotations.json",
        "test_category/annotations.json",
        "test_category/rgb/000001.png",
        "test_category/depth/000004.png",
    ] {
        assert!(sa.contains_key(Path::new(f)), "no {f}");
    }
    // The reference split is a knowledge base without problems.
    let kb = a.path().join("reference/annotations.json");
    ok(&tog(&["kb", "check", "--td-tog", p(&kb)]));
    fails_with(
        &tog(&["dataset", "mini", p(a.path()), "--width", "20"]),
        &["at least 64x48", "20x480"],
    );
}

/// Runs `framework` twice and checks what every run must hold; returns the
/// records and the report.
fn check_framework(framework: &str, stages: [&str; 4]) -> (Vec<Value>, Value) {
    let data = tempfile::tempdir().unwrap();
    mini(data.path());
    let (run1, run2) = (data.path().join("run1"), data.path().join("run2"));
    ok(&eval(data.path(), &run1, framework, &[]));
    ok(&eval(data.path(), &run2, framework, &[]));
    // Two runs: byte-identical predictions and reports (timings live apart).
    for f in ["predictions.jsonl", "report.json", "report.md"] {
        assert_eq!(
            read(run1.join(f)),
            read(run2.join(f)),
            "{framework}: {f} differs"
        );
    }
    let records = lines(&run1.join("predictions.jsonl"));
    let report = read_json_file(&run1.join("report.json"));
    let trials = report["trials"].as_u64().unwrap() as usize;
    assert!(trials > 0);
    assert_eq!(records.len(), trials, "{framework}: a record per trial");
    assert_eq!(
        report["trials_predicted"].as_u64().unwrap() as usize,
        trials
    );
    let keys: BTreeSet<(i64, i64, String)> = records
        .iter()
        .map(|r| {
            (
                r["image_id"].as_i64().unwrap(),
                r["annotation_id"].as_i64().unwrap(),
                r["task"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(keys.len(), trials, "{framework}: one record per trial");
    for r in &records {
        assert_eq!(r["pipeline"], framework);
        let s = &r["stages"];
        let ran = ["segmenter", "recognizer", "affordance", "proposer"].map(|k| s[k].clone());
        assert_eq!(ran, stages.map(Value::from), "{framework}: {r}");
    }
    let about = read_json_file(&run1.join("framework.json"));
    assert_eq!(about["framework"], framework);
    for (k, want) in ["segmenter", "recognizer", "affordance", "proposer"]
        .iter()
        .zip(stages)
    {
        assert_eq!(about["stages"][k], want, "{framework}: {about}");
    }
    if stages[2] == "affcorrs" {
        // The tiny DINO was read, every tensor of it, and no note says
        // that a baseline stood in for AffCorrs.
        let dino = fx("affcorrs/whole/dino.safetensors");
        let w = about["weights"]
            .as_array()
            .unwrap()
            .iter()
            .find(|w| w["id"] == dino.as_str())
            .unwrap_or_else(|| panic!("{framework}: no DINO in {about}"));
        assert!(w["tensors_used"].as_u64().unwrap() > 0, "{w}");
        assert_eq!(w["tensors_unused"], serde_json::json!([]), "{w}");
        let notes = about["stage_notes"].to_string();
        assert!(!notes.contains("aligned-transfer"), "{notes}");
    }
    // Per-stage timings per trial; the scene's work is done once, so its
    // cost is the same number in every trial of a scene.
    let timings = lines(&run1.join("timings.jsonl"));
    assert_eq!(timings.len(), trials);
    let mut segment_s: BTreeMap<i64, BTreeSet<String>> = BTreeMap::new();
    for t in &timings {
        let tt = &t["timings"];
        for k in [
            "segment_s",
            "ssf_crops_s",
            "recognizer_prepare_s",
            "recognize_s",
            "affordance_s",
            "grasps_s",
            "query_s",
        ] {
            assert!(tt[k].as_f64().unwrap() >= 0.0, "{k}: {t}");
        }
        segment_s
            .entry(t["image_id"].as_i64().unwrap())
            .or_default()
            .insert(tt["segment_s"].to_string());
    }
    assert_eq!(segment_s.len(), 4);
    assert!(segment_s.values().all(|v| v.len() == 1), "{segment_s:?}");
    // `tog score` on the predictions gives the report `tog eval` wrote.
    let scored = data.path().join("scored.json");
    ok(&tog(&[
        "score",
        "--annotations",
        p(&data.path().join("test_category/annotations.json")),
        "--predictions",
        p(&run1.join("predictions.jsonl")),
        "--json-out",
        p(&scored),
    ]));
    assert_eq!(read_json_file(&scored), report);
    (records, report)
}

#[test]
fn binary_tog_runs_end_to_end_and_resumes_to_the_same_report() {
    let (records, _) = check_framework(
        "binary-tog",
        ["sam-amg", "clip-zero-shot", "affcorrs", "antipodal"],
    );
    assert!(records.iter().all(|r| r.get("not_applicable").is_none()));

    // Interrupted after 4 trials and resumed: the same predictions and report.
    let data = tempfile::tempdir().unwrap();
    mini(data.path());
    let (full, part) = (data.path().join("full"), data.path().join("part"));
    ok(&eval(data.path(), &full, "binary-tog", &[]));
    ok(&eval(data.path(), &part, "binary-tog", &["--limit", "4"]));
    assert_eq!(lines(&part.join("predictions.jsonl")).len(), 4);
    // A kill in the middle of an append leaves half a line in either file.
    for f in ["predictions.jsonl", "timings.jsonl"] {
        use std::io::Write;
        let mut h = std::fs::OpenOptions::new()
            .append(true)
            .open(part.join(f))
            .unwrap();
        h.write_all(br#"{"image_id":2,"annotation_id":3,"ta"#)
            .unwrap();
    }
    let resumed = eval(data.path(), &part, "binary-tog", &[]);
    ok(&resumed);
    assert!(common::stderr(&resumed).contains("truncated last line"));
    for f in ["predictions.jsonl", "report.json"] {
        assert_eq!(read(full.join(f)), read(part.join(f)), "{f} after resuming");
    }
    assert_eq!(
        lines(&part.join("timings.jsonl")).len(),
        records.len(),
        "a timing line per trial across the two runs"
    );
}

#[test]
fn os_tog_runs_end_to_end() {
    check_framework("os-tog", ["sam-amg", "nnet", "affcorrs", "antipodal"]);
}

#[test]
fn standard_tog_runs_end_to_end_and_reports_unknown_categories_apart() {
    let (records, report) = check_framework(
        "standard-tog",
        ["sam-amg", "resnet-classifier", "maskrcnn", "s2anet"],
    );
    let known = ["hammer", "spoon", "spatula", "screwdriver", "peeler"];
    let mut na = 0;
    for r in &records {
        let object = r["object"].as_str().unwrap();
        let category = object.rsplit_once('_').unwrap().0;
        let unknown = !known.contains(&category);
        assert_eq!(
            r.get("not_applicable") == Some(&Value::Bool(true)),
            unknown,
            "{object}: {r}"
        );
        if unknown {
            na += 1;
            assert_eq!(r["grasp"], Value::Null);
            assert_eq!(r["diagnostics"][0]["code"], "recognizer_not_applicable");
        }
    }
    assert!(
        na > 0,
        "the mini dataset has categories the classifier lacks"
    );
    assert!(na < records.len());
    assert_eq!(
        report["trials_not_applicable"].as_u64().unwrap() as usize,
        na
    );
    // Not-applicable trials are left out of the metrics, not failed.
    assert_eq!(
        report["trial_metrics"]["all"]["trials"].as_u64().unwrap() as usize,
        records.len() - na
    );
}

#[test]
fn eval_needs_a_pipeline_or_a_framework_and_refuses_one_images_segments() {
    let data = tempfile::tempdir().unwrap();
    mini(data.path());
    let split = data.path().join("test_category");
    let out = tog(&["eval", "--split", p(&split), "--out", p(data.path())]);
    assert_eq!(out.status.code(), Some(2));
    let kb = data.path().join("reference/annotations.json");
    fails_with(
        &tog(&[
            "eval",
            "--split",
            p(&split),
            "--out",
            p(&data.path().join("o")),
            "--kb-td-tog",
            p(&kb),
            "--framework",
            "binary-tog",
            "--segments",
            p(&data.path().join("masks")),
        ]),
        &["--segments", "gt-segments-baseline"],
    );
}

#[test]
fn two_shards_merged_equal_one_unsharded_run() {
    let data = tempfile::tempdir().unwrap();
    mini(data.path());
    let d = data.path();
    let (whole, s1, s2, merged) = (
        d.join("whole"),
        d.join("s1"),
        d.join("s2"),
        d.join("merged"),
    );
    ok(&eval(d, &whole, "os-tog", &[]));
    ok(&eval(d, &s1, "os-tog", &["--shard", "1/2"]));
    ok(&eval(d, &s2, "os-tog", &["--shard", "2/2"]));
    let (n1, n2) = (
        lines(&s1.join("predictions.jsonl")).len(),
        lines(&s2.join("predictions.jsonl")).len(),
    );
    assert!(n1 > 0 && n2 > 0, "both shards hold trials: {n1}, {n2}");
    assert!(!s1.join("report.json").exists(), "a shard writes no report");
    let split = d.join("test_category");
    let m = tog(&[
        "eval",
        "merge",
        "--split",
        p(&split),
        "--out",
        p(&merged),
        p(&s1),
        p(&s2),
    ]);
    ok(&m);
    for f in [
        "predictions.jsonl",
        "report.json",
        "report.md",
        "framework.json",
    ] {
        assert_eq!(read(whole.join(f)), read(merged.join(f)), "{f}");
    }
    assert_eq!(lines(&merged.join("timings.jsonl")).len(), n1 + n2);
    // The same shard twice is refused.
    fails_with(
        &tog(&[
            "eval",
            "merge",
            "--split",
            p(&split),
            "--out",
            p(&d.join("m2")),
            p(&s1),
            p(&s1),
        ]),
        &["in both", "--shard"],
    );
    // A shard number beyond N is a usage error (exit 2), named by clap.
    let bad = eval(d, &d.join("bad"), "os-tog", &["--shard", "3/2"]);
    assert_eq!(bad.status.code(), Some(2), "{}", common::stderr(&bad));
    for n in ["--shard", "K/N"] {
        assert!(common::stderr(&bad).contains(n), "{}", common::stderr(&bad));
    }
    // The merged run's fingerprint is the unsharded run's.
    let fields = |run: &Path| read_json_file(&run.join("fingerprint.json"))["fields"].clone();
    assert_eq!(fields(&whole), fields(&merged));
}

#[test]
fn affcorrs_on_a_dino_that_is_not_vit_s8_needs_a_fitting_config() {
    let data = tempfile::tempdir().unwrap();
    mini(data.path());
    let d = data.path();
    let base = |extra: &[&str]| {
        let split = d.join("test_category");
        let kb = d.join("reference/annotations.json");
        // OS-TOG's tiny stages but its AffCorrs flags, which come last.
        let mut flags = framework_flags("os-tog", d);
        let cut = flags.iter().position(|a| a == "--affordance").unwrap();
        flags.truncate(cut);
        let out = d.join("out");
        let mut args = vec![
            "eval",
            "--split",
            p(&split),
            "--kb-td-tog",
            p(&kb),
            "--out",
            p(&out),
            "--affordance",
            "affcorrs",
        ];
        args.extend(flags.iter().map(String::as_str));
        args.extend_from_slice(extra);
        tog(&args)
    };
    let dino = fx("affcorrs/whole/dino.safetensors");
    // The tiny checkpoint read as ViT-S/8: the error says which shape was
    // assumed and which flag gives another.
    fails_with(
        &base(&["--dino-checkpoint", &dino]),
        &["ViT-S/8", "--dino-config", &dino],
    );
    // A 4-block DINO cannot give AffCorrs its block 11.
    let four = d.join("four_blocks.json");
    std::fs::write(
        &four,
        r#"{"embed_dim": 32, "depth": 4, "num_heads": 4, "patch_size": 8, "mlp_dim": 128,
            "pos_grid": 28, "in_chans": 3, "layer_norm_eps": 1e-6}"#,
    )
    .unwrap();
    fails_with(
        &base(&[
            "--dino-checkpoint",
            &fx("dino/model.safetensors"),
            "--dino-config",
            p(&four),
        ]),
        &["layer 11 of a 4-block DINO", "four_blocks.json"],
    );
    assert!(!d.join("out/predictions.jsonl").exists());
}
