//! DINO ViT hyper-parameters and presets.

/// The shape of a DINO v1 ViT (timm `VisionTransformer`, torch-hub `dino_vit*`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DinoConfig {
    /// Token width `D`.
    pub embed_dim: usize,
    /// Number of transformer blocks.
    pub depth: usize,
    /// Attention heads; `embed_dim` must be a multiple.
    pub num_heads: usize,
    /// Patch side `p` (the patch convolution is `p × p`).
    pub patch_size: usize,
    /// MLP hidden width (4·D in every DINO model).
    pub mlp_dim: usize,
    /// Side `G` of the checkpoint's position-embedding grid (`pos_embed` is `(1, 1 + G², D)`).
    pub pos_grid: usize,
    /// Input channels.
    pub in_chans: usize,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
}

impl DinoConfig {
    /// Reads a JSON config (this struct's fields).
    pub fn from_json_file(path: impl AsRef<std::path::Path>) -> crate::Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|e| crate::AffCorrsError::Input(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| crate::AffCorrsError::Input(format!("{}: {e}", path.display())))
    }

    /// ViT-S/8: `timm/vit_small_patch8_224.dino`, torch-hub `dino_vits8`
    /// (`dino_deitsmall8_pretrain.pth`): D 384, 12 blocks, 6 heads, grid 28.
    pub fn vit_small_patch8() -> Self {
        Self {
            embed_dim: 384,
            depth: 12,
            num_heads: 6,
            patch_size: 8,
            mlp_dim: 1536,
            pos_grid: 28,
            in_chans: 3,
            layer_norm_eps: 1e-6,
        }
    }

    /// ViT-B/8: `timm/vit_base_patch8_224.dino`, torch-hub `dino_vitb8`: D 768, 12 blocks, 12 heads.
    pub fn vit_base_patch8() -> Self {
        Self {
            embed_dim: 768,
            depth: 12,
            num_heads: 12,
            mlp_dim: 3072,
            ..Self::vit_small_patch8()
        }
    }

    /// The tiny random model of the parity fixture (`tools/parity/dino.py`):
    /// D 32, 4 blocks, 4 heads, patch 8, grid 28.
    pub fn tiny() -> Self {
        Self {
            embed_dim: 32,
            depth: 4,
            num_heads: 4,
            mlp_dim: 128,
            ..Self::vit_small_patch8()
        }
    }

    /// Width of one head.
    pub fn head_dim(&self) -> usize {
        self.embed_dim / self.num_heads.max(1)
    }
}
