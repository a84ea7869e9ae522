//! A PyTorch zip-checkpoint reader that keeps every tensor, integers included.
//!
//! candle's pickle reader (`candle_core::pickle`) knows six storage types
//! and skips the others with a `skipping: unsupported storage type …` line
//! on stderr, so an `IntStorage` buffer such as mmrotate's
//! `odm_head.or_conv.indices` never reaches the model. This reader uses
//! candle's unpickler (`candle_core::pickle::Stack`) for `data.pkl` and
//! resolves the tensors itself:
//!
//! - a `torch.save` file is a zip archive `<dir>/data.pkl`,
//!   `<dir>/data/<key>`, `<dir>/byteorder`; each tensor in the pickle is
//!   `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, …)`
//!   (possibly wrapped in `_rebuild_parameter` or `_rebuild_from_type_v2`),
//!   `storage` a persistent id `('storage', torch.<T>Storage, key, location,
//!   numel)` naming the archive entry `data/<key>`;
//! - storages: `Float` (f32), `Double` (f64), `Half` (f16), `BFloat16`
//!   (bf16), `Byte` (u8), `Bool` (u8, 0/1), `Char` (i8, widened to i16: candle
//!   has no i8), `Short` (i16), `Int` (i32), `Long` (i64); any other type
//!   (complex, quantized, 8-bit floats) is left out with a message naming the
//!   tensor and its type;
//! - strides are honoured (a transposed or offset view reads the elements it
//!   names), little-endian archives only;
//! - the zip entries must be stored uncompressed, as `torch.save` writes
//!   them; zip64 archives (checkpoints over 4 GiB) are read.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use candle_core::pickle::{Object, Stack};
use candle_core::{DType, Device, Tensor};

use crate::error::{Result, WeightsError};

/// One tensor record of a `.pth` pickle, before its data is read.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PthTensorInfo {
    /// The state-dict key.
    pub name: String,
    /// The storage class (`FloatStorage`, `IntStorage`, …).
    pub storage: String,
    /// The tensor's shape.
    pub shape: Vec<usize>,
    /// Its strides, in elements.
    pub stride: Vec<usize>,
    /// Its offset into the storage, in elements.
    pub offset: usize,
    /// The archive entry holding the storage (`<dir>/data/<key>`).
    pub entry: String,
}

/// What a storage class is read as: the element size in the file, and the
/// candle dtype it becomes (`None`: not supported).
fn storage_kind(class: &str) -> Option<(usize, DType)> {
    Some(match class {
        "FloatStorage" => (4, DType::F32),
        "DoubleStorage" => (8, DType::F64),
        "HalfStorage" => (2, DType::F16),
        "BFloat16Storage" => (2, DType::BF16),
        "ByteStorage" | "BoolStorage" => (1, DType::U8),
        "CharStorage" => (1, DType::I16),
        "ShortStorage" => (2, DType::I16),
        "IntStorage" => (4, DType::I32),
        "LongStorage" => (8, DType::I64),
        _ => return None,
    })
}

/// An entry of the archive's central directory.
#[derive(Clone, Copy, Debug)]
struct ZipEntry {
    method: u16,
    size: u64,
    local_header: u64,
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// The archive: its file and its entries by name.
struct Zip {
    file: BufReader<File>,
    entries: HashMap<String, ZipEntry>,
    names: Vec<String>,
}

impl Zip {
    fn open(path: &Path) -> std::result::Result<Self, String> {
        let mut file = File::open(path).map_err(|e| e.to_string())?;
        let len = file.metadata().map_err(|e| e.to_string())?.len();
        // End of central directory: 22 bytes plus a comment of up to 64 KiB.
        let tail_len = len.min(22 + 65_535);
        let mut tail = vec![0u8; tail_len as usize];
        file.seek(SeekFrom::Start(len - tail_len))
            .and_then(|_| file.read_exact(&mut tail))
            .map_err(|e| e.to_string())?;
        let eocd = (0..tail.len().saturating_sub(21))
            .rev()
            .find(|&i| le32(&tail, i) == 0x0605_4b50)
            .ok_or("not a zip archive (no end-of-central-directory record)")?;
        let mut count = u64::from(le16(&tail, eocd + 10));
        let mut cd_size = u64::from(le32(&tail, eocd + 12));
        let mut cd_offset = u64::from(le32(&tail, eocd + 16));
        if count == 0xffff || cd_size == 0xffff_ffff || cd_offset == 0xffff_ffff {
            // zip64: a locator just before the end record points at the zip64 end record.
            let loc = eocd
                .checked_sub(20)
                .filter(|&l| le32(&tail, l) == 0x0706_4b50)
                .ok_or("zip64 archive without its end-of-central-directory locator")?;
            let at = le64(&tail, loc + 8);
            let mut rec = [0u8; 56];
            file.seek(SeekFrom::Start(at))
                .and_then(|_| file.read_exact(&mut rec))
                .map_err(|e| e.to_string())?;
            if le32(&rec, 0) != 0x0606_4b50 {
                return Err("bad zip64 end-of-central-directory record".into());
            }
            count = le64(&rec, 32);
            cd_size = le64(&rec, 40);
            cd_offset = le64(&rec, 48);
        }
        if cd_offset.saturating_add(cd_size) > len {
            return Err("the central directory lies outside the file (truncated?)".into());
        }
        let mut cd = vec![0u8; cd_size as usize];
        file.seek(SeekFrom::Start(cd_offset))
            .and_then(|_| file.read_exact(&mut cd))
            .map_err(|e| e.to_string())?;
        let mut entries = HashMap::new();
        let mut names = Vec::new();
        let mut p = 0usize;
        for _ in 0..count {
            if p + 46 > cd.len() || le32(&cd, p) != 0x0201_4b50 {
                return Err("corrupt zip central directory".into());
            }
            let method = le16(&cd, p + 10);
            let mut size = u64::from(le32(&cd, p + 20));
            let n = usize::from(le16(&cd, p + 28));
            let e = usize::from(le16(&cd, p + 30));
            let c = usize::from(le16(&cd, p + 32));
            let mut local_header = u64::from(le32(&cd, p + 42));
            if p + 46 + n + e + c > cd.len() {
                return Err("corrupt zip central directory".into());
            }
            let name = String::from_utf8_lossy(&cd[p + 46..p + 46 + n]).into_owned();
            // The zip64 extra field holds, in order, the 64-bit values of the
            // fields that are 0xffffffff above (uncompressed, compressed size, offset).
            let extra = &cd[p + 46 + n..p + 46 + n + e];
            let mut q = 0usize;
            while q + 4 <= extra.len() {
                let (id, len) = (le16(extra, q), usize::from(le16(extra, q + 2)));
                let body = &extra[(q + 4).min(extra.len())..(q + 4 + len).min(extra.len())];
                if id == 0x0001 {
                    let mut r = 0usize;
                    let mut next = |v: &mut u64| {
                        if *v == 0xffff_ffff && r + 8 <= body.len() {
                            *v = le64(body, r);
                            r += 8;
                        }
                    };
                    let mut compressed = u64::from(le32(&cd, p + 20));
                    next(&mut size);
                    next(&mut compressed);
                    next(&mut local_header);
                }
                q += 4 + len;
            }
            entries.insert(
                name.clone(),
                ZipEntry {
                    method,
                    size,
                    local_header,
                },
            );
            names.push(name);
            p += 46 + n + e + c;
        }
        Ok(Self {
            file: BufReader::new(file),
            entries,
            names,
        })
    }

    /// `len` bytes of entry `name` from byte `start` of its data.
    fn read(&mut self, name: &str, start: u64, len: u64) -> std::result::Result<Vec<u8>, String> {
        let e = *self
            .entries
            .get(name)
            .ok_or_else(|| format!("no archive entry {name}"))?;
        if e.method != 0 {
            return Err(format!(
                "archive entry {name} is compressed (method {}); torch.save writes stored entries: \
                 re-save the checkpoint with torch.save or convert it to safetensors",
                e.method
            ));
        }
        if start.saturating_add(len) > e.size {
            return Err(format!(
                "archive entry {name} holds {} bytes, the tensor needs bytes {start}..{}",
                e.size,
                start + len
            ));
        }
        let mut head = [0u8; 30];
        self.file
            .seek(SeekFrom::Start(e.local_header))
            .and_then(|_| self.file.read_exact(&mut head))
            .map_err(|err| format!("{name}: {err}"))?;
        if le32(&head, 0) != 0x0403_4b50 {
            return Err(format!("{name}: bad local zip header"));
        }
        let data = e.local_header + 30 + u64::from(le16(&head, 26)) + u64::from(le16(&head, 28));
        let mut out = vec![0u8; len as usize];
        self.file
            .seek(SeekFrom::Start(data + start))
            .and_then(|_| self.file.read_exact(&mut out))
            .map_err(|err| format!("{name}: {err}"))?;
        Ok(out)
    }

    fn read_all(&mut self, name: &str) -> std::result::Result<Vec<u8>, String> {
        let size = self
            .entries
            .get(name)
            .map(|e| e.size)
            .ok_or_else(|| format!("no archive entry {name}"))?;
        self.read(name, 0, size)
    }
}

fn class_of(o: &Object) -> Option<(&str, &str)> {
    match o {
        Object::Class {
            module_name,
            class_name,
        } => Some((module_name, class_name)),
        _ => None,
    }
}

fn as_usize(o: &Object) -> Option<usize> {
    match o {
        Object::Int(v) => usize::try_from(*v).ok(),
        Object::Long(v) => usize::try_from(*v).ok(),
        _ => None,
    }
}

fn usizes(o: &Object) -> Option<Vec<usize>> {
    match o {
        Object::Tuple(v) | Object::List(v) => v.iter().map(as_usize).collect(),
        _ => None,
    }
}

/// The `_rebuild_tensor_v2` arguments of a pickled tensor, unwrapping
/// `_rebuild_parameter` and `_rebuild_from_type_v2`; `None` when `o` is not a tensor.
fn rebuild_args(o: &Object) -> Option<&[Object]> {
    let Object::Reduce { callable, args } = o else {
        return None;
    };
    let Object::Tuple(args) = &**args else {
        return None;
    };
    match class_of(callable)? {
        ("torch._utils", "_rebuild_tensor_v2") => Some(args),
        ("torch._utils", "_rebuild_parameter") => rebuild_args(args.first()?),
        // _rebuild_from_type_v2(func, new_type, args, state): func(*args).
        ("torch._tensor", "_rebuild_from_type_v2") => {
            let (func, inner) = (args.first()?, args.get(2)?);
            if class_of(func)? != ("torch._utils", "_rebuild_tensor_v2") {
                return None;
            }
            match inner {
                Object::Tuple(a) => Some(a),
                _ => None,
            }
        }
        _ => None,
    }
}

/// A tensor record, `Ok(None)` when `o` is not a tensor, `Err` (a message)
/// when it is one this reader cannot describe.
fn tensor_info(
    name: &str,
    o: &Object,
    dir: &str,
) -> std::result::Result<Option<PthTensorInfo>, String> {
    let Some(args) = rebuild_args(o) else {
        return Ok(None);
    };
    let bad = || format!("tensor {name}: unexpected pickle layout");
    let Some(Object::PersistentLoad(pid)) = args.first() else {
        return Err(bad());
    };
    let Object::Tuple(pid) = &**pid else {
        return Err(bad());
    };
    // ('storage', torch.<T>Storage, key, location, numel)
    let storage = pid.get(1).and_then(class_of).map(|(_, c)| c.to_string());
    let key = match pid.get(2) {
        Some(Object::Unicode(k)) => k.clone(),
        _ => return Err(bad()),
    };
    let storage = storage.ok_or_else(bad)?;
    let offset = args.get(1).and_then(as_usize).ok_or_else(bad)?;
    let shape = args.get(2).and_then(usizes).ok_or_else(bad)?;
    let stride = args.get(3).and_then(usizes).ok_or_else(bad)?;
    if shape.len() != stride.len() {
        return Err(bad());
    }
    Ok(Some(PthTensorInfo {
        name: name.to_string(),
        storage,
        shape,
        stride,
        offset,
        entry: format!("{dir}/data/{key}"),
    }))
}

/// A parsed checkpoint: the archive and the tensor records of its state dict.
struct Checkpoint {
    zip: Zip,
    infos: Vec<PthTensorInfo>,
}

fn open(path: &Path) -> Result<Checkpoint> {
    let err = |message: String| WeightsError::Read {
        path: path.to_path_buf(),
        message,
    };
    let not_zip = |e: String| {
        err(format!(
            "not a PyTorch zip checkpoint ({e}); save it with torch.save(model.state_dict(), path) \
             or convert it to safetensors (pre-1.6 legacy pickles are not read)"
        ))
    };
    let mut zip = Zip::open(path).map_err(not_zip)?;
    let pkl = zip
        .names
        .iter()
        .find(|n| n.ends_with("data.pkl"))
        .cloned()
        .ok_or_else(|| not_zip("no data.pkl in the archive".into()))?;
    let dir = pkl
        .trim_end_matches("data.pkl")
        .trim_end_matches('/')
        .to_string();
    if let Some(order) = zip
        .names
        .iter()
        .find(|n| n.ends_with("byteorder") && n.starts_with(&dir))
        .cloned()
    {
        let b = zip.read_all(&order).map_err(err)?;
        if b != b"little" {
            return Err(err(format!(
                "byte order `{}`: only little-endian checkpoints are read",
                String::from_utf8_lossy(&b)
            )));
        }
    }
    let bytes = zip.read_all(&pkl).map_err(err)?;
    let mut stack = Stack::empty();
    stack
        .read_loop(&mut std::io::Cursor::new(bytes))
        .map_err(|e| err(format!("reading {pkl}: {e}")))?;
    let obj = stack
        .finalize()
        .map_err(|e| err(format!("reading {pkl}: {e}")))?;
    // A TorchScript archive pickles the module; its state is the argument.
    let obj = match obj {
        Object::Build { callable, args } => match *callable {
            Object::Reduce { callable, .. }
                if class_of(&callable) == Some(("__torch__", "Module")) =>
            {
                *args
            }
            other => Object::Build {
                callable: Box::new(other),
                args,
            },
        },
        o => o,
    };
    // The state dict: the top level, or under `state_dict` / `model`
    // (mmcv's and many trainers' checkpoints), whichever holds tensors.
    let mut infos = Vec::new();
    let mut candidates: Vec<&Object> = vec![&obj];
    if let Object::Dict(kv) = &obj {
        for key in ["state_dict", "model"] {
            if let Some((_, v)) = kv
                .iter()
                .find(|(k, _)| matches!(k, Object::Unicode(s) if s == key))
            {
                candidates.push(v);
            }
        }
    }
    for cand in candidates {
        let Object::Dict(kv) = cand else { continue };
        for (k, v) in kv {
            let Object::Unicode(name) = k else { continue };
            match tensor_info(name, v, &dir) {
                Ok(Some(info)) => infos.push(info),
                Ok(None) => {}
                Err(m) => eprintln!("tog-weights: {}: {m}; left out", path.display()),
            }
        }
        if !infos.is_empty() {
            break;
        }
    }
    Ok(Checkpoint { zip, infos })
}

/// The tensor records of a `.pth` checkpoint's state dict (top level, or under
/// `state_dict` / `model`), without reading their data; every storage type.
pub fn pth_tensor_infos(path: &Path) -> Result<Vec<PthTensorInfo>> {
    Ok(open(path)?.infos)
}

/// Reads one tensor's elements (`elem` bytes each) following its strides.
fn read_tensor(
    zip: &mut Zip,
    info: &PthTensorInfo,
    elem: usize,
) -> std::result::Result<Vec<u8>, String> {
    let numel: usize = info.shape.iter().product();
    if numel == 0 {
        return Ok(Vec::new());
    }
    // Contiguous (row-major) strides: one read of the span.
    let mut contiguous = true;
    let mut expect = 1usize;
    for (&d, &s) in info.shape.iter().zip(&info.stride).rev() {
        if d != 1 && s != expect {
            contiguous = false;
        }
        expect *= d;
    }
    let e = elem as u64;
    if contiguous {
        return zip.read(&info.entry, info.offset as u64 * e, numel as u64 * e);
    }
    let span = 1 + info
        .shape
        .iter()
        .zip(&info.stride)
        .map(|(&d, &s)| (d - 1) * s)
        .sum::<usize>();
    let raw = zip.read(&info.entry, info.offset as u64 * e, span as u64 * e)?;
    let mut out = Vec::with_capacity(numel * elem);
    let mut idx = vec![0usize; info.shape.len()];
    for _ in 0..numel {
        let at: usize = idx.iter().zip(&info.stride).map(|(i, s)| i * s).sum();
        out.extend_from_slice(&raw[at * elem..(at + 1) * elem]);
        for k in (0..idx.len()).rev() {
            idx[k] += 1;
            if idx[k] < info.shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    Ok(out)
}

/// Every tensor of a `.pth` checkpoint (see the module docs for the storage
/// types), on the CPU, under its state-dict name. Tensors of an unsupported
/// storage type are left out with a message on stderr naming them.
pub fn read_pth(path: &Path) -> Result<Vec<(String, Tensor)>> {
    let err = |message: String| WeightsError::Read {
        path: PathBuf::from(path),
        message,
    };
    let Checkpoint { mut zip, infos } = open(path)?;
    let mut out = Vec::with_capacity(infos.len());
    for info in infos {
        let Some((elem, dtype)) = storage_kind(&info.storage) else {
            eprintln!(
                "tog-weights: {}: tensor {} has storage type {}, which tog does not read; left out",
                path.display(),
                info.name,
                info.storage
            );
            continue;
        };
        let mut bytes = read_tensor(&mut zip, &info, elem)
            .map_err(|m| err(format!("tensor {}: {m}", info.name)))?;
        match info.storage.as_str() {
            // int8 → i16 (candle has no i8), bool stays one byte (0/1).
            "CharStorage" => {
                bytes = bytes
                    .iter()
                    .flat_map(|&b| i16::from(b as i8).to_le_bytes())
                    .collect();
            }
            "BoolStorage" => bytes.iter_mut().for_each(|b| *b = u8::from(*b != 0)),
            _ => {}
        }
        let t = Tensor::from_raw_buffer(&bytes, dtype, &info.shape, &Device::Cpu)
            .map_err(|e| err(format!("tensor {}: {e}", info.name)))?;
        out.push((info.name, t));
    }
    Ok(out)
}
