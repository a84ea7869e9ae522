//! Shared helpers of tog-sam's integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use std::collections::HashMap;
use tog_sam::{RgbImage, Sam};
use tog_testkit::{fixture_path, load_fixture};

#[path = "tiny.rs"]
mod tiny;
pub use tiny::tiny_config;

pub fn fixture(name: &str) -> HashMap<String, Tensor> {
    load_fixture(fixture_path(&format!("sam/{name}")))
}

pub fn tiny_sam() -> Sam {
    let w = fixture("tiny_sam.safetensors");
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
    Sam::new(&tiny_config(), vb).unwrap()
}

/// An `(H, W, 3)` u8 tensor as an image.
pub fn image(t: &Tensor) -> RgbImage {
    let (h, w, _) = t.dims3().unwrap();
    RgbImage::new(w, h, t.flatten_all().unwrap().to_vec1::<u8>().unwrap()).unwrap()
}
