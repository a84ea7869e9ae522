//! SAM's automatic mask generator as the engine's [`Segmenter`].
//!
//! The adapter only converts: the scene image to tog-sam's RGB buffer, each
//! generated mask to a [`Segment`] (score = SAM's predicted IoU, source
//! `sam-amg`). Size-subset filtering is not done here; the pipeline applies
//! SSF to every segmenter's output.

use std::path::PathBuf;

use candle_core::{DType, Device};
use image::RgbImage;
use tog_sam::{AmgConfig, OutputMode, Sam, SamAutomaticMaskGenerator, SamConfig, Segmentation};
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

    /// Builds the model of `config` from safetensors `files` with Meta's
    /// key names; returns the load report. A missing or mis-shaped tensor is
    /// an error naming it and the files.
    pub fn from_safetensors(
        files: &[PathBuf],
        config: &SamConfig,
        amg: AmgConfig,
    ) -> Result<(Self, LoadReport)> {
        let (model, report) =
            tog_weights::load_safetensors(files, DType::F32, &Device::Cpu, |vb| {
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
