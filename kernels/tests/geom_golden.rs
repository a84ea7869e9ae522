//! Boxes (torchvision) and rotated rectangles (shapely) parity, fixtures
//! from tools/parity/kernels_geom.py.

// Test and bench helpers may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod geom_common;

use geom_common::{f64s, fixture, map, unhex, us, usizes};
use serde_json::Value;
use tog_kernels::boxes::{batched_nms, box_iou, nms, BoxCoord};
use tog_kernels::rotated::{intersection_area, rotated_iou, rotated_nms};
use tog_kernels::RotatedRect;

fn boxes<T: BoxCoord>(v: &Value, cast: fn(f64) -> T) -> Vec<[T; 4]> {
    map(v, |b| {
        let b = f64s(b);
        [cast(b[0]), cast(b[1]), cast(b[2]), cast(b[3])]
    })
}

fn check_boxes<T: BoxCoord>(f: &Value, cast: fn(f64) -> T) -> (usize, usize) {
    let a = boxes(&f["a"], cast);
    let b = boxes(&f["b"], cast);
    let want: Vec<f64> = f["iou"].as_array().unwrap().iter().flat_map(f64s).collect();
    let got = box_iou(&a, &b).unwrap();
    assert_eq!(got.len(), want.len());
    for (k, (g, e)) in got.iter().zip(&want).enumerate() {
        assert!(
            (g.to_f64() - e).abs() <= 1e-9,
            "box_iou entry {k}: {g:?} vs {e}"
        );
    }
    let mut kept = 0;
    let cases = f["nms"].as_array().unwrap();
    for (ci, c) in cases.iter().enumerate() {
        let bx = boxes(&c["boxes"], cast);
        let sc: Vec<T> = f64s(&c["scores"]).into_iter().map(cast).collect();
        let cls: Vec<i64> = map(&c["classes"], |v| v.as_i64().unwrap());
        let thr = c["thr"].as_f64().unwrap();
        let keep = nms(&bx, &sc, thr).unwrap();
        assert_eq!(keep, usizes(&c["keep"]), "nms case {ci}");
        let bkeep = batched_nms(&bx, &sc, &cls, thr).unwrap();
        let want = usizes(&c["batched_keep"]);
        if c["batched_order_exact"].as_bool().unwrap() {
            assert_eq!(bkeep, want, "batched_nms case {ci}");
        } else {
            // torchvision's per-class path sorts the result unstably: same
            // set, scores non-increasing.
            let (mut a, mut b) = (bkeep.clone(), want.clone());
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "batched_nms case {ci} (set)");
            assert!(bkeep.windows(2).all(|w| sc[w[0]] >= sc[w[1]]));
        }
        kept += keep.len() + bkeep.len();
    }
    (want.len(), kept)
}

#[test]
fn boxes_match_torchvision_f32() {
    let f = fixture("boxes");
    let (n, kept) = check_boxes::<f32>(&f["f32"], |v| v as f32);
    assert!(n >= 400 && kept > 100);
}

#[test]
fn boxes_match_torchvision_f64() {
    let f = fixture("boxes");
    let (n, kept) = check_boxes::<f64>(&f["f64"], |v| v);
    assert!(n >= 400 && kept > 100);
}

fn rect(v: &Value) -> RotatedRect {
    let r = f64s(v);
    RotatedRect::new(r[0], r[1], r[2], r[3], r[4])
}

#[test]
fn rotated_iou_matches_shapely() {
    let f = fixture("rotated");
    let pairs = f["pairs"].as_array().unwrap();
    assert!(pairs.len() > 300);
    let mut nonzero = 0;
    for (i, p) in pairs.iter().enumerate() {
        let (a, b) = (rect(&p["a"]), rect(&p["b"]));
        let inter = intersection_area(&a, &b).unwrap();
        let iou = rotated_iou(&a, &b).unwrap();
        let (wi, wu) = (p["inter"].as_f64().unwrap(), p["iou"].as_f64().unwrap());
        let tol = 1e-9 * (1.0 + wi);
        assert!(
            (inter - wi).abs() <= tol,
            "pair {i} ({}): inter {inter} vs {wi}",
            p["note"]
        );
        assert!(
            (iou - wu).abs() <= 1e-9,
            "pair {i} ({}): iou {iou} vs {wu}",
            p["note"]
        );
        // Symmetric.
        assert!((rotated_iou(&b, &a).unwrap() - iou).abs() <= 1e-12);
        nonzero += (wu > 0.0) as usize;
    }
    assert!(nonzero > 100);
}

#[test]
fn rotated_nms_matches_shapely_greedy() {
    let f = fixture("rotated");
    for (ci, c) in f["nms"].as_array().unwrap().iter().enumerate() {
        let rects: Vec<RotatedRect> = c["rects"].as_array().unwrap().iter().map(rect).collect();
        let scores = f64s(&c["scores"]);
        let keep = rotated_nms(&rects, &scores, c["thr"].as_f64().unwrap()).unwrap();
        assert_eq!(keep, usizes(&c["keep"]), "rotated nms case {ci}");
    }
}

#[test]
fn rasterisation_matches_shapely_pixel_centres() {
    let f = fixture("rotated");
    for (ci, c) in f["raster"].as_array().unwrap().iter().enumerate() {
        let (h, w) = (us(&c["h"]), us(&c["w"]));
        let want = unhex(h, w, c["mask"].as_str().unwrap());
        let got = rect(&c["rect"]).rasterize(w, h).unwrap();
        assert_eq!(
            got,
            want,
            "raster case {ci}: area {} vs {}",
            got.area(),
            want.area()
        );
    }
}
