//! `tog eval merge`: join the run directories of `tog eval --shard K/N` into one.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tog_eval::annotations::Dataset;
use tog_eval::fingerprint::{describe_diffs, Digester, Fingerprint, FINGERPRINT_FILE};
use tog_eval::run_dir::RunLock;
use tog_eval::shard::{merge_lines, Shard};
use tog_eval::trials::enumerate_trials;

use super::common::write_atomic;
use super::eval::{annotations_path, common_fields, sha256_file, shard_field, write_report};
use super::score::ScoringArgs;

/// `tog eval merge` arguments.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Split directory the shards ran on.
    #[arg(long)]
    pub split: PathBuf,
    /// Annotation file (default: `annotations.json` in the split, or its only `*.json`).
    #[arg(long)]
    pub annotations: Option<PathBuf>,
    /// Output directory: predictions.jsonl, timings.jsonl, framework.json,
    /// fingerprint.json, report.json, report.md (replacing what it held).
    #[arg(long)]
    pub out: PathBuf,
    /// The shards' run directories (their `--out`).
    #[arg(required = true, value_name = "RUN_DIR")]
    pub runs: Vec<PathBuf>,
    /// Scoring options (as the shards' `tog eval`).
    #[command(flatten)]
    pub scoring: ScoringArgs,
}

/// Writes `lines` (each with a newline) to `path`, atomically.
fn write_lines(path: &std::path::Path, lines: &[String]) -> anyhow::Result<()> {
    let mut text = String::new();
    for l in lines {
        text.push_str(l);
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}

/// Checks that the parts are shards of one run: each has a fingerprint, all
/// fingerprints agree on every field but `shard`, the shards are `K/N` of
/// one `N` with distinct `K`, and the annotation file and task table of
/// this merge are the parts'. Returns the first part's fingerprint.
fn check_parts(args: &MergeArgs, own: &Fingerprint) -> anyhow::Result<Fingerprint> {
    let fix =
        "merge only the parts of one `tog eval --shard K/N` run (same flags but --shard and --out)";
    let mut parts: Vec<(&PathBuf, Fingerprint)> = Vec::new();
    for r in &args.runs {
        if !r.is_dir() {
            anyhow::bail!(
                "{}: no such run directory (give the --out of each `tog eval --shard K/N` part)",
                r.display()
            );
        }
        match Fingerprint::read(r)? {
            Some(fp) => parts.push((r, fp)),
            None => anyhow::bail!(
                "{} has no {FINGERPRINT_FILE} (a part made by a tog that did not record its settings), so tog cannot tell \
                 whether the parts ran with the same settings; run that part again with this tog (`tog eval … --shard K/N --restart`)",
                r.display()
            ),
        }
    }
    let Some((first_dir, first)) = parts.first().cloned() else {
        anyhow::bail!("no part to merge");
    };
    let mut problems = Vec::new();
    for (dir, fp) in &parts[1..] {
        let diffs = first.diff(fp, &|n| n == "shard");
        if !diffs.is_empty() {
            problems.push(format!(
                "{} and {} ran with different settings ({} → {}):\n{}",
                first_dir.display(),
                dir.display(),
                first_dir.display(),
                dir.display(),
                describe_diffs(&diffs)
            ));
        }
    }
    if !problems.is_empty() {
        anyhow::bail!("refusing to merge: {}\n{fix}", problems.join("\n"));
    }
    // Shards K/N of one N, each K once.
    let mut seen: Vec<(usize, &PathBuf)> = Vec::new();
    let mut count = None;
    for (dir, fp) in &parts {
        let text = fp.get_str("shard").unwrap_or("all");
        let Ok(sh) = Shard::parse(text) else {
            anyhow::bail!(
                "{} is not a shard part (its shard is {text:?}: it ran the whole split); {fix}",
                dir.display()
            );
        };
        match count {
            Some(n) if n != sh.count => anyhow::bail!(
                "{} is shard {text} but {} is shard {}/{n}: the parts split the scenes differently; {fix}",
                dir.display(),
                seen[0].1.display(),
                seen[0].0
            ),
            _ => count = Some(sh.count),
        }
        if let Some((_, other)) = seen.iter().find(|(k, _)| *k == sh.index) {
            anyhow::bail!(
                "{} and {} are both shard {text}: their trials have records in both; merge each --shard K/N part once",
                other.display(),
                dir.display()
            );
        }
        seen.push((sh.index, dir));
    }
    // This merge's annotation file and task table are the parts'.
    let diffs: Vec<_> = first
        .diff_known(own)
        .into_iter()
        .filter(|d| d.field != "tog_version")
        .collect();
    if !diffs.is_empty() {
        anyhow::bail!(
            "the parts ran on another annotation file or task table than this merge's --split/--annotations/--tasks \
             (parts → this merge):\n{}\ngive `tog eval merge` the flags the parts ran with",
            describe_diffs(&diffs)
        );
    }
    Ok(first)
}

/// Runs `tog eval merge`.
pub fn run(args: MergeArgs) -> anyhow::Result<ExitCode> {
    let opts = args.scoring.options()?;
    let ann_path = annotations_path(args.annotations.as_deref(), &args.split)?;
    let ds = Dataset::load(&ann_path)?;
    let trials = enumerate_trials(&ds, &opts.tasks, &opts.split);
    if args.runs.iter().any(|r| r == &args.out) {
        anyhow::bail!(
            "--out {} is one of the shard runs; merge into a new directory",
            args.out.display()
        );
    }
    // No part may still be running while it is read.
    let mut _locks = Vec::new();
    let mut locked = Vec::new();
    for r in &args.runs {
        // A part named twice is locked once (a second lock would wait on the first).
        let canon = r.canonicalize().unwrap_or_else(|_| r.clone());
        if !locked.contains(&canon) {
            _locks.push(RunLock::acquire_existing(r)?);
            locked.push(canon);
        }
    }
    let mut own = Fingerprint::new();
    let mut digester = Digester::new(Vec::new(), &sha256_file);
    common_fields(&mut own, &mut digester, &ann_path, &opts.tasks)?;
    let first = check_parts(&args, &own)?;
    let preds: Vec<PathBuf> = args
        .runs
        .iter()
        .map(|r| r.join("predictions.jsonl"))
        .collect();
    let merged = merge_lines(&trials, &preds, true)?;
    let timings: Vec<PathBuf> = args
        .runs
        .iter()
        .map(|r| r.join("timings.jsonl"))
        .filter(|p| p.is_file())
        .collect();
    let merged_timings = merge_lines(&trials, &timings, false)?;
    // Framework runs: every part's framework.json is the same file.
    let mut about: Option<(Vec<u8>, PathBuf)> = None;
    for r in &args.runs {
        let f = r.join("framework.json");
        if let Ok(bytes) = std::fs::read(&f) {
            match &about {
                Some((first, from)) if *first != bytes => anyhow::bail!(
                    "{} and {} differ: the shards ran different frameworks or weights",
                    from.display(),
                    f.display()
                ),
                Some(_) => {}
                None => about = Some((bytes, f)),
            }
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let _lock = RunLock::acquire(&args.out)?;
    let pred_path = args.out.join("predictions.jsonl");
    write_lines(&pred_path, &merged.lines)?;
    let timings_out = args.out.join("timings.jsonl");
    if !timings.is_empty() {
        write_lines(&timings_out, &merged_timings.lines)?;
    } else if timings_out.exists() {
        std::fs::remove_file(&timings_out)
            .with_context(|| format!("removing {}", timings_out.display()))?;
    }
    let about_out = args.out.join("framework.json");
    match &about {
        Some((bytes, _)) => write_atomic(&about_out, bytes)?,
        None if about_out.exists() => std::fs::remove_file(&about_out)
            .with_context(|| format!("removing {}", about_out.display()))?,
        None => {}
    }
    // The merged run's fingerprint is an unsharded run's.
    let mut fp = first;
    fp.set("shard", shard_field(None));
    write_atomic(&args.out.join(FINGERPRINT_FILE), &fp.to_bytes())?;
    eprintln!(
        "merged {} runs: {} of {} trials have a record",
        args.runs.len(),
        merged.lines.len(),
        trials.len()
    );
    if merged.missing > 0 {
        eprintln!(
            "warning: {} trials have no record (a shard missing or unfinished?); they score as failures",
            merged.missing
        );
    }
    write_report(&ds, &pred_path, &opts, &args.out)
}
