//! `tog report RUN_DIR…`: the paper's tables from `tog eval --framework`
//! runs, side by side per framework (tog_eval::compare), and a bar chart of
//! TOG accuracy per subsplit.
//!
//! Every number comes from a run's `report.json` (what `tog eval` scored);
//! the framework's name and stages from its `framework.json`. A run whose
//! records were written by other frameworks or stages than its
//! `framework.json` (and `fingerprint.json`) name is refused, as are runs
//! whose fingerprints say they ran on different annotation files or task
//! tables: their frameworks are expected to differ, their trials are not.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde::Deserialize;
use tog_engine::types::StageNames;
use tog_eval::compare::{Comparison, RunReport};
use tog_eval::fingerprint::{describe_diffs, Fingerprint};
use tog_eval::report::Report;
use tog_eval::run_dir::{record_origins, stages_key, RecordOrigin};

use super::common::write_atomic;
use crate::GlobalArgs;

/// `tog report` arguments.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run directories of `tog eval --framework …` on one split (each holds
    /// framework.json and report.json); one column per run, in this order.
    #[arg(required = true, value_name = "RUN_DIR")]
    pub runs: Vec<PathBuf>,
    /// Also write report.md, report.json and tog_accuracy.png into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write the bar chart of TOG accuracy per subsplit and framework to FILE
    /// (PNG; default with --out: DIR/tog_accuracy.png).
    #[arg(long, value_name = "FILE.png")]
    pub chart: Option<PathBuf>,
}

/// The part of `framework.json` the report reads.
#[derive(Debug, Deserialize)]
struct About {
    framework: String,
    stages: StageNames,
    #[serde(default)]
    dataset: Option<DatasetId>,
}

/// `framework.json`'s `dataset`: which annotation file the run was on.
#[derive(Debug, Deserialize)]
struct DatasetId {
    annotations_sha256: String,
}

/// Refuses a run directory whose records do not all come from the
/// framework and stages its `framework.json` (and fingerprint) name.
fn check_records(dir: &Path, about: &About, fp: Option<&Fingerprint>) -> anyhow::Result<()> {
    let stages = serde_json::to_value(&about.stages).ok();
    let want = RecordOrigin {
        pipeline: about.framework.clone(),
        stages: stages.as_ref().and_then(stages_key),
    };
    let shown = dir.display();
    let fix = format!(
        "run the framework again into a fresh --out (or the same `tog eval` command with --restart, which discards {shown}'s records)"
    );
    if let Some(fp) = fp {
        let recorded = RecordOrigin {
            pipeline: fp.get_str("pipeline").unwrap_or("(none)").to_string(),
            stages: ["segmenter", "recognizer", "affordance", "proposer"]
                .iter()
                .map(|k| fp.get_str(&format!("stages.{k}")))
                .collect::<Option<Vec<_>>>()
                .map(|v| v.join("/")),
        };
        if recorded != want {
            bail!(
                "{shown}: framework.json names {want} but fingerprint.json {recorded}: the folder holds parts of two runs; {fix}"
            );
        }
    }
    let origins = record_origins(&dir.join("predictions.jsonl"))?;
    let foreign: Vec<String> = origins
        .iter()
        .filter(|(o, _)| {
            o.pipeline != want.pipeline || (o.stages.is_some() && o.stages != want.stages)
        })
        .map(|(o, (n, line))| format!("{n} record(s) of {o} (first on line {line})"))
        .collect();
    if !foreign.is_empty() {
        let total: usize = origins.values().map(|(n, _)| n).sum();
        bail!(
            "{shown} mixes records of different frameworks: of its {total} records, {} — but its framework.json              names {want}, so its report would label them all {}; {fix}",
            foreign.join(", "),
            want.pipeline
        );
    }
    Ok(())
}

/// Refuses runs whose fingerprints say they ran on different annotation
/// files or task tables (their frameworks may differ: that is the point).
fn check_same_trials(runs: &[(PathBuf, Option<Fingerprint>)]) -> anyhow::Result<()> {
    let with: Vec<(&PathBuf, &Fingerprint)> = runs
        .iter()
        .filter_map(|(d, f)| f.as_ref().map(|f| (d, f)))
        .collect();
    let Some((first_dir, first)) = with.first() else {
        return Ok(());
    };
    let compared =
        |n: &str| n == "annotations.sha256" || n == "annotations.name" || n.starts_with("tasks");
    for (dir, fp) in &with[1..] {
        let diffs = first.diff(fp, &|n| !compared(n));
        if !diffs.is_empty() {
            bail!(
                "{} and {} ran on different datasets or task tables ({} → {}):\n{}\nreport runs of one split and one                  task table together (one `tog report` per split)",
                first_dir.display(),
                dir.display(),
                first_dir.display(),
                dir.display(),
                describe_diffs(&diffs)
            );
        }
    }
    Ok(())
}

/// Reads one run directory.
fn read_run(dir: &Path) -> anyhow::Result<(RunReport, Option<Fingerprint>)> {
    let shown = dir.display();
    if !dir.exists() {
        bail!("{shown}: no such run directory (give the --out directory of a `tog eval --framework …` run)");
    }
    if !dir.is_dir() {
        bail!("{shown} is not a directory (give the --out directory of a `tog eval --framework …` run)");
    }
    let fj = dir.join("framework.json");
    if !fj.is_file() {
        bail!(
            "{shown} has no framework.json, so it is not a `tog eval --framework PRESET` run (`--pipeline` runs and \
             `tog score` outputs do not record their stages); run `tog eval --framework … --out {shown}` to make one"
        );
    }
    let text = std::fs::read_to_string(&fj).with_context(|| format!("reading {}", fj.display()))?;
    let about: About = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not the framework.json `tog eval --framework` writes (it needs `framework` and `stages`)",
            fj.display()
        )
    })?;
    let fp = Fingerprint::read(dir)?;
    check_records(dir, &about, fp.as_ref())?;
    let rj = dir.join("report.json");
    if !rj.is_file() {
        bail!(
            "{shown} has no report.json: it is a `--shard K/N` part (join the parts with `tog eval merge`) or a run that \
             stopped before scoring (run the same `tog eval` command again: it resumes and scores)"
        );
    }
    let text = std::fs::read_to_string(&rj).with_context(|| format!("reading {}", rj.display()))?;
    let report: Report = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a report of `tog eval` / `tog score` (score the run again: `tog score --annotations … --predictions {} --json-out {}`)",
            rj.display(),
            dir.join("predictions.jsonl").display(),
            rj.display()
        )
    })?;
    let dataset = about.dataset.map(|d| d.annotations_sha256).or_else(|| {
        fp.as_ref()
            .and_then(|f| f.get_str("annotations.sha256"))
            .map(String::from)
    });
    Ok((
        RunReport {
            framework: about.framework,
            dir: dir.display().to_string(),
            stages: about.stages,
            dataset,
            report,
        },
        fp,
    ))
}

fn png_bytes(img: &image::RgbImage) -> anyhow::Result<Vec<u8>> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .context("encoding the chart as PNG")?;
    Ok(buf.into_inner())
}

/// Runs `tog report`: the markdown on stdout; with --out / --chart, the files.
pub fn run(args: ReportArgs, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let (runs, fps): (Vec<RunReport>, Vec<Option<Fingerprint>>) = args
        .runs
        .iter()
        .map(|d| read_run(d))
        .collect::<anyhow::Result<Vec<_>>>()?
        .into_iter()
        .unzip();
    let named: Vec<(PathBuf, Option<Fingerprint>)> = args.runs.iter().cloned().zip(fps).collect();
    check_same_trials(&named)?;
    if let Some(out) = &args.out {
        let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
            (Ok(x), Ok(y)) => x == y,
            _ => a == b,
        };
        if let Some(r) = args.runs.iter().find(|r| same(r, out)) {
            bail!(
                "--out {} is one of the runs: its report.md and report.json are that run's own; write the comparison into another directory",
                r.display()
            );
        }
    }
    let cmp = Comparison::new(&runs)?;
    let md = cmp.to_markdown();
    let chart_path = args
        .chart
        .clone()
        .or_else(|| args.out.as_ref().map(|d| d.join("tog_accuracy.png")));
    // Everything is rendered before anything is written.
    let png = match &chart_path {
        Some(_) => Some(png_bytes(&cmp.tog_accuracy_chart())?),
        None => None,
    };
    let json = serde_json::to_string_pretty(&cmp).context("serialising the report")? + "\n";
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        write_atomic(&out.join("report.md"), md.as_bytes())?;
        write_atomic(&out.join("report.json"), json.as_bytes())?;
    }
    if let (Some(p), Some(bytes)) = (&chart_path, &png) {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        write_atomic(p, bytes)?;
    }
    for n in &cmp.notes {
        eprintln!("note: {n}");
    }
    super::out::print(&md)?;
    Ok(ExitCode::SUCCESS)
}
