//! # tog-kernels
//!
//! The plain-Rust arithmetic under tog: bit-packed masks and their pairwise
//! statistics, COCO run-length encoding (byte-compatible with pycocotools),
//! axis-aligned and rotated rectangles with their IoUs and NMS, and
//! connected components. No tensor library underneath.

#![cfg_attr(docsrs, feature(doc_cfg))]

pub mod bitmask;
pub mod boxes;
pub mod components;
pub mod error;
pub mod pairwise;
pub mod polygon;
pub mod popcount;
pub mod rle;
pub mod rotated;
pub mod transform;

pub use bitmask::{BitMask, PixelBox};
pub use error::{KernelError, Result};
pub use rle::Rle;
pub use rotated::RotatedRect;
