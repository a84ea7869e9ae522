//! `tog predict`: one scene + a knowledge base + one or more (object, task)
//! questions → grasp JSON.
//!
//! The flags choose a framework (see [`super::framework_args`]): segments
//! from `--segments` (PNG masks or COCO RLEs) or SAM's automatic mask
//! generator (`--segmenter sam`); recognition by CLIP zero-shot
//! (`--recognizer clip`, Binary-TOG), N-net embeddings (`nnet`, OS-TOG), a
//! ResNet-50 classifier (`classifier`, Standard-TOG) or mean colour
//! (`mean-colour`, no network); the affordance stage AffCorrs or the
//! `aligned-transfer` baseline; grasps from the training-free `antipodal`
//! proposer. tog-engine builds it; the output names every stage that ran.
//!
//! Several questions on one scene (`--query OBJECT:TASK`, repeatable) share
//! the scene work (segmentation, SSF, recognition features), which runs
//! once; the output is then one JSON record per query, one per line (JSON
//! Lines), in the order given. `--object/--task` alone prints one record,
//! pretty-printed, as before.
//!
//! Weights are resolved through tog-weights from `--weights-dir` /
//! `TOG_WEIGHTS_DIR` or the Hugging Face hub cache, never downloaded; a
//! missing file is an error naming it and the `tog weights pull` command.
//!
//! Exit codes: 0 with a JSON result on stdout — `grasp` is `null` (with
//! `diagnostics` saying why) when the scene has no segment, the task does not
//! apply, or no candidate was found; `pose` is `null` with `pose_error` when
//! the depth has no valid sample at the grasp. 1 on an error (nothing on
//! stdout): unreadable inputs, an object absent from the knowledge base, an
//! unknown task, missing weights.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde_json::json;

use super::answer::{self, DepthInput, Extras};
use super::common::{print_json, read_depth, read_intrinsics, read_matrix};
use super::framework_args::FrameworkArgs;
use crate::GlobalArgs;

pub mod segments;

/// Arguments of `tog predict`.
#[derive(Debug, clap::Args)]
pub struct PredictArgs {
    /// Scene RGB image.
    #[arg(long)]
    pub image: PathBuf,
    /// The framework: knowledge base, stages and their weights.
    #[command(flatten)]
    pub framework: FrameworkArgs,
    /// Knowledge-base key of the object to grasp (with --task).
    #[arg(long, requires = "task")]
    pub object: Option<String>,
    /// Task name (e.g. handover, hitting), with --object.
    #[arg(long, requires = "object")]
    pub task: Option<String>,
    /// A question `OBJECT:TASK` on the same scene (repeatable; the scene work runs once).
    /// With --query the output is one JSON record per line.
    #[arg(long = "query", value_name = "OBJECT:TASK")]
    pub queries: Vec<String>,
    /// Aligned 16-bit depth PNG (0 = no measurement); with --intrinsics adds the robot pose.
    #[arg(long, value_name = "PNG", requires = "intrinsics")]
    pub depth: Option<PathBuf>,
    /// Colour intrinsics JSON `{fx, fy, ppx, ppy}` (pixels).
    #[arg(long, value_name = "JSON", requires = "depth")]
    pub intrinsics: Option<PathBuf>,
    /// Metres per depth unit.
    #[arg(long, default_value_t = 0.001)]
    pub depth_scale: f64,
    /// Base ← camera 4×4 row-major JSON (a bare array or `{"matrix": ...}`).
    #[arg(long, value_name = "JSON", requires = "depth")]
    pub base_from_camera: Option<PathBuf>,
    /// Side of the window the robust (median) depth is taken over.
    #[arg(long, default_value_t = 5)]
    pub depth_window: usize,
    /// Write the per-stage overlay PNGs into this directory (with several queries:
    /// into its subdirectories q0, q1, …).
    #[arg(long, value_name = "DIR")]
    pub viz: Option<PathBuf>,
    /// Write the full trace (every stage's output, masks as COCO RLE) to this file
    /// (with several queries: FILE's name with .q0, .q1, … before the extension).
    #[arg(long, value_name = "FILE")]
    pub trace_out: Option<PathBuf>,
}

/// Parses `OBJECT:TASK` (the last `:` splits, so keys may hold colons).
pub fn parse_query(q: &str) -> anyhow::Result<(String, String)> {
    match q.rsplit_once(':') {
        Some((o, t)) if !o.is_empty() && !t.is_empty() => Ok((o.to_string(), t.to_string())),
        _ => bail!("--query {q:?}: expected OBJECT:TASK, e.g. --query hammer_01:handover"),
    }
}

/// One question of the command line and the flag(s) that asked it, so that an
/// error names what the user typed (`--query "mug_05:pour"`, not `--task`).
struct CliQuestion {
    object: String,
    task: String,
    flag: String,
}

/// The questions of the command line, in order: --object/--task first.
fn questions(args: &PredictArgs) -> anyhow::Result<Vec<CliQuestion>> {
    let mut qs = Vec::new();
    if let (Some(o), Some(t)) = (&args.object, &args.task) {
        qs.push(CliQuestion {
            object: o.clone(),
            task: t.clone(),
            flag: format!("--object {o:?} --task {t:?}"),
        });
    }
    for q in &args.queries {
        let (object, task) = parse_query(q)?;
        qs.push(CliQuestion {
            object,
            task,
            flag: format!("--query {q:?}"),
        });
    }
    if qs.is_empty() {
        bail!("no question: give --object OBJECT --task TASK or --query OBJECT:TASK (repeatable)");
    }
    Ok(qs)
}

/// `path` with `.q<i>` before its extension.
fn numbered(path: &Path, i: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(e) => format!("{stem}.q{i}.{}", e.to_string_lossy()),
        None => format!("{stem}.q{i}"),
    };
    path.with_file_name(name)
}

/// Reads --depth/--intrinsics/--base-from-camera, when given.
fn depth_input(args: &PredictArgs, dims: (u32, u32)) -> anyhow::Result<Option<DepthInput>> {
    let (Some(depth_path), Some(k_path)) = (&args.depth, &args.intrinsics) else {
        return Ok(None);
    };
    Ok(Some(DepthInput {
        intrinsics: read_intrinsics(k_path)?,
        depth: read_depth(depth_path, args.depth_scale, Some(dims))?,
        base_from_camera: args
            .base_from_camera
            .as_deref()
            .map(read_matrix)
            .transpose()?,
        window: args.depth_window,
    }))
}

/// Runs `tog predict`.
pub fn run(args: PredictArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let questions = questions(&args)?;
    let image = tog_engine::imageio::open_image(&args.image)
        .with_context(|| format!("reading the scene image {}", args.image.display()))?
        .to_rgb8();
    let kb = args.framework.load_kb()?;
    // Fail on the questions before loading any model.
    for q in &questions {
        kb.entry(&q.object).with_context(|| q.flag.clone())?;
        kb.tasks().rule(&q.task).with_context(|| q.flag.clone())?;
    }
    let config = args.framework.config()?;
    let framework = args.framework.build(&config, kb, global)?;
    let depth = depth_input(&args, image.dimensions())?;
    let scene = args
        .framework
        .prepare(&framework, image.clone(), None)
        .with_context(|| format!("processing the scene {}", args.image.display()))?;
    let several = !args.queries.is_empty();
    let mut records = Vec::new();
    for (i, CliQuestion { object, task, .. }) in questions.iter().enumerate() {
        let trace = framework
            .query(&scene, object, task)
            .with_context(|| format!("grasping {object:?} for {task:?}"))?;
        let viz_dir = args.viz.as_ref().map(|d| {
            if several {
                d.join(format!("q{i}"))
            } else {
                d.clone()
            }
        });
        let viz: Vec<String> = match &viz_dir {
            None => Vec::new(),
            Some(dir) => tog_engine::viz::write_overlays(dir, &image, &trace)
                .with_context(|| format!("writing the overlays into {}", dir.display()))?
                .iter()
                .map(|p| p.display().to_string())
                .collect(),
        };
        let trace_file =
            args.trace_out
                .as_ref()
                .map(|p| if several { numbered(p, i) } else { p.clone() });
        if let Some(p) = &trace_file {
            let text = serde_json::to_string(&trace)?;
            super::common::write_atomic(p, text.as_bytes())
                .with_context(|| format!("writing the trace to {}", p.display()))?;
        }
        let extras = Extras {
            image: json!(args.image),
            trace_file: json!(trace_file),
            viz,
        };
        records.push(answer::record(&framework, &trace, depth.as_ref(), extras)?);
    }
    if several {
        for r in &records {
            super::out::print_line(&serde_json::to_string(r)?)?;
        }
    } else {
        for r in &records {
            print_json(r)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
