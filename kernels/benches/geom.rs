//! Criterion benches of the geometry/RLE kernels: RLE encode/decode of 300
//! SAM-like 480×640 masks, string form, rotated IoU of 10 000 pairs, box NMS
//! of 1000 boxes, rotated NMS of 1000 rectangles.
//!
//! `cargo bench -p tog-kernels --bench geom`

// Test and bench helpers may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use tog_kernels::boxes::nms;
use tog_kernels::rotated::{rotated_iou_pairs, rotated_nms};
use tog_kernels::{BitMask, Rle, RotatedRect};

/// Deterministic xorshift in [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

/// SAM-like masks: rotated ellipses and rectangles around a few object
/// centres, many overlapping.
fn sam_like(n: usize, w: usize, h: usize) -> Vec<BitMask> {
    let mut r = Rng(0x9E37_79B9_7F4A_7C15);
    let centres: Vec<(f64, f64)> = (0..12)
        .map(|_| (r.range(0.0, w as f64), r.range(0.0, h as f64)))
        .collect();
    (0..n)
        .map(|i| {
            let (cx, cy) = centres[i % centres.len()];
            let (cx, cy) = (cx + r.range(-30.0, 30.0), cy + r.range(-30.0, 30.0));
            let (rx, ry, t) = (
                r.range(8.0, 160.0),
                r.range(8.0, 120.0),
                r.range(0.0, std::f64::consts::PI),
            );
            if i % 3 == 0 {
                RotatedRect::new(cx, cy, 2.0 * rx, 2.0 * ry, t)
                    .rasterize(w, h)
                    .unwrap_or_else(|_| BitMask::new(w, h))
            } else {
                let (s, c) = t.sin_cos();
                BitMask::from_fn(w, h, |x, y| {
                    let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                    let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
                    (u / rx).powi(2) + (v / ry).powi(2) <= 1.0
                })
            }
        })
        .collect()
}

fn rects(n: usize, r: &mut Rng) -> Vec<RotatedRect> {
    (0..n)
        .map(|_| {
            RotatedRect::new(
                r.range(0.0, 640.0),
                r.range(0.0, 480.0),
                r.range(5.0, 80.0),
                r.range(5.0, 40.0),
                r.range(-3.2, 3.2),
            )
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let masks = sam_like(300, 640, 480);
    let rles: Vec<Rle> = masks.iter().map(|m| Rle::encode(m).unwrap()).collect();
    let strings: Vec<String> = rles.iter().map(Rle::to_compressed).collect();
    c.bench_function("rle_encode_300_480x640", |b| {
        b.iter(|| {
            masks
                .iter()
                .map(|m| Rle::encode(black_box(m)).unwrap().counts().len())
                .sum::<usize>()
        })
    });
    c.bench_function("rle_decode_300_480x640", |b| {
        b.iter(|| {
            rles.iter()
                .map(|r| black_box(r).decode().unwrap().area())
                .sum::<u64>()
        })
    });
    c.bench_function("rle_to_string_300", |b| {
        b.iter(|| {
            rles.iter()
                .map(|r| black_box(r).to_compressed().len())
                .sum::<usize>()
        })
    });
    c.bench_function("rle_from_string_300", |b| {
        b.iter(|| {
            strings
                .iter()
                .map(|s| Rle::from_compressed(480, 640, black_box(s)).unwrap().area())
                .sum::<u64>()
        })
    });
    let mut r = Rng(12345);
    let a = rects(10_000, &mut r);
    let bs: Vec<RotatedRect> = a
        .iter()
        .map(|p| {
            RotatedRect::new(
                p.cx + r.range(-20.0, 20.0),
                p.cy + r.range(-20.0, 20.0),
                p.w * r.range(0.5, 1.5),
                p.h,
                p.theta + r.range(-0.5, 0.5),
            )
        })
        .collect();
    c.bench_function("rotated_iou_10000_pairs", |b| {
        b.iter(|| rotated_iou_pairs(black_box(&a), black_box(&bs)).unwrap())
    });
    let scores: Vec<f64> = (0..1000).map(|_| r.next()).collect();
    c.bench_function("rotated_nms_1000", |b| {
        b.iter(|| rotated_nms(black_box(&a[..1000]), &scores, 0.1).unwrap())
    });
    let boxes: Vec<[f32; 4]> = (0..1000)
        .map(|_| {
            let (x, y) = (r.range(0.0, 600.0) as f32, r.range(0.0, 440.0) as f32);
            [
                x,
                y,
                x + r.range(5.0, 80.0) as f32,
                y + r.range(5.0, 80.0) as f32,
            ]
        })
        .collect();
    let s32: Vec<f32> = scores.iter().map(|&s| s as f32).collect();
    c.bench_function("box_nms_1000", |b| {
        b.iter(|| nms(black_box(&boxes), &s32, 0.7).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
