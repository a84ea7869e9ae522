//! `--affordance` and its weights flags, shared by `tog predict`, `tog serve` and `tog eval`:
//! they choose the framework's [`AffordanceSpec`]; tog-engine builds it.

use std::path::PathBuf;

use tog_engine::framework::{AffCorrsSpec, AffordanceSpec, Foreground, MaskRcnnSpec};

use super::maskrcnn::MaskRcnnAffordanceArgs;

/// Which affordance stage runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AffordanceArg {
    /// AffCorrs when DINO ViT-S/8 weights resolve (`tog weights pull dino-vits8` or
    /// --dino-checkpoint), else the aligned-transfer baseline (the output says which ran).
    Auto,
    /// AffCorrs: DINO ViT-S/8 part correspondence + dense CRF (needs `dino-vits8`).
    Affcorrs,
    /// The reference task region carried over by crop, pad and alignment (no network).
    AlignedTransfer,
    /// Standard-TOG: a Mask R-CNN affordance detector on the target crop
    /// (--maskrcnn-checkpoint, --maskrcnn-classes).
    Maskrcnn,
}

/// Where AffCorrs takes the target object's foreground from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ForegroundArg {
    /// DINO's CLS-attention saliency, as os_tog runs AffCorrs.
    Saliency,
    /// The chosen segment's mask.
    Segment,
}

/// The affordance flags.
#[derive(Debug, clap::Args)]
pub struct AffordanceArgs {
    /// Affordance stage (default: auto, or the --framework preset's).
    #[arg(long, value_enum)]
    pub affordance: Option<AffordanceArg>,
    /// DINO ViT-S/8 checkpoint for AffCorrs (safetensors with timm's names, or
    /// torch hub's dino_deitsmall8_pretrain.pth); default: the `dino-vits8` weights.
    #[arg(long, value_name = "FILE")]
    pub dino_checkpoint: Option<PathBuf>,
    /// DINO hyper-parameters (JSON, the fields of tog-affcorrs' DinoConfig) for a
    /// --dino-checkpoint that is not ViT-S/8, e.g. tests/fixtures/affcorrs/whole/config.json
    /// (AffCorrs reads block 11 and heads 0, 2, 4, 5: at least 12 blocks, 6 heads); default: ViT-S/8.
    #[arg(long, value_name = "FILE")]
    pub dino_config: Option<PathBuf>,
    /// AffCorrs settings (JSON, the fields of tog-affcorrs' AffCorrsConfig; absent ones keep
    /// the reference's), e.g. {"load_size": 128, "matching": {"n_kq": 5, "n_kt": 20, "n_kt_bg": 10}}
    /// for a faster, coarser transfer; default: the reference's (load size 256, 10/80/80 clusters).
    #[arg(long, value_name = "FILE")]
    pub affcorrs_config: Option<PathBuf>,
    /// AffCorrs' target foreground (default: saliency).
    #[arg(long, value_enum)]
    pub affcorrs_foreground: Option<ForegroundArg>,
    /// The Mask R-CNN affordance detector.
    #[command(flatten)]
    pub maskrcnn: MaskRcnnAffordanceArgs,
}

impl AffordanceArgs {
    /// The affordance stage the flags choose as the framework's configuration
    /// (`default` when `--affordance` is absent; its AffCorrs settings are
    /// overridden by the flags that are given).
    pub fn spec(&self, default: AffordanceSpec) -> AffordanceSpec {
        let base = match &default {
            AffordanceSpec::Auto(a) | AffordanceSpec::Affcorrs(a) => a.clone(),
            _ => AffCorrsSpec::default(),
        };
        let settings = AffCorrsSpec {
            dino_checkpoint: self.dino_checkpoint.clone().or(base.dino_checkpoint),
            dino_config: self.dino_config.clone().or(base.dino_config),
            affcorrs_config: self.affcorrs_config.clone().or(base.affcorrs_config),
            foreground: match self.affcorrs_foreground {
                None => base.foreground,
                Some(ForegroundArg::Saliency) => Foreground::Saliency,
                Some(ForegroundArg::Segment) => Foreground::Segment,
            },
        };
        let maskrcnn_base = match &default {
            AffordanceSpec::MaskRcnn(m) => m.clone(),
            _ => MaskRcnnSpec::default(),
        };
        match self.affordance {
            None => match default {
                AffordanceSpec::Auto(_) => AffordanceSpec::Auto(settings),
                AffordanceSpec::Affcorrs(_) => AffordanceSpec::Affcorrs(settings),
                AffordanceSpec::MaskRcnn(_) => {
                    AffordanceSpec::MaskRcnn(self.maskrcnn.spec(maskrcnn_base))
                }
                other => other,
            },
            Some(AffordanceArg::Maskrcnn) => {
                AffordanceSpec::MaskRcnn(self.maskrcnn.spec(maskrcnn_base))
            }
            Some(AffordanceArg::Auto) => AffordanceSpec::Auto(settings),
            Some(AffordanceArg::Affcorrs) => AffordanceSpec::Affcorrs(settings),
            Some(AffordanceArg::AlignedTransfer) => AffordanceSpec::AlignedTransfer,
        }
    }
}
