//! `tog kb`: list, check and extend a knowledge base.
//!
//! Every subcommand prints one JSON document on stdout. `check` exits 1 when
//! the knowledge base has any problem (each listed with its file and field,
//! also as one line each on stderr) and never writes. `add` validates first
//! and writes atomically; a rejected add prints the problems, exits 1 and
//! leaves the directory as it was.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde_json::{json, Value};
use tog_engine::kb::{
    add_entry, parse_grasps, AddOutcome, AddRequest, KbSource, KnowledgeBase, Problem, ProblemKind,
};

use super::common::{self, print_json};
use crate::GlobalArgs;

/// Which knowledge base to read (exactly one source).
#[derive(Debug, clap::Args)]
#[group(required = true, multiple = false, id = "kb_source")]
pub struct SourceArgs {
    /// Knowledge-base directory (with kb.json).
    pub dir: Option<PathBuf>,
    /// An OS-TOG database JSON (paths relative to its directory).
    #[arg(long, value_name = "FILE")]
    pub os_tog: Option<PathBuf>,
    /// A TD-TOG reference-split annotation JSON (COCO-extended).
    #[arg(long, value_name = "JSON")]
    pub td_tog: Option<PathBuf>,
}

/// Options shared by `list` and `check`.
#[derive(Debug, clap::Args)]
pub struct ReadArgs {
    /// The knowledge base.
    #[command(flatten)]
    pub source: SourceArgs,
    /// Image directory of a TD-TOG split (default: the JSON's directory).
    #[arg(long, value_name = "DIR", requires = "td_tog")]
    pub images: Option<PathBuf>,
    /// Task-table JSON overriding the built-in tasks by name.
    #[arg(long, value_name = "FILE")]
    pub tasks: Option<PathBuf>,
}

/// `tog kb` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum KbCommand {
    /// List the entries of a knowledge base as JSON (problems are counted on stderr).
    List(ReadArgs),
    /// Validate a knowledge base: every problem with its file and field; exit 1 if any.
    Check(ReadArgs),
    /// Add an entry to a knowledge-base directory (created if absent), atomically.
    Add(AddArgs),
}

/// Arguments of `tog kb add`.
#[derive(Debug, clap::Args)]
pub struct AddArgs {
    /// Knowledge-base directory (created with kb.json if absent).
    pub dir: PathBuf,
    /// Key of the new entry, e.g. mug_05.
    #[arg(long)]
    pub key: String,
    /// RGB image of the object (stored as PNG).
    #[arg(long, value_name = "FILE")]
    pub image: PathBuf,
    /// Object mask image, same size as the image (non-zero = object).
    #[arg(long, value_name = "FILE")]
    pub mask: PathBuf,
    /// An affordance mask, NAME=FILE; repeatable.
    #[arg(long = "affordance", value_name = "NAME=FILE")]
    pub affordances: Vec<String>,
    /// JSON file of grasps: [[cx, cy, w, h, theta_rad], ...] (pixels, radians).
    #[arg(long, value_name = "FILE")]
    pub grasps: Option<PathBuf>,
    /// Text description of the object (the zero-shot recognition prompt).
    #[arg(long)]
    pub description: String,
    /// Category (default: the key without a trailing _NN).
    #[arg(long)]
    pub category: Option<String>,
    /// Subcategory (default: the key).
    #[arg(long)]
    pub subcategory: Option<String>,
    /// Add affordance names missing from the vocabulary instead of rejecting them.
    #[arg(long)]
    pub extend_vocabulary: bool,
}

/// Runs a `tog kb` subcommand.
pub fn run(cmd: KbCommand, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    match cmd {
        KbCommand::List(args) => list(&args),
        KbCommand::Check(args) => check(&args),
        KbCommand::Add(args) => add(&args),
    }
}

fn source_of(args: &ReadArgs) -> anyhow::Result<KbSource> {
    let s = &args.source;
    common::kb_source(
        s.dir.as_deref(),
        s.os_tog.as_deref(),
        s.td_tog.as_deref(),
        args.images.as_deref(),
        "give exactly one of DIR, --os-tog FILE, --td-tog JSON",
    )
}

/// Loads leniently and applies `--tasks`; the problems include the override's.
fn load(args: &ReadArgs) -> anyhow::Result<(KnowledgeBase, Vec<Problem>)> {
    common::load_kb(&source_of(args)?, args.tasks.as_deref())
}

fn list(args: &ReadArgs) -> anyhow::Result<ExitCode> {
    let (kb, problems) = load(args)?;
    let entries: Vec<Value> = kb
        .entries()
        .iter()
        .map(|e| {
            let tasks: Vec<&str> = kb
                .tasks()
                .applicable_tasks(&e.category, &e.affordance_names())
                .into_iter()
                .map(|t| t.name.as_str())
                .collect();
            json!({
                "key": e.key, "category": e.category, "subcategory": e.subcategory,
                "description": e.description, "image": e.image_path,
                "width": e.image.width(), "height": e.image.height(),
                "affordances": e.affordance_names(), "grasps": e.grasps.len(),
                "tasks": tasks,
            })
        })
        .collect();
    print_json(&json!({
        "entries": entries,
        "vocabulary": kb.vocabulary(),
        "tasks": kb.tasks().tasks(),
        "problems": problems.len(),
    }))?;
    if !problems.is_empty() {
        eprintln!(
            "warning: {} problem(s); entries with problems are not listed (run `tog kb check`)",
            problems.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn check(args: &ReadArgs) -> anyhow::Result<ExitCode> {
    let source = source_of(args)?;
    let (valid, problems) = match KnowledgeBase::load(&source) {
        Ok(mut l) => {
            let mut problems = l.problems;
            if let Some(t) = &args.tasks {
                match l.kb.apply_task_overrides(t) {
                    Ok(more) => problems.extend(more),
                    Err(e) => problems.push(Problem {
                        file: t.clone(),
                        field: "(file)".to_string(),
                        kind: ProblemKind::Malformed,
                        message: e.to_string(),
                    }),
                }
            }
            (l.kb.len(), problems)
        }
        Err(_) => (0, KnowledgeBase::check(&source)),
    };
    for p in &problems {
        eprintln!("{p}");
    }
    print_json(
        &json!({ "ok": problems.is_empty(), "valid_entries": valid, "problems": problems }),
    )?;
    Ok(if problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn add(args: &AddArgs) -> anyhow::Result<ExitCode> {
    let mut affordances = Vec::new();
    for a in &args.affordances {
        let Some((name, file)) = a.split_once('=') else {
            bail!("--affordance {a:?}: expected NAME=FILE, e.g. --affordance grasp=handle.png");
        };
        affordances.push((name.to_string(), PathBuf::from(file)));
    }
    let grasps = match &args.grasps {
        None => Vec::new(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the grasps file {}", p.display()))?;
            let v: Value = serde_json::from_str(&text)
                .with_context(|| format!("{}: not valid JSON", p.display()))?;
            let list = v.get("grasps").unwrap_or(&v);
            parse_grasps(list).map_err(|m| anyhow::anyhow!("{}: {m}", p.display()))?
        }
    };
    let req = AddRequest {
        key: args.key.clone(),
        image: args.image.clone(),
        mask: args.mask.clone(),
        affordances,
        grasps,
        description: args.description.clone(),
        category: args.category.clone(),
        subcategory: args.subcategory.clone(),
        extend_vocabulary: args.extend_vocabulary,
    };
    let outcome = add_entry(&args.dir, &req).with_context(|| {
        format!(
            "adding {:?} to {} failed; the knowledge base is unchanged",
            args.key,
            args.dir.display()
        )
    })?;
    match outcome {
        AddOutcome::Added(entry) => {
            print_json(&json!({ "added": true, "entry": entry }))?;
            Ok(ExitCode::SUCCESS)
        }
        AddOutcome::Rejected(problems) => {
            for p in &problems {
                eprintln!("{p}");
            }
            eprintln!("error: {} problem(s); nothing was written", problems.len());
            print_json(&json!({ "added": false, "problems": problems }))?;
            Ok(ExitCode::FAILURE)
        }
    }
}
