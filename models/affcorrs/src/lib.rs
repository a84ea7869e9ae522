//! # tog-affcorrs
//!
//! One-shot affordance (part) transfer as AffCorrs (RPL-CS-UCL/UCL-AffCorrs)
//! runs it, in Rust:
//!
//! - [`descriptor`]: head-interleaved facet descriptors, log-binning (17 bins,
//!   6,528-d for ViT-S/8), CLS-attention saliency;
//! - [`kmeans`]: cosine k-means (fast_pytorch_kmeans' iteration, seeded or
//!   given initial centroids);
//! - [`matching`]: source part and target clusters, soft part
//!   correspondence → the CRF's unary maps.
//!
//! Still to come (issue 11): DINO ViT-S/8 with taps, the dense CRF and the
//! engine's affordance stage.

#![warn(missing_docs)]

pub mod crf;
pub mod descriptor;
pub mod dino;
pub mod error;
pub mod kmeans;
pub mod matching;
pub mod transfer;

pub use error::{AffCorrsError, Result};
