//! Data types passed between the pipeline stages and recorded in a [`Trace`].
//!
//! Everything here is serde-serialisable so that a whole run can be written
//! as JSON (`tog predict` prints it, `tog viz` draws it). Masks are stored as
//! COCO *uncompressed* RLE (`{"size": [h, w], "counts": [...]}`, column-major,
//! first run counts zeros), which pycocotools reads directly.

use serde::{Deserialize, Serialize};
use tog_kernels::{BitMask, PixelBox};

/// One segmentation hypothesis in scene coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// The binary mask, scene-sized.
    #[serde(with = "mask_rle")]
    pub mask: BitMask,
    /// The segmenter's confidence (e.g. SAM's predicted IoU); 1 when it has none.
    pub score: f64,
    /// Name of the stage that produced it (e.g. `sam-amg`, `fixed`).
    pub source: String,
    /// Bounding box of the mask; `None` for an empty mask.
    pub bbox: Option<PixelBox>,
}

impl Segment {
    /// A segment whose box is computed from its mask.
    pub fn new(mask: BitMask, score: f64, source: impl Into<String>) -> Self {
        let bbox = mask.bbox();
        Segment {
            mask,
            score,
            source: source.into(),
            bbox,
        }
    }
}

/// A planar parallel-jaw grasp in the image frame (x right, y down).
///
/// `theta_rad` ∈ [−π/2, π/2) is the angle of the jaw axis measured from the
/// +x axis towards +y; `w` is the jaw opening along that axis and `h` the
/// finger width across it, both in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// Centre column (pixels, continuous).
    pub cx: f64,
    /// Centre row (pixels, continuous).
    pub cy: f64,
    /// Jaw opening along the jaw axis (pixels).
    pub w: f64,
    /// Finger width across the jaw axis (pixels).
    pub h: f64,
    /// Jaw-axis angle in radians, in [−π/2, π/2).
    pub theta_rad: f64,
    /// Confidence / quality, higher is better.
    pub score: f64,
}

impl Grasp {
    /// The four corners of the gripper rectangle, in order around it.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.theta_rad.sin_cos();
        let (hw, hh) = (self.w / 2.0, self.h / 2.0);
        // Jaw axis u = (c, s); finger axis v = (-s, c).
        let pt = |a: f64, b: f64| [self.cx + a * c - b * s, self.cy + a * s + b * c];
        [pt(-hw, -hh), pt(hw, -hh), pt(hw, hh), pt(-hw, hh)]
    }

    /// The pixel holding the centre (floor of the continuous centre), or
    /// `None` when the centre is outside a `width`×`height` image or not finite.
    pub fn centre_pixel(&self, width: usize, height: usize) -> Option<(usize, usize)> {
        let (x, y) = (self.cx.floor(), self.cy.floor());
        if !(x.is_finite() && y.is_finite()) || x < 0.0 || y < 0.0 {
            return None;
        }
        let (xu, yu) = (x as usize, y as usize);
        (xu < width && yu < height).then_some((xu, yu))
    }
}

/// Wraps an angle into [−π/2, π/2) (a parallel-jaw grasp is symmetric under π).
pub fn wrap_half_pi(theta_rad: f64) -> f64 {
    use std::f64::consts::PI;
    let t = (theta_rad + PI / 2.0).rem_euclid(PI) - PI / 2.0;
    if t >= PI / 2.0 {
        t - PI
    } else {
        t
    }
}

/// What a non-fatal finding is about; stable snake_case codes for scripts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum DiagnosticCode {
    /// The segmenter returned nothing, or SSF removed every segment.
    NoSegments,
    /// A recognizer returned a non-finite score for some segment.
    BadScore,
    /// The recognizer cannot look for this object (a closed-set classifier that does not know its class).
    RecognizerNotApplicable,
    /// The task does not apply to the object (category scope, or a required affordance it lacks).
    TaskNotApplicable,
    /// The affordance stage cannot find the task's affordance at all (a Mask R-CNN
    /// trained without that class): the question is outside what the framework answers.
    AffordanceNotApplicable,
    /// The best recognition score is below `min_recognition_score`: the object
    /// is taken to be absent from the scene, and no grasp is given.
    TargetNotFound,
    /// The task's rule has no affordance, so affordance recognition was skipped (Q̂ = segment).
    RuleWithoutAffordance,
    /// The knowledge-base entry lacks the rule's affordance; a documented fallback was used.
    MissingAffordance,
    /// The reference task region Q is empty.
    EmptyReferenceRegion,
    /// The predicted task region Q̂ is empty.
    EmptyTaskRegion,
    /// The grasp proposer returned no candidate.
    NoCandidates,
    /// No candidate has its centre inside Q̂.
    NoCandidateInRegion,
    /// The grasp was chosen by a fallback rule (see the message).
    Fallback,
    /// Anything else worth reporting.
    Note,
}

/// A non-fatal finding recorded in a result instead of being printed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnostic {
    /// Machine-readable kind.
    pub code: DiagnosticCode,
    /// Human-readable explanation naming the object / task / stage.
    pub message: String,
}

impl Diagnostic {
    /// A diagnostic with the given code and message.
    pub fn new(code: DiagnosticCode, message: impl Into<String>) -> Self {
        Diagnostic {
            code,
            message: message.into(),
        }
    }
}

/// Why size-subset filtering removed a segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum DropReason {
    /// Area not strictly inside (min_area, max_area).
    Size {
        /// The segment's area in pixels.
        area: u64,
    },
    /// More than τ of the segment lies inside a later segment.
    Subset {
        /// Index (into the segmenter's output) of the later segment.
        of: usize,
        /// |S_i ∧ S_j| / |S_i|.
        ratio: f64,
    },
}

/// SSF's decision on one segmenter output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SsfDecision {
    /// Index into the segmenter's output.
    pub index: usize,
    /// Why it was dropped; `None` when it was kept.
    pub dropped: Option<DropReason>,
}

/// Object recognition's output for one query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecognitionTrace {
    /// Score per kept segment (higher = more likely the target).
    pub scores: Vec<f64>,
    /// Index (into the kept segments) of the argmax.
    pub chosen: usize,
}

/// Affordance alignment's output: cost of every rotation tried.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentTrace {
    /// Rotations tried, degrees counter-clockwise (as displayed).
    pub rotations_deg: Vec<f64>,
    /// Sum of squared differences for each rotation.
    pub costs: Vec<f64>,
    /// The rotation applied to the reference.
    pub chosen_deg: f64,
}

/// Where the selected grasp came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Best candidate with its centre in the task region Q̂ (the paper's rule).
    TaskRegion,
    /// Fallback: best candidate with its centre on the chosen object's mask.
    ObjectMask,
    /// Fallback: best candidate anywhere.
    AnyCandidate,
}

/// Every stage's output for one (scene, object, task) query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// Scene width in pixels.
    pub width: usize,
    /// Scene height in pixels.
    pub height: usize,
    /// Target object's knowledge-base key.
    pub object: String,
    /// Target task.
    pub task: String,
    /// Segmenter output, before SSF.
    pub segments_raw: Vec<Segment>,
    /// SSF's decision per raw segment.
    pub ssf: Vec<SsfDecision>,
    /// Indices (into `segments_raw`) of the segments SSF kept, in order.
    pub kept: Vec<usize>,
    /// Recognition scores and argmax (absent when there was no segment).
    pub recognition: Option<RecognitionTrace>,
    /// The chosen segment's mask (scene coordinates).
    #[serde(with = "opt_mask_rle")]
    pub object_mask: Option<BitMask>,
    /// Which rule branch built the reference task region Q (as
    /// `tasks::RegionBranch` serialises it, e.g. `{"branch": "intersect", "affordance": "grasp"}`).
    pub reference_region: Option<serde_json::Value>,
    /// Alignment costs (absent when affordance recognition was skipped).
    pub alignment: Option<AlignmentTrace>,
    /// Predicted task region Q̂ (scene coordinates).
    #[serde(with = "opt_mask_rle")]
    pub task_region: Option<BitMask>,
    /// Every grasp candidate the proposer returned.
    pub candidates: Vec<Grasp>,
    /// Indices (into `candidates`) with centre inside Q̂.
    pub in_region: Vec<usize>,
    /// The selected grasp.
    pub grasp: Option<Grasp>,
    /// How the grasp was selected.
    pub selection: Option<Selection>,
    /// Names of the stages that produced this trace.
    pub stages: StageNames,
    /// Non-fatal findings, in the order they arose.
    pub diagnostics: Vec<Diagnostic>,
    /// Wall-clock time of each stage (absent in traces written before timings existed).
    #[serde(default)]
    pub timings: StageTimes,
}

/// Wall-clock seconds of each stage of one query.
///
/// The scene fields (`segment_s`, `ssf_crops_s`, `recognizer_prepare_s`) are
/// the scene's one-time cost: every query on the same scene reports the same
/// values. `grasps_s` is near zero when the candidates were already cached in
/// the scene (a scene-wide proposer, or a segment proposed for before).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Segmenter (zero when segments were given).
    pub segment_s: f64,
    /// Size-subset filtering and the masked crops of the kept segments.
    pub ssf_crops_s: f64,
    /// The recognizer's per-scene features (e.g. CLIP image embeddings).
    pub recognizer_prepare_s: f64,
    /// Scoring the kept segments against the knowledge-base entry.
    pub recognize_s: f64,
    /// Reference crop, alignment and the affordance stage.
    pub affordance_s: f64,
    /// Grasp candidates (the proposer, or the scene's cache).
    pub grasps_s: f64,
    /// The whole query, recognition to selected grasp.
    pub query_s: f64,
}

/// The names of a pipeline's four stages.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageNames {
    /// Segmenter.
    pub segmenter: String,
    /// Object recognizer.
    pub recognizer: String,
    /// Affordance recognizer.
    pub affordance: String,
    /// Grasp proposer.
    pub proposer: String,
}

impl Trace {
    /// An empty trace for a `width`×`height` scene.
    pub fn new(width: usize, height: usize, object: &str, task: &str) -> Self {
        Trace {
            width,
            height,
            object: object.to_string(),
            task: task.to_string(),
            segments_raw: Vec::new(),
            ssf: Vec::new(),
            kept: Vec::new(),
            recognition: None,
            object_mask: None,
            reference_region: None,
            alignment: None,
            task_region: None,
            candidates: Vec::new(),
            in_region: Vec::new(),
            grasp: None,
            selection: None,
            stages: StageNames::default(),
            diagnostics: Vec::new(),
            timings: StageTimes::default(),
        }
    }
}

/// Serde for a [`BitMask`] as COCO uncompressed RLE.
pub mod mask_rle {
    use serde::{de::Error as _, Deserialize, Deserializer, Serialize, Serializer};
    use tog_kernels::BitMask;

    /// The on-disk form: `size` is `[height, width]`.
    #[derive(Serialize, Deserialize)]
    pub struct Rle {
        /// `[height, width]`.
        pub size: [usize; 2],
        /// Alternating run lengths, column-major, starting with zeros.
        pub counts: Vec<u64>,
    }

    /// Run-length encodes a mask column-major (pycocotools' order, via `tog_kernels::rle`).
    pub fn encode(mask: &BitMask) -> Result<Rle, String> {
        let r = tog_kernels::rle::Rle::encode(mask).map_err(|e| e.to_string())?;
        Ok(Rle {
            size: [r.height(), r.width()],
            counts: r.counts().iter().map(|&c| c as u64).collect(),
        })
    }

    /// Decodes column-major RLE; fails when the runs do not cover the size exactly.
    pub fn decode(rle: &Rle) -> Result<BitMask, String> {
        let [h, w] = rle.size;
        let counts = rle
            .counts
            .iter()
            .map(|&c| u32::try_from(c).map_err(|_| format!("run {c} too long")))
            .collect::<Result<Vec<u32>, String>>()?;
        let r = tog_kernels::rle::Rle::new(h, w, counts).map_err(|e| e.to_string())?;
        r.decode().map_err(|e| e.to_string())
    }

    /// Serialises a mask.
    pub fn serialize<S: Serializer>(mask: &BitMask, s: S) -> Result<S::Ok, S::Error> {
        encode(mask)
            .map_err(serde::ser::Error::custom)?
            .serialize(s)
    }

    /// Deserialises a mask.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<BitMask, D::Error> {
        let rle = Rle::deserialize(d)?;
        decode(&rle).map_err(D::Error::custom)
    }
}

/// Serde for an optional [`BitMask`] (`null` when absent).
pub mod opt_mask_rle {
    use serde::{de::Error as _, Deserialize, Deserializer, Serialize, Serializer};
    use tog_kernels::BitMask;

    /// Serialises an optional mask.
    pub fn serialize<S: Serializer>(mask: &Option<BitMask>, s: S) -> Result<S::Ok, S::Error> {
        let rle = mask.as_ref().map(super::mask_rle::encode).transpose();
        rle.map_err(serde::ser::Error::custom)?.serialize(s)
    }

    /// Deserialises an optional mask.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<BitMask>, D::Error> {
        let rle = Option::<super::mask_rle::Rle>::deserialize(d)?;
        rle.map(|r| super::mask_rle::decode(&r).map_err(D::Error::custom))
            .transpose()
    }
}
