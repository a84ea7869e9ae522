//! `tog eval`: run a pipeline over a TD-TOG split (resumably) and score it.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use tog_engine::framework::{
    AffCorrsSpec, AffordanceSpec, FrameworkBuilder, FrameworkConfig, ProposerSpec, RecognizerSpec,
    SegmenterSpec,
};
use tog_engine::kb::KnowledgeBase;
use tog_engine::pipeline::fixed::FixedSegmenter;
use tog_engine::pipeline::PipelineConfig;
use tog_engine::tasks::TaskTable;
use tog_eval::annotations::Dataset;
use tog_eval::engine_pipeline::{EnginePipeline, SegmentSource};
use tog_eval::pipeline::{OraclePipeline, Pipeline};
use tog_eval::trials::enumerate_trials;

use super::common::{write_json, KbArgs};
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
    /// `gt-segments-<recogniser>[-<affordance>]`.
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
    /// report.json, report.md (framework runs: framework.json).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Knowledge base, for engine pipelines.
    #[command(flatten)]
    pub kb: KbArgs,
    /// The framework (`--framework PRESET` or `--framework-config FILE`, every
    /// stage flag of `tog predict`); with `--pipeline gt-segments-baseline` only
    /// the recogniser, affordance and grasp flags apply (default `auto`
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
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Scoring options.
    #[command(flatten)]
    pub scoring: ScoringArgs,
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

/// Runs `tog eval`.
pub fn run(mut args: EvalArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    if let Some(EvalCommand::Merge(m)) = args.command.take() {
        return super::eval_merge::run(m);
    }
    let (Some(split), Some(out)) = (args.split.clone(), args.out.clone()) else {
        anyhow::bail!("tog eval needs --split DIR and --out DIR");
    };
    let opts = args.scoring.options()?;
    let shard = args
        .shard
        .as_deref()
        .map(tog_eval::shard::Shard::parse)
        .transpose()
        .context("--shard")?;
    let ann_path = annotations_path(args.annotations.as_deref(), &split)?;
    let ds = Dataset::load(&ann_path)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let pred_path = out.join("predictions.jsonl");
    let mut trials = enumerate_trials(&ds, &opts.tasks, &opts.split);
    if let Some(sh) = shard {
        trials = sh.select(&ds, &trials);
    }
    let timings_path = out.join("timings.jsonl");
    let mut pipeline: Box<dyn Pipeline> = match args.pipeline {
        None => framework_pipeline(&args, &out, &ann_path, &opts.tasks, global)?,
        Some(PipelineArg::Oracle) => Box::new(OraclePipeline::new(opts.tasks.clone())),
        Some(PipelineArg::GtSegmentsBaseline) => {
            let kb = open_kb(&args, &opts.tasks)?;
            let resolver = tog_weights::Resolver::new(global.weights_dir.clone());
            let recognizer = args.stages.recognizer.spec(RecognizerSpec::MeanColour)?;
            let config = FrameworkConfig {
                preset: None,
                segmenter: SegmenterSpec::Given,
                recognizer: recognizer.clone(),
                affordance: args
                    .stages
                    .affordance
                    .spec(AffordanceSpec::Auto(AffCorrsSpec::default())),
                proposer: args.stages.grasps.spec(ProposerSpec::Antipodal),
                pipeline: PipelineConfig::default(),
            };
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
            let (core, kb) = framework.into_parts();
            Box::new(EnginePipeline::new(
                name,
                core,
                kb,
                SegmentSource::GroundTruth,
            ))
        }
    };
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
    )?;
    bar.finish_and_clear();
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

/// Scores `pred_path` and writes report.md and report.json into `out`, printing the markdown.
pub fn write_report(
    ds: &Dataset,
    pred_path: &Path,
    opts: &tog_eval::score::ScoreOptions,
    out: &Path,
) -> anyhow::Result<ExitCode> {
    let preds = tog_eval::predictions::read(pred_path, ds, false)?;
    let report = tog_eval::score::score(ds, &preds, opts)?;
    let md = report.to_markdown();
    std::fs::write(out.join("report.md"), &md)
        .with_context(|| format!("writing {}", out.join("report.md").display()))?;
    write_json(&report, &out.join("report.json"))?;
    print!("{md}");
    Ok(ExitCode::SUCCESS)
}

/// The knowledge base of an engine pipeline, with the run's task table.
fn open_kb(args: &EvalArgs, tasks: &TaskTable) -> anyhow::Result<KnowledgeBase> {
    let mut kb = KnowledgeBase::open(&args.kb.source(
        "this pipeline needs a knowledge base: give exactly one of --kb DIR, --kb-os-tog FILE, --kb-td-tog JSON",
    )?)
    .context("opening the knowledge base")?;
    kb.set_tasks(tasks.clone());
    Ok(kb)
}

/// A framework (`--framework` / `--framework-config` and the stage flags)
/// as an evaluator pipeline: each scene is segmented and prepared once, each
/// trial is one query; records name the stages, timings go to `timings.jsonl`.
/// The stages, the weights loaded and the dataset (the annotation file's
/// name and SHA-256, which `tog report` compares across runs) are written to
/// `framework.json` in `--out`.
fn framework_pipeline(
    args: &EvalArgs,
    out: &Path,
    annotations: &Path,
    tasks: &TaskTable,
    global: &GlobalArgs,
) -> anyhow::Result<Box<dyn Pipeline>> {
    if let Some(s) = &args.stages.segments {
        anyhow::bail!(
            "--segments {} names one image's masks; tog eval segments every scene with the framework's segmenter (for ground-truth segments use --pipeline gt-segments-baseline)",
            s.display()
        );
    }
    let kb = open_kb(args, tasks)?;
    let config = args.stages.config()?;
    let framework = super::framework_args::build(&config, kb, global)?;
    for n in framework.stage_notes() {
        eprintln!("note: {n}");
    }
    let bytes =
        std::fs::read(annotations).with_context(|| format!("reading {}", annotations.display()))?;
    let mut digest = super::weights::sha256::Sha256::new();
    digest.update(&bytes);
    let about = serde_json::json!({
        "framework": framework.name(),
        "stages": framework.stages(),
        "stage_notes": framework.stage_notes(),
        "weights": framework.weights(),
        // The file name only: shards run from other directories write the same file.
        "dataset": {
            "annotations": annotations.file_name().map(|n| n.to_string_lossy().into_owned()),
            "annotations_sha256": digest.hex(),
        },
    });
    write_json(&about, &out.join("framework.json"))?;
    let name = framework.name();
    let (core, kb) = framework.into_parts();
    Ok(Box::new(EnginePipeline::new(
        name,
        core,
        kb,
        SegmentSource::Segmenter,
    )))
}
