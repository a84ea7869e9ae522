//! Rename map from Meta's checkpoint names (what `tog_sam::Sam` asks for) to
//! the names of the hub's transformers-format SAM (`facebook/sam-vit-large`,
//! `SamModel` state dicts).
//!
//! The map mirrors transformers' conversion script: ordered substring
//! replacements, then the hypernetwork MLP layer renames. Renaming lives only
//! here in `tog-weights` (`docs/conventions.md`); model crates ask for upstream names. Use
//! it with `VarBuilder::rename_f(tog_weights::sam_rename::meta_to_transformers)`.

/// Ordered substring replacements, Meta → transformers.
pub const REPLACEMENTS: [(&str, &str); 21] = [
    (
        "iou_prediction_head.layers.0",
        "iou_prediction_head.proj_in",
    ),
    (
        "iou_prediction_head.layers.1",
        "iou_prediction_head.layers.0",
    ),
    (
        "iou_prediction_head.layers.2",
        "iou_prediction_head.proj_out",
    ),
    (
        "mask_decoder.output_upscaling.0",
        "mask_decoder.upscale_conv1",
    ),
    (
        "mask_decoder.output_upscaling.1",
        "mask_decoder.upscale_layer_norm",
    ),
    (
        "mask_decoder.output_upscaling.3",
        "mask_decoder.upscale_conv2",
    ),
    ("mask_downscaling.0", "mask_embed.conv1"),
    ("mask_downscaling.1", "mask_embed.layer_norm1"),
    ("mask_downscaling.3", "mask_embed.conv2"),
    ("mask_downscaling.4", "mask_embed.layer_norm2"),
    ("mask_downscaling.6", "mask_embed.conv3"),
    ("point_embeddings", "point_embed"),
    (
        "pe_layer.positional_encoding_gaussian_matrix",
        "shared_embedding.positional_embedding",
    ),
    ("image_encoder", "vision_encoder"),
    ("neck.0", "neck.conv1"),
    ("neck.1", "neck.layer_norm1"),
    ("neck.2", "neck.conv2"),
    ("neck.3", "neck.layer_norm2"),
    ("patch_embed.proj", "patch_embed.projection"),
    (".norm", ".layer_norm"),
    ("blocks", "layers"),
];

/// The transformers name of a Meta tensor name. The prompt encoder's
/// Gaussian matrix maps to the top-level `shared_image_embedding.positional_embedding`
/// (the copy every `SamModel` state dict holds).
pub fn meta_to_transformers(name: &str) -> String {
    if name == "prompt_encoder.pe_layer.positional_encoding_gaussian_matrix" {
        return "shared_image_embedding.positional_embedding".to_string();
    }
    let mut key = name.to_string();
    for (from, to) in REPLACEMENTS {
        if key.contains(from) {
            key = key.replace(from, to);
        }
    }
    // output_hypernetworks_mlps.{i}.layers.{0,1,2} → proj_in, layers.0, proj_out
    if let Some(pos) = key.find("output_hypernetworks_mlps.") {
        let (head, tail) = key.split_at(pos);
        let tail = tail
            .replacen(".layers.0", ".proj_in", 1)
            .replacen(".layers.1", ".layers.0", 1)
            .replacen(".layers.2", ".proj_out", 1);
        key = format!("{head}{tail}");
    }
    key
}

#[cfg(test)]
mod tests {
    use super::meta_to_transformers as m;

    #[test]
    fn names_follow_the_conversion_script() {
        assert_eq!(
            m("image_encoder.blocks.3.norm1.weight"),
            "vision_encoder.layers.3.layer_norm1.weight"
        );
        assert_eq!(
            m("image_encoder.blocks.0.attn.rel_pos_h"),
            "vision_encoder.layers.0.attn.rel_pos_h"
        );
        assert_eq!(
            m("image_encoder.neck.2.weight"),
            "vision_encoder.neck.conv2.weight"
        );
        assert_eq!(
            m("image_encoder.patch_embed.proj.bias"),
            "vision_encoder.patch_embed.projection.bias"
        );
        assert_eq!(
            m("mask_decoder.transformer.norm_final_attn.bias"),
            "mask_decoder.transformer.layer_norm_final_attn.bias"
        );
        assert_eq!(
            m("mask_decoder.output_hypernetworks_mlps.2.layers.1.weight"),
            "mask_decoder.output_hypernetworks_mlps.2.layers.0.weight"
        );
        assert_eq!(
            m("mask_decoder.output_hypernetworks_mlps.0.layers.2.bias"),
            "mask_decoder.output_hypernetworks_mlps.0.proj_out.bias"
        );
        assert_eq!(
            m("mask_decoder.iou_prediction_head.layers.1.weight"),
            "mask_decoder.iou_prediction_head.layers.0.weight"
        );
        assert_eq!(
            m("mask_decoder.output_upscaling.1.weight"),
            "mask_decoder.upscale_layer_norm.weight"
        );
        assert_eq!(
            m("prompt_encoder.point_embeddings.3.weight"),
            "prompt_encoder.point_embed.3.weight"
        );
    }
}
