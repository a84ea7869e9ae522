//! Building a model from safetensors files with a load report.
//!
//! The model's own constructor runs against a recording `VarBuilder` backend:
//! every tensor it asks for is looked up by name and shape. A missing or
//! mis-shaped tensor is recorded (a zero placeholder lets construction go on,
//! so all problems are found in one pass) and turned into an error afterwards;
//! the placeholder model is dropped. Tensors in the files that the model never
//! asked for are listed as unused.

use crate::error::{Result, WeightsError};
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// A tensor whose stored shape differs from the model's.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mismatch {
    /// Tensor name.
    pub name: String,
    /// File holding it.
    pub file: PathBuf,
    /// Shape the model expects.
    pub expected: Vec<usize>,
    /// Shape in the file.
    pub found: Vec<usize>,
}

/// What a successful load matched.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// The files read.
    pub files: Vec<PathBuf>,
    /// Tensors the model loaded.
    pub used: BTreeSet<String>,
    /// Tensors in the files the model did not ask for (e.g. `position_ids` buffers).
    pub unused: BTreeSet<String>,
}

#[derive(Default)]
struct Record {
    used: BTreeSet<String>,
    missing: Vec<(String, Vec<usize>)>,
    mismatched: Vec<Mismatch>,
}

struct Recording {
    tensors: HashMap<String, (usize, Tensor)>,
    files: Vec<PathBuf>,
    record: Arc<Mutex<Record>>,
}

impl Recording {
    fn rec(&self) -> std::sync::MutexGuard<'_, Record> {
        self.record.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl SimpleBackend for Recording {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        match self.tensors.get(name) {
            None => {
                self.rec()
                    .missing
                    .push((name.to_string(), s.dims().to_vec()));
                Tensor::zeros(s, dtype, dev)
            }
            Some((f, t)) if t.shape() != &s => {
                self.rec().mismatched.push(Mismatch {
                    name: name.to_string(),
                    file: self.files[*f].clone(),
                    expected: s.dims().to_vec(),
                    found: t.dims().to_vec(),
                });
                Tensor::zeros(s, dtype, dev)
            }
            Some((_, t)) => {
                self.rec().used.insert(name.to_string());
                t.to_dtype(dtype)?.to_device(dev)
            }
        }
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        match self.tensors.get(name) {
            Some((_, t)) => {
                self.rec().used.insert(name.to_string());
                t.to_dtype(dtype)?.to_device(dev)
            }
            None => {
                self.rec().missing.push((name.to_string(), Vec::new()));
                Err(candle_core::Error::CannotFindTensor {
                    path: name.to_string(),
                })
            }
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}

fn join(files: &[PathBuf]) -> String {
    files
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Reads `files` (safetensors), builds a model with `build`, and reports what matched.
///
/// Errors name every missing tensor (with the shape the model wanted) and
/// every mis-shaped tensor (with its file and both shapes).
pub fn load_safetensors<M>(
    files: &[PathBuf],
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<M>,
) -> Result<(M, LoadReport)> {
    let mut tensors = HashMap::new();
    for (i, f) in files.iter().enumerate() {
        let loaded =
            candle_core::safetensors::load(f, &Device::Cpu).map_err(|e| WeightsError::Read {
                path: f.clone(),
                message: e.to_string(),
            })?;
        for (name, t) in loaded {
            tensors.insert(name, (i, t));
        }
    }
    let names: BTreeSet<String> = tensors.keys().cloned().collect();
    let record = Arc::new(Mutex::new(Record::default()));
    let backend = Recording {
        tensors,
        files: files.to_vec(),
        record: record.clone(),
    };
    let vb = VarBuilder::from_backend(Box::new(backend), dtype, device.clone());
    let built = build(vb);
    let rec = std::mem::take(&mut *record.lock().unwrap_or_else(|p| p.into_inner()));
    if !rec.missing.is_empty() || !rec.mismatched.is_empty() {
        let mut details: Vec<String> = rec
            .missing
            .iter()
            .map(|(n, s)| format!("missing tensor {n} (model expects shape {s:?})"))
            .collect();
        details.extend(rec.mismatched.iter().map(|m| {
            format!(
                "tensor {} in {} has shape {:?}, model expects {:?}",
                m.name,
                m.file.display(),
                m.found,
                m.expected
            )
        }));
        return Err(WeightsError::Incompatible {
            files: join(files),
            details: details.join("; "),
        });
    }
    let model = built.map_err(|source| WeightsError::Model {
        files: join(files),
        source,
    })?;
    let unused = names.difference(&rec.used).cloned().collect();
    Ok((
        model,
        LoadReport {
            files: files.to_vec(),
            used: rec.used,
            unused,
        },
    ))
}
