//! Faults of `tog kb add` through the binary (issue 23, "nothing lost,
//! nothing hung"): concurrent adds to one knowledge base all land, readers
//! running beside them never see a half-written manifest, and what a killed
//! add leaves behind is harmless and removed by the next add.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use image::RgbImage;
use serde_json::{json, Value};

use common::{ok_json, p, stderr, stdout_json, tog};

/// Side of the tiny reference images: the test is about files, not pixels.
const S: u32 = 16;

/// The inputs every add uses: an image, an object mask, a grasp mask.
struct Inputs {
    image: PathBuf,
    mask: PathBuf,
    grasp: PathBuf,
}

fn inputs(dir: &Path) -> Inputs {
    std::fs::create_dir_all(dir).unwrap();
    let image = dir.join("image.png");
    RgbImage::from_fn(S, S, |x, y| image::Rgb([x as u8 * 9, y as u8 * 9, 40]))
        .save(&image)
        .unwrap();
    Inputs {
        image,
        mask: common::mask_png(&dir.join("mask.png"), S, S, &[[3, 3, 13, 13]]),
        grasp: common::mask_png(&dir.join("grasp.png"), S, S, &[[3, 3, 6, 13]]),
    }
}

/// A `tog kb add` of `key` into `kb`, not yet started.
fn add_command(kb: &Path, key: &str, i: &Inputs) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tog"));
    c.args([
        "kb",
        "add",
        p(kb),
        "--key",
        key,
        "--image",
        p(&i.image),
        "--mask",
        p(&i.mask),
        "--affordance",
        &format!("grasp={}", p(&i.grasp)),
        "--description",
        &format!("test object {key}"),
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    c
}

fn spawn_add(kb: &Path, key: &str, i: &Inputs) -> Child {
    add_command(kb, key, i).spawn().unwrap()
}

/// The keys `tog kb list` shows, after asserting it succeeded with no problem.
fn listed_keys(kb: &Path) -> Vec<String> {
    let l = ok_json(&tog(&["kb", "list", p(kb)]));
    assert_eq!(l["problems"], json!(0), "{l}");
    let mut keys: Vec<String> = l["entries"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["key"].as_str().unwrap().to_string())
        .collect();
    keys.sort();
    keys
}

/// Asserts `tog kb check` passes.
fn check_passes(kb: &Path) {
    let out = tog(&["kb", "check", p(kb)]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(stdout_json(&out)["ok"], json!(true));
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

/// Asserts `kb` holds nothing but `kb.json` and `entries/` (no staging
/// directory, no temporary manifest), and `entries/` exactly `keys`.
fn no_leftovers(kb: &Path, keys: &[String]) {
    assert_eq!(
        names(kb),
        ["entries", "kb.json"],
        "leftovers in {}",
        kb.display()
    );
    assert_eq!(names(&kb.join("entries")), keys);
}

/// Runs `rounds` rounds of `n` concurrent adds, each on a fresh knowledge
/// base with distinct keys: on even rounds the directory does not exist yet
/// (the adds race to create it), on odd rounds it holds one entry and
/// `tog kb list` runs beside the adds (it must never fail).
fn concurrent_adds(n: usize, rounds: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let i = inputs(&tmp.path().join("in"));
    let started = Instant::now();
    for round in 0..rounds {
        let kb = tmp.path().join(format!("kb_{n}_{round}"));
        let mut expected: Vec<String> = (0..n).map(|k| format!("obj_{round}_{k}")).collect();
        let existing = round % 2 == 1;
        if existing {
            let out = add_command(&kb, "base_00", &i).output().unwrap();
            common::ok(&out);
            expected.push("base_00".to_string());
        }
        let children: Vec<(String, Child)> = (0..n)
            .map(|k| {
                let key = format!("obj_{round}_{k}");
                let c = spawn_add(&kb, &key, &i);
                (key, c)
            })
            .collect();
        let mut reads = 0;
        if existing {
            // Readers beside the writers: every manifest they see is whole.
            for _ in 0..3 {
                let l = ok_json(&tog(&["kb", "list", p(&kb)]));
                assert_eq!(l["problems"], json!(0), "round {round}: {l}");
                reads += 1;
            }
        }
        for (key, c) in children {
            let out: Output = c.wait_with_output().unwrap();
            assert!(
                out.status.success(),
                "round {round}: add {key} failed: {}",
                stderr(&out)
            );
            assert_eq!(stdout_json(&out)["added"], json!(true), "{key}");
        }
        expected.sort();
        assert_eq!(listed_keys(&kb), expected, "round {round} (reads {reads})");
        check_passes(&kb);
        no_leftovers(&kb, &expected);
    }
    eprintln!(
        "{rounds} rounds of {n} concurrent adds: {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

#[test]
fn two_concurrent_adds_both_land_20_rounds() {
    concurrent_adds(2, 20);
}

#[test]
fn eight_concurrent_adds_all_land_20_rounds() {
    concurrent_adds(8, 20);
}

#[test]
fn leftovers_of_killed_adds_are_harmless_and_removed_by_the_next_add() {
    let tmp = tempfile::tempdir().unwrap();
    let i = inputs(&tmp.path().join("in"));
    let kb = tmp.path().join("kb");
    common::ok(&add_command(&kb, "base_00", &i).output().unwrap());
    // What a killed add leaves: a staging directory with part of an entry,
    // a temporary manifest with half a document, and the temporary name of
    // older builds.
    let staging = kb.join(".tog-add-ghost_01-99999-1");
    std::fs::create_dir(&staging).unwrap();
    std::fs::write(staging.join("image.png"), b"\x89PNG half").unwrap();
    std::fs::write(
        kb.join(".kb.json.Xy12ab.tmp"),
        b"{\"format\": \"tog-kb\", \"entr",
    )
    .unwrap();
    std::fs::write(kb.join("kb.json.tmp"), b"{").unwrap();
    // Readers ignore them.
    assert_eq!(listed_keys(&kb), ["base_00"]);
    check_passes(&kb);
    // A rejected add writes nothing, so it removes nothing either.
    let out = add_command(&kb, "base_00", &i).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(staging.is_dir());
    // The next add that writes removes them.
    common::ok(&add_command(&kb, "next_01", &i).output().unwrap());
    let keys = vec!["base_00".to_string(), "next_01".to_string()];
    assert_eq!(listed_keys(&kb), keys);
    check_passes(&kb);
    no_leftovers(&kb, &keys);
}

#[test]
fn adds_killed_at_any_moment_leave_a_valid_kb() {
    let tmp = tempfile::tempdir().unwrap();
    let i = inputs(&tmp.path().join("in"));
    let kb = tmp.path().join("kb");
    common::ok(&add_command(&kb, "base_00", &i).output().unwrap());
    let mut keys = vec!["base_00".to_string()];
    let mut killed = Vec::new();
    let mut landed = 0;
    for round in 0..12u64 {
        let key = format!("killed_{round:02}");
        let mut c = spawn_add(&kb, &key, &i);
        killed.push(key.clone());
        // From "before it started" to "after it finished", in steps.
        std::thread::sleep(Duration::from_micros(round * round * 150));
        let _ = c.kill(); // SIGKILL
        let _ = c.wait();
        // The knowledge base is valid whenever the kill landed: the old
        // manifest or the new one, never a part of either.
        let now = listed_keys(&kb);
        if now.contains(&key) {
            landed += 1;
            keys.push(key.clone());
        }
        assert_eq!(now, sorted(&keys), "round {round}");
        check_passes(&kb);
        // The next add succeeds and cleans up after the killed one.
        let next = format!("next_{round:02}");
        common::ok(&add_command(&kb, &next, &i).output().unwrap());
        keys.push(next);
        assert_eq!(listed_keys(&kb), sorted(&keys));
        let left = names(&kb);
        assert_eq!(left, ["entries", "kb.json"], "round {round}");
        // An add killed between its two renames may leave its entry
        // directory unreferenced (documented); nothing else.
        for e in names(&kb.join("entries")) {
            assert!(
                keys.contains(&e) || killed.contains(&e),
                "stray entries/{e}"
            );
        }
    }
    eprintln!("12 killed adds, {landed} of them had committed");
}

fn sorted(v: &[String]) -> Vec<String> {
    let mut v = v.to_vec();
    v.sort();
    v
}

#[test]
fn a_field_given_twice_in_an_entry_is_named_as_such() {
    let tmp = tempfile::tempdir().unwrap();
    let i = inputs(&tmp.path().join("in"));
    let kb = tmp.path().join("kb");
    common::ok(&add_command(&kb, "mug_01", &i).output().unwrap());
    common::ok(&add_command(&kb, "mug_02", &i).output().unwrap());
    // The second entry gets a second "key" (a copy-paste slip): JSON readers
    // keep "mug_01", which used to be reported as entry 1 reusing entry 0's
    // key — a duplicate of a different entry.
    let path = kb.join("kb.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let at = text.find("\"key\": \"mug_02\"").unwrap();
    let edited = format!(
        "{}\"key\": \"mug_02\", \"key\": \"mug_01\"{}",
        &text[..at],
        &text[at + "\"key\": \"mug_02\"".len()..]
    );
    std::fs::write(&path, edited).unwrap();
    let out = tog(&["kb", "check", p(&kb)]);
    assert_eq!(out.status.code(), Some(1));
    let problems = stdout_json(&out)["problems"].clone();
    let problems = problems.as_array().unwrap();
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert_eq!(problems[0]["field"], json!("entries[1] (mug_01).key"));
    let msg = problems[0]["message"].as_str().unwrap();
    assert!(
        msg.contains("\"key\" is given 2 times") && msg.contains("\"mug_02\", then \"mug_01\""),
        "{msg}"
    );
    // An add refuses to rewrite it (a rewrite would drop one of the values).
    let before = std::fs::read(&path).unwrap();
    let out = add_command(&kb, "mug_03", &i).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("refusing to modify it"),
        "{}",
        stderr(&out)
    );
    assert_eq!(std::fs::read(&path).unwrap(), before);
    let _: Value = serde_json::from_slice(&before).unwrap();
}
