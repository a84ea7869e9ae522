//! Every `tog …` command in the README's shell blocks is a valid command
//! line, and every one that needs neither real weights, the TD-TOG
//! download, the network nor a running server is run for real — in a scratch
//! folder holding stand-ins under the README's own file names (the demo's
//! scene and knowledge-base images, the engine fixtures, a mini dataset as
//! `td_tog/`) — and must succeed. So the README cannot drift from the tool.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{fixture_path, p};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Splits a shell command line into words (double and single quotes, `\`
/// escapes in double quotes); an unquoted `#` starting a word ends the line.
fn shell_words(line: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '#' if !in_word => break,
            ' ' | '\t' => {
                if in_word {
                    words.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            '"' => {
                in_word = true;
                while let Some(q) = chars.next() {
                    match q {
                        '"' => break,
                        '\\' => cur.extend(chars.next()),
                        _ => cur.push(q),
                    }
                }
            }
            '\'' => {
                in_word = true;
                for q in chars.by_ref() {
                    if q == '\'' {
                        break;
                    }
                    cur.push(q);
                }
            }
            _ => {
                in_word = true;
                cur.push(c);
            }
        }
    }
    if in_word {
        words.push(cur);
    }
    words
}

/// The `tog` commands of the README's ```sh blocks (continuation lines
/// joined), as argument lists without the leading `tog`; `cargo run
/// --release -- ARGS` counts as `tog ARGS`.
fn readme_commands() -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending = String::new();
    for line in text.lines() {
        let t = line.trim_end();
        if !in_sh {
            in_sh = t == "```sh" || t == "```bash";
            continue;
        }
        if t.starts_with("```") {
            in_sh = false;
            pending.clear();
            continue;
        }
        if let Some(head) = t.strip_suffix('\\') {
            pending.push_str(head.trim_start());
            pending.push(' ');
            continue;
        }
        pending.push_str(t.trim_start());
        let words = shell_words(&pending);
        pending.clear();
        if words.first().is_some_and(|w| w == "tog") {
            out.push(words[1..].to_vec());
        } else if words.len() > 3 && words[..3] == ["cargo", "run", "--release"] {
            if let Some(i) = words.iter().position(|w| w == "--") {
                out.push(words[i + 1..].to_vec());
            }
        }
    }
    out
}

/// Why a README command is only checked for its arguments, or `None` when
/// it must run and succeed on the stand-ins.
fn not_runnable_here(args: &[String]) -> Option<&'static str> {
    let line = args.join(" ");
    let has = |s: &str| line.contains(s);
    if has("weights pull") {
        return Some("downloads from the Hugging Face hub");
    }
    if args[0] == "parity" {
        return Some("needs your real weights and a reference made with PyTorch (tests/parity_*.rs run it on the fixtures)");
    }
    if args[0] == "serve" {
        return Some("serves until stopped, with real weights (tests/cli_serve.rs runs it)");
    }
    const REAL: [&str; 12] = [
        "--segmenter sam",
        "--segmenter maskrcnn",
        "--framework ",
        "--framework-config",
        "--recognizer clip",
        "--recognizer nnet",
        "--recognizer classifier",
        "--affordance affcorrs",
        "--affordance maskrcnn",
        "--grasps s2anet",
        "--object-point",
        "--sam-model",
    ];
    if REAL.iter().any(|r| has(r)) {
        return Some("needs real weights");
    }
    if has("--os-tog database.json") {
        return Some("needs an OS-TOG database (os_tog's JSON)");
    }
    if has("runs/os-1") || has("runs/binary runs/os") {
        return Some("joins or compares the framework runs above, which need real weights");
    }
    None
}

/// The scratch folder's stand-ins for the files the README names.
fn stand_ins(dir: &Path) {
    let demo = repo().join("examples/demo");
    let copy = |from: &Path, to: &str| {
        std::fs::copy(from, dir.join(to)).unwrap();
    };
    std::os::unix::fs::symlink(repo().join("examples"), dir.join("examples")).unwrap();
    copy(&demo.join("scene.png"), "scene.png");
    std::fs::create_dir(dir.join("masks")).unwrap();
    for e in std::fs::read_dir(demo.join("segments")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join("masks").join(e.file_name())).unwrap();
    }
    let r = demo.join("reference");
    copy(&r.join("mug_01.png"), "mug.png");
    copy(&r.join("mug_01_object.png"), "mug_mask.png");
    copy(&r.join("mug_01_grasp.png"), "mug_handle.png");
    copy(&r.join("mug_01_contain.png"), "mug_body.png");
    std::fs::write(dir.join("mug_grasps.json"), "[[120, 90, 40, 12, 0.0]]").unwrap();
    copy(&fixture_path("engine/grasp.json"), "grasp.json");
    copy(&fixture_path("engine/intrinsics.json"), "K.json");
    copy(&fixture_path("engine/base_from_camera.json"), "T.json");
    common::depth_png(&dir.join("depth.png"), 640, 480, 800);
    copy(
        &fixture_path("eval/category.annotations.json"),
        "test_category.json",
    );
    copy(
        &fixture_path("eval/category.predictions.jsonl"),
        "predictions.jsonl",
    );
    // `my_kb` also knows the README's scissors (the hammer's images stand in).
    let out = tog_in(
        dir,
        &[
            "kb",
            "add",
            "my_kb",
            "--key",
            "scissors_02",
            "--category",
            "scissors",
            "--image",
            "examples/demo/reference/hammer_01.png",
            "--mask",
            "examples/demo/reference/hammer_01_object.png",
            "--affordance",
            "grasp=examples/demo/reference/hammer_01_grasp.png",
            "--description",
            "scissors",
        ],
        &[],
    );
    assert!(out.status.success(), "{}", common::stderr(&out));
    // `td_tog/`: a small dataset in TD-TOG's layout.
    let out = tog_in(
        dir,
        &[
            "dataset", "mini", "td_tog", "--scenes", "2", "--seed", "3", "--width", "160",
            "--height", "120",
        ],
        &[],
    );
    assert!(out.status.success(), "{}", common::stderr(&out));
    // `out/trace.json` for `tog viz`: the demo's trace.
    std::fs::create_dir(dir.join("out")).unwrap();
    let out = tog_in(
        dir,
        &[
            "predict",
            "--image",
            "scene.png",
            "--kb",
            "examples/demo/kb",
            "--object",
            "hammer_01",
            "--task",
            "handover",
            "--segments",
            "masks",
            "--recognizer",
            "mean-colour",
            "--trace-out",
            "out/trace.json",
        ],
        &[],
    );
    assert!(out.status.success(), "{}", common::stderr(&out));
}

fn tog_in(dir: &Path, args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tog"));
    c.args(args).current_dir(dir).env_remove("TOG_WEIGHTS_DIR");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// Asks the questions of a `tog predict` command that needs real weights on
/// the stand-ins with the no-network stages: its objects must be in `my_kb`
/// and its tasks in the paper's table, and each must be answered.
fn ask_the_questions_of(dir: &Path, args: &[String]) {
    let mut q: Vec<&str> = vec![
        "predict",
        "--image",
        "scene.png",
        "--kb",
        "my_kb",
        "--segments",
        "masks",
        "--recognizer",
        "mean-colour",
    ];
    for (i, a) in args.iter().enumerate() {
        if matches!(a.as_str(), "--object" | "--task" | "--query") {
            q.extend([a.as_str(), args[i + 1].as_str()]);
        }
    }
    let out = tog_in(dir, &q, &[]);
    assert!(
        out.status.success(),
        "the questions of README command `tog {}` are not answered:\n{}",
        args.join(" "),
        common::stderr(&out)
    );
}

#[test]
fn shell_words_split_like_a_shell() {
    assert_eq!(
        shell_words(r#"tog kb add k --description "a blue mug" x  # note"#),
        ["tog", "kb", "add", "k", "--description", "a blue mug", "x"]
    );
    assert_eq!(shell_words("a 'b c'#d"), ["a", "b c#d"]);
}

#[test]
fn every_readme_command_is_valid_and_the_runnable_ones_succeed() {
    let commands = readme_commands();
    assert!(
        commands.len() > 30,
        "found only {} commands",
        commands.len()
    );
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    stand_ins(dir);
    // The knowledge-base commands first: the others use `my_kb`.
    let (kb_first, rest): (Vec<_>, Vec<_>) = commands
        .iter()
        .partition(|a| a.len() > 1 && a[0] == "kb" && a[1] == "add");
    let mut ran = Vec::new();
    let mut checked = Vec::new();
    for args in kb_first.into_iter().chain(rest) {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let line = args.join(" ");
        let parsed = tog_in(dir, &refs, &[("TOG_CHECK_ARGS", "1")]);
        assert!(
            parsed.status.success(),
            "README command `tog {line}` is not a valid command line:\n{}",
            common::stderr(&parsed)
        );
        if let Some(why) = not_runnable_here(args) {
            if args[0] == "predict" {
                ask_the_questions_of(dir, args);
            }
            checked.push(format!("tog {line}  ({why})"));
            continue;
        }
        let out = tog_in(dir, &refs, &[]);
        let err = common::stderr(&out);
        if args[0] == "weights" && args.get(1).is_some_and(|a| a == "verify") {
            // No weights here: verify answers `ok: false` with exit 1.
            assert!(
                matches!(out.status.code(), Some(0 | 1)),
                "tog {line}: {err}"
            );
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            assert!(v.get("ok").is_some(), "tog {line}: {v}");
        } else {
            assert!(
                out.status.success(),
                "README command `tog {line}` failed on the stand-ins in {}:\n{err}",
                p(dir)
            );
        }
        ran.push(format!("tog {line}"));
    }
    eprintln!(
        "README commands run: {}\n  {}\nchecked for their arguments only: {}\n  {}",
        ran.len(),
        ran.join("\n  "),
        checked.len(),
        checked.join("\n  ")
    );
    assert!(ran.len() >= 12, "ran only {}: {ran:?}", ran.len());
}
