//! Malformed annotation and prediction files: each error names the record
//! and the field.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use serde_json::{json, Value};
use tog_eval::annotations::Dataset;
use tog_eval::predictions;

fn base() -> Value {
    json!({
        "images": [{"id": 1, "width": 8, "height": 6, "file_name": "a.png", "depth_name": "a_d.png"}],
        "categories": [{"id": 1, "name": "hammer_01", "supercategory": "hammer"}],
        "affordances": [{"id": 1, "name": "grasp"}],
        "annotations": [{
            "id": 5, "image_id": 1, "category_id": 1, "iscrowd": 0, "area": 6.0,
            "segmentation": [[1.0, 1.0, 4.0, 1.0, 4.0, 3.0, 1.0, 3.0]],
            "affordances": [{"aff_id": 1, "segmentation": {"size": [6, 8], "counts": [8, 3, 3, 3, 31]}}],
            "grasps": [[2.5, 2.0, 3.0, 1.0, 0.1]], "grasps_id": [1]
        }]
    })
}

fn load_err(v: &Value) -> String {
    match Dataset::from_json_str(&v.to_string(), Path::new("ann.json")) {
        Ok(_) => panic!("accepted a malformed file"),
        Err(e) => e.to_string(),
    }
}

fn has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "{msg:?} lacks {p:?}");
    }
}

#[test]
fn the_base_file_loads() {
    let ds = Dataset::from_json_str(&base().to_string(), Path::new("ann.json")).unwrap();
    let a = &ds.annotations[0];
    assert_eq!(a.mask.area(), 6); // pycocotools rasterises this rectangle to 3x2 pixels
    assert_eq!(a.affordances[0].mask.area(), 6);
    assert_eq!(a.grasps.len(), 1);
    assert_eq!(ds.images[0].depth_name.as_deref(), Some("a_d.png"));
    assert_eq!(ds.categories[0].supercategory, "hammer");
}

#[test]
fn annotation_errors_name_record_and_field() {
    let mut v = base();
    v["annotations"][0]["grasps"][0] = json!([1.0, 2.0, 3.0]);
    has(
        &load_err(&v),
        &[
            "ann.json",
            "annotations[0] (id 5, image_id 1)",
            "`grasps[0]`",
            "found 3 values",
        ],
    );

    let mut v = base();
    v["annotations"][0]["grasps"][0][4] = json!(45.0);
    has(&load_err(&v), &["`grasps[0][4]`", "radians"]);

    let mut v = base();
    v["annotations"][0]["image_id"] = json!(9);
    has(
        &load_err(&v),
        &[
            "annotations[0] (id 5, image_id 9)",
            "`image_id`",
            "no image with id 9",
        ],
    );

    let mut v = base();
    v["annotations"][0]["segmentation"] = json!({"size": [6, 8], "counts": [8, 3, 3]});
    has(&load_err(&v), &["`segmentation.counts`", "sum"]);

    let mut v = base();
    v["annotations"][0]["segmentation"] = json!({"size": [5, 8], "counts": "abc"});
    has(&load_err(&v), &["`segmentation.size`", "5x8"]);

    let mut v = base();
    v["annotations"][0]["segmentation"] = json!([[1.0, 2.0, 3.0, 4.0, 5.0]]);
    has(&load_err(&v), &["`segmentation[0]`", "even number"]);

    let mut v = base();
    v["annotations"][0]["affordances"][0]["aff_id"] = json!(3);
    has(
        &load_err(&v),
        &["`affordances[0].aff_id`", "no affordance with id 3"],
    );

    let mut v = base();
    v["annotations"][0]["grasps_id"] = json!([1, 2]);
    has(&load_err(&v), &["`grasps_id`", "2 ids for 1 grasps"]);

    let mut v = base();
    v["annotations"][0]["iscrowd"] = json!(2);
    has(&load_err(&v), &["`iscrowd`", "0 or 1"]);

    let mut v = base();
    v["images"][0]["width"] = json!("eight");
    has(
        &load_err(&v),
        &["images[0] (id 1)", "`width`", "expected an integer"],
    );

    let mut v = base();
    v["categories"][0].as_object_mut().unwrap().remove("name");
    has(
        &load_err(&v),
        &["categories[0] (id 1)", "`name`", "missing"],
    );

    let mut v = base();
    v["annotations"][0]["category_id"] = json!(4);
    has(&load_err(&v), &["`category_id`", "no category with id 4"]);

    has(
        &match Dataset::from_json_str("{\"images\": [", Path::new("x.json")) {
            Ok(_) => panic!(),
            Err(e) => e.to_string(),
        },
        &["x.json", "not valid JSON"],
    );
}

fn pred_err(ds: &Dataset, text: &str) -> String {
    match predictions::parse(text.as_bytes(), Path::new("p.jsonl"), ds) {
        Ok(_) => panic!("accepted a malformed predictions file: {text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn prediction_errors_name_line_and_field() {
    let ds = Dataset::from_json_str(&base().to_string(), Path::new("ann.json")).unwrap();
    let good = r#"{"image_id":1,"object":"hammer_01","task":"transport","grasp":[1,2,3,4,0.5]}"#;
    let ok = predictions::parse(format!("{good}\n").as_bytes(), Path::new("p.jsonl"), &ds).unwrap();
    assert_eq!(ok.records[0].annotation_id, 5); // resolved from the object name

    has(
        &pred_err(
            &ds,
            &format!(
                "{good}\n{{\"image_id\":7,\"object\":\"hammer_01\",\"task\":\"transport\"}}\n"
            ),
        ),
        &["p.jsonl", "line 2", "`image_id`", "no image with id 7"],
    );
    has(
        &pred_err(
            &ds,
            r#"{"image_id":1,"object":"pen_01","task":"transport"}"#,
        ),
        &["line 1", "`object`", "no object \"pen_01\""],
    );
    has(
        &pred_err(
            &ds,
            r#"{"image_id":1,"object":"hammer_01","task":"transport","task_region":{"size":[6,8],"counts":"zz"}}"#,
        ),
        &[
            "line 1",
            "(image 1, object hammer_01, task transport)",
            "`task_region.counts`",
        ],
    );
    has(
        &pred_err(
            &ds,
            r#"{"image_id":1,"object":"hammer_01","task":"transport","segments":[{"segmentation":{"size":[6,8],"counts":[48]}}]}"#,
        ),
        &["`segments[0].score`", "missing"],
    );
    has(
        &pred_err(
            &ds,
            r#"{"image_id":1,"object":"hammer_01","annotation_id":6,"task":"transport"}"#,
        ),
        &["`annotation_id`", "no annotation 6"],
    );
    has(
        &pred_err(&ds, &format!("{{\"image_id\": 1,\n{good}\n")),
        &["line 1", "not valid JSON"],
    );
    has(
        &pred_err(&ds, r#"{"object":"hammer_01","task":"transport"}"#),
        &["line 1", "`image_id`", "missing"],
    );

    // Only a truncated *last* line without a newline is tolerated.
    let f = predictions::parse(
        format!("{good}\n{{\"image_id\": 1, \"obj").as_bytes(),
        Path::new("p.jsonl"),
        &ds,
    )
    .unwrap();
    assert_eq!(f.records.len(), 1);
    assert_eq!(f.truncated_line, Some(2));
}

#[test]
fn records_for_unknown_or_repeated_trials_are_rejected() {
    let ds = Dataset::from_json_str(&base().to_string(), Path::new("ann.json")).unwrap();
    let opts = tog_eval::score::ScoreOptions::default();
    let line = r#"{"image_id":1,"object":"hammer_01","task":"cutting"}"#;
    let f = predictions::parse(format!("{line}\n").as_bytes(), Path::new("p.jsonl"), &ds).unwrap();
    let err = tog_eval::score::score(&ds, &f, &opts)
        .unwrap_err()
        .to_string();
    has(&err, &["p.jsonl", "line 1", "not applicable"]);
    let line = r#"{"image_id":1,"object":"hammer_01","task":"transport"}"#;
    let f = predictions::parse(
        format!("{line}\n{line}\n").as_bytes(),
        Path::new("p.jsonl"),
        &ds,
    )
    .unwrap();
    let err = tog_eval::score::score(&ds, &f, &opts)
        .unwrap_err()
        .to_string();
    has(&err, &["line 2", "second record"]);
}
