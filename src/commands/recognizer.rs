//! `--recognizer` and its weights flags, shared by `tog predict` and `tog eval`.

use std::path::PathBuf;

use anyhow::{bail, Context};
use serde_json::{json, Value};
use tog_engine::adapters::{
    ClassifierRecognizer, ClipRecognizer, NNetRecognizer, CLASSIFIER_NAME, CLIP_WEIGHTS_ID,
    NNET_IMAGENET_ID, NNET_IMAGENET_NAME,
};
use tog_engine::pipeline::testing::MeanColourRecognizer;
use tog_engine::stages::ObjectRecognizer;
use tog_resnet::ResNetConfig;
use tog_weights::{KeyMap, Resolver};

/// Which object recogniser runs.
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

/// The recogniser flags.
#[derive(Debug, clap::Args)]
pub struct RecognizerArgs {
    /// Object recogniser (`tog predict`: clip by default; `tog eval`: mean-colour).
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
    /// resnet50 (os_tog's and the default) or resnet101, or a JSON file with
    /// tog-resnet's `ResNetConfig` fields (block, layers, widths, …).
    #[arg(long, value_name = "NAME_OR_JSON", default_value = "resnet50")]
    pub resnet_arch: String,
}

impl RecognizerArgs {
    fn key_map(&self) -> anyhow::Result<KeyMap> {
        Ok(match self.key_map.as_deref() {
            None => KeyMap::identity(),
            Some("os-tog") => KeyMap::os_tog_nnet(),
            Some(spec) => KeyMap::parse(spec).context("--key-map")?,
        })
    }

    fn arch(&self) -> anyhow::Result<ResNetConfig> {
        if let Some(cfg) = ResNetConfig::named(&self.resnet_arch) {
            return Ok(cfg);
        }
        let path = std::path::Path::new(&self.resnet_arch);
        if !path.is_file() {
            bail!(
                "--resnet-arch {:?}: not a preset (resnet18, resnet34, resnet50, resnet101) nor a JSON file",
                self.resnet_arch
            );
        }
        ResNetConfig::from_json_file(path).context("--resnet-arch")
    }

    /// Builds the chosen recogniser (`default` when `--recognizer` is absent);
    /// appends a load report per network to `weights`.
    pub fn build(
        &self,
        default: RecognizerArg,
        resolver: &Resolver,
        weights: &mut Vec<Value>,
    ) -> anyhow::Result<Box<dyn ObjectRecognizer>> {
        let which = self.recognizer.unwrap_or(default);
        let unused = |flag: &str, set: bool| -> anyhow::Result<()> {
            if set {
                bail!("{flag} is only used with another --recognizer; drop it or pick that recogniser");
            }
            Ok(())
        };
        if which != RecognizerArg::Nnet {
            unused("--nnet-checkpoint", self.nnet_checkpoint.is_some())?;
        }
        if which != RecognizerArg::Classifier {
            unused(
                "--classifier-checkpoint",
                self.classifier_checkpoint.is_some(),
            )?;
            unused("--classes", self.classes.is_some())?;
        }
        Ok(match which {
            RecognizerArg::MeanColour => Box::new(MeanColourRecognizer),
            RecognizerArg::Clip => {
                let (rec, report) = ClipRecognizer::load(resolver)
                    .with_context(|| format!("loading CLIP weights `{CLIP_WEIGHTS_ID}`"))?;
                weights.push(report_json(CLIP_WEIGHTS_ID, &report));
                Box::new(rec)
            }
            RecognizerArg::Nnet => {
                let keys = self.key_map()?;
                let ckpt = self.nnet_checkpoint.as_deref();
                let what = ckpt.map_or_else(
                    || format!("N-net's ImageNet fallback `{NNET_IMAGENET_ID}`"),
                    |p| format!("the N-net checkpoint {}", p.display()),
                );
                let (rec, report) = NNetRecognizer::load(resolver, ckpt, &keys, &self.arch()?)
                    .map_err(|e| hint_key_map(e.into(), &keys))
                    .with_context(|| format!("loading {what}"))?;
                let id = ckpt.map_or(NNET_IMAGENET_ID.to_string(), |p| p.display().to_string());
                weights.push(report_json(&id, &report));
                Box::new(rec)
            }
            RecognizerArg::Classifier => {
                let (Some(ckpt), Some(classes)) = (&self.classifier_checkpoint, &self.classes)
                else {
                    bail!(
                        "--recognizer classifier needs --classifier-checkpoint FILE (a trained ResNet-50) \
                         and --classes FILE (its class names in output order); no public Standard-TOG classifier exists"
                    );
                };
                let keys = self.key_map()?;
                let (rec, report) = ClassifierRecognizer::load(ckpt, classes, &keys, &self.arch()?)
                    .map_err(|e| hint_key_map(e.into(), &keys))
                    .with_context(|| format!("loading the classifier {}", ckpt.display()))?;
                weights.push(report_json(CLASSIFIER_NAME, &report));
                Box::new(rec)
            }
        })
    }
}

/// Adds a `--key-map` suggestion to a load error about missing torchvision names.
fn hint_key_map(e: anyhow::Error, keys: &KeyMap) -> anyhow::Error {
    let text = format!("{e:#}");
    if keys.is_identity() && text.contains("missing tensor conv1.weight") {
        e.context(
            "the checkpoint does not use torchvision's names: for os_tog's checkpoints pass --key-map os-tog, \
             otherwise --key-map FROM=TO,… (e.g. module.= to strip DataParallel's prefix)",
        )
    } else {
        e
    }
}

/// The load report of one network, for the output JSON.
pub fn report_json(id: &str, r: &tog_weights::LoadReport) -> Value {
    json!({
        "id": id,
        "files": r.files,
        "tensors_used": r.used.len(),
        "tensors_unused": r.unused,
    })
}

/// A note for the output about what the recogniser named `name` is.
pub fn stage_note(name: &str) -> Option<String> {
    match name {
        "mean-colour" => Some(
            "recogniser `mean-colour` compares mean RGB with the entry's object (no network)".into(),
        ),
        NNET_IMAGENET_NAME => Some(format!(
            "recogniser `{NNET_IMAGENET_NAME}` is N-net on torchvision's ImageNet ResNet-50 (`{NNET_IMAGENET_ID}`): \
             no trained N-net checkpoint was given (--nnet-checkpoint)"
        )),
        _ => None,
    }
}
