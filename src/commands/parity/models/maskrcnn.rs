//! `tog parity maskrcnn`: torchvision's Mask R-CNN as tog runs it.
//!
//! The detector is loaded as the pipeline loads it
//! (`tog_engine::adapters::maskrcnn::MaskRcnnModel::load`: safetensors or
//! `.pth`, torchvision names old or new). The configuration is the
//! reference's (or `--config`): tog's `MaskRcnnConfig` JSON; without one,
//! `maskrcnn_resnet50_fpn` with the checkpoint's class count.
//!
//! Taps per image `i` (prefix `image<i>.`), in computing order
//! (`tog_maskrcnn::MaskRcnn::detect_with_taps`):
//!
//! | tap | tier |
//! | --- | --- |
//! | `transform`: normalized, resized, zero-padded input `[1, 3, Hp, Wp]` | `LAYER` |
//! | `backbone.body.layer1` … `layer4`; `backbone.fpn.0` … `3`, `backbone.fpn.pool` | `ENCODER` |
//! | `rpn.proposals` `[P, 4]` (resized frame), `rpn.scores` `[P]` | `ENCODER` |
//! | `roi_heads.box_roi_pool` `[P, C, 7, 7]`, `box_head`, `class_logits`, `box_regression` | `ENCODER` |
//! | `roi_heads.boxes` `[D, 4]`, `roi_heads.scores` `[D]` (resized frame) | `ENCODER` |
//! | `roi_heads.labels` `[D]` | `EXACT` |
//! | `roi_heads.mask_roi_pool`, `mask_head` `[D, C, 14, 14]` | `ENCODER` |
//! | `roi_heads.mask_logits`, `mask_probs` `[D, 28, 28]` (each detection's class) | `ENCODER`, `PROBABILITY` (1e-3) |
//! | `boxes` `[D, 4]` (original frame) | `ENCODER` |
//! | `masks.probabilities` `[D, H, W]`: pasted, before thresholding | `PROBABILITY` (1e-3) |
//! | `masks` `[D, H, W]`: thresholded | `MASK` (IoU ≥ 0.99 per mask) |
//!
//! Each head runs on the reference's inputs when the reference has them
//! (`tog_maskrcnn::MaskRcnn::taps_given`): the box head on the reference's
//! `rpn.proposals`, the mask head and the pasting on its `roi_heads.boxes`,
//! `labels` and `scores`. So each stage is compared on its own inputs:
//! RoIAlign samples the maps at the boxes' coordinates, and on a full-size
//! R50-FPN proposals 0.02 px apart (well within their tier) moved the pooled
//! features 2.6× beyond theirs, and the masks after them further. The
//! network's own proposals and detections are tapped and compared too.
//!
//! Proposals and detections are compared as sets, in the reference's order:
//! each reference proposal is paired with our nearest unpaired one (each
//! detection with our nearest of the same label), and the rows of every tap
//! of that set are put in that order before the comparison (near-tied scores
//! may sort either way; the values are compared unchanged). A reordering is
//! reported on stderr.
//!
//! Then, once, `roi_align.<j>`: `tog_nn::roi_align` with the reference's
//! non-square output sizes (e.g. `(7, 5)`) on the map and boxes stored in the
//! reference (`input.roi_align.features` NCHW, `input.roi_align.rois` `[K, 5]`,
//! `input.roi_align.params` rows `out_h, out_w, spatial_scale,
//! sampling_ratio, aligned`), `[K, C, out_h, out_w]`, tier `LAYER`.

use anyhow::{bail, Context as _};
use candle_core::DType;
use tog_engine::adapters::maskrcnn::{BoxDetections, MaskRcnnConfig, MaskRcnnModel, StageInputs};
use tog_nn::conv::FeatureMap;
use tog_nn::roi_align::{roi_align, RoiAlignSpec};
use tog_nn::taps::{reference_order, Tap, Taps, Tier};

use crate::commands::parity::{Context, Reference};

/// The taps reordered with the proposals (their first axis is the proposal).
const PROPOSAL_TAPS: [&str; 6] = [
    "rpn.proposals",
    "rpn.scores",
    "roi_heads.box_roi_pool",
    "roi_heads.box_head",
    "roi_heads.class_logits",
    "roi_heads.box_regression",
];

/// The taps reordered with the detections.
const DETECTION_TAPS: [&str; 10] = [
    "roi_heads.boxes",
    "roi_heads.scores",
    "roi_heads.labels",
    "roi_heads.mask_roi_pool",
    "roi_heads.mask_head",
    "roi_heads.mask_logits",
    "roi_heads.mask_probs",
    "boxes",
    "masks.probabilities",
    "masks",
];

/// tog's taps of Mask R-CNN on the reference's images, then the RoIAlign cases.
pub fn taps(ctx: &Context) -> anyhow::Result<Taps> {
    let cfg = match &ctx.config {
        Some(text) => {
            let cfg: MaskRcnnConfig = serde_json::from_str(text).context(
                "the Mask R-CNN configuration (the reference's `config` metadata or --config) is \
                 not tog's MaskRcnnConfig JSON",
            )?;
            cfg.validate()
                .context("the Mask R-CNN configuration does not make a network")?;
            Some(cfg)
        }
        None => None,
    };
    let (model, _) = MaskRcnnModel::load(ctx.weights, cfg, None).with_context(|| {
        format!(
            "loading Mask R-CNN from {}; give the checkpoint the reference was made from, or its \
             configuration with --config",
            ctx.weight_names()
        )
    })?;
    let mut out = Taps::new();
    for (i, image) in ctx.images()?.iter().enumerate() {
        let prefix = format!("image{i}.");
        let given = stage_inputs(ctx.reference, &prefix)?;
        let taps = model
            .network()
            .taps_given(image, &given)
            .with_context(|| format!("running Mask R-CNN on image {i}"))?;
        let taps = in_reference_order(taps, ctx.reference, &prefix, &given)?;
        out.extend_prefixed(&prefix, taps);
    }
    out.extend_prefixed("", roi_align_taps(ctx.reference)?);
    Ok(out)
}

/// The reference's proposals and detections of one image, where it has them.
fn stage_inputs(reference: &Reference, prefix: &str) -> anyhow::Result<StageInputs> {
    let boxes = |name: &str| -> anyhow::Result<Option<Vec<[f32; 4]>>> {
        Ok(reference_rows(reference, &format!("{prefix}{name}"), 4)?
            .map(|rows| rows.iter().map(|r| [r[0], r[1], r[2], r[3]]).collect()))
    };
    let column = |name: &str| -> anyhow::Result<Option<Vec<f32>>> {
        Ok(reference_rows(reference, &format!("{prefix}{name}"), 1)?
            .map(|rows| rows.into_iter().flatten().collect()))
    };
    let detections = match (
        boxes("roi_heads.boxes")?,
        column("roi_heads.labels")?,
        column("roi_heads.scores")?,
    ) {
        (Some(boxes), Some(labels), Some(scores)) => Some(BoxDetections {
            boxes,
            labels: labels.iter().map(|&l| l.max(0.0) as usize).collect(),
            scores,
        }),
        _ => None,
    };
    Ok(StageInputs {
        proposals: boxes("rpn.proposals")?,
        detections,
    })
}

/// The rows of `name` in the reference (`prefix` + name), as f32.
fn reference_rows(
    reference: &Reference,
    name: &str,
    width: usize,
) -> anyhow::Result<Option<Vec<Vec<f32>>>> {
    let Some(t) = reference.taps.get(name) else {
        return Ok(None);
    };
    let data = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    if width == 0 || data.len() % width != 0 {
        return Ok(None);
    }
    Ok(Some(
        data.chunks_exact(width).map(<[f32]>::to_vec).collect(),
    ))
}

fn rows(tap: &Tap) -> Vec<&[f32]> {
    let n = tap.shape.first().copied().unwrap_or(0);
    if n == 0 {
        return Vec::new();
    }
    tap.data.chunks_exact(tap.data.len() / n).collect()
}

/// Our rows and the reference's of a set's labels.
type LabelRows<'a> = (&'a [&'a [f32]], &'a [Vec<f32>]);

/// Our rows of a set in the reference's order
/// ([`tog_nn::taps::reference_order`]): each reference row pairs with the
/// nearest unpaired row of ours (by the largest coordinate difference; with
/// `labels`, only rows of the same label).
fn pairing(ours: &[&[f32]], theirs: &[Vec<f32>], labels: Option<LabelRows<'_>>) -> Vec<usize> {
    reference_order(ours.len(), theirs.len(), |i, j| {
        if labels.is_some_and(|(ol, tl)| ol[i] != tl[j].as_slice()) {
            return None;
        }
        let d = ours[i]
            .iter()
            .zip(&theirs[j])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        Some((-f64::from(d), 0.0))
    })
}

fn reorder(tap: &mut Tap, order: &[usize]) {
    let n = tap.shape.first().copied().unwrap_or(0);
    if n == 0 || order.len() != n {
        return;
    }
    let per = tap.data.len() / n;
    let data: Vec<f32> = order
        .iter()
        .flat_map(|&i| tap.data[i * per..][..per].iter().copied())
        .collect();
    tap.data = data;
}

/// Puts the proposal and detection sets of one image's taps in the
/// reference's order (see the module docs).
/// Taps computed from the reference's own proposals or detections (see
/// [`stage_inputs`]) are in its order already and stay as they are.
fn in_reference_order(
    taps: Taps,
    reference: &Reference,
    prefix: &str,
    given: &StageInputs,
) -> anyhow::Result<Taps> {
    let mut taps = taps.into_vec();
    let find = |taps: &[Tap], name: &str| taps.iter().position(|t| t.name == name);
    let proposal_group = if given.proposals.is_some() {
        &PROPOSAL_TAPS[..2]
    } else {
        &PROPOSAL_TAPS[..]
    };
    let detection_group = if given.detections.is_some() {
        &DETECTION_TAPS[..3]
    } else {
        &DETECTION_TAPS[..]
    };
    for (key, label, group, what) in [
        ("rpn.proposals", None, proposal_group, "proposals"),
        (
            "roi_heads.boxes",
            Some("roi_heads.labels"),
            detection_group,
            "detections",
        ),
    ] {
        let Some(k) = find(&taps, key) else {
            continue;
        };
        let Some(theirs) = reference_rows(reference, &format!("{prefix}{key}"), 4)? else {
            continue;
        };
        let ours = rows(&taps[k]);
        let label_rows = match label.and_then(|l| find(&taps, l)) {
            Some(li) => reference_rows(reference, &format!("{prefix}{}", taps[li].name), 1)?
                .map(|tl| (rows(&taps[li]), tl)),
            None => None,
        };
        let order = pairing(
            &ours,
            &theirs,
            label_rows
                .as_ref()
                .map(|(o, t)| (o.as_slice(), t.as_slice())),
        );
        let moved = order.iter().enumerate().filter(|(j, &i)| *j != i).count();
        if moved == 0 {
            continue;
        }
        eprintln!(
            "{prefix}{what}: {moved} of {} put in the reference's order (near-tied scores sort \
             either way); compared as sets",
            order.len()
        );
        for t in taps.iter_mut().filter(|t| group.contains(&t.name.as_str())) {
            reorder(t, &order);
        }
    }
    let mut out = Taps::new();
    for t in taps {
        out.push(t.name, t.shape, t.data, t.tier);
    }
    Ok(out)
}

/// `roi_align.<j>` for the reference's stored RoIAlign cases (none when it
/// stores no `roi_align.*` inputs).
fn roi_align_taps(reference: &Reference) -> anyhow::Result<Taps> {
    let mut out = Taps::new();
    let Some(features) = reference.inputs.get("roi_align.features") else {
        return Ok(out);
    };
    let x = FeatureMap::from_nchw(&features.to_dtype(DType::F32)?)
        .context("input.roi_align.features is not an NCHW map")?;
    let (rshape, rois) = reference.input_f32("roi_align.rois")?;
    let (pshape, params) = reference.input_f32("roi_align.params")?;
    if rshape.len() != 2 || rshape[1] != 5 || pshape.len() != 2 || pshape[1] != 5 {
        bail!(
            "input.roi_align.rois must be [K, 5] and input.roi_align.params [cases, 5], found \
             {rshape:?} and {pshape:?}"
        );
    }
    let rois: Vec<[f32; 5]> = rois
        .chunks_exact(5)
        .map(|r| [r[0], r[1], r[2], r[3], r[4]])
        .collect();
    for (j, p) in params.chunks_exact(5).enumerate() {
        let spec = RoiAlignSpec {
            output: (p[0] as usize, p[1] as usize),
            spatial_scale: p[2],
            sampling_ratio: p[3].max(0.0) as usize,
            aligned: p[4] != 0.0,
        };
        let pooled = roi_align(&x, &rois, spec).with_context(|| format!("roi_align case {j}"))?;
        out.push_nchw(format!("roi_align.{j}"), &pooled, Tier::LAYER);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairing_follows_the_reference_and_keeps_labels_apart() {
        let ours: Vec<Vec<f32>> = vec![
            vec![0.0, 0.0, 10.0, 10.0],
            vec![5.0, 5.0, 20.0, 20.0],
            vec![5.0, 5.0, 20.0, 20.0],
        ];
        let ours_r: Vec<&[f32]> = ours.iter().map(Vec::as_slice).collect();
        let theirs = vec![
            vec![5.0, 5.0, 20.0, 20.0],
            vec![0.0, 0.0, 10.0, 10.0],
            vec![5.0, 5.0, 20.0, 20.01],
        ];
        assert_eq!(pairing(&ours_r, &theirs, None), vec![1, 0, 2]);
        // the same boxes under other labels: label 2 must pair with our row 2
        let ol: Vec<Vec<f32>> = vec![vec![1.0], vec![1.0], vec![2.0]];
        let ol_r: Vec<&[f32]> = ol.iter().map(Vec::as_slice).collect();
        let tl = vec![vec![2.0], vec![1.0], vec![1.0]];
        assert_eq!(pairing(&ours_r, &theirs, Some((&ol_r, &tl))), vec![2, 0, 1]);
        // fewer reference rows: ours left over come last, in order
        assert_eq!(pairing(&ours_r, &theirs[1..2], None), vec![0, 1, 2]);
        let mut t = Tap {
            name: "t".into(),
            shape: vec![3, 2],
            data: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            tier: Tier::EXACT,
        };
        reorder(&mut t, &[2, 0, 1]);
        assert_eq!(t.data, vec![4.0, 5.0, 0.0, 1.0, 2.0, 3.0]);
    }
}
