//! SAM's automatic mask generator as the engine's [`Segmenter`].
//!
//! The adapter only converts: the scene image to tog-sam's RGB buffer, each
//! generated mask to a [`Segment`] (score = SAM's predicted IoU, source
//! `sam-amg`). Size-subset filtering is not done here; the pipeline applies
//! SSF to every segmenter's output.

use std::io::Read;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use image::RgbImage;
pub use tog_sam::{AmgConfig, SamConfig};
use tog_sam::{OutputMode, Sam, SamAutomaticMaskGenerator, Segmentation};
use tog_weights::{LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::stages::Segmenter;
use crate::types::Segment;

/// Name of the stage in traces and errors.
pub const SAM_SEGMENTER_NAME: &str = "sam-amg";

fn stage_err(e: impl std::fmt::Display) -> EngineError {
    EngineError::Stage {
        stage: SAM_SEGMENTER_NAME.to_string(),
        message: e.to_string(),
    }
}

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
        SamAutomaticMaskGenerator::new(&model, amg.clone()).map_err(stage_err)?;
        Ok(SamSegmenter { model, amg })
    }

    /// Builds the model of `config` from safetensors `files`, with Meta's
    /// key names or the hub's transformers names (detected from the files'
    /// headers, see [`SamNaming::detect`]); returns the load report. A
    /// missing or mis-shaped tensor is an error naming it and the files.
    pub fn from_safetensors(
        files: &[PathBuf],
        config: &SamConfig,
        amg: AmgConfig,
    ) -> Result<(Self, LoadReport)> {
        let naming = SamNaming::detect(files)?;
        let (model, report) =
            tog_weights::load_safetensors(files, DType::F32, &Device::Cpu, |vb| {
                let vb = match naming {
                    SamNaming::Meta => vb,
                    SamNaming::Transformers => {
                        vb.rename_f(tog_weights::sam_rename::meta_to_transformers)
                    }
                };
                Sam::new(config, vb).map_err(|e| candle_core::Error::Msg(e.to_string()))
            })
            .map_err(stage_err)?;
        Ok((Self::new(model, amg)?, report))
    }

    /// Resolves the weights of manifest entry `id` through `resolver` (no
    /// download) and builds the model of `config`. A missing file is an
    /// error naming it and the `tog weights pull` command that fetches it.
    pub fn load(
        resolver: &Resolver,
        id: &str,
        config: &SamConfig,
        amg: AmgConfig,
    ) -> Result<(Self, LoadReport)> {
        let entry = tog_weights::entry(id).map_err(stage_err)?;
        let files = resolver.resolve(entry).map_err(stage_err)?;
        Self::from_safetensors(&files.weights(), config, amg)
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
    /// Reads the safetensors headers of `files`: transformers naming when a
    /// tensor name starts with `vision_encoder.`, Meta's otherwise (a file
    /// with neither then fails to load with the missing tensor named).
    pub fn detect(files: &[PathBuf]) -> Result<Self> {
        for f in files {
            if safetensors_names(f)?
                .iter()
                .any(|n| n.starts_with("vision_encoder."))
            {
                return Ok(SamNaming::Transformers);
            }
        }
        Ok(SamNaming::Meta)
    }
}

/// Tensor names in a safetensors file's header (8-byte little-endian length, then JSON).
fn safetensors_names(path: &Path) -> Result<Vec<String>> {
    let bad = |m: String| EngineError::format(path, format!("not a safetensors file: {m}"));
    let mut f = std::fs::File::open(path).map_err(|e| EngineError::io(path, e))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .map_err(|e| bad(format!("header length: {e}")))?;
    let len = u64::from_le_bytes(len);
    if len > MAX_HEADER_BYTES {
        return Err(bad(format!("header of {len} bytes")));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .map_err(|e| bad(format!("header: {e}")))?;
    let v: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("header JSON: {e}")))?;
    let obj = v
        .as_object()
        .ok_or_else(|| bad("header is not a JSON object".to_string()))?;
    Ok(obj
        .keys()
        .filter(|k| k.as_str() != "__metadata__")
        .cloned()
        .collect())
}

/// The safetensors format caps its header at 100 MB.
const MAX_HEADER_BYTES: u64 = 100_000_000;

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
    .map_err(stage_err)
}

impl Segmenter for SamSegmenter {
    fn name(&self) -> &str {
        SAM_SEGMENTER_NAME
    }

    fn segment(&self, image: &RgbImage) -> Result<Vec<Segment>> {
        let img = sam_image(image)?;
        let generator =
            SamAutomaticMaskGenerator::new(&self.model, self.amg.clone()).map_err(stage_err)?;
        let records = generator.generate(&img).map_err(stage_err)?;
        records
            .into_iter()
            .map(|r| {
                let mask = match r.segmentation {
                    Segmentation::Binary(m) => m,
                    Segmentation::Rle(rle) => rle.decode().map_err(stage_err)?,
                    Segmentation::CocoRle { .. } => {
                        return Err(stage_err("generator returned compressed RLE"))
                    }
                };
                Ok(Segment::new(
                    mask,
                    f64::from(r.predicted_iou),
                    SAM_SEGMENTER_NAME,
                ))
            })
            .collect()
    }
}
