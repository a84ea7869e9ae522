//! Precomputed segments for `tog predict --segments` (and `tog serve`): a directory of PNG
//! masks or a JSON list of COCO RLEs.

use std::path::Path;

use anyhow::{bail, Context};
use serde_json::Value;
use tog_engine::kb::decode_segmentation;
use tog_kernels::BitMask;

/// Reads the masks at `path` (a directory of `*.png`, sorted by name, or a
/// JSON file); each must be `width`×`height`.
pub fn read(path: &Path, width: usize, height: usize) -> anyhow::Result<Vec<BitMask>> {
    if path.is_dir() {
        read_dir(path, width, height)
    } else {
        read_json(path, width, height)
    }
}

fn read_dir(dir: &Path, width: usize, height: usize) -> anyhow::Result<Vec<BitMask>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("listing the segments directory {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        })
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let img = tog_engine::imageio::open_image(f)
                .with_context(|| format!("reading the segment mask {}", f.display()))?
                .to_luma8();
            if (img.width() as usize, img.height() as usize) != (width, height) {
                bail!(
                    "{}: mask is {}x{}, the scene is {width}x{height}",
                    f.display(),
                    img.width(),
                    img.height()
                );
            }
            Ok(BitMask::from_gray(&img))
        })
        .collect()
}

fn read_json(path: &Path, width: usize, height: usize) -> anyhow::Result<Vec<BitMask>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the segments file {}", path.display()))?;
    let v: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    let Some(list) = v.get("segments").unwrap_or(&v).as_array() else {
        bail!(
            "{}: expected a JSON list of COCO RLEs {{size, counts}} (or of objects with a `segmentation`)",
            path.display()
        );
    };
    list.iter()
        .enumerate()
        .map(|(i, item)| {
            let seg = item.get("segmentation").unwrap_or(item);
            decode_segmentation(Some(seg), height, width)
                .map_err(|m| anyhow::anyhow!("{}: segment [{i}]: {m}", path.display()))
        })
        .collect()
}
