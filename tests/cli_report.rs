//! `tog report` through the binary: the three frameworks' runs on the mini
//! dataset side by side, every number checked against `tog score` on the
//! same predictions, the chart decoded, and bad inputs refused.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value;

use common::frameworks::{eval, framework_flags, mini};
use common::{fails_with, ok, p, read_json_file, snapshot, tog};

const FRAMEWORKS: [&str; 3] = ["binary-tog", "os-tog", "standard-tog"];

/// `tog score` of `run`'s predictions on `data`'s test split, as JSON.
fn score(data: &Path, run: &Path) -> Value {
    let out = run.with_extension("scored.json");
    ok(&tog(&[
        "score",
        "--annotations",
        p(&data.join("test_category/annotations.json")),
        "--predictions",
        p(&run.join("predictions.jsonl")),
        "--json-out",
        p(&out),
    ]));
    read_json_file(&out)
}

/// The cell of `label` in a row, with `null` for "not recorded".
fn cell<'a>(cells: &'a Value, label: &str) -> &'a Value {
    cells
        .get(label)
        .unwrap_or_else(|| panic!("no column {label} in {cells}"))
}

#[test]
fn report_on_three_frameworks_equals_tog_score_on_each_run() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    let runs: Vec<_> = FRAMEWORKS
        .iter()
        .map(|f| d.join(format!("run-{f}")))
        .collect();
    for (f, run) in FRAMEWORKS.iter().zip(&runs) {
        ok(&eval(d, run, f, &[]));
    }
    let out_dir = d.join("report");
    let mut args = vec!["report"];
    args.extend(runs.iter().map(|r| p(r)));
    args.extend(["--out", p(&out_dir)]);
    let out = tog(&args);
    ok(&out);
    let md = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        std::fs::read_to_string(out_dir.join("report.md")).unwrap(),
        md
    );
    // The writes leave exactly the three files (no temporary ones).
    let files: BTreeSet<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        files,
        ["report.json", "report.md", "tog_accuracy.png"]
            .map(String::from)
            .into()
    );
    let cmp = read_json_file(&out_dir.join("report.json"));
    let labels: Vec<&str> = cmp["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, FRAMEWORKS);
    for f in FRAMEWORKS {
        assert!(md.contains(&format!("| {f} |")), "{f} missing:\n{md}");
    }

    for ((f, run), summary) in FRAMEWORKS
        .iter()
        .zip(&runs)
        .zip(cmp["runs"].as_array().unwrap())
    {
        let scored = score(d, run);
        for k in ["trials", "trials_predicted"] {
            assert_eq!(summary[k], scored[k], "{f}: {k}");
        }
        let na = scored
            .get("trials_not_applicable")
            .cloned()
            .unwrap_or(Value::from(0));
        assert_eq!(summary["trials_not_applicable"], na, "{f}");
        let about = read_json_file(&run.join("framework.json"));
        assert_eq!(summary["stages"], about["stages"], "{f}");

        // Overall metrics: every group of the run's score, and null where it has none.
        let tm = scored["trial_metrics"].as_object().unwrap();
        let rows = cmp["trial_metrics"].as_array().unwrap();
        for row in rows {
            let g = row["group"].as_str().unwrap();
            let want = tm.get(g).cloned().unwrap_or(Value::Null);
            assert_eq!(cell(&row["cells"], f), &want, "{f}: trial metrics of {g}");
        }
        let groups: BTreeSet<&str> = rows.iter().map(|r| r["group"].as_str().unwrap()).collect();
        assert!(
            tm.keys().all(|k| groups.contains(k.as_str())),
            "{f}: a group left out"
        );

        // Segmentation after and before SSF: framework runs record both.
        let before = scored["segmentation_before_ssf"].as_object().unwrap();
        assert!(!before.is_empty(), "{f}: no segmentation before SSF");
        let after = scored["segmentation"].as_object().unwrap();
        for row in cmp["segmentation"].as_array().unwrap() {
            let g = row["group"].as_str().unwrap();
            let want =
                |m: &serde_json::Map<String, Value>| m.get(g).cloned().unwrap_or(Value::Null);
            assert_eq!(cell(&row["with_ssf"], f), &want(after), "{f}: {g}");
            assert_eq!(cell(&row["without_ssf"], f), &want(before), "{f}: {g}");
        }
        assert_eq!(
            cmp["segmentation"].as_array().unwrap().len(),
            after.len(),
            "the segmentation rows are the scene groups"
        );

        // Object × task: each of the run's rows, once, with its numbers.
        let ot = scored["object_task"].as_array().unwrap();
        let rows = cmp["object_task"].as_array().unwrap();
        for want in ot {
            let hits: Vec<&Value> = rows
                .iter()
                .filter(|r| {
                    ["group", "category", "task"]
                        .iter()
                        .all(|k| r[*k] == want[*k])
                })
                .collect();
            assert_eq!(hits.len(), 1, "{f}: {want}");
            let c = cell(&hits[0]["cells"], f);
            for k in ["trials", "grasp_accuracy", "tog_accuracy"] {
                assert_eq!(c[k], want[k], "{f}: {want}: {k}");
            }
        }
        let filled = rows
            .iter()
            .filter(|r| !cell(&r["cells"], f).is_null())
            .count();
        assert_eq!(filled, ot.len(), "{f}: object × task cells");

        // Recognition by category.
        let rc = scored["recognition_by_category"].as_array().unwrap();
        let rows = cmp["recognition"].as_array().unwrap();
        for want in rc {
            let hit = rows
                .iter()
                .find(|r| r["group"] == want["group"] && r["category"] == want["category"])
                .unwrap_or_else(|| panic!("{f}: no row {want}"));
            let c = cell(&hit["cells"], f);
            for k in ["trials", "accuracy", "f1"] {
                assert_eq!(c[k], want[k], "{f}: {want}: {k}");
            }
        }
        let filled = rows
            .iter()
            .filter(|r| !cell(&r["cells"], f).is_null())
            .count();
        assert_eq!(filled, rc.len(), "{f}: recognition cells");
    }
    // Standard-TOG leaves out the categories its classifier lacks: the
    // report says "not recorded" there instead of a number.
    assert!(md.contains("not recorded"), "{md}");

    // The chart: a PNG of a plausible size with more than background, grid and text.
    let png = out_dir.join("tog_accuracy.png");
    let img = image::open(&png).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    assert!(
        (300..=4000).contains(&w) && (200..=2000).contains(&h),
        "{w}x{h}"
    );
    let colours: BTreeSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    assert!(
        colours.len() >= 3 + FRAMEWORKS.len(),
        "{} colours",
        colours.len()
    );
    // `--chart FILE` alone writes the same chart and nothing else.
    let alone = d.join("charts/tog.png");
    let mut args = vec!["report"];
    args.extend(runs.iter().map(|r| p(r)));
    args.extend(["--chart", p(&alone)]);
    ok(&tog(&args));
    assert_eq!(std::fs::read(&alone).unwrap(), std::fs::read(&png).unwrap());
    assert_eq!(std::fs::read_dir(d.join("charts")).unwrap().count(), 1);
}

#[test]
fn report_refuses_bad_run_directories_with_the_fix() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    let out = d.join("report");
    // A directory that does not exist.
    let missing = d.join("no-such-run");
    fails_with(
        &tog(&["report", p(&missing), "--out", p(&out)]),
        &[
            "no-such-run",
            "no such run directory",
            "tog eval --framework",
        ],
    );
    // A run of an evaluator pipeline: no framework.json.
    mini(d);
    let oracle = d.join("oracle");
    ok(&tog(&[
        "eval",
        "--split",
        p(&d.join("test_category")),
        "--pipeline",
        "oracle",
        "--out",
        p(&oracle),
    ]));
    fails_with(
        &tog(&["report", p(&oracle), "--out", p(&out)]),
        &["has no framework.json", "tog eval --framework"],
    );
    // Two framework runs on different datasets (two seeds), two trials each.
    let other = d.join("other");
    ok(&tog(&[
        "dataset",
        "mini",
        p(&other),
        "--scenes",
        "4",
        "--seed",
        "6",
        "--width",
        "160",
        "--height",
        "120",
    ]));
    let quick = |data: &Path, run: &Path| {
        let flags = framework_flags("os-tog", data);
        let cut = flags.iter().position(|a| a == "--affordance").unwrap();
        let (split, kb) = (
            data.join("test_category"),
            data.join("reference/annotations.json"),
        );
        let mut args = vec![
            "eval",
            "--split",
            p(&split),
            "--kb-td-tog",
            p(&kb),
            "--out",
            p(run),
            "--limit",
            "2",
            "--affordance",
            "aligned-transfer",
        ];
        args.extend(flags[..cut].iter().map(String::as_str));
        ok(&tog(&args));
    };
    let (a, b) = (d.join("run-a"), d.join("run-b"));
    quick(d, &a);
    quick(&other, &b);
    let before = snapshot(d);
    fails_with(
        &tog(&["report", p(&a), p(&b), "--out", p(&out)]),
        &[
            "run-a",
            "run-b",
            "different datasets",
            "one `tog report` per split",
        ],
    );
    // The comparison may not overwrite a run's own report.
    fails_with(
        &tog(&["report", p(&a), "--out", p(&a)]),
        &["is one of the runs", "another directory"],
    );
    assert_eq!(snapshot(d), before, "a refused report writes nothing");
    // A partial run is reported, with a note that says so.
    let partial = tog(&["report", p(&a)]);
    ok(&partial);
    assert!(String::from_utf8_lossy(&partial.stdout).contains("an unfinished run"));
}
