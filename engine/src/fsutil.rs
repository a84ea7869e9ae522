//! Filesystem helpers every writer of the workspace shares: replacing a file
//! atomically and an advisory lock on a directory.
//!
//! - [`write_atomic`] stages the bytes in a temporary file with a unique
//!   name in the target's directory (`.NAME.XXXXXX.tmp`, from the `tempfile`
//!   crate), fsyncs it, renames it over the target and fsyncs the directory.
//!   A reader sees the old file or the new one, never a part of either; two
//!   writers never share a temporary file; an error leaves the target as it
//!   was and removes the temporary file. A process killed between staging
//!   and rename leaves its temporary behind: [`is_stale_temp`] recognizes
//!   such files for whoever cleans up under a lock.
//! - [`DirLock`] is an exclusive (or shared) advisory lock on a directory
//!   (`std::fs::File::lock`, i.e. `flock` on Unix, `LockFileEx` on Windows),
//!   held until the value is dropped. Cooperating processes serialise their
//!   read-modify-write sequences on it; processes that do not take it are
//!   not stopped (advisory).
//!
//! On Unix the lock is taken on the directory itself, so taking it creates
//! no file and a reader that only looks leaves the directory byte for byte
//! as it was. Elsewhere (a directory cannot be opened as a file there) it is
//! taken on [`LOCK_FILE`] inside the directory, created on first use.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use crate::error::{EngineError, Result};

/// The lock file inside a locked directory on platforms that cannot lock a
/// directory itself (not Unix); on Unix no file is created.
pub const LOCK_FILE: &str = ".tog-lock";

/// Suffix of the temporary files [`write_atomic`] stages.
const TEMP_SUFFIX: &str = ".tmp";

/// How often [`DirLock`] opens the directory again when it was removed or
/// replaced while the lock was awaited.
const LOCK_ATTEMPTS: usize = 8;

/// The directory a file lives in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// The file-name part of `path` used to name its temporary files.
fn base_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".to_string())
}

/// Writes `bytes` to `path` atomically and durably: a uniquely named
/// temporary file in the same directory, written and fsynced, renamed over
/// `path`, then the directory fsynced. Concurrent calls on one path never
/// mix their bytes (the last rename wins); an error leaves `path` as it was,
/// except when only the final directory fsync fails (the new file is then in
/// place, not yet known to be durable).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    replace_file(path, bytes)?;
    sync_dir(parent_dir(path))
}

/// [`write_atomic`] without the final directory fsync: returns once the new
/// file has been renamed over `path` (the commit point of a caller that
/// fsyncs the directory itself, after more renames). An error means `path`
/// was not replaced.
pub fn replace_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = parent_dir(path);
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", base_name(path)))
        .suffix(TEMP_SUFFIX)
        .tempfile_in(dir)
        .map_err(|e| EngineError::io(dir, e))?;
    let staged = tmp.write_all(bytes).and_then(|()| tmp.as_file().sync_all());
    // On error `tmp` is dropped here, which removes the temporary file.
    staged.map_err(|e| EngineError::io(tmp.path(), e))?;
    tmp.persist(path)
        .map_err(|e| EngineError::io(path, e.error))?;
    Ok(())
}

/// Whether `name` (a file name in the directory of `target`) is a temporary
/// file [`write_atomic`] stages for `target`. Only a process holding the
/// lock its writers take may remove such a file: a live writer's temporary
/// looks the same.
pub fn is_stale_temp(name: &str, target: &Path) -> bool {
    let prefix = format!(".{}.", base_name(target));
    name.len() > prefix.len() + TEMP_SUFFIX.len()
        && name.starts_with(&prefix)
        && name.ends_with(TEMP_SUFFIX)
}

/// Makes a directory's entries (files created, renamed or removed in it)
/// durable. Unix only; a no-op elsewhere.
pub fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        let f = File::open(dir).map_err(|e| EngineError::io(dir, e))?;
        f.sync_all().map_err(|e| EngineError::io(dir, e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// An advisory lock on a directory, released when dropped (or when the
/// process dies: the kernel drops it with the open file).
///
/// The directory must exist. Taking the lock waits for any holder that
/// conflicts (an exclusive lock for any other holder, a shared lock for an
/// exclusive holder). When the directory was removed or replaced while the
/// lock was awaited, the lock is taken again on what the path names now; an
/// error of kind [`io::ErrorKind::NotFound`] (inside [`EngineError::Io`])
/// says the directory is gone.
#[derive(Debug)]
pub struct DirLock {
    file: File,
    dir: PathBuf,
}

impl DirLock {
    /// Takes an exclusive lock on `dir`: no other [`DirLock`] on it exists
    /// while this one lives.
    pub fn exclusive(dir: &Path) -> Result<DirLock> {
        Self::take(dir, true)
    }

    /// Takes a shared lock on `dir`: other shared locks may exist, no
    /// exclusive one.
    pub fn shared(dir: &Path) -> Result<DirLock> {
        Self::take(dir, false)
    }

    /// The locked directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn take(dir: &Path, exclusive: bool) -> Result<DirLock> {
        let io = |e| EngineError::io(dir, e);
        for _ in 0..LOCK_ATTEMPTS {
            let file = open_lock_target(dir).map_err(io)?;
            if exclusive {
                file.lock().map_err(io)?;
            } else {
                file.lock_shared().map_err(io)?;
            }
            match still_names(dir, &file) {
                Ok(true) => {
                    return Ok(DirLock {
                        file,
                        dir: dir.to_path_buf(),
                    })
                }
                // Removed or replaced while we waited: lock what is there now.
                Ok(false) => continue,
                Err(e) => return Err(io(e)),
            }
        }
        Err(io(io::Error::other(format!(
            "the directory was replaced {LOCK_ATTEMPTS} times while its lock was awaited"
        ))))
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Closing the file releases the lock too; unlocking first makes the
        // release independent of other handles to the same open file.
        let _ = self.file.unlock();
    }
}

/// Opens what the lock is taken on: the directory itself on Unix, its lock
/// file elsewhere.
fn open_lock_target(dir: &Path) -> io::Result<File> {
    #[cfg(unix)]
    {
        File::open(dir)
    }
    #[cfg(not(unix))]
    {
        if !dir.is_dir() {
            return Err(io::Error::new(
                io::ErrorKind::NotFound,
                "the directory does not exist",
            ));
        }
        fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(dir.join(LOCK_FILE))
    }
}

/// Whether the path `dir` still names the object `file` is open on (it was
/// not removed or replaced since `file` was opened).
fn still_names(dir: &Path, file: &File) -> io::Result<bool> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let now = fs::metadata(dir)?;
        let held = file.metadata()?;
        Ok(now.dev() == held.dev() && now.ino() == held.ino())
    }
    #[cfg(not(unix))]
    {
        let _ = file;
        Ok(dir.join(LOCK_FILE).is_file())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_recognized_only_for_their_target() {
        let t = Path::new("d/kb.json");
        assert!(is_stale_temp(".kb.json.a1B2c3.tmp", t));
        assert!(!is_stale_temp(".kb.json..tmp", t));
        assert!(!is_stale_temp("kb.json", t));
        assert!(!is_stale_temp(".kb.json.tmp", t));
        assert!(!is_stale_temp(".other.json.a1B2c3.tmp", t));
    }

    #[test]
    fn a_bare_file_name_lives_in_the_current_directory() {
        assert_eq!(parent_dir(Path::new("x.json")), Path::new("."));
        assert_eq!(parent_dir(Path::new("a/x.json")), Path::new("a"));
    }
}
