//! DINO ViT parity against the code AffCorrs runs (facebookresearch/dino's
//! hub model patched by UCL-AffCorrs' `ViTExtractor`, and timm), on the tiny
//! random model of `tools/parity/dino.py` (`tests/fixtures/dino/`).
#![allow(clippy::unwrap_used)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use std::collections::HashMap;
use tog_affcorrs::dino::{AttentionProbs, BlockTap, Dino, DinoConfig};
use tog_testkit::{assert_close, fixture_path, load_fixture, Tolerance};

/// The tolerance the issue sets for keys, attention and tokens.
const TOL: Tolerance = Tolerance::abs(1e-4);
const TAP: usize = 2;

fn fixture(name: &str) -> HashMap<String, Tensor> {
    load_fixture(fixture_path(&format!("dino/{name}")))
}

fn model() -> Dino {
    let vb = VarBuilder::from_tensors(fixture("model.safetensors"), DType::F32, &Device::Cpu);
    Dino::new(&DinoConfig::tiny(), vb).unwrap()
}

fn input(io: &HashMap<String, Tensor>, case: &str) -> Tensor {
    io[&format!("{case}.input")].to_dtype(DType::F32).unwrap()
}

fn check(name: &str, ours: Option<&Tensor>, io: &HashMap<String, Tensor>) {
    let r = assert_close(name, ours.unwrap(), &io[name], TOL);
    println!(
        "{name}: max |Δ| {:.2e}, mean |Δ| {:.2e}",
        r.max_abs, r.mean_abs
    );
}

#[test]
fn stride4_taps_match_the_affcorrs_extractor() {
    let dino = model();
    let io = fixture("io.safetensors");
    // Case a: every facet of block 2, the tokens of block 0; block 3 is never run.
    let f = dino
        .forward_taps(
            &input(&io, "a"),
            4,
            &[
                BlockTap::new(TAP)
                    .query()
                    .key()
                    .value()
                    .token()
                    .attention(AttentionProbs::ClsRow),
                BlockTap::new(0).token(),
            ],
        )
        .unwrap();
    assert_eq!(f.grid, (15, 21));
    let b2 = f.block(TAP).unwrap();
    check("a.query", b2.query.as_ref(), &io);
    check("a.key", b2.key.as_ref(), &io);
    check("a.value", b2.value.as_ref(), &io);
    check("a.token", b2.token.as_ref(), &io);
    check("a.cls", b2.attention.as_ref(), &io);
    check("a.token0", f.block(0).unwrap().token.as_ref(), &io);

    let tap = BlockTap::new(TAP)
        .key()
        .token()
        .attention(AttentionProbs::ClsRow);
    let f = dino.forward_taps(&input(&io, "b"), 4, &[tap]).unwrap();
    assert_eq!(f.grid, (17, 13));
    let b2 = f.block(TAP).unwrap();
    check("b.key", b2.key.as_ref(), &io);
    check("b.token", b2.token.as_ref(), &io);
    check("b.cls", b2.attention.as_ref(), &io);
    assert!(b2.query.is_none() && b2.value.is_none());
}

#[test]
fn full_attention_matches_and_its_first_row_is_the_cls_row() {
    let dino = model();
    let io = fixture("io.safetensors");
    let x = input(&io, "c");
    let full = dino
        .forward_taps(
            &x,
            4,
            &[BlockTap::new(TAP)
                .key()
                .token()
                .attention(AttentionProbs::Full)],
        )
        .unwrap();
    let b2 = full.block(TAP).unwrap();
    check("c.key", b2.key.as_ref(), &io);
    check("c.token", b2.token.as_ref(), &io);
    check("c.attn", b2.attention.as_ref(), &io);
    let cls = dino
        .forward_taps(
            &x,
            4,
            &[BlockTap::new(TAP).attention(AttentionProbs::ClsRow)],
        )
        .unwrap();
    let row0 = b2.attention.as_ref().unwrap().narrow(2, 0, 1).unwrap();
    let cls = cls.blocks[0]
        .attention
        .as_ref()
        .unwrap()
        .unsqueeze(2)
        .unwrap();
    assert_close("c.full[:, :, 0] vs cls row", &cls, &row0, Tolerance::EXACT);
}

#[test]
fn pos_embed_quirks_square_image_keeps_the_grid_and_non_square_resamples() {
    let dino = model();
    let io = fixture("io.safetensors");
    let tap = [BlockTap::new(TAP).attention(AttentionProbs::ClsRow)];
    // 116x116 at stride 4: grid 28 = G and H == W, pos_embed used as is.
    let sq = dino.forward_taps(&input(&io, "sq"), 4, &tap).unwrap();
    assert_eq!(sq.grid, (28, 28));
    check("sq.cls", sq.blocks[0].attention.as_ref(), &io);
    // 116x117: the same 28x28 grid, but H != W, so the reference resamples with scale 28.1/28.
    let wide = dino.forward_taps(&input(&io, "wide"), 4, &tap).unwrap();
    assert_eq!(wide.grid, (28, 28));
    check("wide.cls", wide.blocks[0].attention.as_ref(), &io);
}

#[test]
fn default_stride8_forward_matches_the_hub_model_and_timm() {
    let dino = model();
    let io = fixture("io.safetensors");
    let feats = dino.forward_features(&input(&io, "a8"), 8).unwrap();
    check("a8.features", Some(&feats), &io);
    // timm's own forward_features at its native 224² (grid 28, no interpolation).
    let small = io["timm224.input_half_res"].to_dtype(DType::F32).unwrap();
    let big = small.upsample_nearest2d(224, 224).unwrap();
    let feats = dino.forward_features(&big, 8).unwrap();
    check("timm224.features", Some(&feats), &io);
}

#[test]
fn torch_hub_pth_naming_loads_the_same_model() {
    let io = fixture("io.safetensors");
    let path = fixture_path("dino/model.pth");
    let vb = VarBuilder::from_pth(&path, DType::F32, &Device::Cpu).unwrap();
    let from_pth = Dino::new(&DinoConfig::tiny(), vb).unwrap();
    let tap = [BlockTap::new(TAP).key()];
    let x = input(&io, "b");
    let a = from_pth.forward_taps(&x, 4, &tap).unwrap();
    let b = model().forward_taps(&x, 4, &tap).unwrap();
    assert_close(
        "pth vs safetensors keys",
        a.blocks[0].key.as_ref().unwrap(),
        b.blocks[0].key.as_ref().unwrap(),
        Tolerance::EXACT,
    );
}

#[test]
fn missing_tensors_and_bad_requests_are_errors_naming_the_problem() {
    let mut t = fixture("model.safetensors");
    t.remove("blocks.1.attn.qkv.bias");
    let vb = VarBuilder::from_tensors(t, DType::F32, &Device::Cpu);
    let err = Dino::new(&DinoConfig::tiny(), vb).unwrap_err().to_string();
    assert!(err.contains("blocks.1.attn.qkv.bias"), "{err}");

    let dino = model();
    let x = Tensor::zeros((1, 3, 16, 16), DType::F32, &Device::Cpu).unwrap();
    let e = dino
        .forward_taps(&x, 4, &[BlockTap::new(4).key()])
        .unwrap_err();
    assert!(e.to_string().contains("block 4"), "{e}");
    assert!(dino.forward_taps(&x, 3, &[BlockTap::new(0)]).is_err());
    let dup = [BlockTap::new(1).key(), BlockTap::new(1).token()];
    assert!(dino.forward_taps(&x, 4, &dup).is_err());
    let tiny = Tensor::zeros((1, 3, 7, 16), DType::F32, &Device::Cpu).unwrap();
    assert!(dino.forward_taps(&tiny, 4, &[BlockTap::new(0)]).is_err());
    // A 2-image batch gives each image's single-image result.
    let io = fixture("io.safetensors");
    let a = input(&io, "a");
    let pair = Tensor::cat(&[&a, &a.flip(&[3]).unwrap()], 0).unwrap();
    let tap = [BlockTap::new(TAP).key().attention(AttentionProbs::ClsRow)];
    let both = dino.forward_taps(&pair, 4, &tap).unwrap();
    let one = dino.forward_taps(&a, 4, &tap).unwrap();
    let k2 = both.blocks[0]
        .key
        .as_ref()
        .unwrap()
        .narrow(0, 0, 1)
        .unwrap();
    assert_close(
        "batch[0] keys",
        &k2,
        one.blocks[0].key.as_ref().unwrap(),
        Tolerance::abs(1e-6),
    );
}
