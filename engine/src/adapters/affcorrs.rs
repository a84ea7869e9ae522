//! AffCorrs as the pipeline's [`AffordanceRecognizer`]: the reference's task
//! region (after the pipeline's crop, pad and alignment rotation) is the one
//! source part; the target is the chosen segment's crop.
//!
//! The target's foreground is AffCorrs' own saliency map by default, as
//! os_tog runs it ([`TargetForeground::Saliency`]); [`TargetForeground::Segment`]
//! uses the segment's crop mask instead. The part mask comes back at the
//! target's load size (256 on the short side; the pipeline's 256² crops load
//! as they are) and is resized to the crop by nearest neighbour; like os_tog,
//! it is not clipped to the segment unless [`AffCorrsAffordance::clip_to_target`]
//! is set.
//!
//! Two bounded caches keep DINO work across questions (least recently used
//! evicted; each entry is one image's log-binned descriptors, rows · cols ·
//! 6,528 f32 — about 104 MB for a 256² crop at AffCorrs' stride 4, 63 × 63
//! patches — plus its saliency):
//! - reference views by [`ReferenceKey`] ([`DEFAULT_REFERENCE_CACHE`]
//!   entries): the view is the rotated reference crop, so a knowledge-base
//!   entry has at most one view per alignment angle, and every task on it
//!   shares it (a view without a key is not cached; no image is hashed);
//! - targets by [`TargetKey`] ([`DEFAULT_TARGET_CACHE`] entries): a further
//!   question on a segment of a prepared scene (the same object, another
//!   task) skips the target's DINO pass and its clustering
//!   ([`AffCorrs::prepare_target`]) and costs only part scores and the CRF.
//!
//! Both hold exactly what would be recomputed, so answers are the same with
//! or without them.
//!
//! AffCorrs' findings (clusters left empty, an empty part, a constant
//! saliency map) come back with the part mask as `note` diagnostics named
//! `affcorrs: …`, and the pipeline adds them to the trace.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device};
/// DINO and AffCorrs' types, for callers outside the engine (`tog parity dino`).
pub use tog_affcorrs::dino::{Dino, DinoConfig};
/// AffCorrs' call, its settings and its stages (parity taps included).
pub use tog_affcorrs::transfer::{AffCorrs, AffCorrsConfig, ImageFeatures, Mask, PreparedTarget};
use tog_kernels::BitMask;
use tog_weights::{KeyMap, LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::stages::{
    AffordanceRecognizer, ReferenceKey, ReferenceView, SegmentCrop, StageOutput, TargetKey,
};
use crate::types::{Diagnostic, DiagnosticCode};

/// Manifest id of DINO ViT-S/8 (timm's safetensors copy).
pub const DINO_WEIGHTS_ID: &str = "dino-vits8";
/// Manifest id of the same weights as DINO's torch-hub `.pth`, used when
/// [`DINO_WEIGHTS_ID`] is not found.
pub const DINO_HUB_WEIGHTS_ID: &str = "dino-vits8-hub";
/// Stage name.
pub const AFFCORRS_NAME: &str = "affcorrs";

/// Where the target's foreground comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TargetForeground {
    /// AffCorrs' CLS-attention saliency (the reference, os_tog).
    #[default]
    Saliency,
    /// The segment's mask.
    Segment,
}

/// The DINO checkpoint files the manifest ids resolve to, in preference
/// order ([`DINO_WEIGHTS_ID`], then [`DINO_HUB_WEIGHTS_ID`]), taking the first
/// whose files are found and hold DINO's tensor names. The error names both
/// ids and how to get either.
fn resolve_dino(resolver: &Resolver) -> Result<Vec<PathBuf>> {
    let mut why = Vec::new();
    for id in [DINO_WEIGHTS_ID, DINO_HUB_WEIGHTS_ID] {
        let entry = tog_weights::entry(id).map_err(|e| EngineError::stage(AFFCORRS_NAME, e))?;
        match resolver.resolve(entry) {
            Ok(files) => {
                let files = files.weights();
                let is_dino = files.iter().all(|f| {
                    tog_weights::tensor_shapes(f).is_ok_and(|t| {
                        t.iter().any(|(n, _)| n == "cls_token")
                            && t.iter().any(|(n, _)| n == "blocks.0.attn.qkv.weight")
                    })
                });
                if is_dino {
                    return Ok(files);
                }
                why.push(format!(
                    "`{id}`: {} is not a DINO ViT checkpoint (no `cls_token` / `blocks.0.attn.qkv.weight`)",
                    files
                        .iter()
                        .map(|f| f.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
            }
            Err(e) => why.push(e.to_string()),
        }
    }
    Err(EngineError::stage(
        AFFCORRS_NAME,
        format!(
        "no DINO ViT-S/8 weights: run `tog weights pull {DINO_WEIGHTS_ID}` (or `tog weights pull \
         {DINO_HUB_WEIGHTS_ID}`), or pass --dino-checkpoint FILE ({})",
        why.join("; ")
    ),
    ))
}

/// Reference views whose features [`AffCorrsAffordance`] keeps by default.
pub const DEFAULT_REFERENCE_CACHE: usize = 4;
/// Target segments whose features [`AffCorrsAffordance`] keeps by default.
pub const DEFAULT_TARGET_CACHE: usize = 4;

/// A map of at most `cap` entries, least recently used evicted (a linear
/// scan: the caps are a handful).
#[derive(Debug)]
struct Lru<K, V> {
    cap: usize,
    items: VecDeque<(K, V)>,
}

impl<K: PartialEq, V: Clone> Lru<K, V> {
    fn new(cap: usize) -> Self {
        Self {
            cap,
            items: VecDeque::new(),
        }
    }

    fn get(&mut self, k: &K) -> Option<V> {
        let i = self.items.iter().position(|(key, _)| key == k)?;
        let item = self.items.remove(i)?;
        let v = item.1.clone();
        self.items.push_back(item);
        Some(v)
    }

    fn put(&mut self, k: K, v: V) {
        self.items.retain(|(key, _)| *key != k);
        self.items.push_back((k, v));
        while self.items.len() > self.cap {
            self.items.pop_front();
        }
    }
}

type FeatureCache<K, V = ImageFeatures> = Mutex<Lru<K, Arc<V>>>;

/// A target's features and its task-independent matching state.
#[derive(Debug)]
struct Target {
    features: ImageFeatures,
    prepared: PreparedTarget,
}

/// The value in `cache` under `key`, else computed by `compute` and kept.
fn cached<K: PartialEq, V>(
    cache: &FeatureCache<K, V>,
    key: K,
    compute: impl FnOnce() -> Result<V>,
) -> Result<Arc<V>> {
    let poisoned = || EngineError::stage(AFFCORRS_NAME, "feature cache lock poisoned");
    if let Some(f) = cache.lock().map_err(|_| poisoned())?.get(&key) {
        return Ok(f);
    }
    let f = Arc::new(compute()?);
    cache.lock().map_err(|_| poisoned())?.put(key, f.clone());
    Ok(f)
}

/// AffCorrs one-shot part transfer.
#[derive(Debug)]
pub struct AffCorrsAffordance {
    affcorrs: AffCorrs,
    /// Foreground source of the target.
    pub foreground: TargetForeground,
    /// Intersect the result with the target segment's crop mask.
    pub clip_to_target: bool,
    references: FeatureCache<ReferenceKey>,
    targets: FeatureCache<TargetKey, Target>,
}

fn bitmask_to_mask(m: &BitMask) -> Result<Mask> {
    let (w, h) = m.dims();
    let data = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| m.get(x, y))
        .collect();
    Mask::new(w, h, data).map_err(|e| EngineError::stage(AFFCORRS_NAME, e))
}

impl AffCorrsAffordance {
    /// Wraps a ready AffCorrs.
    pub fn new(affcorrs: AffCorrs) -> Self {
        Self {
            affcorrs,
            foreground: TargetForeground::default(),
            clip_to_target: false,
            references: Mutex::new(Lru::new(DEFAULT_REFERENCE_CACHE)),
            targets: Mutex::new(Lru::new(DEFAULT_TARGET_CACHE)),
        }
    }

    /// The same, keeping at most `references` reference views' and
    /// `targets` target segments' features (0 keeps none; see the module docs
    /// for their size).
    pub fn with_cache_sizes(mut self, references: usize, targets: usize) -> Self {
        self.references = Mutex::new(Lru::new(references));
        self.targets = Mutex::new(Lru::new(targets));
        self
    }

    /// Loads a DINO of shape `cfg` (ViT-S/8 for the manifest's weights:
    /// [`DinoConfig::vit_small_patch8`]) from `checkpoint` (safetensors or a
    /// torch-hub `.pth`, timm / torch-hub names; `keys` renames), or from the
    /// manifest's [`DINO_WEIGHTS_ID`] through `resolver`, and runs AffCorrs
    /// with `settings` (the reference's: [`AffCorrsConfig::default`]).
    pub fn load(
        resolver: &Resolver,
        checkpoint: Option<&std::path::Path>,
        keys: &KeyMap,
        cfg: &DinoConfig,
        settings: AffCorrsConfig,
    ) -> Result<(Self, LoadReport)> {
        let files: Vec<PathBuf> = match checkpoint {
            Some(p) => vec![p.to_path_buf()],
            None => resolve_dino(resolver)?,
        };
        let (dino, report) =
            tog_weights::load_checkpoint(&files, keys, DType::F32, &Device::Cpu, |vb| {
                Dino::new(cfg, vb)
            })
            .map_err(|e| EngineError::stage(AFFCORRS_NAME, e))?;
        let affcorrs =
            AffCorrs::new(dino, settings).map_err(|e| EngineError::stage(AFFCORRS_NAME, e))?;
        Ok((Self::new(affcorrs), report))
    }

    /// Whether `resolver` finds DINO weights ([`DINO_WEIGHTS_ID`], else
    /// [`DINO_HUB_WEIGHTS_ID`]) and they are a DINO checkpoint (the tensor
    /// names include `cls_token` and the first block's `attn.qkv`): a
    /// `--weights-dir` holding another model's `model.safetensors` does not count.
    pub fn weights_found(resolver: &Resolver) -> bool {
        resolve_dino(resolver).is_ok()
    }

    /// The wrapped algorithm.
    pub fn affcorrs(&self) -> &AffCorrs {
        &self.affcorrs
    }

    /// The reference view's features, kept under its key (computed afresh
    /// for a view without one).
    fn reference_features(&self, view: &ReferenceView<'_>) -> Result<Arc<ImageFeatures>> {
        let compute = || {
            self.affcorrs
                .features(&view.image, false)
                .map_err(|e| EngineError::stage(AFFCORRS_NAME, e))
        };
        match &view.key {
            Some(key) => cached(&self.references, key.clone(), compute),
            None => Ok(Arc::new(compute()?)),
        }
    }

    /// The target's features and prepared matching state (its foreground and
    /// clusters): everything about it that no task changes.
    fn target(&self, target: &SegmentCrop) -> Result<Target> {
        let saliency = self.foreground == TargetForeground::Saliency;
        let features = self
            .affcorrs
            .features(&target.image, saliency)
            .map_err(|e| EngineError::stage(AFFCORRS_NAME, e))?;
        let seg = bitmask_to_mask(&target.mask)?;
        let prepared = self
            .affcorrs
            .prepare_target(&features, (!saliency).then_some(&seg))
            .map_err(|e| EngineError::stage(AFFCORRS_NAME, e))?;
        Ok(Target { features, prepared })
    }

    /// Reference views whose features are cached.
    pub fn cached_references(&self) -> usize {
        self.references.lock().map_or(0, |c| c.items.len())
    }

    /// Target segments whose features are cached.
    pub fn cached_targets(&self) -> usize {
        self.targets.lock().map_or(0, |c| c.items.len())
    }

    /// Runs the transfer and returns the part mask in the crop frame with
    /// AffCorrs' diagnostics.
    pub fn transfer(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
    ) -> Result<StageOutput<BitMask>> {
        let tgt = self.target(target)?;
        self.transfer_on(reference, target, &tgt)
    }

    /// [`Self::transfer`] on the kept segment `key` of a prepared scene, its
    /// features kept for the next question on it (see the module docs).
    pub fn transfer_target(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
        key: TargetKey,
    ) -> Result<StageOutput<BitMask>> {
        let tgt = cached(&self.targets, key, || self.target(target))?;
        self.transfer_on(reference, target, &tgt)
    }

    fn transfer_on(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
        tgt: &Target,
    ) -> Result<StageOutput<BitMask>> {
        let source = self.reference_features(reference)?;
        let part = bitmask_to_mask(&reference.task_mask)?;
        let t = self
            .affcorrs
            .transfer_prepared(
                &source,
                std::slice::from_ref(&part),
                &tgt.features,
                &tgt.prepared,
            )
            .map_err(|e| EngineError::stage(AFFCORRS_NAME, e))?;
        let (w, h) = target.mask.dims();
        let m = t
            .parts
            .first()
            .ok_or_else(|| EngineError::stage(AFFCORRS_NAME, "no part mask returned"))?
            .resize_nearest(w, h);
        let mut out = BitMask::from_fn(w, h, |x, y| m.data[y * w + x]);
        if self.clip_to_target {
            out = out.and(&target.mask)?;
        }
        let notes = t
            .diagnostics
            .iter()
            .map(|d| Diagnostic::new(DiagnosticCode::Note, format!("{AFFCORRS_NAME}: {d}")))
            .collect();
        Ok(StageOutput::new(out, notes))
    }
}

impl AffordanceRecognizer for AffCorrsAffordance {
    fn name(&self) -> &str {
        AFFCORRS_NAME
    }

    fn recognize(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
    ) -> Result<StageOutput<BitMask>> {
        self.transfer(reference, target)
    }

    fn recognize_target(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
        key: TargetKey,
    ) -> Result<StageOutput<BitMask>> {
        self.transfer_target(reference, target, key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dino_fixture(file: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/dino")
            .join(file)
    }

    fn resolver(dir: &std::path::Path) -> Resolver {
        Resolver {
            weights_dir: Some(dir.to_path_buf()),
            hub_cache: None,
        }
    }

    #[test]
    fn torch_hub_pth_is_found_when_the_timm_copy_is_not() {
        let dir = tempfile::tempdir().unwrap();
        assert!(!AffCorrsAffordance::weights_found(&resolver(dir.path())));
        let err = resolve_dino(&resolver(dir.path()))
            .unwrap_err()
            .report()
            .to_string();
        assert!(err.contains("tog weights pull dino-vits8"), "{err}");
        assert!(err.contains("dino_deitsmall8_pretrain.pth"), "{err}");

        let pth = dir.path().join("dino_deitsmall8_pretrain.pth");
        std::fs::copy(dino_fixture("model.pth"), &pth).unwrap();
        assert_eq!(resolve_dino(&resolver(dir.path())).unwrap(), vec![pth]);
        assert!(AffCorrsAffordance::weights_found(&resolver(dir.path())));
    }

    #[test]
    fn the_timm_copy_wins_and_a_foreign_model_safetensors_does_not_count() {
        let dir = tempfile::tempdir().unwrap();
        let st = dir.path().join("model.safetensors");
        // Another model's file under the same name: not DINO, so the hub .pth is used.
        std::fs::copy(
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../tests/fixtures/affcorrs/matching.safetensors"),
            &st,
        )
        .unwrap();
        let pth = dir.path().join("dino_deitsmall8_pretrain.pth");
        std::fs::copy(dino_fixture("model.pth"), &pth).unwrap();
        assert_eq!(resolve_dino(&resolver(dir.path())).unwrap(), vec![pth]);
        std::fs::copy(dino_fixture("model.safetensors"), &st).unwrap();
        assert_eq!(resolve_dino(&resolver(dir.path())).unwrap(), vec![st]);
    }
}
