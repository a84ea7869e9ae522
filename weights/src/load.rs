//! Building a model from safetensors or PyTorch `.pth` files with a load report.
//!
//! The model's own constructor runs against a recording `VarBuilder` backend:
//! every tensor it asks for is looked up by name and shape. A missing or
//! mis-shaped tensor is recorded (a zero placeholder lets construction go on,
//! so all problems are found in one pass) and turned into an error afterwards;
//! the placeholder model is dropped. Tensors in the files that the model never
//! asked for are listed as unused. A floating-point tensor the model uses
//! that holds NaN or infinity is an error too (named with its file): such a
//! network runs, but its outputs are NaN, which downstream filters turn into
//! silent empty answers (a SAM of NaN weights "finds" no segment).

use crate::error::{Result, WeightsError};
use crate::keymap::KeyMap;
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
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
    /// Used tensors with non-finite values: name, file index, how many values.
    non_finite: Vec<(String, usize, usize)>,
}

/// How many values of `t` are NaN or infinite (0 for integer tensors).
/// Checkpoint tensors are contiguous CPU buffers, scanned in place; anything
/// else is copied out as f32 first.
fn count_non_finite(t: &Tensor) -> candle_core::Result<usize> {
    use candle_core::{CpuStorage, Storage};
    if !t.dtype().is_float() {
        return Ok(0);
    }
    {
        let (storage, layout) = t.storage_and_layout();
        if let (Storage::Cpu(cpu), Some((a, b))) = (&*storage, layout.contiguous_offsets()) {
            let n = match cpu {
                CpuStorage::F32(v) => Some(v[a..b].iter().filter(|x| !x.is_finite()).count()),
                CpuStorage::F16(v) => Some(v[a..b].iter().filter(|x| !x.is_finite()).count()),
                CpuStorage::BF16(v) => Some(v[a..b].iter().filter(|x| !x.is_finite()).count()),
                CpuStorage::F64(v) => Some(v[a..b].iter().filter(|x| !x.is_finite()).count()),
                _ => None,
            };
            if let Some(n) = n {
                return Ok(n);
            }
        }
    }
    let v = t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?;
    Ok(v.iter().filter(|x| !x.is_finite()).count())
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

    /// Records `name` (from file `file`) as used, and whether it holds
    /// non-finite values.
    fn use_tensor(&self, name: &str, file: usize, t: &Tensor) -> candle_core::Result<()> {
        if self.rec().used.contains(name) {
            return Ok(());
        }
        let bad = count_non_finite(t)?;
        let mut rec = self.rec();
        if bad > 0 {
            rec.non_finite.push((name.to_string(), file, bad));
        }
        rec.used.insert(name.to_string());
        Ok(())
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
            Some((f, t)) => {
                self.use_tensor(name, *f, t)?;
                t.to_dtype(dtype)?.to_device(dev)
            }
        }
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        match self.tensors.get(name) {
            Some((f, t)) => {
                self.use_tensor(name, *f, t)?;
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
/// Errors name the missing tensors (with the shape the model wanted) and the
/// mis-shaped ones (with their file and both shapes), the first 12 of them.
pub fn load_safetensors<M>(
    files: &[PathBuf],
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<M>,
) -> Result<(M, LoadReport)> {
    load_checkpoint(files, &KeyMap::identity(), dtype, device, build)
}

/// Whether `path` is a PyTorch pickle checkpoint (by extension: `.pth`, `.pt`,
/// `.bin`, `.ckpt`, `.tar`); everything else is read as safetensors.
fn is_pickle(path: &Path) -> bool {
    matches!(
        path.extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref(),
        Some("pth" | "pt" | "bin" | "ckpt" | "tar")
    )
}

/// Names and shapes of the tensors in a checkpoint file, without reading
/// their data: the safetensors header (8-byte little-endian length, then
/// JSON), or a `.pth`'s pickled tensor records (top level, or under
/// `state_dict` / `model`, as [`read_checkpoint`] looks).
pub fn tensor_shapes(path: &Path) -> Result<Vec<(String, Vec<usize>)>> {
    if is_pickle(path) {
        return Ok(crate::pth::pth_tensor_infos(path)?
            .into_iter()
            .map(|i| (i.name, i.shape))
            .collect());
    }
    safetensors_shapes(path)
}

/// Names and shapes in a safetensors file's header, whatever the file's extension.
pub fn safetensors_shapes(path: &Path) -> Result<Vec<(String, Vec<usize>)>> {
    use std::io::Read;
    let err = |message: String| WeightsError::Read {
        path: path.to_path_buf(),
        message,
    };
    let bad = |m: String| err(format!("not a safetensors file: {m}"));
    let mut f = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .map_err(|e| bad(format!("header length: {e}")))?;
    let len = u64::from_le_bytes(len);
    // The safetensors format caps its header at 100 MB.
    if len > 100_000_000 {
        return Err(bad(format!("header of {len} bytes")));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .map_err(|e| bad(format!("header: {e}")))?;
    let v: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("header JSON: {e}")))?;
    let obj = v
        .as_object()
        .ok_or_else(|| bad("header is not a JSON object".to_string()))?;
    Ok(obj
        .iter()
        .filter(|(k, _)| k.as_str() != "__metadata__")
        .map(|(k, t)| {
            let shape = t["shape"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|d| d.as_u64().map(|d| d as usize))
                        .collect()
                })
                .unwrap_or_default();
            (k.clone(), shape)
        })
        .collect())
}

/// The tensors of one checkpoint file, under their stored names.
///
/// safetensors files are read whole; PyTorch `.pth`/`.pt` zip checkpoints
/// (`torch.save` of a state dict, or of a dict holding one under
/// `state_dict` or `model`) through [`crate::pth`], which keeps integer
/// tensors (`IntStorage`, `LongStorage`, …) that candle's pickle reader
/// skips. Legacy (pre-1.6, non-zip) pickles are not read: re-save them with
/// a current torch.
pub fn read_checkpoint(path: &Path) -> Result<Vec<(String, Tensor)>> {
    let err = |message: String| WeightsError::Read {
        path: path.to_path_buf(),
        message,
    };
    if !is_pickle(path) {
        return Ok(candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .collect());
    }
    let tensors = crate::pth::read_pth(path)?;
    if tensors.is_empty() {
        return Err(err(
            "no tensors found (looked at the top level and under `state_dict` and `model`)".into(),
        ));
    }
    Ok(tensors)
}

/// Reads `files` (safetensors or `.pth`, see [`read_checkpoint`]), renames
/// every tensor with `keys`, builds a model with `build`, and reports what
/// matched (under the renamed names). Errors as [`load_safetensors`], and
/// when two tensors are renamed to one name.
pub fn load_checkpoint<M>(
    files: &[PathBuf],
    keys: &KeyMap,
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<M>,
) -> Result<(M, LoadReport)> {
    load_checkpoint_with(files, keys, dtype, device, build)
}

/// [`load_checkpoint`] with a model constructor that fails with its own
/// error type (a model crate's `new`): the error is kept, typed, as the
/// source of [`WeightsError::Model`] rather than flattened into a string.
pub fn load_checkpoint_with<M, E>(
    files: &[PathBuf],
    keys: &KeyMap,
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> std::result::Result<M, E>,
) -> Result<(M, LoadReport)>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let mut tensors = HashMap::new();
    let mut original: HashMap<String, String> = HashMap::new();
    for (i, f) in files.iter().enumerate() {
        for (name, t) in read_checkpoint(f)? {
            let mapped = keys.apply(&name);
            if let Some(first) = original.insert(mapped.clone(), name.clone()) {
                if tensors.get(&mapped).is_some_and(|(j, _)| *j == i) {
                    return Err(WeightsError::Collision {
                        files: join(files),
                        name: mapped,
                        first,
                        second: name,
                    });
                }
            }
            tensors.insert(mapped, (i, t));
        }
    }
    build_recorded(tensors, files, dtype, device, build)
}

/// Builds a model from tensors already in memory (e.g. zero tensors made from
/// a shapes table), with the same checks and report as [`load_checkpoint`];
/// `label` stands for the file in messages.
pub fn load_tensors<M>(
    tensors: HashMap<String, Tensor>,
    label: &str,
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<M>,
) -> Result<(M, LoadReport)> {
    let tensors = tensors.into_iter().map(|(k, t)| (k, (0, t))).collect();
    build_recorded(tensors, &[PathBuf::from(label)], dtype, device, build)
}

fn build_recorded<M, E>(
    tensors: HashMap<String, (usize, Tensor)>,
    files: &[PathBuf],
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> std::result::Result<M, E>,
) -> Result<(M, LoadReport)>
where
    E: std::error::Error + Send + Sync + 'static,
{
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
        // A checkpoint of another model misses hundreds of tensors: name the first ones.
        const LISTED: usize = 12;
        let more = details.len().saturating_sub(LISTED);
        details.truncate(LISTED);
        if more > 0 {
            details.push(format!(
                "… and {more} more (is this the right checkpoint for this model?)"
            ));
        }
        return Err(WeightsError::Incompatible {
            files: join(files),
            details: details.join("; "),
        });
    }
    let model = built.map_err(|source| WeightsError::Model {
        files: join(files),
        source: Box::new(source),
    })?;
    if !rec.non_finite.is_empty() {
        const LISTED: usize = 6;
        let n = rec.non_finite.len();
        let mut details: Vec<String> = rec
            .non_finite
            .iter()
            .take(LISTED)
            .map(|(name, f, bad)| {
                format!(
                    "tensor {name} in {} has {bad} NaN or infinite value(s)",
                    files[*f].display()
                )
            })
            .collect();
        if n > LISTED {
            details.push(format!("… and {} more tensors", n - LISTED));
        }
        return Err(WeightsError::NonFinite {
            files: join(files),
            details: details.join("; "),
        });
    }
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
