//! The write side of [`super::add`]: the knowledge-base directory's lock,
//! the removal of what killed writers left behind, and the staged write
//! with its rollback.
//!
//! Every writer of a knowledge-base directory holds [`KbLock`] (an
//! exclusive [`DirLock`] on the directory) from reading the manifest to the
//! last rename, so writers run one after another and none works from a
//! manifest another is about to replace. Readers take no lock: each file a
//! manifest names is complete before the manifest is renamed into place.

use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageFormat, RgbImage};
use tog_kernels::BitMask;

use super::manifest::MANIFEST_FILE;
use crate::error::{EngineError, Result};
use crate::fsutil::{self, DirLock};

/// Name prefix of an add's staging directory inside the knowledge base:
/// `.tog-add-<key>-<pid>-<nanoseconds>`.
pub(crate) const STAGING_PREFIX: &str = ".tog-add-";

/// The temporary manifest of builds before manifests were staged under
/// unique names; still removed when found.
const LEGACY_TMP_MANIFEST: &str = "kb.json.tmp";

/// How often a writer starts over when the directory it waited to lock was
/// removed meanwhile (by a failed add that had created it).
const LOCK_ATTEMPTS: usize = 8;

/// The exclusive lock of a knowledge-base directory, with whether this
/// writer created the directory.
///
/// Dropped without [`KbLock::keep_dir`], it removes the directory it
/// created if the directory is empty (nothing of another writer or a user is
/// ever removed), still under the lock: a writer waiting for the lock then
/// finds its directory gone and starts over on a new one.
pub(crate) struct KbLock {
    dir: PathBuf,
    created: bool,
    // Declared last so that it is released after `drop` ran.
    _lock: DirLock,
}

impl KbLock {
    /// Creates `dir` (and its parents) if absent, then waits for its
    /// exclusive lock.
    pub(crate) fn acquire(dir: &Path) -> Result<KbLock> {
        for _ in 0..LOCK_ATTEMPTS {
            let created = create_if_absent(dir)?;
            match DirLock::exclusive(dir) {
                Ok(lock) => {
                    return Ok(KbLock {
                        dir: dir.to_path_buf(),
                        created,
                        _lock: lock,
                    })
                }
                // Removed while we waited: create it again.
                Err(EngineError::Io { source, .. }) if source.kind() == io::ErrorKind::NotFound => {
                }
                Err(e) => {
                    if created {
                        let _ = fs::remove_dir(dir);
                    }
                    return Err(e);
                }
            }
        }
        Err(EngineError::io(
            dir,
            io::Error::other(format!(
                "the directory was removed {LOCK_ATTEMPTS} times while its lock was awaited"
            )),
        ))
    }

    /// The directory now holds a committed knowledge base: keep it.
    pub(crate) fn keep_dir(&mut self) {
        self.created = false;
    }

    /// Removes what killed writers left: staging directories
    /// (`.tog-add-*`) and temporary manifests. Safe only because the lock is
    /// held: no live writer's staging can exist now. Best effort — a
    /// leftover that cannot be removed harms no reader and is retried by the
    /// next write.
    pub(crate) fn remove_stale(&self) {
        let Ok(items) = fs::read_dir(&self.dir) else {
            return;
        };
        let manifest = self.dir.join(MANIFEST_FILE);
        for item in items.flatten() {
            let name = item.file_name();
            let Some(name) = name.to_str() else { continue };
            let Ok(kind) = item.file_type() else { continue };
            let path = item.path();
            if kind.is_dir() && name.starts_with(STAGING_PREFIX) {
                let _ = fs::remove_dir_all(&path);
            } else if kind.is_file()
                && (name == LEGACY_TMP_MANIFEST || fsutil::is_stale_temp(name, &manifest))
            {
                let _ = fs::remove_file(&path);
            }
        }
    }
}

impl Drop for KbLock {
    fn drop(&mut self) {
        if self.created {
            // Fails, leaving it, unless it is empty.
            let _ = fs::remove_dir(&self.dir);
        }
    }
}

/// Creates `dir` if it does not exist; `true` when this call created it.
/// Safe against concurrent creators: exactly one of them gets `true`.
fn create_if_absent(dir: &Path) -> Result<bool> {
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| EngineError::io(parent, e))?;
    }
    match fs::create_dir(dir) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists && dir.is_dir() => Ok(false),
        Err(e) => Err(EngineError::io(dir, e)),
    }
}

/// The files of one new entry.
pub(crate) struct EntryFiles<'a> {
    /// The RGB image.
    pub image: &'a RgbImage,
    /// The object mask.
    pub mask: &'a BitMask,
    /// The affordance masks by name.
    pub affs: &'a [(String, BitMask)],
}

/// What a write has done so far, to undo it.
pub(crate) struct Transaction {
    dir: PathBuf,
    staging: Option<PathBuf>,
    created_entries: bool,
    placed: Option<PathBuf>,
}

impl Transaction {
    /// A write into `dir`, whose [`KbLock`] the caller holds.
    pub(crate) fn new(lock: &KbLock) -> Self {
        Transaction {
            dir: lock.dir.clone(),
            staging: None,
            created_entries: false,
            placed: None,
        }
    }

    /// Writes the entry's files into a staging directory, renames it to
    /// `rel_dir` and then puts `manifest` in place (the commit point).
    pub(crate) fn run(
        &mut self,
        files: &EntryFiles<'_>,
        rel_dir: &str,
        key: &str,
        manifest: &[u8],
    ) -> Result<()> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |e| EngineError::io(p, e)
        };
        let nonce = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let staging = self.dir.join(format!(
            "{STAGING_PREFIX}{key}-{}-{nonce}",
            std::process::id()
        ));
        fs::create_dir(&staging).map_err(io(&staging))?;
        self.staging = Some(staging.clone());
        write_png(
            &staging.join("image.png"),
            DynamicImage::ImageRgb8(files.image.clone()),
        )?;
        write_png(
            &staging.join("mask.png"),
            DynamicImage::ImageLuma8(files.mask.to_gray()),
        )?;
        for (n, m) in files.affs {
            write_png(
                &staging.join(format!("aff_{n}.png")),
                DynamicImage::ImageLuma8(m.to_gray()),
            )?;
        }
        fsutil::sync_dir(&staging)?;
        let entries = self.dir.join("entries");
        if !entries.exists() {
            fs::create_dir(&entries).map_err(io(&entries))?;
            self.created_entries = true;
        }
        let target = self.dir.join(rel_dir);
        fs::rename(&staging, &target).map_err(io(&target))?;
        self.staging = None;
        self.placed = Some(target);
        fsutil::sync_dir(&entries)?;
        fsutil::replace_file(&self.dir.join(MANIFEST_FILE), manifest)?;
        self.placed = None;
        self.created_entries = false;
        fsutil::sync_dir(&self.dir)
    }

    /// Undoes everything `run` did; best effort (errors are ignored because
    /// the original error is the one to report).
    pub(crate) fn rollback(&mut self) {
        if let Some(p) = self.placed.take() {
            let _ = fs::remove_dir_all(p);
        }
        if let Some(s) = self.staging.take() {
            let _ = fs::remove_dir_all(s);
        }
        if self.created_entries {
            let _ = fs::remove_dir(self.dir.join("entries"));
        }
    }
}

/// Encodes `img` as PNG into `path` (inside a private staging directory, so
/// a plain fsynced write).
fn write_png(path: &Path, img: DynamicImage) -> Result<()> {
    let mut buf = io::Cursor::new(Vec::new());
    img.write_to(&mut buf, ImageFormat::Png)
        .map_err(|e| EngineError::Image {
            path: path.to_path_buf(),
            message: format!("cannot encode PNG: {e}"),
        })?;
    let mut f = fs::File::create(path).map_err(|e| EngineError::io(path, e))?;
    f.write_all(buf.get_ref())
        .map_err(|e| EngineError::io(path, e))?;
    f.sync_all().map_err(|e| EngineError::io(path, e))
}
