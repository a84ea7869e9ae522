//! `tog score`: score a predictions file against TD-TOG annotations.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tog_eval::annotations::Dataset;
use tog_eval::score::ScoreOptions;
use tog_eval::trials::{SplitConfig, SplitKind};

use super::common::write_json;
use crate::GlobalArgs;

/// Which split an annotation file is.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum SplitKindArg {
    /// Subcategory when every scene holds ≥ 2 objects of one category, else category.
    Auto,
    /// Category split: groups KC-KSC / KC-USC / UC-USC, F1 over categories.
    Category,
    /// Subcategory split: groups KC / UC, F1 over subcategories.
    Subcategory,
}

/// Options shared by `tog score` and `tog eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct ScoringArgs {
    /// Split kind (groups and recognition labels).
    #[arg(long, value_enum, default_value = "auto")]
    pub split_kind: SplitKindArg,
    /// Known categories, comma-separated (default: the paper's 15 training categories).
    #[arg(long, value_delimiter = ',')]
    pub known_categories: Option<Vec<String>>,
    /// Task-table overrides (JSON; see `TaskTable::apply_json`) on top of the paper's table.
    #[arg(long)]
    pub tasks: Option<PathBuf>,
    /// Per-category segmentation AP (useCats=1; every segment needs a category_id)
    /// instead of class-agnostic AP.
    #[arg(long)]
    pub per_category_ap: bool,
}

impl ScoringArgs {
    /// The library options these flags describe.
    pub fn options(&self) -> anyhow::Result<ScoreOptions> {
        let mut opts = ScoreOptions::default();
        if let Some(k) = &self.known_categories {
            opts.split = SplitConfig::with_known_categories(k);
        }
        if let Some(p) = &self.tasks {
            opts.tasks = tog_engine::tasks::TaskTable::paper_with_overrides(p)
                .with_context(|| format!("reading task table {}", p.display()))?;
        }
        opts.kind = match self.split_kind {
            SplitKindArg::Auto => None,
            SplitKindArg::Category => Some(SplitKind::Category),
            SplitKindArg::Subcategory => Some(SplitKind::Subcategory),
        };
        opts.use_cats = self.per_category_ap;
        Ok(opts)
    }
}

/// `tog score` arguments.
#[derive(Debug, clap::Args)]
pub struct ScoreArgs {
    /// TD-TOG / OS-TOG annotation file (COCO JSON + affordances and grasps).
    #[arg(long)]
    pub annotations: PathBuf,
    /// Predictions file (JSONL, one record per trial).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Where to write the JSON report.
    #[arg(long)]
    pub json_out: Option<PathBuf>,
    /// Scoring options.
    #[command(flatten)]
    pub scoring: ScoringArgs,
}

/// Runs `tog score`: markdown tables on stdout, the JSON report to `--json-out`.
pub fn run(args: ScoreArgs, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let opts = args.scoring.options()?;
    let ds = Dataset::load(&args.annotations)?;
    let preds = tog_eval::predictions::read(&args.predictions, &ds, false)?;
    if let Some(line) = preds.truncated_line {
        eprintln!(
            "warning: {}: line {line} is truncated and was ignored",
            args.predictions.display()
        );
    }
    let report = tog_eval::score::score(&ds, &preds, &opts)?;
    if report.trials_predicted < report.trials {
        eprintln!(
            "note: {} of {} trials have no prediction and score as failures",
            report.trials - report.trials_predicted,
            report.trials
        );
    }
    super::out::print(&report.to_markdown())?;
    if let Some(p) = &args.json_out {
        write_json(&report, p)?;
    }
    Ok(ExitCode::SUCCESS)
}
