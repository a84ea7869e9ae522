//! A TD-TOG reference split: COCO detection JSON extended with top-level
//! `affordances: [{id, name}]` and `super_categories`, and per annotation
//! `affordances: [{aff_id, segmentation}]` and `grasps: [[cx, cy, w, h, t]]`
//! (`t` in radians, os_tog `parse_grasps`), plus a directory of images.
//!
//! One entry per annotation. Key = the category's `name` (a subcategory such
//! as `hammer_04`); category = the category's `supercategory` (a name, or an
//! id into `super_categories`), else the key without its trailing `_NN`;
//! description = the category's optional `description`, else the
//! category in words. Segmentations are COCO polygons or RLE (compressed or
//! uncompressed counts), decoded exactly as pycocotools (`tog_kernels::rle`)
//! at the image record's `height` × `width`. The vocabulary is the top-level
//! `affordances` list; an `aff_id` outside it is a problem.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde_json::Value;
use tog_kernels::polygon::polygons_to_rle;
use tog_kernels::rle::{CocoRle, Rle};
use tog_kernels::BitMask;

use super::assemble::{assemble, category_from_key, MaskSrc, RawEntry};
use super::manifest::parse_grasps;
use super::{KbSource, KnowledgeBase, Loaded, ProblemKind, Problems};
use crate::error::{EngineError, Result};
use crate::tasks::TaskTable;

/// Loads a TD-TOG split as a knowledge base.
pub(crate) fn load(json: &Path, images: &Path) -> Result<Loaded> {
    let text = std::fs::read_to_string(json).map_err(|e| EngineError::io(json, e))?;
    let (value, repeated) = super::json::parse(&text)
        .map_err(|e| EngineError::format(json, format!("not valid JSON: {e}")))?;
    let Some(top) = value.as_object() else {
        return Err(EngineError::format(
            json,
            "expected a COCO object {images, annotations, categories, affordances}",
        ));
    };
    let mut problems = Problems::default();
    for (field, d) in super::json::outside(&repeated, "") {
        problems.push(json, field, ProblemKind::Malformed, d.message());
    }
    let list = |name: &str, problems: &mut Problems| -> Vec<Value> {
        match top.get(name) {
            Some(Value::Array(a)) => a.clone(),
            None if name == "super_categories" => Vec::new(),
            _ => {
                problems.push(json, name, ProblemKind::Malformed, "expected a list");
                Vec::new()
            }
        }
    };
    let id_of = |v: &Value| v.get("id").and_then(Value::as_i64);
    let name_of = |v: &Value| v.get("name").and_then(Value::as_str).map(str::to_string);

    let mut affordance_names: BTreeMap<i64, String> = BTreeMap::new();
    for (i, a) in list("affordances", &mut problems).iter().enumerate() {
        match (id_of(a), name_of(a)) {
            (Some(id), Some(n)) => {
                affordance_names.insert(id, n);
            }
            _ => problems.push(
                json,
                format!("affordances[{i}]"),
                ProblemKind::Malformed,
                "expected {id, name}",
            ),
        }
    }
    let vocabulary: BTreeSet<String> = affordance_names.values().cloned().collect();
    let supers: BTreeMap<i64, String> = list("super_categories", &mut problems)
        .iter()
        .filter_map(|s| Some((id_of(s)?, name_of(s)?)))
        .collect();
    let mut categories: BTreeMap<i64, (String, Option<String>, Option<String>)> = BTreeMap::new();
    for (i, c) in list("categories", &mut problems).iter().enumerate() {
        let sup = match c.get("supercategory") {
            Some(Value::String(s)) => Some(s.clone()),
            Some(v) => v.as_i64().and_then(|id| supers.get(&id).cloned()),
            None => None,
        };
        let desc = c
            .get("description")
            .and_then(Value::as_str)
            .map(str::to_string);
        match (id_of(c), name_of(c)) {
            (Some(id), Some(n)) => {
                categories.insert(id, (n, sup, desc));
            }
            _ => problems.push(
                json,
                format!("categories[{i}]"),
                ProblemKind::Malformed,
                "expected {id, name, supercategory}",
            ),
        }
    }
    let mut image_records: BTreeMap<i64, (String, usize, usize)> = BTreeMap::new();
    for (i, im) in list("images", &mut problems).iter().enumerate() {
        let file = im.get("file_name").and_then(Value::as_str);
        let w = im.get("width").and_then(Value::as_u64);
        let h = im.get("height").and_then(Value::as_u64);
        match (id_of(im), file, w, h) {
            (Some(id), Some(f), Some(w), Some(h)) => {
                image_records.insert(id, (f.to_string(), w as usize, h as usize));
            }
            _ => problems.push(
                json,
                format!("images[{i}]"),
                ProblemKind::Malformed,
                "expected {id, file_name, width, height}",
            ),
        }
    }

    let mut raws = Vec::new();
    for (i, ann) in list("annotations", &mut problems).iter().enumerate() {
        let before = problems.len();
        let cat = ann
            .get("category_id")
            .and_then(Value::as_i64)
            .and_then(|c| categories.get(&c));
        let key = cat.map(|c| c.0.clone()).unwrap_or_default();
        let field = format!(
            "annotations[{i}] ({})",
            if key.is_empty() { "?" } else { &key }
        );
        if cat.is_none() {
            problems.push(
                json,
                format!("{field}.category_id"),
                ProblemKind::Malformed,
                "no category with this id",
            );
        }
        let img = ann
            .get("image_id")
            .and_then(Value::as_i64)
            .and_then(|id| image_records.get(&id));
        let Some((file_name, w, h)) = img.cloned() else {
            problems.push(
                json,
                format!("{field}.image_id"),
                ProblemKind::Malformed,
                "no image with this id",
            );
            continue;
        };
        let mask = decode_segmentation(ann.get("segmentation"), h, w)
            .map_err(|m| {
                problems.push(
                    json,
                    format!("{field}.segmentation"),
                    ProblemKind::Malformed,
                    m,
                )
            })
            .ok();
        let mut affordances = Vec::new();
        if let Some(Value::Array(affs)) = ann.get("affordances") {
            for (j, a) in affs.iter().enumerate() {
                let aid = a.get("aff_id").and_then(Value::as_i64);
                let Some(name) = aid.and_then(|id| affordance_names.get(&id)) else {
                    problems.push(
                        json,
                        format!("{field}.affordances[{j}].aff_id"),
                        ProblemKind::UnknownAffordance,
                        format!("aff_id {aid:?} is not in the top-level affordances list"),
                    );
                    continue;
                };
                match decode_segmentation(a.get("segmentation"), h, w) {
                    Ok(m) => affordances.push((name.clone(), MaskSrc::Decoded(m))),
                    Err(m) => problems.push(
                        json,
                        format!("{field}.affordances[{j}].segmentation"),
                        ProblemKind::Malformed,
                        m,
                    ),
                }
            }
        }
        let grasps = match ann.get("grasps") {
            None => Vec::new(),
            Some(v) => parse_grasps(v).unwrap_or_else(|m| {
                problems.push(json, format!("{field}.grasps"), ProblemKind::Malformed, m);
                Vec::new()
            }),
        };
        let (category, description) = match cat {
            Some((name, sup, desc)) => {
                let category = sup.clone().unwrap_or_else(|| category_from_key(name));
                let d = desc.clone().unwrap_or_else(|| category.replace('_', " "));
                (category, d)
            }
            None => (String::new(), String::new()),
        };
        raws.push(RawEntry {
            subcategory: key.clone(),
            key,
            category,
            description,
            image: Some(images.join(file_name)),
            mask: mask.map(MaskSrc::Decoded),
            affordances,
            grasps,
            origin: json.to_path_buf(),
            field,
            broken: problems.len() != before,
            key_repeated: false,
        });
    }
    let entries = assemble(raws, &vocabulary, &mut problems);
    let source = KbSource::TdTog {
        json: json.to_path_buf(),
        images: images.to_path_buf(),
    };
    let kb = KnowledgeBase::assembled(entries, vocabulary, TaskTable::paper(), source);
    Ok(Loaded {
        kb,
        problems: problems.into_vec(),
    })
}

/// Decodes a COCO segmentation (polygon list, RLE object with compressed or
/// uncompressed counts) at `height` × `width`, as pycocotools `annToMask`.
pub fn decode_segmentation(
    seg: Option<&Value>,
    height: usize,
    width: usize,
) -> std::result::Result<BitMask, String> {
    let rle: Rle = match seg {
        Some(Value::Array(polys)) => {
            let mut out = Vec::with_capacity(polys.len());
            for p in polys {
                let coords: Option<Vec<f64>> = p
                    .as_array()
                    .map(|a| a.iter().filter_map(Value::as_f64).collect());
                match coords {
                    Some(c) if c.len() >= 6 && c.len() % 2 == 0 => out.push(c),
                    _ => {
                        return Err(
                            "expected polygons [x0, y0, x1, y1, ...] with ≥ 3 points".to_string()
                        )
                    }
                }
            }
            if out.is_empty() {
                return Err("empty polygon list".to_string());
            }
            polygons_to_rle(&out, height, width).map_err(|e| e.to_string())?
        }
        Some(v @ Value::Object(_)) => {
            let coco: CocoRle =
                serde_json::from_value(v.clone()).map_err(|e| format!("bad RLE: {e}"))?;
            if coco.size != [height, width] {
                return Err(format!(
                    "RLE size {:?} differs from the image's [height, width] [{height}, {width}]",
                    coco.size
                ));
            }
            Rle::try_from(coco).map_err(|e| e.to_string())?
        }
        _ => return Err("expected COCO polygons or an RLE object".to_string()),
    };
    rle.decode().map_err(|e| e.to_string())
}
