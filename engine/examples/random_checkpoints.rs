//! Writes full-size checkpoints with random weights, for timing `tog predict`,
//! `tog serve` and `tog eval` with real network sizes (speed does not depend
//! on the values, as long as they keep activations finite and the
//! detectors' scores in range). Every file holds exactly the tensors our
//! model asks for, under its names (the upstream checkpoints' names):
//!
//! - `vit-b`, `vit-l`: `OUT/sam_vit_{b,l}_random.safetensors` (segment-anything's names);
//! - always: `OUT/clip/` (CLIP ViT-B/32 `model.safetensors` with transformers'
//!   names, a full-size `config.json`, and the real CLIP `tokenizer.json`
//!   copied from `tests/fixtures/clip/tokenizer/`);
//! - `dino-vits8`: `OUT/dino_vits8_random.safetensors` (DINO ViT-S/8, timm's names);
//! - `resnet50`: `OUT/resnet50_random.safetensors` (torchvision's names, no `fc`: an N-net);
//! - `classifier:N`: `OUT/resnet50_classifier_N_random.safetensors` (with an `N`-way `fc`);
//! - `maskrcnn:N`: `OUT/maskrcnn_r50_fpn_N_random.safetensors` (`maskrcnn_resnet50_fpn`,
//!   `N` classes with the background);
//! - `s2anet`: `OUT/s2anet_r50_fpn_le135_random.safetensors` (one class: grasps).
//!
//! SAM and CLIP get N(0, 0.02) everywhere (as before). DINO gets timm's
//! scheme (N(0, 0.02) matrices, LayerNorm weight 1, biases 0); the
//! convolutional nets torchvision's (He-normal convolutions, batch norm as
//! identity: weight 1, bias 0, running mean 0, variance 1) with their
//! detection heads at N(0, 0.01), as torchvision and mmrotate initialise
//! them, so the detectors' scores stay in range and their post-processing
//! does the work it does on real weights.
//!
//! Run: cargo run --release -p tog-engine --example random_checkpoints -- OUT [MODEL]...
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;

/// How a [`Recorder`] draws its values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Style {
    /// N(0, 0.02) everywhere.
    Plain,
    /// A ViT: N(0, 0.02) for every tensor of two or more dimensions, 1-D
    /// `weight`s 1 and `bias`es 0.
    Vit,
    /// A convolutional net: He-normal (`std = √(2 / fan_in)`) tensors of two or
    /// more dimensions, N(0, 0.01) in detection heads, batch norm as the identity.
    ConvNet,
}

/// Where the detectors' heads are (torchvision and mmrotate initialise them at N(0, 0.01)).
const HEADS: [&str; 5] = [
    "rpn.head.",
    "box_predictor.",
    "mask_predictor.",
    "fam_head.",
    "odm_head.",
];

/// Hands out random tensors of whatever shape a model asks for and keeps them.
#[derive(Clone)]
struct Recorder {
    style: Style,
    tensors: Arc<Mutex<HashMap<String, Tensor>>>,
}

impl Recorder {
    fn new(style: Style) -> Self {
        Recorder {
            style,
            tensors: Arc::default(),
        }
    }

    fn value(&self, s: Shape, name: &str, dev: &Device) -> candle_core::Result<Tensor> {
        let dims = s.dims().to_vec();
        let one_d = dims.len() <= 1;
        let leaf = name.rsplit('.').next().unwrap_or(name);
        match self.style {
            Style::Plain => Tensor::randn(0f32, 0.02, s, dev),
            Style::Vit | Style::ConvNet if one_d && (leaf == "weight" || leaf == "running_var") => {
                Tensor::ones(s, DType::F32, dev)
            }
            Style::Vit | Style::ConvNet if one_d => Tensor::zeros(s, DType::F32, dev),
            Style::Vit => Tensor::randn(0f32, 0.02, s, dev),
            Style::ConvNet if HEADS.iter().any(|h| name.contains(h)) => {
                Tensor::randn(0f32, 0.01, s, dev)
            }
            Style::ConvNet => {
                let fan_in: usize = dims.iter().skip(1).product();
                let std = (2.0 / fan_in.max(1) as f64).sqrt() as f32;
                Tensor::randn(0f32, std, s, dev)
            }
        }
    }

    fn var_builder(&self) -> candle_nn::VarBuilder<'static> {
        candle_nn::VarBuilder::from_backend(Box::new(self.clone()), DType::F32, Device::Cpu)
    }
}

impl SimpleBackend for Recorder {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dt: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let t = self.value(s, name, dev)?.to_dtype(dt)?;
        let mut map = self
            .tensors
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
        map.insert(name.to_string(), t.clone());
        Ok(t)
    }
    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        Err(candle_core::Error::CannotFindTensor {
            path: name.to_string(),
        })
    }
    /// Only what was handed out exists: a model probing for an optional
    /// tensor (S²A-Net's `or_conv.indices`) builds it itself, as it does
    /// for a checkpoint without it.
    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.lock().is_ok_and(|m| m.contains_key(name))
    }
}

fn save(rec: &Recorder, path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    let map = rec.tensors.lock().map_err(|_| "poisoned")?;
    candle_core::safetensors::save(&map, path)?;
    println!("{} ({} tensors)", path.display(), map.len());
    Ok(())
}

/// `NAME:N` → `N`.
fn count(model: &str) -> Result<usize, Box<dyn std::error::Error>> {
    let n = model
        .split_once(':')
        .and_then(|(_, n)| n.parse::<usize>().ok())
        .filter(|n| *n > 0);
    n.ok_or_else(|| {
        format!(
            "{model:?}: give the class count, e.g. {}:16",
            model.split(':').next().unwrap_or(model)
        )
        .into()
    })
}

/// Builds the model `name` on a recorder and saves what it asked for.
fn write_model(out: &std::path::Path, model: &str) -> Result<(), Box<dyn std::error::Error>> {
    let kind = model.split(':').next().unwrap_or(model);
    let (rec, file) = match kind {
        "vit-b" | "vit-l" => {
            let cfg = if kind == "vit-b" {
                tog_sam::SamConfig::vit_b()
            } else {
                tog_sam::SamConfig::vit_l()
            };
            let rec = Recorder::new(Style::Plain);
            tog_sam::Sam::new(&cfg, rec.var_builder())?;
            (rec, format!("sam_{}_random.safetensors", kind.replace('-', "_")))
        }
        "dino-vits8" => {
            let rec = Recorder::new(Style::Vit);
            tog_affcorrs::dino::Dino::new(
                &tog_affcorrs::dino::DinoConfig::vit_small_patch8(),
                rec.var_builder(),
            )?;
            (rec, "dino_vits8_random.safetensors".to_string())
        }
        "resnet50" => {
            let rec = Recorder::new(Style::ConvNet);
            let cfg = tog_resnet::ResNetConfig::resnet50().with_classes(None);
            tog_resnet::ResNet::new(&cfg, rec.var_builder())?;
            (rec, "resnet50_random.safetensors".to_string())
        }
        "classifier" => {
            let n = count(model)?;
            let rec = Recorder::new(Style::ConvNet);
            let cfg = tog_resnet::ResNetConfig::resnet50().with_classes(Some(n));
            tog_resnet::ResNet::new(&cfg, rec.var_builder())?;
            (rec, format!("resnet50_classifier_{n}_random.safetensors"))
        }
        "maskrcnn" => {
            let n = count(model)?;
            let rec = Recorder::new(Style::ConvNet);
            let cfg = tog_maskrcnn::MaskRcnnConfig::resnet50_fpn(n);
            tog_maskrcnn::MaskRcnn::new(&cfg, rec.var_builder())?;
            (rec, format!("maskrcnn_r50_fpn_{n}_random.safetensors"))
        }
        "s2anet" => {
            let rec = Recorder::new(Style::ConvNet);
            let cfg = tog_s2anet::S2ANetConfig::r50_fpn_le135().with_classes(1);
            tog_s2anet::S2ANet::new(&cfg, rec.var_builder())?;
            (rec, "s2anet_r50_fpn_le135_random.safetensors".to_string())
        }
        other => {
            return Err(format!(
                "unknown model {other:?}: vit-b, vit-l, dino-vits8, resnet50, classifier:N, maskrcnn:N or s2anet"
            )
            .into())
        }
    };
    save(&rec, &out.join(file))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = std::path::PathBuf::from(args.first().ok_or(
        "usage: random_checkpoints OUT [vit-b|vit-l|dino-vits8|resnet50|classifier:N|maskrcnn:N|s2anet]...",
    )?);
    std::fs::create_dir_all(out.join("clip"))?;
    for m in args.iter().skip(1) {
        write_model(&out, m)?;
    }
    let rec = Recorder::new(Style::Plain);
    let cfg = tog_clip::ClipConfig::vit_base_patch32();
    tog_clip::ClipModel::new(&cfg, rec.var_builder())?;
    save(&rec, &out.join("clip/model.safetensors"))?;
    let fixtures =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/clip/tokenizer");
    std::fs::copy(
        fixtures.join("tokenizer.json"),
        out.join("clip/tokenizer.json"),
    )?;
    let config = r#"{"projection_dim": 512,
 "text_config": {"vocab_size": 49408, "hidden_size": 512, "intermediate_size": 2048, "num_hidden_layers": 12,
  "num_attention_heads": 8, "max_position_embeddings": 77, "layer_norm_eps": 1e-5, "eos_token_id": 2, "hidden_act": "quick_gelu"},
 "vision_config": {"hidden_size": 768, "intermediate_size": 3072, "num_hidden_layers": 12, "num_attention_heads": 12,
  "image_size": 224, "patch_size": 32, "num_channels": 3, "layer_norm_eps": 1e-5, "hidden_act": "quick_gelu"}}"#;
    std::fs::write(out.join("clip/config.json"), config)?;
    Ok(())
}
