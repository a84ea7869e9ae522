//! Crop/pad offsets and RGB rotation against the real torchvision / PIL
//! (fixture from `tools/parity/engine.py`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use image::RgbImage;
use serde_json::Value;
use tog_engine::pipeline::align::rotate_image;
use tog_engine::pipeline::crop::{CropConfig, CropGeometry, Oversize};
use tog_kernels::PixelBox;

fn fixture() -> Value {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/engine/pil_parity.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn point(v: &Value) -> Option<(i64, i64)> {
    v.as_array()
        .map(|a| (a[0].as_i64().unwrap(), a[1].as_i64().unwrap()))
}

#[test]
fn pad_offsets_match_torchvision() {
    let f = fixture();
    let cases = f["pad"].as_array().unwrap();
    assert_eq!(cases.len(), 8);
    for c in cases {
        let (w, h, ds) = (
            c["w"].as_u64().unwrap() as u32,
            c["h"].as_u64().unwrap() as u32,
            c["ds"].as_u64().unwrap() as u32,
        );
        let cfg = CropConfig {
            pad_side: ds,
            out_side: ds,
            oversize: Oversize::CentreCrop,
        };
        let g = CropGeometry::new(
            PixelBox {
                x0: 0,
                y0: 0,
                x1: w,
                y1: h,
            },
            w,
            h,
            cfg,
        )
        .unwrap();
        assert_eq!(
            (g.side, g.side),
            (
                c["out_w"].as_u64().unwrap() as u32,
                c["out_h"].as_u64().unwrap() as u32
            )
        );
        let place = |x: i64, y: i64| {
            let (u, v) = (x + g.left, y + g.top);
            (u >= 0 && v >= 0 && u < ds as i64 && v < ds as i64).then_some((u, v))
        };
        assert_eq!(place(0, 0), point(&c["first"]), "{c}");
        assert_eq!(place(w as i64 - 1, h as i64 - 1), point(&c["last"]), "{c}");
        assert_eq!(place(w as i64 / 2, h as i64 / 2), point(&c["mid"]), "{c}");
    }
}

#[test]
fn rgb_rotation_matches_pil() {
    let f = fixture();
    let cases = f["rotate"].as_array().unwrap();
    assert_eq!(cases.len(), 27);
    for c in cases {
        let (w, h) = (
            c["w"].as_u64().unwrap() as u32,
            c["h"].as_u64().unwrap() as u32,
        );
        let bytes = |k: &str| -> Vec<u8> {
            c[k].as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect()
        };
        let src = RgbImage::from_raw(w, h, bytes("src")).unwrap();
        let want = RgbImage::from_raw(w, h, bytes("dst")).unwrap();
        let got = rotate_image(&src, c["angle"].as_f64().unwrap()).unwrap();
        let diff = got
            .as_raw()
            .iter()
            .zip(want.as_raw())
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(diff, 0, "{w}x{h} at {}°", c["angle"]);
    }
}
