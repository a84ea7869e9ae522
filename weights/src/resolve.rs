//! Finding a model's files: explicit directory → hub cache → (opt-in) download.

use crate::error::{Result, WeightsError};
use crate::manifest::ModelEntry;
use std::path::{Path, PathBuf};

/// The hub cache directory the Python `huggingface_hub` uses: `$HF_HUB_CACHE`,
/// else `$HF_HOME/hub`, else `~/.cache/huggingface/hub`.
pub fn hub_cache_dir() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("HF_HUB_CACHE") {
        return Some(PathBuf::from(p));
    }
    if let Some(p) = std::env::var_os("HF_HOME") {
        return Some(PathBuf::from(p).join("hub"));
    }
    std::env::var_os("HOME").map(|h| {
        PathBuf::from(h)
            .join(".cache")
            .join("huggingface")
            .join("hub")
    })
}

/// Where each file of a model was found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ResolvedFiles {
    /// The manifest entry.
    pub entry: ModelEntry,
    /// `(file name, path)` for every file of the entry, weights first.
    pub paths: Vec<(String, PathBuf)>,
}

impl ResolvedFiles {
    /// Path of one file of the entry.
    pub fn path(&self, file: &str) -> Option<&Path> {
        self.paths
            .iter()
            .find(|(f, _)| f == file)
            .map(|(_, p)| p.as_path())
    }

    /// Paths of the weights files.
    pub fn weights(&self) -> Vec<PathBuf> {
        self.entry
            .weights
            .iter()
            .filter_map(|f| self.path(f))
            .map(Path::to_path_buf)
            .collect()
    }
}

/// Looks files up in an explicit directory, then in the hub cache.
#[derive(Clone, Debug, Default)]
pub struct Resolver {
    /// `--weights-dir`: searched as `DIR/file`, `DIR/<id>/file` and `DIR/<repo name>/file`.
    pub weights_dir: Option<PathBuf>,
    /// The hub cache (`models--org--name/snapshots/<commit>/file`).
    pub hub_cache: Option<PathBuf>,
}

impl Resolver {
    /// A resolver with an optional explicit directory and the environment's hub cache.
    pub fn new(weights_dir: Option<PathBuf>) -> Self {
        Self {
            weights_dir,
            hub_cache: hub_cache_dir(),
        }
    }

    /// Candidate paths for `file`, in search order.
    pub fn candidates(&self, entry: &ModelEntry, file: &str) -> Vec<PathBuf> {
        let mut out = Vec::new();
        if let Some(dir) = &self.weights_dir {
            out.push(dir.join(file));
            out.push(dir.join(entry.id).join(file));
            if let Some(name) = entry.repo.rsplit('/').next() {
                out.push(dir.join(name).join(file));
            }
        }
        if let (Some(cache), Some(_)) = (&self.hub_cache, entry.url) {
            out.push(direct_dir(cache, entry).join(file));
            return out;
        }
        if let Some(cache) = &self.hub_cache {
            let repo_dir = cache.join(format!("models--{}", entry.repo.replace('/', "--")));
            let commit = if is_commit(entry.revision) {
                Some(entry.revision.to_string())
            } else {
                std::fs::read_to_string(repo_dir.join("refs").join(entry.revision))
                    .ok()
                    .map(|s| s.trim().to_string())
            };
            match commit {
                Some(c) => out.push(repo_dir.join("snapshots").join(c).join(file)),
                None => out.push(repo_dir.join("refs").join(entry.revision)),
            }
        }
        out
    }

    /// Finds every file of `entry`; the error names the first missing file and every place searched.
    pub fn resolve(&self, entry: &ModelEntry) -> Result<ResolvedFiles> {
        let mut paths = Vec::new();
        for file in entry.files() {
            let cands = self.candidates(entry, file);
            match cands.iter().find(|p| p.is_file()) {
                Some(p) => paths.push((file.to_string(), p.clone())),
                None => {
                    return Err(WeightsError::NotFound {
                        id: entry.id.to_string(),
                        repo: entry.repo.to_string(),
                        file: file.to_string(),
                        searched: if cands.is_empty() {
                            "nowhere (no --weights-dir and no hub cache)".to_string()
                        } else {
                            cands
                                .iter()
                                .map(|p| p.display().to_string())
                                .collect::<Vec<_>>()
                                .join("; ")
                        },
                    })
                }
            }
        }
        Ok(ResolvedFiles {
            entry: *entry,
            paths,
        })
    }

    /// Downloads the files of `entry` into the hub cache (or `self.hub_cache`) and resolves them.
    /// Only ever called on an explicit user request (`tog weights pull`).
    #[cfg(feature = "download")]
    pub fn download(&self, entry: &ModelEntry) -> Result<ResolvedFiles> {
        if let Some(url) = entry.url {
            return self.download_direct(entry, url);
        }
        use hf_hub::api::sync::ApiBuilder;
        use hf_hub::{Repo, RepoType};
        let err = |file: &str, e: &dyn std::fmt::Display| WeightsError::Download {
            repo: entry.repo.to_string(),
            file: file.to_string(),
            message: e.to_string(),
        };
        let mut builder = ApiBuilder::new();
        if let Some(c) = &self.hub_cache {
            builder = builder.with_cache_dir(c.clone());
        }
        let api = builder.build().map_err(|e| err("-", &e))?;
        let repo = api.repo(Repo::with_revision(
            entry.repo.to_string(),
            RepoType::Model,
            entry.revision.to_string(),
        ));
        let mut paths = Vec::new();
        for file in entry.files() {
            let p = repo.get(file).map_err(|e| err(file, &e))?;
            paths.push((file.to_string(), p));
        }
        Ok(ResolvedFiles {
            entry: *entry,
            paths,
        })
    }
}

/// Where files of a non-hub entry are kept: `<hub cache>/tog-direct/<id>/`.
fn direct_dir(cache: &Path, entry: &ModelEntry) -> PathBuf {
    cache.join("tog-direct").join(entry.id)
}

impl Resolver {
    /// Downloads each file of a non-hub entry from `{url}/{file}` into
    /// [`direct_dir`], through a temporary file renamed into place only when
    /// complete (an interrupted download leaves nothing that resolves).
    #[cfg(feature = "download")]
    fn download_direct(&self, entry: &ModelEntry, url: &str) -> Result<ResolvedFiles> {
        let err = |file: &str, e: &dyn std::fmt::Display| WeightsError::Download {
            repo: url.to_string(),
            file: file.to_string(),
            message: e.to_string(),
        };
        let cache = self
            .hub_cache
            .clone()
            .or_else(hub_cache_dir)
            .ok_or_else(|| err("-", &"no cache directory (set HF_HUB_CACHE or HOME)"))?;
        let dir = direct_dir(&cache, entry);
        std::fs::create_dir_all(&dir).map_err(|e| err("-", &e))?;
        let mut paths = Vec::new();
        for file in entry.files() {
            let dest = dir.join(file);
            if !dest.is_file() {
                // Unique per process: two concurrent pulls never write one file.
                let tmp = dir.join(format!(".{file}.{}.part", std::process::id()));
                let resp = ureq::get(&format!("{url}/{file}"))
                    .call()
                    .map_err(|e| err(file, &e))?;
                let mut out = std::fs::File::create(&tmp).map_err(|e| err(file, &e))?;
                std::io::copy(&mut resp.into_reader(), &mut out).map_err(|e| err(file, &e))?;
                out.sync_all().map_err(|e| err(file, &e))?;
                std::fs::rename(&tmp, &dest).map_err(|e| err(file, &e))?;
            }
            paths.push((file.to_string(), dest));
        }
        Ok(ResolvedFiles {
            entry: *entry,
            paths,
        })
    }
}

fn is_commit(rev: &str) -> bool {
    rev.len() == 40 && rev.bytes().all(|b| b.is_ascii_hexdigit())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::entry;

    #[test]
    fn explicit_dir_then_hub_cache_layout() {
        let e = entry("clip-vit-b32").unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("w");
        let cache = tmp.path().join("hub");
        let snap = cache.join("models--openai--clip-vit-base-patch32/snapshots/abc123");
        std::fs::create_dir_all(&snap).unwrap();
        std::fs::create_dir_all(cache.join("models--openai--clip-vit-base-patch32/refs")).unwrap();
        std::fs::write(
            cache.join("models--openai--clip-vit-base-patch32/refs/main"),
            "abc123\n",
        )
        .unwrap();
        for f in ["model.safetensors", "tokenizer.json", "config.json"] {
            std::fs::write(snap.join(f), "x").unwrap();
        }
        std::fs::create_dir_all(dir.join("clip-vit-b32")).unwrap();
        std::fs::write(dir.join("clip-vit-b32/model.safetensors"), "y").unwrap();
        let r = Resolver {
            weights_dir: Some(dir.clone()),
            hub_cache: Some(cache.clone()),
        };
        let found = r.resolve(e).unwrap();
        assert_eq!(
            found.path("model.safetensors").unwrap(),
            dir.join("clip-vit-b32/model.safetensors")
        );
        assert_eq!(
            found.path("tokenizer.json").unwrap(),
            snap.join("tokenizer.json")
        );
        assert_eq!(
            found.weights(),
            vec![dir.join("clip-vit-b32/model.safetensors")]
        );

        std::fs::remove_file(snap.join("config.json")).unwrap();
        let msg = r.resolve(e).unwrap_err().to_string();
        assert!(
            msg.contains("config.json") && msg.contains("snapshots/abc123"),
            "{msg}"
        );
        let none = Resolver::default().resolve(e).unwrap_err().to_string();
        assert!(none.contains("nowhere"), "{none}");
    }
}
