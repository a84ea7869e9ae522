//! `tog kb`: list, check and extend a knowledge base.
//!
//! Every subcommand prints one JSON document on stdout. `check` exits 1 when
//! the knowledge base has any problem (each listed with its file and field,
//! also as one line each on stderr) and never writes. `add` validates first
//! and writes atomically; a rejected add prints the problems, exits 1 and
//! leaves the directory as it was.
//!
//! `add` takes each mask from a file or from clicks on the image
//! (`--object-point`, `--object-box`, `--affordance-point`, …), which SAM
//! turns into masks (`tog_engine::kb::prompted`). When any mask comes from
//! clicks, nothing is written unless `--yes` is given: the command prints
//! the entry it would store (and `--preview DIR` draws the masks), so the
//! user looks before committing. An add from mask files alone writes
//! directly, as it always did.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde_json::{json, Value};
use tog_engine::adapters::sam::Sam;
use tog_engine::framework::{load_sam, SamSpec};
use tog_engine::kb::preview::write_previews;
use tog_engine::kb::prompted::{
    check_reference_prompts, read_mask, segment_reference, Click, ClickPrompt, ObjectSource,
    PromptedMask, ReferenceMasks,
};
use tog_engine::kb::{
    add_entry, check_add, parse_grasps, AddOutcome, AddRequest, KbSource, KnowledgeBase,
    MaskSource, Problem, ProblemKind,
};
use tog_engine::service::{decode_image, Field, ImageSource, PathPolicy};
use tog_weights::{LoadReport, Resolver};

use super::common::{self, print_json};
use super::framework_args::SamModelArg;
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
    /// Image directory of a TD-TOG split (default: the JSON's directory); the
    /// same flag as `tog predict --kb-images` (`--images` is its older name).
    #[arg(
        long = "kb-images",
        visible_alias = "images",
        value_name = "DIR",
        requires = "td_tog"
    )]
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
#[command(group(clap::ArgGroup::new("prompts").multiple(true).args([
    "object_points", "object_negative_points", "object_box",
    "affordance_points", "affordance_negative_points", "affordance_boxes",
])))]
pub struct AddArgs {
    /// Knowledge-base directory (created with kb.json if absent).
    pub dir: PathBuf,
    /// Key of the new entry, e.g. mug_05.
    #[arg(long)]
    pub key: String,
    /// RGB image of the object (stored as PNG).
    #[arg(long, value_name = "FILE")]
    pub image: PathBuf,
    /// Object mask image, same size as the image (non-zero = object); or give
    /// the object by clicks (--object-point, --object-box).
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present_any = ["object_points", "object_negative_points", "object_box"],
        conflicts_with_all = ["object_points", "object_negative_points", "object_box"]
    )]
    pub mask: Option<PathBuf>,
    /// An affordance mask, NAME=FILE; repeatable.
    #[arg(long = "affordance", value_name = "NAME=FILE")]
    pub affordances: Vec<String>,
    /// Masks from clicks (SAM) instead of files.
    #[command(flatten)]
    pub clicks: Box<ClickArgs>,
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

/// The clicks of `tog kb add` (boxed: they would make `KbCommand` lopsided).
#[derive(Debug, clap::Args)]
pub struct ClickArgs {
    /// A click on the object (pixels, x right, y down); repeatable. SAM turns
    /// the object's clicks and box into its mask.
    #[arg(long = "object-point", value_name = "X,Y", value_parser = parse_point, allow_hyphen_values = true)]
    pub object_points: Vec<[f64; 2]>,
    /// A click on the background, next to the object ("not this"); repeatable.
    #[arg(long = "object-negative-point", value_name = "X,Y", value_parser = parse_point, allow_hyphen_values = true)]
    pub object_negative_points: Vec<[f64; 2]>,
    /// A box around the object, pixels (X1, Y1 exclusive).
    #[arg(long, value_name = "X0,Y0,X1,Y1", value_parser = parse_box, allow_hyphen_values = true)]
    pub object_box: Option<[f64; 4]>,
    /// A click on the part of the object an affordance covers, NAME=X,Y; repeatable
    /// (several per affordance). The mask is clipped to the object's.
    #[arg(long = "affordance-point", value_name = "NAME=X,Y", value_parser = parse_named_point, allow_hyphen_values = true)]
    pub affordance_points: Vec<(String, [f64; 2])>,
    /// A click on a part of the object an affordance does NOT cover, NAME=X,Y; repeatable.
    #[arg(long = "affordance-negative-point", value_name = "NAME=X,Y", value_parser = parse_named_point, allow_hyphen_values = true)]
    pub affordance_negative_points: Vec<(String, [f64; 2])>,
    /// A box around an affordance's part, NAME=X0,Y0,X1,Y1 (one per affordance).
    #[arg(long = "affordance-box", value_name = "NAME=X0,Y0,X1,Y1", value_parser = parse_named_box, allow_hyphen_values = true)]
    pub affordance_boxes: Vec<(String, [f64; 4])>,
    /// Write one overlay PNG per mask made from clicks (object.png, aff_NAME.png) into DIR.
    #[arg(long, value_name = "DIR", requires = "prompts")]
    pub preview: Option<PathBuf>,
    /// Store an entry whose masks come from clicks (without it nothing is written:
    /// the entry that would be stored is printed).
    #[arg(long)]
    pub yes: bool,
    /// SAM preset of the weights (for masks from clicks).
    #[arg(long, value_enum, default_value = "vit-l")]
    pub sam_model: SamModelArg,
    /// SAM checkpoint (safetensors, segment-anything's or transformers' key names); default:
    /// the manifest entry `sam-<model>` resolved like every weight.
    #[arg(long, value_name = "FILE")]
    pub sam_checkpoint: Option<PathBuf>,
    /// SAM hyper-parameters (JSON) replacing the preset's, for a checkpoint that is not
    /// ViT-B/L/H (fields of tog-sam's SamConfig; "encoder" holds EncoderConfig's).
    #[arg(long, value_name = "FILE")]
    pub sam_config: Option<PathBuf>,
}

fn parse_numbers<const N: usize>(s: &str, form: &str) -> Result<[f64; N], String> {
    let bad = || format!("expected {form} (pixels, comma-separated, no spaces), got {s:?}");
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != N {
        return Err(bad());
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p.trim().parse::<f64>().map_err(|_| bad())?;
        if !o.is_finite() {
            return Err(bad());
        }
    }
    Ok(out)
}

fn parse_point(s: &str) -> Result<[f64; 2], String> {
    parse_numbers(s, "X,Y, e.g. 120,84")
}

fn parse_box(s: &str) -> Result<[f64; 4], String> {
    parse_numbers(s, "X0,Y0,X1,Y1, e.g. 40,30,200,180")
}

fn split_name<'a>(s: &'a str, form: &str) -> Result<(String, &'a str), String> {
    match s.split_once('=') {
        Some((name, rest)) if !name.is_empty() => Ok((name.to_string(), rest)),
        _ => Err(format!("expected {form}, got {s:?}")),
    }
}

fn parse_named_point(s: &str) -> Result<(String, [f64; 2]), String> {
    let (name, rest) = split_name(s, "NAME=X,Y, e.g. grasp=120,84")?;
    Ok((name, parse_numbers(rest, "NAME=X,Y, e.g. grasp=120,84")?))
}

fn parse_named_box(s: &str) -> Result<(String, [f64; 4]), String> {
    let form = "NAME=X0,Y0,X1,Y1, e.g. grasp=40,30,90,80";
    let (name, rest) = split_name(s, form)?;
    Ok((name, parse_numbers(rest, form)?))
}

/// The object's prompt (if any) and each affordance's, in the order their
/// names first appear; positive points come before negative ones.
/// The object's prompt and the affordances' prompts of the command line.
type Prompts = (Option<ClickPrompt>, Vec<(String, ClickPrompt)>);

fn prompts_of(args: &AddArgs) -> anyhow::Result<Prompts> {
    let mut object = ClickPrompt::default();
    object.clicks.extend(
        args.clicks
            .object_points
            .iter()
            .map(|p| Click::positive(p[0], p[1])),
    );
    object.clicks.extend(
        args.clicks
            .object_negative_points
            .iter()
            .map(|p| Click::negative(p[0], p[1])),
    );
    object.bbox = args.clicks.object_box;
    let mut affs: Vec<(String, ClickPrompt)> = Vec::new();
    let mut slot = |name: &str| -> usize {
        match affs.iter().position(|(n, _)| n == name) {
            Some(i) => i,
            None => {
                affs.push((name.to_string(), ClickPrompt::default()));
                affs.len() - 1
            }
        }
    };
    let mut clicks = Vec::new();
    for (name, p) in &args.clicks.affordance_points {
        clicks.push((slot(name), Click::positive(p[0], p[1])));
    }
    for (name, p) in &args.clicks.affordance_negative_points {
        clicks.push((slot(name), Click::negative(p[0], p[1])));
    }
    let mut boxes = Vec::new();
    for (name, b) in &args.clicks.affordance_boxes {
        boxes.push((slot(name), name, *b));
    }
    for (i, c) in clicks {
        affs[i].1.clicks.push(c);
    }
    for (i, name, b) in boxes {
        if affs[i].1.bbox.replace(b).is_some() {
            bail!(
                "--affordance-box: affordance '{name}' has two boxes; give one box per affordance"
            );
        }
    }
    Ok(((!object.is_empty()).then_some(object), affs))
}

/// Runs a `tog kb` subcommand.
pub fn run(cmd: KbCommand, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    match cmd {
        KbCommand::List(args) => list(&args),
        KbCommand::Check(args) => check(&args),
        KbCommand::Add(args) => add(&args, global),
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
                        message: e.report().to_string(),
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

fn add(args: &AddArgs, global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let mut affordances = Vec::new();
    for a in &args.affordances {
        let Some((name, file)) = a.split_once('=') else {
            bail!("--affordance {a:?}: expected NAME=FILE, e.g. --affordance grasp=handle.png");
        };
        affordances.push((name.to_string(), MaskSource::File(PathBuf::from(file))));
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
    let mut req = AddRequest {
        key: args.key.clone(),
        image: args.image.clone(),
        mask: args.mask.clone().map(MaskSource::File).unwrap_or_default(),
        affordances,
        grasps,
        description: args.description.clone(),
        category: args.category.clone(),
        subcategory: args.subcategory.clone(),
        extend_vocabulary: args.extend_vocabulary,
    };
    let unchanged = || {
        format!(
            "adding {:?} to {} failed; the knowledge base is unchanged",
            args.key,
            args.dir.display()
        )
    };
    let (object_prompt, affordance_prompts) = prompts_of(args)?;
    if object_prompt.is_none() && affordance_prompts.is_empty() {
        let outcome = add_entry(&args.dir, &req).with_context(unchanged)?;
        return print_outcome(outcome, json!({}));
    }

    let prompted =
        prompted_masks(args, global, object_prompt, &affordance_prompts).with_context(unchanged)?;
    prompted.masks.apply(&mut req);
    let extra = json!({
        "prompted": prompted_json(&prompted.masks),
        "previews": prompted.previews,
        "weights": {
            "files": prompted.report.files,
            "tensors_used": prompted.report.used.len(),
            "tensors_unused": prompted.report.unused,
        },
    });
    if args.clicks.yes {
        let outcome = add_entry(&args.dir, &req).with_context(unchanged)?;
        return print_outcome(outcome, extra);
    }
    let outcome = check_add(&args.dir, &req).with_context(unchanged)?;
    if matches!(outcome, AddOutcome::Checked(_)) {
        eprintln!(
            "nothing was written to {}: this is the entry that would be stored{}; re-run with --yes to store it",
            args.dir.display(),
            match &args.clicks.preview {
                Some(d) => format!(" (its masks are drawn in {})", d.display()),
                None => " (add --preview DIR to see its masks)".to_string(),
            }
        );
    }
    print_outcome(outcome, extra)
}

/// Masks from clicks, their previews and the SAM load report.
struct Prompted {
    masks: ReferenceMasks,
    previews: Vec<PathBuf>,
    report: LoadReport,
}

fn prompted_masks(
    args: &AddArgs,
    global: &GlobalArgs,
    object_prompt: Option<ClickPrompt>,
    affordance_prompts: &[(String, ClickPrompt)],
) -> anyhow::Result<Prompted> {
    let image = decode_image(
        &PathPolicy::default(),
        Field::Image,
        ImageSource::Path(args.image.clone()),
    )
    .context("the reference image")?
    .to_rgb8();
    let size = (image.width() as usize, image.height() as usize);
    let object = match (object_prompt, &args.mask) {
        (Some(p), _) => ObjectSource::Prompt(p),
        (None, Some(f)) => ObjectSource::Mask(read_mask(f, size).context("--mask")?),
        (None, None) => {
            bail!("no object mask: give --mask FILE or click on the object (--object-point X,Y, --object-box X0,Y0,X1,Y1)")
        }
    };
    // Bad clicks are reported before any weights are loaded.
    check_reference_prompts(size.0, size.1, &object, affordance_prompts)?;
    let (sam, report) = sam_model(args, global)?;
    let masks = segment_reference(&sam, &image, &object, affordance_prompts)?;
    let previews = match &args.clicks.preview {
        None => Vec::new(),
        Some(dir) => write_previews(dir, &image, &masks)
            .with_context(|| format!("writing the previews into {}", dir.display()))?,
    };
    Ok(Prompted {
        masks,
        previews,
        report,
    })
}

/// SAM from --sam-checkpoint or the manifest entry of --sam-model, with
/// --sam-config's hyper-parameters if given (loaded as the SAM segmenter is).
fn sam_model(args: &AddArgs, global: &GlobalArgs) -> anyhow::Result<(Sam, LoadReport)> {
    let spec = SamSpec {
        model: args.clicks.sam_model.into(),
        checkpoint: args.clicks.sam_checkpoint.clone(),
        config: args.clicks.sam_config.clone(),
        ..SamSpec::default()
    };
    load_sam(&spec, &Resolver::new(global.weights_dir.clone()))
        .context("loading SAM (masks from clicks need SAM)")
}

fn mask_json(m: &PromptedMask) -> Value {
    json!({
        "area": m.mask.area(),
        "predicted_iou": m.predicted_iou(),
        "choice": m.choice,
        "predicted_ious": m.predicted_ious,
        "predicted_area": m.predicted_area,
    })
}

fn prompt_json(p: &ClickPrompt) -> Value {
    let points = |positive: bool| -> Vec<[f64; 2]> {
        p.clicks
            .iter()
            .filter(|c| c.positive == positive)
            .map(|c| [c.x, c.y])
            .collect()
    };
    json!({ "points": points(true), "negative_points": points(false), "box": p.bbox })
}

/// What SAM made of each prompt.
fn prompted_json(masks: &ReferenceMasks) -> Value {
    let object = masks.object_prompted.as_ref().map(|(p, m)| {
        let mut v = mask_json(m);
        v["prompt"] = prompt_json(p);
        v
    });
    let affordances: serde_json::Map<String, Value> = masks
        .affordances
        .iter()
        .map(|a| {
            let mut v = mask_json(&a.mask);
            v["prompt"] = prompt_json(&a.prompt);
            (a.name.clone(), v)
        })
        .collect();
    json!({ "object": object, "affordances": affordances })
}

/// Prints the outcome with `extra`'s fields; exit 1 when rejected.
fn print_outcome(outcome: AddOutcome, extra: Value) -> anyhow::Result<ExitCode> {
    let (mut out, code) = match outcome {
        AddOutcome::Added(entry) => (json!({ "added": true, "entry": entry }), ExitCode::SUCCESS),
        AddOutcome::Checked(entry) => (
            json!({ "added": false, "would_add": entry }),
            ExitCode::SUCCESS,
        ),
        AddOutcome::Rejected(problems) => {
            for p in &problems {
                eprintln!("{p}");
            }
            eprintln!("error: {} problem(s); nothing was written", problems.len());
            (
                json!({ "added": false, "problems": problems }),
                ExitCode::FAILURE,
            )
        }
    };
    if let (Some(o), Value::Object(e)) = (out.as_object_mut(), extra) {
        o.extend(e);
    }
    print_json(&out)?;
    Ok(code)
}
