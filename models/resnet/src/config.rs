//! ResNet hyper-parameters, with torchvision's presets.

use serde::{Deserialize, Serialize};

use crate::error::{ResNetError, Result};

/// The residual block of a network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Block {
    /// Two 3×3 convolutions, expansion 1 (ResNet-18/34).
    Basic,
    /// 1×1 → 3×3 → 1×1, expansion 4, stride on the 3×3 (torchvision's "ResNet v1.5"; ResNet-50/101/152).
    Bottleneck,
}

impl Block {
    /// Output channels per stage width.
    pub fn expansion(self) -> usize {
        match self {
            Block::Basic => 1,
            Block::Bottleneck => 4,
        }
    }
}

/// A torchvision-layout ResNet (`torchvision.models.resnet.ResNet`).
///
/// `widths` are torchvision's `planes` of `layer1..layer4` (64, 128, 256,
/// 512); a stage outputs `width · expansion` channels. A bottleneck's inner
/// width is `width · width_per_group / 64` (torchvision's formula with
/// `groups = 1`). `stem_width` is the output of `conv1` (64 in torchvision);
/// smaller stage and stem widths exist for tests.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResNetConfig {
    /// Residual block type.
    pub block: Block,
    /// Blocks per stage (`layer1..layer4`).
    pub layers: [usize; 4],
    /// Stage widths (`planes`).
    #[serde(default = "default_widths")]
    pub widths: [usize; 4],
    /// Channels out of the 7×7 stem convolution.
    #[serde(default = "default_stem")]
    pub stem_width: usize,
    /// torchvision's `width_per_group` (bottleneck inner width scale; 64 = plain ResNet).
    #[serde(default = "default_stem")]
    pub width_per_group: usize,
    /// Classes of the `fc` head; `None` for a headless backbone (no `fc` tensors needed).
    #[serde(default)]
    pub num_classes: Option<usize>,
    /// Batch-norm epsilon (torchvision: 1e-5).
    #[serde(default = "default_eps")]
    pub bn_eps: f64,
}

fn default_widths() -> [usize; 4] {
    [64, 128, 256, 512]
}
fn default_stem() -> usize {
    64
}
fn default_eps() -> f64 {
    1e-5
}

impl ResNetConfig {
    fn preset(block: Block, layers: [usize; 4]) -> Self {
        Self {
            block,
            layers,
            widths: default_widths(),
            stem_width: 64,
            width_per_group: 64,
            num_classes: Some(1000),
            bn_eps: 1e-5,
        }
    }

    /// torchvision `resnet18` (ImageNet head, 1000 classes).
    pub fn resnet18() -> Self {
        Self::preset(Block::Basic, [2, 2, 2, 2])
    }

    /// torchvision `resnet34`.
    pub fn resnet34() -> Self {
        Self::preset(Block::Basic, [3, 4, 6, 3])
    }

    /// torchvision `resnet50`.
    pub fn resnet50() -> Self {
        Self::preset(Block::Bottleneck, [3, 4, 6, 3])
    }

    /// torchvision `resnet101`.
    pub fn resnet101() -> Self {
        Self::preset(Block::Bottleneck, [3, 4, 23, 3])
    }

    /// The preset named `resnet18|resnet34|resnet50|resnet101`.
    pub fn named(name: &str) -> Option<Self> {
        Some(match name {
            "resnet18" => Self::resnet18(),
            "resnet34" => Self::resnet34(),
            "resnet50" => Self::resnet50(),
            "resnet101" => Self::resnet101(),
            _ => return None,
        })
    }

    /// With `n` classes in the head (`None`: no head).
    pub fn with_classes(mut self, n: Option<usize>) -> Self {
        self.num_classes = n;
        self
    }

    /// Reads a JSON config (the fields of this struct; missing optional fields take torchvision's values).
    pub fn from_json_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ResNetError::Config {
            message: format!("{}: {e}", path.display()),
        })?;
        let cfg: Self = serde_json::from_str(&text).map_err(|e| ResNetError::Config {
            message: format!("{}: {e}", path.display()),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks that the sizes make a network.
    pub fn validate(&self) -> Result<()> {
        if self.layers.contains(&0) || self.widths.contains(&0) || self.stem_width == 0 {
            return Err(ResNetError::Config {
                message: format!(
                    "every stage needs at least one block and positive widths: {self:?}"
                ),
            });
        }
        if self.block == Block::Basic && self.width_per_group != 64 {
            return Err(ResNetError::Config {
                message: "basic blocks only support width_per_group = 64 (as torchvision)".into(),
            });
        }
        if self.block == Block::Bottleneck && self.width_per_group == 0 {
            return Err(ResNetError::Config {
                message: "width_per_group must be positive".into(),
            });
        }
        if self.num_classes == Some(0) {
            return Err(ResNetError::Config {
                message: "num_classes must be positive (or absent for a headless backbone)".into(),
            });
        }
        Ok(())
    }

    /// Channels of stage `i` (0-based: C2 = 0 … C5 = 3).
    pub fn stage_channels(&self, i: usize) -> usize {
        self.widths[i] * self.block.expansion()
    }

    /// Channels of the pooled embedding (C5's).
    pub fn embedding_dim(&self) -> usize {
        self.stage_channels(3)
    }

    /// Inner width of a bottleneck of stage `i`.
    pub fn inner_width(&self, i: usize) -> usize {
        match self.block {
            Block::Basic => self.widths[i],
            Block::Bottleneck => self.widths[i] * self.width_per_group / 64,
        }
    }
}
