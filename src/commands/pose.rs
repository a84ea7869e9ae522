//! `tog pose`: planar grasp + aligned 16-bit depth + intrinsics → 3-D pose JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde_json::Value;
use tog_engine::types::Grasp;

use tog_engine::service::{
    self, DepthSource, PathPolicy, DEFAULT_DEPTH_SCALE, DEFAULT_DEPTH_WINDOW,
};

use super::common::{print_json, read_json};
use crate::GlobalArgs;

/// Arguments of `tog pose`.
#[derive(Debug, clap::Args)]
pub struct PoseArgs {
    /// Grasp JSON: `{cx, cy, w, h, theta_rad, score}`, or any object with such a `grasp` field (e.g. a trace).
    #[arg(long)]
    pub grasp: PathBuf,
    /// Depth image aligned to the colour image: 16-bit grayscale PNG, 0 = no measurement.
    #[arg(long)]
    pub depth: PathBuf,
    /// Colour intrinsics JSON: `{fx, fy, ppx, ppy}` in pixels.
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// Metres per depth unit (RealSense D400 default).
    #[arg(long, default_value_t = DEFAULT_DEPTH_SCALE)]
    pub depth_scale: f64,
    /// Base ← camera transform JSON: a 4×4 row-major array, or `{"matrix": [[...], ...]}`.
    #[arg(long)]
    pub base_from_camera: Option<PathBuf>,
    /// Side of the square window the robust (median) depth is taken over
    /// (`--depth-window`, as in `tog predict`; `--window` is the old name).
    #[arg(long = "depth-window", visible_alias = "window", default_value_t = DEFAULT_DEPTH_WINDOW)]
    pub window: usize,
}

/// Reads a grasp from a bare grasp object or an object with a `grasp` field.
fn read_grasp(path: &Path) -> anyhow::Result<Grasp> {
    let v = read_json(path, "grasp")?;
    let g = match v.get("grasp") {
        Some(Value::Null) => bail!(
            "{}: `grasp` is null (the pipeline found no grasp)",
            path.display()
        ),
        Some(inner) => inner.clone(),
        None => v,
    };
    serde_json::from_value(g).with_context(|| {
        format!(
            "{}: expected a grasp {{cx, cy, w, h, theta_rad, score}}",
            path.display()
        )
    })
}

/// Runs `tog pose`.
pub fn run(args: PoseArgs, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let grasp = read_grasp(&args.grasp)?;
    let files = PathPolicy::default();
    let mut source = DepthSource::from_files(
        &files,
        &args.depth,
        &args.intrinsics,
        args.base_from_camera.as_deref(),
    )?;
    source.scale = args.depth_scale;
    source.window = args.window;
    let depth = service::read_depth(&files, source, None)?;
    let pose = depth
        .pose(&grasp)
        .with_context(|| format!("grasp from {}", args.grasp.display()))?;
    print_json(&pose)?;
    Ok(ExitCode::SUCCESS)
}
