//! Property tests and fuzzing of the RLE codec: arbitrary bytes into the
//! string decoder, arbitrary count vectors, random masks against a naive
//! column-major reference, merge/IoU against pixel arithmetic.
//!
//! `cargo test -p tog-kernels --test rle_fuzz -- --ignored` runs the long
//! fuzz (200 000 byte strings).

// Test and bench helpers may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use tog_kernels::rle::{iou_matrix, merge};
use tog_kernels::{BitMask, KernelError, Rle};

/// Strings: mostly in-alphabet bytes (to reach deep decoder states), some
/// fully arbitrary.
fn bytes_strategy() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        3 => prop::collection::vec(48u8..=111, 0..48),
        1 => prop::collection::vec(any::<u8>(), 0..48),
        1 => prop::collection::vec(prop_oneof![Just(b'o'), Just(b'P'), Just(b'O'), Just(b'0'), Just(b'_')], 0..40),
        3 => mutated_valid(),
    ]
}

/// A valid string (from random counts), then maybe one byte replaced and
/// maybe truncated.
fn mutated_valid() -> impl Strategy<Value = Vec<u8>> {
    (
        prop::collection::vec(prop_oneof![4 => 0u32..40, 1 => 0u32..100_000], 0..30),
        any::<prop::sample::Index>(),
        prop::option::of(any::<u8>()),
        any::<prop::sample::Index>(),
        any::<bool>(),
    )
        .prop_map(|(counts, at, byte, cut, truncate)| {
            let sum = counts.iter().map(|&c| c as usize).sum();
            let mut s = Rle::new(1, sum, counts)
                .map(|r| r.to_compressed().into_bytes())
                .unwrap_or_default();
            if !s.is_empty() {
                if let Some(b) = byte {
                    let i = at.index(s.len());
                    s[i] = b;
                }
                if truncate {
                    s.truncate(cut.index(s.len()));
                }
            }
            s
        })
}

/// Decoding arbitrary bytes: never panics; errors are `InvalidRle`; what
/// decodes re-encodes to counts that decode to the same counts, and (when
/// small) builds a mask whose area is the odd runs' sum.
fn fuzz_bytes(cases: u32) -> u32 {
    let mut runner = TestRunner::new(Config::with_cases(cases));
    let ok = std::cell::Cell::new(0u32);
    let ran = std::cell::Cell::new(0u32);
    runner
        .run(&bytes_strategy(), |s| {
            ran.set(ran.get() + 1);
            match Rle::counts_from_compressed(&s) {
                Err(e) => prop_assert!(matches!(e, KernelError::InvalidRle(_))),
                Ok(counts) => {
                    ok.set(ok.get() + 1);
                    let sum: u64 = counts.iter().map(|&c| c as u64).sum();
                    if sum <= u32::MAX as u64 {
                        let r = Rle::new(1, sum as usize, counts.clone()).unwrap();
                        let again = Rle::counts_from_compressed(r.to_compressed().as_bytes());
                        prop_assert_eq!(again.unwrap(), counts);
                        prop_assert_eq!(
                            Rle::from_compressed_bytes(1, sum as usize, &s).unwrap(),
                            r.clone()
                        );
                        // With the wrong size it must be rejected.
                        prop_assert!(Rle::from_compressed_bytes(1, sum as usize + 1, &s).is_err());
                        if sum <= 1 << 16 {
                            let m = r.decode().unwrap();
                            prop_assert_eq!(m.area(), r.area());
                        }
                    }
                }
            }
            Ok(())
        })
        .unwrap();
    eprintln!("string fuzz: {} cases, {} decoded", ran.get(), ok.get());
    ran.get()
}

#[test]
fn fuzz_string_decoder_short() {
    assert_eq!(fuzz_bytes(5000), 5000);
}

#[test]
#[ignore = "long fuzz: 200k cases"]
fn fuzz_string_decoder_long() {
    assert_eq!(fuzz_bytes(200_000), 200_000);
}

/// Naive reference: column-major runs of a row-major pixel buffer.
fn naive_counts(h: usize, w: usize, px: &[u8]) -> Vec<u32> {
    let mut counts = vec![];
    let (mut p, mut c) = (0u8, 0u32);
    for x in 0..w {
        for y in 0..h {
            let v = px[y * w + x];
            if v != p {
                counts.push(c);
                c = 0;
                p = v;
            }
            c += 1;
        }
    }
    counts.push(c);
    counts
}

fn mask_strategy() -> impl Strategy<Value = (usize, usize, Vec<u8>)> {
    (0usize..150, 0usize..150, 0u8..4).prop_flat_map(|(h, w, density)| {
        let p = [0.02, 0.5, 0.98, 0.0][density as usize];
        // Blocky masks so that runs cross word and column boundaries.
        prop::collection::vec(prop::bool::weighted(p), h * w)
            .prop_map(move |v| (h, w, v.into_iter().map(u8::from).collect()))
    })
}

proptest! {
    #![proptest_config(Config::with_cases(300))]

    #[test]
    fn encode_matches_naive_and_round_trips((h, w, px) in mask_strategy()) {
        let m = BitMask::from_u8(w, h, &px).unwrap();
        let r = Rle::encode(&m).unwrap();
        let naive = naive_counts(h, w, &px);
        prop_assert_eq!(r.counts(), naive.as_slice());
        prop_assert_eq!(r.decode().unwrap(), m.clone());
        let s = r.to_compressed();
        prop_assert_eq!(Rle::from_compressed(h, w, &s).unwrap(), r.clone());
        prop_assert_eq!(r.area(), m.area());
    }

    #[test]
    fn small_shapes_in_large_canvases(
        cx in -20.0..220.0f64, cy in -20.0..220.0f64, rw in 0.0..90.0f64, rh in 0.0..90.0f64,
        t in -3.2..3.2f64, w in 0usize..200, h in 0usize..200,
    ) {
        // Bounding boxes at arbitrary offsets exercise the windowed paths.
        let m = tog_kernels::RotatedRect::new(cx, cy, rw, rh, t).rasterize(w, h).unwrap();
        let r = Rle::encode(&m).unwrap();
        let naive = naive_counts(h, w, &m.to_u8());
        prop_assert_eq!(r.counts(), naive.as_slice());
        prop_assert_eq!(r.decode().unwrap(), m);
    }

    #[test]
    fn arbitrary_counts(counts in prop::collection::vec(0u32..200, 0..40), extra in 0usize..3) {
        let sum: usize = counts.iter().map(|&c| c as usize).sum();
        let w = sum + extra;
        let r = Rle::new(1, w, counts.clone());
        prop_assert_eq!(r.is_ok(), extra == 0);
        if let Ok(r) = r {
            let s = r.to_compressed();
            prop_assert_eq!(Rle::counts_from_compressed(s.as_bytes()).unwrap(), counts.clone());
            let m = r.decode().unwrap();
            prop_assert_eq!(m.area(), r.area());
            // Pixel-level: expand the counts by hand.
            let mut px = vec![];
            for (i, &c) in counts.iter().enumerate() {
                px.extend(std::iter::repeat_n((i % 2) as u8, c as usize));
            }
            prop_assert_eq!(m.to_u8(), px);
        }
    }

    #[test]
    fn merge_and_iou_agree_with_pixels(
        (h, w, a) in mask_strategy(),
        seed in any::<u64>(),
    ) {
        // A second mask of the same size from a cheap LCG.
        let mut s = seed | 1;
        let b: Vec<u8> = (0..h * w).map(|_| { s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); ((s >> 60) < 6) as u8 }).collect();
        let ma = BitMask::from_u8(w, h, &a).unwrap();
        let mb = BitMask::from_u8(w, h, &b).unwrap();
        let (ra, rb) = (Rle::encode(&ma).unwrap(), Rle::encode(&mb).unwrap());
        let u = merge(&[ra.clone(), rb.clone()], false).unwrap();
        let i = merge(&[ra.clone(), rb.clone()], true).unwrap();
        prop_assert_eq!(u.decode().unwrap(), ma.or(&mb).unwrap());
        prop_assert_eq!(i.decode().unwrap(), ma.and(&mb).unwrap());
        // Merged counts are canonical: the same as encoding the result.
        prop_assert_eq!(&u, &Rle::encode(&ma.or(&mb).unwrap()).unwrap());
        let inter = ma.intersection(&mb).unwrap();
        let want = if inter == 0 { 0.0 } else { inter as f64 / ma.union(&mb).unwrap() as f64 };
        prop_assert_eq!(ra.iou(&rb, false).unwrap(), want);
        prop_assert_eq!(iou_matrix(std::slice::from_ref(&ra), std::slice::from_ref(&rb), &[]).unwrap(), vec![want]);
        let crowd = if inter == 0 { 0.0 } else { inter as f64 / ma.area() as f64 };
        prop_assert_eq!(ra.iou(&rb, true).unwrap(), crowd);
    }
}

#[test]
fn malformed_inputs_are_errors() {
    assert!(Rle::new(2, 2, vec![1, 2]).is_err());
    assert!(Rle::new(usize::MAX, 2, vec![]).is_err());
    assert!(Rle::new(70_000, 70_000, vec![]).is_err()); // > u32::MAX pixels
    for bad in ["\u{7f}", " ", "0p", "P", "ooooooooooooo0", "@", "1@"] {
        assert!(Rle::from_compressed(1, 1, bad).is_err(), "{bad:?}");
    }
    let a = Rle::empty(2, 3).unwrap();
    let b = Rle::empty(3, 2).unwrap();
    assert!(matches!(
        a.iou(&b, false),
        Err(KernelError::SizeMismatch { .. })
    ));
    assert!(merge(&[a.clone(), b.clone()], false).is_err());
    assert!(merge(&[], false).is_err());
    assert!(iou_matrix(
        std::slice::from_ref(&a),
        std::slice::from_ref(&a),
        &[true, false]
    )
    .is_err());
    // Zero-size masks.
    let z = Rle::encode(&BitMask::new(0, 5)).unwrap();
    assert_eq!(z.counts(), &[0]);
    assert_eq!(z.to_bbox(), [0.0; 4]);
    assert_eq!(z.decode().unwrap().dims(), (0, 5));
}

#[test]
fn polygon_input_errors() {
    use tog_kernels::polygon::{polygon_to_rle, polygons_to_rle};
    assert!(polygon_to_rle(&[1.0, 2.0, 3.0], 5, 5).is_err());
    assert!(polygon_to_rle(&[], 5, 5).is_err());
    assert!(polygon_to_rle(&[1.0, f64::NAN, 3.0, 4.0, 0.0, 0.0], 5, 5).is_err());
    assert!(polygon_to_rle(&[1.0, 1e300, 3.0, 4.0, 0.0, 0.0], 5, 5).is_err());
    assert!(polygon_to_rle(&[0.0, 0.0, 1e8, 0.0, 1e8, 1e8], 5, 5).is_err());
    assert!(polygons_to_rle(&[], 5, 5).is_err());
    // A single point: an empty mask of the right size.
    let r = polygon_to_rle(&[1.0, 1.0], 4, 4).unwrap();
    assert_eq!(r.counts(), &[16]);
}
