//! Adapters from the model crates to the engine's stage traits.
//!
//! - [`SamSegmenter`]: tog-sam's automatic mask generator as a
//!   [`crate::stages::Segmenter`] (SSF is applied by the pipeline, not here);
//! - [`ClipRecognizer`]: tog-clip's zero-shot recognizer as a
//!   [`crate::stages::ObjectRecognizer`];
//! - [`NNetRecognizer`] (OS-TOG's one-shot N-net) and [`ClassifierRecognizer`]
//!   (Standard-TOG's ResNet-50 classifier): tog-resnet as
//!   [`crate::stages::ObjectRecognizer`]s;
//! - [`AffCorrsAffordance`]: tog-affcorrs (DINO ViT-S/8 + AffCorrs) as the
//!   [`crate::stages::AffordanceRecognizer`];
//! - [`MaskRcnnAffordance`] (Standard-TOG's affordance detector) and
//!   [`MaskRcnnSegmenter`]: tog-maskrcnn as an
//!   [`crate::stages::AffordanceRecognizer`] and a [`crate::stages::Segmenter`];
//! - [`S2ANetProposer`]: tog-s2anet's rotated detector as a scene-wide
//!   [`crate::stages::GraspProposer`].
//!
//! Both load their weights through [`tog_weights::Resolver`], which never
//! downloads: a missing file is an error that names it and the
//! `tog weights pull <id>` command that fetches it.

pub mod affcorrs;
pub mod clip;
pub mod maskrcnn;
pub mod resnet;
pub mod s2anet;
pub mod sam;

pub use affcorrs::{
    AffCorrsAffordance, TargetForeground, AFFCORRS_NAME, DINO_HUB_WEIGHTS_ID, DINO_WEIGHTS_ID,
};
pub use clip::ClipRecognizer;
pub use maskrcnn::{
    MaskRcnnAffordance, MaskRcnnModel, MaskRcnnSegmenter, MASKRCNN_NAME, MASKRCNN_WEIGHTS_ID,
};
pub use resnet::{
    ClassifierRecognizer, NNetRecognizer, CLASSIFIER_NAME, NNET_IMAGENET_ID, NNET_IMAGENET_NAME,
    NNET_NAME,
};
pub use s2anet::{S2ANetProposer, S2ANET_DOTA_ID, S2ANET_DOTA_NAME, S2ANET_NAME};
pub use sam::{sam_image, sam_preset, SamSegmenter, SAM_SEGMENTER_NAME, SAM_WEIGHTS_IDS};

use candle_core::{DType, Device};
use std::path::PathBuf;

use tog_weights::{LoadReport, ResolvedFiles};

use crate::error::{EngineError, Result};

/// Manifest id of the CLIP weights the [`ClipRecognizer`] loads.
pub const CLIP_WEIGHTS_ID: &str = "clip-vit-b32";

/// Builds the model of a resolved manifest entry to check its checkpoint:
/// every tensor the model needs is present with the right shape (an error
/// names each that is not). Returns the load report (used and unused tensors).
pub fn load_check(files: &ResolvedFiles) -> Result<LoadReport> {
    let id = files.entry.id;
    let stage = format!("load {id}");
    if id == CLIP_WEIGHTS_ID {
        let cfg = match files.path("config.json") {
            Some(p) => tog_clip::ClipConfig::from_json_file(p)
                .map_err(|e| EngineError::stage(stage.as_str(), e))?,
            None => tog_clip::ClipConfig::vit_base_patch32(),
        };
        let (_, report) =
            tog_weights::load_safetensors(&files.weights(), DType::F32, &Device::Cpu, |vb| {
                tog_clip::ClipModel::new(&cfg, vb)
            })
            .map_err(|e| EngineError::stage(stage.as_str(), e))?;
        return Ok(report);
    }
    if id == DINO_WEIGHTS_ID || id == DINO_HUB_WEIGHTS_ID {
        let (_, report) = AffCorrsAffordance::load(
            &tog_weights::Resolver {
                weights_dir: None,
                hub_cache: None,
            },
            files.weights().first().map(PathBuf::as_path),
            &tog_weights::KeyMap::identity(),
            &tog_affcorrs::dino::DinoConfig::vit_small_patch8(),
            tog_affcorrs::transfer::AffCorrsConfig::default(),
        )?;
        return Ok(report);
    }
    if id.starts_with("resnet50-") {
        let cfg = tog_resnet::ResNetConfig::resnet50();
        let (_, report) =
            resnet::load_resnet(&files.weights(), &tog_weights::KeyMap::identity(), &cfg)?;
        return Ok(report);
    }
    if id == MASKRCNN_WEIGHTS_ID {
        let (_, report) = MaskRcnnModel::load(&files.weights(), None, None)?;
        return Ok(report);
    }
    if id == S2ANET_DOTA_ID {
        let (_, report) =
            S2ANetProposer::load(&files.weights(), &tog_weights::KeyMap::identity(), None)?;
        return Ok(report);
    }
    if let Some(cfg) = sam_preset(id) {
        let (_, report) =
            SamSegmenter::from_safetensors(&files.weights(), &cfg, AmgConfig::default())?;
        return Ok(report);
    }
    Err(EngineError::Input(format!(
        "no load check is known for model {id:?}"
    )))
}

pub use sam::{AmgConfig, SamConfig};
