//! CLIP hyper-parameters: named presets and transformers' `config.json`.

use crate::error::{ClipError, Result};
use serde::Deserialize;
use std::path::Path;

/// Text tower hyper-parameters (transformers' `text_config`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct ClipTextConfig {
    /// Token vocabulary size.
    pub vocab_size: usize,
    /// Model width.
    pub hidden_size: usize,
    /// MLP hidden width.
    pub intermediate_size: usize,
    /// Number of encoder layers.
    pub num_hidden_layers: usize,
    /// Number of attention heads.
    pub num_attention_heads: usize,
    /// Context length (77).
    pub max_position_embeddings: usize,
    /// Layer-norm epsilon.
    #[serde(default = "default_eps")]
    pub layer_norm_eps: f64,
    /// End-of-text id (default 49407, as transformers); `2` selects the legacy argmax pooling.
    #[serde(default = "default_eos")]
    pub eos_token_id: u32,
    /// Activation; only `quick_gelu` is supported.
    #[serde(default = "default_act")]
    pub hidden_act: String,
}

/// Vision tower hyper-parameters (transformers' `vision_config`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct ClipVisionConfig {
    /// Model width.
    pub hidden_size: usize,
    /// MLP hidden width.
    pub intermediate_size: usize,
    /// Number of encoder layers.
    pub num_hidden_layers: usize,
    /// Number of attention heads.
    pub num_attention_heads: usize,
    /// Input side length in pixels.
    pub image_size: usize,
    /// Patch side length in pixels.
    pub patch_size: usize,
    /// Input channels.
    #[serde(default = "default_channels")]
    pub num_channels: usize,
    /// Layer-norm epsilon.
    #[serde(default = "default_eps")]
    pub layer_norm_eps: f64,
    /// Activation; only `quick_gelu` is supported.
    #[serde(default = "default_act")]
    pub hidden_act: String,
}

/// A whole CLIP model's hyper-parameters.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct ClipConfig {
    /// Text tower.
    pub text_config: ClipTextConfig,
    /// Vision tower.
    pub vision_config: ClipVisionConfig,
    /// Width of the joint embedding space.
    pub projection_dim: usize,
}

fn default_eps() -> f64 {
    1e-5
}
// transformers' `CLIPTextConfig` default when the JSON has no `eos_token_id`.
fn default_eos() -> u32 {
    49407
}
fn default_act() -> String {
    "quick_gelu".to_string()
}
fn default_channels() -> usize {
    3
}

impl ClipConfig {
    /// `openai/clip-vit-base-patch32`.
    pub fn vit_base_patch32() -> Self {
        Self {
            text_config: ClipTextConfig {
                vocab_size: 49408,
                hidden_size: 512,
                intermediate_size: 2048,
                num_hidden_layers: 12,
                num_attention_heads: 8,
                max_position_embeddings: 77,
                layer_norm_eps: 1e-5,
                // The hub's config.json says 2, i.e. pool at the argmax id (49407).
                eos_token_id: 2,
                hidden_act: default_act(),
            },
            vision_config: ClipVisionConfig {
                hidden_size: 768,
                intermediate_size: 3072,
                num_hidden_layers: 12,
                num_attention_heads: 12,
                image_size: 224,
                patch_size: 32,
                num_channels: 3,
                layer_norm_eps: 1e-5,
                hidden_act: default_act(),
            },
            projection_dim: 512,
        }
    }

    /// Parses transformers' `config.json` text.
    pub fn from_json_str(json: &str, origin: &Path) -> Result<Self> {
        let cfg: Self = serde_json::from_str(json).map_err(|e| ClipError::Config {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|message| ClipError::Config {
            path: origin.to_path_buf(),
            message,
        })?;
        Ok(cfg)
    }

    /// Reads transformers' `config.json`.
    pub fn from_json_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ClipError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_json_str(&text, path)
    }

    fn validate(&self) -> std::result::Result<(), String> {
        let (t, v) = (&self.text_config, &self.vision_config);
        for (what, act) in [("text", &t.hidden_act), ("vision", &v.hidden_act)] {
            if act != "quick_gelu" {
                return Err(format!(
                    "{what} hidden_act {act:?} is not supported (only quick_gelu)"
                ));
            }
        }
        if t.num_attention_heads == 0 || t.hidden_size % t.num_attention_heads != 0 {
            return Err(format!(
                "text hidden_size {} not divisible by {} heads",
                t.hidden_size, t.num_attention_heads
            ));
        }
        if v.num_attention_heads == 0 || v.hidden_size % v.num_attention_heads != 0 {
            return Err(format!(
                "vision hidden_size {} not divisible by {} heads",
                v.hidden_size, v.num_attention_heads
            ));
        }
        if v.patch_size == 0 || v.image_size % v.patch_size != 0 {
            return Err(format!(
                "image_size {} not a multiple of patch_size {}",
                v.image_size, v.patch_size
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preset_validates_and_bad_json_names_the_file() {
        assert!(ClipConfig::vit_base_patch32().validate().is_ok());
        let e = ClipConfig::from_json_str("{}", Path::new("x/config.json")).unwrap_err();
        assert!(e.to_string().contains("x/config.json"), "{e}");
    }
}
