//! Building each stage of a [`FrameworkConfig`] from its weights: what
//! `tog predict`, `tog serve` and an embedding program all run.

use std::path::Path;
use std::sync::Arc;

use tog_affcorrs::dino::DinoConfig;
use tog_affcorrs::transfer::AffCorrsConfig;
use tog_resnet::ResNetConfig;
use tog_weights::{KeyMap, LoadReport, Resolver};

use super::config::{
    AffCorrsSpec, AffordanceSpec, Foreground, MaskRcnnSpec, ProposerSpec, RecognizerSpec,
    ResNetSpec, SamSpec, SegmenterSpec,
};
use super::record::WeightsInfo;
use crate::adapters::{
    sam::sam_config_from_json, sam_preset, AffCorrsAffordance, AmgConfig, ClassifierRecognizer,
    ClipRecognizer, MaskRcnnAffordance, MaskRcnnModel, MaskRcnnSegmenter, NNetRecognizer,
    S2ANetProposer, SamSegmenter, TargetForeground, CLASSIFIER_NAME, CLIP_WEIGHTS_ID,
    DINO_WEIGHTS_ID, MASKRCNN_WEIGHTS_ID, NNET_IMAGENET_ID, S2ANET_DOTA_ID, S2ANET_DOTA_NAME,
};
use crate::error::{EngineError, Result};
use crate::pipeline::baseline::{AlignedTransfer, MeanColourRecognizer};
use crate::pipeline::fixed::GivenSegments;
use crate::proposer::AntipodalProposer;
use crate::stages::{AffordanceRecognizer, GraspProposer, ObjectRecognizer, Segmenter};

/// Built stages append the load report of each network they read here.
pub(super) type Loaded = Vec<WeightsInfo>;

fn info(id: &str, report: &LoadReport) -> WeightsInfo {
    WeightsInfo::from_report(id, report)
}

/// The segmenter of `spec`.
pub(super) fn segmenter(
    spec: &SegmenterSpec,
    resolver: &Resolver,
    loaded: &mut Loaded,
) -> Result<Box<dyn Segmenter>> {
    match spec {
        SegmenterSpec::Given => Ok(Box::new(GivenSegments)),
        SegmenterSpec::Sam(sam) => sam_segmenter(sam, resolver, loaded),
        SegmenterSpec::MaskRcnn(m) => {
            let ckpt = match &m.checkpoint {
                Some(p) => p.clone(),
                None => {
                    let entry = tog_weights::entry(MASKRCNN_WEIGHTS_ID)
                        .map_err(|e| EngineError::Input(e.to_string()))?;
                    let files = resolver.resolve(entry).map_err(|e| {
                        EngineError::Input(format!(
                            "the Mask R-CNN segmenter's weights: {e} (run `tog weights pull {MASKRCNN_WEIGHTS_ID}` or pass --seg-maskrcnn-checkpoint FILE)"
                        ))
                    })?;
                    files.weights().into_iter().next().ok_or_else(|| {
                        EngineError::Input(format!("`{MASKRCNN_WEIGHTS_ID}` resolved to no file"))
                    })?
                }
            };
            let model = maskrcnn_model(&ckpt, m, loaded)?;
            let mut seg = MaskRcnnSegmenter::new(model);
            seg.min_score = m.min_score;
            Ok(Box::new(seg))
        }
    }
}

/// Loads the Mask R-CNN of `spec` from `ckpt`.
fn maskrcnn_model(
    ckpt: &Path,
    spec: &MaskRcnnSpec,
    loaded: &mut Loaded,
) -> Result<Arc<MaskRcnnModel>> {
    let cfg = spec
        .config
        .as_deref()
        .map(tog_maskrcnn::MaskRcnnConfig::from_json_file)
        .transpose()
        .map_err(|e| EngineError::Input(e.to_string()))?;
    let (model, report) = MaskRcnnModel::load(&[ckpt.to_path_buf()], cfg, spec.classes.as_deref())
        .map_err(|e| EngineError::load(format!("Mask R-CNN from {}", ckpt.display()), e))?;
    loaded.push(info(&ckpt.display().to_string(), &report));
    Ok(Arc::new(model))
}

/// Standard-TOG's affordance detector of `spec`.
fn maskrcnn_affordance(
    spec: &MaskRcnnSpec,
    loaded: &mut Loaded,
) -> Result<Box<dyn AffordanceRecognizer>> {
    let Some(ckpt) = &spec.checkpoint else {
        return Err(EngineError::Input(
            "the Mask R-CNN affordance stage needs a checkpoint (--maskrcnn-checkpoint FILE): Standard-TOG's \
             affordance detector is not public, so it is a torchvision maskrcnn_resnet50_fpn you trained on object crops"
                .into(),
        ));
    };
    if spec.classes.is_none() {
        return Err(EngineError::Input(
            "the Mask R-CNN affordance stage needs its class names (--maskrcnn-classes FILE): the detector's \
             affordance names in label order"
                .into(),
        ));
    }
    let mut stage = MaskRcnnAffordance::new(maskrcnn_model(ckpt, spec, loaded)?);
    stage.min_score = spec.min_score;
    Ok(Box::new(stage))
}

/// SAM of `spec` (its preset, or `spec.config`'s hyper-parameters; the
/// checkpoint, or the preset's manifest weights through `resolver`) and its
/// load report: what the SAM segmenter and `tog kb add`'s clicks both load.
pub fn load_sam(
    spec: &SamSpec,
    resolver: &Resolver,
) -> Result<(crate::adapters::sam::Sam, LoadReport)> {
    let id = spec.model.weights_id();
    let mut cfg =
        sam_preset(id).ok_or_else(|| EngineError::Input(format!("no SAM preset for {id:?}")))?;
    if let Some(p) = &spec.config {
        let text = std::fs::read_to_string(p).map_err(|e| EngineError::io(p, e))?;
        cfg = sam_config_from_json(cfg, &text, p)?;
    }
    match &spec.checkpoint {
        Some(f) => crate::adapters::sam::load_sam(std::slice::from_ref(f), &cfg)
            .map_err(|e| EngineError::load(format!("SAM from {}", f.display()), e)),
        None => {
            if tog_weights::entry(id).is_err() {
                return Err(EngineError::Input(format!(
                    "SAM weights: tog-weights' manifest has no `{id}` entry yet (`tog weights list` shows the known ids); \
                     pass a checkpoint (--sam-checkpoint FILE.safetensors)"
                )));
            }
            crate::adapters::sam::resolve_sam(resolver, id, &cfg)
                .map_err(|e| EngineError::load(format!("SAM weights `{id}`"), e))
        }
    }
}

fn sam_segmenter(
    spec: &SamSpec,
    resolver: &Resolver,
    loaded: &mut Loaded,
) -> Result<Box<dyn Segmenter>> {
    let a = &spec.amg;
    let amg = AmgConfig {
        points_per_side: Some(a.points_per_side),
        pred_iou_thresh: a.pred_iou_thresh,
        stability_score_thresh: a.stability_score_thresh,
        crop_n_layers: a.crop_n_layers,
        min_mask_region_area: a.min_mask_region_area,
        ..AmgConfig::default()
    };
    let (model, report) = load_sam(spec, resolver)?;
    let seg = SamSegmenter::new(model, amg)?;
    loaded.push(info("sam", &report));
    Ok(Box::new(seg))
}

fn key_map(spec: &ResNetSpec) -> Result<KeyMap> {
    Ok(match spec.key_map.as_deref() {
        None => KeyMap::identity(),
        Some("os-tog") => KeyMap::os_tog_nnet(),
        Some(rules) => KeyMap::parse(rules)
            .map_err(|e| EngineError::Input(format!("key map {rules:?}: {e}")))?,
    })
}

fn arch(spec: &ResNetSpec) -> Result<ResNetConfig> {
    if let Some(cfg) = ResNetConfig::named(&spec.arch) {
        return Ok(cfg);
    }
    let path = Path::new(&spec.arch);
    if !path.is_file() {
        return Err(EngineError::Input(format!(
            "ResNet architecture {:?}: not a preset (resnet18, resnet34, resnet50, resnet101) nor a JSON file",
            spec.arch
        )));
    }
    ResNetConfig::from_json_file(path).map_err(|e| EngineError::format(path, e.to_string()))
}

/// The object recognizer of `spec`.
pub(super) fn recognizer(
    spec: &RecognizerSpec,
    resolver: &Resolver,
    loaded: &mut Loaded,
) -> Result<Box<dyn ObjectRecognizer>> {
    Ok(match spec {
        RecognizerSpec::MeanColour => Box::new(MeanColourRecognizer),
        RecognizerSpec::Clip => {
            let (rec, report) = ClipRecognizer::load(resolver)
                .map_err(|e| EngineError::load(format!("CLIP weights `{CLIP_WEIGHTS_ID}`"), e))?;
            loaded.push(info(CLIP_WEIGHTS_ID, &report));
            Box::new(rec)
        }
        RecognizerSpec::Nnet(r) => {
            let keys = key_map(r)?;
            let ckpt = r.checkpoint.as_deref();
            let what = ckpt.map_or_else(
                || format!("N-net's ImageNet fallback `{NNET_IMAGENET_ID}`"),
                |p| format!("the N-net checkpoint {}", p.display()),
            );
            let (rec, report) = NNetRecognizer::load(resolver, ckpt, &keys, &arch(r)?)
                .map_err(|e| EngineError::load(what, e))?;
            let id = ckpt.map_or(NNET_IMAGENET_ID.to_string(), |p| p.display().to_string());
            loaded.push(info(&id, &report));
            Box::new(rec)
        }
        RecognizerSpec::Classifier(r) => {
            let (Some(ckpt), Some(classes)) = (&r.checkpoint, &r.classes) else {
                return Err(EngineError::Input(
                    "the classifier recognizer needs a checkpoint (a trained ResNet-50) and its class names \
                     in output order (--classifier-checkpoint FILE --classes FILE); no public Standard-TOG classifier exists"
                        .into(),
                ));
            };
            let keys = key_map(r)?;
            let (rec, report) = ClassifierRecognizer::load(ckpt, classes, &keys, &arch(r)?)
                .map_err(|e| EngineError::load(format!("the classifier {}", ckpt.display()), e))?;
            loaded.push(info(CLASSIFIER_NAME, &report));
            Box::new(rec)
        }
    })
}

/// The affordance stage of `spec`, and a note when `auto` fell back to the baseline.
pub(super) fn affordance(
    spec: &AffordanceSpec,
    resolver: &Resolver,
    loaded: &mut Loaded,
) -> Result<(Box<dyn AffordanceRecognizer>, Option<String>)> {
    let (a, insist) = match spec {
        AffordanceSpec::AlignedTransfer => return Ok((Box::new(AlignedTransfer::default()), None)),
        AffordanceSpec::MaskRcnn(m) => return Ok((maskrcnn_affordance(m, loaded)?, None)),
        AffordanceSpec::Affcorrs(a) => (a, true),
        AffordanceSpec::Auto(a) => (a, false),
    };
    // `auto` falls back only when no weights are there; weights that are there must load.
    if !insist && a.dino_checkpoint.is_none() && !AffCorrsAffordance::weights_found(resolver) {
        let note = format!(
            "affordance: no `{DINO_WEIGHTS_ID}` weights were found, so the aligned-transfer baseline ran instead of AffCorrs \
             (`tog weights pull {DINO_WEIGHTS_ID}` or --dino-checkpoint FILE enables it)"
        );
        return Ok((Box::new(AlignedTransfer::default()), Some(note)));
    }
    affcorrs(a, resolver, loaded).map(|s| (s, None))
}

fn affcorrs(
    spec: &AffCorrsSpec,
    resolver: &Resolver,
    loaded: &mut Loaded,
) -> Result<Box<dyn AffordanceRecognizer>> {
    let cfg = match &spec.dino_config {
        None => DinoConfig::vit_small_patch8(),
        Some(p) => DinoConfig::from_json_file(p).map_err(|e| {
            EngineError::Input(format!(
                "the DINO configuration (--dino-config): {e} (a JSON object with tog-affcorrs' DinoConfig fields: \
                 embed_dim, depth, num_heads, patch_size, mlp_dim, pos_grid, in_chans, layer_norm_eps)"
            ))
        })?,
    };
    let settings = match &spec.affcorrs_config {
        None => AffCorrsConfig::default(),
        Some(p) => AffCorrsConfig::from_json_file(p).map_err(|e| {
            EngineError::Input(format!(
                "the AffCorrs configuration (--affcorrs-config): {e} (a JSON object with tog-affcorrs' AffCorrsConfig fields, \
                 e.g. {{\"load_size\": 128, \"matching\": {{\"n_kq\": 5, \"n_kt\": 20, \"n_kt_bg\": 10}}}})"
            ))
        })?,
    };
    let ckpt = spec.dino_checkpoint.as_deref();
    let what = match (ckpt, &spec.dino_config) {
        (None, None) => format!("AffCorrs' DINO ViT-S/8 (`{DINO_WEIGHTS_ID}`: run `tog weights pull {DINO_WEIGHTS_ID}` or pass --dino-checkpoint FILE)"),
        (None, Some(c)) => format!("AffCorrs' DINO shaped by {} from `{DINO_WEIGHTS_ID}`", c.display()),
        (Some(p), None) => format!(
            "AffCorrs' DINO ViT-S/8 ({}; a checkpoint of another shape needs --dino-config FILE)",
            p.display()
        ),
        (Some(p), Some(c)) => format!("AffCorrs' DINO shaped by {} ({})", c.display(), p.display()),
    };
    let (mut stage, report) =
        AffCorrsAffordance::load(resolver, ckpt, &KeyMap::identity(), &cfg, settings)
            .map_err(|e| EngineError::load(what, e))?;
    stage.foreground = match spec.foreground {
        Foreground::Saliency => TargetForeground::Saliency,
        Foreground::Segment => TargetForeground::Segment,
    };
    let id = ckpt.map_or(DINO_WEIGHTS_ID.to_string(), |p| p.display().to_string());
    loaded.push(info(&id, &report));
    Ok(Box::new(stage))
}

/// The grasp proposer of `spec`.
pub(super) fn proposer(
    spec: &ProposerSpec,
    resolver: &Resolver,
    loaded: &mut Loaded,
) -> Result<Box<dyn GraspProposer>> {
    let ProposerSpec::S2aNet(s) = spec else {
        return Ok(Box::new(AntipodalProposer::default()));
    };
    let (proposer, report, id) = match &s.checkpoint {
        Some(p) => {
            let cfg = s
                .config
                .as_deref()
                .map(tog_s2anet::S2ANetConfig::from_json_file)
                .transpose()
                .map_err(|e| EngineError::Input(format!("the S²A-Net configuration: {e}")))?;
            let (net, report) =
                S2ANetProposer::load(std::slice::from_ref(p), &KeyMap::identity(), cfg).map_err(
                    |e| EngineError::load(format!("the S²A-Net checkpoint {}", p.display()), e),
                )?;
            (net, report, p.display().to_string())
        }
        None => {
            let (net, report) = S2ANetProposer::load_dota(resolver).map_err(|e| {
                EngineError::load(
                    format!(
                        "S²A-Net: no checkpoint was given (--s2anet-checkpoint FILE; no grasp-trained S²A-Net is public), \
                         and mmrotate's DOTA weights for an architecture check (`tog weights pull {S2ANET_DOTA_ID}`)"
                    ),
                    e,
                )
            })?;
            (
                net.with_name(S2ANET_DOTA_NAME),
                report,
                S2ANET_DOTA_ID.to_string(),
            )
        }
    };
    loaded.push(info(&id, &report));
    Ok(Box::new(proposer))
}
