//! Dense-CRF timing at AffCorrs's working size (a 256×341 target, 2 labels,
//! 10 mean-field iterations): lattice construction and inference, medians.
//!
//! `cargo run --release -p tog-affcorrs --example crf_bench [-- WIDTH HEIGHT RUNS]`
//! (compare with `tools/parity/crf.py --bench`, same image and unary).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;
use tog_affcorrs::crf::{affcorrs_params, DenseCrf2d};

/// The benchmark scene `tools/parity/crf.py --bench` builds too: a smooth
/// colour field with a disc, and a part score in the disc vs 0.0625.
fn scene(w: usize, h: usize) -> (Vec<u8>, Vec<f32>) {
    let mut img = vec![0u8; w * h * 3];
    let mut unary = vec![0.0625f32; 2 * w * h];
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32, y as f32);
            let inside = (xf - 0.45 * w as f32).powi(2) + (yf - 0.5 * h as f32).powi(2)
                < (0.3 * h as f32).powi(2);
            let i = y * w + x;
            let noise = ((x * 7919 + y * 104729) % 23) as f32;
            let rgb = if inside {
                [180.0 + noise, 70.0 + (xf * 0.1).sin() * 20.0, 60.0]
            } else {
                [
                    60.0 + yf * 0.3,
                    110.0 + noise,
                    150.0 + (yf * 0.05).cos() * 30.0,
                ]
            };
            for c in 0..3 {
                img[i * 3 + c] = rgb[c].clamp(0.0, 255.0) as u8;
            }
            unary[i] = if inside {
                0.05 + 0.01 * noise
            } else {
                0.004 * noise
            };
        }
    }
    (img, unary)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (w, h, runs) = (
        args.first().copied().unwrap_or(341),
        args.get(1).copied().unwrap_or(256),
        args.get(2).copied().unwrap_or(7),
    );
    let (img, unary) = scene(w, h);
    let (mut t_build, mut t_inf) = (Vec::new(), Vec::new());
    let mut q = Vec::new();
    for _ in 0..runs {
        let t0 = Instant::now();
        let crf = DenseCrf2d::affcorrs(w, h, 2, &unary, &img).unwrap();
        let t1 = Instant::now();
        q = crf.inference(affcorrs_params::ITERATIONS).unwrap();
        let t2 = Instant::now();
        t_build.push((t1 - t0).as_secs_f64());
        t_inf.push((t2 - t1).as_secs_f64());
    }
    let part = q[w * h..].iter().filter(|&&v| v > 0.5).count();
    println!(
        "dense CRF {w}x{h}, 2 labels, {} iterations, {} threads: build {:.1} ms, inference {:.1} ms, total {:.1} ms (median of {runs}); part pixels {part}",
        affcorrs_params::ITERATIONS,
        rayon::current_num_threads(),
        median(t_build.clone()) * 1e3,
        median(t_inf.clone()) * 1e3,
        median(t_build.iter().zip(&t_inf).map(|(a, b)| a + b).collect()) * 1e3,
    );
}
