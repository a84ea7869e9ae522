//! Property tests of the mask kernels: every SIMD popcount path against the
//! scalar reference, pairwise matrices and SSF against per-pixel
//! definitions, transform round trips, cached statistics, components
//! against a flood fill.

// Test helpers outside #[test] fns may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod masks_common;

use masks_common::naive_area_bbox;
use proptest::prelude::*;
use tog_kernels::components::{
    connected_components, remove_small_regions, Connectivity, RegionMode,
};
use tog_kernels::pairwise;
use tog_kernels::popcount::{self, Path, Window};
use tog_kernels::{BitMask, PixelBox};

/// Random word slices, lengths 0..=70 (0, 1 and non-multiples of 8 included).
fn words(max: usize) -> impl Strategy<Value = Vec<u64>> {
    prop::collection::vec(any::<u64>(), 0..=max)
}

/// A random mask of the given size: a union of rectangles and speckle.
fn mask_of(w: usize, h: usize) -> impl Strategy<Value = BitMask> {
    (
        prop::collection::vec(
            (0..w as u32, 0..h as u32, 1..w as u32 + 1, 1..h as u32 + 1),
            0..4,
        ),
        any::<u64>(),
        0u32..4,
    )
        .prop_map(move |(rects, seed, speckle)| {
            let mut m = BitMask::new(w, h);
            for (x, y, rw, rh) in rects {
                let r = PixelBox {
                    x0: x,
                    y0: y,
                    x1: x + rw / 2 + 1,
                    y1: y + rh / 2 + 1,
                };
                m = m.or(&BitMask::from_rect(w, h, r)).unwrap();
            }
            let mut s = seed | 1;
            for _ in 0..speckle * 10 {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                m.set(
                    (s % w as u64) as usize,
                    ((s >> 32) % h as u64) as usize,
                    s & 4 == 0,
                );
            }
            m
        })
}

fn masks_of(w: usize, h: usize, n: usize) -> impl Strategy<Value = Vec<BitMask>> {
    prop::collection::vec(mask_of(w, h), 0..=n)
}

/// Up to `n` masks, each an ellipse or a diagonal band (with a hole), so
/// their boxes have empty corners.
fn blobs_of(w: usize, h: usize, n: usize) -> impl Strategy<Value = Vec<BitMask>> {
    prop::collection::vec(
        (
            0.0..w as f64,
            0.0..h as f64,
            1.0..90.0f64,
            1.0..40.0f64,
            any::<bool>(),
            -3.0..3.0f64,
        ),
        0..=n,
    )
    .prop_map(move |v| {
        v.into_iter()
            .map(|(cx, cy, rx, ry, band, slope)| {
                BitMask::from_fn(w, h, |x, y| {
                    let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                    if band {
                        (dy - slope * dx).abs() <= ry / 4.0
                            && dx.abs() <= rx
                            && (dx * dx + dy * dy) > 4.0
                    } else {
                        (dx / rx).powi(2) + (dy / ry).powi(2) <= 1.0
                    }
                })
            })
            .collect()
    })
}

fn naive_inter(a: &BitMask, b: &BitMask) -> u64 {
    let mut t = 0;
    for y in 0..a.height() {
        for x in 0..a.width() {
            t += (a.get(x, y) && b.get(x, y)) as u64;
        }
    }
    t
}

#[test]
fn this_cpu_offers_the_expected_paths() {
    let paths: Vec<Path> = popcount::available().iter().map(|k| k.path).collect();
    assert_eq!(paths[0], Path::Scalar);
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512vpopcntdq")
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
        {
            assert!(paths.contains(&Path::Avx512));
            assert_eq!(popcount::best().path, Path::Avx512);
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            assert!(paths.contains(&Path::Avx2));
        }
    }
    // NEON is baseline on aarch64: its set must be there and be the best,
    // or the comparisons of every path with scalar would silently skip it.
    #[cfg(target_arch = "aarch64")]
    {
        assert_eq!(paths, [Path::Scalar, Path::Neon]);
        assert_eq!(popcount::best().path, Path::Neon);
        assert!(popcount::neon().is_some());
    }
    #[cfg(not(target_arch = "aarch64"))]
    {
        assert!(popcount::neon().is_none());
        assert!(!paths.contains(&Path::Neon));
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        assert!(popcount::popcnt().is_none() && popcount::avx2().is_none());
        assert!(popcount::avx512().is_none());
    }
    let names: Vec<&str> = Path::ALL.iter().map(|p| p.name()).collect();
    assert_eq!(names, ["scalar", "popcnt", "avx2", "avx512", "neon"]);
    for p in Path::ALL {
        let k = popcount::kernels(p);
        assert_eq!(k.is_some(), paths.contains(&p), "{p}");
        assert_eq!(k.map(|k| k.path), k.is_some().then_some(p));
    }
    assert_eq!(Some(popcount::best().path), paths.last().copied());
    eprintln!(
        "popcount paths here: {paths:?}, best {:?}",
        popcount::best().path
    );
}

/// Runs `check` with every popcount set this CPU has, printing for each
/// [`Path`] whether it ran or was skipped. A path named in
/// `TOG_SIMD_REQUIRE` (comma-separated name prefixes, e.g. `avx512`, or
/// `all`) that this CPU lacks fails instead, for runners known to have it.
fn each_path(what: &str, mut check: impl FnMut(&popcount::Kernels)) {
    let required = std::env::var("TOG_SIMD_REQUIRE").unwrap_or_default();
    for p in Path::ALL {
        match popcount::kernels(p) {
            Some(k) => {
                check(&k);
                eprintln!("popcount {what}: {p} ran");
            }
            None => {
                let req = required
                    .split(',')
                    .map(str::trim)
                    .any(|r| r == "all" || (!r.is_empty() && p.name().starts_with(r)));
                assert!(
                    !req,
                    "popcount {what}: {p} is required (TOG_SIMD_REQUIRE) but this CPU lacks it"
                );
                eprintln!("popcount {what}: {p} SKIPPED, not available on this CPU");
            }
        }
    }
}

#[test]
fn every_path_counts_and_pairs_fixed_masks_like_scalar() {
    // Word counts around the 4- and 8-word vector widths, and masks wider
    // than a word column so that windows have several words a row.
    let words: Vec<u64> = (0..77u64)
        .map(|i| i.wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(i as u32))
        .collect();
    let other: Vec<u64> = words.iter().map(|w| w.rotate_right(7) ^ 0xff00).collect();
    let s = popcount::scalar();
    let ms: Vec<BitMask> = (0..9)
        .map(|k| {
            BitMask::from_fn(197, 23, |x, y| {
                (x + 3 * y + 11 * k) % (5 + k) < 3 && x >= 9 * k && y + k >= 4
            })
        })
        .collect();
    let (inter, iou) = (
        pairwise::intersection_matrix_with(&s, &ms).unwrap(),
        pairwise::iou_matrix_with(&s, &ms).unwrap(),
    );
    let cross = pairwise::iou_matrix_between_with(&s, &ms[..4], &ms[4..]).unwrap();
    let kept = pairwise::size_subset_filter_with(&s, &ms, 10, 3000, 0.3).unwrap();
    assert!(inter.iter().any(|&c| c > 0) && kept.len() < ms.len());
    each_path("fixed cases", |k| {
        for n in [0, 1, 3, 4, 7, 8, 9, 33, 77] {
            assert_eq!(
                (k.popcount)(&words[..n]),
                (s.popcount)(&words[..n]),
                "{}",
                k.path
            );
            assert_eq!(
                (k.and_popcount)(&words[..n], &other),
                (s.and_popcount)(&words[..n], &other),
                "{}",
                k.path
            );
            assert_eq!(
                (k.and_not_popcount)(&other[..n], &words),
                (s.and_not_popcount)(&other[..n], &words),
                "{}",
                k.path
            );
        }
        let w = Window {
            start: 3,
            stride: 11,
            len: 9,
            rows: 7,
        };
        assert_eq!(
            (k.and_popcount_window)(&words, &other, w),
            (s.and_popcount_window)(&words, &other, w)
        );
        assert_eq!(
            pairwise::intersection_matrix_with(k, &ms).unwrap(),
            inter,
            "{}",
            k.path
        );
        assert_eq!(
            pairwise::iou_matrix_with(k, &ms).unwrap(),
            iou,
            "{}",
            k.path
        );
        assert_eq!(
            pairwise::iou_matrix_between_with(k, &ms[..4], &ms[4..]).unwrap(),
            cross,
            "{}",
            k.path
        );
        assert_eq!(
            pairwise::size_subset_filter_with(k, &ms, 10, 3000, 0.3).unwrap(),
            kept,
            "{}",
            k.path
        );
    });
    // The default dispatch is the best path's.
    assert_eq!(pairwise::iou_matrix(&ms).unwrap(), iou);
    assert_eq!(
        pairwise::size_subset_filter(&ms, 10, 3000, 0.3).unwrap(),
        kept
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn simd_popcounts_equal_scalar(a in words(70), b in words(70)) {
        let s = popcount::scalar();
        for k in popcount::available() {
            prop_assert_eq!((k.popcount)(&a), (s.popcount)(&a), "{:?}", k.path);
            prop_assert_eq!((k.and_popcount)(&a, &b), (s.and_popcount)(&a, &b), "{:?}", k.path);
            prop_assert_eq!((k.and_not_popcount)(&a, &b), (s.and_not_popcount)(&a, &b), "{:?}", k.path);
            let n = a.len().min(b.len());
            prop_assert_eq!((k.and_popcount)(&a[..n], &b[..n]), (s.and_popcount)(&a, &b));
        }
        // The reference itself against the definition.
        let def: u64 = a.iter().map(|w| (0..64).filter(|i| w >> i & 1 == 1).count() as u64).sum();
        prop_assert_eq!((s.popcount)(&a), def);
    }

    #[test]
    fn simd_windows_equal_scalar(
        a in words(300), b in words(300),
        start in 0usize..80, stride in 0usize..40, len in 0usize..20, rows in 0usize..20,
    ) {
        let w = Window { start, stride, len, rows };
        let s = popcount::scalar();
        let want = (s.and_popcount_window)(&a, &b, w);
        // The reference: rows inside both buffers, stopping at the first outside.
        let mut def = 0;
        for r in 0..rows {
            let st = start + r * stride;
            if st + len > a.len().min(b.len()) { break; }
            def += (s.and_popcount)(&a[st..st + len], &b[st..st + len]);
        }
        prop_assert_eq!(want, def);
        for k in popcount::available() {
            prop_assert_eq!((k.and_popcount_window)(&a, &b, w), want, "{:?}", k.path);
        }
    }

    #[test]
    fn column_extents_equal_per_pixel_definitions(ms in blobs_of(200, 70, 8)) {
        // Ellipses and diagonal bands: boxes with empty corners and word
        // columns whose non-zero extents differ, so pairs meet in some
        // columns only.
        let n = ms.len();
        let inter = pairwise::intersection_matrix(&ms).unwrap();
        let iou = pairwise::iou_matrix(&ms).unwrap();
        for k in popcount::available() {
            let got = pairwise::intersection_matrix_with(&k, &ms).unwrap();
            for i in 0..n {
                for j in 0..n {
                    let want = naive_inter(&ms[i], &ms[j]);
                    prop_assert_eq!(got[i * n + j], want, "{:?} ({}, {})", k.path, i, j);
                    prop_assert_eq!(inter[i * n + j], want);
                    let u = ms[i].area() + ms[j].area() - want;
                    prop_assert_eq!(iou[i * n + j], if u == 0 { 0.0 } else { want as f64 / u as f64 });
                }
            }
        }
    }

    #[test]
    fn cross_matrices_equal_per_pixel_definitions_on_every_path(a in blobs_of(200, 70, 8), b in blobs_of(200, 70, 8)) {
        // A × B takes its own partner window (boxes that start left of a
        // mask but reach it), unlike A × A.
        let (n, m) = (a.len(), b.len());
        let iou = pairwise::iou_matrix_between(&a, &b).unwrap();
        prop_assert_eq!(iou.len(), n * m);
        for k in popcount::available() {
            let got = pairwise::intersection_matrix_between_with(&k, &a, &b).unwrap();
            prop_assert_eq!(got.len(), n * m);
            for i in 0..n {
                for j in 0..m {
                    let want = naive_inter(&a[i], &b[j]);
                    prop_assert_eq!(got[i * m + j], want, "{:?} ({}, {})", k.path, i, j);
                    let u = a[i].area() + b[j].area() - want;
                    prop_assert_eq!(iou[i * m + j], if u == 0 { 0.0 } else { want as f64 / u as f64 });
                }
            }
        }
    }

    #[test]
    fn pairwise_matrices_equal_per_pixel_definitions(ms in masks_of(130, 21, 7), extra in masks_of(130, 21, 4)) {
        let n = ms.len();
        let inter = pairwise::intersection_matrix(&ms).unwrap();
        let iou = pairwise::iou_matrix(&ms).unwrap();
        let sub = pairwise::subset_matrix(&ms).unwrap();
        for i in 0..n {
            for j in 0..n {
                let want = naive_inter(&ms[i], &ms[j]);
                prop_assert_eq!(inter[i * n + j], want);
                let (ai, aj) = (ms[i].area(), ms[j].area());
                let u = ai + aj - want;
                prop_assert_eq!(iou[i * n + j], if u == 0 { 0.0 } else { want as f64 / u as f64 });
                prop_assert_eq!(iou[i * n + j], iou[j * n + i]);
                prop_assert_eq!(sub[i * n + j], if ai == 0 { 0.0 } else { want as f64 / ai as f64 });
                for k in popcount::available() {
                    prop_assert_eq!(pairwise::intersection_with(&k, &ms[i], &ms[j]).unwrap(), want);
                }
            }
            prop_assert_eq!(iou[i * n + i], if ms[i].is_empty() { 0.0 } else { 1.0 });
        }
        let cross = pairwise::iou_matrix_between(&ms, &extra).unwrap();
        for k in popcount::available() {
            prop_assert_eq!(&pairwise::intersection_matrix_with(&k, &ms).unwrap(), &inter, "{:?}", k.path);
            prop_assert_eq!(&pairwise::iou_matrix_with(&k, &ms).unwrap(), &iou, "{:?}", k.path);
            prop_assert_eq!(&pairwise::iou_matrix_between_with(&k, &ms, &extra).unwrap(), &cross, "{:?}", k.path);
        }
        prop_assert_eq!(cross.len(), n * extra.len());
        for i in 0..n {
            for j in 0..extra.len() {
                let want = naive_inter(&ms[i], &extra[j]);
                let u = ms[i].area() + extra[j].area() - want;
                prop_assert_eq!(cross[i * extra.len() + j], if u == 0 { 0.0 } else { want as f64 / u as f64 });
            }
        }
    }

    #[test]
    fn ssf_equals_the_papers_loop(ms in masks_of(70, 40, 9), lo in 0u64..300, span in 0u64..3000, tau in 0.0f64..1.0) {
        let hi = lo + span;
        let kept = pairwise::size_subset_filter(&ms, lo, hi, tau).unwrap();
        let surv: Vec<usize> = (0..ms.len()).filter(|&i| lo < ms[i].area() && ms[i].area() < hi).collect();
        let mut want = Vec::new();
        for (a, &i) in surv.iter().enumerate() {
            let drop = surv[a + 1..].iter().any(|&j| naive_inter(&ms[i], &ms[j]) as f64 / ms[i].area() as f64 > tau);
            if !drop { want.push(i); }
        }
        for k in popcount::available() {
            prop_assert_eq!(&pairwise::size_subset_filter_with(&k, &ms, lo, hi, tau).unwrap(), &want, "{:?}", k.path);
        }
        prop_assert_eq!(kept, want);
    }

    #[test]
    fn four_quarter_turns_are_the_identity(m in mask_of(77, 13), k in -6i32..6) {
        let mut r = m.clone();
        for _ in 0..4 { r = r.rotate90(1); }
        prop_assert!(r == m);
        prop_assert!(m.rotate90(k).rotate90(-k) == m);
        prop_assert_eq!(m.rotate90(1).dims(), (13, 77));
        prop_assert!(m.rotate90(2) == m.rotate90(1).rotate90(1));
        // Square masks: PIL's 90-degree fast path is this transpose.
        let sq = m.crop_rect(0, 0, 13, 13).unwrap();
        prop_assert!(sq.rotate(90.0, None).unwrap() == sq.rotate90(1));
        prop_assert!(sq.rotate(-90.0, None).unwrap() == sq.rotate90(3));
    }

    #[test]
    fn paste_then_crop_round_trips(m in mask_of(70, 9), x in 0usize..100, y in 0usize..30, t in 0usize..5, l in 0usize..70) {
        let canvas = m.paste(200, 40, x as i64, y as i64);
        prop_assert!(canvas.crop_rect(x, y, 70, 9).unwrap() == m);
        prop_assert_eq!(canvas.area(), m.area());
        let padded = m.pad(t, 3, l, 1).unwrap();
        prop_assert_eq!(padded.dims(), (70 + l + 1, 9 + t + 3));
        prop_assert!(padded.crop_rect(l, t, 70, 9).unwrap() == m);
        // Clipped paste: the part that stays on the canvas.
        let dx = x as i64 - 60;
        let clipped = m.paste(50, 8, dx, -2);
        for yy in 0..8 {
            for xx in 0..50 {
                let sx = xx as i64 - dx;
                let sy = yy as i64 + 2;
                let want = sx >= 0 && sy < 9 && m.get(sx as usize, sy as usize);
                prop_assert_eq!(clipped.get(xx, yy), want);
            }
        }
        // paste_over replaces exactly the covered rectangle.
        let base = BitMask::from_fn(90, 20, |a, b| (a * 7 + b) % 5 == 0);
        let over = m.paste_over(&base, 11, 4);
        for yy in 0..20 {
            for xx in 0..90 {
                let inside = (11..81).contains(&xx) && (4..13).contains(&yy);
                let want = if inside { m.get(xx - 11, yy - 4) } else { base.get(xx, yy) };
                prop_assert_eq!(over.get(xx, yy), want);
            }
        }
    }

    #[test]
    fn cached_area_and_box_follow_set(m in mask_of(100, 17), ops in prop::collection::vec((0usize..110, 0usize..20, any::<bool>()), 0..200)) {
        let mut m = m;
        for (x, y, v) in ops {
            m.set(x, y, v);
            let (area, b) = naive_area_bbox(&m);
            prop_assert_eq!(m.area(), area);
            prop_assert_eq!(m.bbox().map(|p| [p.x0, p.y0, p.x1, p.y1]), b);
        }
        let fresh = BitMask::from_u8(100, 17, &m.to_u8()).unwrap();
        prop_assert!(fresh == m);
    }

    #[test]
    fn components_partition_like_a_flood_fill(m in mask_of(67, 23), eight in any::<bool>()) {
        let conn = if eight { Connectivity::Eight } else { Connectivity::Four };
        let c = connected_components(&m, conn);
        let labels = c.label_image();
        let (w, h) = m.dims();
        // Flood fill reference.
        let mut seen = vec![0u32; w * h];
        let mut n = 0u32;
        let mut firsts = Vec::new();
        for y0 in 0..h {
            for x0 in 0..w {
                if !m.get(x0, y0) || seen[y0 * w + x0] != 0 { continue; }
                n += 1;
                let mut stack = vec![(x0, y0)];
                seen[y0 * w + x0] = n;
                let mut key = ((y0 / 2) * w + x0 / 2, y0 * w + x0);
                while let Some((x, y)) = stack.pop() {
                    key = (key.0.min((y / 2) * w + x / 2), key.1.min(y * w + x));
                    for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1), (-1, -1), (1, -1), (-1, 1), (1, 1)] {
                        if !eight && dx != 0 && dy != 0 { continue; }
                        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                        if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 { continue; }
                        let (nx, ny) = (nx as usize, ny as usize);
                        if m.get(nx, ny) && seen[ny * w + nx] == 0 {
                            seen[ny * w + nx] = n;
                            stack.push((nx, ny));
                        }
                    }
                }
                firsts.push(if eight { key.0 } else { key.1 });
            }
        }
        prop_assert_eq!(c.len(), n as usize);
        // Same partition, numbered in OpenCV's order.
        let mut order: Vec<usize> = (0..n as usize).collect();
        order.sort_by_key(|&i| firsts[i]);
        let mut rank = vec![0u32; n as usize];
        for (r, &i) in order.iter().enumerate() { rank[i] = r as u32 + 1; }
        for p in 0..w * h {
            let want = if seen[p] == 0 { 0 } else { rank[seen[p] as usize - 1] };
            prop_assert_eq!(labels[p], want);
        }
        prop_assert_eq!(c.areas().iter().sum::<u64>() + c.background_area(), (w * h) as u64);
        // Small-region removal only ever removes (islands) or adds (holes).
        for t in [2.0, 10.0, 50.0] {
            let (isl, _) = remove_small_regions(&m, t, RegionMode::Islands);
            prop_assert_eq!(isl.and_not(&m).unwrap().area(), 0);
            let (hol, _) = remove_small_regions(&m, t, RegionMode::Holes);
            prop_assert_eq!(m.and_not(&hol).unwrap().area(), 0);
        }
    }
}
