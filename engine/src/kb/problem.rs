//! Validation findings of a knowledge base, and the checks that produce them.
//!
//! Loaders never stop at the first problem: each check appends a [`Problem`]
//! naming the file and the manifest field it is about, and goes on.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use image::RgbImage;
use serde::Serialize;
use tog_kernels::BitMask;

/// What kind of problem a knowledge base has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProblemKind {
    /// A JSON file is unreadable, not JSON, or misses or mistypes a field.
    Malformed,
    /// A file named by the manifest does not exist.
    MissingFile,
    /// An image or mask file cannot be decoded.
    UnreadableImage,
    /// A mask's size differs from its image's size.
    SizeMismatch,
    /// An affordance is not in the knowledge base's vocabulary.
    UnknownAffordance,
    /// An object or affordance mask has no pixel.
    EmptyMask,
    /// Two entries share a key.
    DuplicateKey,
    /// A grasp has a non-finite value or a non-positive width/height.
    BadGrasp,
    /// A task rule names an affordance outside the vocabulary.
    UnknownTaskAffordance,
    /// An entry key cannot be used as a directory name.
    BadKey,
}

/// One finding: the file it is about, the field (a path into the manifest
/// such as `entries[2] (hammer_04).affordances.grasp`), its kind and a message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Problem {
    /// The file at fault (the image or mask for image problems, else the JSON file).
    pub file: PathBuf,
    /// The field of the manifest / annotation file the problem is in.
    pub field: String,
    /// The kind of problem.
    pub kind: ProblemKind,
    /// A human explanation, with what would fix it where known.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {}: {}",
            self.file.display(),
            self.field,
            self.message
        )
    }
}

/// Collects problems while loading.
#[derive(Debug, Default, Clone)]
pub struct Problems {
    list: Vec<Problem>,
}

impl Problems {
    /// Records one problem.
    pub fn push(
        &mut self,
        file: impl Into<PathBuf>,
        field: impl Into<String>,
        kind: ProblemKind,
        message: impl Into<String>,
    ) {
        self.list.push(Problem {
            file: file.into(),
            field: field.into(),
            kind,
            message: message.into(),
        });
    }

    /// Appends the problems of `other`, in order.
    pub fn extend(&mut self, other: Problems) {
        self.list.extend(other.list);
    }

    /// Number of problems so far.
    pub fn len(&self) -> usize {
        self.list.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    /// The recorded problems.
    pub fn into_vec(self) -> Vec<Problem> {
        self.list
    }
}

/// Loads an RGB image, recording a missing or unreadable file.
pub(crate) fn load_rgb(path: &Path, field: &str, problems: &mut Problems) -> Option<RgbImage> {
    open_image(path, field, problems).map(|img| img.to_rgb8())
}

/// Opens an image, recording a missing or undecodable file.
fn open_image(path: &Path, field: &str, problems: &mut Problems) -> Option<image::DynamicImage> {
    if !path.is_file() {
        problems.push(path, field, ProblemKind::MissingFile, "file does not exist");
        return None;
    }
    match crate::imageio::open_image(path) {
        Ok(img) => Some(img),
        Err(e) => {
            problems.push(
                path,
                field,
                ProblemKind::UnreadableImage,
                format!("cannot decode: {e}"),
            );
            None
        }
    }
}

/// Loads a mask image (any non-zero luma is set), recording a missing or
/// unreadable file, a size different from `(width, height)` and an empty mask.
pub(crate) fn load_mask(
    path: &Path,
    field: &str,
    size: Option<(usize, usize)>,
    problems: &mut Problems,
) -> Option<BitMask> {
    let gray = open_image(path, field, problems)?.to_luma8();
    let mask = BitMask::from_gray(&gray);
    check_mask(&mask, path, field, size, problems).then_some(mask)
}

/// Records a size mismatch against `size` (width, height) and an empty mask;
/// true when the mask passed both.
pub(crate) fn check_mask(
    mask: &BitMask,
    file: &Path,
    field: &str,
    size: Option<(usize, usize)>,
    problems: &mut Problems,
) -> bool {
    let mut ok = true;
    if let Some((w, h)) = size {
        if mask.dims() != (w, h) {
            let (mw, mh) = mask.dims();
            problems.push(
                file,
                field,
                ProblemKind::SizeMismatch,
                format!("mask is {mw}x{mh} but the image is {w}x{h}"),
            );
            ok = false;
        }
    }
    if mask.is_empty() {
        problems.push(file, field, ProblemKind::EmptyMask, "mask has no set pixel");
        ok = false;
    }
    ok
}

/// Records every grasp with a non-finite value or a non-positive width or height;
/// true when all passed.
pub(crate) fn check_grasps(
    grasps: &[[f64; 5]],
    file: &Path,
    field: &str,
    problems: &mut Problems,
) -> bool {
    let mut ok = true;
    for (i, g) in grasps.iter().enumerate() {
        let why = if g.iter().any(|v| !v.is_finite()) {
            Some("has a NaN or infinite value")
        } else if g[2] <= 0.0 || g[3] <= 0.0 {
            Some("has a non-positive width or height")
        } else {
            None
        };
        if let Some(why) = why {
            problems.push(
                file,
                format!("{field}[{i}]"),
                ProblemKind::BadGrasp,
                format!("grasp {g:?} (cx, cy, w, h, theta_rad) {why}"),
            );
            ok = false;
        }
    }
    ok
}

/// Records every affordance name not in `vocabulary`; true when all are known.
pub(crate) fn check_vocabulary(
    names: impl IntoIterator<Item = String>,
    vocabulary: &BTreeSet<String>,
    file: &Path,
    field: &str,
    problems: &mut Problems,
) -> bool {
    let mut ok = true;
    for n in names {
        if !vocabulary.contains(&n) {
            let known: Vec<&str> = vocabulary.iter().map(String::as_str).collect();
            problems.push(
                file,
                format!("{field}.{n}"),
                ProblemKind::UnknownAffordance,
                format!(
                    "affordance '{n}' is not in the vocabulary [{}]; add it to the vocabulary or rename it",
                    known.join(", ")
                ),
            );
            ok = false;
        }
    }
    ok
}

/// Whether `key` can name an entry directory: ASCII letters, digits, `_`, `-`, `.`,
/// not starting with `.`, at most 100 characters.
pub fn is_valid_key(key: &str) -> bool {
    !key.is_empty()
        && key.len() <= 100
        && !key.starts_with('.')
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}
