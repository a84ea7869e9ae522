//! `tog parity s2anet`: mmrotate 0.3.4's S²A-Net (the torch port in
//! `tools/parity/s2anet.py`) with mmrotate's test pipeline.
//!
//! The checkpoint (mmrotate names; `.pth` as mmrotate saves it, or
//! safetensors; several files read as one) is loaded through the engine's
//! `S2ANetProposer::load`, as `--grasps s2anet` loads it, with the class count
//! read from the checkpoint and `odm_head.or_conv.indices` used when the
//! checkpoint holds it (an int32 buffer, from a `.pth` too). The
//! configuration is the reference's `config` metadata (or `--config`): tog's
//! `S2ANetConfig` JSON; without one, mmrotate's `s2anet_r50_fpn_1x_dota_le135`.
//! Each stored image runs alone; its taps are prefixed `image<i>.`, in the
//! order mmrotate computes them (each stage on all five levels before the
//! next; `L` = `p3`…`p7`):
//!
//! | tap | tier |
//! | --- | --- |
//! | `input` `(1, 3, H, W)`: resized (OpenCV-exact bilinear), normalized, padded | `EXACT` |
//! | `backbone.c2` … `backbone.c5` (NCHW) | `ENCODER` |
//! | `fpn.p3` … `fpn.p7` | `ENCODER` |
//! | `fam.L.cls` (logits, the branch mmrotate discards at test time), `fam.L.reg` (deltas) | `ENCODER` |
//! | `fam.L.rois` `(H·W, 5)`: FAM boxes, `[cx, cy, w, h, a]` in padded-input pixels | `BOX` (1e-3 + 1e-3·\|ref\|) |
//! | `align.L`: AlignConv output | `ENCODER` |
//! | `odm.L.or_feat` (ORConv2d), `odm.L.pooled` (rotation-invariant pooling), `odm.L.cls`, `odm.L.reg` | `ENCODER` |
//! | `dets.boxes` `(n, 5)` in image pixels | `BOX` |
//! | `dets.scores` `(n)` | `ENCODER` |
//! | `dets.labels` `(n)` | `EXACT` |
//!
//! `BOX`: decoded boxes are `anchor · exp(δ)` and `δ · anchor` in pixels, so
//! the deltas' ENCODER error scales with the box; the bound is ENCODER's
//! relative one on a 1e-3 absolute floor (also for the angle, `π·δa`).
//! The detections are compared as sets: ours are paired with the
//! reference's (same label, largest rotated IoU) and listed in the
//! reference's order; a detection without a partner, or a different count,
//! fails the three `dets` taps.

use anyhow::Context as _;
use candle_core::DType;
use tog_engine::adapters::s2anet::{ReferenceDetections, S2ANetConfig};
use tog_engine::adapters::S2ANetProposer;
use tog_nn::taps::Taps;
use tog_weights::KeyMap;

use crate::commands::parity::Context;

/// The reference's detections of image `i`, when it stores them.
fn reference_detections(ctx: &Context, i: usize) -> anyhow::Result<Option<ReferenceDetections>> {
    let get = |name: &str| ctx.reference.taps.get(&format!("image{i}.dets.{name}"));
    let (Some(b), Some(s), Some(l)) = (get("boxes"), get("scores"), get("labels")) else {
        return Ok(None);
    };
    let bad = || format!("the reference's image{i}.dets taps are not (n, 5), (n), (n)");
    let boxes = b.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    let scores = s.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    let labels = l.to_dtype(DType::I64)?.flatten_all()?.to_vec1::<i64>()?;
    let n = scores.len();
    if boxes.len() != 5 * n || labels.len() != n {
        anyhow::bail!("{}", bad());
    }
    Ok(Some(ReferenceDetections {
        boxes: boxes
            .chunks_exact(5)
            .map(|c| [c[0], c[1], c[2], c[3], c[4]])
            .collect(),
        scores,
        labels: labels
            .into_iter()
            .map(|v| usize::try_from(v).with_context(bad))
            .collect::<anyhow::Result<_>>()?,
    }))
}

/// tog's taps of S²A-Net on the reference's images.
pub fn taps(ctx: &Context) -> anyhow::Result<Taps> {
    let cfg = ctx
        .config
        .as_deref()
        .map(S2ANetConfig::from_json_str)
        .transpose()
        .context(
            "the S²A-Net configuration (the reference's `config` metadata or --config) is not \
             tog's S2ANetConfig JSON",
        )?;
    let (proposer, report) = S2ANetProposer::load(ctx.weights, &KeyMap::identity(), cfg)
        .context("loading the S²A-Net checkpoint (mmrotate names, .pth or safetensors)")?;
    let indices = if report.used.contains("odm_head.or_conv.indices") {
        "from the checkpoint"
    } else {
        "rebuilt as ORConv2d registers it (the checkpoint has none)"
    };
    let counters = report
        .unused
        .iter()
        .filter(|n| n.ends_with("num_batches_tracked"))
        .count();
    let other: Vec<&str> = report
        .unused
        .iter()
        .filter(|n| !n.ends_with("num_batches_tracked"))
        .map(String::as_str)
        .collect();
    eprintln!(
        "s2anet: {} tensors used; or_conv.indices {indices}; unused: {counters} BatchNorm counters{}",
        report.used.len(),
        if other.is_empty() {
            String::new()
        } else {
            format!(
                " and {} other tensors ({}{})",
                other.len(),
                other[..other.len().min(8)].join(", "),
                if other.len() > 8 { ", …" } else { "" }
            )
        }
    );
    let mut taps = Taps::new();
    for (i, image) in ctx.images()?.iter().enumerate() {
        let inspection = proposer
            .detector()
            .inspect(image)
            .with_context(|| format!("running S²A-Net on image {i}"))?;
        let reference = reference_detections(ctx, i)?;
        taps.extend_prefixed(&format!("image{i}."), inspection.taps(reference.as_ref()));
    }
    Ok(taps)
}
