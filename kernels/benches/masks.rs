//! Criterion benches of the mask kernels: each popcount path this CPU has
//! (`popcount::available()`: scalar, POPCNT, AVX2, AVX-512 on x86-64;
//! scalar, NEON on aarch64) next to the scalar reference, for every kernel
//! of a `Kernels` set (popcount, and/and-not popcounts, the window sum, the
//! pair scan), pairwise IoU and SSF on SAM-like mask sets, small-region
//! removal and rotation.
//!
//! `cargo bench -p tog-kernels --bench masks` (short runs: few samples);
//! `tools/cross_aarch64.sh bench -p tog-kernels --bench masks -- --quick
//! popcount_480x640` runs the per-path lines under qemu-aarch64 (emulated
//! timings only indicate).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;
use std::time::Duration;
use tog_kernels::components::{remove_small_regions, RegionMode};
use tog_kernels::pairwise;
use tog_kernels::popcount;
use tog_kernels::{BitMask, PixelBox};

const W: usize = 640;
const H: usize = 480;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unif(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// SAM-like automatic-mode output: mostly small ellipses and rectangles
/// (areas log-uniform from ~100 px to ~60 000 px), a fifth of them parts
/// of earlier masks (the subsets SSF removes).
fn sam_like(n: usize, seed: u64) -> Vec<BitMask> {
    let mut r = Rng(seed | 1);
    let mut out: Vec<BitMask> = Vec::with_capacity(n);
    while out.len() < n {
        let kind = r.next() % 5;
        let area = (100f64.ln() + r.unif() * (60_000f64.ln() - 100f64.ln())).exp();
        let aspect = 0.4 + r.unif() * 2.0;
        let (cx, cy) = (r.unif() * W as f64, r.unif() * H as f64);
        let m = match kind {
            0 | 1 => {
                let ry = (area / std::f64::consts::PI / aspect).sqrt();
                let rx = ry * aspect;
                BitMask::from_fn(W, H, |x, y| {
                    let (dx, dy) = ((x as f64 - cx) / rx, (y as f64 - cy) / ry);
                    dx * dx + dy * dy <= 1.0
                })
            }
            2 | 3 => {
                let h = (area / aspect).sqrt();
                let w = h * aspect;
                let b = PixelBox {
                    x0: (cx - w / 2.0).max(0.0) as u32,
                    y0: (cy - h / 2.0).max(0.0) as u32,
                    x1: (cx + w / 2.0).min(W as f64) as u32,
                    y1: (cy + h / 2.0).min(H as f64) as u32,
                };
                BitMask::from_rect(W, H, b)
            }
            _ if !out.is_empty() => {
                let base = &out[(r.next() % out.len() as u64) as usize];
                let cut = BitMask::from_rect(
                    W,
                    H,
                    PixelBox {
                        x0: 0,
                        y0: 0,
                        x1: (r.unif() * W as f64) as u32,
                        y1: H as u32,
                    },
                );
                base.and(&cut).unwrap_or_else(|_| base.clone())
            }
            _ => continue,
        };
        out.push(m);
    }
    out
}

fn popcounts(c: &mut Criterion) {
    let ms = sam_like(2, 7);
    let full = BitMask::from_fn(W, H, |x, y| (x * 31 + y * 17) % 7 < 3);
    let (a, b) = (full.words(), ms[0].words());
    let mut g = c.benchmark_group("popcount_480x640");
    g.sample_size(20)
        .measurement_time(Duration::from_millis(800))
        .warm_up_time(Duration::from_millis(200));
    for k in popcount::available() {
        g.bench_function(
            BenchmarkId::new("popcount", format!("{:?}", k.path)),
            |bch| bch.iter(|| (k.popcount)(black_box(a))),
        );
        g.bench_function(
            BenchmarkId::new("and_popcount", format!("{:?}", k.path)),
            |bch| bch.iter(|| (k.and_popcount)(black_box(a), black_box(b))),
        );
        g.bench_function(
            BenchmarkId::new("and_not_popcount", format!("{:?}", k.path)),
            |bch| bch.iter(|| (k.and_not_popcount)(black_box(a), black_box(b))),
        );
        // Half of each 10-word row, 400 rows: a box overlap's window.
        let w = popcount::Window {
            start: 40 * W / 64 + 2,
            stride: W / 64,
            len: 5,
            rows: 400,
        };
        g.bench_function(
            BenchmarkId::new("and_popcount_window", format!("{:?}", k.path)),
            |bch| bch.iter(|| (k.and_popcount_window)(black_box(a), black_box(b), w)),
        );
    }
    g.finish();
    // The pair scan: a whole intersection matrix on one path (intervals
    // for the SAM-like masks; bits only where a mask has more runs a row).
    let sets = [
        ("intervals", sam_like(100, 3)),
        (
            "bits",
            sam_like(100, 3)
                .into_iter()
                .map(|m| m.and(&full).unwrap_or(m))
                .collect(),
        ),
    ];
    let mut g = c.benchmark_group("pair_scan_480x640");
    g.sample_size(10)
        .measurement_time(Duration::from_millis(800))
        .warm_up_time(Duration::from_millis(200));
    for (what, ms) in &sets {
        for k in popcount::available() {
            g.bench_function(
                BenchmarkId::new(
                    format!("intersection_matrix_100_{what}"),
                    format!("{:?}", k.path),
                ),
                |bch| bch.iter(|| pairwise::intersection_matrix_with(&k, black_box(ms))),
            );
        }
    }
    g.finish();
}

fn pairwise_sets(c: &mut Criterion) {
    let mut g = c.benchmark_group("pairwise_480x640");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    for n in [100usize, 300, 1000] {
        let ms = sam_like(n, 42 + n as u64);
        if n <= 300 {
            g.bench_function(BenchmarkId::new("iou_matrix", n), |bch| {
                bch.iter(|| pairwise::iou_matrix(black_box(&ms)))
            });
        }
        g.bench_function(BenchmarkId::new("ssf", n), |bch| {
            bch.iter(|| pairwise::size_subset_filter(black_box(&ms), 400, 50_000, 0.75))
        });
    }
    // One path against another on the same all-pairs work.
    let ms = sam_like(100, 5);
    for k in popcount::available() {
        g.bench_function(
            BenchmarkId::new("all_pairs_100_intersections", format!("{:?}", k.path)),
            |bch| {
                bch.iter(|| {
                    let mut t = 0u64;
                    for i in 0..ms.len() {
                        for j in i + 1..ms.len() {
                            t += pairwise::intersection_with(&k, &ms[i], &ms[j]).unwrap_or(0);
                        }
                    }
                    t
                })
            },
        );
    }
    g.finish();
}

fn regions_and_rotation(c: &mut Criterion) {
    let mut r = Rng(99);
    // A blobby mask with specks and pinholes.
    let blob = BitMask::from_fn(W, H, |x, y| {
        let (dx, dy) = (x as f64 - 320.0, y as f64 - 240.0);
        dx * dx / 200f64.powi(2) + dy * dy / 150f64.powi(2) <= 1.0
    });
    let mut m = blob;
    for _ in 0..2000 {
        let v = r.next();
        m.set(
            (v % W as u64) as usize,
            ((v >> 32) % H as u64) as usize,
            v & 8 == 0,
        );
    }
    let mut g = c.benchmark_group("mask_ops_480x640");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(1))
        .warm_up_time(Duration::from_millis(200));
    g.bench_function("remove_small_regions_holes_100", |bch| {
        bch.iter(|| remove_small_regions(black_box(&m), 100.0, RegionMode::Holes))
    });
    g.bench_function("remove_small_regions_islands_100", |bch| {
        bch.iter(|| remove_small_regions(black_box(&m), 100.0, RegionMode::Islands))
    });
    g.bench_function("rotate_45", |bch| {
        bch.iter(|| black_box(&m).rotate(45.0, None))
    });
    g.bench_function("rotate90", |bch| bch.iter(|| black_box(&m).rotate90(1)));
    g.finish();
}

criterion_group!(benches, popcounts, pairwise_sets, regions_and_rotation);
criterion_main!(benches);
