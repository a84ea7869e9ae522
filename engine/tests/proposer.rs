//! The antipodal proposer on synthetic shapes; jaw axes checked geometrically.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::f64::consts::PI;

use tog_engine::proposer::nms::{nms, rotated_iou};
use tog_engine::proposer::{propose_antipodal, AntipodalConfig};
use tog_engine::types::Grasp;
use tog_kernels::BitMask;

const W: usize = 320;
const H: usize = 240;

/// Angle between two undirected axes, in degrees (0..=90).
fn axis_diff_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d).to_degrees()
}

/// A bar of length `len` and thickness `t` centred at (cx, cy) with its long axis at `phi`.
fn bar(cx: f64, cy: f64, len: f64, t: f64, phi: f64) -> BitMask {
    let (s, c) = phi.sin_cos();
    BitMask::from_fn(W, H, |x, y| {
        let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
        let (a, b) = (dx * c + dy * s, -dx * s + dy * c);
        a.abs() <= len / 2.0 && b.abs() <= t / 2.0
    })
}

fn annulus(cx: f64, cy: f64, r_in: f64, r_out: f64) -> BitMask {
    BitMask::from_fn(W, H, |x, y| {
        let r = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
        r >= r_in && r <= r_out
    })
}

fn check_basic(grasps: &[Grasp], mask: &BitMask, cfg: &AntipodalConfig) {
    assert!(!grasps.is_empty());
    for g in grasps {
        assert!((-PI / 2.0..PI / 2.0).contains(&g.theta_rad), "{g:?}");
        assert!(g.w >= cfg.min_width_px && g.w <= cfg.max_width_px, "{g:?}");
        assert_eq!(g.h, cfg.finger_height_px);
        assert!((0.0..=1.0).contains(&g.score), "{g:?}");
        assert!(
            mask.get(g.cx as usize, g.cy as usize),
            "centre on the object: {g:?}"
        );
    }
    for w in grasps.windows(2) {
        assert!(w[0].score >= w[1].score, "sorted by score");
    }
}

#[test]
fn bar_is_grasped_across_its_long_axis() {
    let cfg = AntipodalConfig::default();
    for phi_deg in [0.0f64, 30.0, 90.0, 135.0] {
        let phi = phi_deg.to_radians();
        let m = bar(160.0, 120.0, 160.0, 24.0, phi);
        let gs = propose_antipodal(&m, &[], &cfg).unwrap();
        check_basic(&gs, &m, &cfg);
        for g in &gs {
            let d = axis_diff_deg(g.theta_rad, phi);
            assert!(
                d > 90.0 - 12.0,
                "phi {phi_deg}: jaw axis {:.1}° off the long axis: {g:?}",
                d
            );
            // Opening = thickness (24) + 2·clearance, within a pixel or two of rasterisation.
            assert!((g.w - (24.0 + 2.0 * cfg.clearance_px)).abs() < 4.0, "{g:?}");
        }
        // The best grasp is near the bar's middle (centre term).
        let best = &gs[0];
        assert!(
            ((best.cx - 160.0).powi(2) + (best.cy - 120.0).powi(2)).sqrt() < 25.0,
            "{best:?}"
        );
    }
}

#[test]
fn l_shape_arms_are_grasped_across_each_arm() {
    let cfg = AntipodalConfig::default();
    // Horizontal arm x∈[60,220), y∈[150,174); vertical arm x∈[60,84), y∈[30,174).
    let m = BitMask::from_fn(W, H, |x, y| {
        (60..220).contains(&x) && (150..174).contains(&y)
            || (60..84).contains(&x) && (30..174).contains(&y)
    });
    let gs = propose_antipodal(&m, &[], &cfg).unwrap();
    check_basic(&gs, &m, &cfg);
    let (mut horizontal, mut vertical) = (0, 0);
    for g in &gs {
        let in_corner = g.cx < 84.0 + 12.0 && g.cy > 150.0 - 12.0;
        if in_corner {
            continue; // the corner square belongs to both arms
        }
        if g.cy >= 150.0 {
            assert!(
                axis_diff_deg(g.theta_rad, PI / 2.0) < 12.0,
                "horizontal arm, vertical jaws: {g:?}"
            );
            horizontal += 1;
        } else {
            assert!(g.cx < 84.0, "{g:?}");
            assert!(
                axis_diff_deg(g.theta_rad, 0.0) < 12.0,
                "vertical arm, horizontal jaws: {g:?}"
            );
            vertical += 1;
        }
    }
    assert!(horizontal > 0 && vertical > 0, "{horizontal} / {vertical}");
}

#[test]
fn ring_is_grasped_across_the_rim_not_the_hole() {
    let cfg = AntipodalConfig::default();
    let (cx, cy, r_in, r_out) = (160.0, 120.0, 40.0, 60.0);
    let m = annulus(cx, cy, r_in, r_out);
    let gs = propose_antipodal(&m, &[], &cfg).unwrap();
    check_basic(&gs, &m, &cfg);
    for g in &gs {
        let r = ((g.cx - cx).powi(2) + (g.cy - cy).powi(2)).sqrt();
        assert!(
            r > r_in - 1.0 && r < r_out + 1.0,
            "centre on the rim: {g:?}"
        );
        let radial = (g.cy - cy).atan2(g.cx - cx);
        assert!(
            axis_diff_deg(g.theta_rad, radial) < 15.0,
            "jaw axis radial: {g:?}"
        );
        assert!(g.w < 2.0 * r_in, "never across the hole: {g:?}");
    }
    // Grasps all around the ring (every quadrant).
    let mut quadrants = [false; 4];
    for g in &gs {
        let q = ((g.cy - cy).atan2(g.cx - cx) + PI) / (PI / 2.0);
        quadrants[(q as usize).min(3)] = true;
    }
    assert_eq!(quadrants, [true; 4]);
}

#[test]
fn mug_handle_has_grasps() {
    let cfg = AntipodalConfig::default();
    // Body: disc r = 45 at (140, 120); handle: half annulus (r 14..26) at (185, 120), right half.
    let (hx, hy) = (185.0, 120.0);
    let m = BitMask::from_fn(W, H, |x, y| {
        let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
        let body = (px - 140.0).powi(2) + (py - 120.0).powi(2) <= 45.0f64.powi(2);
        let r = ((px - hx).powi(2) + (py - hy).powi(2)).sqrt();
        body || ((14.0..=26.0).contains(&r) && px >= hx)
    });
    let gs = propose_antipodal(&m, &[], &cfg).unwrap();
    check_basic(&gs, &m, &cfg);
    let handle: Vec<&Grasp> = gs.iter().filter(|g| g.cx > 140.0 + 45.0 + 2.0).collect();
    assert!(!handle.is_empty(), "grasps on the handle");
    for g in handle {
        let radial = (g.cy - hy).atan2(g.cx - hx);
        assert!(
            axis_diff_deg(g.theta_rad, radial) < 20.0,
            "across the handle's rim: {g:?}"
        );
        assert!(g.w < 12.0 + 2.0 * cfg.clearance_px + 6.0, "{g:?}");
    }
}

#[test]
fn fingers_avoid_other_segments() {
    let cfg = AntipodalConfig::default();
    let m = bar(160.0, 120.0, 160.0, 24.0, 0.0);
    // An obstacle touching the bar's top edge over x∈[100,160).
    let obstacle = BitMask::from_fn(W, H, |x, y| {
        (100..160).contains(&x) && (96..107).contains(&y)
    });
    let free = propose_antipodal(&m, &[], &cfg).unwrap();
    let gs = propose_antipodal(&m, &[&obstacle], &cfg).unwrap();
    assert!(free.iter().any(|g| (100.0..160.0).contains(&g.cx)));
    assert!(!gs.is_empty());
    for g in &gs {
        // A vertical jaw at column cx with finger half-width h/2 must not reach x∈[100,160).
        let (x0, x1) = (g.cx - g.h / 2.0, g.cx + g.h / 2.0);
        assert!(
            x1 <= 100.5 || x0 >= 159.5,
            "finger overlaps the obstacle: {g:?}"
        );
    }
}

#[test]
fn width_limits_and_determinism() {
    let m = bar(160.0, 120.0, 160.0, 24.0, 0.0);
    let narrow = AntipodalConfig {
        max_width_px: 20.0,
        ..Default::default()
    };
    assert!(
        propose_antipodal(&m, &[], &narrow).unwrap().is_empty(),
        "24-px bar needs > 20 px"
    );
    let cfg = AntipodalConfig::default();
    assert_eq!(
        propose_antipodal(&m, &[], &cfg).unwrap(),
        propose_antipodal(&m, &[], &cfg).unwrap()
    );
    assert!(propose_antipodal(&BitMask::new(W, H), &[], &cfg)
        .unwrap()
        .is_empty());
    assert!(propose_antipodal(&m, &[&BitMask::new(5, 5)], &cfg).is_err());
}

#[test]
fn rotated_iou_and_nms_by_hand() {
    let a = Grasp {
        cx: 10.0,
        cy: 10.0,
        w: 10.0,
        h: 4.0,
        theta_rad: 0.0,
        score: 0.9,
    };
    assert!((rotated_iou(&a, &a).unwrap() - 1.0).abs() < 1e-12);
    // Shifted by half the width: intersection 5×4 = 20, union 60.
    let b = Grasp { cx: 15.0, ..a };
    assert!((rotated_iou(&a, &b).unwrap() - 20.0 / 60.0).abs() < 1e-12);
    // Crossed at 90°: intersection 4×4 = 16, union 40 + 40 − 16 = 64.
    let c = Grasp {
        theta_rad: PI / 2.0 - 1e-12,
        ..a
    };
    assert!((rotated_iou(&a, &c).unwrap() - 16.0 / 64.0).abs() < 1e-9);
    let far = Grasp {
        cx: 100.0,
        score: 0.1,
        ..a
    };
    assert_eq!(rotated_iou(&a, &far).unwrap(), 0.0);
    let lower = Grasp { score: 0.5, ..b };
    // IoU(a, lower) = 1/3: kept above that threshold, suppressed below it.
    assert_eq!(nms(&[lower, a, far], 0.4).unwrap(), vec![1, 0, 2]);
    assert_eq!(nms(&[lower, a, far], 0.3).unwrap(), vec![1, 2]);
}
