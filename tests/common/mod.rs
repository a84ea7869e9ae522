//! Helpers shared by the binary's integration tests (`mod common;` in each).

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod frameworks;
pub mod parity;
pub mod server;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use image::{GrayImage, ImageBuffer, Luma};
use serde_json::Value;

/// Half-open pixel rectangle `[x0, y0, x1, y1)`.
pub type Rect = [u32; 4];

/// Runs the `tog` binary with `args`.
pub fn tog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tog"))
        .args(args)
        .output()
        .unwrap()
}

/// The workspace fixture at `tests/fixtures/<rel>`.
pub fn fixture_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

/// The `&str`s of `v` (for argument lists built as `String`s).
pub fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// A path as `&str` (test paths are UTF-8).
pub fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// The process's stderr, lossily decoded.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Asserts the process succeeded, showing its stderr and stdout otherwise.
pub fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "tog failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
}

/// The process's stdout parsed as JSON.
pub fn stdout_json(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not JSON ({e}): {}\nstderr: {}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// A JSON array of numbers.
pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Whether pixel `(x, y)` lies in `r`.
pub fn inside(r: Rect, x: u32, y: u32) -> bool {
    x >= r[0] && x < r[2] && y >= r[1] && y < r[3]
}

/// Writes a `w × h` 8-bit mask PNG, 255 inside any of `rects`, 0 elsewhere.
pub fn mask_png(path: &Path, w: u32, h: u32, rects: &[Rect]) -> PathBuf {
    GrayImage::from_fn(w, h, |x, y| {
        Luma([if rects.iter().any(|r| inside(*r, x, y)) {
            255
        } else {
            0
        }])
    })
    .save(path)
    .unwrap();
    path.to_path_buf()
}

/// Writes a constant `w × h` 16-bit depth PNG.
pub fn depth_png(path: &Path, w: u32, h: u32, value: u16) -> PathBuf {
    ImageBuffer::<Luma<u16>, Vec<u16>>::from_pixel(w, h, Luma([value]))
        .save(path)
        .unwrap();
    path.to_path_buf()
}

/// A JSON file, parsed.
pub fn read_json_file(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Asserts the process exited 1 with every one of `needles` on stderr;
/// returns the stderr.
pub fn fails_with(out: &Output, needles: &[&str]) -> String {
    let msg = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{msg}");
    for n in needles {
        assert!(msg.contains(n), "stderr lacks {n:?}: {msg}");
    }
    msg
}

/// Asserts the process succeeded and returns its stdout as JSON.
pub fn ok_json(out: &Output) -> Value {
    ok(out);
    stdout_json(out)
}

/// Every file and directory under `dir` with its bytes (empty for a missing
/// `dir`): compare two snapshots to prove nothing was written.
pub fn snapshot(dir: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    if !dir.exists() {
        return out;
    }
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let path = e.unwrap().path();
            let rel = path.strip_prefix(dir).unwrap().to_path_buf();
            if path.is_dir() {
                out.insert(rel.join(""), Vec::new());
                stack.push(path);
            } else {
                out.insert(rel, std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

/// The `code` of every diagnostic of a record (none when it has none).
pub fn diagnostic_codes(record: &Value) -> Vec<String> {
    record["diagnostics"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|d| d["code"].as_str().unwrap().to_string())
                .collect()
        })
        .unwrap_or_default()
}
