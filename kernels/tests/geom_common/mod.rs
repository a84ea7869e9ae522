//! Shared helpers of the geometry / RLE golden tests: fixture loading and
//! JSON accessors (fixtures from tools/parity/kernels_geom.py).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use tog_kernels::BitMask;

/// Parses `tests/fixtures/kernels/geom/<name>.json` of the workspace.
pub fn fixture(name: &str) -> Value {
    let p = format!(
        "{}/../tests/fixtures/kernels/geom/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

/// Every element of a JSON array through `f`.
pub fn map<T>(v: &Value, f: impl FnMut(&Value) -> T) -> Vec<T> {
    v.as_array().unwrap().iter().map(f).collect()
}

/// A JSON unsigned integer as usize.
pub fn us(v: &Value) -> usize {
    v.as_u64().unwrap() as usize
}

/// A JSON array of numbers as f64.
pub fn f64s(v: &Value) -> Vec<f64> {
    map(v, |x| x.as_f64().unwrap())
}

/// A JSON array of unsigned integers as usize.
pub fn usizes(v: &Value) -> Vec<usize> {
    map(v, us)
}

/// A JSON array of unsigned integers as u32.
pub fn u32s(v: &Value) -> Vec<u32> {
    map(v, |x| x.as_u64().unwrap() as u32)
}

/// Unpacks `numpy.packbits` hex (MSB first, row-major) into an `h × w` mask.
pub fn unhex(h: usize, w: usize, hex: &str) -> BitMask {
    let bytes: Vec<u8> = (0..hex.len() / 2)
        .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
        .collect();
    let px: Vec<u8> = (0..h * w)
        .map(|i| (bytes[i / 8] >> (7 - i % 8)) & 1)
        .collect();
    BitMask::from_u8(w, h, &px).unwrap()
}
