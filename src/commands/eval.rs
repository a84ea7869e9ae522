//! `tog eval`: run a pipeline over a TD-TOG split (resumably) and score it.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use tog_engine::framework::WeightsInfo;
use tog_engine::framework::{
    AffCorrsSpec, AffordanceSpec, Framework, FrameworkBuilder, FrameworkConfig, ProposerSpec,
    RecognizerSpec, SegmenterSpec,
};
use tog_engine::kb::KnowledgeBase;
use tog_engine::pipeline::fixed::FixedSegmenter;
use tog_engine::pipeline::PipelineConfig;
use tog_engine::tasks::TaskTable;
use tog_eval::annotations::Dataset;
use tog_eval::engine_pipeline::{EnginePipeline, SegmentSource};
use tog_eval::fingerprint::{describe_diffs, has_records, Digester, Fingerprint, FINGERPRINT_FILE};
use tog_eval::pipeline::{OraclePipeline, Predictor};
use tog_eval::run_dir::RunLock;
use tog_eval::shard::Shard;
use tog_eval::trials::enumerate_trials;

use super::common::{write_atomic, KbArgs};
use super::framework_args::StageArgs;
use super::recognizer::hint_key_map;
use super::score::ScoringArgs;
use crate::GlobalArgs;

/// Pipelines `tog eval` can run.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PipelineArg {
    /// Answers from the ground truth (no weights): tests the evaluator end to end.
    Oracle,
    /// The engine's pipeline on ground-truth object masks as segments:
    /// recognition against the knowledge base by `--recognizer` (mean colour,
    /// no network, by default; or clip / nnet / classifier), the aligned
    /// reference task region, the antipodal grasp proposer. Needs a knowledge
    /// base and the scene images. Recorded as `gt-segments-baseline` with mean
    /// colour and the aligned-transfer baseline, else
    /// `gt-segments-<recognizer>[-<affordance>]`.
    GtSegmentsBaseline,
}

/// `tog eval` arguments.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct EvalArgs {
    /// `tog eval merge`: join shard runs.
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    /// Split directory (images relative to it, and its annotation JSON).
    #[arg(long, required = true)]
    pub split: Option<PathBuf>,
    /// Annotation file (default: `annotations.json` in the split, or its only `*.json`).
    #[arg(long)]
    pub annotations: Option<PathBuf>,
    /// Pipeline to run (or give --framework / --framework-config).
    #[arg(long, value_enum, required_unless_present_any = ["framework", "framework_config"], conflicts_with_all = ["framework", "framework_config"])]
    pub pipeline: Option<PipelineArg>,
    /// Output directory: predictions.jsonl (appended, resumable), timings.jsonl,
    /// report.json, report.md, fingerprint.json (what the predictions depend
    /// on; a resume with other settings is refused), framework.json (framework
    /// runs). One `tog eval` at a time writes it (it holds `.tog-eval.lock`).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Discard the records, timings, report and fingerprint already in --out
    /// and run afresh (instead of resuming; needed to reuse a directory with
    /// other settings).
    #[arg(long)]
    pub restart: bool,
    /// Knowledge base, for engine pipelines.
    #[command(flatten)]
    pub kb: KbArgs,
    /// The framework (`--framework PRESET` or `--framework-config FILE`, every
    /// stage flag of `tog predict`); with `--pipeline gt-segments-baseline` only
    /// the recognizer, affordance and grasp flags apply (default `auto`
    /// affordances: AffCorrs when its weights resolve; antipodal grasps unless
    /// --s2anet-checkpoint is given).
    #[command(flatten)]
    pub stages: StageArgs,
    /// Stop after this many new trials (the run can be resumed later).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Run only shard K of N (1-based): the scenes at positions K−1, K−1+N, …
    /// of the annotation file, with all their trials. Writes predictions and
    /// timings, no report; join the shards with `tog eval merge`.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// Scoring options.
    #[command(flatten)]
    pub scoring: ScoringArgs,
}

/// `--shard K/N`, checked by clap (a bad one is a usage error, exit 2).
fn parse_shard(text: &str) -> Result<Shard, String> {
    Shard::parse(text).map_err(|e| match e {
        tog_eval::EvalError::Input(m) => m,
        e => e.to_string(),
    })
}

/// The annotation file of a split directory.
fn find_annotations(split: &Path) -> anyhow::Result<PathBuf> {
    let default = split.join("annotations.json");
    if default.is_file() {
        return Ok(default);
    }
    let mut found = Vec::new();
    for e in std::fs::read_dir(split)
        .with_context(|| format!("reading split directory {}", split.display()))?
    {
        let p = e
            .with_context(|| format!("reading split directory {}", split.display()))?
            .path();
        if p.extension().is_some_and(|x| x == "json") {
            found.push(p);
        }
    }
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => anyhow::bail!(
            "no annotation JSON in {}; pass --annotations",
            split.display()
        ),
        n => anyhow::bail!(
            "{n} JSON files in {}; pass --annotations to pick one",
            split.display()
        ),
    }
}

/// `tog eval` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum EvalCommand {
    /// Join the outputs of `tog eval --shard K/N` runs into one run directory
    /// (predictions, timings and report identical to an unsharded run's).
    Merge(super::eval_merge::MergeArgs),
}

/// The annotation file: `--annotations`, else the split's.
pub fn annotations_path(annotations: Option<&Path>, split: &Path) -> anyhow::Result<PathBuf> {
    match annotations {
        Some(p) => Ok(p.to_path_buf()),
        None => find_annotations(split),
    }
}

/// The files of a run directory that `--restart` (or a fresh start) removes.
const RUN_FILES: [&str; 6] = [
    "predictions.jsonl",
    "timings.jsonl",
    "report.json",
    "report.md",
    "framework.json",
    FINGERPRINT_FILE,
];

/// SHA-256 of a file's content, read in 1 MiB blocks.
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    let f = std::fs::File::open(path)?;
    Ok(super::weights::sha256_stream(f)?.1)
}

/// The fingerprint fields every run has (also those `tog eval merge`
/// checks its own flags against): the tool's version, the annotation file
/// (name and SHA-256) and the task table the trials come from.
pub fn common_fields(
    fp: &mut Fingerprint,
    digester: &mut Digester<'_>,
    annotations: &Path,
    tasks: &TaskTable,
) -> anyhow::Result<()> {
    fp.set("tog_version", env!("CARGO_PKG_VERSION"));
    fp.set(
        "annotations.name",
        annotations
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
    );
    fp.set("annotations.sha256", digester.sha256(annotations)?);
    fp.paths
        .insert("annotations".into(), annotations.display().to_string());
    fp.set_flattened(
        "tasks",
        &serde_json::to_value(tasks).context("serialising the task table")?,
    );
    Ok(())
}

/// The shard field of a fingerprint: `K/N`, or `all`.
pub fn shard_field(shard: Option<Shard>) -> String {
    shard.map_or_else(|| "all".to_string(), |s| format!("{}/{}", s.index, s.count))
}

/// Refuses to add records to `out` when its recorded fingerprint `old`
/// differs from `new` (with `partial`, only in the fields `new` already
/// has), or when there is none (records of a tog that recorded no settings).
fn refuse_mixing(
    out: &Path,
    old: Option<&Fingerprint>,
    new: &Fingerprint,
    partial: bool,
) -> anyhow::Result<()> {
    let shown = out.display();
    let fix = format!(
        "give this run another --out, or add --restart to discard the records in {shown} and start over"
    );
    let Some(old) = old else {
        anyhow::bail!(
            "{shown} holds records of an earlier run but no {FINGERPRINT_FILE} (a run made by a tog that did not \
             record its settings), so tog cannot tell whether they were made with these settings; {fix}"
        );
    };
    let diffs = if partial {
        old.diff_known(new)
    } else {
        old.diff(new, &|_| false)
    };
    if diffs.is_empty() {
        return Ok(());
    }
    let records = std::fs::read_to_string(out.join("predictions.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0);
    anyhow::bail!(
        "{shown} holds {records} records made with other settings, and a resumed run must not mix them with this \
         run's; {} field(s) of its {FINGERPRINT_FILE} differ (recorded → now):\n{}\n{fix}",
        diffs.len(),
        describe_diffs(&diffs)
    )
}

/// A built pipeline and what the run records about it.
struct Built {
    pipeline: Box<dyn Predictor>,
    /// `framework.json` (framework runs).
    about: Option<serde_json::Value>,
    /// The stage names, when the pipeline is the engine's.
    stages: Option<serde_json::Value>,
    /// The networks loaded.
    weights: Vec<WeightsInfo>,
}

/// Runs `tog eval`.
pub fn run(mut args: EvalArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    if let Some(EvalCommand::Merge(m)) = args.command.take() {
        return super::eval_merge::run(m);
    }
    let (Some(split), Some(out)) = (args.split.clone(), args.out.clone()) else {
        anyhow::bail!("tog eval needs --split DIR and --out DIR");
    };
    let opts = args.scoring.options()?;
    let shard = args.shard;
    let ann_path = annotations_path(args.annotations.as_deref(), &split)?;
    let ds = Dataset::load(&ann_path)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // One process at a time: held until this function returns.
    let _lock = RunLock::acquire(&out)?;
    let old = if args.restart {
        None
    } else {
        Fingerprint::read(&out)?
    };
    let resuming = !args.restart && has_records(&out);
    let cache = old
        .as_ref()
        .map(|f| f.file_digests.clone())
        .unwrap_or_default();
    let mut digester = Digester::new(cache, &sha256_file);

    // What is known before any network is loaded, checked first.
    let mut fp = Fingerprint::new();
    common_fields(&mut fp, &mut digester, &ann_path, &opts.tasks)?;
    fp.set("shard", shard_field(shard));
    let config = match args.pipeline {
        None => {
            if let Some(s) = &args.stages.segments {
                anyhow::bail!(
                    "--segments {} names one image's masks; tog eval segments every scene with the framework's segmenter (for ground-truth segments use --pipeline gt-segments-baseline)",
                    s.display()
                );
            }
            fp.set("run", "framework");
            Some(args.stages.config()?)
        }
        Some(PipelineArg::Oracle) => {
            fp.set("run", "oracle");
            None
        }
        Some(PipelineArg::GtSegmentsBaseline) => {
            fp.set("run", "gt-segments-baseline");
            Some(gt_config(&args)?)
        }
    };
    if let Some(c) = &config {
        let v = serde_json::to_value(c).context("serialising the framework configuration")?;
        fp.set_flattened("config", &digester.describe_files("config", &v)?);
        let source = kb_source(&args)?;
        let (kind, file) = match &source {
            tog_engine::kb::KbSource::Dir(_) => ("dir", source.primary_file()),
            tog_engine::kb::KbSource::OsTog(f) => ("os-tog", f.clone()),
            tog_engine::kb::KbSource::TdTog { json, .. } => ("td-tog", json.clone()),
        };
        fp.set("kb.source", kind);
        fp.set("kb.manifest", digester.file_value("kb", &file)?);
    }
    if resuming {
        refuse_mixing(&out, old.as_ref(), &fp, true)?;
    }

    let built = match (args.pipeline, config) {
        (None, Some(c)) => {
            let sha = fp
                .get_str("annotations.sha256")
                .unwrap_or_default()
                .to_string();
            framework_pipeline(&args, c, &ann_path, &sha, &opts.tasks, global)?
        }
        (Some(PipelineArg::GtSegmentsBaseline), Some(c)) => {
            gt_pipeline(&args, c, &opts.tasks, global)?
        }
        _ => Built {
            pipeline: Box::new(OraclePipeline::new(opts.tasks.clone())),
            about: None,
            stages: None,
            weights: Vec::new(),
        },
    };
    let mut pipeline = built.pipeline;
    fp.set("pipeline", pipeline.name());
    if let Some(st) = &built.stages {
        fp.set_flattened("stages", st);
    }
    for w in &built.weights {
        let files = w
            .files
            .iter()
            .map(|f| digester.file_value(&format!("weights.{}", w.id), f))
            .collect::<tog_eval::Result<Vec<_>>>()?;
        // A checkpoint given by path is its own id: keyed by file name, so
        // that runs from other directories agree.
        let id = match Path::new(&w.id).file_name() {
            Some(n) if w.id.contains('/') => n.to_string_lossy().into_owned(),
            _ => w.id.clone(),
        };
        fp.set(format!("weights.{id}"), files);
    }
    if resuming {
        refuse_mixing(&out, old.as_ref(), &fp, false)?;
    } else {
        // A fresh start (or --restart): nothing of an earlier run stays.
        for f in RUN_FILES {
            let path = out.join(f);
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("removing {}", path.display())),
            }
        }
    }
    digester.finish(&mut fp);
    write_atomic(&out.join(FINGERPRINT_FILE), &fp.to_bytes())?;
    if let Some(about) = &built.about {
        write_atomic(&out.join("framework.json"), &json_bytes(about)?)?;
    }

    let pred_path = out.join("predictions.jsonl");
    let mut trials = enumerate_trials(&ds, &opts.tasks, &opts.split);
    if let Some(sh) = shard {
        trials = sh.select(&ds, &trials);
    }
    let timings_path = out.join("timings.jsonl");
    let bar = indicatif::ProgressBar::new(trials.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} trials ({eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let summary = tog_eval::pipeline::run_timed(
        &ds,
        &split,
        &trials,
        pipeline.as_mut(),
        &pred_path,
        Some(&timings_path),
        args.limit,
        &mut |done, _| bar.set_position(done as u64),
    );
    bar.finish_and_clear();
    let summary = summary.with_context(|| {
        format!(
            "the run in {} stopped; the records before this trial are kept, and the same command resumes after it is fixed",
            out.display()
        )
    })?;
    if summary.repaired_truncated_line {
        eprintln!(
            "note: cut a truncated last line from {} (an interrupted run)",
            pred_path.display()
        );
    }
    eprintln!(
        "{} trials: {} already done, {} run now, {} left",
        summary.total,
        summary.already_done,
        summary.ran,
        summary.total - summary.already_done - summary.ran
    );
    if let Some(sh) = shard {
        eprintln!(
            "shard {}/{}: no report for a part; join the parts with `tog eval merge --split {} --out DIR RUN_DIR…`",
            sh.index,
            sh.count,
            split.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    write_report(&ds, &pred_path, &opts, &out)
}

/// Pretty JSON with a trailing newline.
pub fn json_bytes<T: serde::Serialize + ?Sized>(v: &T) -> anyhow::Result<Vec<u8>> {
    Ok((serde_json::to_string_pretty(v).context("serialising JSON")? + "\n").into_bytes())
}

/// Scores `pred_path` and writes report.md and report.json into `out`
/// (atomically), printing the markdown.
pub fn write_report(
    ds: &Dataset,
    pred_path: &Path,
    opts: &tog_eval::score::ScoreOptions,
    out: &Path,
) -> anyhow::Result<ExitCode> {
    let preds = tog_eval::predictions::read(pred_path, ds, false)?;
    let report = tog_eval::score::score(ds, &preds, opts)?;
    let md = report.to_markdown();
    write_atomic(&out.join("report.md"), md.as_bytes())?;
    write_atomic(&out.join("report.json"), &json_bytes(&report)?)?;
    super::out::print(&md)?;
    Ok(ExitCode::SUCCESS)
}

/// The knowledge-base source of an engine pipeline.
fn kb_source(args: &EvalArgs) -> anyhow::Result<tog_engine::kb::KbSource> {
    args.kb.source(
        "this pipeline needs a knowledge base: give exactly one of --kb DIR, --kb-os-tog FILE, --kb-td-tog JSON",
    )
}

/// The knowledge base of an engine pipeline, with the run's task table.
fn open_kb(args: &EvalArgs, tasks: &TaskTable) -> anyhow::Result<KnowledgeBase> {
    let mut kb = KnowledgeBase::open(&kb_source(args)?).context("opening the knowledge base")?;
    kb.set_tasks(tasks.clone());
    Ok(kb)
}

/// The configuration of `--pipeline gt-segments-baseline`: the given
/// segments (the annotation's object masks), and the recognizer, affordance
/// and grasp flags.
fn gt_config(args: &EvalArgs) -> anyhow::Result<FrameworkConfig> {
    Ok(FrameworkConfig {
        preset: None,
        segmenter: SegmenterSpec::Given,
        recognizer: args.stages.recognizer.spec(RecognizerSpec::MeanColour)?,
        affordance: args
            .stages
            .affordance
            .spec(AffordanceSpec::Auto(AffCorrsSpec::default())),
        proposer: args.stages.grasps.spec(ProposerSpec::Antipodal),
        pipeline: PipelineConfig::default(),
    })
}

/// `--pipeline gt-segments-baseline`: the engine's stages after segmentation
/// on the annotation's object masks.
fn gt_pipeline(
    args: &EvalArgs,
    config: FrameworkConfig,
    tasks: &TaskTable,
    global: &GlobalArgs,
) -> anyhow::Result<Built> {
    let kb = open_kb(args, tasks)?;
    let resolver = tog_weights::Resolver::new(global.weights_dir.clone());
    let recognizer = config.recognizer.clone();
    // The trials' segments are the annotation's object masks.
    let framework = FrameworkBuilder::new(config, kb)
        .segmenter(Box::new(FixedSegmenter::default()))
        .build(&resolver)
        .map_err(|e| hint_key_map(e.into(), &recognizer))?;
    for n in framework.stage_notes() {
        if n.starts_with("affordance: no") {
            eprintln!("note: {n}");
        }
    }
    let stages = framework.stages();
    let name = match (stages.recognizer.as_str(), stages.affordance.as_str()) {
        ("mean-colour", "aligned-transfer") => "gt-segments-baseline".to_string(),
        (r, "aligned-transfer") => format!("gt-segments-{r}"),
        (r, a) => format!("gt-segments-{r}-{a}"),
    };
    // Runs with another grasp stage than the antipodal proposer are recorded under their own name.
    let name = match stages.proposer.as_str() {
        "antipodal" => name,
        g => format!("{name}-{g}"),
    };
    into_built(framework, name, SegmentSource::GroundTruth, None)
}

/// `framework` as the evaluator's pipeline `name`, with what the run records
/// of it (stage names, weights, `framework.json`'s `about`). Tasks whose
/// affordance the affordance stage lacks (Standard-TOG's Mask R-CNN classes)
/// are named first: their trials are recorded `not_applicable` and the run
/// goes on.
fn into_built(
    framework: Framework,
    name: String,
    segments: SegmentSource,
    about: Option<serde_json::Value>,
) -> anyhow::Result<Built> {
    for (task, why) in framework.unanswerable_tasks() {
        eprintln!("note: trials of task {task:?} will be recorded not_applicable: {why}");
    }
    let stages = serde_json::to_value(framework.stages()).context("serialising the stage names")?;
    let weights = framework.weights().to_vec();
    let (core, kb) = framework.into_parts();
    Ok(Built {
        pipeline: Box::new(EnginePipeline::new(name, core, kb, segments)),
        about,
        stages: Some(stages),
        weights,
    })
}

/// A framework (`--framework` / `--framework-config` and the stage flags)
/// as an evaluator pipeline: each scene is segmented and prepared once, each
/// trial is one query; records name the stages, timings go to `timings.jsonl`.
/// The stages, the weights loaded and the dataset (the annotation file's
/// name and SHA-256, which `tog report` compares across runs) are returned
/// as `framework.json`'s content.
fn framework_pipeline(
    args: &EvalArgs,
    config: FrameworkConfig,
    annotations: &Path,
    annotations_sha256: &str,
    tasks: &TaskTable,
    global: &GlobalArgs,
) -> anyhow::Result<Built> {
    let kb = open_kb(args, tasks)?;
    let framework = super::framework_args::build(&config, kb, global)?;
    for n in framework.stage_notes() {
        eprintln!("note: {n}");
    }
    let about = serde_json::json!({
        "framework": framework.name(),
        "stages": framework.stages(),
        "stage_notes": framework.stage_notes(),
        "weights": framework.weights(),
        // The file name only: shards run from other directories write the same file.
        "dataset": {
            "annotations": annotations.file_name().map(|n| n.to_string_lossy().into_owned()),
            "annotations_sha256": annotations_sha256,
        },
    });
    let name = framework.name();
    into_built(
        framework,
        name.into(),
        SegmentSource::Segmenter,
        Some(about),
    )
}
