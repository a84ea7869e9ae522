//! RLE and polygon parity with pycocotools (fixtures from
//! tools/parity/kernels_geom.py).

// Test and bench helpers may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod geom_common;

use geom_common::{f64s, fixture, map, u32s, unhex, us};
use tog_kernels::polygon::{polygon_to_rle, polygons_to_rle};
use tog_kernels::rle::{iou_matrix, merge};
use tog_kernels::Rle;

#[test]
fn encode_decode_string_area_bbox_match_pycocotools() {
    let f = fixture("rle");
    let masks = f["masks"].as_array().unwrap();
    assert!(masks.len() >= 60);
    for (i, c) in masks.iter().enumerate() {
        let (h, w) = (us(&c["h"]), us(&c["w"]));
        let m = unhex(h, w, c["mask"].as_str().unwrap());
        let rle = Rle::encode(&m).unwrap();
        assert_eq!(
            rle.counts(),
            u32s(&c["counts"]).as_slice(),
            "case {i} counts"
        );
        assert_eq!(
            rle.to_compressed(),
            c["string"].as_str().unwrap(),
            "case {i} string"
        );
        assert_eq!(rle.area(), c["area"].as_u64().unwrap(), "case {i} area");
        assert_eq!(rle.area(), m.area(), "case {i} area vs mask");
        assert_eq!(rle.to_bbox().to_vec(), f64s(&c["bbox"]), "case {i} bbox");
        let parsed = Rle::from_compressed(h, w, c["string"].as_str().unwrap()).unwrap();
        assert_eq!(parsed, rle, "case {i} frString");
        assert_eq!(parsed.decode().unwrap(), m, "case {i} decode");
    }
}

#[test]
fn large_masks_round_trip() {
    let f = fixture("rle");
    for (i, c) in f["large"].as_array().unwrap().iter().enumerate() {
        let (h, w) = (us(&c["h"]), us(&c["w"]));
        let s = c["string"].as_str().unwrap();
        let rle = Rle::from_compressed(h, w, s).unwrap();
        assert_eq!(rle.area(), c["area"].as_u64().unwrap(), "large {i} area");
        assert_eq!(rle.to_bbox().to_vec(), f64s(&c["bbox"]), "large {i} bbox");
        let m = rle.decode().unwrap();
        assert_eq!(m.area(), rle.area());
        assert_eq!(
            Rle::encode(&m).unwrap().to_compressed(),
            s,
            "large {i} re-encode"
        );
    }
}

#[test]
fn iou_and_merge_match_pycocotools() {
    let f = fixture("rle");
    let mut n_iou = 0;
    for grp in f["groups"].as_array().unwrap() {
        let (h, w) = (us(&grp["h"]), us(&grp["w"]));
        let rles: Vec<Rle> = map(&grp["strings"], |s| {
            Rle::from_compressed(h, w, s.as_str().unwrap()).unwrap()
        });
        let dt: Vec<Rle> = map(&grp["dt"], |i| rles[us(i)].clone());
        let gt: Vec<Rle> = map(&grp["gt"], |i| rles[us(i)].clone());
        let crowd: Vec<bool> = map(&grp["iscrowd"], |b| b.as_bool().unwrap());
        for (key, flags) in [("iou", crowd.clone()), ("iou_no_crowd", vec![])] {
            let got = iou_matrix(&dt, &gt, &flags).unwrap();
            let want: Vec<f64> = grp[key].as_array().unwrap().iter().flat_map(f64s).collect();
            assert_eq!(got.len(), want.len());
            for (k, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - e).abs() <= 1e-12,
                    "{key} {h}x{w} entry {k}: {g} vs {e}"
                );
                n_iou += 1;
            }
        }
        for mg in grp["merges"].as_array().unwrap() {
            let sel: Vec<Rle> = map(&mg["members"], |i| rles[us(i)].clone());
            let u = merge(&sel, false).unwrap();
            let i = merge(&sel, true).unwrap();
            assert_eq!(
                u.to_compressed(),
                mg["union"].as_str().unwrap(),
                "union {:?}",
                mg["members"]
            );
            assert_eq!(
                i.to_compressed(),
                mg["intersection"].as_str().unwrap(),
                "intersection {:?}",
                mg["members"]
            );
            // Cross-check against pixel arithmetic.
            let mut acc = sel[0].decode().unwrap();
            for r in &sel[1..] {
                acc = acc.or(&r.decode().unwrap()).unwrap();
            }
            assert_eq!(u.decode().unwrap(), acc);
        }
    }
    assert!(n_iou > 200);
}

#[test]
fn polygons_match_pycocotools() {
    let f = fixture("polygon");
    let cases = f["polygons"].as_array().unwrap();
    assert!(cases.len() >= 45);
    for (ci, c) in cases.iter().enumerate() {
        let (h, w) = (us(&c["h"]), us(&c["w"]));
        let polys: Vec<Vec<f64>> = c["polygons"].as_array().unwrap().iter().map(f64s).collect();
        for (pi, (p, want)) in polys.iter().zip(c["each"].as_array().unwrap()).enumerate() {
            let r = polygon_to_rle(p, h, w).unwrap();
            assert_eq!(
                r.to_compressed(),
                want.as_str().unwrap(),
                "case {ci} ({}) part {pi}",
                c["note"]
            );
        }
        let merged = polygons_to_rle(&polys, h, w).unwrap();
        assert_eq!(
            merged.to_compressed(),
            c["merged"].as_str().unwrap(),
            "case {ci} merged"
        );
        assert_eq!(merged.area(), c["area"].as_u64().unwrap(), "case {ci} area");
    }
    for (bi, c) in f["bboxes"].as_array().unwrap().iter().enumerate() {
        let (h, w) = (us(&c["h"]), us(&c["w"]));
        let bb = f64s(&c["bbox"]);
        let r = Rle::from_bbox([bb[0], bb[1], bb[2], bb[3]], h, w).unwrap();
        assert_eq!(
            r.to_compressed(),
            c["string"].as_str().unwrap(),
            "bbox {bi}"
        );
    }
}

#[test]
fn serde_forms() {
    let r: Rle = serde_json::from_str(r#"{"size":[2,3],"counts":[1,2,3]}"#).unwrap();
    assert_eq!(r.counts(), &[1, 2, 3]);
    let s = serde_json::to_string(&r).unwrap();
    assert_eq!(
        s,
        format!(r#"{{"size":[2,3],"counts":"{}"}}"#, r.to_compressed())
    );
    let back: Rle = serde_json::from_str(&s).unwrap();
    assert_eq!(back, r);
    assert!(serde_json::from_str::<Rle>(r#"{"size":[2,3],"counts":[1,2]}"#).is_err());
    assert!(serde_json::from_str::<Rle>(r#"{"size":[2,3],"counts":"\u0001"}"#).is_err());
}
