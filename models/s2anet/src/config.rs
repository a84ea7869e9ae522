//! S²A-Net hyper-parameters, with mmrotate's `s2anet_r50_fpn_1x_dota_le135` as the preset.

use serde::{Deserialize, Serialize};
use tog_resnet::ResNetConfig;

use crate::error::{Result, S2ANetError};

/// How a box angle is normalized (mmrotate's `angle_version`).
///
/// The weights do not record it: a checkpoint trained for another version
/// loads without error and decodes angles into the wrong range, so the
/// version is part of the configuration the caller vouches for. mmrotate
/// 0.3.4 ships S²A-Net configs only for `le135`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleVersion {
    /// `(a + π/4) mod π − π/4` ∈ [−π/4, 3π/4) (floor modulo).
    Le135,
    /// `(a + π/2) mod π − π/2` ∈ [−π/2, π/2).
    Le90,
}

/// Test-time post-processing (mmrotate's `test_cfg`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TestConfig {
    /// Candidates kept per level before decoding, by their best class score (`nms_pre`).
    pub nms_pre: usize,
    /// A (box, class) pair is kept when its score is strictly above this (`score_thr`).
    pub score_thr: f32,
    /// Rotated NMS suppresses a box whose IoU with a kept one is ≥ this (`nms.iou_thr`).
    pub iou_thr: f32,
    /// Detections kept after NMS (`max_per_img`).
    pub max_per_img: usize,
}

impl Default for TestConfig {
    fn default() -> Self {
        Self {
            nms_pre: 2000,
            score_thr: 0.05,
            iou_thr: 0.1,
            max_per_img: 2000,
        }
    }
}

/// An S²A-Net: a torchvision-layout ResNet under `backbone.`, mmdet's FPN
/// (P3–P7, P6 from C5), the FAM head, one AlignConv per level and the ODM head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct S2ANetConfig {
    /// The backbone (headless: `num_classes` must be `None`).
    pub backbone: ResNetConfig,
    /// FPN output channels (`neck.out_channels`, 256).
    pub fpn_channels: usize,
    /// Head channels (`feat_channels`, 256; also AlignConv's). Must be a multiple of 8 (the ODM's orientations).
    pub feat_channels: usize,
    /// 3×3 conv + ReLU layers per head branch (`stacked_convs`, 2).
    pub stacked_convs: usize,
    /// Object classes (15 for DOTA, 1 for grasps); read it from `odm_head.odm_cls.weight`.
    pub num_classes: usize,
    /// Strides of P3..P7.
    pub strides: [usize; 5],
    /// Anchor side in strides (`scales=[4]`: a `4s × 4s` square per location).
    pub anchor_scale: f32,
    /// Angle normalization of both heads' decoders.
    pub angle_version: AngleVersion,
    /// The test resize: fit the image into `test_scale × test_scale` keeping its aspect ratio.
    pub test_scale: usize,
    /// Zero padding bottom/right to a multiple of this.
    pub pad_divisor: usize,
    /// Post-processing.
    pub test: TestConfig,
}

impl S2ANetConfig {
    /// mmrotate 0.3.4 `configs/s2anet/s2anet_r50_fpn_1x_dota_le135.py` (15 classes).
    pub fn r50_fpn_le135() -> Self {
        Self {
            backbone: ResNetConfig::resnet50().with_classes(None),
            fpn_channels: 256,
            feat_channels: 256,
            stacked_convs: 2,
            num_classes: 15,
            strides: [8, 16, 32, 64, 128],
            anchor_scale: 4.0,
            angle_version: AngleVersion::Le135,
            test_scale: 1024,
            pad_divisor: 32,
            test: TestConfig::default(),
        }
    }

    /// With `n` classes (a grasp detector has 1).
    pub fn with_classes(mut self, n: usize) -> Self {
        self.num_classes = n;
        self
    }

    /// Reads a JSON config (every field; the parity fixtures use one).
    pub fn from_json_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| S2ANetError::Config {
            message: format!("{}: {e}", path.display()),
        })?;
        let cfg: Self = serde_json::from_str(&text).map_err(|e| S2ANetError::Config {
            message: format!("{}: {e}", path.display()),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks that the sizes make a network.
    pub fn validate(&self) -> Result<()> {
        let bad = |message: String| Err(S2ANetError::Config { message });
        self.backbone.validate().map_err(|e| S2ANetError::Config {
            message: e.to_string(),
        })?;
        if self.backbone.num_classes.is_some() {
            return bad("the backbone must be headless (backbone.num_classes = null)".into());
        }
        if self.fpn_channels == 0 || self.feat_channels == 0 || self.stacked_convs == 0 {
            return bad("channels and stacked_convs must be positive".into());
        }
        if !self.feat_channels.is_multiple_of(8) {
            return bad(format!(
                "feat_channels {} is not a multiple of 8 (ORConv2d's 8 rotations)",
                self.feat_channels
            ));
        }
        if self.fpn_channels != self.feat_channels {
            return bad(format!(
                "fpn_channels {} must equal feat_channels {} (AlignConv maps FPN levels to head inputs)",
                self.fpn_channels, self.feat_channels
            ));
        }
        if self.num_classes == 0 {
            return bad("num_classes must be positive".into());
        }
        if self.strides.contains(&0) || self.test_scale == 0 || self.pad_divisor == 0 {
            return bad("strides, test_scale and pad_divisor must be positive".into());
        }
        if !(self.anchor_scale.is_finite() && self.anchor_scale > 0.0) {
            return bad(format!(
                "anchor_scale {} must be positive",
                self.anchor_scale
            ));
        }
        if self.test.nms_pre == 0 || self.test.max_per_img == 0 {
            return bad("nms_pre and max_per_img must be positive".into());
        }
        Ok(())
    }
}
