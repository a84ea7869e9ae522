//! A run directory (`tog eval --out`): its lock, and what its records say
//! about the pipeline that wrote them.
//!
//! One process at a time writes a run directory: [`RunLock::acquire`] takes
//! an exclusive advisory lock (`File::try_lock`) on `.tog-eval.lock` in it
//! and refuses at once when another process holds it. The lock file stays
//! (removing it would let two processes lock two different files); the lock
//! goes with the process, however it ends.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::{EvalError, Result};

/// The lock file's name in a run directory.
pub const LOCK_FILE: &str = ".tog-eval.lock";

/// An exclusive lock on a run directory, held until dropped.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    path: PathBuf,
}

impl RunLock {
    /// Locks `dir` (which must exist), creating its lock file when needed;
    /// [`EvalError::Busy`] when another process holds it.
    pub fn acquire(dir: &Path) -> Result<RunLock> {
        let path = dir.join(LOCK_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| EvalError::io(&path, e))?;
        Self::take(file, dir, path)
    }

    /// Locks `dir` when it has a lock file; `None` when it has none (no
    /// running tog holds a directory without one). For directories that are
    /// only read (the parts of a merge), which this need not write into.
    pub fn acquire_existing(dir: &Path) -> Result<Option<RunLock>> {
        let path = dir.join(LOCK_FILE);
        let file = match std::fs::OpenOptions::new().write(true).open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(EvalError::io(&path, e)),
        };
        Self::take(file, dir, path).map(Some)
    }

    fn take(file: File, dir: &Path, path: PathBuf) -> Result<RunLock> {
        match file.try_lock() {
            Ok(()) => Ok(RunLock { _file: file, path }),
            Err(std::fs::TryLockError::WouldBlock) => Err(EvalError::Busy {
                dir: dir.to_path_buf(),
                lock: path,
            }),
            Err(std::fs::TryLockError::Error(e)) => Err(EvalError::io(&path, e)),
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Who wrote the records of a predictions file: `pipeline` and, when the
/// records carry them, the four stage names.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct RecordOrigin {
    /// The record's `pipeline` (a framework's name for framework runs).
    pub pipeline: String,
    /// `segmenter/recognizer/affordance/proposer`, when recorded.
    pub stages: Option<String>,
}

impl std::fmt::Display for RecordOrigin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.stages {
            Some(s) => write!(f, "{} ({s})", self.pipeline),
            None => write!(f, "{}", self.pipeline),
        }
    }
}

/// The stage names `segmenter/recognizer/affordance/proposer` of a JSON
/// object with those fields (a record's `stages`, `framework.json`'s).
pub fn stages_key(stages: &Value) -> Option<String> {
    let names: Option<Vec<&str>> = ["segmenter", "recognizer", "affordance", "proposer"]
        .iter()
        .map(|k| stages.get(k).and_then(Value::as_str))
        .collect();
    names.map(|n| n.join("/"))
}

/// Every distinct origin of the records in `path` with its record count and
/// first line (1-based). Lines that are not JSON objects are skipped (the
/// predictions reader reports them).
pub fn record_origins(path: &Path) -> Result<BTreeMap<RecordOrigin, (usize, usize)>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(e) => return Err(EvalError::io(path, e)),
    };
    let mut out: BTreeMap<RecordOrigin, (usize, usize)> = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let Ok(v) = serde_json::from_str::<Value>(line) else {
            continue;
        };
        let Some(pipeline) = v.get("pipeline").and_then(Value::as_str) else {
            continue;
        };
        let origin = RecordOrigin {
            pipeline: pipeline.to_string(),
            stages: v.get("stages").and_then(stages_key),
        };
        out.entry(origin).or_insert((0, i + 1)).0 += 1;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

    use super::*;

    #[test]
    fn a_second_lock_on_a_run_directory_is_refused_until_the_first_goes() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunLock::acquire(dir.path()).unwrap();
        let e = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(e.contains("another process"), "{e}");
        assert!(matches!(
            RunLock::acquire_existing(dir.path()),
            Err(EvalError::Busy { .. })
        ));
        drop(first);
        assert!(RunLock::acquire(dir.path()).is_ok());
        let empty = tempfile::tempdir().unwrap();
        assert!(RunLock::acquire_existing(empty.path()).unwrap().is_none());
    }

    #[test]
    fn origins_count_records_per_pipeline_and_stages() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("predictions.jsonl");
        let st = r#""stages":{"segmenter":"sam-amg","recognizer":"clip-zero-shot","affordance":"affcorrs","proposer":"antipodal"}"#;
        std::fs::write(
            &p,
            format!(
                "{{\"pipeline\":\"binary-tog\",{st}}}\n{{\"pipeline\":\"binary-tog\",{st}}}\n{{\"pipeline\":\"os-tog\"}}\n{{\"ta"
            ),
        )
        .unwrap();
        let o = record_origins(&p).unwrap();
        assert_eq!(o.len(), 2);
        let (first, (n, line)) = o.iter().next().unwrap();
        assert_eq!(
            first.to_string(),
            "binary-tog (sam-amg/clip-zero-shot/affcorrs/antipodal)"
        );
        assert_eq!((*n, *line), (2, 1));
    }
}
