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
use tog_engine::service::{
    self, DepthSource, ImageSource, PathPolicy, Question, SceneInput, SegmentsSource, Session,
    DEFAULT_DEPTH_SCALE, DEFAULT_DEPTH_WINDOW,
};

use super::common::print_json;
use super::framework_args::FrameworkArgs;
use crate::GlobalArgs;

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
    #[arg(long, default_value_t = DEFAULT_DEPTH_SCALE)]
    pub depth_scale: f64,
    /// Base ← camera 4×4 row-major JSON (a bare array or `{"matrix": ...}`).
    #[arg(long, value_name = "JSON", requires = "depth")]
    pub base_from_camera: Option<PathBuf>,
    /// Side of the window the robust (median) depth is taken over.
    #[arg(long, default_value_t = DEFAULT_DEPTH_WINDOW)]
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
    question: Question,
    flag: String,
}

/// The questions of the command line, in order: --object/--task first.
fn questions(args: &PredictArgs) -> anyhow::Result<Vec<CliQuestion>> {
    let mut qs = Vec::new();
    if let (Some(o), Some(t)) = (&args.object, &args.task) {
        qs.push(CliQuestion {
            question: Question::new(o, t),
            flag: format!("--object {o:?} --task {t:?}"),
        });
    }
    for q in &args.queries {
        let (object, task) = parse_query(q)?;
        qs.push(CliQuestion {
            question: Question::new(object, task),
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

/// The scene the flags describe: --image, --segments, --depth with
/// --intrinsics (and --base-from-camera).
fn scene_input(args: &PredictArgs, files: &PathPolicy) -> anyhow::Result<SceneInput> {
    let mut input = SceneInput::new(ImageSource::Path(args.image.clone()));
    input.segments = args
        .framework
        .stages
        .segments
        .clone()
        .map(SegmentsSource::Path);
    if let (Some(depth), Some(k)) = (&args.depth, &args.intrinsics) {
        let mut d = DepthSource::from_files(files, depth, k, args.base_from_camera.as_deref())?;
        d.scale = args.depth_scale;
        d.window = args.depth_window;
        input.depth = Some(d);
    }
    Ok(input)
}

/// Runs `tog predict`.
pub fn run(args: PredictArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let questions = questions(&args)?;
    let files = PathPolicy::default();
    // Every input is read and checked before any model is loaded.
    let loaded = scene_input(&args, &files)?.load(&files)?;
    let kb = args.framework.load_kb()?;
    for q in &questions {
        service::check_question(&kb, &q.question).with_context(|| q.flag.clone())?;
    }
    let config = args.framework.config()?;
    let session = Session::new(args.framework.build(&config, kb, global)?).with_files(files);
    let image = loaded.image.clone();
    let scene = session.prepare_loaded(loaded)?;
    if scene.given_segments() == Some(0) {
        if let Some(p) = &args.framework.stages.segments {
            eprintln!(
                "warning: {} holds no segment; the result will have no grasp",
                p.display()
            );
        }
    }
    let several = !args.queries.is_empty();
    let mut records = Vec::new();
    for (i, q) in questions.iter().enumerate() {
        let mut answer = session.ask(&scene, &q.question)?;
        let viz_dir = args.viz.as_ref().map(|d| {
            if several {
                d.join(format!("q{i}"))
            } else {
                d.clone()
            }
        });
        if let Some(dir) = &viz_dir {
            answer.viz = tog_engine::viz::write_overlays(dir, &image, &answer.trace)
                .with_context(|| format!("writing the overlays into {}", dir.display()))?
                .iter()
                .map(|p| p.display().to_string())
                .collect();
        }
        let trace_file =
            args.trace_out
                .as_ref()
                .map(|p| if several { numbered(p, i) } else { p.clone() });
        if let Some(p) = &trace_file {
            let text = serde_json::to_string(&answer.trace)?;
            super::common::write_atomic(p, text.as_bytes())
                .with_context(|| format!("writing the trace to {}", p.display()))?;
            answer.trace_file = Some(p.display().to_string());
        }
        records.push(answer.to_json().context("serialising the answer")?);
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
