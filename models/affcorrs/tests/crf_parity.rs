//! Dense CRF parity: vs pydensecrf2 1.1 (fixtures by `tools/parity/crf.py`),
//! vs the exact O(N²) mean field, and degenerate inputs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use candle_core::{DType, Tensor};
use std::collections::HashMap;
use tog_affcorrs::crf::{
    affcorrs_params, argmax_labels, Compatibility, DenseCrf2d, Normalization, Permutohedral,
};
use tog_testkit::{fixture_path, load_fixture};

fn f32s(t: &HashMap<String, Tensor>, k: &str) -> Vec<f32> {
    t[k].flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn iou(a: &[u32], b: &[u32], label: u32) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x == label, y == label);
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

fn diff_stats(a: &[f32], b: &[f32]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let mut sum = 0.0f64;
    let mut max = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        let d = (*x as f64 - *y as f64).abs();
        sum += d;
        max = max.max(d);
    }
    (sum / a.len() as f64, max)
}

struct Case {
    width: usize,
    height: usize,
    image: Vec<u8>,
    unary: Vec<f32>,
    t: HashMap<String, Tensor>,
}

fn load(name: &'static str) -> Case {
    let t = load_fixture(fixture_path(&format!("crf/{name}.safetensors")));
    let dims = t["image"].dims().to_vec();
    let (height, width) = (dims[0], dims[1]);
    let image = t["image"]
        .to_dtype(DType::U8)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<u8>()
        .unwrap();
    let unary = f32s(&t, "unary");
    Case {
        width,
        height,
        image,
        unary,
        t,
    }
}

const CASES: [&str; 3] = ["shapes_64x48", "shapes_95x79", "texture_128x96"];

fn single_kernel(c: &Case, gauss: bool) -> DenseCrf2d {
    let mut crf = DenseCrf2d::new(c.width, c.height, 2).unwrap();
    crf.set_unary_energy(&c.unary).unwrap();
    if gauss {
        crf.add_pairwise_gaussian(
            3.0,
            3.0,
            Compatibility::Potts(40.0),
            Normalization::Symmetric,
        )
        .unwrap();
    } else {
        crf.add_pairwise_bilateral(
            5.0,
            5.0,
            [13.0; 3],
            &c.image,
            Compatibility::Potts(25.0),
            Normalization::Symmetric,
        )
        .unwrap();
    }
    crf
}

#[test]
fn one_iteration_single_kernel_matches_pydensecrf() {
    // One mean-field step with one kernel isolates the lattice filter and
    // its normalization from the dynamics of ten steps.
    for name in CASES {
        let c = load(name);
        let n = c.width * c.height;
        for (gauss, key) in [(true, "q1_gauss"), (false, "q1_bilateral")] {
            let q = single_kernel(&c, gauss).inference(1).unwrap();
            let (mean, max) = diff_stats(&q[n..], &f32s(&c.t, key));
            println!("{name} {key}: mean |ΔQ| {mean:.3e}, max {max:.3e}");
            assert!(max < 1e-4, "{name} {key}: max |ΔQ| {max}");
        }
    }
}

#[test]
fn affcorrs_crf_matches_pydensecrf() {
    for name in CASES {
        let c = load(name);
        let crf = DenseCrf2d::affcorrs(c.width, c.height, 2, &c.unary, &c.image).unwrap();
        let q = crf.inference(affcorrs_params::ITERATIONS).unwrap();
        let reference = f32s(&c.t, "q");
        let (mean, max) = diff_stats(&q, &reference);
        let ours = argmax_labels(&q, 2);
        let theirs = argmax_labels(&reference, 2);
        let iou_part = iou(&ours, &theirs, 1);
        let differing = ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
        println!(
            "{name}: mean |ΔQ| {mean:.3e}, max |ΔQ| {max:.3e}, argmax IoU (label 1) {iou_part:.5}, {differing} pixels differ"
        );
        assert!(iou_part >= 0.98, "{name}: IoU {iou_part}");
        // Bit-identical on x86-64 Linux; the bound leaves room for another
        // libm's expf (1 ulp) amplified by ten strongly coupled steps.
        assert!(
            mean < 1e-5 && max < 1e-3,
            "{name}: mean |ΔQ| {mean}, max {max}"
        );
    }
}

/// A small synthetic scene: two flat regions with noise, and an AffCorrs-like
/// unary (part score vs the constant 0.0625).
fn small_scene(w: usize, h: usize, seed: u64) -> (Vec<u8>, Vec<f32>) {
    let mut s = seed;
    let mut rnd = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 33) as f32) / (1u64 << 31) as f32
    };
    let mut img = vec![0u8; w * h * 3];
    let mut unary = vec![0.0f32; 2 * w * h];
    for y in 0..h {
        for x in 0..w {
            let inside = (x as f32 - w as f32 * 0.4).powi(2) + (y as f32 - h as f32 * 0.5).powi(2)
                < (w.min(h) as f32 * 0.3).powi(2);
            let base = if inside {
                [190.0, 70.0, 60.0]
            } else {
                [60.0, 110.0, 150.0]
            };
            for c in 0..3 {
                img[(y * w + x) * 3 + c] = (base[c] + 30.0 * (rnd() - 0.5)).clamp(0.0, 255.0) as u8;
            }
            let i = y * w + x;
            unary[i] = if inside {
                0.05 + 0.35 * rnd()
            } else {
                0.08 * rnd()
            };
            unary[w * h + i] = 0.0625;
        }
    }
    (img, unary)
}

#[test]
fn lattice_mean_field_close_to_exact() {
    // The permutohedral lattice approximates the Gaussian (Adams et al.
    // report a few % error on the kernel); after ten mean-field steps at
    // AffCorrs's weights we require mean |ΔQ| ≤ 0.02 and argmax IoU ≥ 0.95.
    for (w, h, seed) in [(24, 18, 1u64), (32, 24, 2), (40, 30, 3)] {
        let (img, unary) = small_scene(w, h, seed);
        let crf = DenseCrf2d::affcorrs(w, h, 2, &unary, &img).unwrap();
        let lat = crf.inference(10).unwrap();
        let exact = crf.inference_exact(10).unwrap();
        let (mean, max) = diff_stats(&lat, &exact);
        let i = iou(&argmax_labels(&lat, 2), &argmax_labels(&exact, 2), 1);
        println!("{w}x{h}: lattice vs exact mean field: mean |ΔQ| {mean:.3e}, max {max:.3e}, argmax IoU {i:.4}");
        assert!(mean <= 0.02, "{w}x{h}: mean |ΔQ| {mean}");
        assert!(i >= 0.95, "{w}x{h}: IoU {i}");

        // One step, Gaussian kernel alone, weaker weight: the filter itself.
        let mut one = DenseCrf2d::new(w, h, 2).unwrap();
        one.set_unary_energy(&unary).unwrap();
        one.add_pairwise_gaussian(
            3.0,
            3.0,
            Compatibility::Potts(1.0),
            Normalization::Symmetric,
        )
        .unwrap();
        let (mean1, max1) =
            diff_stats(&one.inference(1).unwrap(), &one.inference_exact(1).unwrap());
        println!(
            "{w}x{h}: Gaussian kernel, 1 step, weight 1: mean |ΔQ| {mean1:.3e}, max {max1:.3e}"
        );
        assert!(max1 <= 0.05, "{w}x{h}: max |ΔQ| {max1}");
    }
}

fn assert_defined(q: &[f32], n: usize, labels: usize) {
    assert_eq!(q.len(), n * labels);
    assert!(q.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    for i in 0..n {
        let s: f32 = (0..labels).map(|l| q[l * n + i]).sum();
        assert!((s - 1.0).abs() < 1e-5, "pixel {i} sums to {s}");
    }
}

#[test]
fn degenerate_inputs_give_defined_marginals() {
    // Uniform image.
    let (w, h) = (20, 15);
    let img = vec![128u8; w * h * 3];
    let (_, unary) = small_scene(w, h, 9);
    let q = DenseCrf2d::affcorrs(w, h, 2, &unary, &img)
        .unwrap()
        .inference(10)
        .unwrap();
    assert_defined(&q, w * h, 2);

    // 1×1 image.
    let q = DenseCrf2d::affcorrs(1, 1, 2, &[0.3, 0.0625], &[10, 20, 30])
        .unwrap()
        .inference(10)
        .unwrap();
    assert_defined(&q, 1, 2);
    assert!(q[1] > q[0], "lower energy must win on a lone pixel: {q:?}");

    // All-equal unaries → exactly uniform marginals (symmetric labels).
    let (img, _) = small_scene(w, h, 4);
    let q = DenseCrf2d::affcorrs(w, h, 3, &vec![0.5; 3 * w * h], &img)
        .unwrap()
        .inference(10)
        .unwrap();
    assert_defined(&q, w * h, 3);
    assert!(q.iter().all(|v| (v - 1.0 / 3.0).abs() < 1e-6));

    // A single row and a single column; no unary set; zero iterations.
    for (w, h) in [(17, 1), (1, 13)] {
        let img = vec![200u8; w * h * 3];
        let mut crf = DenseCrf2d::new(w, h, 2).unwrap();
        crf.add_pairwise_bilateral(
            5.0,
            5.0,
            [13.0; 3],
            &img,
            Compatibility::Potts(25.0),
            Normalization::Symmetric,
        )
        .unwrap();
        assert_defined(&crf.inference(10).unwrap(), w * h, 2);
        assert_defined(&crf.inference(0).unwrap(), w * h, 2);
    }

    // Huge energies do not overflow the softmax.
    let q = DenseCrf2d::affcorrs(1, 1, 2, &[1e30, -1e30], &[0, 0, 0])
        .unwrap()
        .inference(3)
        .unwrap();
    assert_defined(&q, 1, 2);

    // Invalid inputs are errors, not panics.
    assert!(DenseCrf2d::new(0, 5, 2).is_err());
    assert!(DenseCrf2d::new(5, 5, 0).is_err());
    let mut crf = DenseCrf2d::new(2, 2, 2).unwrap();
    assert!(crf.set_unary_energy(&[0.0; 7]).is_err());
    assert!(crf
        .set_unary_energy(&[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        .is_err());
    assert!(crf
        .add_pairwise_gaussian(
            0.0,
            3.0,
            Compatibility::Potts(1.0),
            Normalization::Symmetric
        )
        .is_err());
    assert!(crf
        .add_pairwise_bilateral(
            5.0,
            5.0,
            [13.0; 3],
            &[0; 5],
            Compatibility::Potts(1.0),
            Normalization::Symmetric
        )
        .is_err());
    assert!(Permutohedral::new(&[1.0, f32::INFINITY], 2).is_err());
    assert!(Permutohedral::new(&[], 2).is_err());
    let big = DenseCrf2d::new(100, 100, 2).unwrap();
    assert!(big.inference_exact(1).is_err());
}

#[test]
fn inference_is_deterministic_across_thread_counts() {
    let c = load("texture_128x96");
    let crf = DenseCrf2d::affcorrs(c.width, c.height, 2, &c.unary, &c.image).unwrap();
    let many = crf.inference(10).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let one = pool.install(|| {
        DenseCrf2d::affcorrs(c.width, c.height, 2, &c.unary, &c.image)
            .unwrap()
            .inference(10)
            .unwrap()
    });
    assert!(many
        .iter()
        .zip(&one)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}
