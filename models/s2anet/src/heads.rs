//! The three per-level stages after the FPN: the FAM head (`fam_head`,
//! mmrotate's `RotatedRetinaHead` with one anchor per location), AlignConv
//! (`align_conv.ac.{level}`) and the ODM head (`odm_head`, `ODMRefineHead`).
//! Each head's weights are shared by all levels; AlignConv has one
//! convolution per level.

use candle_nn::VarBuilder;
use tog_nn::conv::{Activation, Conv2d, ConvSpec, DeformConv2d, FeatureMap};
use tog_nn::dense::to_vec;

use crate::arf;
use crate::coder::RBox;
use crate::config::S2ANetConfig;
use crate::error::{Result, S2ANetError};

fn conv3(cin: usize, cout: usize, vb: VarBuilder) -> candle_core::Result<Conv2d> {
    Conv2d::load(ConvSpec::new(cin, cout, 3).padding(1), true, vb)
}

/// `depth` ConvModules (3×3 conv + bias + ReLU) under `prefix.{i}.conv`.
fn stack(
    cfg: &S2ANetConfig,
    depth: usize,
    first_in: usize,
    vb: VarBuilder,
    prefix: &str,
) -> candle_core::Result<Vec<Conv2d>> {
    (0..depth)
        .map(|i| {
            let cin = if i == 0 { first_in } else { cfg.feat_channels };
            conv3(cin, cfg.feat_channels, vb.pp(format!("{prefix}.{i}.conv")))
        })
        .collect()
}

fn run_stack(convs: &[Conv2d], x: &FeatureMap) -> Result<FeatureMap> {
    let mut h: Option<FeatureMap> = None;
    for c in convs {
        h = Some(c.forward(h.as_ref().unwrap_or(x), Activation::Relu, None)?);
    }
    h.ok_or_else(|| S2ANetError::Config {
        message: "a head branch without convolutions".into(),
    })
}

/// The FAM head (`RotatedRetinaHead`, one anchor per location,
/// `cfg.fam_stacked_convs` convolutions per branch). At test time S²A-Net
/// decodes the FAM's boxes without looking at its scores, so
/// [`forward`](Self::forward) runs the regression branch only; the
/// classification branch (`cls_convs`, `retina_cls`), which mmrotate computes
/// and discards, is loaded when the checkpoint has it and runs only through
/// [`classify`](Self::classify), for comparisons.
#[derive(Clone, Debug)]
pub struct FamHead {
    reg_convs: Vec<Conv2d>,
    reg: Conv2d,
    cls: Option<(Vec<Conv2d>, Conv2d)>,
}

impl FamHead {
    /// Loads `reg_convs.*` and `retina_reg` from `vb` (the `fam_head.`
    /// prefix), and `cls_convs.*` with `retina_cls` when `retina_cls.weight` is there.
    pub fn new(cfg: &S2ANetConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let depth = cfg.fam_stacked_convs;
        let cls = if vb.contains_tensor("retina_cls.weight") {
            Some((
                stack(cfg, depth, cfg.fpn_channels, vb.clone(), "cls_convs")?,
                conv3(cfg.feat_channels, cfg.num_classes, vb.pp("retina_cls"))?,
            ))
        } else {
            None
        };
        Ok(Self {
            reg_convs: stack(cfg, depth, cfg.fpn_channels, vb.clone(), "reg_convs")?,
            reg: conv3(cfg.feat_channels, 5, vb.pp("retina_reg"))?,
            cls,
        })
    }

    /// Box deltas of one level: `(1, H, W, C)` → `(1, H, W, 5)`.
    pub fn forward(&self, x: &FeatureMap) -> Result<FeatureMap> {
        let h = run_stack(&self.reg_convs, x)?;
        Ok(self.reg.forward(&h, Activation::Identity, None)?)
    }

    /// Whether the classification branch was loaded.
    pub fn has_classifier(&self) -> bool {
        self.cls.is_some()
    }

    /// Class logits of one level (before the sigmoid): `(1, H, W, C)` →
    /// `(1, H, W, classes)`; an error when the checkpoint had no `retina_cls`.
    pub fn classify(&self, x: &FeatureMap) -> Result<FeatureMap> {
        let (convs, cls) = self.cls.as_ref().ok_or_else(|| S2ANetError::Config {
            message: "the checkpoint has no fam_head.retina_cls: the FAM's classification \
                      branch cannot run"
                .into(),
        })?;
        let h = run_stack(convs, x)?;
        Ok(cls.forward(&h, Activation::Identity, None)?)
    }
}

/// AlignConv of one level: a 3×3 deformable convolution (no bias) whose
/// sampling grid is each location's FAM box, then ReLU.
#[derive(Clone, Debug)]
pub struct AlignConv {
    conv: DeformConv2d,
    stride: usize,
}

impl AlignConv {
    /// Loads `deform_conv.weight` from `vb` (`align_conv.ac.{level}`).
    pub fn new(channels: usize, stride: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            conv: DeformConv2d::load(
                ConvSpec::new(channels, channels, 3).padding(1),
                false,
                vb.pp("deform_conv"),
            )?,
            stride,
        })
    }

    /// `relu(deform_conv(x, offsets(rois)))`, `rois` one per location of `x` (row-major).
    pub fn forward(&self, x: &FeatureMap, rois: &[RBox]) -> Result<FeatureMap> {
        let offsets = align_offsets(rois, x.height, x.width, self.stride)?;
        Ok(self.conv.forward(x, &offsets, Activation::Relu)?)
    }
}

/// mmrotate's `AlignConv.get_offset`: kernel tap `k = (dy+1)·3 + (dx+1)` of
/// location `(yc, xc)` samples its box's point
/// `c/s + R(a)·(dx·w/(3s), dy·h/(3s))`; the offset is that point minus the
/// regular tap `(xc+dx, yc+dy)`, channels `2k` = Δy, `2k+1` = Δx.
pub fn align_offsets(
    rois: &[RBox],
    height: usize,
    width: usize,
    stride: usize,
) -> Result<FeatureMap> {
    if rois.len() != height * width {
        return Err(S2ANetError::Input {
            message: format!(
                "AlignConv: {} boxes for a {height}x{width} level",
                rois.len()
            ),
        });
    }
    let s = stride as f32;
    let mut data = Vec::with_capacity(rois.len() * 18);
    for (i, roi) in rois.iter().enumerate() {
        let (yc, xc) = ((i / width) as f32, (i % width) as f32);
        let [cx, cy, w, h, a] = *roi;
        let (cx, cy, w, h) = (cx / s, cy / s, w / s, h / s);
        let (sin, cos) = a.sin_cos();
        let (dw, dh) = (w / 3.0, h / 3.0);
        for k in 0..9 {
            let yy = (k / 3) as f32 - 1.0;
            let xx = (k % 3) as f32 - 1.0;
            let (x, y) = (dw * xx, dh * yy);
            let xr = cos * x - sin * y;
            let yr = sin * x + cos * y;
            data.push(yr + cy - (yc + yy));
            data.push(xr + cx - (xc + xx));
        }
    }
    Ok(FeatureMap::from_nhwc(data, 1, height, width, 18)?)
}

/// The ODM head: ORConv2d (the active rotating filter expanded at load),
/// rotation-invariant pooling for the classification branch, the full
/// oriented response for the regression branch; `cfg.odm_stacked_convs`
/// convolutions per branch.
#[derive(Clone, Debug)]
pub struct OdmHead {
    or_conv: Conv2d,
    cls_convs: Vec<Conv2d>,
    reg_convs: Vec<Conv2d>,
    cls: Conv2d,
    reg: Conv2d,
}

impl OdmHead {
    /// Loads from `vb` (the `odm_head.` prefix). `or_conv.indices` is used
    /// when the checkpoint has it (as mmcv does) and otherwise rebuilt as
    /// mmrotate registers it; either way its values are range-checked.
    pub fn new(cfg: &S2ANetConfig, vb: VarBuilder) -> Result<Self> {
        let feat = cfg.feat_channels;
        let filters = feat / arf::ROTATIONS;
        let vb_or = vb.pp("or_conv");
        let weight = to_vec(&vb_or.get((filters, feat, 1, 3, 3), "weight")?)?;
        let bias = to_vec(&vb_or.get(feat, "bias")?)?;
        let indices = if vb_or.contains_tensor("indices") {
            let t = vb_or.get_unchecked("indices")?;
            if t.dims() != [1, 3, 3, arf::ROTATIONS] {
                return Err(S2ANetError::Config {
                    message: format!(
                        "odm_head.or_conv.indices has shape {:?}, expected [1, 3, 3, 8]",
                        t.dims()
                    ),
                });
            }
            t.to_dtype(candle_core::DType::I64)?
                .flatten_all()?
                .to_vec1::<i64>()?
        } else {
            arf::default_indices(3)?
        };
        let expanded = arf::expand(&weight, filters, feat, 9, &indices)?;
        let or_conv = Conv2d::from_torch(
            ConvSpec::new(feat, feat, 3).padding(1),
            &expanded,
            Some(&bias),
        )?;
        Ok(Self {
            or_conv,
            cls_convs: stack(cfg, cfg.odm_stacked_convs, filters, vb.clone(), "cls_convs")?,
            reg_convs: stack(cfg, cfg.odm_stacked_convs, feat, vb.clone(), "reg_convs")?,
            cls: conv3(feat, cfg.num_classes, vb.pp("odm_cls"))?,
            reg: conv3(feat, 5, vb.pp("odm_reg"))?,
        })
    }

    /// Class logits `(1, H, W, classes)` and box deltas `(1, H, W, 5)` of one aligned level.
    pub fn forward(&self, x: &FeatureMap) -> Result<(FeatureMap, FeatureMap)> {
        let o = self.run(x, false)?;
        Ok((o.logits, o.deltas))
    }

    /// [`forward`](Self::forward) keeping the intermediate features.
    pub fn forward_inspect(&self, x: &FeatureMap) -> Result<OdmOutput> {
        self.run(x, true)
    }

    fn run(&self, x: &FeatureMap, keep: bool) -> Result<OdmOutput> {
        let or_feat = self.or_conv.forward(x, Activation::Identity, None)?;
        let pooled = rotation_invariant_pool(&or_feat, arf::ROTATIONS)?;
        let cls_feat = run_stack(&self.cls_convs, &pooled)?;
        let pooled = keep.then_some(pooled);
        let reg_feat = run_stack(&self.reg_convs, &or_feat)?;
        let or_feat = keep.then_some(or_feat);
        let logits = self.cls.forward(&cls_feat, Activation::Identity, None)?;
        let deltas = self.reg.forward(&reg_feat, Activation::Identity, None)?;
        Ok(OdmOutput {
            or_feat,
            pooled,
            logits,
            deltas,
        })
    }
}

/// What the ODM computes on one level.
#[derive(Clone, Debug)]
pub struct OdmOutput {
    /// ORConv2d's oriented response `(1, H, W, C)` (8 orientations per
    /// filter, contiguous), kept by [`OdmHead::forward_inspect`] only.
    pub or_feat: Option<FeatureMap>,
    /// Its rotation-invariant pooling `(1, H, W, C/8)`, the classification
    /// branch's input, kept by [`OdmHead::forward_inspect`] only.
    pub pooled: Option<FeatureMap>,
    /// Class logits `(1, H, W, classes)`.
    pub logits: FeatureMap,
    /// Box deltas `(1, H, W, 5)`.
    pub deltas: FeatureMap,
}

/// mmrotate's `RotationInvariantPooling`: the maximum over each filter's
/// `orientations` contiguous channels.
pub fn rotation_invariant_pool(x: &FeatureMap, orientations: usize) -> Result<FeatureMap> {
    if orientations == 0 || !x.channels.is_multiple_of(orientations) {
        return Err(S2ANetError::Input {
            message: format!(
                "rotation-invariant pooling: {} channels are not groups of {orientations}",
                x.channels
            ),
        });
    }
    let groups = x.channels / orientations;
    let mut data = Vec::with_capacity(x.pixels() * groups);
    for g in x.data.chunks_exact(orientations) {
        // torch.max propagates NaN.
        let m = g.iter().copied().fold(f32::NEG_INFINITY, |m, v| {
            if v.is_nan() || m.is_nan() {
                f32::NAN
            } else {
                m.max(v)
            }
        });
        data.push(m);
    }
    Ok(FeatureMap::from_nhwc(
        data, x.batch, x.height, x.width, groups,
    )?)
}
