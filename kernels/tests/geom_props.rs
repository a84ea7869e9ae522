//! Properties and defined edge values of boxes and rotated rectangles.

// Test and bench helpers may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use std::f64::consts::PI;
use tog_kernels::boxes::{batched_nms, box_iou, iou, nms};
use tog_kernels::rotated::{
    angle_diff, intersection_area, rotated_iou, rotated_iou_matrix, rotated_iou_pairs, rotated_nms,
};
use tog_kernels::{BitMask, RotatedRect};

fn rect_strategy() -> impl Strategy<Value = RotatedRect> {
    (
        0.0..100.0f64,
        0.0..100.0f64,
        0.5..40.0f64,
        0.5..40.0f64,
        -7.0..7.0f64,
    )
        .prop_map(|(cx, cy, w, h, t)| RotatedRect::new(cx, cy, w, h, t))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn rotated_iou_properties(a in rect_strategy(), b in rect_strategy()) {
        let i = rotated_iou(&a, &b).unwrap();
        prop_assert!((0.0..=1.0).contains(&i));
        prop_assert!((i - rotated_iou(&b, &a).unwrap()).abs() < 1e-12);
        prop_assert!((rotated_iou(&a, &a).unwrap() - 1.0).abs() < 1e-12);
        // Invariant under a half turn and under swapping sides with a quarter turn.
        let a2 = RotatedRect::new(a.cx, a.cy, a.w, a.h, a.theta + PI);
        let a3 = RotatedRect::new(a.cx, a.cy, a.h, a.w, a.theta + PI / 2.0);
        prop_assert!((rotated_iou(&a2, &b).unwrap() - i).abs() < 1e-9);
        prop_assert!((rotated_iou(&a3, &b).unwrap() - i).abs() < 1e-9);
        let inter = intersection_area(&a, &b).unwrap();
        prop_assert!(inter <= a.area().min(b.area()) * (1.0 + 1e-12));
    }

    #[test]
    fn corners_are_the_rectangle(a in rect_strategy()) {
        let c = a.corners();
        let d = |p: [f64; 2], q: [f64; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        prop_assert!((d(c[0], c[1]) - a.w).abs() < 1e-9);
        prop_assert!((d(c[1], c[2]) - a.h).abs() < 1e-9);
        let mut s = 0.0;
        for i in 0..4 {
            let (p, q) = (c[i], c[(i + 1) % 4]);
            s += p[0] * q[1] - p[1] * q[0];
        }
        prop_assert!((s / 2.0 - a.area()).abs() < 1e-9 * (1.0 + a.area()));
    }

    #[test]
    fn rasterise_equals_per_pixel_test(a in rect_strategy(), w in 0usize..120, h in 0usize..120) {
        let m = a.rasterize(w, h).unwrap();
        let want = BitMask::from_fn(w, h, |x, y| a.contains(x as f64 + 0.5, y as f64 + 0.5));
        prop_assert_eq!(m, want);
    }

    #[test]
    fn angle_diff_properties(a in -20.0..20.0f64, b in -20.0..20.0f64, k in -3i32..3) {
        let d = angle_diff(a, b);
        prop_assert!((0.0..=PI / 2.0).contains(&d));
        prop_assert!((angle_diff(a + k as f64 * PI, b) - d).abs() < 1e-9);
        prop_assert!((angle_diff(b, a) - d).abs() < 1e-12);
    }
}

#[test]
fn angle_diff_values() {
    assert!((angle_diff(0.1, PI - 0.1) - 0.2).abs() < 1e-12);
    assert!((angle_diff(0.0, PI / 2.0) - PI / 2.0).abs() < 1e-12);
    assert_eq!(
        angle_diff(1.0, 1.0 + 2.0 * PI),
        0.0f64.max(angle_diff(1.0, 1.0 + 2.0 * PI))
    );
    assert!(angle_diff(1.0, 1.0 + 2.0 * PI) < 1e-12);
    assert!(angle_diff(f64::NAN, 0.0).is_nan());
}

#[test]
fn rotated_defined_values_and_errors() {
    let a = RotatedRect::new(5.0, 5.0, 4.0, 2.0, 0.3);
    let zero = RotatedRect::new(5.0, 5.0, 0.0, 2.0, 0.3);
    assert_eq!(rotated_iou(&a, &zero).unwrap(), 0.0);
    assert_eq!(rotated_iou(&zero, &zero).unwrap(), 0.0);
    assert_eq!(zero.rasterize(10, 10).unwrap().area(), 0);
    for bad in [
        RotatedRect::new(f64::NAN, 5.0, 4.0, 2.0, 0.3),
        RotatedRect::new(5.0, 5.0, f64::INFINITY, 2.0, 0.3),
        RotatedRect::new(5.0, 5.0, -1.0, 2.0, 0.3),
        RotatedRect::new(5.0, 5.0, 1.0, 2.0, f64::NAN),
    ] {
        assert!(rotated_iou(&a, &bad).is_err());
        assert!(bad.rasterize(4, 4).is_err());
        assert!(rotated_nms(&[a, bad], &[1.0, 0.5], 0.5).is_err());
    }
    assert!(rotated_nms(&[a], &[f64::NAN], 0.5).is_err());
    assert!(rotated_nms(&[a], &[], 0.5).is_err());
    assert!(rotated_nms(&[], &[], 0.5).unwrap().is_empty());
    assert!(rotated_iou_pairs(&[a], &[]).is_err());
    assert_eq!(
        rotated_iou_matrix(&[a, zero], &[a]).unwrap(),
        vec![1.0, 0.0]
    );
    // Axis-aligned: hand-derived 1×2 overlap of a 2×2 and a 2×2 shifted by 1.
    let p = RotatedRect::new(1.0, 1.0, 2.0, 2.0, 0.0);
    let q = RotatedRect::new(2.0, 1.0, 2.0, 2.0, 0.0);
    assert!((rotated_iou(&p, &q).unwrap() - 2.0 / 6.0).abs() < 1e-12);
    // x, y in [0, 3]: centres 0.5, 1.5, 2.5 inside.
    let r = RotatedRect::new(1.5, 1.5, 3.0, 3.0, 0.0)
        .rasterize(5, 5)
        .unwrap();
    assert_eq!(r.area(), 9);
    // x, y in [0.5, 3.5]: centres 0.5 and 3.5 lie on the closed boundary.
    assert_eq!(
        RotatedRect::new(2.0, 2.0, 3.0, 3.0, 0.0)
            .rasterize(5, 5)
            .unwrap()
            .area(),
        16
    );
    assert_eq!(
        r.bbox().map(|b| (b.x0, b.y0, b.x1, b.y1)),
        Some((0, 0, 3, 3))
    );
    // Corner order for θ = 0: TL, TR, BR, BL.
    assert_eq!(
        RotatedRect::new(2.0, 3.0, 2.0, 4.0, 0.0).corners(),
        [[1.0, 1.0], [3.0, 1.0], [3.0, 5.0], [1.0, 5.0]]
    );
}

#[test]
fn large_pairs_parallel_path_matches_serial() {
    let rs: Vec<RotatedRect> = (0..5000)
        .map(|i| {
            let f = i as f64;
            RotatedRect::new(
                (f * 7.3) % 100.0,
                (f * 3.1) % 100.0,
                5.0 + f % 20.0,
                3.0 + f % 13.0,
                f,
            )
        })
        .collect();
    let shifted: Vec<RotatedRect> = rs
        .iter()
        .map(|r| RotatedRect::new(r.cx + 2.0, r.cy, r.w, r.h, r.theta + 0.2))
        .collect();
    let par = rotated_iou_pairs(&rs, &shifted).unwrap();
    for (i, v) in par.iter().enumerate() {
        assert_eq!(*v, rotated_iou(&rs[i], &shifted[i]).unwrap());
    }
}

#[test]
fn box_defined_values_and_errors() {
    let a = [0.0f64, 0.0, 2.0, 2.0];
    let b = [1.0f64, 0.0, 3.0, 2.0];
    assert!((iou(&a, &b) - 1.0 / 3.0).abs() < 1e-15);
    let z = [1.0f64, 1.0, 1.0, 1.0];
    assert_eq!(box_iou(&[z], &[z]).unwrap(), vec![0.0]); // torchvision: NaN
    assert!(box_iou(&[[0.0, f64::NAN, 1.0, 1.0]], &[a]).is_err());
    assert!(nms(&[a, b], &[1.0, f64::NAN], 0.5).is_err());
    assert!(nms(&[a, b], &[1.0], 0.5).is_err());
    assert!(nms::<f32>(&[], &[], 0.5).unwrap().is_empty());
    assert!(batched_nms(&[a], &[1.0], &[], 0.5).is_err());
    // Ties keep index order; IoU 1/3 > 0.3 suppresses, 1/3 > 0.5 does not.
    assert_eq!(nms(&[a, b], &[0.5, 0.5], 0.3).unwrap(), vec![0]);
    assert_eq!(nms(&[a, b], &[0.5, 0.5], 0.5).unwrap(), vec![0, 1]);
    assert_eq!(
        batched_nms(&[a, b], &[0.4, 0.5], &[0, 1], 0.3).unwrap(),
        vec![1, 0]
    );
    // Zero-area boxes are never suppressed (0/0 is NaN in torchvision).
    assert_eq!(nms(&[z, z], &[0.9, 0.8], 0.0).unwrap(), vec![0, 1]);
}
