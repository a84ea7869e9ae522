//! The whole network: backbone → FPN → per level FAM boxes → AlignConv → ODM.
//!
//! Key names are mmrotate's: `backbone.*` (torchvision ResNet names),
//! `neck.*`, `fam_head.*`, `align_conv.ac.{0..4}.deform_conv.weight`,
//! `odm_head.*`.

use candle_nn::VarBuilder;
use tog_nn::conv::FeatureMap;
use tog_resnet::ResNet;

use crate::coder::{decode, level_anchors, RBox};
use crate::config::S2ANetConfig;
use crate::error::{Result, S2ANetError};
use crate::fpn::Fpn;
use crate::heads::{AlignConv, FamHead, OdmHead};

/// What the network computes on one level (stride `stride`, `height × width` locations, row-major).
#[derive(Clone, Debug)]
pub struct LevelOutput {
    /// The level's stride in input pixels.
    pub stride: usize,
    /// Rows of the level's map.
    pub height: usize,
    /// Columns of the level's map.
    pub width: usize,
    /// The FAM's refined boxes (decoded against the level's anchors, no
    /// clamp), one per location, in padded-input pixels: the ODM's anchors.
    pub rois: Vec<RBox>,
    /// AlignConv's output `(1, H, W, C)`, kept only when asked for
    /// ([`S2ANet::forward_levels`] with `keep_aligned`).
    pub aligned: Option<FeatureMap>,
    /// ODM class logits, `H·W × classes` row-major (before the sigmoid).
    pub logits: Vec<f32>,
    /// ODM box deltas, `H·W × 5`.
    pub deltas: Vec<f32>,
}

/// S²A-Net at inference (batch 1).
#[derive(Clone, Debug)]
pub struct S2ANet {
    cfg: S2ANetConfig,
    backbone: ResNet,
    neck: Fpn,
    fam: FamHead,
    align: Vec<AlignConv>,
    odm: OdmHead,
}

impl S2ANet {
    /// Builds the network from mmrotate-named tensors. A missing or
    /// mis-shaped tensor is an error naming it.
    pub fn new(cfg: &S2ANetConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let backbone = ResNet::new(&cfg.backbone, vb.pp("backbone"))?;
        let b = &cfg.backbone;
        let neck = Fpn::new(
            [
                b.stage_channels(1),
                b.stage_channels(2),
                b.stage_channels(3),
            ],
            cfg.fpn_channels,
            vb.pp("neck"),
        )?;
        let fam = FamHead::new(cfg, vb.pp("fam_head"))?;
        let align = cfg
            .strides
            .iter()
            .enumerate()
            .map(|(i, &s)| {
                AlignConv::new(cfg.feat_channels, s, vb.pp(format!("align_conv.ac.{i}")))
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let odm = OdmHead::new(cfg, vb.pp("odm_head"))?;
        Ok(Self {
            cfg: cfg.clone(),
            backbone,
            neck,
            fam,
            align,
            odm,
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &S2ANetConfig {
        &self.cfg
    }

    /// Backbone and FPN: a normalized, padded `(1, H, W, 3)` input → P3..P7.
    pub fn features(&self, x: &FeatureMap) -> Result<Vec<FeatureMap>> {
        if x.batch != 1 {
            return Err(S2ANetError::Input {
                message: format!(
                    "S²A-Net runs one image at a time, got a batch of {}",
                    x.batch
                ),
            });
        }
        let p = self.backbone.pyramid(x)?;
        self.neck.forward([&p.c3, &p.c4, &p.c5])
    }

    /// The heads on P3..P7: FAM boxes, AlignConv, ODM logits and deltas per level.
    pub fn heads(&self, feats: &[FeatureMap], keep_aligned: bool) -> Result<Vec<LevelOutput>> {
        if feats.len() != self.align.len() {
            return Err(S2ANetError::Input {
                message: format!("{} FPN levels, expected {}", feats.len(), self.align.len()),
            });
        }
        let mut out = Vec::with_capacity(feats.len());
        for ((x, align), &stride) in feats.iter().zip(&self.align).zip(&self.cfg.strides) {
            let deltas = self.fam.forward(x)?;
            let anchors = level_anchors(x.height, x.width, stride, self.cfg.anchor_scale);
            let rois: Vec<RBox> = anchors
                .iter()
                .zip(deltas.data.chunks_exact(5))
                .map(|(a, d)| decode(a, d, self.cfg.angle_version, None))
                .collect();
            drop(deltas);
            let aligned = align.forward(x, &rois)?;
            let (logits, odm_deltas) = self.odm.forward(&aligned)?;
            out.push(LevelOutput {
                stride,
                height: x.height,
                width: x.width,
                rois,
                aligned: keep_aligned.then_some(aligned),
                logits: logits.data,
                deltas: odm_deltas.data,
            });
        }
        Ok(out)
    }

    /// [`features`](Self::features) then [`heads`](Self::heads).
    pub fn forward_levels(&self, x: &FeatureMap, keep_aligned: bool) -> Result<Vec<LevelOutput>> {
        let feats = self.features(x)?;
        self.heads(&feats, keep_aligned)
    }
}
