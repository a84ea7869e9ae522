//! Recognition on ResNet features: OS-TOG's N-net embedder and a softmax classifier.
//!
//! Both take images that are already the network's input (the engine makes
//! the masked, cropped, padded 256² crops); batches are split into chunks of
//! [`BATCH`] images so memory stays bounded however many segments a scene has.

use image::RgbImage;
use tog_nn::taps::{Taps, Tier};

use crate::error::{ResNetError, Result};
use crate::model::ResNet;
use crate::processor::{l2_normalize, normalize_imagenet};

/// Images per forward pass.
pub const BATCH: usize = 16;

fn chunked(
    images: &[&RgbImage],
    mut f: impl FnMut(&tog_nn::conv::FeatureMap) -> Result<Vec<Vec<f32>>>,
) -> Result<Vec<Vec<f32>>> {
    let mut out = Vec::with_capacity(images.len());
    // Images of one chunk must share a size; group consecutive equal sizes.
    let mut start = 0;
    while start < images.len() {
        let dims = images[start].dimensions();
        let mut end = start + 1;
        while end < images.len() && end - start < BATCH && images[end].dimensions() == dims {
            end += 1;
        }
        out.extend(f(&normalize_imagenet(&images[start..end])?)?);
        start = end;
    }
    Ok(out)
}

/// OS-TOG's N-net: a ResNet with its head removed; embeddings are the
/// L2-normalized pooled C5 (2048-d for ResNet-50), compared by Euclidean distance.
#[derive(Clone, Debug)]
pub struct NNet {
    net: ResNet,
}

impl NNet {
    /// Wraps a network (its `fc`, if any, is not used).
    pub fn new(net: ResNet) -> Self {
        Self { net }
    }

    /// The wrapped network.
    pub fn network(&self) -> &ResNet {
        &self.net
    }

    /// L2-normalized embeddings of RGB images (ImageNet-normalized inside).
    pub fn embed(&self, images: &[&RgbImage]) -> Result<Vec<Vec<f32>>> {
        let mut e = chunked(images, |x| self.net.pooled(x))?;
        for v in &mut e {
            l2_normalize(v);
        }
        Ok(e)
    }
}

/// Euclidean distance of two embeddings (f64 accumulation).
pub fn euclidean(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = f64::from(*x) - f64::from(*y);
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

/// A ResNet classifier with a name for each output class.
#[derive(Clone, Debug)]
pub struct Classifier {
    net: ResNet,
    classes: Vec<String>,
}

impl Classifier {
    /// Pairs a network with its class names; errors when their counts differ.
    pub fn new(net: ResNet, classes: Vec<String>) -> Result<Self> {
        let n = net.config().num_classes;
        if n != Some(classes.len()) {
            return Err(ResNetError::Config {
                message: format!(
                    "the classifier checkpoint has {} output classes but the class list names {}; \
                     give the class list the checkpoint was trained with (one name per output, in index order)",
                    n.map_or_else(|| "no".to_string(), |n| n.to_string()),
                    classes.len()
                ),
            });
        }
        Ok(Self { net, classes })
    }

    /// Class names, in output order.
    pub fn classes(&self) -> &[String] {
        &self.classes
    }

    /// The wrapped network.
    pub fn network(&self) -> &ResNet {
        &self.net
    }

    /// Softmax probabilities over the classes for each image.
    pub fn probabilities(&self, images: &[&RgbImage]) -> Result<Vec<Vec<f32>>> {
        let logits = chunked(images, |x| self.net.logits(x))?;
        Ok(logits.iter().map(|l| softmax(l)).collect())
    }
}

/// Numerically stable softmax (f64 inside, as a reference within 1 ulp of f32).
pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f64> = logits
        .iter()
        .map(|v| (f64::from(*v) - f64::from(m)).exp())
        .collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| (v / s) as f32).collect()
}

/// Every stage of what [`NNet::embed`] and [`Classifier::probabilities`]
/// compute for a batch of equally sized images (the network's inputs as they
/// are, e.g. the pipeline's 256² crops), in computing order:
///
/// | tap | shape | tier |
/// | --- | --- | --- |
/// | `input` (ImageNet-normalized, torchvision's `Normalize(ToTensor(img))`) | `[N, 3, H, W]` | `EXACT` |
/// | `stem.conv_bn_relu`, `stem.maxpool`, `layer1` … `layer4` | NCHW | `ENCODER` |
/// | `pooled` | `[N, C5]` | `ENCODER` |
/// | `embedding` (N-net: L2-normalized `pooled`) | `[N, C5]` | `ENCODER` |
/// | `logits`, `probabilities` (softmax), with a head | `[N, classes]` | `ENCODER` |
///
/// The network stages come from [`ResNet::taps`]; the normalization,
/// L2 normalization and softmax are the functions the embedder and the
/// classifier use.
pub fn taps(net: &ResNet, images: &[&RgbImage]) -> Result<Taps> {
    let x = normalize_imagenet(images)?;
    let mut out = Taps::new();
    out.push_nchw("input", &x, Tier::EXACT);
    for tap in net.taps(&x)? {
        let (name, shape, tier) = (tap.name.clone(), tap.shape.clone(), tap.tier);
        let dim = shape.last().copied().unwrap_or(0).max(1);
        match name.as_str() {
            "pooled" => {
                let mut e = tap.data.clone();
                for v in e.chunks_exact_mut(dim) {
                    l2_normalize(v);
                }
                out.push(name, shape.clone(), tap.data, tier);
                out.push("embedding", shape, e, Tier::ENCODER);
            }
            "logits" => {
                let p: Vec<f32> = tap.data.chunks_exact(dim).flat_map(softmax).collect();
                out.push(name, shape.clone(), tap.data, tier);
                out.push("probabilities", shape, p, Tier::ENCODER);
            }
            _ => out.push(name, shape, tap.data, tier),
        }
    }
    Ok(out)
}
