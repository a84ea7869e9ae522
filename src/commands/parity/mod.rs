//! `tog parity MODEL --weights FILE… --reference REF`: runs one of tog's
//! networks on the inputs stored in a reference file (written by
//! `tools/parity/reference_taps.py` from the PyTorch reference with the same
//! weights) and compares every intermediate output ("tap") with the
//! reference's, each within the tier the project documents for it.
//!
//! The reference file is safetensors:
//! - metadata `tog_parity` = `1`, `model` = the model name, optionally
//!   `config` (tog's JSON configuration of the network, used unless
//!   `--config` is given) and `reference` (what produced it, in words);
//! - `input.<name>` tensors: what the network ran on (`input.image.<i>`:
//!   u8 `[height, width, 3]` RGB images);
//! - `tap.<name>` tensors: the reference's intermediate outputs, in the
//!   layout tog's taps use (see each model's `taps` function).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context as _};
use candle_core::{DType, Tensor};
use image::RgbImage;
use serde::Serialize;
use tog_nn::taps::{compare_with_floor, TapComparison, Taps};

use super::common::write_json;
use super::out;

mod models;

/// The networks `tog parity` checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ParityModel {
    /// SAM: image encoder, prompt encoder, mask decoder, automatic masks.
    Sam,
    /// CLIP: text and image towers, embeddings, logits.
    Clip,
    /// DINO ViT (AffCorrs' extractor): normalisation, tokens, descriptors, saliency.
    Dino,
    /// ResNet (N-net embeddings, classifier): stem, stages, pooled, logits.
    Resnet,
    /// Mask R-CNN: transform, FPN, proposals, RoIAlign, detections, masks.
    Maskrcnn,
    /// S²A-Net: FPN, FAM and ODM heads, detections.
    S2anet,
}

impl ParityModel {
    /// The name used in reference files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ParityModel::Sam => "sam",
            ParityModel::Clip => "clip",
            ParityModel::Dino => "dino",
            ParityModel::Resnet => "resnet",
            ParityModel::Maskrcnn => "maskrcnn",
            ParityModel::S2anet => "s2anet",
        }
    }
}

/// `tog parity` arguments.
#[derive(Debug, clap::Args)]
pub struct ParityArgs {
    /// The network to check.
    #[arg(value_enum)]
    pub model: ParityModel,
    /// The weights the reference was run with (safetensors or PyTorch `.pth`; several files
    /// are read as one checkpoint).
    #[arg(long, required = true, num_args = 1.., value_name = "FILE")]
    pub weights: Vec<PathBuf>,
    /// The reference taps (`tools/parity/reference_taps.py MODEL … --out REF`).
    #[arg(long, value_name = "REF")]
    pub reference: PathBuf,
    /// Images to run on instead of the reference's stored inputs; they must be the images the
    /// reference was made from (checked pixel for pixel).
    #[arg(long, num_args = 1.., value_name = "IMG")]
    pub image: Vec<PathBuf>,
    /// tog's JSON configuration of the network (default: the reference's `config`, else the
    /// full-size model).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Also write the comparison as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// What the reference file holds.
pub struct Reference {
    /// `model` from the metadata.
    pub model: String,
    /// All metadata.
    pub metadata: BTreeMap<String, String>,
    /// `input.*` tensors, by name without the prefix.
    pub inputs: BTreeMap<String, Tensor>,
    /// `tap.*` tensors, by name without the prefix.
    pub taps: BTreeMap<String, Tensor>,
    /// `floor.*` scalars: the reference's own f32 rounding error per tap
    /// (max |its f32 − its f64 values|), where it measured one.
    pub floors: BTreeMap<String, f64>,
}

impl Reference {
    /// Reads and checks a reference file.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading the reference file {}", path.display()))?;
        let not_ref = || {
            format!(
                "{} is not a tog parity reference (safetensors with `tog_parity` metadata, \
                 as tools/parity/reference_taps.py writes)",
                path.display()
            )
        };
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).with_context(not_ref)?;
        let metadata: BTreeMap<String, String> = meta
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        if metadata.get("tog_parity").map(String::as_str) != Some("1") {
            bail!("{}", not_ref());
        }
        let model = metadata
            .get("model")
            .cloned()
            .with_context(|| format!("{}: no `model` in its metadata", path.display()))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu)
            .with_context(not_ref)?;
        let (mut inputs, mut taps, mut floors) =
            (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
        for (name, t) in tensors {
            if let Some(n) = name.strip_prefix("input.") {
                inputs.insert(n.to_string(), t);
            } else if let Some(n) = name.strip_prefix("tap.") {
                taps.insert(n.to_string(), t);
            } else if let Some(n) = name.strip_prefix("floor.") {
                let v = t
                    .to_dtype(DType::F64)
                    .and_then(|t| t.flatten_all())
                    .and_then(|t| t.to_vec1::<f64>())
                    .ok()
                    .filter(|v| v.len() == 1 && v[0].is_finite() && v[0] >= 0.0)
                    .with_context(|| {
                        format!("{}: floor.{n} is not one finite value ≥ 0", path.display())
                    })?;
                floors.insert(n.to_string(), v[0]);
            }
        }
        if taps.is_empty() {
            bail!("{}: no `tap.*` tensors", path.display());
        }
        Ok(Self {
            model,
            metadata,
            inputs,
            taps,
            floors,
        })
    }

    /// The stored input `name` as f32 values and its shape.
    pub fn input_f32(&self, name: &str) -> anyhow::Result<(Vec<usize>, Vec<f32>)> {
        self.input_as(name, DType::F32)
    }

    /// The stored input `name` as integers (e.g. point labels).
    pub fn input_i64(&self, name: &str) -> anyhow::Result<(Vec<usize>, Vec<i64>)> {
        self.input_as(name, DType::I64)
    }

    fn input_as<T: candle_core::WithDType>(
        &self,
        name: &str,
        dtype: DType,
    ) -> anyhow::Result<(Vec<usize>, Vec<T>)> {
        let t = self
            .inputs
            .get(name)
            .with_context(|| format!("the reference has no input `{name}`"))?;
        let data = t.to_dtype(dtype)?.flatten_all()?.to_vec1::<T>()?;
        Ok((t.dims().to_vec(), data))
    }

    /// The stored images `input.image.0`, `input.image.1`, …
    pub fn stored_images(&self) -> anyhow::Result<Vec<RgbImage>> {
        let mut out = Vec::new();
        while let Some(t) = self.inputs.get(&format!("image.{}", out.len())) {
            let i = out.len();
            let dims = t.dims();
            if t.dtype() != DType::U8 || dims.len() != 3 || dims[2] != 3 {
                bail!(
                    "reference input image.{i}: expected u8 [height, width, 3], found {:?} {dims:?}",
                    t.dtype()
                );
            }
            let data = t.flatten_all()?.to_vec1::<u8>()?;
            let img = RgbImage::from_raw(dims[1] as u32, dims[0] as u32, data)
                .with_context(|| format!("reference input image.{i}: bad size"))?;
            out.push(img);
        }
        Ok(out)
    }
}

/// What a model's tap runner gets.
pub struct Context<'a> {
    /// The weight files.
    pub weights: &'a [PathBuf],
    /// The configuration JSON text, if any (`--config`, else the reference's).
    pub config: Option<String>,
    /// The reference file.
    pub reference: &'a Reference,
    /// The images to run on (`--image`, else the stored ones).
    pub images: Vec<RgbImage>,
}

impl Context<'_> {
    /// The weight files as one line, for messages.
    pub fn weight_names(&self) -> String {
        self.weights
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Warns on stderr when the checkpoint holds tensors the network does
    /// not use (other than those `expected` accepts, e.g. buffers): a
    /// checkpoint of another architecture would leave some of its layers out.
    pub fn warn_unused<'n>(
        &self,
        unused: impl IntoIterator<Item = &'n String>,
        expected: impl Fn(&str) -> bool,
        network: &str,
    ) {
        let unused: Vec<&String> = unused.into_iter().filter(|n| !expected(n)).collect();
        if let Some(first) = unused.first() {
            eprintln!(
                "warning: {} checkpoint tensors are not part of {network} (e.g. {first})",
                unused.len()
            );
        }
    }

    /// The images, or an error when the reference stores none.
    pub fn images(&self) -> anyhow::Result<&[RgbImage]> {
        if self.images.is_empty() {
            bail!("the reference stores no input images and none were given with --image");
        }
        Ok(&self.images)
    }
}

/// One row of the report.
#[derive(Debug, Serialize)]
pub struct Row {
    /// Tap name.
    pub tap: String,
    /// `pass`, `FAIL`, `no reference` (tog computed it, the file lacks it) or
    /// `not computed` (the file has it, tog does not produce it).
    pub status: &'static str,
    /// Our shape.
    pub shape: Vec<usize>,
    /// The reference's shape.
    pub reference_shape: Vec<usize>,
    /// Largest |Δ|.
    pub max_abs: Option<f64>,
    /// Mean |Δ|.
    pub mean_abs: Option<f64>,
    /// max |Δ| / max |ref|.
    pub rel: Option<f64>,
    /// Smallest IoU (mask taps).
    pub min_iou: Option<f64>,
    /// The reference's own f32 rounding error for this tap, when it stores
    /// one (the bound widens by twice it).
    pub floor: Option<f64>,
    /// The tier, in words.
    pub tier: String,
    /// Why it failed.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub reason: String,
}

/// The JSON report.
#[derive(Debug, Serialize)]
pub struct ParityReport {
    /// The model checked.
    pub model: String,
    /// The weight files.
    pub weights: Vec<PathBuf>,
    /// The reference file and what produced it.
    pub reference: PathBuf,
    /// The reference's `reference` metadata.
    pub produced_by: Option<String>,
    /// Every tap in the order tog computes them, then reference-only taps.
    pub taps: Vec<Row>,
    /// Taps within their tier.
    pub passed: usize,
    /// Taps outside their tier.
    pub failed: usize,
    /// The first tap outside its tier: where the port diverges.
    pub first_divergence: Option<String>,
    /// Whether every compared tap passed and at least one was compared.
    pub pass: bool,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn row(c: TapComparison, floor: Option<f64>) -> Row {
    Row {
        floor,
        tap: c.name,
        status: if c.pass { "pass" } else { "FAIL" },
        shape: c.shape,
        reference_shape: c.reference_shape,
        max_abs: finite(c.max_abs),
        mean_abs: finite(c.mean_abs),
        rel: finite(c.rel),
        min_iou: c.min_iou,
        tier: c.tier.describe(),
        reason: c.reason,
    }
}

/// Compares our taps with the reference's.
pub fn compare_taps(ours: &Taps, reference: &Reference) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    for tap in ours.iter() {
        match reference.taps.get(&tap.name) {
            Some(r) => {
                let shape = r.dims().to_vec();
                let data = r.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
                let floor = reference.floors.get(&tap.name).copied();
                rows.push(row(
                    compare_with_floor(tap, &shape, &data, floor.unwrap_or(0.0)),
                    floor,
                ));
            }
            None => rows.push(Row {
                tap: tap.name.clone(),
                status: "no reference",
                shape: tap.shape.clone(),
                reference_shape: Vec::new(),
                max_abs: None,
                mean_abs: None,
                rel: None,
                min_iou: None,
                floor: None,
                tier: tap.tier.describe(),
                reason: String::new(),
            }),
        }
    }
    for (name, t) in &reference.taps {
        if ours.get(name).is_none() {
            rows.push(Row {
                tap: name.clone(),
                status: "not computed",
                shape: Vec::new(),
                reference_shape: t.dims().to_vec(),
                max_abs: None,
                mean_abs: None,
                rel: None,
                min_iou: None,
                floor: None,
                tier: String::new(),
                reason: String::new(),
            });
        }
    }
    Ok(rows)
}

fn fmt_opt(v: Option<f64>) -> String {
    match v {
        Some(0.0) => "0".into(),
        Some(x) => format!("{x:.2e}"),
        None => "-".into(),
    }
}

fn fmt_shape(s: &[usize]) -> String {
    if s.is_empty() {
        "-".into()
    } else {
        format!("{s:?}")
    }
}

/// The table `tog parity` prints.
pub fn table(rows: &[Row]) -> String {
    let head = [
        "tap",
        "shape",
        "max |Δ|",
        "mean |Δ|",
        "rel",
        "ref f32 err",
        "tier",
        "result",
    ];
    let cells: Vec<[String; 8]> = rows
        .iter()
        .map(|r| {
            let shape = if r.reference_shape.is_empty() || r.shape == r.reference_shape {
                fmt_shape(if r.shape.is_empty() {
                    &r.reference_shape
                } else {
                    &r.shape
                })
            } else {
                format!(
                    "{} vs ref {}",
                    fmt_shape(&r.shape),
                    fmt_shape(&r.reference_shape)
                )
            };
            let rel = match r.min_iou {
                Some(iou) => format!("IoU {iou:.4}"),
                None => fmt_opt(r.rel),
            };
            [
                r.tap.clone(),
                shape,
                fmt_opt(r.max_abs),
                fmt_opt(r.mean_abs),
                rel,
                fmt_opt(r.floor),
                r.tier.clone(),
                r.status.to_string(),
            ]
        })
        .collect();
    let mut width = head.map(|h| h.chars().count());
    for c in &cells {
        for (w, s) in width.iter_mut().zip(c) {
            *w = (*w).max(s.chars().count());
        }
    }
    let line = |c: &[String]| {
        let mut s = String::new();
        for (i, (cell, w)) in c.iter().zip(width).enumerate() {
            if i > 0 {
                s.push_str("  ");
            }
            s.push_str(cell);
            if i + 1 < c.len() {
                s.push_str(&" ".repeat(w - cell.chars().count()));
            }
        }
        s.push('\n');
        s
    };
    let mut out = line(&head.map(String::from));
    for c in &cells {
        out.push_str(&line(c));
    }
    out
}

/// Runs `tog parity`.
pub fn run(args: ParityArgs) -> anyhow::Result<ExitCode> {
    let reference = Reference::read(&args.reference)?;
    if reference.model != args.model.name() {
        bail!(
            "{} holds taps of `{}`, not `{}`: run `tog parity {} …` or make a `{}` reference",
            args.reference.display(),
            reference.model,
            args.model.name(),
            reference.model,
            args.model.name()
        );
    }
    if let Some(json) = &args.json {
        // checked before the (for real networks, long) run
        let dir = match json.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        if !dir.is_dir() {
            bail!(
                "--json {}: the folder {} does not exist; create it or name another file",
                json.display(),
                dir.display()
            );
        }
    }
    for w in &args.weights {
        if !w.is_file() {
            bail!("weights file {} not found", w.display());
        }
    }
    let config = match &args.config {
        Some(p) => Some(
            std::fs::read_to_string(p)
                .with_context(|| format!("reading the config file {}", p.display()))?,
        ),
        None => reference.metadata.get("config").cloned(),
    };
    let stored = reference.stored_images()?;
    let images = if args.image.is_empty() {
        stored
    } else {
        let mut images = Vec::new();
        for (i, p) in args.image.iter().enumerate() {
            let img = tog_engine::imageio::open_image(p)
                .with_context(|| format!("reading image {}", p.display()))?
                .to_rgb8();
            if let Some(s) = stored.get(i) {
                if s.dimensions() != img.dimensions() || s.as_raw() != img.as_raw() {
                    bail!(
                        "{} is not the image the reference was made from (its input image.{i}, \
                         {}×{}): give the same images, in the same order, or none",
                        p.display(),
                        s.width(),
                        s.height()
                    );
                }
            }
            images.push(img);
        }
        if !stored.is_empty() && stored.len() != images.len() {
            bail!(
                "the reference was made from {} image(s), {} given with --image: give the same images, in the same order, or none",
                stored.len(),
                images.len()
            );
        }
        images
    };
    let ctx = Context {
        weights: &args.weights,
        config,
        reference: &reference,
        images,
    };
    let ours = models::taps(args.model, &ctx)?;
    let rows = compare_taps(&ours, &reference)?;
    let passed = rows.iter().filter(|r| r.status == "pass").count();
    let failed = rows.iter().filter(|r| r.status == "FAIL").count();
    let first_divergence = rows
        .iter()
        .find(|r| r.status == "FAIL")
        .map(|r| r.tap.clone());
    let report = ParityReport {
        model: args.model.name().to_string(),
        weights: args.weights.clone(),
        reference: args.reference.clone(),
        produced_by: reference.metadata.get("reference").cloned(),
        pass: failed == 0 && passed > 0,
        passed,
        failed,
        first_divergence,
        taps: rows,
    };
    out::print(&table(&report.taps))?;
    let unmatched = report.taps.len() - passed - failed;
    let summary = match &report.first_divergence {
        Some(first) => format!(
            "FAIL: {failed} of {} taps outside their tier; the first diverging stage is `{first}`",
            passed + failed
        ),
        None if passed == 0 => "FAIL: no tap could be compared".to_string(),
        None => format!("pass: all {passed} taps within their tier"),
    };
    let summary = if unmatched > 0 {
        format!("{summary} ({unmatched} taps on one side only, listed above)")
    } else {
        summary
    };
    out::print_line(&summary)?;
    if let Some(path) = &args.json {
        write_json(&report, path)?;
    }
    Ok(if report.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_a_column_per_field_and_the_result_last() {
        let rows = vec![
            Row {
                tap: "a".into(),
                status: "pass",
                shape: vec![2],
                reference_shape: vec![2],
                max_abs: Some(1e-6),
                mean_abs: Some(5e-7),
                rel: Some(1e-6),
                min_iou: None,
                floor: Some(2e-6),
                tier: "ENCODER".into(),
                reason: String::new(),
            },
            Row {
                tap: "b".into(),
                status: "no reference",
                shape: vec![3],
                reference_shape: Vec::new(),
                max_abs: None,
                mean_abs: None,
                rel: None,
                min_iou: None,
                floor: None,
                tier: "LAYER".into(),
                reason: String::new(),
            },
        ];
        let t = table(&rows);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(
            lines[0].starts_with("tap") && lines[0].ends_with("result"),
            "{t}"
        );
        assert!(lines[0].contains("ref f32 err"), "{t}");
        assert!(
            lines[1].ends_with("pass") && lines[1].contains("2.00e-6"),
            "{t}"
        );
        assert!(lines[2].ends_with("no reference"), "{t}");
        // the result column starts at the same character in every line
        let col = |line: &str, word: &str| line.find(word).map(|b| line[..b].chars().count());
        assert_eq!(col(lines[1], "pass"), col(lines[0], "result"), "{t}");
    }
}
