//! `tog parity` through the binary: the run on committed reference taps, and
//! a weight file with one tensor perturbed.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{p, tog};

/// What one `tog parity` run gave: exit status, stdout table, JSON report.
pub struct ParityRun {
    /// Whether it exited 0.
    pub success: bool,
    /// The table and summary.
    pub stdout: String,
    /// stderr.
    pub stderr: String,
    /// The `--json` report (Null when none was written).
    pub report: Value,
}

/// Runs `tog parity MODEL --weights W… --reference REF EXTRA…` with a JSON report.
pub fn parity(model: &str, weights: &[&Path], reference: &Path, extra: &[&str]) -> ParityRun {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("report.json");
    let mut args = vec!["parity", model, "--weights"];
    args.extend(weights.iter().map(|w| p(w)));
    args.extend(["--reference", p(reference), "--json", p(&json)]);
    args.extend(extra);
    let out = tog(&args);
    let report = std::fs::read(&json)
        .ok()
        .map(|b| serde_json::from_slice(&b).unwrap())
        .unwrap_or(Value::Null);
    ParityRun {
        success: out.status.success(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        report,
    }
}

/// Asserts a run passed with every tap compared (none on one side only) and
/// returns the tap names in order.
pub fn assert_all_pass(run: &ParityRun) -> Vec<String> {
    assert!(
        run.success,
        "tog parity failed:\n{}\n{}",
        run.stdout, run.stderr
    );
    let taps = run.report["taps"].as_array().expect("report has taps");
    for t in taps {
        assert_eq!(t["status"], "pass", "tap {}: {t}\n{}", t["tap"], run.stdout);
    }
    assert!(!taps.is_empty());
    taps.iter()
        .map(|t| t["tap"].as_str().unwrap().to_string())
        .collect()
}

/// Asserts a run failed and named `first` as the first diverging tap, with
/// every tap before it passing; returns the stdout.
pub fn assert_diverges_at(run: &ParityRun, first: &str) -> String {
    assert!(!run.success, "tog parity passed:\n{}", run.stdout);
    assert_eq!(
        run.report["first_divergence"], first,
        "{}\n{}",
        run.stdout, run.stderr
    );
    assert!(
        run.stdout
            .contains(&format!("the first diverging stage is `{first}`")),
        "{}",
        run.stdout
    );
    for t in run.report["taps"].as_array().unwrap() {
        if t["tap"] == first {
            break;
        }
        assert_eq!(t["status"], "pass", "tap before {first}: {t}");
    }
    run.stdout.clone()
}

/// A copy of the safetensors file `src` in `dir` with `delta` added to every
/// value of the f32 tensor `tensor` (other tensors and the metadata as they were).
pub fn perturbed(src: &Path, tensor: &str, delta: f32, dir: &Path) -> PathBuf {
    let bytes = std::fs::read(src).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    let mut found = false;
    for (name, view) in st.tensors() {
        let mut data = view.data().to_vec();
        if name == tensor {
            assert_eq!(view.dtype(), safetensors::Dtype::F32, "{tensor} is not f32");
            for c in data.chunks_exact_mut(4) {
                let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]) + delta;
                c.copy_from_slice(&v.to_le_bytes());
            }
            found = true;
        }
        owned.push((name, view.dtype(), view.shape().to_vec(), data));
    }
    assert!(found, "{} has no tensor {tensor}", src.display());
    let views: Vec<(String, safetensors::tensor::TensorView)> = owned
        .iter()
        .map(|(n, d, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    let out = dir.join(src.file_name().unwrap());
    safetensors::serialize_to_file(views, meta.metadata().clone(), &out).unwrap();
    out
}

/// An f32 copy of the safetensors file `src` in `dir` (same name): the
/// tiny checkpoints are stored in f16, and [`perturbed`] shifts f32 tensors.
pub fn f32_copy(src: &Path, dir: &Path) -> PathBuf {
    let tensors = candle_core::safetensors::load(src, &candle_core::Device::Cpu).unwrap();
    let f32s: std::collections::HashMap<String, candle_core::Tensor> = tensors
        .into_iter()
        .map(|(k, v)| (k, v.to_dtype(candle_core::DType::F32).unwrap()))
        .collect();
    let out = dir.join(src.file_name().unwrap());
    candle_core::safetensors::save(&f32s, &out).unwrap();
    out
}

/// The report's row for `tap`.
pub fn row<'a>(run: &'a ParityRun, tap: &str) -> &'a Value {
    run.report["taps"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["tap"] == tap)
        .unwrap_or_else(|| panic!("no tap {tap} in\n{}", run.stdout))
}
