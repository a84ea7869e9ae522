//! The part of loading every source shares: from entry descriptions (paths or
//! decoded masks) to validated [`KbEntry`]s, with every problem recorded.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use tog_kernels::BitMask;

use super::problem::{check_grasps, check_mask, check_vocabulary, load_mask, load_rgb};
use super::{KbEntry, ProblemKind, Problems};
use crate::tasks::{TaskRule, TaskTable};

/// Where a mask comes from.
#[derive(Debug, Clone)]
pub(crate) enum MaskSrc {
    /// A mask image file.
    File(PathBuf),
    /// A mask already decoded (e.g. from a COCO segmentation in `file`).
    Decoded(BitMask),
}

/// An entry as a source describes it, before images are read.
#[derive(Debug, Clone)]
pub(crate) struct RawEntry {
    pub key: String,
    pub category: String,
    pub subcategory: String,
    pub description: String,
    /// `None` when the source did not name it (a problem is already recorded).
    pub image: Option<PathBuf>,
    /// `None` when the source did not give it (a problem is already recorded).
    pub mask: Option<MaskSrc>,
    pub affordances: Vec<(String, MaskSrc)>,
    pub grasps: Vec<[f64; 5]>,
    /// The manifest / annotation file the entry is described in.
    pub origin: PathBuf,
    /// The field prefix of the entry in `origin`, e.g. `entries[3] (hammer_04)`.
    pub field: String,
    /// Whether the description already failed (a problem was recorded).
    pub broken: bool,
    /// Whether the source gives the key field twice (a problem was
    /// recorded): the key is ambiguous, so it is not compared with others'.
    pub key_repeated: bool,
}

/// Reads and validates every entry; an entry with any problem is left out.
///
/// Entries are decoded in parallel (rayon); problems keep the source order.
pub(crate) fn assemble(
    raws: Vec<RawEntry>,
    vocabulary: &BTreeSet<String>,
    problems: &mut Problems,
) -> Vec<KbEntry> {
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    let firsts: Vec<Option<String>> = raws
        .iter()
        .map(|raw| match seen.get(&raw.key) {
            _ if raw.key_repeated => None,
            Some(first) => Some(first.clone()),
            None => {
                seen.insert(raw.key.clone(), raw.field.clone());
                None
            }
        })
        .collect();
    let results: Vec<(Option<KbEntry>, Problems)> = raws
        .into_par_iter()
        .zip(firsts)
        .map(|(raw, first)| {
            let mut local = Problems::default();
            let entry = assemble_one(raw, first, vocabulary, &mut local);
            (entry, local)
        })
        .collect();
    let mut out = Vec::with_capacity(results.len());
    for (entry, local) in results {
        problems.extend(local);
        out.extend(entry);
    }
    out
}

/// One entry; `first` names the entry that already uses the key, if any.
fn assemble_one(
    raw: RawEntry,
    first: Option<String>,
    vocabulary: &BTreeSet<String>,
    problems: &mut Problems,
) -> Option<KbEntry> {
    if let Some(first) = first {
        problems.push(
            &raw.origin,
            format!("{}.key", raw.field),
            ProblemKind::DuplicateKey,
            format!("key {:?} is already used by {first}", raw.key),
        );
    }
    let image = raw
        .image
        .as_ref()
        .and_then(|p| load_rgb(p, &format!("{}.image", raw.field), problems));
    let size = image
        .as_ref()
        .map(|i| (i.width() as usize, i.height() as usize));
    let mask_field = format!("{}.mask", raw.field);
    let mask = raw
        .mask
        .as_ref()
        .and_then(|m| resolve(m, &raw.origin, &mask_field, size, problems));
    // Without a readable image, affordance masks are still checked against the object mask.
    let size = size.or_else(|| mask.as_ref().map(BitMask::dims));
    let names = raw.affordances.iter().map(|(n, _)| n.clone());
    let aff_field = format!("{}.affordances", raw.field);
    check_vocabulary(names, vocabulary, &raw.origin, &aff_field, problems);
    let mut affordances = BTreeMap::new();
    for (name, src) in &raw.affordances {
        let field = format!("{}.affordances.{name}", raw.field);
        if affordances.contains_key(name) {
            problems.push(
                &raw.origin,
                &field,
                ProblemKind::Malformed,
                format!("affordance '{name}' is given twice"),
            );
            continue;
        }
        if let Some(m) = resolve(src, &raw.origin, &field, size, problems) {
            affordances.insert(name.clone(), m);
        }
    }
    let grasp_field = format!("{}.grasps", raw.field);
    check_grasps(&raw.grasps, &raw.origin, &grasp_field, problems);
    let (Some(image), Some(object_mask), Some(image_path)) = (image, mask, raw.image) else {
        return None;
    };
    if raw.broken || !problems.is_empty() {
        return None;
    }
    Some(KbEntry {
        key: raw.key,
        category: raw.category,
        subcategory: raw.subcategory,
        description: raw.description,
        image_path,
        image,
        object_mask,
        affordances,
        grasps: raw.grasps,
    })
}

fn resolve(
    src: &MaskSrc,
    origin: &Path,
    field: &str,
    size: Option<(usize, usize)>,
    problems: &mut Problems,
) -> Option<BitMask> {
    match src {
        MaskSrc::File(p) => load_mask(p, field, size, problems),
        MaskSrc::Decoded(m) => check_mask(m, origin, field, size, problems).then(|| m.clone()),
    }
}

/// Records every rule of `tasks` naming an affordance outside `vocabulary`.
pub(crate) fn check_task_affordances(
    tasks: &TaskTable,
    vocabulary: &BTreeSet<String>,
    file: &Path,
    problems: &mut Problems,
) {
    for (i, t) in tasks.tasks().iter().enumerate() {
        if let TaskRule::Requires(a) | TaskRule::Excludes(a) = &t.rule {
            if !vocabulary.contains(a) {
                problems.push(
                    file,
                    format!("tasks[{i}] ({}).rule", t.name),
                    ProblemKind::UnknownTaskAffordance,
                    format!(
                        "rule '{}' names affordance '{a}', which is not in the vocabulary",
                        t.rule
                    ),
                );
            }
        }
    }
}

/// The category of a TD-TOG style key: the key without a trailing `_NN`.
pub(crate) fn category_from_key(key: &str) -> String {
    match key.rsplit_once('_') {
        Some((head, tail)) if !head.is_empty() && tail.chars().all(|c| c.is_ascii_digit()) => {
            head.to_string()
        }
        _ => key.to_string(),
    }
}
