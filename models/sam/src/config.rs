//! SAM hyper-parameters with the named presets of segment-anything's `build_sam.py`.

/// The ViT image encoder's hyper-parameters (`ImageEncoderViT`).
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderConfig {
    /// Side of the square network input (1024 for the released models).
    pub img_size: usize,
    /// Patch side (16).
    pub patch_size: usize,
    /// Input channels (3).
    pub in_chans: usize,
    /// Token width.
    pub embed_dim: usize,
    /// Number of transformer blocks.
    pub depth: usize,
    /// Attention heads per block.
    pub num_heads: usize,
    /// MLP hidden width as a multiple of `embed_dim` (4).
    pub mlp_ratio: usize,
    /// Channels of the output embedding (256).
    pub out_chans: usize,
    /// Whether the QKV projection has a bias (true).
    pub qkv_bias: bool,
    /// Decomposed relative positions in attention (true).
    pub use_rel_pos: bool,
    /// Absolute position embedding (true).
    pub use_abs_pos: bool,
    /// Window side of windowed blocks (14); 0 means every block is global.
    pub window_size: usize,
    /// Indices of blocks with global attention.
    pub global_attn_indexes: Vec<usize>,
}

impl EncoderConfig {
    /// Side of the image embedding grid (`img_size / patch_size`, 64 for the released models).
    pub fn grid(&self) -> usize {
        self.img_size / self.patch_size.max(1)
    }

    fn released(embed_dim: usize, depth: usize, num_heads: usize, global: [usize; 4]) -> Self {
        EncoderConfig {
            img_size: 1024,
            patch_size: 16,
            in_chans: 3,
            embed_dim,
            depth,
            num_heads,
            mlp_ratio: 4,
            out_chans: 256,
            qkv_bias: true,
            use_rel_pos: true,
            use_abs_pos: true,
            window_size: 14,
            global_attn_indexes: global.to_vec(),
        }
    }
}

/// The whole model: encoder, prompt encoder, mask decoder and pixel statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct SamConfig {
    /// Image encoder.
    pub encoder: EncoderConfig,
    /// Prompt/decoder token width (`prompt_embed_dim`, 256); must equal `encoder.out_chans`.
    pub prompt_embed_dim: usize,
    /// Hidden channels of the mask-input downscaler (16).
    pub mask_in_chans: usize,
    /// Masks predicted in multimask mode (3).
    pub num_multimask_outputs: usize,
    /// Layers of the IoU head (3).
    pub iou_head_depth: usize,
    /// Hidden width of the IoU head (256).
    pub iou_head_hidden_dim: usize,
    /// Two-way transformer blocks (2).
    pub decoder_depth: usize,
    /// Two-way transformer heads (8).
    pub decoder_heads: usize,
    /// Two-way transformer MLP width (2048).
    pub decoder_mlp_dim: usize,
    /// Logit threshold that binarises masks (0.0).
    pub mask_threshold: f32,
    /// Pixel mean on the 0–255 scale, RGB.
    pub pixel_mean: [f32; 3],
    /// Pixel standard deviation on the 0–255 scale, RGB.
    pub pixel_std: [f32; 3],
}

impl SamConfig {
    fn with_encoder(encoder: EncoderConfig) -> Self {
        SamConfig {
            encoder,
            prompt_embed_dim: 256,
            mask_in_chans: 16,
            num_multimask_outputs: 3,
            iou_head_depth: 3,
            iou_head_hidden_dim: 256,
            decoder_depth: 2,
            decoder_heads: 8,
            decoder_mlp_dim: 2048,
            mask_threshold: 0.0,
            pixel_mean: [123.675, 116.28, 103.53],
            pixel_std: [58.395, 57.12, 57.375],
        }
    }

    /// ViT-B (`sam_vit_b_01ec64.pth`): width 768, 12 blocks, 12 heads, global at 2, 5, 8, 11.
    pub fn vit_b() -> Self {
        Self::with_encoder(EncoderConfig::released(768, 12, 12, [2, 5, 8, 11]))
    }

    /// ViT-L (`sam_vit_l_0b3195.pth`): width 1024, 24 blocks, 16 heads, global at 5, 11, 17, 23.
    pub fn vit_l() -> Self {
        Self::with_encoder(EncoderConfig::released(1024, 24, 16, [5, 11, 17, 23]))
    }

    /// ViT-H (`sam_vit_h_4b8939.pth`): width 1280, 32 blocks, 16 heads, global at 7, 15, 23, 31.
    pub fn vit_h() -> Self {
        Self::with_encoder(EncoderConfig::released(1280, 32, 16, [7, 15, 23, 31]))
    }

    /// Side of the image embedding grid.
    pub fn embedding_size(&self) -> usize {
        self.encoder.grid()
    }

    /// Checks the internal consistency the networks rely on.
    pub fn validate(&self) -> crate::Result<()> {
        let e = &self.encoder;
        let bad = |m: String| Err(crate::error::input(m));
        if e.patch_size == 0 || !e.img_size.is_multiple_of(e.patch_size) || e.img_size == 0 {
            return bad(format!(
                "img_size {} is not a positive multiple of patch_size {}",
                e.img_size, e.patch_size
            ));
        }
        if e.num_heads == 0 || !e.embed_dim.is_multiple_of(e.num_heads) {
            return bad(format!(
                "embed_dim {} is not divisible by num_heads {}",
                e.embed_dim, e.num_heads
            ));
        }
        if self.prompt_embed_dim != e.out_chans {
            return bad(format!(
                "prompt_embed_dim {} must equal encoder out_chans {}",
                self.prompt_embed_dim, e.out_chans
            ));
        }
        if self.decoder_heads == 0
            || !(self.prompt_embed_dim / 2).is_multiple_of(self.decoder_heads)
            || !self.prompt_embed_dim.is_multiple_of(8)
        {
            return bad(format!(
                "prompt_embed_dim {} must be a multiple of 8 and half of it divisible by decoder_heads {}",
                self.prompt_embed_dim, self.decoder_heads
            ));
        }
        if !self.prompt_embed_dim.is_multiple_of(2) || !self.mask_in_chans.is_multiple_of(4) {
            return bad("prompt_embed_dim must be even and mask_in_chans a multiple of 4".into());
        }
        Ok(())
    }
}
