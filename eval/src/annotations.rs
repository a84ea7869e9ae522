//! Loader of TD-TOG / OS-TOG annotation files.
//!
//! The format is COCO detection JSON extended as in os_tog's
//! `data/JSON_STRUCTURE.md` (valerija-h/os_tog):
//!
//! ```text
//! { "images":      [{id, width, height, file_name, depth_name}],
//!   "categories":  [{id, name, supercategory}],          // name = subcategory, e.g. "hammer_04"
//!   "super_categories": [{id, name}],                    // e.g. "hammer" (optional here)
//!   "affordances": [{id, name}],                         // e.g. "grasp", "contain"
//!   "annotations": [{id, image_id, category_id, segmentation, area, bbox, iscrowd,
//!                    affordances: [{aff_id, segmentation}],
//!                    grasps: [[cx, cy, w, h, t], …], grasps_id: [int, …]}] }
//! ```
//!
//! Grasps are `(cx, cy, w, h, t)` in pixels with `t` in **radians** in
//! [−π/2, π/2] (os_tog `parse_grasps` / `vertices_to_5D_grasp_pose`); the
//! rectangle has side `w` along direction `t` and `h` across it (os_tog
//! `get_points`). An angle beyond ±2π is rejected as "degrees?".
//! Segmentations are polygons or RLE (see [`crate::segm`]).
//!
//! Where pycocotools is silent: a missing `area` defaults to the mask's
//! pixel area (pycocotools' COCOeval would raise), `iscrowd` defaults to 0,
//! and two affordance masks with the same `aff_id` on one annotation are
//! united. Every problem is an [`EvalError::Annotation`](crate::EvalError)
//! naming the record (index and id) and the field.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};
use tog_kernels::rle::Rle;

use crate::json::{self, AnnRecord, Origin};
use crate::{EvalError, Result};

/// One scene image.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// COCO image id.
    pub id: i64,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB file, relative to the split directory.
    pub file_name: String,
    /// Aligned depth file, relative to the split directory, when given.
    pub depth_name: Option<String>,
}

/// One object category (a TD-TOG *subcategory* such as `hammer_04`).
#[derive(Debug, Clone, PartialEq)]
pub struct Category {
    /// COCO category id.
    pub id: i64,
    /// Name, e.g. `hammer_04` (the knowledge-base key).
    pub name: String,
    /// Its super-category, e.g. `hammer` (the paper's "category"): the
    /// `supercategory` field, or the name without a trailing `_<digits>`.
    pub supercategory: String,
}

/// A ground-truth grasp rectangle `(cx, cy, w, h, θ)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtGrasp {
    /// Centre column (pixels).
    pub cx: f64,
    /// Centre row (pixels).
    pub cy: f64,
    /// Side along `theta_rad` (jaw opening, pixels).
    pub w: f64,
    /// Side across `theta_rad` (finger width, pixels).
    pub h: f64,
    /// Angle in radians.
    pub theta_rad: f64,
}

/// One affordance mask of an annotation.
#[derive(Debug, Clone, PartialEq)]
pub struct AffordanceMask {
    /// Affordance id (into the file's `affordances`).
    pub aff_id: i64,
    /// Affordance name, e.g. `grasp`.
    pub name: String,
    /// The mask.
    pub mask: Rle,
}

/// One annotated object instance.
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    /// COCO annotation id.
    pub id: i64,
    /// Its image.
    pub image_id: i64,
    /// Its category.
    pub category_id: i64,
    /// Object mask (polygons rasterised, as pycocotools `annToRLE`).
    pub mask: Rle,
    /// The `area` field (or the mask area when absent); COCOeval's area ranges use it.
    pub area: f64,
    /// Crowd region (ignored by COCOeval matching; never a trial target).
    pub iscrowd: bool,
    /// Affordance masks, in file order (same `aff_id` united).
    pub affordances: Vec<AffordanceMask>,
    /// Grasp rectangles.
    pub grasps: Vec<GtGrasp>,
    /// Grasp ids (empty when the file has none).
    pub grasps_id: Vec<i64>,
}

/// A whole annotation file.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The file it was read from.
    pub path: PathBuf,
    /// Images in file order.
    pub images: Vec<Image>,
    /// Categories in file order.
    pub categories: Vec<Category>,
    /// `affordances` id → name.
    pub affordance_names: BTreeMap<i64, String>,
    /// `super_categories` id → name (may be empty).
    pub super_categories: BTreeMap<i64, String>,
    /// Annotations in file order.
    pub annotations: Vec<Annotation>,
    image_index: HashMap<i64, usize>,
    category_index: HashMap<i64, usize>,
    by_image: HashMap<i64, Vec<usize>>,
    ann_index: HashMap<i64, usize>,
}

impl Dataset {
    /// Reads and validates an annotation file.
    pub fn load(path: &Path) -> Result<Dataset> {
        let text = std::fs::read_to_string(path).map_err(|e| EvalError::io(path, e))?;
        Self::from_json_str(&text, path)
    }

    /// Parses annotation JSON; `path` names the source in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Dataset> {
        let root: Value = serde_json::from_str(text).map_err(|e| EvalError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let top = AnnRecord {
            path,
            record: "top level".into(),
        };
        let root = json::object(&top, "(root)", &root)?;

        let mut affordance_names = BTreeMap::new();
        if let Some(v) = root.get("affordances") {
            for (i, a) in json::array(&top, "affordances", v)?.iter().enumerate() {
                let (o, m, id) = open_record(path, "affordances", i, a)?;
                let name = json::req_string(&o, m, "name")?.to_string();
                if affordance_names.insert(id, name).is_some() {
                    return Err(o.err("id", format!("duplicate affordance id {id}")));
                }
            }
        }
        let mut super_categories = BTreeMap::new();
        if let Some(v) = root.get("super_categories") {
            for (i, a) in json::array(&top, "super_categories", v)?.iter().enumerate() {
                let (o, m, id) = open_record(path, "super_categories", i, a)?;
                let name = json::req_string(&o, m, "name")?.to_string();
                super_categories.insert(id, name);
            }
        }

        let mut images = Vec::new();
        let mut image_index = HashMap::new();
        for (i, v) in top_array(&top, root, "images")?.iter().enumerate() {
            let (_, m, id) = open_record(path, "images", i, v)?;
            let o = id_record(path, "images", i, id);
            let width = json::req_uint(&o, m, "width")?;
            let height = json::req_uint(&o, m, "height")?;
            if width == 0 || height == 0 {
                return Err(o.err(
                    "width",
                    format!("image is {width}x{height}; both sides must be positive"),
                ));
            }
            let file_name = json::req_string(&o, m, "file_name")?.to_string();
            let depth_name = match m.get("depth_name") {
                None | Some(Value::Null) => None,
                Some(d) => Some(json::string(&o, "depth_name", d)?.to_string()),
            };
            if image_index.insert(id, images.len()).is_some() {
                return Err(o.err("id", format!("duplicate image id {id}")));
            }
            images.push(Image {
                id,
                width,
                height,
                file_name,
                depth_name,
            });
        }

        let mut categories = Vec::new();
        let mut category_index = HashMap::new();
        for (i, v) in top_array(&top, root, "categories")?.iter().enumerate() {
            let (_, m, id) = open_record(path, "categories", i, v)?;
            let o = id_record(path, "categories", i, id);
            let name = json::req_string(&o, m, "name")?.to_string();
            let supercategory = match m.get("supercategory") {
                Some(Value::String(s)) if !s.is_empty() => s.clone(),
                None | Some(Value::Null) | Some(Value::String(_)) => {
                    strip_subcategory_suffix(&name).to_string()
                }
                Some(other) => {
                    return Err(o.err(
                        "supercategory",
                        format!("expected a string, found {}", json::kind(other)),
                    ))
                }
            };
            if category_index.insert(id, categories.len()).is_some() {
                return Err(o.err("id", format!("duplicate category id {id}")));
            }
            categories.push(Category {
                id,
                name,
                supercategory,
            });
        }

        let mut annotations = Vec::new();
        let mut by_image: HashMap<i64, Vec<usize>> = HashMap::new();
        let mut ann_ids = HashMap::new();
        for (i, v) in top_array(&top, root, "annotations")?.iter().enumerate() {
            let ann = parse_annotation(
                path,
                i,
                v,
                &images,
                &image_index,
                &category_index,
                &affordance_names,
            )?;
            if ann_ids.insert(ann.id, i).is_some() {
                let o = id_record(path, "annotations", i, ann.id);
                return Err(o.err("id", format!("duplicate annotation id {}", ann.id)));
            }
            by_image
                .entry(ann.image_id)
                .or_default()
                .push(annotations.len());
            annotations.push(ann);
        }
        Ok(Dataset {
            path: path.to_path_buf(),
            images,
            categories,
            affordance_names,
            super_categories,
            annotations,
            image_index,
            category_index,
            by_image,
            ann_index: ann_ids,
        })
    }

    /// The image with COCO id `id`.
    pub fn image(&self, id: i64) -> Option<&Image> {
        self.image_index.get(&id).map(|&i| &self.images[i])
    }

    /// The category with COCO id `id`.
    pub fn category(&self, id: i64) -> Option<&Category> {
        self.category_index.get(&id).map(|&i| &self.categories[i])
    }

    /// The annotations of image `image_id`, in file order.
    pub fn annotations_of(&self, image_id: i64) -> impl Iterator<Item = &Annotation> {
        self.by_image
            .get(&image_id)
            .into_iter()
            .flatten()
            .map(|&i| &self.annotations[i])
    }

    /// The annotation with COCO id `id`.
    pub fn annotation(&self, id: i64) -> Option<&Annotation> {
        self.ann_index.get(&id).map(|&i| &self.annotations[i])
    }

    /// The category of an annotation (always present: checked on load).
    pub fn category_of(&self, ann: &Annotation) -> Option<&Category> {
        self.category(ann.category_id)
    }
}

/// `hammer_04` → `hammer`, `dish_brush_01` → `dish_brush`; names without a
/// trailing `_<digits>` are returned unchanged.
pub fn strip_subcategory_suffix(name: &str) -> &str {
    match name.rsplit_once('_') {
        Some((head, tail))
            if !head.is_empty() && !tail.is_empty() && tail.bytes().all(|b| b.is_ascii_digit()) =>
        {
            head
        }
        _ => name,
    }
}

/// The trailing `_<digits>` of a subcategory name (`hammer_04` → `04`), if any.
pub fn subcategory_suffix(name: &str) -> Option<&str> {
    match name.rsplit_once('_') {
        Some((head, tail))
            if !head.is_empty() && !tail.is_empty() && tail.bytes().all(|b| b.is_ascii_digit()) =>
        {
            Some(tail)
        }
        _ => None,
    }
}

/// The required top-level array `key`.
fn top_array<'v>(
    top: &AnnRecord<'_>,
    root: &'v Map<String, Value>,
    key: &str,
) -> Result<&'v Vec<Value>> {
    json::array(top, key, json::req(top, root, key)?)
}

/// The origin of record `i` (COCO id `id`) of the top-level array `list`.
fn id_record<'p>(path: &'p Path, list: &str, i: usize, id: i64) -> AnnRecord<'p> {
    AnnRecord {
        path,
        record: format!("{list}[{i}] (id {id})"),
    }
}

/// Record `i` of the top-level array `list`: its origin, its object and its `id`.
fn open_record<'p, 'v>(
    path: &'p Path,
    list: &str,
    i: usize,
    v: &'v Value,
) -> Result<(AnnRecord<'p>, &'v Map<String, Value>, i64)> {
    let o = AnnRecord {
        path,
        record: format!("{list}[{i}]"),
    };
    let m = json::object(&o, "(record)", v)?;
    let id = json::req_int(&o, m, "id")?;
    Ok((o, m, id))
}

fn parse_annotation(
    path: &Path,
    i: usize,
    v: &Value,
    images: &[Image],
    image_index: &HashMap<i64, usize>,
    category_index: &HashMap<i64, usize>,
    affordance_names: &BTreeMap<i64, String>,
) -> Result<Annotation> {
    let (_, m, id) = open_record(path, "annotations", i, v)?;
    let o = id_record(path, "annotations", i, id);
    let image_id = json::req_int(&o, m, "image_id")?;
    let o = AnnRecord {
        path,
        record: format!("annotations[{i}] (id {id}, image_id {image_id})"),
    };
    let image = image_index
        .get(&image_id)
        .map(|&k| &images[k])
        .ok_or_else(|| o.err("image_id", format!("no image with id {image_id}")))?;
    let category_id = json::req_int(&o, m, "category_id")?;
    if !category_index.contains_key(&category_id) {
        return Err(o.err("category_id", format!("no category with id {category_id}")));
    }
    let (h, w) = (image.height, image.width);
    let mask = crate::segm::parse(&o, "segmentation", json::req(&o, m, "segmentation")?, h, w)?;
    let area = match m.get("area") {
        None | Some(Value::Null) => mask.area() as f64,
        Some(a) => json::num(&o, "area", a)?,
    };
    let iscrowd = match m.get("iscrowd") {
        None | Some(Value::Null) => false,
        Some(Value::Bool(b)) => *b,
        Some(x) => match json::int(&o, "iscrowd", x)? {
            0 => false,
            1 => true,
            n => return Err(o.err("iscrowd", format!("expected 0 or 1, found {n}"))),
        },
    };
    let mut affordances: Vec<AffordanceMask> = Vec::new();
    if let Some(v) = m.get("affordances") {
        for (j, a) in json::array(&o, "affordances", v)?.iter().enumerate() {
            let f = format!("affordances[{j}]");
            let am = json::object(&o, &f, a)?;
            let aff_id = json::int(
                &o,
                &format!("{f}.aff_id"),
                am.get("aff_id")
                    .ok_or_else(|| o.err(&format!("{f}.aff_id"), "missing".into()))?,
            )?;
            let name = affordance_names
                .get(&aff_id)
                .ok_or_else(|| {
                    o.err(
                        &format!("{f}.aff_id"),
                        format!("no affordance with id {aff_id} in the file's `affordances`"),
                    )
                })?
                .clone();
            let sf = format!("{f}.segmentation");
            let sv = am
                .get("segmentation")
                .ok_or_else(|| o.err(&sf, "missing".into()))?;
            let am_rle = crate::segm::parse(&o, &sf, sv, h, w)?;
            match affordances.iter_mut().find(|x| x.aff_id == aff_id) {
                Some(prev) => {
                    prev.mask = tog_kernels::rle::merge(&[prev.mask.clone(), am_rle], false)
                        .map_err(|e| o.err(&sf, e.to_string()))?
                }
                None => affordances.push(AffordanceMask {
                    aff_id,
                    name,
                    mask: am_rle,
                }),
            }
        }
    }
    let mut grasps = Vec::new();
    if let Some(v) = m.get("grasps") {
        for (j, g) in json::array(&o, "grasps", v)?.iter().enumerate() {
            let f = format!("grasps[{j}]");
            let vals = json::array(&o, &f, g)?;
            if vals.len() != 5 {
                return Err(o.err(
                    &f,
                    format!(
                        "expected [cx, cy, w, h, theta], found {} values",
                        vals.len()
                    ),
                ));
            }
            let mut x = [0.0; 5];
            for (k, val) in vals.iter().enumerate() {
                x[k] = json::num(&o, &format!("{f}[{k}]"), val)?;
            }
            if x[2] < 0.0 || x[3] < 0.0 {
                return Err(o.err(&f, format!("grasp size {}x{} is negative", x[2], x[3])));
            }
            if x[4].abs() > 2.0 * std::f64::consts::PI {
                return Err(o.err(
                    &format!("{f}[4]"),
                    format!(
                        "angle {} is beyond ±2π: grasp angles are radians (degrees given?)",
                        x[4]
                    ),
                ));
            }
            grasps.push(GtGrasp {
                cx: x[0],
                cy: x[1],
                w: x[2],
                h: x[3],
                theta_rad: x[4],
            });
        }
    }
    let mut grasps_id = Vec::new();
    if let Some(v) = m.get("grasps_id") {
        for (j, g) in json::array(&o, "grasps_id", v)?.iter().enumerate() {
            grasps_id.push(json::int(&o, &format!("grasps_id[{j}]"), g)?);
        }
        if grasps_id.len() != grasps.len() {
            return Err(o.err(
                "grasps_id",
                format!("{} ids for {} grasps", grasps_id.len(), grasps.len()),
            ));
        }
    }
    Ok(Annotation {
        id,
        image_id,
        category_id,
        mask,
        area,
        iscrowd,
        affordances,
        grasps,
        grasps_id,
    })
}
