//! `tog pose`: planar grasp + aligned 16-bit depth + intrinsics → 3-D pose JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use serde_json::Value;
use tog_engine::pose::{grasp_pose, DepthMap, Intrinsics};
use tog_engine::types::Grasp;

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
    #[arg(long, default_value_t = 0.001)]
    pub depth_scale: f64,
    /// Base ← camera transform JSON: a 4×4 row-major array, or `{"matrix": [[...], ...]}`.
    #[arg(long)]
    pub base_from_camera: Option<PathBuf>,
    /// Side of the square window the robust (median) depth is taken over.
    #[arg(long, default_value_t = 5)]
    pub window: usize,
}

fn read_json(path: &Path, what: &str) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the {what} file {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", path.display()))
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

fn read_matrix(path: &Path) -> anyhow::Result<[[f64; 4]; 4]> {
    let v = read_json(path, "base-from-camera")?;
    let m = v.get("matrix").cloned().unwrap_or(v);
    serde_json::from_value(m)
        .with_context(|| format!("{}: expected a 4x4 array of numbers", path.display()))
}

fn read_depth(path: &Path, scale: f64) -> anyhow::Result<DepthMap> {
    let img =
        image::open(path).with_context(|| format!("reading the depth image {}", path.display()))?;
    let image::DynamicImage::ImageLuma16(d) = img else {
        bail!(
            "{}: expected a 16-bit grayscale PNG, got {:?}",
            path.display(),
            img.color()
        );
    };
    let (w, h) = d.dimensions();
    DepthMap::new(w as usize, h as usize, d.into_raw(), scale)
        .with_context(|| format!("depth image {}", path.display()))
}

/// Runs `tog pose`.
pub fn run(args: PoseArgs, _global: &GlobalArgs) -> anyhow::Result<ExitCode> {
    let grasp = read_grasp(&args.grasp)?;
    let k: Intrinsics = serde_json::from_value(read_json(&args.intrinsics, "intrinsics")?)
        .with_context(|| {
            format!(
                "{}: expected {{fx, fy, ppx, ppy}}",
                args.intrinsics.display()
            )
        })?;
    let depth = read_depth(&args.depth, args.depth_scale)?;
    let base = args
        .base_from_camera
        .as_deref()
        .map(read_matrix)
        .transpose()?;
    let pose = grasp_pose(&grasp, &depth, &k, base.as_ref(), args.window)
        .with_context(|| format!("grasp from {}", args.grasp.display()))?;
    println!("{}", serde_json::to_string_pretty(&pose)?);
    Ok(ExitCode::SUCCESS)
}
