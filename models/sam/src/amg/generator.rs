//! `SamAutomaticMaskGenerator`.

use super::grid::{
    build_all_layer_point_grids, generate_crop_boxes, is_box_near_crop_edge, CropBox,
};
use crate::error::{input, Result, SamError};
use crate::fastmath::{threshold_row, Cuts};
use crate::predictor::{ImageEmbedding, Prompt};
use crate::processor::{apply_coords, RgbImage, Upsampler};
use crate::prompt_encoder::PointLabel;
use crate::sam::Sam;
use candle_core::Tensor;
use rayon::prelude::*;
use tog_kernels::boxes::batched_nms;
use tog_kernels::components::{remove_small_regions, RegionMode};
use tog_kernels::{BitMask, Rle};

/// How masks are returned (`output_mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum OutputMode {
    /// `"binary_mask"` (default).
    #[default]
    BinaryMask,
    /// `"uncompressed_rle"`.
    UncompressedRle,
    /// `"coco_rle"` (pycocotools' compressed string).
    CocoRle,
}

/// The generator's parameters, with upstream's names and defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct AmgConfig {
    /// Points per image side (32); `None` requires `point_grids`.
    pub points_per_side: Option<usize>,
    /// Prompts decoded together (64).
    pub points_per_batch: usize,
    /// Keep masks whose predicted IoU is `>` this (0.88); `<= 0` disables the filter.
    pub pred_iou_thresh: f32,
    /// Keep masks whose stability score is `>=` this (0.95); `<= 0` disables the filter.
    pub stability_score_thresh: f32,
    /// Logit offset of the stability score (1.0).
    pub stability_score_offset: f32,
    /// Box IoU of the per-crop NMS (0.7).
    pub box_nms_thresh: f64,
    /// Crop layers (0).
    pub crop_n_layers: usize,
    /// Box IoU of the cross-crop NMS (0.7).
    pub crop_nms_thresh: f64,
    /// Crop overlap as a fraction of the short side (512 / 1500).
    pub crop_overlap_ratio: f64,
    /// Points per side shrink by this factor per layer (1).
    pub crop_n_points_downscale_factor: usize,
    /// Explicit normalized `(x, y)` grids, one per layer (exclusive with `points_per_side`).
    pub point_grids: Option<Vec<Vec<[f64; 2]>>>,
    /// Remove islands and fill holes smaller than this many pixels (0 = off).
    pub min_mask_region_area: usize,
    /// Output form.
    pub output_mode: OutputMode,
}

impl Default for AmgConfig {
    fn default() -> Self {
        AmgConfig {
            points_per_side: Some(32),
            points_per_batch: 64,
            pred_iou_thresh: 0.88,
            stability_score_thresh: 0.95,
            stability_score_offset: 1.0,
            box_nms_thresh: 0.7,
            crop_n_layers: 0,
            crop_nms_thresh: 0.7,
            crop_overlap_ratio: 512.0 / 1500.0,
            crop_n_points_downscale_factor: 1,
            point_grids: None,
            min_mask_region_area: 0,
            output_mode: OutputMode::BinaryMask,
        }
    }
}

/// A mask in the requested output form.
#[derive(Clone, Debug, PartialEq)]
pub enum Segmentation {
    /// Binary mask at image size.
    Binary(BitMask),
    /// Uncompressed COCO RLE.
    Rle(Rle),
    /// Compressed COCO RLE string (`counts`) with its `[h, w]` size.
    CocoRle {
        /// `[h, w]`.
        size: [usize; 2],
        /// pycocotools' compressed counts.
        counts: String,
    },
}

/// One generated mask, as upstream's annotation dict.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskRecord {
    /// The mask.
    pub segmentation: Segmentation,
    /// Set pixels.
    pub area: u64,
    /// `[x, y, w, h]` from the inclusive box (upstream's convention: `w = x1 - x0` with `x1` the last column).
    pub bbox: [f64; 4],
    /// Predicted IoU.
    pub predicted_iou: f32,
    /// The point prompt in image pixels.
    pub point_coords: [f64; 2],
    /// Stability score.
    pub stability_score: f32,
    /// `[x, y, w, h]` of the crop that produced it.
    pub crop_box: [f64; 4],
}

/// Where [`SamAutomaticMaskGenerator::generate_with_stats`] spent its time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GenerateStats {
    /// Crops processed (1 without crop layers).
    pub crops: usize,
    /// Seconds in the image encoder (all crops).
    pub encoder_seconds: f64,
    /// Seconds in total.
    pub total_seconds: f64,
}

/// A candidate mask during generation.
#[derive(Clone, Debug)]
struct Cand {
    rle: Rle,
    /// Inclusive `[x0, y0, x1, y1]`, image frame.
    bbox: [f32; 4],
    iou: f32,
    point: [f64; 2],
    stability: f32,
    crop: [usize; 4],
}

/// The automatic mask generator over a model.
#[derive(Debug)]
pub struct SamAutomaticMaskGenerator<'a> {
    model: &'a Sam,
    cfg: AmgConfig,
    grids: Vec<Vec<[f64; 2]>>,
}

/// `batched_mask_to_box` for one mask: inclusive `[x0, y0, x1, y1]`, zeros when empty.
fn inclusive_box(m: &BitMask) -> [f32; 4] {
    match m.bbox() {
        Some(b) => [
            b.x0 as f32,
            b.y0 as f32,
            (b.x1 - 1) as f32,
            (b.y1 - 1) as f32,
        ],
        None => [0.0; 4],
    }
}

impl<'a> SamAutomaticMaskGenerator<'a> {
    /// Checks the parameters as upstream's constructor does.
    pub fn new(model: &'a Sam, cfg: AmgConfig) -> Result<Self> {
        let grids = match (&cfg.points_per_side, &cfg.point_grids) {
            (Some(n), None) => build_all_layer_point_grids(
                *n,
                cfg.crop_n_layers,
                cfg.crop_n_points_downscale_factor,
            ),
            (None, Some(g)) => g.clone(),
            _ => {
                return Err(input(
                    "exactly one of points_per_side and point_grids must be given",
                ))
            }
        };
        if grids.len() < cfg.crop_n_layers + 1 {
            return Err(input(format!(
                "{} point grids for {} crop layers",
                grids.len(),
                cfg.crop_n_layers + 1
            )));
        }
        if cfg.points_per_batch == 0 {
            return Err(input("points_per_batch must be positive"));
        }
        Ok(SamAutomaticMaskGenerator { model, cfg, grids })
    }

    /// The parameters.
    pub fn config(&self) -> &AmgConfig {
        &self.cfg
    }

    /// Generates masks for an image (`generate`).
    pub fn generate(&self, img: &RgbImage) -> Result<Vec<MaskRecord>> {
        Ok(self.generate_with_stats(img)?.0)
    }

    /// [`Self::generate`], also returning where the time went.
    pub fn generate_with_stats(&self, img: &RgbImage) -> Result<(Vec<MaskRecord>, GenerateStats)> {
        let start = std::time::Instant::now();
        let mut stats = GenerateStats::default();
        let (h, w) = (img.height, img.width);
        let crops = generate_crop_boxes(h, w, self.cfg.crop_n_layers, self.cfg.crop_overlap_ratio);
        let mut data = Vec::new();
        for crop in &crops {
            data.extend(self.process_crop(img, crop, &mut stats)?);
        }
        if crops.len() > 1 && !data.is_empty() {
            let boxes: Vec<[f32; 4]> = data.iter().map(|c| c.bbox).collect();
            let scores: Vec<f32> = data
                .iter()
                .map(|c| 1.0 / (((c.crop[2] - c.crop[0]) * (c.crop[3] - c.crop[1])) as f32))
                .collect();
            let keep = batched_nms(
                &boxes,
                &scores,
                &vec![0; boxes.len()],
                self.cfg.crop_nms_thresh,
            )?;
            data = keep.into_iter().map(|i| data[i].clone()).collect();
        }
        if self.cfg.min_mask_region_area > 0 {
            data = self.postprocess_small_regions(data)?;
        }
        let out = data
            .into_iter()
            .map(|c| self.record(c))
            .collect::<Result<Vec<_>>>()?;
        stats.total_seconds = start.elapsed().as_secs_f64();
        Ok((out, stats))
    }

    /// A segmenter-style entry point (for the engine's `Segmenter`): the
    /// generated masks as image-sized binary masks with their predicted IoU,
    /// in output order, whatever `output_mode` says.
    pub fn segment(&self, img: &RgbImage) -> Result<Vec<(BitMask, f32)>> {
        self.generate(img)?
            .into_iter()
            .map(|r| {
                let m = match r.segmentation {
                    Segmentation::Binary(m) => m,
                    Segmentation::Rle(rle) => rle.decode()?,
                    Segmentation::CocoRle { size, counts } => {
                        Rle::from_compressed(size[0], size[1], &counts)?.decode()?
                    }
                };
                Ok((m, r.predicted_iou))
            })
            .collect()
    }

    fn record(&self, c: Cand) -> Result<MaskRecord> {
        let area = c.rle.area();
        let segmentation = match self.cfg.output_mode {
            OutputMode::BinaryMask => Segmentation::Binary(c.rle.decode()?),
            OutputMode::UncompressedRle => Segmentation::Rle(c.rle.clone()),
            OutputMode::CocoRle => Segmentation::CocoRle {
                size: [c.rle.height(), c.rle.width()],
                counts: c.rle.to_compressed(),
            },
        };
        let b = c.bbox;
        let cb = c.crop;
        Ok(MaskRecord {
            segmentation,
            area,
            bbox: [
                b[0] as f64,
                b[1] as f64,
                (b[2] - b[0]) as f64,
                (b[3] - b[1]) as f64,
            ],
            predicted_iou: c.iou,
            point_coords: c.point,
            stability_score: c.stability,
            crop_box: [
                cb[0] as f64,
                cb[1] as f64,
                (cb[2] - cb[0]) as f64,
                (cb[3] - cb[1]) as f64,
            ],
        })
    }

    fn postprocess_small_regions(&self, mut data: Vec<Cand>) -> Result<Vec<Cand>> {
        if data.is_empty() {
            return Ok(data);
        }
        let min_area = self.cfg.min_mask_region_area as f64;
        let fixed: Vec<(BitMask, bool)> = data
            .par_iter()
            .map(|c| -> Result<(BitMask, bool)> {
                let m = c.rle.decode()?;
                let (m, ch1) = remove_small_regions(&m, min_area, RegionMode::Holes);
                let (m, ch2) = remove_small_regions(&m, min_area, RegionMode::Islands);
                Ok((m, !(ch1 || ch2)))
            })
            .collect::<Result<_>>()?;
        let boxes: Vec<[f32; 4]> = fixed.iter().map(|(m, _)| inclusive_box(m)).collect();
        let scores: Vec<f32> = fixed
            .iter()
            .map(|(_, u)| if *u { 1.0 } else { 0.0 })
            .collect();
        let thresh = self.cfg.box_nms_thresh.max(self.cfg.crop_nms_thresh);
        let keep = batched_nms(&boxes, &scores, &vec![0; boxes.len()], thresh)?;
        for &i in &keep {
            if scores[i] == 0.0 {
                data[i].rle = Rle::encode(&fixed[i].0)?;
                data[i].bbox = boxes[i];
            }
        }
        Ok(keep.into_iter().map(|i| data[i].clone()).collect())
    }

    fn process_crop(
        &self,
        img: &RgbImage,
        crop: &CropBox,
        stats: &mut GenerateStats,
    ) -> Result<Vec<Cand>> {
        let [x0, y0, x1, y1] = crop.xyxy;
        let cropped = if crop.xyxy == [0, 0, img.width, img.height] {
            img.clone()
        } else {
            img.crop(x0, y0, x1, y1)?
        };
        let t = std::time::Instant::now();
        let emb = self.model.embed_image(&cropped)?;
        stats.encoder_seconds += t.elapsed().as_secs_f64();
        stats.crops += 1;
        self.decode_crop(&emb, crop, (img.height, img.width))
    }

    /// Generates masks from an image embedding computed earlier (for example
    /// with [`Sam::embed_image`], or cached on disk): the whole generator
    /// without the encoder. Only without crop layers, since every crop needs
    /// its own embedding; the image size is the embedding's `original_size`.
    pub fn generate_from_embedding(&self, emb: &ImageEmbedding) -> Result<Vec<MaskRecord>> {
        if self.cfg.crop_n_layers > 0 {
            return Err(input(
                "generate_from_embedding works without crop layers only (crop_n_layers = 0): \
                 each crop needs its own embedding",
            ));
        }
        let (h, w) = emb.original_size;
        let crop = generate_crop_boxes(h, w, 0, self.cfg.crop_overlap_ratio)
            .into_iter()
            .next()
            .ok_or_else(|| input("no crop box for the image"))?;
        let mut data = self.decode_crop(emb, &crop, (h, w))?;
        if self.cfg.min_mask_region_area > 0 {
            data = self.postprocess_small_regions(data)?;
        }
        data.into_iter().map(|c| self.record(c)).collect()
    }

    /// Decodes the point grid of one crop on its embedding, with the per-crop NMS.
    fn decode_crop(
        &self,
        emb: &ImageEmbedding,
        crop: &CropBox,
        orig: (usize, usize),
    ) -> Result<Vec<Cand>> {
        let [x0, y0, _, _] = crop.xyxy;
        let (ch, cw) = emb.original_size;
        let grid = self
            .grids
            .get(crop.layer)
            .ok_or_else(|| input("missing point grid"))?;
        let points: Vec<[f64; 2]> = grid
            .iter()
            .map(|p| [p[0] * cw as f64, p[1] * ch as f64])
            .collect();
        let mut data = Vec::new();
        for batch in points.chunks(self.cfg.points_per_batch) {
            data.extend(self.process_batch(emb, batch, crop, orig)?);
        }
        // Per-crop NMS on crop-frame boxes, scored by predicted IoU.
        let boxes: Vec<[f32; 4]> = data.iter().map(|c: &Cand| c.bbox).collect();
        let scores: Vec<f32> = data.iter().map(|c| c.iou).collect();
        let keep = batched_nms(
            &boxes,
            &scores,
            &vec![0; boxes.len()],
            self.cfg.box_nms_thresh,
        )?;
        let (ox, oy) = (x0 as f32, y0 as f32);
        Ok(keep
            .into_iter()
            .map(|i| {
                let mut c = data[i].clone();
                c.bbox = [
                    c.bbox[0] + ox,
                    c.bbox[1] + oy,
                    c.bbox[2] + ox,
                    c.bbox[3] + oy,
                ];
                c.point = [c.point[0] + x0 as f64, c.point[1] + y0 as f64];
                c
            })
            .collect())
    }

    /// Decodes one batch of points (crop pixel coordinates) and applies the
    /// per-mask filters in upstream's order. Boxes and points stay in the
    /// crop frame; masks are uncropped to the image.
    fn process_batch(
        &self,
        emb: &ImageEmbedding,
        points: &[[f64; 2]],
        crop: &CropBox,
        orig: (usize, usize),
    ) -> Result<Vec<Cand>> {
        let model = self.model;
        let s = model.config.encoder.img_size;
        let prompts: Vec<Prompt> = points
            .iter()
            .map(|p| Prompt {
                points: vec![(
                    apply_coords(*p, emb.original_size, s),
                    PointLabel::Foreground,
                )],
                bbox: None,
                mask_input: None,
            })
            .collect();
        let nm = model.mask_decoder.num_mask_tokens();
        let outputs: Vec<usize> = (1..nm).collect();
        let mut cands = Vec::new();
        // Micro-batches bound the memory of the per-prompt image-side tensors.
        const MICRO: usize = 16;
        for (mb, chunk) in prompts.chunks(MICRO).enumerate() {
            let sparse = model.sparse_tokens(chunk)?;
            let dec = model
                .mask_decoder
                .decode_tokens(&emb.src, &emb.pe, &sparse)?;
            let iou = dec.iou.to_vec2::<f32>()?;
            // NaN predicted IoUs would fail every threshold below and make a
            // broken network look like a scene without objects.
            if iou.iter().flatten().any(|v| !v.is_finite()) {
                return Err(SamError::NonFinite(
                    "the mask decoder's predicted IoU is NaN or infinite; check the SAM checkpoint"
                        .into(),
                ));
            }
            let passes = |v: f32| self.cfg.pred_iou_thresh <= 0.0 || v > self.cfg.pred_iou_thresh;
            let selected: Vec<usize> = (0..chunk.len())
                .filter(|&b| outputs.iter().any(|&k| passes(iou[b][k])))
                .collect();
            if selected.is_empty() {
                continue;
            }
            // Every prompt kept (as with pred_iou_thresh 0): no copy of the
            // image-sized keys.
            let (tokens, keys) = if selected.len() == chunk.len() {
                (dec.mask_tokens.clone(), dec.keys.clone())
            } else {
                let idx = Tensor::from_vec(
                    selected.iter().map(|&b| b as u32).collect::<Vec<_>>(),
                    selected.len(),
                    emb.src.device(),
                )?;
                (
                    dec.mask_tokens.index_select(&idx, 0)?,
                    dec.keys.index_select(&idx, 0)?,
                )
            };
            let planes = model
                .mask_decoder
                .upscale_planes(&tokens, &keys, &outputs)?;
            let lh = 4 * model.config.embedding_size();
            let lw = lh;
            let up = Upsampler::new(lh, s, emb.input_size, emb.original_size);
            // (prompt, output) pairs in upstream's flatten(0, 1) order.
            let jobs: Vec<(usize, usize, usize)> = selected
                .iter()
                .enumerate()
                .flat_map(|(j, &b)| outputs.iter().map(move |&k| (j, b, k)))
                .filter(|&(_, b, k)| passes(iou[b][k]))
                .collect();
            let per: Vec<Option<Cand>> = jobs
                .par_iter()
                .map(|&(j, b, k)| {
                    let o = k - outputs[0];
                    let plane = &planes[(j * outputs.len() + o) * lh * lw..][..lh * lw];
                    self.mask_candidate(plane, &up, iou[b][k], points[mb * MICRO + b], crop, orig)
                })
                .collect::<Result<_>>()?;
            cands.extend(per.into_iter().flatten());
        }
        Ok(cands)
    }

    /// Stability filter, binarisation, box, crop-edge filter, uncrop, RLE for one mask.
    fn mask_candidate(
        &self,
        low_res: &[f32],
        up: &Upsampler,
        iou: f32,
        point: [f64; 2],
        crop: &CropBox,
        orig: (usize, usize),
    ) -> Result<Option<Cand>> {
        // Full-resolution logits are streamed row by row: counted at the two
        // stability cuts and thresholded into mask bits, never stored.
        let (h, w) = up.original_size;
        let t = self.model.config.mask_threshold;
        let off = self.cfg.stability_score_offset;
        let cuts = Cuts {
            t,
            hi: t + off,
            lo: t - off,
        };
        let (mut inter, mut union) = (0u64, 0u64);
        let wpr = BitMask::words_for_width(w);
        let mut words = vec![0u64; h * wpr];
        up.for_each_row(low_res, |y, row| {
            let (h, l) = threshold_row(row, cuts, &mut words[y * wpr..(y + 1) * wpr]);
            inter += h;
            union += l;
        });
        let stability = inter as f32 / union as f32;
        // NaN (empty at the low cut) fails, as upstream's `>=` does.
        let keep = stability >= self.cfg.stability_score_thresh;
        if self.cfg.stability_score_thresh > 0.0 && !keep {
            return Ok(None);
        }
        let mask = BitMask::from_words(w, h, words)?;
        let bbox = inclusive_box(&mask);
        let (oh, ow) = orig;
        if is_box_near_crop_edge(bbox, crop.xyxy, [0, 0, ow, oh], 20.0) {
            return Ok(None);
        }
        let full = if crop.xyxy == [0, 0, ow, oh] {
            mask
        } else {
            mask.paste(ow, oh, crop.xyxy[0] as i64, crop.xyxy[1] as i64)
        };
        Ok(Some(Cand {
            rle: Rle::encode(&full)?,
            bbox,
            iou,
            point,
            stability,
            crop: crop.xyxy,
        }))
    }
}
