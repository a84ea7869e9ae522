//! `tog viz`: draw a trace's per-stage overlays as PNGs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tog_engine::service::{decode_image, Field, ImageSource, PathPolicy};
use tog_engine::types::Trace;
use tog_engine::viz::write_overlays;

use super::common::read_json;
use crate::GlobalArgs;

/// Arguments of `tog viz`.
#[derive(Debug, clap::Args)]
pub struct VizArgs {
    /// The scene image the trace was computed on.
    #[arg(long)]
    pub image: PathBuf,
    /// Trace JSON (as `tog predict` prints it; a bare trace or an object with a `trace` field).
    #[arg(long)]
    pub trace: PathBuf,
    /// Output directory (created if missing); five PNGs are written into it atomically.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `tog viz`; prints `{"written": [paths]}`.
pub fn run(args: VizArgs, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let v = read_json(&args.trace, "trace")?;
    let v = v.get("trace").cloned().unwrap_or(v);
    let trace: Trace = serde_json::from_value(v)
        .with_context(|| format!("{}: not a pipeline trace", args.trace.display()))?;
    let image = decode_image(
        &PathPolicy::default(),
        Field::Image,
        ImageSource::Path(args.image.clone()),
    )?
    .to_rgb8();
    let written = write_overlays(&args.out, &image, &trace).with_context(|| {
        format!(
            "drawing {} on {}",
            args.trace.display(),
            args.image.display()
        )
    })?;
    let paths: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
    super::out::print_line(&serde_json::json!({ "written": paths }).to_string())?;
    Ok(ExitCode::SUCCESS)
}
