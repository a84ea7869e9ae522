//! The whole network: backbone → FPN → per level FAM boxes → AlignConv → ODM.
//!
//! Key names are mmrotate's: `backbone.*` (torchvision ResNet names),
//! `neck.*`, `fam_head.*`, `align_conv.ac.{0..4}.deform_conv.weight`,
//! `odm_head.*`.

use candle_nn::VarBuilder;
use tog_nn::conv::FeatureMap;
use tog_nn::taps::{Taps, Tier};
use tog_resnet::{Pyramid, ResNet};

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

/// A level's intermediate outputs beyond [`LevelOutput`], kept by [`S2ANet::inspect`].
#[derive(Clone, Debug)]
pub struct LevelInspection {
    /// The FAM's class logits `(1, H, W, classes)` (mmrotate computes them
    /// and discards them at test time); `None` when the checkpoint has no
    /// `fam_head.retina_cls`.
    pub fam_cls: Option<FeatureMap>,
    /// The FAM's box deltas `(1, H, W, 5)` (decoded into [`LevelOutput::rois`]).
    pub fam_reg: FeatureMap,
    /// ORConv2d's oriented response `(1, H, W, C)`.
    pub or_feat: FeatureMap,
    /// Its rotation-invariant pooling `(1, H, W, C/8)`.
    pub pooled: FeatureMap,
    /// What [`S2ANet::heads`] returns for the level, with `aligned` kept.
    pub output: LevelOutput,
}

/// Every intermediate output of the network on one input.
#[derive(Clone, Debug)]
pub struct Inspection {
    /// The backbone's C2..C5.
    pub pyramid: Pyramid,
    /// P3..P7.
    pub fpn: Vec<FeatureMap>,
    /// The heads, per level.
    pub levels: Vec<LevelInspection>,
}

/// Tier of the backbone, FPN and head maps: a whole f32 network.
pub const MAP_TIER: Tier = Tier::ENCODER;

/// Tier of the FAM's decoded boxes (`[cx, cy, w, h, a]`, pixels and
/// radians): the deltas' ENCODER error grows with the anchor (`w·exp(dw)`,
/// `dx·w`), so the coordinates get ENCODER's relative bound on a 1e-3
/// absolute one (a 1/1000-pixel floor) and the angle `π·da` is held to 1e-3 too.
pub const BOX_TIER: Tier = Tier::close("BOX", 1e-3, 1e-3);

impl Inspection {
    /// The taps, in the reference's stage order (mmrotate runs each stage on
    /// all levels before the next): `backbone.c2..c5`, `fpn.p3..p7`,
    /// `fam.pL.cls` / `fam.pL.reg` for every level, `fam.pL.rois`,
    /// `align.pL`, then `odm.pL.or_feat` / `odm.pL.pooled` / `odm.pL.cls` /
    /// `odm.pL.reg`. Maps are NCHW; rois `(H·W, 5)` row-major locations.
    /// `fam.pL.cls` is left out when the checkpoint has no FAM classifier.
    pub fn taps(&self) -> Taps {
        let mut t = Taps::new();
        let p = &self.pyramid;
        for (name, m) in [("c2", &p.c2), ("c3", &p.c3), ("c4", &p.c4), ("c5", &p.c5)] {
            t.push_nchw(format!("backbone.{name}"), m, MAP_TIER);
        }
        let lvl = |i: usize| format!("p{}", i + 3);
        for (i, m) in self.fpn.iter().enumerate() {
            t.push_nchw(format!("fpn.{}", lvl(i)), m, MAP_TIER);
        }
        for (i, l) in self.levels.iter().enumerate() {
            if let Some(c) = &l.fam_cls {
                t.push_nchw(format!("fam.{}.cls", lvl(i)), c, MAP_TIER);
            }
            t.push_nchw(format!("fam.{}.reg", lvl(i)), &l.fam_reg, MAP_TIER);
        }
        for (i, l) in self.levels.iter().enumerate() {
            let rois: Vec<f32> = l.output.rois.iter().flatten().copied().collect();
            t.push(
                format!("fam.{}.rois", lvl(i)),
                vec![l.output.rois.len(), 5],
                rois,
                BOX_TIER,
            );
        }
        for (i, l) in self.levels.iter().enumerate() {
            if let Some(a) = &l.output.aligned {
                t.push_nchw(format!("align.{}", lvl(i)), a, MAP_TIER);
            }
        }
        for (i, l) in self.levels.iter().enumerate() {
            let o = &l.output;
            let nchw = |data: &[f32], c: usize| -> Vec<f32> {
                let hw = o.height * o.width;
                let mut out = vec![0.0; data.len()];
                for (k, v) in data.iter().enumerate() {
                    out[(k % c) * hw + k / c] = *v;
                }
                out
            };
            let nc = o.logits.len().checked_div(o.height * o.width).unwrap_or(0);
            t.push_nchw(format!("odm.{}.or_feat", lvl(i)), &l.or_feat, MAP_TIER);
            t.push_nchw(format!("odm.{}.pooled", lvl(i)), &l.pooled, MAP_TIER);
            t.push(
                format!("odm.{}.cls", lvl(i)),
                vec![1, nc, o.height, o.width],
                nchw(&o.logits, nc),
                MAP_TIER,
            );
            t.push(
                format!("odm.{}.reg", lvl(i)),
                vec![1, 5, o.height, o.width],
                nchw(&o.deltas, 5),
                MAP_TIER,
            );
        }
        t
    }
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
        Ok(self.backbone_fpn(x)?.1)
    }

    fn backbone_fpn(&self, x: &FeatureMap) -> Result<(Pyramid, Vec<FeatureMap>)> {
        if x.batch != 1 {
            return Err(S2ANetError::Input {
                message: format!(
                    "S²A-Net runs one image at a time, got a batch of {}",
                    x.batch
                ),
            });
        }
        let p = self.backbone.pyramid(x)?;
        let fpn = self.neck.forward([&p.c3, &p.c4, &p.c5])?;
        Ok((p, fpn))
    }

    /// The heads on P3..P7: FAM boxes, AlignConv, ODM logits and deltas per level.
    pub fn heads(&self, feats: &[FeatureMap], keep_aligned: bool) -> Result<Vec<LevelOutput>> {
        self.check_levels(feats)?;
        feats
            .iter()
            .enumerate()
            .map(|(i, x)| Ok(self.level(i, x, keep_aligned, false)?.0))
            .collect()
    }

    /// The whole network keeping every intermediate output: backbone, FPN,
    /// and per level the FAM's class logits and deltas, the decoded boxes,
    /// AlignConv's output and the ODM's features and outputs. The same code
    /// as [`forward_levels`](Self::forward_levels) (which skips the FAM
    /// classifier and keeps nothing), with the same [`LevelOutput`]s.
    pub fn inspect(&self, x: &FeatureMap) -> Result<Inspection> {
        let (pyramid, fpn) = self.backbone_fpn(x)?;
        self.check_levels(&fpn)?;
        let mut levels = Vec::with_capacity(fpn.len());
        for (i, f) in fpn.iter().enumerate() {
            let (output, extra) = self.level(i, f, true, true)?;
            let (fam_cls, fam_reg, or_feat, pooled) = extra.ok_or_else(|| S2ANetError::Input {
                message: "inspection lost a level's features".into(),
            })?;
            levels.push(LevelInspection {
                fam_cls,
                fam_reg,
                or_feat,
                pooled,
                output,
            });
        }
        Ok(Inspection {
            pyramid,
            fpn,
            levels,
        })
    }

    fn check_levels(&self, feats: &[FeatureMap]) -> Result<()> {
        if feats.len() != self.align.len() {
            return Err(S2ANetError::Input {
                message: format!("{} FPN levels, expected {}", feats.len(), self.align.len()),
            });
        }
        Ok(())
    }

    /// One level's heads; with `inspect`, also the FAM logits (when the
    /// checkpoint has the branch) and deltas and the ODM's features.
    #[allow(clippy::type_complexity)]
    fn level(
        &self,
        i: usize,
        x: &FeatureMap,
        keep_aligned: bool,
        inspect: bool,
    ) -> Result<(
        LevelOutput,
        Option<(Option<FeatureMap>, FeatureMap, FeatureMap, FeatureMap)>,
    )> {
        let (align, stride) = match (self.align.get(i), self.cfg.strides.get(i)) {
            (Some(a), Some(&s)) => (a, s),
            _ => {
                return Err(S2ANetError::Input {
                    message: format!("no level {i}"),
                })
            }
        };
        let fam_cls = if inspect && self.fam.has_classifier() {
            Some(self.fam.classify(x)?)
        } else {
            None
        };
        let deltas = self.fam.forward(x)?;
        let anchors = level_anchors(x.height, x.width, stride, self.cfg.anchor_scale);
        let rois: Vec<RBox> = anchors
            .iter()
            .zip(deltas.data.chunks_exact(5))
            .map(|(a, d)| decode(a, d, self.cfg.angle_version, None))
            .collect();
        let fam_reg = inspect.then_some(deltas);
        let aligned = align.forward(x, &rois)?;
        let odm = if inspect {
            self.odm.forward_inspect(&aligned)?
        } else {
            let (logits, deltas) = self.odm.forward(&aligned)?;
            crate::heads::OdmOutput {
                or_feat: None,
                pooled: None,
                logits,
                deltas,
            }
        };
        let extra = match (fam_reg, odm.or_feat, odm.pooled) {
            (Some(r), Some(o), Some(p)) => Some((fam_cls, r, o, p)),
            _ => None,
        };
        Ok((
            LevelOutput {
                stride,
                height: x.height,
                width: x.width,
                rois,
                aligned: keep_aligned.then_some(aligned),
                logits: odm.logits.data,
                deltas: odm.deltas.data,
            },
            extra,
        ))
    }

    /// [`features`](Self::features) then [`heads`](Self::heads).
    pub fn forward_levels(&self, x: &FeatureMap, keep_aligned: bool) -> Result<Vec<LevelOutput>> {
        let feats = self.features(x)?;
        self.heads(&feats, keep_aligned)
    }
}
