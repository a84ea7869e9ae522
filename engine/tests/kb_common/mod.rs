//! Shared helpers of the knowledge-base tests: image and mask writers.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use tog_engine::kb::{KnowledgeBase, Problem, ProblemKind};

/// `dir/name`, with its parent directories created.
fn prepare(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    p
}

/// Writes a `w × h` RGB PNG at `dir/name` with pixel `(x, y)` = `px(x, y)`.
pub fn rgb_png(dir: &Path, name: &str, w: u32, h: u32, px: fn(u32, u32) -> [u8; 3]) -> PathBuf {
    let p = prepare(dir, name);
    RgbImage::from_fn(w, h, |x, y| image::Rgb(px(x, y)))
        .save(&p)
        .unwrap();
    p
}

/// A mask PNG with the rectangle [x0, x1) × [y0, y1) set to 255.
pub fn mask(dir: &Path, name: &str, w: u32, h: u32, r: [u32; 4]) -> PathBuf {
    let p = prepare(dir, name);
    GrayImage::from_fn(w, h, |x, y| {
        image::Luma([if x >= r[0] && x < r[2] && y >= r[1] && y < r[3] {
            255
        } else {
            0
        }])
    })
    .save(&p)
    .unwrap();
    p
}

/// Each problem's kind and field.
pub fn kinds_and_fields(problems: &[Problem]) -> Vec<(ProblemKind, &str)> {
    problems
        .iter()
        .map(|p| (p.kind, p.field.as_str()))
        .collect()
}

/// The names of the tasks applicable to entry `key`.
pub fn task_names<'a>(kb: &'a KnowledgeBase, key: &str) -> Vec<&'a str> {
    kb.applicable_tasks(key)
        .unwrap()
        .iter()
        .map(|t| t.name.as_str())
        .collect()
}
