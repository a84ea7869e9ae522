//! Shared helpers of tog-sam's integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use std::collections::HashMap;
use tog_nn::testing::{fixture_path, load_fixture};
use tog_sam::{EncoderConfig, RgbImage, Sam, SamConfig};

/// The tiny SAM built by tools/parity/sam.py.
pub fn tiny_config() -> SamConfig {
    let mut cfg = SamConfig::vit_b();
    cfg.encoder = EncoderConfig {
        img_size: 256,
        patch_size: 16,
        in_chans: 3,
        embed_dim: 64,
        depth: 2,
        num_heads: 4,
        mlp_ratio: 4,
        out_chans: 64,
        qkv_bias: true,
        use_rel_pos: true,
        use_abs_pos: true,
        window_size: 5,
        global_attn_indexes: vec![1],
    };
    cfg.prompt_embed_dim = 64;
    cfg.iou_head_hidden_dim = 64;
    cfg.decoder_heads = 4;
    cfg.decoder_mlp_dim = 256;
    cfg
}

pub fn fixture(name: &str) -> HashMap<String, Tensor> {
    load_fixture(fixture_path(
        env!("CARGO_MANIFEST_DIR"),
        &format!("sam/{name}"),
    ))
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
