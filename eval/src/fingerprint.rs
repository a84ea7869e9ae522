//! What determines a run's predictions, recorded in its directory
//! (`fingerprint.json`), so that a resumed run, a merge of shards and a
//! report never mix records made with different settings.
//!
//! A fingerprint is a flat map of named fields (`tog_version`,
//! `pipeline`, `stages.recognizer`, `config.segmenter.amg.points_per_side`,
//! `weights.sam`, `annotations.sha256`, `shard`, …) to JSON values, compared
//! field by field ([`Fingerprint::diff`]) so that a refusal can name every
//! field that differs. Nested JSON objects are flattened into dotted names
//! ([`Fingerprint::set_flattened`]); arrays stay whole.
//!
//! Files enter a fingerprint by content, not by path: a string of a
//! configuration that names an existing file becomes `"<file name>
//! sha256:<hex>"` ([`Digester::describe_files`]), so that shards run from
//! other directories or machines agree while an edited configuration file
//! or a replaced checkpoint does not. Absolute paths are kept apart in
//! [`Fingerprint::paths`], for people, and never compared.
//!
//! Hashing a 1.2 GB checkpoint on every resume would be slow, so the
//! digests a run computed are cached in its fingerprint
//! ([`Fingerprint::file_digests`]) keyed by (canonical path, size,
//! modification time): a resume re-hashes only files that changed on disk
//! (or were touched). The cache is a speed-up only; it is never compared.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::{EvalError, Result};

/// The file name of a run directory's fingerprint.
pub const FINGERPRINT_FILE: &str = "fingerprint.json";

/// The `format` a fingerprint of this version of tog-eval writes.
pub const FORMAT: &str = "tog-eval-fingerprint/1";

/// The settings a run's predictions depend on (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// [`FORMAT`].
    pub format: String,
    /// The compared fields: dotted name → value.
    pub fields: BTreeMap<String, Value>,
    /// Absolute paths of the inputs (knowledge base, annotation file,
    /// configuration files), for people; not compared.
    #[serde(default)]
    pub paths: BTreeMap<String, String>,
    /// Digest cache of the files hashed for this fingerprint; not compared.
    #[serde(default)]
    pub file_digests: Vec<FileDigest>,
}

impl Default for Fingerprint {
    fn default() -> Self {
        Fingerprint {
            format: FORMAT.to_string(),
            fields: BTreeMap::new(),
            paths: BTreeMap::new(),
            file_digests: Vec::new(),
        }
    }
}

/// One cached file digest: valid while the file keeps its size and
/// modification time.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    /// The canonical path.
    pub path: PathBuf,
    /// Size in bytes.
    pub size: u64,
    /// Modification time: seconds since the Unix epoch …
    pub mtime_s: u64,
    /// … and nanoseconds.
    pub mtime_ns: u32,
    /// SHA-256 of the content (lower-case hex).
    pub sha256: String,
}

/// One field that differs between two fingerprints.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDiff {
    /// The field's dotted name.
    pub field: String,
    /// Its value in the old (recorded) fingerprint; `None`: absent.
    pub old: Option<Value>,
    /// Its value in the new one; `None`: absent.
    pub new: Option<Value>,
}

/// `v` as one short line (strings without quotes; long values cut in the middle).
pub fn short_value(v: Option<&Value>) -> String {
    const MAX: usize = 72;
    let s = match v {
        None => return "(not recorded)".to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
    };
    let chars: Vec<char> = s.chars().collect();
    if chars.len() <= MAX {
        return s;
    }
    let head: String = chars[..MAX / 2].iter().collect();
    let tail: String = chars[chars.len() - MAX / 2 + 4..].iter().collect();
    format!("{head}…{tail}")
}

impl std::fmt::Display for FieldDiff {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} → {}",
            self.field,
            short_value(self.old.as_ref()),
            short_value(self.new.as_ref())
        )
    }
}

/// Lists `diffs` one per line, indented (for an error message).
pub fn describe_diffs(diffs: &[FieldDiff]) -> String {
    diffs
        .iter()
        .map(|d| format!("  {d}"))
        .collect::<Vec<_>>()
        .join("\n")
}

impl Fingerprint {
    /// An empty fingerprint of the current [`FORMAT`].
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets field `name`.
    pub fn set(&mut self, name: impl Into<String>, value: impl Into<Value>) {
        self.fields.insert(name.into(), value.into());
    }

    /// Field `name`, when recorded.
    pub fn get(&self, name: &str) -> Option<&Value> {
        self.fields.get(name)
    }

    /// Field `name` as a string, when it is one.
    pub fn get_str(&self, name: &str) -> Option<&str> {
        self.get(name).and_then(Value::as_str)
    }

    /// Sets `prefix.a.b…` for every leaf of `value` (objects are flattened,
    /// arrays and scalars are leaves; an empty object is a leaf `{}`).
    pub fn set_flattened(&mut self, prefix: &str, value: &Value) {
        match value {
            Value::Object(m) if !m.is_empty() => {
                for (k, v) in m {
                    self.set_flattened(&format!("{prefix}.{k}"), v);
                }
            }
            v => self.set(prefix, v.clone()),
        }
    }

    /// The fields that differ from `new` (`self` is the old one), leaving
    /// out fields for which `skip` holds: what ran first (`run`, `pipeline`,
    /// `config.preset`, `stages.*`), then the others in name order.
    pub fn diff(&self, new: &Fingerprint, skip: &dyn Fn(&str) -> bool) -> Vec<FieldDiff> {
        let mut names: Vec<&String> = self.fields.keys().chain(new.fields.keys()).collect();
        let rank = |n: &str| match n {
            "run" | "pipeline" | "config.preset" => 0,
            n if n.starts_with("stages.") => 1,
            _ => 2,
        };
        names.sort_by(|a, b| rank(a).cmp(&rank(b)).then(a.cmp(b)));
        names.dedup();
        names
            .into_iter()
            .filter(|n| !skip(n))
            .filter_map(|n| {
                let (a, b) = (self.fields.get(n), new.fields.get(n));
                (a != b).then(|| FieldDiff {
                    field: n.clone(),
                    old: a.cloned(),
                    new: b.cloned(),
                })
            })
            .collect()
    }

    /// [`Fingerprint::diff`] restricted to the fields `new` has: what a
    /// partly built fingerprint can already tell.
    pub fn diff_known(&self, new: &Fingerprint) -> Vec<FieldDiff> {
        self.diff(new, &|n| !new.fields.contains_key(n))
    }

    /// Reads `dir/fingerprint.json`; `None` when the directory has none.
    pub fn read(dir: &Path) -> Result<Option<Fingerprint>> {
        let path = dir.join(FINGERPRINT_FILE);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(EvalError::io(&path, e)),
        };
        let fp: Fingerprint = serde_json::from_slice(&bytes).map_err(|e| EvalError::Json {
            path: path.clone(),
            message: format!(
                "{e} (not a fingerprint tog eval writes; move the file away or run with --restart)"
            ),
        })?;
        if fp.format != FORMAT {
            return Err(EvalError::Input(format!(
                "{}: fingerprint format {:?}, this tog reads {FORMAT:?}; use another --out, or --restart to discard the run",
                path.display(),
                fp.format
            )));
        }
        Ok(Some(fp))
    }

    /// The pretty JSON (with a trailing newline) to write as `fingerprint.json`.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s.into_bytes()
    }
}

/// Computes file digests, reusing a cache of earlier ones (see the module
/// docs); the hashing itself is the caller's (`hash(path)` → hex SHA-256).
pub struct Digester<'a> {
    cache: Vec<FileDigest>,
    used: Vec<FileDigest>,
    paths: BTreeMap<String, String>,
    hash: &'a dyn Fn(&Path) -> std::io::Result<String>,
}

impl std::fmt::Debug for Digester<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Digester")
            .field("cache", &self.cache.len())
            .field("used", &self.used.len())
            .finish()
    }
}

fn mtime(meta: &std::fs::Metadata) -> (u64, u32) {
    meta.modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or((0, 0), |d| (d.as_secs(), d.subsec_nanos()))
}

impl<'a> Digester<'a> {
    /// A digester with the cache `cache` (an old fingerprint's `file_digests`).
    pub fn new(cache: Vec<FileDigest>, hash: &'a dyn Fn(&Path) -> std::io::Result<String>) -> Self {
        Digester {
            cache,
            used: Vec::new(),
            paths: BTreeMap::new(),
            hash,
        }
    }

    /// The SHA-256 of `path`'s content (cached by canonical path, size and mtime).
    pub fn sha256(&mut self, path: &Path) -> Result<String> {
        let canon = path.canonicalize().map_err(|e| EvalError::io(path, e))?;
        let meta = std::fs::metadata(&canon).map_err(|e| EvalError::io(path, e))?;
        let (mtime_s, mtime_ns) = mtime(&meta);
        let hit = |d: &&FileDigest| {
            d.path == canon
                && d.size == meta.len()
                && d.mtime_s == mtime_s
                && d.mtime_ns == mtime_ns
        };
        if let Some(d) = self.used.iter().find(hit) {
            return Ok(d.sha256.clone());
        }
        let sha256 = match self.cache.iter().find(hit) {
            Some(d) => d.sha256.clone(),
            None => (self.hash)(&canon).map_err(|e| EvalError::io(path, e))?,
        };
        self.used.push(FileDigest {
            path: canon,
            size: meta.len(),
            mtime_s,
            mtime_ns,
            sha256: sha256.clone(),
        });
        Ok(sha256)
    }

    /// `"<file name> sha256:<hex>"` of `path`, remembering its path under `what`.
    pub fn file_value(&mut self, what: &str, path: &Path) -> Result<String> {
        let sha = self.sha256(path)?;
        let shown = path
            .canonicalize()
            .unwrap_or_else(|_| path.to_path_buf())
            .display()
            .to_string();
        self.paths.insert(what.to_string(), shown);
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Ok(format!("{name} sha256:{sha}"))
    }

    /// `value` with every string that names an existing file (and looks like
    /// a path: it has a `/` or a `.`) replaced by its [`Digester::file_value`];
    /// `what` names the value in [`Fingerprint::paths`].
    pub fn describe_files(&mut self, what: &str, value: &Value) -> Result<Value> {
        Ok(match value {
            Value::String(s) if (s.contains('/') || s.contains('.')) && Path::new(s).is_file() => {
                Value::String(self.file_value(what, Path::new(s))?)
            }
            Value::Object(m) => {
                let mut out = serde_json::Map::new();
                for (k, v) in m {
                    out.insert(k.clone(), self.describe_files(&format!("{what}.{k}"), v)?);
                }
                Value::Object(out)
            }
            Value::Array(a) => Value::Array(
                a.iter()
                    .enumerate()
                    .map(|(i, v)| self.describe_files(&format!("{what}[{i}]"), v))
                    .collect::<Result<_>>()?,
            ),
            v => v.clone(),
        })
    }

    /// Moves the digests computed (the new cache) and the paths seen into `fp`.
    pub fn finish(self, fp: &mut Fingerprint) {
        fp.file_digests = self.used;
        fp.paths.extend(self.paths);
    }
}

/// Whether a run directory holds records of an earlier run (a non-empty
/// predictions or timings file).
pub fn has_records(dir: &Path) -> bool {
    ["predictions.jsonl", "timings.jsonl"]
        .iter()
        .any(|f| std::fs::metadata(dir.join(f)).is_ok_and(|m| m.len() > 0))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

    use super::*;
    use serde_json::json;

    #[test]
    fn diff_names_every_differing_field_and_skips_what_is_asked() {
        let mut a = Fingerprint::new();
        a.set_flattened(
            "config",
            &json!({"seg": {"points": 8, "model": "vit-b"}, "x": []}),
        );
        a.set("shard", "1/2");
        let mut b = a.clone();
        b.set("config.seg.points", 16);
        b.set("shard", "2/2");
        b.set("extra", true);
        let d = a.diff(&b, &|n| n == "shard");
        let names: Vec<&str> = d.iter().map(|d| d.field.as_str()).collect();
        assert_eq!(names, ["config.seg.points", "extra"]);
        b.set("run", "other");
        assert_eq!(a.diff(&b, &|_| false)[0].field, "run");
        assert_eq!(d[0].to_string(), "config.seg.points: 8 → 16");
        assert_eq!(d[1].to_string(), "extra: (not recorded) → true");
        assert!(a.diff(&a.clone(), &|_| false).is_empty());
        // Only the fields the new one has.
        let mut partial = Fingerprint::new();
        partial.set("shard", "1/2");
        assert!(a.diff_known(&partial).is_empty());
    }

    #[test]
    fn long_values_are_shortened_and_round_trip() {
        let long = "x".repeat(500);
        let s = short_value(Some(&Value::String(long)));
        assert!(s.chars().count() < 80, "{s}");
        let dir = tempfile::tempdir().unwrap();
        assert!(Fingerprint::read(dir.path()).unwrap().is_none());
        let mut fp = Fingerprint::new();
        fp.set("a", 1);
        std::fs::write(dir.path().join(FINGERPRINT_FILE), fp.to_bytes()).unwrap();
        assert_eq!(Fingerprint::read(dir.path()).unwrap(), Some(fp));
        std::fs::write(dir.path().join(FINGERPRINT_FILE), "{").unwrap();
        assert!(Fingerprint::read(dir.path()).is_err());
    }

    #[test]
    fn digests_are_cached_by_path_size_and_mtime_and_files_enter_by_content() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("w.bin");
        std::fs::write(&f, b"abc").unwrap();
        let calls = std::cell::Cell::new(0);
        let hash = |p: &Path| {
            calls.set(calls.get() + 1);
            Ok(format!("h{}", std::fs::read(p)?.len()))
        };
        let mut d = Digester::new(Vec::new(), &hash);
        let v = d
            .describe_files(
                "config",
                &json!({"ckpt": f.display().to_string(), "k": "os-tog"}),
            )
            .unwrap();
        assert_eq!(v, json!({"ckpt": "w.bin sha256:h3", "k": "os-tog"}));
        assert_eq!(d.sha256(&f).unwrap(), "h3");
        assert_eq!(calls.get(), 1);
        let mut fp = Fingerprint::new();
        d.finish(&mut fp);
        assert_eq!(fp.file_digests.len(), 1);
        assert!(fp.paths["config.ckpt"].ends_with("w.bin"));
        // A second digester with the cache does not hash again …
        let mut d = Digester::new(fp.file_digests.clone(), &hash);
        assert_eq!(d.sha256(&f).unwrap(), "h3");
        assert_eq!(calls.get(), 1);
        // … until the file changes.
        std::fs::write(&f, b"abcd").unwrap();
        let mut d = Digester::new(fp.file_digests.clone(), &hash);
        assert_eq!(d.sha256(&f).unwrap(), "h4");
        assert_eq!(calls.get(), 2);
    }
}
