//! The predictions file: JSON Lines, one record per trial.
//!
//! ```text
//! {"image_id": 4,                       // scene (COCO image id)            required
//!  "annotation_id": 17,                 // target annotation                optional*
//!  "object": "hammer_04",               // target category name (KB key)    required
//!  "task": "hitting",                   //                                  required
//!  "chosen_segment": RLE | null,        // the segment recognized as the target
//!  "task_region": RLE | null,           // predicted task region Q̂ (scene-sized)
//!  "grasp": {"cx","cy","w","h","theta_rad","score"} | [cx,cy,w,h,θ] | null,
//!  "segments": [{"segmentation": RLE, "score": 0.93, "category_id": 3?}, …],
//!  "segments_before_ssf": [… as segments …],   // optional: the segmenter's raw output
//!  "not_applicable": true,            // optional: the pipeline cannot answer by design
//!  "pipeline": "oracle", "diagnostics": [...]}   // free-form, ignored
//! ```
//!
//! RLE is COCO's `{"size": [h, w], "counts": "<compressed>" | [runs]}` and
//! must have the image's size. `theta_rad` is radians. `segments` are the
//! scene's segmentation hypotheses for AP: they belong to the *image*, so
//! only the first record of an image that has the field is used (writers
//! may omit it on the other trials of the scene). `segments_before_ssf`, the
//! same for the segmenter's output before size-subset filtering, gives the
//! paper's "SAM" row beside "SAM + SSF" (`segments`). *`annotation_id` may be
//! omitted when `object` names exactly one object of the image.
//!
//! Reading tolerates one thing only: a last line without a newline that is
//! not valid JSON (an interrupted writer); it is reported and ignored.

use std::io::Write;
use std::path::Path;

use serde_json::{json, Map, Value};
use tog_engine::types::Grasp;
use tog_kernels::rle::Rle;

use crate::annotations::Dataset;
use crate::json::{self, Origin, PredRecord};
use crate::{EvalError, Result};

/// One predicted segment of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct PredSegment {
    /// Mask.
    pub mask: Rle,
    /// Confidence.
    pub score: f64,
    /// Category id, for per-category AP; `None` for class-agnostic segmenters.
    pub category_id: Option<i64>,
}

/// What a pipeline predicts for one trial.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrialPrediction {
    /// The segment chosen as the target object.
    pub chosen_segment: Option<Rle>,
    /// The predicted task region.
    pub task_region: Option<Rle>,
    /// The task-oriented grasp.
    pub grasp: Option<Grasp>,
    /// The scene's segments (for AP), when the writer includes them.
    pub segments: Option<Vec<PredSegment>>,
    /// The segmenter's raw output before SSF (for the "without SSF" AP), when
    /// the writer includes it.
    pub segments_before_ssf: Option<Vec<PredSegment>>,
    /// The pipeline cannot answer this trial by design (Standard-TOG's
    /// classifier does not know the target's category): the record says
    /// `"not_applicable": true` and scoring reports the trial apart instead
    /// of counting it as a failure.
    pub not_applicable: bool,
    /// Further fields written into the record after the standard ones (which
    /// they never replace): the stages that ran, diagnostics. Deterministic
    /// content only, so two runs write the same file; not read back.
    pub meta: Map<String, Value>,
    /// Wall times of the trial's stages: the runner writes them to a side
    /// file (they differ run to run), never into the predictions file.
    pub timings: Option<Value>,
}

/// One parsed record.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionRecord {
    /// 1-based line in the file.
    pub line: usize,
    /// Scene.
    pub image_id: i64,
    /// Target annotation (resolved from `object` when absent).
    pub annotation_id: i64,
    /// Target category name.
    pub object: String,
    /// Task.
    pub task: String,
    /// The prediction.
    pub prediction: TrialPrediction,
}

/// A whole predictions file.
#[derive(Debug, Clone, Default)]
pub struct PredictionsFile {
    /// Records in file order.
    pub records: Vec<PredictionRecord>,
    /// 1-based line number of an ignored truncated last line, if any.
    pub truncated_line: Option<usize>,
    /// The file it was read from (for error messages).
    pub path: std::path::PathBuf,
}

/// Reads a predictions file against its annotations. A missing file is an empty one
/// only when `missing_ok`.
pub fn read(path: &Path, ds: &Dataset, missing_ok: bool) -> Result<PredictionsFile> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if missing_ok && e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(PredictionsFile {
                path: path.to_path_buf(),
                ..PredictionsFile::default()
            })
        }
        Err(e) => return Err(EvalError::io(path, e)),
    };
    parse(&text, path, ds)
}

/// Parses predictions JSONL text; `path` names the source in errors.
pub fn parse(text: &[u8], path: &Path, ds: &Dataset) -> Result<PredictionsFile> {
    let mut out = PredictionsFile {
        path: path.to_path_buf(),
        ..PredictionsFile::default()
    };
    let ends_with_newline = text.last() == Some(&b'\n');
    let lines: Vec<&[u8]> = text.split(|&b| b == b'\n').collect();
    let n = lines.len();
    for (i, raw) in lines.iter().enumerate() {
        let line = i + 1;
        let is_last = i + 1 == n || (i + 2 == n && ends_with_newline);
        if raw.iter().all(|b| b.is_ascii_whitespace()) {
            continue;
        }
        let value: Value = match serde_json::from_slice(raw) {
            Ok(v) => v,
            Err(_) if is_last && !ends_with_newline => {
                out.truncated_line = Some(line);
                break;
            }
            Err(e) => {
                return Err(EvalError::Prediction {
                    path: path.to_path_buf(),
                    line,
                    record: String::new(),
                    field: "(record)".into(),
                    message: format!("not valid JSON: {e}"),
                })
            }
        };
        out.records.push(parse_record(&value, path, line, ds)?);
    }
    Ok(out)
}

fn parse_record(v: &Value, path: &Path, line: usize, ds: &Dataset) -> Result<PredictionRecord> {
    let o = PredRecord {
        path,
        line,
        record: String::new(),
    };
    let m = json::object(&o, "(record)", v)?;
    let image_id = json::req_int(&o, m, "image_id")?;
    let image = ds.image(image_id).ok_or_else(|| {
        o.err(
            "image_id",
            format!("no image with id {image_id} in {}", ds.path.display()),
        )
    })?;
    let object = json::req_string(&o, m, "object")?.to_string();
    let task = json::req_string(&o, m, "task")?.to_string();
    let o = PredRecord {
        path,
        line,
        record: format!(" (image {image_id}, object {object}, task {task})"),
    };
    let annotation_id = match m.get("annotation_id") {
        Some(Value::Null) | None => {
            let hits: Vec<i64> = ds
                .annotations_of(image_id)
                .filter(|a| !a.iscrowd && ds.category_of(a).is_some_and(|c| c.name == object))
                .map(|a| a.id)
                .collect();
            match hits.as_slice() {
                [one] => *one,
                [] => {
                    return Err(o.err(
                        "object",
                        format!("image {image_id} has no object {object:?}"),
                    ))
                }
                _ => {
                    return Err(o.err(
                        "annotation_id",
                        format!(
                            "image {image_id} has {} objects {object:?}; give annotation_id",
                            hits.len()
                        ),
                    ))
                }
            }
        }
        Some(x) => {
            let id = json::int(&o, "annotation_id", x)?;
            let ann = ds
                .annotations_of(image_id)
                .find(|a| a.id == id)
                .ok_or_else(|| {
                    o.err(
                        "annotation_id",
                        format!("image {image_id} has no annotation {id}"),
                    )
                })?;
            let name = ds.category_of(ann).map(|c| c.name.as_str()).unwrap_or("");
            if name != object {
                return Err(o.err(
                    "object",
                    format!("annotation {id} is a {name:?}, not {object:?}"),
                ));
            }
            id
        }
    };
    let (h, w) = (image.height, image.width);
    let opt_rle = |field: &str| -> Result<Option<Rle>> {
        match m.get(field) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => {
                if !v.is_object() {
                    return Err(o.err(
                        field,
                        format!("expected an RLE object or null, found {}", json::kind(v)),
                    ));
                }
                crate::segm::parse(&o, field, v, h, w).map(Some)
            }
        }
    };
    let chosen_segment = opt_rle("chosen_segment")?;
    let task_region = opt_rle("task_region")?;
    let grasp = match m.get("grasp") {
        None | Some(Value::Null) => None,
        Some(g) => Some(parse_grasp(&o, g)?),
    };
    let not_applicable = match m.get("not_applicable") {
        None | Some(Value::Null) => false,
        Some(Value::Bool(b)) => *b,
        Some(other) => {
            return Err(o.err(
                "not_applicable",
                format!("expected true or false, found {}", json::kind(other)),
            ))
        }
    };
    let segments = parse_segments(&o, m, "segments", h, w)?;
    let segments_before_ssf = parse_segments(&o, m, "segments_before_ssf", h, w)?;
    Ok(PredictionRecord {
        line,
        image_id,
        annotation_id,
        object,
        task,
        prediction: TrialPrediction {
            chosen_segment,
            task_region,
            grasp,
            segments,
            segments_before_ssf,
            not_applicable,
            ..TrialPrediction::default()
        },
    })
}

/// A record's list of scene segments under `field` (`None` when absent or null).
fn parse_segments(
    o: &PredRecord<'_>,
    m: &Map<String, Value>,
    field: &str,
    h: usize,
    w: usize,
) -> Result<Option<Vec<PredSegment>>> {
    let v = match m.get(field) {
        None | Some(Value::Null) => return Ok(None),
        Some(v) => v,
    };
    let mut segs = Vec::new();
    for (i, s) in json::array(o, field, v)?.iter().enumerate() {
        let f = format!("{field}[{i}]");
        let sm = json::object(o, &f, s)?;
        let sv = sm
            .get("segmentation")
            .ok_or_else(|| o.err(&format!("{f}.segmentation"), "missing".into()))?;
        let mask = crate::segm::parse(o, &format!("{f}.segmentation"), sv, h, w)?;
        let score = json::num(
            o,
            &format!("{f}.score"),
            sm.get("score")
                .ok_or_else(|| o.err(&format!("{f}.score"), "missing".into()))?,
        )?;
        let category_id = match sm.get("category_id") {
            None | Some(Value::Null) => None,
            Some(c) => Some(json::int(o, &format!("{f}.category_id"), c)?),
        };
        segs.push(PredSegment {
            mask,
            score,
            category_id,
        });
    }
    Ok(Some(segs))
}

fn parse_grasp(o: &dyn Origin, g: &Value) -> Result<Grasp> {
    let x = match g {
        Value::Array(a) => {
            if a.len() != 5 && a.len() != 6 {
                return Err(o.err(
                    "grasp",
                    format!(
                        "expected [cx, cy, w, h, theta_rad(, score)], found {} values",
                        a.len()
                    ),
                ));
            }
            let mut x = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
            for (k, v) in a.iter().enumerate() {
                x[k] = json::num(o, &format!("grasp[{k}]"), v)?;
            }
            x
        }
        Value::Object(m) => {
            let mut x = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
            for (k, name) in ["cx", "cy", "w", "h", "theta_rad", "score"]
                .iter()
                .enumerate()
            {
                match m.get(*name) {
                    Some(v) => x[k] = json::num(o, &format!("grasp.{name}"), v)?,
                    None if *name == "score" => {}
                    None => return Err(o.err(&format!("grasp.{name}"), "missing".into())),
                }
            }
            x
        }
        other => {
            return Err(o.err(
                "grasp",
                format!(
                    "expected an object, an array or null, found {}",
                    json::kind(other)
                ),
            ))
        }
    };
    if x[2] < 0.0 || x[3] < 0.0 {
        return Err(o.err("grasp", format!("grasp size {}x{} is negative", x[2], x[3])));
    }
    Ok(Grasp {
        cx: x[0],
        cy: x[1],
        w: x[2],
        h: x[3],
        theta_rad: x[4],
        score: x[5],
    })
}

/// The JSON of one record (one line, no newline).
pub fn to_json_line(
    image_id: i64,
    annotation_id: i64,
    object: &str,
    task: &str,
    pipeline: &str,
    p: &TrialPrediction,
) -> String {
    let rle = |r: &Option<Rle>| {
        r.as_ref().map_or(
            Value::Null,
            |r| json!({"size": [r.height(), r.width()], "counts": r.to_compressed()}),
        )
    };
    let mut m = Map::new();
    m.insert("image_id".into(), json!(image_id));
    m.insert("annotation_id".into(), json!(annotation_id));
    m.insert("object".into(), json!(object));
    m.insert("task".into(), json!(task));
    m.insert("pipeline".into(), json!(pipeline));
    m.insert("chosen_segment".into(), rle(&p.chosen_segment));
    m.insert("task_region".into(), rle(&p.task_region));
    m.insert(
        "grasp".into(),
        p.grasp.map_or(Value::Null, |g| json!({"cx": g.cx, "cy": g.cy, "w": g.w, "h": g.h, "theta_rad": g.theta_rad, "score": g.score})),
    );
    if let Some(segs) = &p.segments {
        m.insert("segments".into(), segments_json(segs));
    }
    if let Some(segs) = &p.segments_before_ssf {
        m.insert("segments_before_ssf".into(), segments_json(segs));
    }
    if p.not_applicable {
        m.insert("not_applicable".into(), Value::Bool(true));
    }
    for (k, v) in &p.meta {
        if !m.contains_key(k) {
            m.insert(k.clone(), v.clone());
        }
    }
    Value::Object(m).to_string()
}

fn segments_json(segs: &[PredSegment]) -> Value {
    let list: Vec<Value> = segs
        .iter()
        .map(|s| {
            let mut e = Map::new();
            e.insert("segmentation".into(), json!({"size": [s.mask.height(), s.mask.width()], "counts": s.mask.to_compressed()}));
            e.insert("score".into(), json!(s.score));
            if let Some(c) = s.category_id {
                e.insert("category_id".into(), json!(c));
            }
            Value::Object(e)
        })
        .collect();
    Value::Array(list)
}

/// Appends one record line (with its newline) and flushes, so an interruption
/// loses at most the line being written.
pub fn append_line(file: &mut std::fs::File, path: &Path, line: &str) -> Result<()> {
    let mut buf = Vec::with_capacity(line.len() + 1);
    buf.extend_from_slice(line.as_bytes());
    buf.push(b'\n');
    file.write_all(&buf)
        .and_then(|_| file.flush())
        .map_err(|e| EvalError::io(path, e))
}
