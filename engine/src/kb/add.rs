//! `tog kb add`: validate a new entry, then write it atomically.
//!
//! Order of work, so that a failure at any point leaves the directory as it
//! was (byte for byte, and absent if it was absent), and so that concurrent
//! adds to one directory all land:
//! 1. create `DIR` if absent and take its exclusive lock
//!    ([`crate::fsutil::DirLock`]), held to the end: adds from any number of
//!    processes run one after another;
//! 2. read the manifest (if any) and validate the request completely —
//!    nothing is written when any problem is found;
//! 3. remove what killed adds left behind (`.tog-add-*` staging directories,
//!    temporary manifests: under the lock none of them belongs to a live
//!    add), write the entry's PNGs into a fresh staging directory inside
//!    `DIR`, each fsynced;
//! 4. rename the staging directory to `entries/<key>`, then put the new
//!    manifest in place ([`crate::fsutil::replace_file`]: a uniquely named
//!    fsynced temporary renamed over `kb.json`, the commit point), and fsync
//!    the directory.
//!
//! [`check_add`] runs step 2 alone (under a shared lock when `DIR` exists):
//! the same validation, nothing written (what `tog kb add` without `--yes`
//! uses when masks come from prompts).
//!
//! A failure in 3–4 undoes what was done (removes the staging directory,
//! the temporary manifest, `entries/<key>`, an `entries/` it created). A
//! crash between the two renames leaves an unreferenced `entries/<key>`
//! directory and the old manifest, which is still valid; a crash before
//! leaves staging files that the next add removes. Readers take no lock:
//! they see the old manifest or the new one, and every file either names is
//! complete.
//!
//! "Absent if it was absent" with concurrent creators: an add into a
//! directory that does not exist validates first and creates nothing when
//! rejected. Otherwise it creates `DIR` (its missing parents stay, as
//! before); exactly one of several concurrent creators creates it, and that
//! one, if its add then fails, removes `DIR` again only when `DIR` is empty
//! — so an entry another add committed is never removed. An add waiting for
//! the lock of a directory removed that way notices (the path no longer
//! names the directory it locked) and starts over on a new one.

use std::path::{Path, PathBuf};

use image::RgbImage;
use serde_json::Value;
use tog_kernels::BitMask;

use super::commit::{EntryFiles, KbLock, Transaction};
use super::manifest::{
    first_repeated, read_manifest_value, vocabulary_and_tasks, ManifestEntry, MANIFEST_FILE,
    MANIFEST_FORMAT, MANIFEST_VERSION,
};
use super::problem::{check_grasps, check_mask, is_valid_key, load_mask, load_rgb};
use super::{Problem, ProblemKind, Problems};
use crate::error::{EngineError, Result};
use crate::fsutil::DirLock;
use crate::tasks::TaskTable;

/// Where one mask of a new entry comes from. Both kinds are validated the
/// same way (size equal to the image's, not empty) and stored the same way
/// (a 0/255 PNG).
#[derive(Debug, Clone)]
pub enum MaskSource {
    /// A mask image file (any non-zero pixel is set).
    File(PathBuf),
    /// A mask already in memory, e.g. predicted from clicks by
    /// [`super::prompted`]; `origin` stands for the file in problems
    /// (e.g. `"(prompts)"`).
    Given {
        /// The mask.
        mask: BitMask,
        /// What problems about this mask name as their file.
        origin: String,
    },
}

impl Default for MaskSource {
    fn default() -> Self {
        MaskSource::File(PathBuf::new())
    }
}

impl From<PathBuf> for MaskSource {
    fn from(p: PathBuf) -> Self {
        MaskSource::File(p)
    }
}

impl From<&Path> for MaskSource {
    fn from(p: &Path) -> Self {
        MaskSource::File(p.to_path_buf())
    }
}

impl MaskSource {
    /// The file problems about this mask are reported against.
    fn problem_file(&self) -> PathBuf {
        match self {
            MaskSource::File(p) => p.clone(),
            MaskSource::Given { origin, .. } => PathBuf::from(origin),
        }
    }

    /// The mask, checked against the image size; problems are recorded.
    fn load(
        &self,
        field: &str,
        size: Option<(usize, usize)>,
        problems: &mut Problems,
    ) -> Option<BitMask> {
        match self {
            MaskSource::File(p) => load_mask(p, field, size, problems),
            MaskSource::Given { mask, origin } => {
                check_mask(mask, Path::new(origin), field, size, problems).then(|| mask.clone())
            }
        }
    }
}

/// What to add.
#[derive(Debug, Clone, Default)]
pub struct AddRequest {
    /// The new entry's key (a directory name: see [`is_valid_key`]).
    pub key: String,
    /// RGB image file (any format the `image` crate reads; stored as PNG).
    pub image: PathBuf,
    /// Object mask (non-zero = object; stored as a 0/255 PNG).
    pub mask: MaskSource,
    /// Affordance masks by name.
    pub affordances: Vec<(String, MaskSource)>,
    /// Grasps `(cx, cy, w, h, theta_rad)`.
    pub grasps: Vec<[f64; 5]>,
    /// Text description (required, non-empty).
    pub description: String,
    /// Category; defaults to the key without a trailing `_NN`.
    pub category: Option<String>,
    /// Subcategory; defaults to the key.
    pub subcategory: Option<String>,
    /// Add affordance names missing from the vocabulary instead of rejecting them.
    pub extend_vocabulary: bool,
}

/// The outcome of [`add_entry`] and [`check_add`].
#[derive(Debug, Clone)]
pub enum AddOutcome {
    /// The entry was written; this is its manifest record.
    Added(ManifestEntry),
    /// [`check_add`]: validation passed and nothing was written; this is the
    /// manifest record [`add_entry`] would write.
    Checked(ManifestEntry),
    /// Validation failed; nothing was written.
    Rejected(Vec<Problem>),
}

/// Validates `req` against the knowledge base in `dir` (created with its
/// `kb.json` if absent) and adds it atomically, holding the directory's
/// exclusive lock throughout (see the module docs).
/// I/O failures while writing are errors, after the directory was restored.
pub fn add_entry(dir: &Path, req: &AddRequest) -> Result<AddOutcome> {
    // Into a directory that does not exist: validate before creating it, so
    // that a rejected add leaves it absent.
    if !dir.exists() {
        if let Prepared::Rejected(problems) = prepare(dir, req)? {
            return Ok(AddOutcome::Rejected(problems));
        }
    }
    let mut lock = KbLock::acquire(dir)?;
    let plan = match prepare(dir, req)? {
        Prepared::Ready(plan) => plan,
        Prepared::Rejected(problems) => return Ok(AddOutcome::Rejected(problems)),
    };
    lock.remove_stale();
    let mut tx = Transaction::new(&lock);
    let files = EntryFiles {
        image: &plan.image,
        mask: &plan.mask,
        affs: &plan.affs,
    };
    match tx.run(&files, &plan.rel_dir, &req.key, plan.manifest.as_bytes()) {
        Ok(()) => {
            lock.keep_dir();
            Ok(AddOutcome::Added(plan.record))
        }
        Err(e) => {
            tx.rollback();
            Err(e)
        }
    }
}

/// Validates `req` exactly as [`add_entry`] does and writes nothing:
/// [`AddOutcome::Checked`] with the record that would be written, or
/// [`AddOutcome::Rejected`] with every problem. Holds the directory's shared
/// lock while reading, so that it never sees an add half done (an entry
/// directory placed, its manifest not yet).
pub fn check_add(dir: &Path, req: &AddRequest) -> Result<AddOutcome> {
    let _lock = if dir.is_dir() {
        Some(DirLock::shared(dir)?)
    } else {
        None
    };
    Ok(match prepare(dir, req)? {
        Prepared::Ready(plan) => AddOutcome::Checked(plan.record),
        Prepared::Rejected(problems) => AddOutcome::Rejected(problems),
    })
}

/// A validated add, ready to be written.
struct Plan {
    record: ManifestEntry,
    image: RgbImage,
    mask: BitMask,
    affs: Vec<(String, BitMask)>,
    rel_dir: String,
    /// The new manifest's text.
    manifest: String,
}

enum Prepared {
    Ready(Box<Plan>),
    Rejected(Vec<Problem>),
}

/// Step 2 of the module docs: reads the manifest and validates `req`; writes nothing.
fn prepare(dir: &Path, req: &AddRequest) -> Result<Prepared> {
    let manifest_path = dir.join(MANIFEST_FILE);
    let mut manifest = if manifest_path.exists() {
        let read = read_manifest_value(dir)?;
        // Rewriting would silently keep only the last of the two values.
        if let Some((field, message)) = first_repeated(&read) {
            return Err(EngineError::format(
                &manifest_path,
                format!("{field}: {message}; refusing to modify it (a rewrite would drop the other values)"),
            ));
        }
        read.value
    } else {
        let vocab: Vec<Value> = TaskTable::paper()
            .affordances()
            .into_iter()
            .map(Value::String)
            .collect();
        serde_json::json!({
            "format": MANIFEST_FORMAT, "version": MANIFEST_VERSION,
            "affordances": vocab, "entries": [],
        })
    };
    let mut problems = Problems::default();
    let Some(top) = manifest.as_object_mut() else {
        return Err(EngineError::format(
            &manifest_path,
            "the manifest must be a JSON object",
        ));
    };
    let format_ok = top.get("format").and_then(Value::as_str) == Some(MANIFEST_FORMAT);
    if !format_ok || top.get("version").and_then(Value::as_u64) != Some(MANIFEST_VERSION) {
        return Err(EngineError::format(
            &manifest_path,
            format!("not a {MANIFEST_FORMAT} manifest of version {MANIFEST_VERSION}; refusing to modify it"),
        ));
    }
    // Problems of the existing entries do not block an add (`tog kb check` reports them).
    let mut ignored = Problems::default();
    let (vocabulary, _) = vocabulary_and_tasks(&manifest_path, top, &mut ignored);
    let keys: Vec<String> = match top.get("entries") {
        Some(Value::Array(a)) => a
            .iter()
            .filter_map(|e| e.get("key").and_then(Value::as_str).map(str::to_string))
            .collect(),
        _ => {
            return Err(EngineError::format(
                &manifest_path,
                "entries: expected a list of entries",
            ))
        }
    };

    let cli = Path::new("(command line)");
    if !is_valid_key(&req.key) {
        problems.push(
            cli,
            "key",
            ProblemKind::BadKey,
            format!(
                "key {:?}: use ASCII letters, digits, '_', '-', '.', not starting with '.'",
                req.key
            ),
        );
    }
    if keys.contains(&req.key) {
        problems.push(
            &manifest_path,
            "key",
            ProblemKind::DuplicateKey,
            format!("key {:?} is already in the knowledge base", req.key),
        );
    }
    let rel_dir = format!("entries/{}", req.key);
    if is_valid_key(&req.key) && dir.join(&rel_dir).exists() {
        problems.push(
            dir.join(&rel_dir),
            "key",
            ProblemKind::DuplicateKey,
            "an entry directory of this name already exists; remove it or choose another key",
        );
    }
    if req.description.trim().is_empty() {
        problems.push(
            cli,
            "description",
            ProblemKind::Malformed,
            "a non-empty description is required",
        );
    }
    let image = load_rgb(&req.image, "image", &mut problems);
    let size = image
        .as_ref()
        .map(|i| (i.width() as usize, i.height() as usize));
    let mask = req.mask.load("mask", size, &mut problems);
    let mut affs: Vec<(String, BitMask)> = Vec::new();
    let mut new_names = Vec::new();
    for (name, source) in &req.affordances {
        let field = format!("affordance.{name}");
        if !is_valid_key(name) {
            problems.push(
                cli,
                &field,
                ProblemKind::Malformed,
                "affordance names use ASCII letters, digits, '_', '-', '.'",
            );
        }
        if affs.iter().any(|(n, _)| n == name) {
            problems.push(
                cli,
                &field,
                ProblemKind::Malformed,
                "affordance given twice",
            );
        }
        if !vocabulary.contains(name) {
            if req.extend_vocabulary {
                new_names.push(name.clone());
            } else {
                let known: Vec<&str> = vocabulary.iter().map(String::as_str).collect();
                problems.push(
                    source.problem_file(),
                    &field,
                    ProblemKind::UnknownAffordance,
                    format!("'{name}' is not in the vocabulary [{}]; pass --extend-vocabulary to add it", known.join(", ")),
                );
            }
        }
        if let Some(m) = source.load(&field, size, &mut problems) {
            affs.push((name.clone(), m));
        }
    }
    check_grasps(&req.grasps, cli, "grasps", &mut problems);
    let (Some(image), Some(mask)) = (image, mask) else {
        return Ok(Prepared::Rejected(problems.into_vec()));
    };
    if !problems.is_empty() {
        return Ok(Prepared::Rejected(problems.into_vec()));
    }

    let record = ManifestEntry {
        key: req.key.clone(),
        category: req
            .category
            .clone()
            .unwrap_or_else(|| super::assemble::category_from_key(&req.key)),
        subcategory: req.subcategory.clone().unwrap_or_else(|| req.key.clone()),
        description: req.description.clone(),
        image: format!("{rel_dir}/image.png"),
        mask: format!("{rel_dir}/mask.png"),
        affordances: affs
            .iter()
            .map(|(n, _)| (n.clone(), format!("{rel_dir}/aff_{n}.png")))
            .collect(),
        grasps: req.grasps.clone(),
    };
    let record_json = serde_json::to_value(&record)
        .map_err(|e| EngineError::format(&manifest_path, format!("cannot encode entry: {e}")))?;
    if let Some(Value::Array(entries)) = top.get_mut("entries") {
        entries.push(record_json);
    }
    if !new_names.is_empty() {
        let list = top.entry("affordances").or_insert_with(|| {
            Value::Array(vocabulary.iter().cloned().map(Value::String).collect())
        });
        if let Value::Array(items) = list {
            items.extend(new_names.into_iter().map(Value::String));
        }
    }
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| EngineError::format(&manifest_path, format!("cannot encode manifest: {e}")))?;
    Ok(Prepared::Ready(Box::new(Plan {
        record,
        image,
        mask,
        affs,
        rel_dir,
        manifest: text,
    })))
}
