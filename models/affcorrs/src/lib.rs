//! # tog-affcorrs
//!
//! One-shot affordance (part) transfer as AffCorrs (RPL-CS-UCL/UCL-AffCorrs)
//! runs it, in Rust:
//!
//! - [`dino`]: DINO v1 ViT (S/8, B/8) with AffCorrs' stride override, the
//!   bicubic position-embedding interpolation and taps on any block's
//!   facets and attention;
//! - [`descriptor`]: head-interleaved facet descriptors, log-binning (17 bins,
//!   6,528-d for ViT-S/8), CLS-attention saliency;
//! - [`kmeans`]: cosine k-means (fast_pytorch_kmeans' iteration, seeded or
//!   given initial centroids);
//! - [`matching`]: source part and target clusters, soft part
//!   correspondence → the CRF's unary maps;
//! - [`crf`]: the dense CRF on a permutohedral lattice, as pydensecrf;
//! - [`transfer`]: the whole call, image and mask in, part masks out (with
//!   the target's clusters kept for further questions on it).
//!
//! The engine's affordance stage `affcorrs` (`tog_engine::adapters::affcorrs`)
//! wraps [`transfer`]. The semantics are summarised in `docs/reference.md`
//! ("DINO and AffCorrs").
//!
//! Upstream reference (each repository at a pinned commit; `tools/parity/dino.py`
//! reads DINO and the AffCorrs extractor at these same commits):
//! - UCL-AffCorrs: [`models/extractor.py`](https://github.com/RPL-CS-UCL/UCL-AffCorrs/blob/7ce9060180f7420bb77bd4bee612cddf9d677f9b/models/extractor.py)
//!   (`ViTExtractor`), [`models/aff_corrs.py`](https://github.com/RPL-CS-UCL/UCL-AffCorrs/blob/7ce9060180f7420bb77bd4bee612cddf9d677f9b/models/aff_corrs.py)
//!   (`AffCorrs_V1`), [`models/crf.py`](https://github.com/RPL-CS-UCL/UCL-AffCorrs/blob/7ce9060180f7420bb77bd4bee612cddf9d677f9b/models/crf.py),
//!   [`config/default_config.yaml`](https://github.com/RPL-CS-UCL/UCL-AffCorrs/blob/7ce9060180f7420bb77bd4bee612cddf9d677f9b/config/default_config.yaml);
//! - DINO: [`vision_transformer.py`](https://github.com/facebookresearch/dino/blob/7c446df5b9f45747937fb0d72314eb9f7b66930a/vision_transformer.py);
//! - the k-means: fast_pytorch_kmeans'
//!   [`kmeans.py`](https://github.com/DeMoriarty/fast_pytorch_kmeans/blob/af4fc26f5409f27eafbd3e34091384392d060cac/fast_pytorch_kmeans/kmeans.py);
//! - the dense CRF: pydensecrf's
//!   [`densecrf/src/densecrf.cpp`](https://github.com/lucasb-eyer/pydensecrf/blob/2723c7fa4f2ead16ae1ce3d8afe977724bb8f87f/pydensecrf/densecrf/src/densecrf.cpp) and
//!   [`densecrf/src/permutohedral.cpp`](https://github.com/lucasb-eyer/pydensecrf/blob/2723c7fa4f2ead16ae1ce3d8afe977724bb8f87f/pydensecrf/densecrf/src/permutohedral.cpp).

#![warn(missing_docs)]

pub mod crf;
pub mod descriptor;
pub mod dino;
pub mod error;
pub mod kmeans;
pub mod matching;
pub mod transfer;

pub use error::{AffCorrsError, Result};
