//! Shared helpers of the mask test files: fixture loading and decoding.
#![allow(dead_code)]

use serde_json::Value;
use tog_kernels::BitMask;

/// Parses `tests/fixtures/kernels/masks/<name>` of the workspace.
pub fn fixture(name: &str) -> Value {
    let path = format!(
        "{}/../tests/fixtures/kernels/masks/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

/// Decodes the generator's row-major alternating run lengths.
pub fn mask(v: &Value) -> BitMask {
    let h = v["h"].as_u64().unwrap() as usize;
    let w = v["w"].as_u64().unwrap() as usize;
    let mut data = Vec::with_capacity(w * h);
    let mut on = false;
    for c in v["counts"].as_array().unwrap() {
        data.extend(std::iter::repeat_n(on as u8, c.as_u64().unwrap() as usize));
        on = !on;
    }
    assert_eq!(data.len(), w * h, "run lengths do not cover the mask");
    BitMask::from_u8(w, h, &data).unwrap()
}

/// Every mask of a JSON array.
pub fn masks(v: &Value) -> Vec<BitMask> {
    v.as_array().unwrap().iter().map(mask).collect()
}

/// A JSON array of numbers as f64.
pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// A JSON array of non-negative integers.
pub fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

/// Pixel-by-pixel reference bounding box and area.
pub fn naive_area_bbox(m: &BitMask) -> (u64, Option<[u32; 4]>) {
    let mut area = 0;
    let mut b: Option<[u32; 4]> = None;
    for y in 0..m.height() {
        for x in 0..m.width() {
            if m.get(x, y) {
                area += 1;
                let (x, y) = (x as u32, y as u32);
                b = Some(match b {
                    None => [x, y, x + 1, y + 1],
                    Some([x0, y0, x1, y1]) => [x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1)],
                });
            }
        }
    }
    (area, b)
}
