//! `--recognizer` and its weights flags, shared by `tog predict` and `tog eval`.

use std::path::PathBuf;

use anyhow::bail;
use tog_engine::framework::{RecognizerSpec, ResNetSpec};

/// Which object recognizer runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RecognizerArg {
    /// Binary-TOG: CLIP ViT-B/32 zero-shot against the entry's description (needs `clip-vit-b32`).
    Clip,
    /// OS-TOG: N-net, nearest ResNet-50 embedding to the entry's reference image
    /// (--nnet-checkpoint, else torchvision's ImageNet ResNet-50 `resnet50-tv2-in1k`).
    Nnet,
    /// Standard-TOG: a ResNet-50 classifier over known classes (--classifier-checkpoint, --classes).
    Classifier,
    /// Mean-RGB distance to the entry's object (no network; a dry-run baseline).
    MeanColour,
}

/// The recognizer flags.
#[derive(Debug, clap::Args)]
pub struct RecognizerArgs {
    /// Object recognizer (`tog predict`: clip by default; `tog eval`: mean-colour).
    #[arg(long, value_enum)]
    pub recognizer: Option<RecognizerArg>,
    /// Trained N-net checkpoint (ResNet-50; .safetensors or .pth, e.g. os_tog's
    /// object_recognition_model.pt with `--key-map os-tog`). Without it N-net runs on
    /// torchvision's ImageNet ResNet-50 and the trace names the stage `nnet-imagenet`.
    #[arg(long, value_name = "FILE")]
    pub nnet_checkpoint: Option<PathBuf>,
    /// ResNet-50 classifier checkpoint for `--recognizer classifier` (.safetensors or .pth).
    #[arg(long, value_name = "FILE")]
    pub classifier_checkpoint: Option<PathBuf>,
    /// The classifier's class names, one per output index: a JSON array or a text
    /// file with one name per line. A name is a knowledge-base key, subcategory or category.
    #[arg(long, value_name = "FILE")]
    pub classes: Option<PathBuf>,
    /// Renames the tensors of --nnet-checkpoint / --classifier-checkpoint before loading:
    /// `os-tog` (os_tog's `module.feature_extractor.model.N.` names) or prefix rules
    /// `FROM=TO,FROM=TO` applied in order (an empty TO strips, e.g. `module.=`).
    #[arg(long, value_name = "SPEC")]
    pub key_map: Option<String>,
    /// Architecture of --nnet-checkpoint / --classifier-checkpoint: resnet18, resnet34,
    /// resnet50 (os_tog's; the default) or resnet101, or a JSON file with
    /// tog-resnet's `ResNetConfig` fields (block, layers, widths, …).
    #[arg(long, value_name = "NAME_OR_JSON")]
    pub resnet_arch: Option<String>,
}

impl RecognizerArgs {
    /// The recognizer the flags choose (`default` when `--recognizer` is
    /// absent) as the framework's configuration; refuses flags that belong
    /// to another recognizer.
    pub fn spec(&self, default: RecognizerSpec) -> anyhow::Result<RecognizerSpec> {
        let which = self.recognizer;
        let is = |r: RecognizerArg| match which {
            Some(w) => w == r,
            None => matches!(
                (&default, r),
                (RecognizerSpec::Nnet(_), RecognizerArg::Nnet)
                    | (RecognizerSpec::Classifier(_), RecognizerArg::Classifier)
            ),
        };
        let unused = |flag: &str, set: bool| -> anyhow::Result<()> {
            if set {
                bail!("{flag} is only used with another --recognizer; drop it or pick that recognizer");
            }
            Ok(())
        };
        if !is(RecognizerArg::Nnet) {
            unused("--nnet-checkpoint", self.nnet_checkpoint.is_some())?;
        }
        if !is(RecognizerArg::Classifier) {
            unused(
                "--classifier-checkpoint",
                self.classifier_checkpoint.is_some(),
            )?;
            unused("--classes", self.classes.is_some())?;
        }
        let resnet = |base: ResNetSpec, checkpoint: &Option<PathBuf>| ResNetSpec {
            checkpoint: checkpoint.clone().or(base.checkpoint),
            key_map: self.key_map.clone().or(base.key_map),
            arch: self.resnet_arch.clone().unwrap_or(base.arch),
            classes: self.classes.clone().or(base.classes),
        };
        let base = |r: &RecognizerSpec| match r {
            RecognizerSpec::Nnet(s) | RecognizerSpec::Classifier(s) => s.clone(),
            _ => ResNetSpec::default(),
        };
        let spec = match which {
            None => default,
            Some(RecognizerArg::Clip) => RecognizerSpec::Clip,
            Some(RecognizerArg::MeanColour) => RecognizerSpec::MeanColour,
            Some(RecognizerArg::Nnet) => RecognizerSpec::Nnet(base(&default)),
            Some(RecognizerArg::Classifier) => RecognizerSpec::Classifier(base(&default)),
        };
        Ok(match spec {
            RecognizerSpec::Nnet(b) => RecognizerSpec::Nnet(resnet(b, &self.nnet_checkpoint)),
            RecognizerSpec::Classifier(b) => {
                let s = resnet(b, &self.classifier_checkpoint);
                if s.checkpoint.is_none() || s.classes.is_none() {
                    bail!(
                        "--recognizer classifier needs --classifier-checkpoint FILE (a trained ResNet-50) \
                         and --classes FILE (its class names in output order); no public Standard-TOG classifier exists"
                    );
                }
                RecognizerSpec::Classifier(s)
            }
            other => other,
        })
    }
}

/// Adds a `--key-map` suggestion to a framework build error about missing
/// torchvision names in a ResNet checkpoint the flags gave.
pub fn hint_key_map(e: anyhow::Error, spec: &RecognizerSpec) -> anyhow::Error {
    let identity = match spec {
        RecognizerSpec::Nnet(s) | RecognizerSpec::Classifier(s) => s.key_map.is_none(),
        _ => false,
    };
    let text = format!("{e:#}");
    if identity && text.contains("missing tensor conv1.weight") {
        e.context(
            "the checkpoint does not use torchvision's names: for os_tog's checkpoints pass --key-map os-tog, \
             otherwise --key-map FROM=TO,… (e.g. module.= to strip DataParallel's prefix)",
        )
    } else {
        e
    }
}
