//! tog-weights' `.pth` reader on checkpoints written by torch
//! (tests/fixtures/s2anet/make_pth_fixtures.py and tools/parity/s2anet.py):
//! every integer storage type loads with its values, where candle's pickle
//! reader skips `IntStorage` and the rest.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Tensor};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../tests/fixtures/s2anet/{name}"))
}

fn read(name: &str) -> HashMap<String, Tensor> {
    tog_weights::read_checkpoint(&fixture(name))
        .unwrap()
        .into_iter()
        .collect()
}

fn i64s(t: &Tensor) -> Vec<i64> {
    t.to_dtype(DType::I64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// mmrotate's `ORConv2d.get_indices` for a 3×3 kernel, 1 orientation, 8 rotations.
const ORCONV_3X3: [[i64; 8]; 9] = [
    [1, 2, 3, 6, 9, 8, 7, 4],
    [2, 3, 6, 9, 8, 7, 4, 1],
    [3, 6, 9, 8, 7, 4, 1, 2],
    [4, 1, 2, 3, 6, 9, 8, 7],
    [5, 5, 5, 5, 5, 5, 5, 5],
    [6, 9, 8, 7, 4, 1, 2, 3],
    [7, 4, 1, 2, 3, 6, 9, 8],
    [8, 7, 4, 1, 2, 3, 6, 9],
    [9, 8, 7, 4, 1, 2, 3, 6],
];

#[test]
fn every_storage_type_loads_with_its_dtype_and_values() {
    let t = read("ints.pth");
    let base: Vec<i64> = (0..12).map(|v| v - 3).collect();
    for (name, dtype) in [
        ("f32", DType::F32),
        ("f64", DType::F64),
        ("f16", DType::F16),
        ("bf16", DType::BF16),
        ("i8", DType::I16),
        ("i16", DType::I16),
        ("i32", DType::I32),
        ("i64", DType::I64),
    ] {
        let x = &t[name];
        assert_eq!(x.dtype(), dtype, "{name}");
        assert_eq!(x.dims(), [3, 4], "{name}");
        assert_eq!(i64s(x), base, "{name}");
    }
    assert_eq!(t["u8"].dtype(), DType::U8);
    assert_eq!(i64s(&t["u8"]), (0..12).collect::<Vec<i64>>());
    let odd: Vec<i64> = base
        .iter()
        .map(|v| i64::from(v.rem_euclid(2) == 1))
        .collect();
    assert_eq!(t["bool"].dtype(), DType::U8);
    assert_eq!(i64s(&t["bool"]), odd);
    // A transposed view: torch's (4, 3) with strides (1, 4), read element by element.
    let tr = &t["i32_t"];
    assert_eq!(tr.dims(), [4, 3]);
    let want: Vec<i64> = (0..4)
        .flat_map(|r| (0..3).map(move |c| (c * 4 + r) * 7))
        .collect();
    assert_eq!(i64s(tr), want);
    // A view at storage offset 6.
    assert_eq!(t["i64_view"].dims(), [2, 4]);
    assert_eq!(
        i64s(&t["i64_view"]),
        (6..14).map(|v| v * -5).collect::<Vec<i64>>()
    );
    assert_eq!(t["i64_scalar"].dims(), [0usize; 0]);
    assert_eq!(i64s(&t["i64_scalar"]), [123_456_789_012]);
    // ORConv2d's int32 index buffer, as mmrotate registers it.
    assert_eq!(t["indices"].dtype(), DType::I32);
    assert_eq!(t["indices"].dims(), [1, 3, 3, 8]);
    assert_eq!(i64s(&t["indices"]), ORCONV_3X3.concat());
    assert_eq!(t.len(), 14, "{:?}", t.keys().collect::<Vec<_>>());
}

#[test]
fn shapes_come_from_the_pickle_for_every_storage_type() {
    let shapes: HashMap<String, Vec<usize>> = tog_weights::tensor_shapes(&fixture("ints.pth"))
        .unwrap()
        .into_iter()
        .collect();
    assert_eq!(shapes["i32_t"], [4, 3]);
    assert_eq!(shapes["indices"], [1, 3, 3, 8]);
    assert_eq!(shapes["bool"], [3, 4]);
    let infos = tog_weights::pth_tensor_infos(&fixture("ints.pth")).unwrap();
    let i = infos.iter().find(|i| i.name == "i64_view").unwrap();
    assert_eq!((i.storage.as_str(), i.offset), ("LongStorage", 6));
}

#[test]
fn an_mmrotate_checkpoint_keeps_its_int32_indices_and_int64_counters() {
    // tools/parity/s2anet.py saves the state dict as mmrotate does: the
    // ORConv2d buffer is an IntTensor, BatchNorm's counters LongTensors.
    let t = read("tiny.pth");
    let idx = &t["odm_head.or_conv.indices"];
    assert_eq!(idx.dtype(), DType::I32);
    assert_eq!(i64s(idx), ORCONV_3X3.concat());
    assert_eq!(t["backbone.bn1.num_batches_tracked"].dtype(), DType::I64);
    assert_eq!(t.len(), 150);
    // The floats are the ones the safetensors copy holds.
    let st: HashMap<String, Tensor> = tog_weights::read_checkpoint(&fixture("tiny.safetensors"))
        .unwrap()
        .into_iter()
        .collect();
    for (name, x) in &st {
        let a = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = t[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a, b, "{name}");
    }
}

#[test]
fn the_load_report_lists_integer_tensors() {
    let (n, report) = tog_weights::load_checkpoint(
        &[fixture("indices_shifted.pth")],
        &tog_weights::KeyMap::identity(),
        DType::F32,
        &candle_core::Device::Cpu,
        |vb| {
            let t = vb.get_unchecked("odm_head.or_conv.indices")?;
            Ok(t.elem_count())
        },
    )
    .unwrap();
    assert_eq!(n, 72);
    assert!(report.unused.is_empty(), "{report:?}");
    assert!(report.used.contains("odm_head.or_conv.indices"));
}

#[test]
fn a_file_that_is_not_a_zip_checkpoint_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("legacy.pth");
    std::fs::write(&p, b"\x80\x02}q\x00.").unwrap();
    let e = tog_weights::read_checkpoint(&p).unwrap_err().to_string();
    assert!(e.contains("not a PyTorch zip checkpoint"), "{e}");
    let e = tog_weights::tensor_shapes(&p).unwrap_err().to_string();
    assert!(e.contains("not a PyTorch zip checkpoint"), "{e}");
}
