//! The files a scene input names (`image`, `depth`, `segments`, and the
//! intrinsics and transform JSON): checked with metadata before anything is
//! opened, so that a FIFO, a socket or a device never blocks the caller (a
//! server answering other clients, a robot loop), and, with a data root
//! (`tog serve --data-root`), confined to that folder after symbolic links
//! are resolved.
//!
//! With a data root every refusal — outside the root, missing, not a regular
//! file (or a folder of them, for `segments`), unreadable — has one message,
//! `FIELD "PATH": not a readable file under --data-root`, so a client learns
//! nothing about what exists outside it. A relative path is taken relative
//! to the data root. Without a data root (loopback only) relative paths are
//! relative to the server's working directory, and the message says what is
//! wrong (missing, a FIFO, a folder, ...).
//!
//! The check runs before the open, and image and depth files are opened
//! without blocking and checked again on the open file, so a file swapped
//! for a FIFO between the two is refused as well. (The masks of a segments
//! folder are checked before they are read, not again after.)

use std::fs;
use std::path::{Path, PathBuf};

use super::error::{Field, ServiceError};

/// What a request path may name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Want {
    /// A regular file (an image, a depth PNG).
    File,
    /// A regular file (a JSON of RLEs) or a folder whose `*.png` entries are
    /// regular files (the masks), as `segments` takes.
    FileOrFolder,
}

/// Where the paths of a scene input may point. The default allows any
/// regular file the process can read.
#[derive(Debug, Clone, Default)]
pub struct PathPolicy {
    /// The canonical data root; `None`: anywhere (still regular files only).
    root: Option<PathBuf>,
}

/// Whether `p` names a PNG mask, the rule `tog predict --segments DIR` reads by.
fn is_png(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
}

/// What a file that is not a regular file is, in words.
fn kind_name(t: fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO, not a regular file";
        }
        if t.is_socket() {
            return "a socket, not a regular file";
        }
        if t.is_block_device() || t.is_char_device() {
            return "a device, not a regular file";
        }
    }
    if t.is_dir() {
        "a folder, not a file"
    } else {
        "not a regular file"
    }
}

impl PathPolicy {
    /// Request paths restricted to `root` (which must be a folder), or, with
    /// `None`, allowed anywhere the server can read.
    pub fn new(root: Option<&Path>) -> Result<Self, ServiceError> {
        let Some(root) = root else {
            return Ok(PathPolicy { root: None });
        };
        let bad = |m: String| ServiceError::bad(Field::DataRoot, m);
        let canon = fs::canonicalize(root).map_err(|e| {
            bad(format!(
                "--data-root {}: cannot resolve it ({e})",
                root.display()
            ))
        })?;
        let md = fs::metadata(&canon)
            .map_err(|e| bad(format!("--data-root {}: {e}", root.display())))?;
        if !md.is_dir() {
            return Err(bad(format!("--data-root {}: not a folder", root.display())));
        }
        Ok(PathPolicy { root: Some(canon) })
    }

    /// The canonical data root, if any.
    pub fn root(&self) -> Option<&Path> {
        self.root.as_deref()
    }

    /// The refusal of `path` (as the request wrote it) in `field`; `detail`
    /// is said only without a data root.
    fn refuse(&self, field: &str, path: &Path, want: Want, detail: &str) -> String {
        match (&self.root, want) {
            (Some(_), Want::File) => {
                format!("{field} {path:?}: not a readable file under --data-root")
            }
            (Some(_), Want::FileOrFolder) => format!(
                "{field} {path:?}: not a readable file or folder of files under --data-root"
            ),
            (None, _) => format!("{field} {path:?}: {detail}"),
        }
    }

    /// `p` resolved (symbolic links, `..`), inside the root if there is one,
    /// and its metadata; `Err(detail)` otherwise.
    fn resolve(&self, p: &Path) -> Result<(PathBuf, fs::Metadata), String> {
        let canon = fs::canonicalize(p).map_err(|e| e.to_string())?;
        if let Some(root) = &self.root {
            if !canon.starts_with(root) {
                return Err("outside --data-root".into());
            }
        }
        let md = fs::metadata(&canon).map_err(|e| e.to_string())?;
        Ok((canon, md))
    }

    /// Checks the request path `path` of `field` without opening anything
    /// that could block, and returns the resolved path to open.
    pub fn check(&self, field: &str, path: &Path, want: Want) -> Result<PathBuf, String> {
        let joined = match &self.root {
            Some(root) => root.join(path),
            None => path.to_path_buf(),
        };
        let refuse = |detail: &str| self.refuse(field, path, want, detail);
        let (canon, md) = self.resolve(&joined).map_err(|d| refuse(&d))?;
        if md.is_file() {
            return Ok(canon);
        }
        if !(md.is_dir() && want == Want::FileOrFolder) {
            return Err(refuse(kind_name(md.file_type())));
        }
        // A folder of masks: every `*.png` in it (what will be opened) must
        // be a regular file, inside the root too.
        let entries = fs::read_dir(&canon).map_err(|e| refuse(&e.to_string()))?;
        for entry in entries {
            let entry = entry.map_err(|e| refuse(&e.to_string()))?;
            let p = entry.path();
            if !is_png(&p) {
                continue;
            }
            let name = entry.file_name();
            let name = name.to_string_lossy();
            match self.resolve(&p) {
                Ok((_, md)) if md.is_file() => {}
                Ok((_, md)) => {
                    return Err(refuse(&format!("{name}: {}", kind_name(md.file_type()))))
                }
                Err(d) => return Err(refuse(&format!("{name}: {d}"))),
            }
        }
        Ok(canon)
    }

    /// The bytes of the regular file `path` of `field`, checked first. The
    /// file is opened without blocking (`O_NONBLOCK`: a FIFO opens at once)
    /// and checked again on the open descriptor, so a file swapped for a FIFO
    /// or a device after [`Self::check`] is refused too, never waited on.
    pub fn read(&self, field: &str, path: &Path) -> Result<Vec<u8>, String> {
        use std::io::Read;
        let canon = self.check(field, path, Want::File)?;
        let refuse = |e: &str| self.refuse(field, path, Want::File, e);
        let mut open = fs::OpenOptions::new();
        open.read(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            open.custom_flags(libc::O_NONBLOCK);
        }
        let mut f = open.open(&canon).map_err(|e| refuse(&e.to_string()))?;
        let meta = f.metadata().map_err(|e| refuse(&e.to_string()))?;
        if !meta.file_type().is_file() {
            return Err(refuse(kind_name(meta.file_type())));
        }
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        f.read_to_end(&mut bytes)
            .map_err(|e| refuse(&e.to_string()))?;
        Ok(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_data_root_confines_and_says_one_thing() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("root");
        fs::create_dir_all(root.join("masks")).unwrap();
        fs::write(root.join("a.png"), b"x").unwrap();
        fs::write(root.join("masks/m.png"), b"x").unwrap();
        fs::write(dir.path().join("secret.png"), b"x").unwrap();
        let policy = PathPolicy::new(Some(&root)).unwrap();
        assert!(policy
            .check("image", Path::new("a.png"), Want::File)
            .is_ok());
        assert!(policy
            .check("segments", Path::new("masks"), Want::FileOrFolder)
            .is_ok());
        let one = |p: &str| {
            policy
                .check("image", Path::new(p), Want::File)
                .unwrap_err()
                .replace(p, "P")
        };
        let outside = dir.path().join("secret.png");
        let outside = outside.to_str().unwrap();
        assert_eq!(one(outside), one("missing.png"));
        assert_eq!(one("../secret.png"), one("missing.png"));
        assert_eq!(one("masks"), one("missing.png"));
        assert!(one("missing.png").contains("--data-root"));
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(dir.path().join("secret.png"), root.join("l.png")).unwrap();
            assert_eq!(one("l.png"), one("missing.png"));
            // A folder with a link out of the root is refused too.
            std::os::unix::fs::symlink(dir.path().join("secret.png"), root.join("masks/out.png"))
                .unwrap();
            assert!(policy
                .check("segments", Path::new("masks"), Want::FileOrFolder)
                .is_err());
        }
    }

    #[test]
    fn without_a_root_only_regular_files_pass_and_the_message_says_why() {
        let dir = tempfile::tempdir().unwrap();
        let policy = PathPolicy::new(None).unwrap();
        let e = policy.check("image", dir.path(), Want::File).unwrap_err();
        assert!(e.contains("a folder"), "{e}");
        assert!(policy
            .check("segments", dir.path(), Want::FileOrFolder)
            .is_ok());
        let e = policy
            .check("image", &dir.path().join("nope.png"), Want::File)
            .unwrap_err();
        assert!(e.contains("No such file"), "{e}");
        #[cfg(unix)]
        {
            // A FIFO among the masks of a folder is refused before any is opened.
            let fifo = dir.path().join("m.png");
            let st = std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap();
            assert!(st.success());
            let e = policy
                .check("segments", dir.path(), Want::FileOrFolder)
                .unwrap_err();
            assert!(e.contains("m.png: a FIFO"), "{e}");
            let e = policy.check("image", &fifo, Want::File).unwrap_err();
            assert!(e.contains("a FIFO"), "{e}");
        }
    }
}
