//! The whole AffCorrs call (`set_source` → `generate_source_clusters` →
//! `set_target` → `generate_target_clusters` → `find_part_correspondences`),
//! as os_tog runs it (`low_res_saliency_maps = False`, load size 256).
//!
//! 1. Each image is loaded at 256 on its short side: `(h, w) · 256 / min(h, w)`
//!    truncated, Pillow Lanczos (a same-size resize is a copy, as in PIL).
//! 2. DINO at stride 4, one pass to block 11: its keys (CLS dropped,
//!    heads interleaved, log-binned → 6,528-d descriptors) and, for the
//!    target, its CLS attention row (heads 0, 2, 4, 5 averaged, min-max
//!    normalized, `> 0.065` = foreground) — or the given target mask.
//! 3. Part masks go to the load size and then to the patch grid by nearest
//!    neighbour (skimage's `resize` of a boolean image: sample at
//!    `(i + ½)·in/out − ½`, rounded).
//! 4. [`crate::matching`] gives each part's score map on the target grid and
//!    the constant "not part" map; both are upsampled to the load size by
//!    nearest neighbour (PyTorch's `Upsample(size)`: `⌊i·in/out⌋`), become
//!    the dense CRF's unary energies (label 0 = score, label 1 = constant)
//!    with the loaded target image as the bilateral kernel's colours, 10
//!    mean-field iterations, argmax; the part is where label 1 wins.

use candle_core::{Device, Tensor};
use image::RgbImage;

use crate::crf::{affcorrs_params, argmax_labels, DenseCrf2d};
use crate::descriptor::{cls_saliency, interleave_heads, log_bin};
use crate::dino::{AttentionProbs, BlockTap, Dino};
use crate::error::{AffCorrsError, Result};
use crate::matching::{part_scores, target_clusters, GridDescriptors, MatchConfig, TargetClusters};
use tog_nn::taps::{Taps, Tier};

/// ImageNet statistics (the extractor's for DINO models).
const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// AffCorrs' settings (`config/default_config.yaml` as os_tog overrides it).
///
/// Also readable from JSON ([`AffCorrsConfig::from_json_file`]); every field
/// may be left out (its default is used), e.g. `{"load_size": 128,
/// "matching": {"n_kq": 5, "n_kt": 20, "n_kt_bg": 10}}`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AffCorrsConfig {
    /// Short side images are loaded at (256).
    pub load_size: u32,
    /// Patch-embedding stride (4).
    pub stride: usize,
    /// Block whose keys and attention are used (11).
    pub layer: usize,
    /// Attention heads averaged for saliency ([0, 2, 4, 5]).
    pub saliency_heads: Vec<usize>,
    /// Saliency threshold (0.065, strictly greater = foreground).
    pub saliency_thresh: f32,
    /// Clustering and matching.
    pub matching: MatchConfig,
    /// Mean-field iterations (10).
    pub crf_iterations: usize,
}

impl AffCorrsConfig {
    /// Reads a JSON config (this struct's fields; absent ones keep their defaults).
    pub fn from_json_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|e| AffCorrsError::Input(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| AffCorrsError::Input(format!("{}: {e}", path.display())))
    }
}

impl Default for AffCorrsConfig {
    fn default() -> Self {
        Self {
            load_size: 256,
            stride: 4,
            layer: 11,
            saliency_heads: vec![0, 2, 4, 5],
            saliency_thresh: 0.065,
            matching: MatchConfig::default(),
            crf_iterations: affcorrs_params::ITERATIONS,
        }
    }
}

/// A binary mask, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height · width` cells.
    pub data: Vec<bool>,
}

impl Mask {
    /// Wraps row-major cells; errors when the count is not `width · height`.
    pub fn new(width: usize, height: usize, data: Vec<bool>) -> Result<Self> {
        if data.len() != width * height {
            return Err(AffCorrsError::Input(format!(
                "mask of {} cells is not {width}x{height}",
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Nearest-neighbour resize as skimage's `resize` of a boolean image
    /// (`order = 0`): output cell `i` reads input `round((i + ½)·in/out − ½)`.
    pub fn resize_nearest(&self, width: usize, height: usize) -> Mask {
        let map = |i: usize, n_in: usize, n_out: usize| -> usize {
            let x = (i as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5;
            (x + 0.5).floor().clamp(0.0, (n_in.max(1) - 1) as f64) as usize
        };
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            let sy = map(y, self.height, height);
            for x in 0..width {
                data.push(self.data[sy * self.width + map(x, self.width, width)]);
            }
        }
        Mask {
            width,
            height,
            data,
        }
    }

    /// Cells set.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|v| **v).count()
    }
}

/// One image's DINO descriptors on its patch grid.
#[derive(Debug, Clone)]
pub struct ImageFeatures {
    /// The image as loaded (short side `load_size`).
    pub loaded: RgbImage,
    /// Patch grid `(rows, cols)`.
    pub grid: (usize, usize),
    /// Log-binned descriptors, `rows · cols × dim`.
    pub descriptors: Vec<f32>,
    /// Descriptor width.
    pub dim: usize,
    /// Saliency in `[0, 1]` per patch (when computed).
    pub saliency: Option<Vec<f32>>,
    /// Findings (a constant saliency map, …).
    pub diagnostics: Vec<String>,
}

/// A target's task-independent matching state ([`AffCorrs::prepare_target`]).
#[derive(Debug, Clone)]
pub struct PreparedTarget {
    /// The target's foreground on its patch grid.
    pub foreground: Mask,
    /// Its foreground and background clusters.
    pub clusters: TargetClusters,
}

/// The part masks of one transfer, at the target's load size.
#[derive(Debug, Clone)]
pub struct Transfer {
    /// One mask per source part, `load` sized.
    pub parts: Vec<Mask>,
    /// The target's foreground on its patch grid (saliency or the given mask).
    pub foreground: Mask,
    /// Findings on the way (empty parts, too few patches for the clusters, …).
    pub diagnostics: Vec<String>,
}

/// AffCorrs on a DINO network.
#[derive(Debug, Clone)]
pub struct AffCorrs {
    dino: Dino,
    cfg: AffCorrsConfig,
}

/// `(h, w) · size / min(h, w)`, each truncated (AffCorrs' `get_load_shape`).
pub fn load_shape(width: u32, height: u32, size: u32) -> (u32, u32) {
    let ratio = f64::from(size) / f64::from(width.min(height));
    (
        (f64::from(width) * ratio) as u32,
        (f64::from(height) * ratio) as u32,
    )
}

/// Loads an image as AffCorrs does: Lanczos to [`load_shape`] (a copy when the size already fits).
pub fn load_image(image: &RgbImage, size: u32) -> Result<RgbImage> {
    let (w, h) = image.dimensions();
    if w == 0 || h == 0 {
        return Err(AffCorrsError::Input("the image is empty".into()));
    }
    let (lw, lh) = load_shape(w, h, size);
    if (lw, lh) == (w, h) {
        return Ok(image.clone());
    }
    if lw == 0 || lh == 0 {
        return Err(AffCorrsError::Input(format!(
            "a {w}x{h} image cannot be loaded at short side {size}"
        )));
    }
    let out = tog_nn::resize::resize_u8(
        image.as_raw(),
        w as usize,
        h as usize,
        3,
        lw as usize,
        lh as usize,
        tog_nn::resize::Filter::Lanczos,
    )?;
    RgbImage::from_raw(lw, lh, out)
        .ok_or_else(|| AffCorrsError::Input("resize returned a wrong-sized buffer".into()))
}

/// The extractor's preprocessing of a loaded image: `ToTensor` (`/ 255`),
/// then `Normalize` with ImageNet's mean and std, as a `(1, 3, H, W)` tensor.
pub fn imagenet_input(loaded: &RgbImage) -> Result<Tensor> {
    let (w, h) = (loaded.width() as usize, loaded.height() as usize);
    let mut chw = vec![0f32; 3 * w * h];
    for (i, px) in loaded.as_raw().chunks_exact(3).enumerate() {
        for c in 0..3 {
            chw[c * w * h + i] = (f32::from(px[c]) / 255.0 - MEAN[c]) / STD[c];
        }
    }
    Ok(Tensor::from_vec(chw, (1, 3, h, w), &Device::Cpu)?)
}

/// PyTorch `Upsample(size=(h, w))` (nearest: source index `⌊i·in/out⌋`) of a
/// row-major `rows × cols` map to `h × w`, row-major. An empty map gives an
/// empty result.
pub fn upsample_nearest(map: &[f32], rows: usize, cols: usize, w: usize, h: usize) -> Vec<f32> {
    if rows == 0 || cols == 0 || map.len() < rows * cols {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let sy = ((y as f64 * rows as f64 / h as f64).floor() as usize).min(rows - 1);
        for x in 0..w {
            let sx = ((x as f64 * cols as f64 / w as f64).floor() as usize).min(cols - 1);
            out.push(map[sy * cols + sx]);
        }
    }
    out
}

/// The unary map AffCorrs' `CRF` hands to the dense CRF for one part:
/// the part's score map on the `rows × cols` patch grid (label 0) and the
/// constant "not part" value (label 1), each upsampled to the `w × h` load
/// size by [`upsample_nearest`]; label-major, `2 · h · w` values (the
/// reference's `u.reshape(-1, 2).T`).
pub fn crf_unary(
    score: &[f32],
    not_part: f32,
    (rows, cols): (usize, usize),
    (w, h): (usize, usize),
) -> Vec<f32> {
    let mut unary = upsample_nearest(score, rows, cols, w, h);
    unary.extend(std::iter::repeat_n(not_part, w * h));
    unary
}

impl AffCorrs {
    /// AffCorrs on `dino` with `cfg`; errors when the layer or a saliency head does not exist.
    pub fn new(dino: Dino, cfg: AffCorrsConfig) -> Result<Self> {
        let d = dino.config();
        if cfg.layer >= d.depth {
            return Err(AffCorrsError::Input(format!(
                "layer {} of a {}-block DINO",
                cfg.layer, d.depth
            )));
        }
        if let Some(h) = cfg.saliency_heads.iter().find(|h| **h >= d.num_heads) {
            return Err(AffCorrsError::Input(format!(
                "saliency head {h} of a {}-head DINO",
                d.num_heads
            )));
        }
        Ok(Self { dino, cfg })
    }

    /// The settings.
    pub fn config(&self) -> &AffCorrsConfig {
        &self.cfg
    }

    /// Loads `image` and computes its descriptors (and saliency when `saliency`).
    pub fn features(&self, image: &RgbImage, saliency: bool) -> Result<ImageFeatures> {
        self.features_rec(image, saliency, None)
    }

    /// [`Self::features`] with saliency, recording every stage in `taps`, in
    /// the order computed:
    ///
    /// | tap | shape | tier |
    /// | --- | --- | --- |
    /// | `loaded` (Lanczos to the load size) | `[H, W, 3]` | EXACT |
    /// | `input` ([`imagenet_input`]) | `[1, 3, H, W]` | LAYER |
    /// | `patch_embed` (at the stride) | `[1, N, D]` | ENCODER |
    /// | `tokens` (CLS + patches + positions) | `[1, T, D]` | ENCODER |
    /// | `blocks.<i>` (`i` = 0 … `layer`) | `[1, T, D]` | ENCODER |
    /// | `key` (the facet, block `layer`) | `[1, heads, T, head_dim]` | ENCODER |
    /// | `descriptors` (log-binned, CLS dropped) | `[1, 1, N, 17·D]` | ENCODER |
    /// | `cls_attention` (block `layer`) | `[1, heads, T]` | ENCODER |
    /// | `saliency` ([`cls_saliency`]) | `[1, N]` | ENCODER |
    pub fn features_taps(&self, image: &RgbImage, taps: &mut Taps) -> Result<ImageFeatures> {
        self.features_rec(image, true, Some(taps))
    }

    fn features_rec(
        &self,
        image: &RgbImage,
        saliency: bool,
        mut rec: Option<&mut Taps>,
    ) -> Result<ImageFeatures> {
        let loaded = load_image(image, self.cfg.load_size)?;
        let (w, h) = (loaded.width() as usize, loaded.height() as usize);
        let p = self.dino.config().patch_size;
        if w < p || h < p {
            return Err(AffCorrsError::Input(format!(
                "a {w}x{h} loaded image is smaller than one {p}x{p} patch"
            )));
        }
        let pixels = imagenet_input(&loaded)?;
        let mut tap = BlockTap::new(self.cfg.layer).key();
        if saliency {
            tap = tap.attention(AttentionProbs::ClsRow);
        }
        let f = match rec.as_deref_mut() {
            None => self.dino.forward_taps(&pixels, self.cfg.stride, &[tap])?,
            Some(taps) => {
                let raw: Vec<f32> = loaded.as_raw().iter().map(|&v| f32::from(v)).collect();
                taps.push("loaded", vec![h, w, 3], raw, Tier::EXACT);
                push_tensor(taps, "input", &pixels, Tier::LAYER)?;
                let mut all: Vec<BlockTap> = (0..self.cfg.layer)
                    .map(|i| BlockTap::new(i).token())
                    .collect();
                all.push(tap.token());
                let (f, emb) = self
                    .dino
                    .forward_taps_embedded(&pixels, self.cfg.stride, &all)?;
                push_tensor(taps, "patch_embed", &emb.patch_embed, Tier::ENCODER)?;
                push_tensor(taps, "tokens", &emb.tokens, Tier::ENCODER)?;
                for b in &f.blocks {
                    if let Some(t) = &b.token {
                        push_tensor(taps, &format!("blocks.{}", b.block), t, Tier::ENCODER)?;
                    }
                }
                f
            }
        };
        let block = f
            .block(self.cfg.layer)
            .ok_or_else(|| AffCorrsError::Input("DINO returned no tapped block".into()))?;
        let key = block
            .key
            .as_ref()
            .ok_or_else(|| AffCorrsError::Input("DINO returned no keys".into()))?;
        if let Some(taps) = rec.as_deref_mut() {
            push_tensor(taps, "key", key, Tier::ENCODER)?;
        }
        let (_, heads, tokens, head_dim) = key.dims4()?;
        // Drop CLS: (heads, tokens − 1, head_dim).
        let patches = key.narrow(2, 1, tokens - 1)?.contiguous()?;
        let facet = patches.flatten_all()?.to_vec1::<f32>()?;
        let desc = interleave_heads(&facet, heads, tokens - 1, head_dim)?;
        let (rows, cols) = f.grid;
        let dim = heads * head_dim;
        let descriptors = log_bin(&desc, rows, cols, dim)?;
        let out_dim = crate::descriptor::LOG_BINS * dim;
        if let Some(taps) = rec.as_deref_mut() {
            taps.push(
                "descriptors",
                vec![1, 1, rows * cols, out_dim],
                descriptors.clone(),
                Tier::ENCODER,
            );
        }
        let mut diagnostics = Vec::new();
        let saliency = match (&block.attention, saliency) {
            (Some(a), true) => {
                if let Some(taps) = rec.as_deref_mut() {
                    push_tensor(taps, "cls_attention", a, Tier::ENCODER)?;
                }
                let a = a.narrow(2, 1, tokens - 1)?.contiguous()?;
                let row = a.flatten_all()?.to_vec1::<f32>()?;
                let (s, degenerate) = cls_saliency(&row, heads, &self.cfg.saliency_heads)?;
                if degenerate {
                    diagnostics.push(
                        "the saliency map is constant (a uniform image?): no patch is foreground"
                            .into(),
                    );
                }
                if let Some(taps) = rec.as_mut() {
                    taps.push("saliency", vec![1, s.len()], s.clone(), Tier::ENCODER);
                }
                Some(s)
            }
            _ => None,
        };
        Ok(ImageFeatures {
            loaded,
            grid: f.grid,
            descriptors,
            dim: out_dim,
            saliency,
            diagnostics,
        })
    }

    /// Transfers `parts` (masks of `source`'s size) from `source` to `target`.
    /// `target_mask` (of `target`'s size) replaces the saliency foreground when given.
    /// The same as [`Self::prepare_target`] then [`Self::transfer_prepared`].
    pub fn transfer(
        &self,
        source: &ImageFeatures,
        parts: &[Mask],
        target: &ImageFeatures,
        target_mask: Option<&Mask>,
    ) -> Result<Transfer> {
        let prepared = self.prepare_target(target, target_mask)?;
        self.transfer_prepared(source, parts, target, &prepared)
    }

    /// The target's work that no source or part changes: its foreground on
    /// the patch grid (`target_mask`, else thresholded saliency) and its
    /// foreground/background clusters. Keep it to answer further questions
    /// on the same target with [`Self::transfer_prepared`].
    pub fn prepare_target(
        &self,
        target: &ImageFeatures,
        target_mask: Option<&Mask>,
    ) -> Result<PreparedTarget> {
        let (trows, tcols) = target.grid;
        let foreground = match (target_mask, &target.saliency) {
            // The reference resizes the given mask straight to the patch grid.
            (Some(m), _) => m.resize_nearest(tcols, trows),
            (None, Some(s)) => Mask::new(
                tcols,
                trows,
                s.iter().map(|v| *v > self.cfg.saliency_thresh).collect(),
            )?,
            (None, None) => {
                return Err(AffCorrsError::Input(
                    "the target has neither a mask nor a saliency map: compute its features with saliency".into(),
                ))
            }
        };
        let tgt = GridDescriptors {
            data: &target.descriptors,
            rows: trows,
            cols: tcols,
            dim: target.dim,
        };
        let clusters = target_clusters(&tgt, &foreground.data, &self.cfg.matching)?;
        Ok(PreparedTarget {
            foreground,
            clusters,
        })
    }

    /// [`Self::transfer`] on a target prepared by [`Self::prepare_target`]
    /// (from the same `target` features): the same result.
    pub fn transfer_prepared(
        &self,
        source: &ImageFeatures,
        parts: &[Mask],
        target: &ImageFeatures,
        prepared: &PreparedTarget,
    ) -> Result<Transfer> {
        self.transfer_rec(source, parts, target, prepared, None)
    }

    /// [`Self::transfer_prepared`], recording each part's unary map as it is
    /// handed to the dense CRF ([`crf_unary`]) in `taps` as `crf_unary.<k>`
    /// (`[2, H, W]` at the target's load size, label-major; ENCODER tier).
    pub fn transfer_taps(
        &self,
        source: &ImageFeatures,
        parts: &[Mask],
        target: &ImageFeatures,
        prepared: &PreparedTarget,
        taps: &mut Taps,
    ) -> Result<Transfer> {
        self.transfer_rec(source, parts, target, prepared, Some(taps))
    }

    fn transfer_rec(
        &self,
        source: &ImageFeatures,
        parts: &[Mask],
        target: &ImageFeatures,
        prepared: &PreparedTarget,
        mut rec: Option<&mut Taps>,
    ) -> Result<Transfer> {
        let (sl_w, sl_h) = (
            source.loaded.width() as usize,
            source.loaded.height() as usize,
        );
        let (tl_w, tl_h) = (
            target.loaded.width() as usize,
            target.loaded.height() as usize,
        );
        let (srows, scols) = source.grid;
        let (trows, tcols) = target.grid;
        let fg = &prepared.foreground;
        if (fg.width, fg.height) != (tcols, trows) {
            return Err(AffCorrsError::Input(format!(
                "the prepared target's grid {}x{} is not the target's {tcols}x{trows}: prepare it from these features",
                fg.width, fg.height
            )));
        }
        let clusters = &prepared.clusters;
        let mut diagnostics = target.diagnostics.clone();
        diagnostics.extend(clusters.diagnostics.iter().cloned());
        let part_grids: Vec<Vec<bool>> = parts
            .iter()
            .map(|p| {
                p.resize_nearest(sl_w, sl_h)
                    .resize_nearest(scols, srows)
                    .data
            })
            .collect();
        let src = GridDescriptors {
            data: &source.descriptors,
            rows: srows,
            cols: scols,
            dim: source.dim,
        };
        let scores = part_scores(&src, &part_grids, clusters, &self.cfg.matching)?;
        let rgb = target.loaded.as_raw();
        let mut out = Vec::with_capacity(scores.len());
        for (k, s) in scores.into_iter().enumerate() {
            diagnostics.extend(s.diagnostics.iter().map(|d| format!("part {k}: {d}")));
            let unary = crf_unary(&s.score, s.not_part, (trows, tcols), (tl_w, tl_h));
            if let Some(taps) = rec.as_deref_mut() {
                taps.push(
                    format!("crf_unary.{k}"),
                    vec![2, tl_h, tl_w],
                    unary.clone(),
                    Tier::ENCODER,
                );
            }
            let crf = DenseCrf2d::affcorrs(tl_w, tl_h, 2, &unary, rgb)?;
            let q = crf.inference(self.cfg.crf_iterations)?;
            let labels = argmax_labels(&q, 2);
            out.push(Mask::new(
                tl_w,
                tl_h,
                labels.iter().map(|l| *l == 1).collect(),
            )?);
        }
        Ok(Transfer {
            parts: out,
            foreground: prepared.foreground.clone(),
            diagnostics,
        })
    }
}

fn push_tensor(taps: &mut Taps, name: &str, t: &Tensor, tier: Tier) -> Result<()> {
    let data = t.flatten_all()?.to_vec1::<f32>()?;
    taps.push(name, t.dims().to_vec(), data, tier);
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn settings_read_from_json_keep_the_defaults_of_what_is_left_out() {
        let dir = std::env::temp_dir().join(format!("affcorrs-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.json");
        std::fs::write(&good, r#"{"load_size": 128, "matching": {"n_kt": 20}}"#).unwrap();
        let c = AffCorrsConfig::from_json_file(&good).unwrap();
        let d = AffCorrsConfig::default();
        assert_eq!((c.load_size, c.matching.n_kt), (128, 20));
        assert_eq!(
            (c.layer, c.matching.n_kq, c.matching.n_kt_bg),
            (d.layer, d.matching.n_kq, d.matching.n_kt_bg)
        );
        assert_eq!(c.saliency_heads, d.saliency_heads);
        // A misspelt field is an error naming the file, not a silent default.
        let typo = dir.join("typo.json");
        std::fs::write(&typo, r#"{"load_sise": 128}"#).unwrap();
        let e = AffCorrsConfig::from_json_file(&typo)
            .unwrap_err()
            .to_string();
        assert!(e.contains("typo.json") && e.contains("load_sise"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
