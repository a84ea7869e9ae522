//! Faults of `tog eval` runs through the binary (issue 23, "nothing lost,
//! nothing hung"): a resume with other settings is refused without touching
//! the run, `--restart` starts afresh, merges and reports refuse mixed
//! parts, a bad `--shard` is a usage error, a second process is locked out,
//! and an error that stops a run names its scene and trial.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};

use serde_json::Value;

use common::frameworks::{eval, lines, mini};
use common::{fails_with, ok, p, snapshot, stderr, strs, tog};

/// `tog eval --split <mini test split> --out out` with `extra` flags.
fn eval_with(data: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let split = data.join("test_category");
    let mut args = vec!["eval", "--split", p(&split), "--out", p(out)];
    args.extend_from_slice(extra);
    tog(&args)
}

/// The flags of `--pipeline gt-segments-baseline` on the mini knowledge base.
fn gt(data: &Path) -> Vec<String> {
    vec![
        "--pipeline".into(),
        "gt-segments-baseline".into(),
        "--kb-td-tog".into(),
        p(&data.join("reference/annotations.json")).into(),
    ]
}

fn pipelines(run: &Path) -> Vec<String> {
    lines(&run.join("predictions.jsonl"))
        .iter()
        .map(|r| r["pipeline"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn a_resume_with_other_settings_is_refused_untouched_and_restart_starts_afresh() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    let run = d.join("run");
    // An oracle run stopped after 3 trials.
    ok(&eval_with(
        d,
        &run,
        &["--pipeline", "oracle", "--limit", "3"],
    ));
    assert_eq!(pipelines(&run), ["oracle"; 3]);
    assert!(run.join("fingerprint.json").is_file());

    // Resumed with another pipeline: refused, naming the fields, the folder as it was.
    let before = snapshot(&run);
    let gt_flags = gt(d);
    let mut other = strs(&gt_flags);
    let refused = fails_with(
        &eval_with(d, &run, &other),
        &[
            "3 records made with other settings",
            "run: oracle → gt-segments-baseline",
            "config.recognizer",
            "kb.manifest",
            "another --out",
            "--restart",
        ],
    );
    assert!(
        !refused.contains("shard:"),
        "equal fields are not listed: {refused}"
    );
    assert_eq!(snapshot(&run), before, "a refused resume changes nothing");

    // The same settings resume.
    let resumed = eval_with(d, &run, &["--pipeline", "oracle"]);
    ok(&resumed);
    assert!(
        stderr(&resumed).contains("3 already done"),
        "{}",
        stderr(&resumed)
    );
    let n = pipelines(&run).len();
    assert!(n > 3);
    assert!(pipelines(&run).iter().all(|p| p == "oracle"));

    // --restart: a fresh run with only the new records.
    other.push("--restart");
    ok(&eval_with(d, &run, &other));
    assert_eq!(pipelines(&run), vec!["gt-segments-baseline"; n]);
    let fp: Value = common::read_json_file(&run.join("fingerprint.json"));
    assert_eq!(fp["fields"]["run"], "gt-segments-baseline");
    assert_eq!(fp["fields"]["pipeline"], "gt-segments-baseline");

    // Another configuration value of the same pipeline is refused too …
    std::fs::remove_file(run.join("predictions.jsonl")).unwrap();
    std::fs::remove_file(run.join("timings.jsonl")).ok();
    let mut limited = strs(&gt_flags);
    limited.extend(["--limit", "2"]);
    ok(&eval_with(d, &run, &limited));
    let before = snapshot(&run);
    let mut changed = strs(&gt_flags);
    changed.extend(["--affordance", "aligned-transfer"]);
    fails_with(
        &eval_with(d, &run, &changed),
        &[
            "2 records made with other settings",
            "config.affordance",
            "--restart",
        ],
    );
    assert_eq!(snapshot(&run), before);

    // … and a folder with records but no fingerprint (an older tog's) is refused.
    std::fs::remove_file(run.join("fingerprint.json")).unwrap();
    let before = snapshot(&run);
    fails_with(
        &eval_with(d, &run, &strs(&gt_flags)),
        &["no fingerprint.json", "another --out", "--restart"],
    );
    assert_eq!(snapshot(&run), before);
}

#[test]
fn a_framework_run_resumed_with_another_framework_is_refused_and_its_report_refuses_mixing() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    let run = d.join("binary");
    // Binary-TOG stopped after 2 trials, then OS-TOG into the same --out.
    ok(&eval(d, &run, "binary-tog", &["--limit", "2"]));
    let before = snapshot(&run);
    fails_with(
        &eval(d, &run, "os-tog", &[]),
        &[
            "2 records made with other settings",
            "config.preset: binary-tog → os-tog",
            "config.recognizer",
            "--restart",
        ],
    );
    assert_eq!(
        snapshot(&run),
        before,
        "framework.json and the records stay"
    );
    // Resumed with its own settings, it finishes.
    ok(&eval(d, &run, "binary-tog", &[]));
    let records = lines(&run.join("predictions.jsonl"));
    assert!(records.len() > 2);
    assert!(records.iter().all(|r| r["pipeline"] == "binary-tog"));
    ok(&tog(&["report", p(&run)]));

    // A folder whose records mix frameworks (as an older tog left them) is
    // refused by `tog report`.
    let mut forged = records[0].clone();
    forged["pipeline"] = Value::from("os-tog");
    forged["stages"]["recognizer"] = Value::from("nnet");
    let mut text = std::fs::read_to_string(run.join("predictions.jsonl")).unwrap();
    text.push_str(&forged.to_string());
    text.push('\n');
    std::fs::write(run.join("predictions.jsonl"), text).unwrap();
    fails_with(
        &tog(&["report", p(&run)]),
        &[
            "mixes records of different frameworks",
            "1 record(s) of os-tog (sam-amg/nnet/affcorrs/antipodal)",
            "names binary-tog",
            "--restart",
        ],
    );
}

#[test]
fn a_merge_of_parts_with_different_settings_is_refused() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    let (s1, s2, merged) = (d.join("s1"), d.join("s2"), d.join("merged"));
    ok(&eval_with(
        d,
        &s1,
        &["--pipeline", "oracle", "--shard", "1/2"],
    ));
    let gt_flags = gt(d);
    let mut flags = strs(&gt_flags);
    flags.extend(["--shard", "2/2"]);
    ok(&eval_with(d, &s2, &flags));
    let split = d.join("test_category");
    let merge = |parts: &[&PathBuf]| {
        let mut args = vec!["eval", "merge", "--split", p(&split), "--out", p(&merged)];
        args.extend(parts.iter().map(|r| p(r)));
        tog(&args)
    };
    fails_with(
        &merge(&[&s1, &s2]),
        &[
            "refusing to merge",
            "s1",
            "s2",
            "run: oracle → gt-segments-baseline",
            "pipeline: oracle → gt-segments-baseline",
        ],
    );
    assert!(!merged.exists(), "a refused merge writes nothing");
    // Two shards of one run merge, and the result is an unsharded run's.
    let s2o = d.join("s2o");
    ok(&eval_with(
        d,
        &s2o,
        &["--pipeline", "oracle", "--shard", "2/2"],
    ));
    ok(&merge(&[&s1, &s2o]));
    let fp = common::read_json_file(&merged.join("fingerprint.json"));
    assert_eq!(fp["fields"]["shard"], "all");
    // A part without a fingerprint is refused.
    std::fs::remove_file(s2o.join("fingerprint.json")).unwrap();
    fails_with(&merge(&[&s1, &s2o]), &["s2o", "no fingerprint.json"]);
}

#[test]
fn a_bad_shard_is_a_usage_error() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    for bad in ["3/2", "0/2", "2", "a/b"] {
        let out = eval_with(d, &d.join("bad"), &["--pipeline", "oracle", "--shard", bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}: {}", stderr(&out));
        assert!(stderr(&out).contains("K/N"), "{bad}: {}", stderr(&out));
    }
    assert!(!d.join("bad").exists());
}

#[test]
fn a_second_eval_into_a_locked_run_directory_is_refused_at_once() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    let run = d.join("run");
    ok(&eval_with(
        d,
        &run,
        &["--pipeline", "oracle", "--limit", "2"],
    ));
    // Another process holds the lock (this test, as a running tog would).
    let lock = std::fs::OpenOptions::new()
        .write(true)
        .open(run.join(".tog-eval.lock"))
        .unwrap();
    lock.lock().unwrap();
    let before = snapshot(&run);
    let t = std::time::Instant::now();
    fails_with(
        &eval_with(d, &run, &["--pipeline", "oracle"]),
        &["is in use", "holds its lock", "another --out"],
    );
    assert!(t.elapsed().as_secs() < 60, "refused at once, not waiting");
    assert_eq!(snapshot(&run), before);
    // A merge into it is refused the same way.
    let split = d.join("test_category");
    fails_with(
        &tog(&[
            "eval",
            "merge",
            "--split",
            p(&split),
            "--out",
            p(&d.join("m")),
            p(&run),
        ]),
        &["is in use"],
    );
    drop(lock);
    ok(&eval_with(d, &run, &["--pipeline", "oracle"]));
}

#[test]
fn an_error_that_stops_a_run_names_the_scene_and_the_trial() {
    let data = tempfile::tempdir().unwrap();
    let d = data.path();
    mini(d);
    let ann = common::read_json_file(&d.join("test_category/annotations.json"));
    let second = ann["images"][1]["file_name"].as_str().unwrap().to_string();
    std::fs::remove_file(d.join("test_category").join(&second)).unwrap();
    let run = d.join("run");
    let msg = fails_with(
        &eval_with(d, &run, &strs(&gt(d))),
        &[
            "gt-segments-baseline stopped at trial",
            &format!("scene {second}"),
            "object ",
            "task ",
            "cannot read scene image",
            "the same command resumes",
        ],
    );
    // The trials of the first scene are kept, all of them before the failing one.
    let records = lines(&run.join("predictions.jsonl"));
    assert!(!records.is_empty(), "{msg}");
    let first = ann["images"][0]["id"].as_i64().unwrap();
    assert!(records.iter().all(|r| r["image_id"] == first), "{msg}");
    let k: usize = msg
        .split("stopped at trial ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert_eq!(k, records.len() + 1, "{msg}");
}
