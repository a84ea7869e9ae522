//! [`Predictor`] over the engine's composed pipeline
//! ([`tog_engine::pipeline::Pipeline`]) and a knowledge base.
//!
//! Each scene is prepared once (segments, SSF, crops, recognition
//! features) and reused for all of its trials; each trial is one
//! [`tog_engine::pipeline::Pipeline::query`]. The trace maps onto a record:
//! `object_mask` → `chosen_segment`, `task_region` → `task_region`,
//! `grasp` → `grasp`, and the segments SSF kept (with their scores) →
//! `segments` (the paper's "SAM + SSF" segmentation row), and the segmenter's
//! output before SSF → `segments_before_ssf` (its "SAM" row).

use std::path::PathBuf;

use tog_engine::kb::KnowledgeBase;
use tog_engine::pipeline::{Pipeline, Scene};
use tog_engine::types::{DiagnosticCode, Segment};
use tog_kernels::rle::Rle;

use crate::pipeline::{DatasetScene, Predictor};
use crate::predictions::{PredSegment, TrialPrediction};
use crate::trials::Trial;
use crate::{EvalError, Result};

/// Where the engine's segments come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentSource {
    /// The engine pipeline's own segmenter.
    Segmenter,
    /// The ground-truth object masks of the scene (score 1): isolates the
    /// stages after segmentation.
    GroundTruth,
}

/// The engine's pipeline as an evaluator [`Predictor`].
pub struct EnginePipeline {
    name: String,
    core: Pipeline,
    kb: KnowledgeBase,
    segments: SegmentSource,
    cache: Option<(i64, Scene)>,
}

impl std::fmt::Debug for EnginePipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnginePipeline")
            .field("name", &self.name)
            .field("core", &self.core)
            .field("segments", &self.segments)
            .finish()
    }
}

impl EnginePipeline {
    /// Wraps `core` answering from `kb`; `name` is recorded in every record.
    pub fn new(
        name: impl Into<String>,
        core: Pipeline,
        kb: KnowledgeBase,
        segments: SegmentSource,
    ) -> Self {
        EnginePipeline {
            name: name.into(),
            core,
            kb,
            segments,
            cache: None,
        }
    }

    fn fail(&self, trial: &Trial, message: impl Into<String>) -> EvalError {
        EvalError::Pipeline {
            pipeline: self.name.clone(),
            trial: trial.describe(),
            message: message.into(),
        }
    }

    fn scene(&mut self, scene: &DatasetScene<'_>, trial: &Trial) -> Result<&Scene> {
        let id = scene.image.id;
        if !matches!(&self.cache, Some((c, _)) if *c == id) {
            self.cache = None;
            let path: PathBuf = scene.rgb_path();
            let rgb = tog_engine::imageio::open_image(&path)
                .map_err(|e| {
                    self.fail(
                        trial,
                        format!("cannot read scene image {}: {e}", path.display()),
                    )
                })?
                .to_rgb8();
            if (rgb.width() as usize, rgb.height() as usize)
                != (scene.image.width, scene.image.height)
            {
                return Err(self.fail(
                    trial,
                    format!(
                        "{} is {}x{}, the annotation says {}x{}",
                        path.display(),
                        rgb.width(),
                        rgb.height(),
                        scene.image.width,
                        scene.image.height
                    ),
                ));
            }
            let prepared = match self.segments {
                SegmentSource::Segmenter => self.core.prepare(rgb)?,
                SegmentSource::GroundTruth => {
                    let mut segs = Vec::new();
                    for a in scene.dataset.annotations_of(id).filter(|a| !a.iscrowd) {
                        segs.push(Segment::new(a.mask.decode()?, 1.0, "ground-truth"));
                    }
                    self.core.prepare_with_segments(rgb, segs)?
                }
            };
            self.cache = Some((id, prepared));
        }
        match &self.cache {
            Some((_, s)) => Ok(s),
            None => Err(self.fail(trial, "scene cache is empty")),
        }
    }
}

impl Predictor for EnginePipeline {
    fn name(&self) -> &str {
        &self.name
    }

    fn predict(&mut self, scene: &DatasetScene<'_>, trial: &Trial) -> Result<TrialPrediction> {
        self.scene(scene, trial)?;
        let Some((_, prepared)) = &self.cache else {
            return Err(self.fail(trial, "scene cache is empty"));
        };
        let trace = self
            .core
            .query(prepared, &self.kb, &trial.object, &trial.task)?;
        let rle = |m: &Option<tog_kernels::BitMask>| -> Result<Option<Rle>> {
            m.as_ref()
                .map(Rle::encode)
                .transpose()
                .map_err(EvalError::from)
        };
        let encode = |segs: &[Segment]| -> Result<Vec<PredSegment>> {
            segs.iter()
                .map(|s| {
                    Ok(PredSegment {
                        mask: Rle::encode(&s.mask)?,
                        score: s.score,
                        category_id: None,
                    })
                })
                .collect()
        };
        let segments = encode(prepared.segments())?;
        let segments_before_ssf = encode(prepared.raw_segments())?;
        Ok(TrialPrediction {
            chosen_segment: rle(&trace.object_mask)?,
            task_region: rle(&trace.task_region)?,
            grasp: trace.grasp,
            segments: Some(segments),
            segments_before_ssf: Some(segments_before_ssf),
            // Standard-TOG on a category its classifier does not know, or a
            // task whose affordance its Mask R-CNN lacks: reported, not
            // scored as a failure.
            not_applicable: trace.diagnostics.iter().any(|d| {
                matches!(
                    d.code,
                    DiagnosticCode::RecognizerNotApplicable
                        | DiagnosticCode::AffordanceNotApplicable
                )
            }),
            meta: trace_meta(&trace),
            timings: serde_json::to_value(trace.timings).ok(),
        })
    }
}

/// The record fields of a trace that say how the trial was answered: the
/// stages that ran and the diagnostics (codes and messages).
fn trace_meta(trace: &tog_engine::types::Trace) -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    if let Ok(v) = serde_json::to_value(&trace.stages) {
        m.insert("stages".into(), v);
    }
    if let Ok(v) = serde_json::to_value(&trace.diagnostics) {
        m.insert("diagnostics".into(), v);
    }
    m
}
