//! `tog parity resnet`: torchvision's ResNet as tog's N-net embedder and
//! classifier run it.
//!
//! The network is loaded as the pipeline loads it
//! (`tog_engine::adapters::resnet::load_resnet`, safetensors or `.pth`, with
//! os_tog's N-net names mapped to torchvision's by `KeyMap::os_tog_nnet`,
//! which leaves torchvision names as they are). The configuration is the
//! reference's (or `--config`): tog's `ResNetConfig` JSON; without one, the
//! ResNet-50 with the checkpoint's head (none when it has no `fc.weight`).
//!
//! Each image is the network's input as it is (the pipeline's 256² crops, or
//! any size) and runs as a batch of one, as os_tog embeds them. Taps, per
//! image `i` (prefix `image<i>.`), in computing order
//! (`tog_resnet::recognition::taps`, re-exported by the engine's adapter):
//!
//! | tap | tier |
//! | --- | --- |
//! | `input`: ImageNet-normalized `[1, 3, H, W]` | `EXACT` |
//! | `stem.conv_bn_relu`, `stem.maxpool` | `ENCODER` (BN folded into the conv at load) |
//! | `layer1` … `layer4` (NCHW) | `ENCODER` |
//! | `pooled` `[1, C5]` | `ENCODER` |
//! | `embedding`: N-net's L2-normalized `pooled` | `ENCODER` |
//! | `logits`, `probabilities` (softmax), when the network has a head | `ENCODER` |

use anyhow::Context as _;
use tog_engine::adapters::resnet::{checkpoint_classes, load_resnet, ResNetConfig};
use tog_nn::taps::Taps;
use tog_weights::KeyMap;

use crate::commands::parity::Context;

/// tog's taps of the ResNet on the reference's images.
pub fn taps(ctx: &Context) -> anyhow::Result<Taps> {
    let keys = KeyMap::os_tog_nnet();
    let cfg = match &ctx.config {
        Some(text) => {
            let cfg: ResNetConfig = serde_json::from_str(text).context(
                "the ResNet configuration (the reference's `config` metadata or --config) is not \
                 tog's ResNetConfig JSON (block, layers, widths, stem_width, width_per_group, \
                 num_classes, bn_eps)",
            )?;
            cfg.validate()
                .context("the ResNet configuration does not make a network")?;
            cfg
        }
        None => ResNetConfig::resnet50().with_classes(checkpoint_classes(ctx.weights, &keys)?),
    };
    let (net, report) = load_resnet(ctx.weights, &keys, &cfg).with_context(|| {
        format!(
            "loading the ResNet ({:?} blocks, layers {:?}, {} classes) from {}; give the \
             checkpoint the reference was made from, or its configuration with --config",
            cfg.block,
            cfg.layers,
            cfg.num_classes
                .map_or_else(|| "no".to_string(), |n| n.to_string()),
            ctx.weight_names()
        )
    })?;
    ctx.warn_unused(
        &report.unused,
        |n| n.ends_with("num_batches_tracked") || n.starts_with("fc."),
        "the network",
    );
    let mut out = Taps::new();
    for (i, image) in ctx.images()?.iter().enumerate() {
        let taps = tog_engine::adapters::resnet::taps(&net, &[image])
            .with_context(|| format!("running the ResNet on image {i}"))?;
        out.extend_prefixed(&format!("image{i}."), taps);
    }
    Ok(out)
}
