//! Depth → pose against hand-computed cases.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::f64::consts::{FRAC_1_SQRT_2, PI};

use tog_engine::pose::{grasp_pose, quaternion_from_matrix, DepthMap, Intrinsics};
use tog_engine::types::Grasp;
use tog_engine::EngineError;

const K: Intrinsics = Intrinsics {
    fx: 600.0,
    fy: 500.0,
    ppx: 320.0,
    ppy: 240.0,
};

fn flat(v: u16) -> DepthMap {
    DepthMap::new(640, 480, vec![v; 640 * 480], 0.001).unwrap()
}

fn grasp(theta_rad: f64) -> Grasp {
    Grasp {
        cx: 380.0,
        cy: 290.0,
        w: 60.0,
        h: 20.0,
        theta_rad,
        score: 0.7,
    }
}

fn close(a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
    }
}

#[test]
fn axis_aligned_grasp() {
    let p = grasp_pose(&grasp(0.0), &flat(1000), &K, None, 5).unwrap();
    // X = (380-320)·1/600, Y = (290-240)·1/500, Z = 1000·0.001.
    close(&p.camera.position_m, &[0.1, 0.1, 1.0]);
    close(&p.camera.quaternion_xyzw, &[0.0, 0.0, 0.0, 1.0]);
    close(&p.camera.approach, &[0.0, 0.0, 1.0]);
    close(&p.camera.jaw_axis, &[1.0, 0.0, 0.0]);
    close(&[p.width_m, p.depth_m], &[60.0 / 600.0, 1.0]);
    assert_eq!(p.depth_samples, 25);
    assert!(p.base.is_none());
}

#[test]
fn rotated_grasps() {
    // θ = −π/2: jaw along −y; rotation −90° about z; width uses fy.
    let p = grasp_pose(&grasp(-PI / 2.0), &flat(1000), &K, None, 5).unwrap();
    close(&p.camera.jaw_axis, &[0.0, -1.0, 0.0]);
    close(
        &p.camera.quaternion_xyzw,
        &[0.0, 0.0, -FRAC_1_SQRT_2, FRAC_1_SQRT_2],
    );
    assert!((p.width_m - 60.0 / 500.0).abs() < 1e-12);
    // θ = π/4: half-angle quaternion, width from both focal lengths.
    let p = grasp_pose(&grasp(PI / 4.0), &flat(2000), &K, None, 5).unwrap();
    let (s, c) = (PI / 8.0).sin_cos();
    close(&p.camera.quaternion_xyzw, &[0.0, 0.0, s, c]);
    let expect = ((60.0 * FRAC_1_SQRT_2 * 2.0 / 600.0f64).powi(2)
        + (60.0 * FRAC_1_SQRT_2 * 2.0 / 500.0f64).powi(2))
    .sqrt();
    assert!((p.width_m - expect).abs() < 1e-12);
    close(&p.camera.position_m, &[0.2, 0.2, 2.0]);
}

#[test]
fn robust_depth_is_the_median_of_valid_pixels() {
    let mut d = flat(0);
    let (x, y) = (380usize, 290usize);
    // 5×5 window: 14 × 1000, one outlier 9000, the rest (10) holes.
    let mut k = 0;
    for yy in y - 2..=y + 2 {
        for xx in x - 2..=x + 2 {
            d.data[yy * 640 + xx] = match k {
                0..=13 => 1000,
                14 => 9000,
                _ => 0,
            };
            k += 1;
        }
    }
    assert_eq!(d.robust_depth(x, y, 5).unwrap(), (1.0, 15));
    // Even count: mean of the two middle values.
    let mut e = flat(0);
    for (i, v) in [1000u16, 1010, 1020, 1030].iter().enumerate() {
        e.data[y * 640 + x - 1 + i] = *v;
    }
    let (z, n) = e.robust_depth(x, y, 5).unwrap();
    assert_eq!(n, 4);
    assert!((z - 1.015).abs() < 1e-12);
    // A window of 1 reads the centre only.
    assert!(matches!(
        e.robust_depth(x - 2, y, 1),
        Err(EngineError::MissingDepth { .. })
    ));
    // Clipped at the image corner.
    let c = flat(500);
    assert_eq!(c.robust_depth(0, 0, 5).unwrap(), (0.5, 9));
}

#[test]
fn missing_depth_and_bad_inputs_are_errors() {
    let e = grasp_pose(&grasp(0.0), &flat(0), &K, None, 5).unwrap_err();
    assert!(
        matches!(
            e,
            EngineError::MissingDepth {
                x: 380,
                y: 290,
                window: 5
            }
        ),
        "{e}"
    );
    let off = Grasp {
        cx: 700.0,
        ..grasp(0.0)
    };
    assert!(matches!(
        grasp_pose(&off, &flat(1000), &K, None, 5),
        Err(EngineError::Input(_))
    ));
    let bad_k = Intrinsics { fx: 0.0, ..K };
    assert!(grasp_pose(&grasp(0.0), &flat(1000), &bad_k, None, 5).is_err());
    let nan = Grasp {
        theta_rad: f64::NAN,
        ..grasp(0.0)
    };
    assert!(matches!(
        grasp_pose(&nan, &flat(1000), &K, None, 5),
        Err(EngineError::Input(_))
    ));
    assert!(DepthMap::new(2, 2, vec![0; 3], 0.001).is_err());
    assert!(DepthMap::new(2, 2, vec![0; 4], 0.0).is_err());
    let skew = [
        [1.0, 0.5, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    assert!(grasp_pose(&grasp(0.0), &flat(1000), &K, Some(&skew), 5).is_err());
    let mirror = [
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    assert!(grasp_pose(&grasp(0.0), &flat(1000), &K, Some(&mirror), 5).is_err());
}

#[test]
fn base_frame_pose() {
    // Camera looking straight down from 1.2 m: base ← camera = rot_x(π), t = (0.5, 0, 1.2).
    let t = [
        [1.0, 0.0, 0.0, 0.5],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 1.2],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let p = grasp_pose(&grasp(0.0), &flat(1000), &K, Some(&t), 5).unwrap();
    let b = p.base.unwrap();
    close(&b.position_m, &[0.6, -0.1, 0.2]);
    close(&b.approach, &[0.0, 0.0, -1.0]);
    close(&b.jaw_axis, &[1.0, 0.0, 0.0]);
    close(&b.quaternion_xyzw, &[1.0, 0.0, 0.0, 0.0]);
    // Camera-frame pose unchanged.
    close(&p.camera.position_m, &[0.1, 0.1, 1.0]);
}

#[test]
fn quaternion_of_known_rotations() {
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    close(&quaternion_from_matrix(&id), &[0.0, 0.0, 0.0, 1.0]);
    // 180° about y.
    let ry = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
    close(&quaternion_from_matrix(&ry), &[0.0, 1.0, 0.0, 0.0]);
    // 180° about z.
    let rz = [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
    close(&quaternion_from_matrix(&rz), &[0.0, 0.0, 1.0, 0.0]);
    // 90° about x: q = (sin 45°, 0, 0, cos 45°).
    let rx = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]];
    close(
        &quaternion_from_matrix(&rx),
        &[FRAC_1_SQRT_2, 0.0, 0.0, FRAC_1_SQRT_2],
    );
}
