//! AffCorrs' descriptor binning, saliency and cosine k-means against the
//! reference code (tools/parity/affcorrs.py runs UCL-AffCorrs' `_log_bin`
//! and fast_pytorch_kmeans).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use tog_affcorrs::descriptor::{cls_saliency, interleave_heads, log_bin, LOG_BINS};
use tog_affcorrs::kmeans::{cosine_kmeans, seeded_rows, KMeansConfig};
use tog_testkit::{fixture_path, load_fixture};

fn fixture() -> std::collections::HashMap<String, candle_core::Tensor> {
    load_fixture(fixture_path("affcorrs/descriptor_kmeans.safetensors"))
}

fn flat(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn interleaving_and_log_binning_equal_the_reference() {
    let f = fixture();
    let desc = interleave_heads(&flat(&f["facet"]), 3, 35, 4).unwrap();
    assert_eq!(max_abs(&desc, &flat(&f["desc"])), 0.0);
    let binned = log_bin(&desc, 5, 7, 12).unwrap();
    assert_eq!(binned.len(), 35 * LOG_BINS * 12);
    let d = max_abs(&binned, &flat(&f["binned"]));
    assert!(d <= 1e-6, "log-binned descriptors differ by {d}");
}

#[test]
fn saliency_equals_the_reference_and_flags_a_constant_map() {
    let f = fixture();
    let (s, degenerate) = cls_saliency(&flat(&f["cls_attn"]), 6, &[0, 2, 4, 5]).unwrap();
    assert!(!degenerate);
    assert!(max_abs(&s, &flat(&f["saliency"])) <= 1e-6);
    let (z, degenerate) = cls_saliency(&[0.5; 12], 2, &[0, 1]).unwrap();
    assert!(degenerate && z.iter().all(|v| *v == 0.0));
    assert!(cls_saliency(&[0.5; 12], 2, &[2]).is_err());
}

#[test]
fn kmeans_from_given_centroids_equals_fast_pytorch_kmeans() {
    let f = fixture();
    let x = flat(&f["km_x"]);
    for tag in ["km", "km2"] {
        let init = flat(&f[&format!("{tag}_init")]);
        let got = cosine_kmeans(&x, 16, &KMeansConfig::new(6), Some(&init)).unwrap();
        let labels: Vec<usize> = f[&format!("{tag}_labels")]
            .to_vec1::<i64>()
            .unwrap()
            .into_iter()
            .map(|v| v as usize)
            .collect();
        assert_eq!(got.labels, labels, "{tag}: labels");
        let d = max_abs(&got.centroids, &flat(&f[&format!("{tag}_centroids")]));
        assert!(d <= 1e-5, "{tag}: centroids differ by {d}");
        if tag == "km2" {
            assert_eq!(
                got.empty_clusters, 1,
                "a duplicated initial row leaves one cluster empty"
            );
        }
    }
}

#[test]
fn seeded_initialisation_is_deterministic_and_distinct() {
    let a = seeded_rows(100, 10, 7);
    assert_eq!(a, seeded_rows(100, 10, 7));
    let mut s = a.clone();
    s.sort_unstable();
    s.dedup();
    assert_eq!(s.len(), 10);
    assert_ne!(a, seeded_rows(100, 10, 8));
    assert_eq!(seeded_rows(3, 10, 1).len(), 3);
    // Fewer rows than clusters: every row is a centroid, the rest stay empty.
    let x = vec![1.0, 0.0, 0.0, 1.0];
    let km = cosine_kmeans(&x, 2, &KMeansConfig::new(4), None).unwrap();
    assert_eq!(km.empty_clusters, 2);
    assert!(km.centroids.iter().all(|v| v.is_finite()));
}

#[test]
fn degenerate_inputs_are_errors_or_defined() {
    assert!(log_bin(&[], 0, 0, 4).is_err());
    assert!(log_bin(&[0.0; 7], 1, 2, 4).is_err());
    // A 1x1 grid: every neighbour clamps to the cell itself.
    let b = log_bin(&[1.0, 2.0], 1, 1, 2).unwrap();
    assert_eq!(b, [1.0, 2.0].repeat(LOG_BINS));
    assert!(cosine_kmeans(&[0.0; 5], 2, &KMeansConfig::new(1), None).is_err());
    assert!(cosine_kmeans(&[1.0; 4], 2, &KMeansConfig::new(0), None).is_err());
    // All-zero rows: no NaN.
    let km = cosine_kmeans(&[0.0; 8], 2, &KMeansConfig::new(2), None).unwrap();
    assert!(km.centroids.iter().all(|v| v.is_finite()));
}

#[test]
fn lanczos_loading_is_pillow_exact() {
    let f = fixture();
    let src = f["lanczos_src"]
        .flatten_all()
        .unwrap()
        .to_vec1::<u8>()
        .unwrap();
    for (key, w, h) in [("lanczos_down", 77, 58), ("lanczos_up", 341, 256)] {
        let want = f[key].flatten_all().unwrap().to_vec1::<u8>().unwrap();
        let got =
            tog_nn::resize::resize_u8(&src, 120, 90, 3, w, h, tog_nn::resize::Filter::Lanczos)
                .unwrap();
        assert_eq!(got, want, "{key}");
    }
}

/// AffCorrs_V1's clustering and part scores (the CRF's unary maps) on given
/// descriptors, both sides' k-means started from the first k rows.
#[test]
fn part_matching_equals_affcorrs_v1() {
    use tog_affcorrs::matching::{part_scores, target_clusters, GridDescriptors, MatchConfig};
    let f = load_fixture(fixture_path("affcorrs/matching.safetensors"));
    let src = flat(&f["src"]);
    let tgt = flat(&f["tgt"]);
    let as_bools = |t: &candle_core::Tensor| -> Vec<bool> {
        t.flatten_all()
            .unwrap()
            .to_vec1::<u8>()
            .unwrap()
            .into_iter()
            .map(|v| v != 0)
            .collect()
    };
    let parts_all = as_bools(&f["parts"]);
    let parts: Vec<Vec<bool>> = parts_all.chunks(12 * 14).map(<[bool]>::to_vec).collect();
    let fg = as_bools(&f["fg"]);
    let cfg = MatchConfig {
        n_kq: 4,
        n_kt: 12,
        n_kt_bg: 6,
        first_rows_init: true,
        ..MatchConfig::default()
    };
    let target = GridDescriptors {
        data: &tgt,
        rows: 20,
        cols: 22,
        dim: 24,
    };
    let source = GridDescriptors {
        data: &src,
        rows: 12,
        cols: 14,
        dim: 24,
    };
    let clusters = target_clusters(&target, &fg, &cfg).unwrap();
    let want: Vec<usize> = f["assignment"]
        .to_vec1::<i64>()
        .unwrap()
        .into_iter()
        .map(|v| v as usize)
        .collect();
    assert_eq!(clusters.assignment, want, "target patch → cluster");
    let scores = part_scores(&source, &parts, &clusters, &cfg).unwrap();
    let want_score = flat(&f["score"]);
    let want_const = flat(&f["not_part"]);
    for (k, s) in scores.iter().enumerate() {
        let d = max_abs(&s.score, &want_score[k * 440..(k + 1) * 440]);
        assert!(d <= 1e-5, "part {k}: scores differ by {d}");
        assert!(want_const[k * 440..(k + 1) * 440]
            .iter()
            .all(|v| (v - s.not_part).abs() < 1e-7));
        assert!(s.diagnostics.is_empty(), "{:?}", s.diagnostics);
    }
    // A part that covers no patch: an empty region with a diagnostic, no NaN.
    let none = vec![vec![false; 12 * 14]];
    let s = part_scores(&source, &none, &clusters, &cfg).unwrap();
    assert!(s[0].score.iter().all(|v| *v == 0.0) && !s[0].diagnostics.is_empty());
    // Fewer foreground patches than clusters: defined, with a diagnostic.
    let mut few = vec![false; 440];
    few[100] = true;
    let c = target_clusters(&target, &few, &cfg).unwrap();
    assert!(!c.diagnostics.is_empty());
    assert!(part_scores(&source, &parts, &c, &cfg)
        .unwrap()
        .iter()
        .all(|p| p.score.iter().all(|v| v.is_finite())));
}
