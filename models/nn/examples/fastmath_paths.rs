//! Times every build this CPU runs of the `fastmath` loops with a
//! hand-written NEON build (softmax rows, exact GELU, shifted GELU) beside
//! the baseline build: one line per loop and path, ns per element and the
//! speed-up over the baseline.
//!
//!   cargo run --release -p tog-nn --example fastmath_paths
//!   tools/cross_aarch64.sh run --release -p tog-nn --example fastmath_paths   # under QEMU
//!
//! The paths take turns within each round and each keeps its best round, so
//! a busy machine slows them alike. Under QEMU user-mode emulation the
//! ratios only indicate (guest instructions are translated, not timed as
//! on the chip).

use std::hint::black_box;
use std::time::Instant;
use tog_nn::fastmath::{gelu_in_place, gelu_shifted_in_place, softmax_rows};
use tog_nn::simd::Path;

const ROUNDS: usize = 21;

/// Times `run(build)` for every available path with a build (`on`), the
/// paths taking turns in each of [`ROUNDS`] rounds, and prints each path's
/// best round in ns per element of `len` against the baseline's.
fn report<F: Copy>(what: &str, len: usize, on: impl Fn(Path) -> Option<F>, mut run: impl FnMut(F)) {
    let paths = tog_nn::simd::available_paths();
    let builds: Vec<(Path, Option<F>)> = paths.iter().map(|&p| (p, on(p))).collect();
    let mut best = vec![f64::INFINITY; builds.len()];
    for _ in 0..ROUNDS {
        for ((_, build), best) in builds.iter().zip(best.iter_mut()) {
            if let Some(f) = *build {
                let s = Instant::now();
                run(f);
                *best = best.min(s.elapsed().as_secs_f64() * 1e9 / len as f64);
            }
        }
    }
    let base = builds
        .iter()
        .zip(&best)
        .find(|((p, _), _)| *p == Path::Baseline)
        .map_or(f64::NAN, |(_, &ns)| ns);
    for ((p, build), ns) in builds.iter().zip(best) {
        match build {
            Some(_) => println!(
                "{what:<28} {:<9} {ns:7.2} ns/elem  {:5.2}x the baseline's speed",
                p.name(),
                base / ns
            ),
            None => println!("{what:<28} {:<9} (no build of this loop)", p.name()),
        }
    }
}

fn main() {
    // 12 heads × 197 tokens of scores: a ViT-B/16 attention row block.
    let (row, rows) = (197usize, 12 * 197);
    let scores: Vec<f32> = (0..row * rows)
        .map(|i| ((i * 7919 % 1000) as f32 - 500.0) * 0.02)
        .collect();
    // An MLP hidden activation: 197 tokens × 3072.
    let act: Vec<f32> = (0..197 * 3072)
        .map(|i| ((i * 7919 % 1000) as f32 - 500.0) * 0.01)
        .collect();
    println!(
        "tog-nn fastmath loops; dispatch takes {} (builds this CPU runs: {:?}); best of {ROUNDS} rounds",
        tog_nn::simd::path_name(),
        tog_nn::simd::available_paths()
    );
    // Branch-free code: the timings do not depend on the values, so each
    // loop is applied to its own output.
    let mut y = scores.clone();
    report("softmax_rows 2364x197", y.len(), softmax_rows::on, |f| {
        f(black_box(&mut y), row, 0.125)
    });
    let mut y = act.clone();
    report("gelu_in_place 197x3072", y.len(), gelu_in_place::on, |f| {
        f(black_box(&mut y))
    });
    let mut y = act;
    report(
        "gelu_shifted_in_place 197x3072",
        y.len(),
        gelu_shifted_in_place::on,
        |f| f(black_box(&mut y), 0.25),
    );
}
