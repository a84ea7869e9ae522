//! The whole model: image encoder, prompt encoder and mask decoder.

use crate::config::SamConfig;
use crate::image_encoder::ImageEncoderViT;
use crate::mask_decoder::MaskDecoder;
use crate::prompt_encoder::PromptEncoder;
use crate::Result;
use candle_nn::VarBuilder;

/// SAM; tensor names are Meta's checkpoint keys (`image_encoder.*`,
/// `prompt_encoder.*`, `mask_decoder.*`).
#[derive(Debug)]
pub struct Sam {
    /// The ViT image encoder.
    pub image_encoder: ImageEncoderViT,
    /// The prompt encoder.
    pub prompt_encoder: PromptEncoder,
    /// The mask decoder.
    pub mask_decoder: MaskDecoder,
    /// The configuration.
    pub config: SamConfig,
}

impl Sam {
    /// Builds SAM from a var builder over a Meta-format state dict (for the
    /// hub's transformers naming, wrap the builder with
    /// `VarBuilder::rename_f(tog_weights::sam_rename::meta_to_transformers)`). A missing or mis-shaped
    /// tensor is an error naming it.
    pub fn new(cfg: &SamConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        Ok(Sam {
            image_encoder: ImageEncoderViT::new(&cfg.encoder, vb.pp("image_encoder"))?,
            prompt_encoder: PromptEncoder::new(cfg, vb.pp("prompt_encoder"))?,
            mask_decoder: MaskDecoder::new(cfg, vb.pp("mask_decoder"))?,
            config: cfg.clone(),
        })
    }
}
