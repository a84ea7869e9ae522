//! The weights tog knows: id → hub repository, revision and files.

use crate::error::{Result, WeightsError};

/// How a checkpoint is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightFormat {
    /// safetensors with transformers' key names.
    SafetensorsTransformers,
    /// safetensors with PyTorch module names (torchvision's, and timm's, which
    /// match them for ResNet and DINO ViT).
    SafetensorsTorchvision,
    /// A `torch.save` zip checkpoint (`.pth`) with PyTorch module names,
    /// read through `candle_core::pickle`.
    TorchPickle,
}

/// One model's weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModelEntry {
    /// tog's id for the model (`clip-vit-b32`).
    pub id: &'static str,
    /// Hugging Face hub repository.
    pub repo: &'static str,
    /// Branch or commit to fetch.
    pub revision: &'static str,
    /// The checkpoint file(s) (tensors).
    pub weights: &'static [&'static str],
    /// Other files the model needs (tokenizer, config).
    pub extra: &'static [&'static str],
    /// SHA-256 of each weights file, where known (same order as `weights`);
    /// a shorter hex string is a prefix of it (torchvision publishes the first
    /// 8 digits in its file names).
    pub sha256: &'static [Option<&'static str>],
    /// Storage format.
    pub format: WeightFormat,
    /// For weights that are not on the hub: the URL directory the files are
    /// downloaded from (`{url}/{file}`); `repo` then only names the publisher.
    pub url: Option<&'static str>,
}

impl ModelEntry {
    /// Every file of the entry, weights first.
    pub fn files(&self) -> impl Iterator<Item = &'static str> {
        self.weights.iter().chain(self.extra.iter()).copied()
    }
}

/// Everything tog can load.
// Revisions are the branch: commits could not be verified offline when these
// entries were written. The SAM checkpoints' SHA-256 are the hub's Git LFS
// object ids of `model.safetensors` on `main` (the safetensors conversions of
// Meta's checkpoints, transformers key names; tog-weights' `sam_rename` maps
// them to segment-anything's), so `tog weights verify` pins their content.
pub const MANIFEST: &[ModelEntry] = &[
    ModelEntry {
        id: "clip-vit-b32",
        repo: "openai/clip-vit-base-patch32",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &["tokenizer.json", "config.json"],
        sha256: &[None],
        format: WeightFormat::SafetensorsTransformers,
        url: None,
    },
    ModelEntry {
        id: "sam-vit-b",
        repo: "facebook/sam-vit-base",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &[],
        sha256: &[Some(
            "892c410e496344e527255ccdcb2cb7244a609acb5389c7c4fdba1288f861c579",
        )],
        format: WeightFormat::SafetensorsTransformers,
        url: None,
    },
    ModelEntry {
        id: "sam-vit-l",
        repo: "facebook/sam-vit-large",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &[],
        sha256: &[Some(
            "a57e1b13cd1545938dfcbc9fb26df7f60de6650237a9383382a874a623564b81",
        )],
        format: WeightFormat::SafetensorsTransformers,
        url: None,
    },
    ModelEntry {
        id: "sam-vit-h",
        repo: "facebook/sam-vit-huge",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &[],
        sha256: &[Some(
            "edfb0462392541fca9af44ff039bfb32dbd0c939997f3abb77a26e23af7afd7c",
        )],
        format: WeightFormat::SafetensorsTransformers,
        url: None,
    },
    // torchvision's ImageNet ResNet-50 weights as timm publishes them
    // (safetensors; timm's ResNet-50 has torchvision's module names). `tv2` is
    // IMAGENET1K_V2, the initialisation os_tog's N-net was trained from and
    // the recognizer used when no trained N-net checkpoint is given; `tv` is
    // IMAGENET1K_V1 (the backbone torchvision's detectors start from).
    ModelEntry {
        id: "resnet50-tv2-in1k",
        repo: "timm/resnet50.tv2_in1k",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &[],
        sha256: &[None],
        format: WeightFormat::SafetensorsTorchvision,
        url: None,
    },
    ModelEntry {
        id: "resnet50-tv-in1k",
        repo: "timm/resnet50.tv_in1k",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &[],
        sha256: &[None],
        format: WeightFormat::SafetensorsTorchvision,
        url: None,
    },
    // DINO ViT-S/8 (AffCorrs' backbone) as timm publishes it; its tensor
    // names are torch-hub's `dino_deitsmall8_pretrain.pth` names, so a user's
    // copy of that `.pth` loads too (`--dino-checkpoint`).
    ModelEntry {
        id: "dino-vits8",
        repo: "timm/vit_small_patch8_224.dino",
        revision: "main",
        weights: &["model.safetensors"],
        extra: &[],
        sha256: &[None],
        format: WeightFormat::SafetensorsTorchvision,
        url: None,
    },
    // The same DINO ViT-S/8 as DINO's authors publish it for torch hub (the
    // file AffCorrs' extractor loads through `torch.hub.load`): a `torch.save`
    // state dict with the same tensor names as the timm copy. Not on the hub:
    // fetched from DINO's download server; no digest is published with it, so
    // `tog weights verify` checks that it loads, not its bytes.
    ModelEntry {
        id: "dino-vits8-hub",
        repo: "facebookresearch/dino",
        revision: "main",
        weights: &["dino_deitsmall8_pretrain.pth"],
        extra: &[],
        sha256: &[None],
        format: WeightFormat::TorchPickle,
        url: Some("https://dl.fbaipublicfiles.com/dino/dino_deitsmall8_pretrain"),
    },
    // torchvision's COCO Mask R-CNN (`MaskRCNN_ResNet50_FPN_Weights.COCO_V1`):
    // not on the hub, fetched from torchvision's server; "bf2d0c1e" in its
    // name is the start of its SHA-256, which `tog weights verify` checks.
    ModelEntry {
        id: "maskrcnn-r50-fpn-coco",
        repo: "pytorch/vision",
        revision: "v0.29.0",
        weights: &["maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"],
        extra: &[],
        sha256: &[Some("bf2d0c1e")],
        format: WeightFormat::TorchPickle,
        url: Some("https://download.pytorch.org/models"),
    },
    // mmrotate 0.3.4's S²A-Net R50-FPN le135 trained on DOTA v1.0 (15
    // aerial-object classes; configs/s2anet/metafile.yml): the architecture
    // check of tog-s2anet, not a grasp detector (no grasp-trained S²A-Net is
    // public). Not on the hub: fetched from OpenMMLab's server; "5dfcf396" in
    // its name is the start of its SHA-256 (OpenMMLab's publish_model names
    // files so), which `tog weights verify` checks.
    ModelEntry {
        id: "s2anet-r50-fpn-dota-le135",
        repo: "open-mmlab/mmrotate",
        revision: "v0.3.4",
        weights: &["s2anet_r50_fpn_1x_dota_le135-5dfcf396.pth"],
        extra: &[],
        sha256: &[Some("5dfcf396")],
        format: WeightFormat::TorchPickle,
        url: Some(
            "https://download.openmmlab.com/mmrotate/v0.1.0/s2anet/s2anet_r50_fpn_1x_dota_le135",
        ),
    },
];

/// The manifest entry of `id`.
pub fn entry(id: &str) -> Result<&'static ModelEntry> {
    MANIFEST
        .iter()
        .find(|e| e.id == id)
        .ok_or_else(|| WeightsError::UnknownModel {
            id: id.to_string(),
            known: MANIFEST.iter().map(|e| e.id).collect::<Vec<_>>().join(", "),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn s2anet_entry_points_at_openmmlabs_download() {
        let e = entry("s2anet-r50-fpn-dota-le135").unwrap();
        assert_eq!(e.format, WeightFormat::TorchPickle);
        assert_eq!(
            format!("{}/{}", e.url.unwrap(), e.weights[0]),
            "https://download.openmmlab.com/mmrotate/v0.1.0/s2anet/s2anet_r50_fpn_1x_dota_le135/s2anet_r50_fpn_1x_dota_le135-5dfcf396.pth"
        );
        assert_eq!(e.sha256, &[Some("5dfcf396")]);
    }

    #[test]
    fn clip_entry_and_unknown_id() {
        let e = entry("clip-vit-b32").unwrap();
        assert_eq!(e.repo, "openai/clip-vit-base-patch32");
        assert_eq!(
            e.files().collect::<Vec<_>>(),
            ["model.safetensors", "tokenizer.json", "config.json"]
        );
        assert!(entry("nope")
            .unwrap_err()
            .to_string()
            .contains("clip-vit-b32"));
    }
}
