//! SAM's automatic mask generator as the engine's [`Segmenter`], and SAM
//! loading shared with the prompted reference masks of
//! [`crate::kb::prompted`] ([`load_sam`], [`resolve_sam`],
//! [`sam_config_from_json`]).
//!
//! The adapter only converts: the scene image to tog-sam's RGB buffer, each
//! generated mask to a [`Segment`] (score = SAM's predicted IoU, source
//! `sam-amg`). Size-subset filtering is not done here; the pipeline applies
//! SSF to every segmenter's output.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use image::RgbImage;
use serde::Deserialize;
pub use tog_sam::taps::{amg_taps, predictor_taps};
pub use tog_sam::{AmgConfig, PointLabel, Sam, SamConfig};
use tog_sam::{OutputMode, SamAutomaticMaskGenerator, Segmentation};
use tog_weights::{LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::stages::{Segmenter, StageOutput};
use crate::types::Segment;

/// Name of the stage in traces and errors.
pub const SAM_SEGMENTER_NAME: &str = "sam-amg";

/// SAM in automatic mode (segment-anything's `SamAutomaticMaskGenerator`).
#[derive(Debug)]
pub struct SamSegmenter {
    model: Sam,
    amg: AmgConfig,
}

impl SamSegmenter {
    /// Wraps a loaded model; the generator's parameters are `amg`, except
    /// that the output mode is forced to binary masks (the engine's form).
    ///
    /// Errors: parameters the generator rejects (checked here, once, rather
    /// than on the first image).
    pub fn new(model: Sam, amg: AmgConfig) -> Result<Self> {
        let amg = AmgConfig {
            output_mode: OutputMode::BinaryMask,
            ..amg
        };
        SamAutomaticMaskGenerator::new(&model, amg.clone())
            .map_err(|e| EngineError::stage(SAM_SEGMENTER_NAME, e))?;
        Ok(SamSegmenter { model, amg })
    }

    /// Builds the model of `config` from safetensors `files` (see
    /// [`load_sam`]) and wraps it; returns the load report.
    pub fn from_safetensors(
        files: &[PathBuf],
        config: &SamConfig,
        amg: AmgConfig,
    ) -> Result<(Self, LoadReport)> {
        let (model, report) = load_sam(files, config)?;
        Ok((Self::new(model, amg)?, report))
    }

    /// Resolves the weights of manifest entry `id` through `resolver` (no
    /// download) and builds the model of `config` (see [`resolve_sam`]).
    pub fn load(
        resolver: &Resolver,
        id: &str,
        config: &SamConfig,
        amg: AmgConfig,
    ) -> Result<(Self, LoadReport)> {
        let (model, report) = resolve_sam(resolver, id, config)?;
        Ok((Self::new(model, amg)?, report))
    }

    /// The generator's parameters.
    pub fn amg_config(&self) -> &AmgConfig {
        &self.amg
    }

    /// The wrapped model.
    pub fn model(&self) -> &Sam {
        &self.model
    }
}

/// Builds the SAM of `config` from safetensors `files`, with Meta's key
/// names or the hub's transformers names (detected from the files' headers,
/// see [`SamNaming::detect`]); returns the load report. A missing or
/// mis-shaped tensor is an error naming it and the files.
pub fn load_sam(files: &[PathBuf], config: &SamConfig) -> Result<(Sam, LoadReport)> {
    let naming = SamNaming::detect(files)?;
    let keys = tog_weights::KeyMap::identity();
    tog_weights::load_checkpoint_with(files, &keys, DType::F32, &Device::Cpu, |vb| {
        let vb = match naming {
            SamNaming::Meta => vb,
            SamNaming::Transformers => vb.rename_f(tog_weights::sam_rename::meta_to_transformers),
        };
        Sam::new(config, vb)
    })
    .map_err(|e| EngineError::stage("sam", e))
}

/// Resolves the weights of manifest entry `id` through `resolver` (no
/// download) and builds the SAM of `config`. A missing file is an error
/// naming it and the `tog weights pull` command that fetches it.
pub fn resolve_sam(resolver: &Resolver, id: &str, config: &SamConfig) -> Result<(Sam, LoadReport)> {
    let entry = tog_weights::entry(id).map_err(|e| EngineError::stage("sam", e))?;
    let files = resolver
        .resolve(entry)
        .map_err(|e| EngineError::stage("sam", e))?;
    load_sam(&files.weights(), config)
}

/// A SAM configuration from JSON: the fields present replace those of
/// `base` (a preset), the others keep the preset's values; the result is
/// checked with [`SamConfig::validate`]. For checkpoints that are not one of
/// the released presets (a distilled or test model). The fields are
/// [`SamConfig`]'s and, under `"encoder"`, [`tog_sam::EncoderConfig`]'s,
/// e.g. `{"encoder": {"img_size": 256, "embed_dim": 64, "depth": 2,
/// "global_attn_indexes": [1]}, "prompt_embed_dim": 64}`; an unknown field
/// is an error naming it. `path` is what errors name.
pub fn sam_config_from_json(base: SamConfig, text: &str, path: &Path) -> Result<SamConfig> {
    let patch: ConfigPatch = serde_json::from_str(text)
        .map_err(|e| EngineError::format(path, format!("not a SAM configuration: {e}")))?;
    let mut c = base;
    macro_rules! set {
        ($dst:expr, $src:expr, $($f:ident),*) => {
            $(if let Some(v) = $src.$f.clone() { $dst.$f = v; })*
        };
    }
    if let Some(e) = &patch.encoder {
        set!(
            c.encoder,
            e,
            img_size,
            patch_size,
            in_chans,
            embed_dim,
            depth,
            num_heads,
            mlp_ratio,
            out_chans,
            qkv_bias,
            use_rel_pos,
            use_abs_pos,
            window_size,
            global_attn_indexes
        );
    }
    set!(
        c,
        patch,
        prompt_embed_dim,
        mask_in_chans,
        num_multimask_outputs,
        iou_head_depth,
        iou_head_hidden_dim,
        decoder_depth,
        decoder_heads,
        decoder_mlp_dim,
        mask_threshold,
        pixel_mean,
        pixel_std
    );
    c.validate()
        .map_err(|e| EngineError::format(path, format!("inconsistent SAM configuration: {e}")))?;
    Ok(c)
}

/// The fields of [`SamConfig`], each optional.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ConfigPatch {
    encoder: Option<EncoderPatch>,
    prompt_embed_dim: Option<usize>,
    mask_in_chans: Option<usize>,
    num_multimask_outputs: Option<usize>,
    iou_head_depth: Option<usize>,
    iou_head_hidden_dim: Option<usize>,
    decoder_depth: Option<usize>,
    decoder_heads: Option<usize>,
    decoder_mlp_dim: Option<usize>,
    mask_threshold: Option<f32>,
    pixel_mean: Option<[f32; 3]>,
    pixel_std: Option<[f32; 3]>,
}

/// The fields of [`tog_sam::EncoderConfig`], each optional.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EncoderPatch {
    img_size: Option<usize>,
    patch_size: Option<usize>,
    in_chans: Option<usize>,
    embed_dim: Option<usize>,
    depth: Option<usize>,
    num_heads: Option<usize>,
    mlp_ratio: Option<usize>,
    out_chans: Option<usize>,
    qkv_bias: Option<bool>,
    use_rel_pos: Option<bool>,
    use_abs_pos: Option<bool>,
    window_size: Option<usize>,
    global_attn_indexes: Option<Vec<usize>>,
}

/// The tensor naming of a SAM checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamNaming {
    /// segment-anything's names (`image_encoder.…`), what [`Sam::new`] asks for.
    Meta,
    /// The hub's transformers `SamModel` names (`vision_encoder.…`), mapped by
    /// [`tog_weights::sam_rename::meta_to_transformers`].
    Transformers,
}

impl SamNaming {
    /// Reads the tensor names of `files` (safetensors headers, or a `.pth`'s
    /// pickled records, as Meta ships SAM): transformers naming when a
    /// tensor name starts with `vision_encoder.`, Meta's otherwise (a file
    /// with neither then fails to load with the missing tensor named).
    pub fn detect(files: &[PathBuf]) -> Result<Self> {
        for f in files {
            if checkpoint_names(f)?
                .iter()
                .any(|n| n.starts_with("vision_encoder."))
            {
                return Ok(SamNaming::Transformers);
            }
        }
        Ok(SamNaming::Meta)
    }
}

/// Tensor names of a checkpoint: its safetensors header, else (a `.pth`, as
/// Meta ships SAM) its pickled tensor records ([`tog_weights::tensor_shapes`]).
/// When neither reads, the error says why for both.
fn checkpoint_names(path: &Path) -> Result<Vec<String>> {
    let names = |v: Vec<(String, Vec<usize>)>| v.into_iter().map(|(n, _)| n).collect();
    match tog_weights::safetensors_shapes(path) {
        Ok(v) => Ok(names(v)),
        Err(st) => match tog_weights::tensor_shapes(path) {
            Ok(v) => Ok(names(v)),
            Err(pth) if pth.to_string() != st.to_string() => Err(EngineError::format(
                path,
                format!("{st}; read as a PyTorch checkpoint: {pth}"),
            )),
            Err(_) => Err(EngineError::format(path, st.to_string())),
        },
    }
}

/// Manifest ids of SAM weights and their presets (`sam-vit-b`, `sam-vit-l`, `sam-vit-h`).
pub const SAM_WEIGHTS_IDS: [&str; 3] = ["sam-vit-b", "sam-vit-l", "sam-vit-h"];

/// The preset of a SAM weights id (`sam-vit-l` → [`SamConfig::vit_l`]).
pub fn sam_preset(id: &str) -> Option<SamConfig> {
    match id {
        "sam-vit-b" => Some(SamConfig::vit_b()),
        "sam-vit-l" => Some(SamConfig::vit_l()),
        "sam-vit-h" => Some(SamConfig::vit_h()),
        _ => None,
    }
}

/// The scene as tog-sam's image buffer (too-small images are an error).
pub fn sam_image(image: &RgbImage) -> Result<tog_sam::RgbImage> {
    tog_sam::RgbImage::new(
        image.width() as usize,
        image.height() as usize,
        image.as_raw().clone(),
    )
    .map_err(|e| EngineError::stage(SAM_SEGMENTER_NAME, e))
}

impl Segmenter for SamSegmenter {
    fn name(&self) -> &str {
        SAM_SEGMENTER_NAME
    }

    fn segment(&self, image: &RgbImage) -> Result<StageOutput<Vec<Segment>>> {
        let img = sam_image(image)?;
        let generator = SamAutomaticMaskGenerator::new(&self.model, self.amg.clone())
            .map_err(|e| EngineError::stage(SAM_SEGMENTER_NAME, e))?;
        let records = generator
            .generate(&img)
            .map_err(|e| EngineError::stage(SAM_SEGMENTER_NAME, e))?;
        records
            .into_iter()
            .map(|r| {
                let mask = match r.segmentation {
                    Segmentation::Binary(m) => m,
                    Segmentation::Rle(rle) => rle
                        .decode()
                        .map_err(|e| EngineError::stage(SAM_SEGMENTER_NAME, e))?,
                    Segmentation::CocoRle { .. } => {
                        return Err(EngineError::stage(
                            SAM_SEGMENTER_NAME,
                            "generator returned compressed RLE",
                        ))
                    }
                };
                Ok(Segment::new(
                    mask,
                    f64::from(r.predicted_iou),
                    SAM_SEGMENTER_NAME,
                ))
            })
            .collect::<Result<Vec<_>>>()
            .map(StageOutput::from)
    }
}
