//! ResNet-50 recognizers: OS-TOG's one-shot N-net and Standard-TOG's classifier.
//!
//! Both see the pipeline's scene crops as they are: each kept segment's
//! masked image cropped to its box and centre-padded to 256² (os_tog's
//! `pad_PIL_image`; larger boxes are centre-cropped, as torchvision's `Pad`
//! with negative padding does), ImageNet-normalized.
//!
//! - [`NNetRecognizer`] (OS-TOG): the knowledge-base reference is the masked
//!   reference image resized to 256×256 (Pillow bilinear, aspect not kept: os_tog's
//!   `Resize((256, 256))`); score = −‖e_segment − e_reference‖₂ of the
//!   L2-normalized pooled embeddings, so the nearest segment wins. Reference
//!   embeddings are cached per entry key and content (image and mask bytes),
//!   so they are computed once per process and recomputed when a reloaded
//!   entry's image or mask differs.
//! - [`ClassifierRecognizer`] (Standard-TOG): softmax over the checkpoint's
//!   classes; a segment's score is the probability of the target's class. The
//!   target's class is looked up by the entry's key, then its subcategory, then
//!   its category; an entry none of whose names is a class is not applicable
//!   ([`ObjectRecognizer::not_applicable`]), which the pipeline records as a
//!   diagnostic (the paper: Standard-TOG takes no part in unknown categories).
//!   The trained classifier is not public; its input is defined here as the
//!   same crops N-net sees.

use std::collections::hash_map::DefaultHasher;
use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device};
use image::RgbImage;
use tog_resnet::recognition::euclidean;
/// The network's configuration and its stage-by-stage taps (`tog parity resnet`).
pub use tog_resnet::{recognition::taps, ResNetConfig};
use tog_resnet::{Classifier, NNet, ResNet};
use tog_weights::{KeyMap, LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::kb::KbEntry;
use crate::stages::{ObjectRecognizer, SceneFeatures, SegmentCrop, StageOutput};
use crate::types::Segment;

/// Manifest id of the ImageNet ResNet-50 N-net falls back to without a trained checkpoint.
pub const NNET_IMAGENET_ID: &str = "resnet50-tv2-in1k";
/// Stage name of N-net with a trained checkpoint.
pub const NNET_NAME: &str = "nnet";
/// Stage name of N-net running on ImageNet weights (no trained N-net checkpoint).
pub const NNET_IMAGENET_NAME: &str = "nnet-imagenet";
/// Stage name of the classifier.
pub const CLASSIFIER_NAME: &str = "resnet-classifier";
/// Side of the square the reference image is resized to (os_tog: 256).
pub const REFERENCE_SIDE: u32 = 256;

/// Loads a torchvision-layout ResNet of `cfg` from `files` (safetensors or
/// `.pth`), renaming tensors with `keys` first.
pub fn load_resnet(
    files: &[PathBuf],
    keys: &KeyMap,
    cfg: &ResNetConfig,
) -> Result<(ResNet, LoadReport)> {
    tog_weights::load_checkpoint(files, keys, DType::F32, &Device::Cpu, |vb| {
        ResNet::new(cfg, vb)
    })
    .map_err(|e| EngineError::stage("load resnet", e))
}

/// The number of classes of a checkpoint's `fc` head (the rows of `fc.weight`
/// after renaming), or `None` when it has no head; reads only the header.
pub fn checkpoint_classes(files: &[PathBuf], keys: &KeyMap) -> Result<Option<usize>> {
    for f in files {
        for (name, shape) in
            tog_weights::tensor_shapes(f).map_err(|e| EngineError::stage("load resnet", e))?
        {
            if keys.apply(&name) == "fc.weight" {
                return Ok(shape.first().copied());
            }
        }
    }
    Ok(None)
}

/// Reference embeddings by (entry key, content hash).
type ReferenceCache = HashMap<(String, u64), Arc<Vec<f32>>>;

/// OS-TOG's one-shot recognizer over N-net embeddings.
#[derive(Debug)]
pub struct NNetRecognizer {
    nnet: NNet,
    name: &'static str,
    cache: Mutex<ReferenceCache>,
}

impl NNetRecognizer {
    /// Wraps an embedder; `trained` says whether its weights are a trained
    /// N-net (stage name `nnet`) or ImageNet's (`nnet-imagenet`).
    pub fn new(nnet: NNet, trained: bool) -> Self {
        Self {
            nnet,
            name: if trained {
                NNET_NAME
            } else {
                NNET_IMAGENET_NAME
            },
            cache: Mutex::new(HashMap::new()),
        }
    }

    /// Loads a trained N-net of architecture `arch` (os_tog: ResNet-50) from
    /// `checkpoint` (any `fc` head is ignored; `keys` renames its tensors, e.g.
    /// [`KeyMap::os_tog_nnet`]), or, without one, torchvision's ImageNet
    /// ResNet-50 ([`NNET_IMAGENET_ID`], whatever `arch` says) through `resolver`.
    pub fn load(
        resolver: &Resolver,
        checkpoint: Option<&Path>,
        keys: &KeyMap,
        arch: &ResNetConfig,
    ) -> Result<(Self, LoadReport)> {
        let cfg = match checkpoint {
            Some(_) => arch.clone().with_classes(None),
            None => ResNetConfig::resnet50().with_classes(None),
        };
        let (files, trained) = match checkpoint {
            Some(p) => (vec![p.to_path_buf()], true),
            None => {
                let entry = tog_weights::entry(NNET_IMAGENET_ID)
                    .map_err(|e| EngineError::stage(NNET_NAME, e))?;
                let files = resolver
                    .resolve(entry)
                    .map_err(|e| EngineError::stage(NNET_NAME, e))?;
                (files.weights(), false)
            }
        };
        let (net, report) = load_resnet(&files, keys, &cfg)?;
        Ok((Self::new(NNet::new(net), trained), report))
    }

    /// The embedder.
    pub fn nnet(&self) -> &NNet {
        &self.nnet
    }

    /// os_tog's reference input: the entry's image with everything outside its
    /// object mask black, resized to 256×256 (Pillow bilinear).
    pub fn reference_input(entry: &KbEntry) -> Result<RgbImage> {
        if entry.object_mask.is_empty() {
            return Err(EngineError::Input(format!(
                "knowledge-base entry {:?} has an empty object mask ({}): N-net needs the reference object's pixels; fix the mask",
                entry.key,
                entry.image_path.display()
            )));
        }
        if entry.object_mask.dims() != entry.dims() {
            return Err(EngineError::Input(format!(
                "knowledge-base entry {:?}: object mask {:?} does not match its image {:?}",
                entry.key,
                entry.object_mask.dims(),
                entry.dims()
            )));
        }
        let mut masked = entry.image.clone();
        for (x, y, p) in masked.enumerate_pixels_mut() {
            if !entry.object_mask.get(x as usize, y as usize) {
                p.0 = [0, 0, 0];
            }
        }
        tog_resnet::processor::resize_bilinear(&masked, REFERENCE_SIDE, REFERENCE_SIDE)
            .map_err(|e| EngineError::stage(NNET_NAME, e))
    }

    /// The reference embedding of `entry`, computed once per key and content.
    pub fn reference_embedding(&self, entry: &KbEntry) -> Result<Arc<Vec<f32>>> {
        let mut h = DefaultHasher::new();
        entry.image.dimensions().hash(&mut h);
        entry.image.as_raw().hash(&mut h);
        entry.object_mask.words().hash(&mut h);
        let key = (entry.key.clone(), h.finish());
        let poisoned = || EngineError::stage(self.name, "reference cache lock poisoned");
        if let Some(e) = self.cache.lock().map_err(|_| poisoned())?.get(&key) {
            return Ok(e.clone());
        }
        let input = Self::reference_input(entry)?;
        let e = self
            .nnet
            .embed(&[&input])
            .map_err(|e| EngineError::stage(self.name, e))?
            .pop()
            .ok_or_else(|| EngineError::stage(self.name, "no embedding returned"))?;
        let e = Arc::new(e);
        let mut cache = self.cache.lock().map_err(|_| poisoned())?;
        cache.retain(|(k, _), _| k != &entry.key);
        cache.insert(key, e.clone());
        Ok(e)
    }

    /// Reference embeddings currently cached.
    pub fn cached_references(&self) -> usize {
        self.cache.lock().map_or(0, |c| c.len())
    }
}

fn crop_images(crops: &[SegmentCrop]) -> Vec<&RgbImage> {
    crops.iter().map(|c| &c.image).collect()
}

impl ObjectRecognizer for NNetRecognizer {
    fn name(&self) -> &str {
        self.name
    }

    fn prepare(
        &self,
        _image: &RgbImage,
        _segments: &[Segment],
        crops: &[SegmentCrop],
    ) -> Result<StageOutput<SceneFeatures>> {
        let per_segment = self
            .nnet
            .embed(&crop_images(crops))
            .map_err(|e| EngineError::stage(self.name, e))?;
        Ok(SceneFeatures::from(per_segment).into())
    }

    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<StageOutput<Vec<f64>>> {
        let r = self.reference_embedding(entry)?;
        let scores: Vec<f64> = features
            .per_segment
            .iter()
            .map(|e| -euclidean(e, &r))
            .collect();
        Ok(scores.into())
    }
}

/// Reads a class list: a JSON array of names, or a text file with one name
/// per line (blank lines and lines starting with `#` skipped). Index = output
/// of the classifier. Duplicate names are an error.
pub fn read_class_list(path: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).map_err(|e| EngineError::io(path, e))?;
    let names: Vec<String> = if text.trim_start().starts_with('[') {
        serde_json::from_str(&text).map_err(|e| {
            EngineError::format(path, format!("not a JSON array of class names: {e}"))
        })?
    } else {
        text.lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(str::to_string)
            .collect()
    };
    if names.is_empty() {
        return Err(EngineError::format(path, "the class list is empty"));
    }
    let mut seen = std::collections::HashSet::new();
    if let Some(d) = names.iter().find(|n| !seen.insert(n.as_str())) {
        return Err(EngineError::format(
            path,
            format!("class {d:?} is listed twice; each output index needs its own name"),
        ));
    }
    Ok(names)
}

/// Standard-TOG's closed-set recognizer: a ResNet classifier over named classes.
#[derive(Debug)]
pub struct ClassifierRecognizer {
    classifier: Classifier,
    index: HashMap<String, usize>,
}

impl ClassifierRecognizer {
    /// Wraps a classifier.
    pub fn new(classifier: Classifier) -> Self {
        let index = classifier
            .classes()
            .iter()
            .enumerate()
            .map(|(i, c)| (c.clone(), i))
            .collect();
        Self { classifier, index }
    }

    /// Loads a classifier of architecture `arch` (its class count is taken
    /// from the checkpoint's `fc`) from `checkpoint` with the class names in
    /// `classes_file`; errors when the checkpoint's head and the list disagree.
    pub fn load(
        checkpoint: &Path,
        classes_file: &Path,
        keys: &KeyMap,
        arch: &ResNetConfig,
    ) -> Result<(Self, LoadReport)> {
        let classes = read_class_list(classes_file)?;
        let files = vec![checkpoint.to_path_buf()];
        let n = checkpoint_classes(&files, keys)?.ok_or_else(|| {
            EngineError::Input(format!(
                "{}: the checkpoint has no fc.weight (no classifier head); give a ResNet-50 trained as a classifier",
                checkpoint.display()
            ))
        })?;
        if n != classes.len() {
            return Err(EngineError::Input(format!(
                "{} has {n} output classes but {} lists {}; give the class list the checkpoint was trained with (one name per output, in index order)",
                checkpoint.display(),
                classes_file.display(),
                classes.len()
            )));
        }
        let cfg = arch.clone().with_classes(Some(n));
        let (net, report) = load_resnet(&files, keys, &cfg)?;
        let classifier =
            Classifier::new(net, classes).map_err(|e| EngineError::stage(CLASSIFIER_NAME, e))?;
        Ok((Self::new(classifier), report))
    }

    /// The class of `entry`: its key, else its subcategory, else its category.
    pub fn class_of(&self, entry: &KbEntry) -> Option<usize> {
        [&entry.key, &entry.subcategory, &entry.category]
            .into_iter()
            .find_map(|n| self.index.get(n.as_str()).copied())
    }

    /// The classifier.
    pub fn classifier(&self) -> &Classifier {
        &self.classifier
    }
}

impl ObjectRecognizer for ClassifierRecognizer {
    fn name(&self) -> &str {
        CLASSIFIER_NAME
    }

    fn prepare(
        &self,
        _image: &RgbImage,
        _segments: &[Segment],
        crops: &[SegmentCrop],
    ) -> Result<StageOutput<SceneFeatures>> {
        let per_segment = self
            .classifier
            .probabilities(&crop_images(crops))
            .map_err(|e| EngineError::stage(CLASSIFIER_NAME, e))?;
        Ok(SceneFeatures::from(per_segment).into())
    }

    fn not_applicable(&self, entry: &KbEntry) -> Option<String> {
        match self.class_of(entry) {
            Some(_) => None,
            None => Some(format!(
                "the classifier does not know {:?} (neither its key, subcategory {:?} nor category {:?} is one of its {} classes): Standard-TOG cannot recognize unknown categories",
                entry.key,
                entry.subcategory,
                entry.category,
                self.classifier.classes().len()
            )),
        }
    }

    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<StageOutput<Vec<f64>>> {
        let c = self.class_of(entry).ok_or_else(|| {
            EngineError::stage(
                CLASSIFIER_NAME,
                self.not_applicable(entry).unwrap_or_default(),
            )
        })?;
        features
            .per_segment
            .iter()
            .map(|p| {
                p.get(c).map(|v| f64::from(*v)).ok_or_else(|| {
                    EngineError::stage(CLASSIFIER_NAME, "a segment's probabilities miss a class")
                })
            })
            .collect::<Result<Vec<f64>>>()
            .map(StageOutput::from)
    }
}
