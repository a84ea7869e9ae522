//! SAM's prompt encoder (`PromptEncoder`): random-Fourier positional
//! encodings of points and box corners, the dense positional encoding of the
//! embedding grid, the "no mask" dense embedding, and the dense embedding of
//! a low-resolution mask input (`mask_downscaling`).
//!
//! Sparse embeddings are computed on plain `f32` rows: coordinates are
//! normalized in `f64` and rounded to `f32` before the Fourier features, as
//! upstream does (`coords.to(torch.float)` after dividing by the input size).

use crate::config::SamConfig;
use crate::layers::{gelu, Norm2d, PatchConv};
use candle_core::{Device, Result, Tensor};
use candle_nn::VarBuilder;

/// A point label: foreground (1), background (0) or padding (-1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointLabel {
    /// Label 1.
    Foreground,
    /// Label 0.
    Background,
    /// Label -1 (a "not a point" token).
    Padding,
}

/// The prompt encoder; tensor names follow Meta's checkpoint below `prompt_encoder.`.
#[derive(Debug)]
pub struct PromptEncoder {
    /// `(2, C/2)` Gaussian matrix, row-major.
    gauss: Vec<f32>,
    /// `point_embeddings.{0..3}`, each `C`.
    point_embeddings: Vec<Vec<f32>>,
    not_a_point: Vec<f32>,
    no_mask: Tensor,
    mask_downscaling: MaskDownscaling,
    dense_pe: Tensor,
    embed_dim: usize,
    grid: usize,
    input_size: usize,
}

fn row(vb: &VarBuilder, name: &str, dim: usize) -> Result<Vec<f32>> {
    vb.get((1, dim), name)?.flatten_all()?.to_vec1::<f32>()
}

impl PromptEncoder {
    /// Builds the encoder from `vb` (the `prompt_encoder` prefix), including
    /// `mask_downscaling.*` for mask inputs.
    pub fn new(cfg: &SamConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.prompt_embed_dim;
        let g = vb.get((2, c / 2), "pe_layer.positional_encoding_gaussian_matrix")?;
        let gauss = g.flatten_all()?.to_vec1::<f32>()?;
        let point_embeddings = (0..4)
            .map(|i| row(&vb.pp("point_embeddings").pp(i), "weight", c))
            .collect::<Result<Vec<_>>>()?;
        let not_a_point = row(&vb.pp("not_a_point_embed"), "weight", c)?;
        let no_mask = vb.get((1, c), "no_mask_embed.weight")?;
        let mut pe = PromptEncoder {
            gauss,
            point_embeddings,
            not_a_point,
            no_mask,
            mask_downscaling: MaskDownscaling::new(cfg, vb.pp("mask_downscaling"))?,
            dense_pe: Tensor::zeros(1, candle_core::DType::F32, &Device::Cpu)?,
            embed_dim: c,
            grid: cfg.embedding_size(),
            input_size: cfg.encoder.img_size,
        };
        pe.dense_pe = pe.make_dense_pe(vb.device())?;
        Ok(pe)
    }

    /// Fourier features of a normalized `(x, y)` in `[0, 1]`.
    fn pe(&self, x: f32, y: f32, out: &mut [f32]) {
        let half = self.embed_dim / 2;
        let (u, v) = (2.0 * x - 1.0, 2.0 * y - 1.0);
        let tau = 2.0 * std::f32::consts::PI;
        for j in 0..half {
            let f = (u * self.gauss[j] + v * self.gauss[half + j]) * tau;
            out[j] = f.sin();
            out[half + j] = f.cos();
        }
    }

    fn make_dense_pe(&self, dev: &Device) -> Result<Tensor> {
        let (g, c) = (self.grid, self.embed_dim);
        let mut data = vec![0f32; g * g * c];
        for y in 0..g {
            for x in 0..g {
                let (xn, yn) = ((x as f32 + 0.5) / g as f32, (y as f32 + 0.5) / g as f32);
                let off = (y * g + x) * c;
                self.pe(xn, yn, &mut data[off..off + c]);
            }
        }
        // (H, W, C) → (1, C, H, W)
        Tensor::from_vec(data, (g, g, c), dev)?
            .permute((2, 0, 1))?
            .contiguous()?
            .unsqueeze(0)
    }

    /// The dense positional encoding of the embedding grid, `(1, C, g, g)` (`get_dense_pe`).
    pub fn dense_pe(&self) -> &Tensor {
        &self.dense_pe
    }

    /// The no-mask dense embedding as a `C` vector (`no_mask_embed.weight`).
    pub fn no_mask_embed(&self) -> &Tensor {
        &self.no_mask
    }

    /// Side of a mask input, `4g` (256 for the released models): the
    /// resolution of the decoder's low-resolution logits.
    pub fn mask_input_size(&self) -> usize {
        4 * self.grid
    }

    /// Dense embeddings of mask inputs (`_embed_masks`): `(B, 1, 4g, 4g)`
    /// logits → `(B, g·g, C)`, channels-last like the decoder's `src`.
    pub fn embed_masks(&self, masks: &Tensor) -> Result<Tensor> {
        let s = self.mask_input_size();
        let (b, c, h, w) = masks.dims4()?;
        if (c, h, w) != (1, s, s) {
            candle_core::bail!("mask input {:?} is not (B, 1, {s}, {s})", masks.dims());
        }
        let x = self.mask_downscaling.forward(masks)?;
        x.reshape((b, self.grid * self.grid, self.embed_dim))
    }

    /// Token width.
    pub fn embed_dim(&self) -> usize {
        self.embed_dim
    }

    fn norm(&self, v: f64) -> f32 {
        ((v + 0.5) / self.input_size as f64) as f32
    }

    /// Sparse embeddings of one prompt set, `tokens × C` flattened: its
    /// points (coordinates in the resized-input frame), then, when given, the
    /// box corners. Without a box a padding point is appended, as upstream.
    pub fn embed_prompt(
        &self,
        points: &[([f64; 2], PointLabel)],
        bbox: Option<[f64; 4]>,
    ) -> Vec<f32> {
        let c = self.embed_dim;
        let pad = bbox.is_none();
        let n = points.len() + usize::from(pad) + if bbox.is_some() { 2 } else { 0 };
        let mut out = vec![0f32; n * c];
        let mut t = 0;
        let padding = ([0.0, 0.0], PointLabel::Padding);
        let pts = points.iter().chain(if pad { Some(&padding) } else { None });
        for (p, label) in pts {
            let dst = &mut out[t * c..(t + 1) * c];
            // The padding point is a zero coordinate before the +0.5 shift.
            self.pe(self.norm(p[0]), self.norm(p[1]), dst);
            match label {
                PointLabel::Padding => dst.copy_from_slice(&self.not_a_point),
                PointLabel::Background => dst
                    .iter_mut()
                    .zip(&self.point_embeddings[0])
                    .for_each(|(d, e)| *d += e),
                PointLabel::Foreground => dst
                    .iter_mut()
                    .zip(&self.point_embeddings[1])
                    .for_each(|(d, e)| *d += e),
            }
            t += 1;
        }
        if let Some(b) = bbox {
            for (k, corner) in [[b[0], b[1]], [b[2], b[3]]].iter().enumerate() {
                let dst = &mut out[t * c..(t + 1) * c];
                self.pe(self.norm(corner[0]), self.norm(corner[1]), dst);
                dst.iter_mut()
                    .zip(&self.point_embeddings[2 + k])
                    .for_each(|(d, e)| *d += e);
                t += 1;
            }
        }
        out
    }
}

/// `mask_downscaling`: Conv2d(1, m/4, 2, s2) → LayerNorm2d → GELU →
/// Conv2d(m/4, m, 2, s2) → LayerNorm2d → GELU → Conv2d(m, C, 1), with
/// `m = mask_in_chans`; indices 0, 1, 3, 4, 6 of upstream's `nn.Sequential`.
#[derive(Debug)]
struct MaskDownscaling {
    conv1: PatchConv,
    norm1: Norm2d,
    conv2: PatchConv,
    norm2: Norm2d,
    conv3: PatchConv,
}

impl MaskDownscaling {
    fn new(cfg: &SamConfig, vb: VarBuilder) -> Result<Self> {
        let (m, c) = (cfg.mask_in_chans, cfg.prompt_embed_dim);
        Ok(MaskDownscaling {
            conv1: PatchConv::new(1, m / 4, 2, vb.pp("0"))?,
            norm1: Norm2d::new(m / 4, 1e-6, vb.pp("1"))?,
            conv2: PatchConv::new(m / 4, m, 2, vb.pp("3"))?,
            norm2: Norm2d::new(m, 1e-6, vb.pp("4"))?,
            conv3: PatchConv::new(m, c, 1, vb.pp("6"))?,
        })
    }

    /// `(B, 1, 4g, 4g) → (B, g, g, C)` (channels-last).
    fn forward(&self, masks: &Tensor) -> Result<Tensor> {
        // Each PatchConv returns channels-last; the next one reads channels-first.
        let nchw = |t: Tensor| t.permute((0, 3, 1, 2))?.contiguous();
        let x = self.conv1.forward(masks)?;
        let x = gelu(&self.norm1.forward_channels_last(&x)?)?;
        let x = self.conv2.forward(&nchw(x)?)?;
        let x = gelu(&self.norm2.forward_channels_last(&x)?)?;
        self.conv3.forward(&nchw(x)?)
    }
}
