//! `tog parity s2anet` on the committed reference (tests/fixtures/parity/s2anet:
//! the torch port of mmrotate's S²A-Net in tools/parity/s2anet.py with the
//! tiny weights of tests/fixtures/s2anet, two small images, written by
//! tools/parity/reference_taps.py), from safetensors and from the `.pth`;
//! perturbed weights name the first diverging stage; `or_conv.indices` is
//! read from a `.pth`; a FAM deeper than the ODM loads completely.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};

use common::fixture_path;
use common::parity::{assert_all_pass, assert_diverges_at, parity, perturbed, row};

fn reference() -> PathBuf {
    fixture_path("parity/s2anet/ref.safetensors")
}

fn weights() -> PathBuf {
    fixture_path("s2anet/tiny.safetensors")
}

fn expected_taps() -> Vec<String> {
    let lv = ["p3", "p4", "p5", "p6", "p7"];
    let mut out = Vec::new();
    for i in 0..2 {
        let mut t = vec!["input".to_string()];
        t.extend((2..6).map(|c| format!("backbone.c{c}")));
        t.extend(lv.iter().map(|l| format!("fpn.{l}")));
        for l in lv {
            t.extend([format!("fam.{l}.cls"), format!("fam.{l}.reg")]);
        }
        t.extend(lv.iter().map(|l| format!("fam.{l}.rois")));
        t.extend(lv.iter().map(|l| format!("align.{l}")));
        for l in lv {
            t.extend(["or_feat", "pooled", "cls", "reg"].map(|s| format!("odm.{l}.{s}")));
        }
        t.extend(["dets.boxes", "dets.scores", "dets.labels"].map(String::from));
        out.extend(t.into_iter().map(|n| format!("image{i}.{n}")));
    }
    out
}

fn status<'a>(run: &'a common::parity::ParityRun, tap: &str) -> &'a str {
    row(run, tap)["status"].as_str().unwrap()
}

#[test]
fn every_tap_matches_mmrotate_from_safetensors() {
    let run = parity("s2anet", &[&weights()], &reference(), &[]);
    let taps = assert_all_pass(&run);
    assert_eq!(taps, expected_taps());
    assert!(run.stdout.contains("pass: all 106 taps"), "{}", run.stdout);
    // Detections are there to compare (a set of 26 and one of 17).
    assert_eq!(
        row(&run, "image0.dets.boxes")["shape"],
        serde_json::json!([26, 5])
    );
    assert_eq!(
        row(&run, "image1.dets.scores")["shape"],
        serde_json::json!([17])
    );
    assert!(
        run.stderr.contains("or_conv.indices rebuilt"),
        "{}",
        run.stderr
    );
}

#[test]
fn the_pth_loads_completely_with_its_int32_indices() {
    let run = parity(
        "s2anet",
        &[&fixture_path("s2anet/tiny.pth")],
        &reference(),
        &[],
    );
    assert_eq!(assert_all_pass(&run), expected_taps());
    assert!(!run.stderr.contains("skipping"), "{}", run.stderr);
    assert!(
        run.stderr
            .contains("133 tensors used; or_conv.indices from the checkpoint; unused: 17 BatchNorm counters\n"),
        "{}",
        run.stderr
    );
}

#[test]
fn or_conv_indices_from_a_pth_are_the_ones_used() {
    // tiny.safetensors has no indices; a .pth beside it holds a valid table
    // with its rotations cycled: everything up to AlignConv agrees, the ODM's
    // oriented features are the first to differ.
    let shifted = fixture_path("s2anet/indices_shifted.pth");
    let run = parity("s2anet", &[&weights(), &shifted], &reference(), &[]);
    assert_diverges_at(&run, "image0.odm.p3.or_feat");
    assert_eq!(status(&run, "image0.align.p7"), "pass");
    assert!(!run.stderr.contains("skipping"), "{}", run.stderr);
    // A corrupt table is refused, naming the problem.
    let bad = fixture_path("s2anet/indices_bad.pth");
    let run = parity("s2anet", &[&weights(), &bad], &reference(), &[]);
    assert!(!run.success);
    assert!(
        run.stderr.contains("index 12 is outside 1..=9"),
        "{}",
        run.stderr
    );
}

#[test]
fn a_perturbed_fam_regression_diverges_at_the_first_fam_deltas() {
    let dir = tempfile::tempdir().unwrap();
    let w = perturbed(
        &weights(),
        "fam_head.reg_convs.1.conv.bias",
        0.05,
        dir.path(),
    );
    let run = parity("s2anet", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "image0.fam.p3.reg");
    // The classification branch does not share the regression's convolutions.
    for l in ["p3", "p4", "p5", "p6", "p7"] {
        assert_eq!(status(&run, &format!("image0.fam.{l}.cls")), "pass");
    }
    assert_eq!(status(&run, "image0.fam.p3.rois"), "FAIL");
}

#[test]
fn the_fam_classifier_is_compared_but_feeds_nothing_at_test_time() {
    let dir = tempfile::tempdir().unwrap();
    let w = perturbed(&weights(), "fam_head.retina_cls.bias", 0.01, dir.path());
    let run = parity("s2anet", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "image0.fam.p3.cls");
    let failed: Vec<&str> = run.report["taps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["status"] != "pass")
        .map(|t| t["tap"].as_str().unwrap())
        .collect();
    let want: Vec<String> = (0..2)
        .flat_map(|i| ["p3", "p4", "p5", "p6", "p7"].map(|l| format!("image{i}.fam.{l}.cls")))
        .collect();
    assert_eq!(failed, want);
}

#[test]
fn a_perturbed_align_conv_diverges_at_its_level() {
    let dir = tempfile::tempdir().unwrap();
    let w = perturbed(
        &weights(),
        "align_conv.ac.2.deform_conv.weight",
        0.01,
        dir.path(),
    );
    let run = parity("s2anet", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "image0.align.p5");
    // Other levels' AlignConv and ODM are untouched.
    for tap in ["image0.align.p6", "image0.odm.p3.cls", "image0.odm.p7.reg"] {
        assert_eq!(status(&run, tap), "pass", "{tap}");
    }
    assert_eq!(status(&run, "image0.odm.p5.or_feat"), "FAIL");
}

/// tiny.safetensors plus a third FAM convolution in each branch (the ODM stays at 2).
fn deeper_fam(dir: &Path) -> PathBuf {
    let bytes = std::fs::read(weights()).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    for branch in ["reg_convs", "cls_convs"] {
        let w: Vec<u8> = (0..32 * 32 * 9)
            .flat_map(|i: usize| ((((i * 7919) % 1000) as f32 / 1000.0 - 0.5) * 0.12).to_le_bytes())
            .collect();
        let b: Vec<u8> = (0..32)
            .flat_map(|i| (i as f32 * 1e-3).to_le_bytes())
            .collect();
        owned.push((
            format!("fam_head.{branch}.2.conv.weight"),
            vec![32, 32, 3, 3],
            w,
        ));
        owned.push((format!("fam_head.{branch}.2.conv.bias"), vec![32], b));
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = owned
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                    .unwrap(),
            )
        })
        .collect();
    let out = dir.join("deep_fam.safetensors");
    safetensors::serialize_to_file(views, None, &out).unwrap();
    out
}

fn tiny_json_with(edit: impl FnOnce(&mut serde_json::Map<String, serde_json::Value>)) -> String {
    let text = std::fs::read_to_string(fixture_path("s2anet/tiny.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    edit(v.as_object_mut().unwrap());
    v.to_string()
}

#[test]
fn a_fam_deeper_than_the_odm_loads_completely_and_runs() {
    use tog_engine::adapters::s2anet::S2ANetConfig;
    use tog_engine::adapters::S2ANetProposer;
    let dir = tempfile::tempdir().unwrap();
    let files = [deeper_fam(dir.path())];
    let keys = tog_weights::KeyMap::identity();
    let deep = S2ANetConfig::from_json_str(&tiny_json_with(|o| {
        o.insert("fam_stacked_convs".into(), 3.into());
    }))
    .unwrap();
    assert_eq!((deep.fam_stacked_convs, deep.odm_stacked_convs), (3, 2));
    let (proposer, report) = S2ANetProposer::load(&files, &keys, Some(deep)).unwrap();
    assert!(report.unused.is_empty(), "unused: {:?}", report.unused);
    assert!(report.used.contains("fam_head.reg_convs.2.conv.weight"));
    assert!(report.used.contains("fam_head.cls_convs.2.conv.bias"));
    let img = image::open(fixture_path("parity/s2anet/image0.png"))
        .unwrap()
        .to_rgb8();
    let deep_out = proposer.detector().inspect(&img).unwrap();
    assert_eq!(deep_out.network.levels.len(), 5);
    // The old single depth (2, both heads) loads the same file but leaves the
    // FAM's third convolutions out, and its FAM boxes differ.
    let (shallow, report) = S2ANetProposer::load(
        &files,
        &keys,
        Some(S2ANetConfig::from_json_str(&tiny_json_with(|_| {})).unwrap()),
    )
    .unwrap();
    assert_eq!(report.unused.len(), 4, "{:?}", report.unused);
    let shallow_out = shallow.detector().inspect(&img).unwrap();
    assert_ne!(
        deep_out.network.levels[0].fam_reg.data,
        shallow_out.network.levels[0].fam_reg.data
    );
    // `stacked_convs: 3` keeps its meaning (both heads): the ODM's third
    // convolutions are not in an mmrotate checkpoint, and the error names them.
    let both = S2ANetConfig::from_json_str(&tiny_json_with(|o| {
        o.insert("stacked_convs".into(), 3.into());
    }))
    .unwrap();
    let e = S2ANetProposer::load(&files, &keys, Some(both))
        .err()
        .unwrap();
    let mut err = e.to_string();
    let mut src = std::error::Error::source(&e);
    while let Some(x) = src {
        err.push_str(&format!(": {x}"));
        src = x.source();
    }
    assert!(err.contains("odm_head.reg_convs.2.conv.weight"), "{err}");
}
