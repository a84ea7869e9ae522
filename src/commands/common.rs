//! Helpers shared by several `tog` commands: knowledge-base sources, JSON
//! files, and JSON writers.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::Serialize;
use serde_json::Value;
use tog_engine::kb::{KbSource, KnowledgeBase, Problem};

/// `--kb DIR | --kb-os-tog FILE | --kb-td-tog JSON [--kb-images DIR]`: the
/// knowledge-base flags of `tog predict` and `tog eval`.
#[derive(Debug, clap::Args)]
pub struct KbArgs {
    /// Knowledge-base directory (with kb.json, as `tog kb add` writes it).
    #[arg(long, value_name = "DIR")]
    pub kb: Option<PathBuf>,
    /// Knowledge base from an OS-TOG database JSON.
    #[arg(long, value_name = "FILE")]
    pub kb_os_tog: Option<PathBuf>,
    /// Knowledge base from a TD-TOG reference-split annotation JSON.
    #[arg(long, value_name = "JSON")]
    pub kb_td_tog: Option<PathBuf>,
    /// Image directory of `--kb-td-tog` (default: the JSON's directory).
    #[arg(long, value_name = "DIR", requires = "kb_td_tog")]
    pub kb_images: Option<PathBuf>,
}

impl KbArgs {
    /// The source these flags name; `none_msg` is the error unless exactly one is given.
    pub fn source(&self, none_msg: &str) -> anyhow::Result<KbSource> {
        kb_source(
            self.kb.as_deref(),
            self.kb_os_tog.as_deref(),
            self.kb_td_tog.as_deref(),
            self.kb_images.as_deref(),
            none_msg,
        )
    }
}

/// The knowledge-base source named by exactly one of a directory, an OS-TOG
/// JSON or a TD-TOG JSON (whose images default to the JSON's directory);
/// `none_msg` is the error when zero or several are given.
pub fn kb_source(
    dir: Option<&Path>,
    os_tog: Option<&Path>,
    td_tog: Option<&Path>,
    images: Option<&Path>,
    none_msg: &str,
) -> anyhow::Result<KbSource> {
    Ok(match (dir, os_tog, td_tog) {
        (Some(d), None, None) => KbSource::Dir(d.to_path_buf()),
        (None, Some(f), None) => KbSource::OsTog(f.to_path_buf()),
        (None, None, Some(j)) => KbSource::TdTog {
            json: j.to_path_buf(),
            images: match images {
                Some(i) => i.to_path_buf(),
                None => j
                    .parent()
                    .map(PathBuf::from)
                    .unwrap_or_else(|| PathBuf::from(".")),
            },
        },
        _ => bail!("{none_msg}"),
    })
}

/// Loads a knowledge base leniently and applies the `--tasks` overrides; the
/// problems include the override's.
pub fn load_kb(
    source: &KbSource,
    tasks: Option<&Path>,
) -> anyhow::Result<(KnowledgeBase, Vec<Problem>)> {
    // The engine's error names the file (once); the context says what it is.
    let loaded = KnowledgeBase::load(source).context("cannot read the knowledge base")?;
    let (mut kb, mut problems) = (loaded.kb, loaded.problems);
    if let Some(t) = tasks {
        problems.extend(kb.apply_task_overrides(t)?);
    }
    Ok((kb, problems))
}

/// Reads a JSON file; `what` names it in the error.
pub fn read_json(path: &Path, what: &str) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the {what} file {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", path.display()))
}

/// Prints a value as pretty JSON on stdout.
pub fn print_json<T: Serialize + ?Sized>(v: &T) -> anyhow::Result<()> {
    super::out::print_line(&serde_json::to_string_pretty(v)?)?;
    Ok(())
}

/// Writes a value as pretty JSON (with a trailing newline) to a file, atomically.
pub fn write_json<T: Serialize + ?Sized>(v: &T, path: &Path) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(v)
        .with_context(|| format!("serialising {}", path.display()))?;
    write_atomic(path, (text + "\n").as_bytes())
}

/// Writes `bytes` to `path` atomically ([`tog_engine::fsutil::write_atomic`]:
/// a uniquely named temporary file in the same directory, fsynced, then a
/// rename), so a reader never sees a partial file, concurrent writers never
/// mix their bytes and an interrupted write leaves the old file as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    tog_engine::fsutil::write_atomic(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}
