//! The tiny SAM's hyper-parameters, as tools/parity/sam.py builds it. One
//! definition for every test that loads `tests/fixtures/sam/tiny_sam*.safetensors`
//! (tog-sam's own tests, and tog-engine's adapter test via `#[path]`).
//! `tests/fixtures/sam/tiny_sam_config.json` is the same configuration as
//! JSON for the CLI's `--sam-config` (the CLI tests cannot name tog-sam);
//! engine/tests/kb_prompted.rs checks that the two agree.

use tog_sam::{EncoderConfig, SamConfig};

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
