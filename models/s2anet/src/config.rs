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
///
/// JSON (serde) keys are the field names. The head depths are
/// `fam_stacked_convs` and `odm_stacked_convs`; a config written before they
/// were separate has one `stacked_convs`, which still sets both (each
/// overridden by its own key when that is present too), and a config with
/// none of the three gets mmrotate's 2 and 2.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "ConfigJson")]
pub struct S2ANetConfig {
    /// The backbone (headless: `num_classes` must be `None`).
    pub backbone: ResNetConfig,
    /// FPN output channels (`neck.out_channels`, 256).
    pub fpn_channels: usize,
    /// Head channels (`feat_channels`, 256; also AlignConv's). Must be a multiple of 8 (the ODM's orientations).
    pub feat_channels: usize,
    /// 3×3 conv + ReLU layers in each FAM branch (`fam_head.stacked_convs`,
    /// 2 in mmrotate's configs): `fam_head.{reg,cls}_convs.{0..n}`.
    pub fam_stacked_convs: usize,
    /// 3×3 conv + ReLU layers in each ODM branch: `odm_head.{reg,cls}_convs.{0..n}`.
    /// mmrotate's `ODMRefineHead` passes `stacked_convs=2` to its parent
    /// whatever `odm_head.stacked_convs` says, so every mmrotate checkpoint
    /// has 2 here, even with a deeper FAM.
    pub odm_stacked_convs: usize,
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
            fam_stacked_convs: 2,
            odm_stacked_convs: 2,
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

    /// With a FAM of `n` stacked convolutions per branch (the ODM keeps its depth).
    pub fn with_fam_stacked_convs(mut self, n: usize) -> Self {
        self.fam_stacked_convs = n;
        self
    }

    /// Reads a JSON config (every field but the head depths, see
    /// [`S2ANetConfig`]; the parity fixtures use one).
    pub fn from_json_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| S2ANetError::Config {
            message: format!("{}: {e}", path.display()),
        })?;
        Self::from_json_str(&text).map_err(|e| S2ANetError::Config {
            message: format!("{}: {e}", path.display()),
        })
    }

    /// Parses and validates a JSON config.
    pub fn from_json_str(text: &str) -> Result<Self> {
        let cfg: Self = serde_json::from_str(text).map_err(|e| S2ANetError::Config {
            message: e.to_string(),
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
        if self.fpn_channels == 0
            || self.feat_channels == 0
            || self.fam_stacked_convs == 0
            || self.odm_stacked_convs == 0
        {
            return bad(
                "channels, fam_stacked_convs and odm_stacked_convs must be positive".into(),
            );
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

/// The JSON form [`S2ANetConfig`] is read from: its fields, with the head
/// depths optional and the older single `stacked_convs`.
#[derive(Deserialize)]
struct ConfigJson {
    backbone: ResNetConfig,
    fpn_channels: usize,
    feat_channels: usize,
    #[serde(default)]
    stacked_convs: Option<usize>,
    #[serde(default)]
    fam_stacked_convs: Option<usize>,
    #[serde(default)]
    odm_stacked_convs: Option<usize>,
    num_classes: usize,
    strides: [usize; 5],
    anchor_scale: f32,
    angle_version: AngleVersion,
    test_scale: usize,
    pad_divisor: usize,
    test: TestConfig,
}

impl From<ConfigJson> for S2ANetConfig {
    fn from(j: ConfigJson) -> Self {
        /// mmrotate's depth of both heads.
        const MMROTATE_DEPTH: usize = 2;
        let both = j.stacked_convs.unwrap_or(MMROTATE_DEPTH);
        Self {
            backbone: j.backbone,
            fpn_channels: j.fpn_channels,
            feat_channels: j.feat_channels,
            fam_stacked_convs: j.fam_stacked_convs.unwrap_or(both),
            odm_stacked_convs: j.odm_stacked_convs.unwrap_or(both),
            num_classes: j.num_classes,
            strides: j.strides,
            anchor_scale: j.anchor_scale,
            angle_version: j.angle_version,
            test_scale: j.test_scale,
            pad_divisor: j.pad_divisor,
            test: j.test,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stacked_convs_still_sets_both_heads_and_the_new_keys_override_it() {
        let mut v = serde_json::to_value(S2ANetConfig::r50_fpn_le135()).unwrap();
        let o = v.as_object_mut().map(std::mem::take).unwrap_or_default();
        let with = |pairs: &[(&str, usize)]| {
            let mut o = o.clone();
            o.remove("fam_stacked_convs");
            o.remove("odm_stacked_convs");
            for (k, n) in pairs {
                o.insert((*k).into(), (*n).into());
            }
            serde_json::from_value::<S2ANetConfig>(serde_json::Value::Object(o))
                .map(|c| (c.fam_stacked_convs, c.odm_stacked_convs))
                .map_err(|e| e.to_string())
        };
        assert_eq!(with(&[]), Ok((2, 2)));
        assert_eq!(with(&[("stacked_convs", 3)]), Ok((3, 3)));
        assert_eq!(
            with(&[("stacked_convs", 4), ("odm_stacked_convs", 2)]),
            Ok((4, 2))
        );
        assert_eq!(with(&[("fam_stacked_convs", 4)]), Ok((4, 2)));
        // What is written reads back the same.
        let c = S2ANetConfig::r50_fpn_le135().with_fam_stacked_convs(4);
        let text = serde_json::to_string(&c).unwrap();
        assert!(text.contains("\"fam_stacked_convs\":4") && !text.contains("\"stacked_convs\""));
        assert_eq!(S2ANetConfig::from_json_str(&text).ok(), Some(c));
    }
}
