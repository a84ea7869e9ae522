//! The knowledge base `K`: one entry `k_o = (I_o, M_o, F_o, G_o, D_o)` per
//! known object (paper, "Knowledge Base"), the affordance vocabulary and the
//! task table.
//!
//! Three sources load into the same [`KnowledgeBase`]:
//! - our own format ([`KbSource::Dir`]): a directory with a versioned
//!   `kb.json` manifest and PNG image/masks, written by [`add_entry`]
//!   (`tog kb add`) atomically and under the directory's exclusive lock, so
//!   that concurrent adds all land — the masks from files or from a few
//!   clicks on the image through SAM ([`prompted`], previews by [`preview`]);
//! - the OS-TOG database JSON ([`KbSource::OsTog`]);
//! - a TD-TOG reference split ([`KbSource::TdTog`]): COCO-extended
//!   annotations plus an image directory, one entry per annotation.
//!
//! Loading is eager: every image and mask is decoded when the knowledge base
//! is loaded, so every problem (missing file, unreadable image, size
//! mismatch, empty mask, unknown affordance, duplicate key, a JSON field
//! given twice in one object, bad grasp, task rule naming an unknown
//! affordance) is found in one pass and reported
//! together ([`KnowledgeBase::load`] returns them all; [`KnowledgeBase::open`]
//! refuses a knowledge base with any). A reference split of 120 scenes of
//! 640×480 takes about 110 MB of RGB in memory. An entry with a problem is
//! left out of the loaded knowledge base.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use image::RgbImage;
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::tasks::{task_region, TaskDef, TaskRegion, TaskTable};

mod add;
mod assemble;
mod commit;
mod json;
mod manifest;
mod os_tog;
pub mod preview;
mod problem;
pub mod prompted;
mod td_tog;

pub use add::{add_entry, check_add, AddOutcome, AddRequest, MaskSource};
pub use manifest::parse_grasps;
pub use manifest::{Manifest, ManifestEntry, MANIFEST_FILE, MANIFEST_VERSION};
pub use problem::{is_valid_key, Problem, ProblemKind, Problems};
pub use td_tog::decode_segmentation;

/// One knowledge-base entry `k_o`.
#[derive(Debug, Clone)]
pub struct KbEntry {
    /// Unique key, e.g. `"hammer_04"` (a subcategory in TD-TOG).
    pub key: String,
    /// Object category, e.g. `"hammer"`; tasks apply by category.
    pub category: String,
    /// Object subcategory, e.g. `"hammer_04"` (defaults to the key).
    pub subcategory: String,
    /// Text description `D_o` (the CLIP prompt).
    pub description: String,
    /// Where the image `I_o` was read from.
    pub image_path: PathBuf,
    /// The RGB image `I_o`.
    pub image: RgbImage,
    /// The object mask `M_o`, same size as the image.
    pub object_mask: BitMask,
    /// The affordance masks `F_o` by affordance name, same size as the image.
    pub affordances: BTreeMap<String, BitMask>,
    /// Grasp rectangles `G_o` as `(cx, cy, w, h, theta_rad)` in pixels.
    pub grasps: Vec<[f64; 5]>,
}

impl KbEntry {
    /// Image size as (width, height).
    pub fn dims(&self) -> (usize, usize) {
        (self.image.width() as usize, self.image.height() as usize)
    }

    /// The names of the affordances this entry has masks for.
    pub fn affordance_names(&self) -> Vec<&str> {
        self.affordances.keys().map(String::as_str).collect()
    }
}

/// Where a knowledge base comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KbSource {
    /// Our own format: a directory holding `kb.json`.
    Dir(PathBuf),
    /// An OS-TOG database JSON; paths in it are relative to its directory.
    OsTog(PathBuf),
    /// A TD-TOG reference split: the annotation JSON and the image directory
    /// its `file_name`s are relative to.
    TdTog {
        /// The COCO-extended annotation file.
        json: PathBuf,
        /// The directory holding the images.
        images: PathBuf,
    },
}

impl KbSource {
    /// The file problems about the source as a whole are reported against.
    pub fn primary_file(&self) -> PathBuf {
        match self {
            KbSource::Dir(d) => d.join(MANIFEST_FILE),
            KbSource::OsTog(p) => p.clone(),
            KbSource::TdTog { json, .. } => json.clone(),
        }
    }
}

/// A knowledge base loaded leniently, with every problem found.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The entries that passed validation.
    pub kb: KnowledgeBase,
    /// Every problem found (empty for a clean knowledge base).
    pub problems: Vec<Problem>,
}

/// The source of [`KnowledgeBase::id`].
static NEXT_KB_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

fn next_kb_id() -> u64 {
    NEXT_KB_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// The knowledge base: entries by key, the affordance vocabulary and the task table.
#[derive(Debug, Clone)]
pub struct KnowledgeBase {
    id: u64,
    entries: Vec<KbEntry>,
    index: BTreeMap<String, usize>,
    vocabulary: BTreeSet<String>,
    tasks: TaskTable,
    source: KbSource,
}

impl KnowledgeBase {
    /// Builds a knowledge base from entries already in memory. Duplicate keys
    /// are an input error; the vocabulary is the task table's affordances
    /// plus every affordance of the entries.
    pub fn from_entries(entries: Vec<KbEntry>, tasks: TaskTable, source: KbSource) -> Result<Self> {
        let mut vocabulary = tasks.affordances();
        let mut keys = BTreeSet::new();
        for e in &entries {
            if !keys.insert(e.key.as_str()) {
                return Err(EngineError::Input(format!(
                    "duplicate knowledge-base key {:?}",
                    e.key
                )));
            }
            vocabulary.extend(e.affordances.keys().cloned());
        }
        Ok(Self::assembled(entries, vocabulary, tasks, source))
    }

    pub(crate) fn assembled(
        entries: Vec<KbEntry>,
        vocabulary: BTreeSet<String>,
        tasks: TaskTable,
        source: KbSource,
    ) -> Self {
        let index = entries
            .iter()
            .enumerate()
            .map(|(i, e)| (e.key.clone(), i))
            .collect();
        KnowledgeBase {
            id: next_kb_id(),
            entries,
            index,
            vocabulary,
            tasks,
            source,
        }
    }

    /// Loads every entry that validates and returns all problems found.
    ///
    /// Errors only when the source cannot be read at all (no manifest, not
    /// JSON, wrong top-level shape); such an error names the file.
    pub fn load(source: &KbSource) -> Result<Loaded> {
        match source {
            KbSource::Dir(dir) => manifest::load_dir(dir),
            KbSource::OsTog(path) => os_tog::load(path),
            KbSource::TdTog { json, images } => td_tog::load(json, images),
        }
    }

    /// Loads a knowledge base and refuses it if it has any problem; the
    /// error lists every problem.
    pub fn open(source: &KbSource) -> Result<Self> {
        let loaded = Self::load(source)?;
        if loaded.problems.is_empty() {
            return Ok(loaded.kb);
        }
        let mut message = format!(
            "knowledge base has {} problem(s) (run `tog kb check` for JSON):",
            loaded.problems.len()
        );
        for p in &loaded.problems {
            message.push_str(&format!("\n  {p}"));
        }
        Err(EngineError::format(source.primary_file(), message))
    }

    /// Every problem of a knowledge base, including one that cannot be read at all.
    pub fn check(source: &KbSource) -> Vec<Problem> {
        match Self::load(source) {
            Ok(l) => l.problems,
            Err(e) => vec![fatal_problem(source, e)],
        }
    }

    /// Applies a task-table override file (see [`TaskTable::apply_json`]) and
    /// returns a problem for every overriding rule naming an affordance
    /// outside the vocabulary.
    pub fn apply_task_overrides(&mut self, path: &Path) -> Result<Vec<Problem>> {
        let text = std::fs::read_to_string(path).map_err(|e| EngineError::io(path, e))?;
        let mut overrides = TaskTable::from_defs([]);
        overrides.apply_json(&text, path)?;
        let mut problems = Problems::default();
        assemble::check_task_affordances(&overrides, &self.vocabulary, path, &mut problems);
        self.tasks.apply_json(&text, path)?;
        Ok(problems.into_vec())
    }

    /// A number no other knowledge base built in this process has (a clone
    /// keeps it: its entries are the same, and no method changes entries).
    /// Stages key work on a reference view by it ([`crate::stages::ReferenceKey`]).
    pub fn id(&self) -> u64 {
        self.id
    }

    /// The entries, in source order.
    pub fn entries(&self) -> &[KbEntry] {
        &self.entries
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there is no entry.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The entry with this key.
    pub fn get(&self, key: &str) -> Option<&KbEntry> {
        self.index.get(key).and_then(|&i| self.entries.get(i))
    }

    /// The entry with this key, or an input error naming close keys.
    pub fn entry(&self, key: &str) -> Result<&KbEntry> {
        self.get(key).ok_or_else(|| {
            let mut hint: Vec<&str> = self
                .entries
                .iter()
                .map(|e| e.key.as_str())
                .filter(|k| k.starts_with(key.split('_').next().unwrap_or(key)))
                .take(8)
                .collect();
            if hint.is_empty() {
                hint = self
                    .entries
                    .iter()
                    .map(|e| e.key.as_str())
                    .take(8)
                    .collect();
            }
            EngineError::Input(format!(
                "object {key:?} is not in the knowledge base; some keys: {}",
                hint.join(", ")
            ))
        })
    }

    /// The entries of a category (compared by [`crate::tasks::normalize_category`]).
    pub fn by_category<'a>(&'a self, category: &str) -> impl Iterator<Item = &'a KbEntry> + 'a {
        let c = crate::tasks::normalize_category(category);
        self.entries
            .iter()
            .filter(move |e| crate::tasks::normalize_category(&e.category) == c)
    }

    /// The distinct categories, sorted.
    pub fn categories(&self) -> BTreeSet<&str> {
        self.entries.iter().map(|e| e.category.as_str()).collect()
    }

    /// The affordance vocabulary.
    pub fn vocabulary(&self) -> &BTreeSet<String> {
        &self.vocabulary
    }

    /// The task table.
    pub fn tasks(&self) -> &TaskTable {
        &self.tasks
    }

    /// Replaces the task table.
    pub fn set_tasks(&mut self, tasks: TaskTable) {
        self.tasks = tasks;
    }

    /// Where the knowledge base was loaded from.
    pub fn source(&self) -> &KbSource {
        &self.source
    }

    /// The tasks tried on the entry `key` (see [`TaskTable::applicable_tasks`]).
    pub fn applicable_tasks(&self, key: &str) -> Result<Vec<&TaskDef>> {
        let e = self.entry(key)?;
        Ok(self
            .tasks
            .applicable_tasks(&e.category, &e.affordance_names()))
    }

    /// The task region of the entry `key` for `task`, on the reference image.
    pub fn task_region(&self, key: &str, task: &str) -> Result<TaskRegion> {
        let e = self.entry(key)?;
        let rule = self.tasks.rule(task)?;
        task_region(&e.object_mask, &e.affordances, rule)
    }
}

/// Turns an error that stopped loading into a problem.
fn fatal_problem(source: &KbSource, err: EngineError) -> Problem {
    let (file, kind) = match &err {
        EngineError::Io { path, source: io } if io.kind() == std::io::ErrorKind::NotFound => {
            (path.clone(), ProblemKind::MissingFile)
        }
        EngineError::Io { path, .. } | EngineError::Format { path, .. } => {
            (path.clone(), ProblemKind::Malformed)
        }
        _ => (source.primary_file(), ProblemKind::Malformed),
    };
    let message = match &err {
        EngineError::Format { message, .. } => message.clone(),
        EngineError::Io { source: io, .. } => io.to_string(),
        other => other.report().to_string(),
    };
    Problem {
        file,
        field: "(file)".to_string(),
        kind,
        message,
    }
}
