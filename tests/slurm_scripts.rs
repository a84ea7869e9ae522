//! The Slurm example of docs/cluster.md (`tools/slurm/`) keeps working with
//! the CLI: the scripts are valid bash, `submit.sh` queues the merge after
//! the array with `afterok`, and every `tog …` command line the batch
//! scripts build — one shard per array task, the merge of those shards, the
//! report of the merged run — is checked by the binary in its parse-only mode
//! (`TOG_CHECK_ARGS=1`). Slurm itself is not needed: `sbatch` is a stand-in
//! that records its arguments, and the Slurm variables are set by hand.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SHARDS: usize = 3;

fn slurm_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/slurm")
}

fn script(name: &str) -> PathBuf {
    slurm_dir().join(name)
}

fn write_exe(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
}

/// A `tog` that logs its arguments (one a line, then `--`) and runs the real
/// binary in parse-only mode.
fn checking_tog(dir: &Path) -> (PathBuf, PathBuf) {
    let log = dir.join("tog.log");
    let exe = dir.join("tog-check");
    write_exe(
        &exe,
        &format!(
            "#!/bin/bash\nprintf '%s\\n' \"$@\" -- >> '{}'\nTOG_CHECK_ARGS=1 exec '{}' \"$@\"\n",
            log.display(),
            env!("CARGO_BIN_EXE_tog")
        ),
    );
    (exe, log)
}

/// The logged command lines, as argument lists.
fn logged(log: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for l in text.lines() {
        if l == "--" {
            out.push(std::mem::take(&mut cur));
        } else {
            cur.push(l.to_string());
        }
    }
    out
}

/// Runs `script` with bash in `dir`, with only `env` (and PATH, HOME) set.
fn run(dir: &Path, script: &Path, env: &[(&str, String)]) -> Output {
    let mut c = Command::new("bash");
    c.arg(script).current_dir(dir).env_clear();
    for k in ["PATH", "HOME"] {
        if let Some(v) = std::env::var_os(k) {
            c.env(k, v);
        }
    }
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn strings(words: &[&str]) -> Vec<String> {
    words.iter().map(|w| w.to_string()).collect()
}

/// What the scripts need from the user, as docs/cluster.md sets it.
fn user_env(tog: &Path) -> Vec<(&'static str, String)> {
    vec![
        ("SPLIT", "td_tog/test_category".into()),
        ("KB_TD_TOG", "td_tog/reference/annotations.json".into()),
        ("RUN", "runs/binary-tog".into()),
        ("TOG", tog.display().to_string()),
        ("TOG_EVAL_ARGS", "--segmenter sam --recognizer clip".into()),
        ("TOG_SCORE_ARGS", "--split-kind category".into()),
    ]
}

#[test]
fn the_scripts_are_valid_bash() {
    for name in ["eval_array.sbatch", "merge.sbatch", "submit.sh"] {
        let out = Command::new("bash")
            .arg("-n")
            .arg(script(name))
            .output()
            .unwrap();
        assert!(out.status.success(), "{name}: {}", stderr(&out));
    }
}

#[test]
fn submit_queues_the_merge_after_every_shard() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let bin = dir.join("bin");
    std::fs::create_dir(&bin).unwrap();
    let calls = dir.join("sbatch.log");
    // Job 41 for the array, 42 for the merge (with a cluster name, as
    // `--parsable` prints on a federation).
    write_exe(
        &bin.join("sbatch"),
        &format!(
            "#!/bin/bash\nprintf '%s\\n' \"$@\" -- >> '{log}'\nn=$(grep -c '^--$' '{log}')\necho \"$((40 + n));cluster\"\n",
            log = calls.display()
        ),
    );
    let (tog, _) = checking_tog(dir);
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut env = user_env(&tog);
    env.push(("SHARDS", SHARDS.to_string()));
    env.push(("SBATCH_ARGS", "--partition=cpu".into()));
    let mut c = Command::new("bash");
    c.arg(script("submit.sh"))
        .current_dir(dir)
        .env("PATH", path);
    for (k, v) in &env {
        c.env(k, v);
    }
    let out = c.output().unwrap();
    assert!(out.status.success(), "submit.sh: {}", stderr(&out));
    let sb = logged(&calls);
    let array = script("eval_array.sbatch").display().to_string();
    let merge = script("merge.sbatch").display().to_string();
    assert_eq!(
        sb,
        [
            strings(&["--parsable", "--partition=cpu", "--array=1-3", &array]),
            strings(&[
                "--parsable",
                "--partition=cpu",
                "--dependency=afterok:41",
                &merge
            ]),
        ]
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("job 41") && said.contains("job 42"), "{said}");
}

#[test]
fn the_array_tasks_and_the_merge_run_valid_tog_commands() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (tog, log) = checking_tog(dir);
    for k in 1..=SHARDS {
        let mut env = user_env(&tog);
        env.extend([
            ("SLURM_ARRAY_TASK_ID", k.to_string()),
            ("SLURM_ARRAY_TASK_MIN", "1".into()),
            ("SLURM_ARRAY_TASK_COUNT", SHARDS.to_string()),
            ("SLURM_CPUS_PER_TASK", "4".into()),
        ]);
        let out = run(dir, &script("eval_array.sbatch"), &env);
        assert!(
            out.status.success(),
            "array task {k}: a `tog` command line the CLI refuses?\n{}",
            stderr(&out)
        );
    }
    let mut env = user_env(&tog);
    env.push(("SHARDS", SHARDS.to_string()));
    let out = run(dir, &script("merge.sbatch"), &env);
    assert!(out.status.success(), "merge.sbatch: {}", stderr(&out));

    let lines = logged(&log);
    let shard = |k: usize| {
        let (out, shard) = (
            format!("runs/binary-tog.shards/{k}"),
            format!("{k}/{SHARDS}"),
        );
        strings(&[
            "--threads",
            "4",
            "eval",
            "--split",
            "td_tog/test_category",
            "--framework",
            "binary-tog",
            "--kb-td-tog",
            "td_tog/reference/annotations.json",
            "--out",
            &out,
            "--shard",
            &shard,
            "--segmenter",
            "sam",
            "--recognizer",
            "clip",
            "--split-kind",
            "category",
        ])
    };
    let mut want: Vec<Vec<String>> = (1..=SHARDS).map(shard).collect();
    want.push(strings(&[
        "eval",
        "merge",
        "--split",
        "td_tog/test_category",
        "--out",
        "runs/binary-tog",
        "--split-kind",
        "category",
        "runs/binary-tog.shards/1",
        "runs/binary-tog.shards/2",
        "runs/binary-tog.shards/3",
    ]));
    want.push(strings(&[
        "report",
        "runs/binary-tog",
        "--out",
        "runs/binary-tog.report",
    ]));
    assert_eq!(lines, want);
}

#[test]
fn a_zero_based_array_is_refused_before_tog_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (tog, log) = checking_tog(dir);
    let mut env = user_env(&tog);
    env.extend([
        ("SLURM_ARRAY_TASK_ID", "0".into()),
        ("SLURM_ARRAY_TASK_MIN", "0".into()),
        ("SLURM_ARRAY_TASK_COUNT", SHARDS.to_string()),
    ]);
    let out = run(dir, &script("eval_array.sbatch"), &env);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--array=1-N"), "{}", stderr(&out));
    assert!(logged(&log).is_empty());
}

#[test]
fn the_cli_itself_refuses_shard_zero() {
    // What the guard above is for: `--shard 0/N` is a usage error.
    let out = Command::new(env!("CARGO_BIN_EXE_tog"))
        .args([
            "eval",
            "--split",
            "s",
            "--pipeline",
            "oracle",
            "--out",
            "o",
            "--shard",
            "0/3",
        ])
        .env("TOG_CHECK_ARGS", "1")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}
