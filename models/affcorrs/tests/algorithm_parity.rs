//! AffCorrs' descriptor binning, saliency and cosine k-means against the
//! reference code (tools/parity/affcorrs.py runs UCL-AffCorrs' `_log_bin`
//! and fast_pytorch_kmeans).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use tog_affcorrs::descriptor::{cls_saliency, interleave_heads, log_bin, LOG_BINS};
use tog_affcorrs::kmeans::{cosine_kmeans, seeded_rows, KMeansConfig};
use tog_nn::testing::{fixture_path, load_fixture};

fn fixture() -> std::collections::HashMap<String, candle_core::Tensor> {
    load_fixture(fixture_path(
        env!("CARGO_MANIFEST_DIR"),
        "affcorrs/descriptor_kmeans.safetensors",
    ))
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
