//! CLIP's vision and text towers, projections and logit scale.
//!
//! Key names are transformers' (`vision_model.pre_layrnorm`, …) so the hub's
//! `model.safetensors` loads as is. Both towers run on `tog_nn::dense`.

use crate::config::{ClipConfig, ClipTextConfig, ClipVisionConfig};
use candle_core::{bail, DType, Device, Result, Tensor};
use candle_nn::VarBuilder;
use tog_nn::dense::{
    add_bias_assign, bias_quick_gelu, multi_head_attention_into, to_vec, AttentionShape, LayerNorm,
    Linear,
};
use tog_nn::taps::{Taps, Tier};

/// Where a forward pass records its stages for a parity check: the taps and
/// the name prefix (`text.` or `image.`). `None` in the normal forward.
type Record<'a> = Option<(&'a mut Taps, &'static str)>;

fn record(rec: &mut Record, name: &str, shape: Vec<usize>, data: &[f32], tier: Tier) {
    if let Some((taps, prefix)) = rec {
        taps.push(format!("{prefix}{name}"), shape, data.to_vec(), tier);
    }
}

/// One pre-norm transformer block (`encoder.layers.N`).
#[derive(Clone, Debug)]
struct EncoderLayer {
    layer_norm1: LayerNorm,
    qkv: Linear,
    out_proj: Linear,
    layer_norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: usize,
}

impl EncoderLayer {
    fn new(width: usize, mlp: usize, heads: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let attn = vb.pp("self_attn");
        // q, k, v share their input: one product of the stacked weights.
        let qkv = Linear::concat(&[
            Linear::load(width, width, true, attn.pp("q_proj"))?,
            Linear::load(width, width, true, attn.pp("k_proj"))?,
            Linear::load(width, width, true, attn.pp("v_proj"))?,
        ])?;
        // Panels: few-row products (batch-1 image, text) stream these weights
        // once per call; see `Linear::into_panels`.
        let load =
            |i, o, name: &str| Linear::load(i, o, true, vb.pp(name)).map(Linear::into_panels);
        Ok(Self {
            layer_norm1: LayerNorm::load(width, eps as f32, vb.pp("layer_norm1"))?,
            qkv: qkv.into_panels(),
            out_proj: load(width, width, "self_attn.out_proj")?,
            layer_norm2: LayerNorm::load(width, eps as f32, vb.pp("layer_norm2"))?,
            fc1: load(width, mlp, "mlp.fc1")?,
            fc2: load(mlp, width, "mlp.fc2")?,
            heads,
        })
    }

    /// `x`: `(batch·seq) × width`, updated in place; `t` holds reusable buffers.
    fn forward(
        &self,
        x: &mut [f32],
        t: &mut Scratch,
        batch: usize,
        seq: usize,
        causal: bool,
    ) -> Result<()> {
        let width = self.out_proj.out_dim();
        let rows = batch * seq;
        self.layer_norm1.forward_into(x, &mut t.h)?;
        self.qkv.forward_into(&t.h, rows, &mut t.qkv)?;
        let shape = AttentionShape {
            batch,
            seq,
            heads: self.heads,
            head_dim: width / self.heads,
            causal,
        };
        multi_head_attention_into(&t.qkv, shape, &mut t.attn)?;
        // Biases are added in the passes that follow each product anyway.
        self.out_proj
            .forward_into_unbiased(&t.attn, rows, &mut t.proj)?;
        add_bias_assign(x, &t.proj, self.out_proj.bias())?;
        self.layer_norm2.forward_into(x, &mut t.h)?;
        self.fc1.forward_into_unbiased(&t.h, rows, &mut t.mlp)?;
        bias_quick_gelu(&mut t.mlp, self.fc1.bias().unwrap_or(&[]));
        self.fc2.forward_into_unbiased(&t.mlp, rows, &mut t.proj)?;
        add_bias_assign(x, &t.proj, self.fc2.bias())
    }
}

/// Activation buffers reused by every layer of one forward pass: fresh
/// multi-MB vectors per layer cost ~5% in page faults at batch 32.
#[derive(Default)]
struct Scratch {
    h: Vec<f32>,
    qkv: Vec<f32>,
    attn: Vec<f32>,
    proj: Vec<f32>,
    mlp: Vec<f32>,
}

/// Runs the encoder layers on `x` (`batch·seq` rows); with `rec`, records
/// each layer's output as `layers.<i>` (`[batch, seq, width]`, transformers'
/// `hidden_states[i + 1]`).
fn run_layers(
    layers: &[EncoderLayer],
    x: &mut [f32],
    batch: usize,
    seq: usize,
    causal: bool,
    rec: &mut Record,
) -> Result<()> {
    let mut t = Scratch::default();
    for (i, layer) in layers.iter().enumerate() {
        layer.forward(x, &mut t, batch, seq, causal)?;
        if rec.is_some() {
            let width = x.len() / (batch * seq).max(1);
            record(
                rec,
                &format!("layers.{i}"),
                vec![batch, seq, width],
                x,
                Tier::ENCODER,
            );
        }
    }
    Ok(())
}

fn encoder(
    layers: usize,
    width: usize,
    mlp: usize,
    heads: usize,
    eps: f64,
    vb: VarBuilder,
) -> Result<Vec<EncoderLayer>> {
    let vb = vb.pp("encoder").pp("layers");
    (0..layers)
        .map(|i| EncoderLayer::new(width, mlp, heads, eps, vb.pp(i)))
        .collect()
}

/// `vision_model`: patch embedding, class token, pre-norm, encoder, post-norm of the class token.
#[derive(Clone, Debug)]
pub struct VisionTransformer {
    patch_embedding: Linear,
    class_embedding: Vec<f32>,
    position_embedding: Vec<f32>,
    pre_layrnorm: LayerNorm,
    layers: Vec<EncoderLayer>,
    post_layernorm: LayerNorm,
    cfg: ClipVisionConfig,
}

impl VisionTransformer {
    /// Loads `vision_model.*` from `vb` (already prefixed).
    pub fn new(c: &ClipVisionConfig, vb: VarBuilder) -> Result<Self> {
        let (d, p, ch) = (c.hidden_size, c.patch_size, c.num_channels);
        let positions = (c.image_size / p).pow(2) + 1;
        let emb = vb.pp("embeddings");
        // A stride-p p×p convolution is a matmul over flattened patches.
        let conv = to_vec(&emb.pp("patch_embedding").get((d, ch, p, p), "weight")?)?;
        Ok(Self {
            patch_embedding: Linear::from_parts(conv, None, ch * p * p, d)?.into_panels(),
            class_embedding: to_vec(&emb.get(d, "class_embedding")?)?,
            position_embedding: to_vec(
                &emb.pp("position_embedding").get((positions, d), "weight")?,
            )?,
            pre_layrnorm: LayerNorm::load(d, c.layer_norm_eps as f32, vb.pp("pre_layrnorm"))?,
            layers: encoder(
                c.num_hidden_layers,
                d,
                c.intermediate_size,
                c.num_attention_heads,
                c.layer_norm_eps,
                vb.clone(),
            )?,
            post_layernorm: LayerNorm::load(d, c.layer_norm_eps as f32, vb.pp("post_layernorm"))?,
            cfg: c.clone(),
        })
    }

    /// `(B, C, S, S)` normalized pixels → `(B·width)` pooled (post-normed class token) values.
    pub fn forward_pooled(&self, pixel_values: &Tensor) -> Result<(usize, Vec<f32>)> {
        self.run(pixel_values, &mut None)
    }

    /// [`Self::forward_pooled`], recording every stage in `taps` (in the order
    /// computed, names prefixed `image.`): `embeddings` (patch embedding +
    /// class token + positions, `[B, 1+N, width]`), `pre_layrnorm` (the
    /// encoder's input), `layers.<i>` (each encoder layer's output) and
    /// `pooled` (post-normed class token, `[B, width]`), as transformers'
    /// `CLIPVisionTransformer` computes them.
    pub fn forward_taps(
        &self,
        pixel_values: &Tensor,
        taps: &mut Taps,
    ) -> Result<(usize, Vec<f32>)> {
        self.run(pixel_values, &mut Some((taps, "image.")))
    }

    fn run(&self, pixel_values: &Tensor, rec: &mut Record) -> Result<(usize, Vec<f32>)> {
        let c = &self.cfg;
        let (b, ch, hgt, wid) = pixel_values.dims4()?;
        if ch != c.num_channels || hgt != c.image_size || wid != c.image_size {
            bail!(
                "vision input is {:?}, expected (B, {}, {s}, {s})",
                pixel_values.dims(),
                c.num_channels,
                s = c.image_size
            );
        }
        let (p, g, d) = (c.patch_size, c.image_size / c.patch_size, c.hidden_size);
        let np = g * g;
        let patches = pixel_values
            .to_dtype(DType::F32)?
            .reshape((b, ch, g, p, g, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?;
        let patches = to_vec(&patches)?;
        let embedded = self.patch_embedding.forward(&patches, b * np)?;
        let seq = np + 1;
        let mut x = Vec::with_capacity(b * seq * d);
        for img in 0..b {
            x.extend(
                self.class_embedding
                    .iter()
                    .zip(&self.position_embedding[..d])
                    .map(|(a, b)| a + b),
            );
            let rows = &embedded[img * np * d..(img + 1) * np * d];
            x.extend(
                rows.iter()
                    .zip(&self.position_embedding[d..])
                    .map(|(a, b)| a + b),
            );
        }
        // A GEMM over 3·P² terms per value (3072 for ViT-B/32): summation
        // order alone moves it by ~1e-5 on real weights, hence ENCODER.
        record(rec, "embeddings", vec![b, seq, d], &x, Tier::ENCODER);
        let mut x = self.pre_layrnorm.forward(&x)?;
        record(rec, "pre_layrnorm", vec![b, seq, d], &x, Tier::ENCODER);
        run_layers(&self.layers, &mut x, b, seq, false, rec)?;
        let cls: Vec<f32> = (0..b)
            .flat_map(|i| x[i * seq * d..i * seq * d + d].iter().copied())
            .collect();
        let pooled = self.post_layernorm.forward(&cls)?;
        record(rec, "pooled", vec![b, d], &pooled, Tier::ENCODER);
        Ok((b, pooled))
    }
}

/// `text_model`: token + position embeddings, causal encoder, final norm at the end-of-text token.
#[derive(Clone, Debug)]
pub struct TextTransformer {
    token_embedding: Vec<f32>,
    position_embedding: Vec<f32>,
    layers: Vec<EncoderLayer>,
    final_layer_norm: LayerNorm,
    cfg: ClipTextConfig,
}

impl TextTransformer {
    /// Loads `text_model.*` from `vb` (already prefixed).
    pub fn new(c: &ClipTextConfig, vb: VarBuilder) -> Result<Self> {
        let d = c.hidden_size;
        let emb = vb.pp("embeddings");
        Ok(Self {
            token_embedding: to_vec(&emb.pp("token_embedding").get((c.vocab_size, d), "weight")?)?,
            position_embedding: to_vec(
                &emb.pp("position_embedding")
                    .get((c.max_position_embeddings, d), "weight")?,
            )?,
            layers: encoder(
                c.num_hidden_layers,
                d,
                c.intermediate_size,
                c.num_attention_heads,
                c.layer_norm_eps,
                vb.clone(),
            )?,
            final_layer_norm: LayerNorm::load(
                d,
                c.layer_norm_eps as f32,
                vb.pp("final_layer_norm"),
            )?,
            cfg: c.clone(),
        })
    }

    /// Index of the pooled token in one sequence (see [`pooled_position`]).
    pub fn pooled_position(&self, ids: &[u32]) -> Result<usize> {
        pooled_position(ids, self.cfg.eos_token_id)
    }

    /// `batch` sequences of `seq` ids (row-major) → `(batch·width)` pooled values.
    ///
    /// Tokens after the latest pooled position cannot influence any pooled
    /// output (causal attention), so they are not computed.
    pub fn forward_pooled(&self, ids: &[u32], batch: usize, seq: usize) -> Result<Vec<f32>> {
        self.run(ids, batch, seq, &mut None)
    }

    /// [`Self::forward_pooled`] on every token (none skipped), recording each
    /// stage in `taps` (names prefixed `text.`): `embeddings` (token +
    /// position, `[batch, seq, width]`), `layers.<i>` (each encoder layer's
    /// output), `last_hidden_state` (after the final norm) and `pooled`
    /// (`[batch, width]`), as transformers' `CLIPTextTransformer` computes them.
    pub fn forward_taps(
        &self,
        ids: &[u32],
        batch: usize,
        seq: usize,
        taps: &mut Taps,
    ) -> Result<Vec<f32>> {
        self.run(ids, batch, seq, &mut Some((taps, "text.")))
    }

    fn run(&self, ids: &[u32], batch: usize, seq: usize, rec: &mut Record) -> Result<Vec<f32>> {
        let c = &self.cfg;
        let d = c.hidden_size;
        if ids.len() != batch * seq || seq == 0 || seq > c.max_position_embeddings {
            bail!(
                "text input has {} ids for {batch} x {seq} (context {})",
                ids.len(),
                c.max_position_embeddings
            );
        }
        if let Some(&bad) = ids.iter().find(|&&v| v as usize >= c.vocab_size) {
            bail!(
                "token id {bad} is outside the vocabulary of {}",
                c.vocab_size
            );
        }
        let pooled: Vec<usize> = ids
            .chunks(seq)
            .map(|s| self.pooled_position(s))
            .collect::<Result<_>>()?;
        // Parity runs keep every token: the reference's hidden states have them all.
        let used = match rec {
            Some(_) => seq,
            None => pooled.iter().max().map_or(seq, |&m| m + 1),
        };
        let mut x = Vec::with_capacity(batch * used * d);
        for row in ids.chunks(seq) {
            for (t, &id) in row[..used].iter().enumerate() {
                let tok = &self.token_embedding[id as usize * d..(id as usize + 1) * d];
                x.extend(
                    tok.iter()
                        .zip(&self.position_embedding[t * d..(t + 1) * d])
                        .map(|(a, b)| a + b),
                );
            }
        }
        record(rec, "embeddings", vec![batch, used, d], &x, Tier::LAYER);
        run_layers(&self.layers, &mut x, batch, used, true, rec)?;
        if rec.is_some() {
            let last = self.final_layer_norm.forward(&x)?;
            record(
                rec,
                "last_hidden_state",
                vec![batch, used, d],
                &last,
                Tier::ENCODER,
            );
        }
        let sel: Vec<f32> = pooled
            .iter()
            .enumerate()
            .flat_map(|(b, &p)| {
                x[(b * used + p) * d..(b * used + p + 1) * d]
                    .iter()
                    .copied()
            })
            .collect();
        let out = self.final_layer_norm.forward(&sel)?;
        record(rec, "pooled", vec![batch, d], &out, Tier::ENCODER);
        Ok(out)
    }
}

/// The whole CLIP model.
#[derive(Clone, Debug)]
pub struct ClipModel {
    vision_model: VisionTransformer,
    text_model: TextTransformer,
    visual_projection: Linear,
    text_projection: Linear,
    logit_scale: f32,
    cfg: ClipConfig,
}

impl ClipModel {
    /// Loads every tensor of a transformers `CLIPModel` checkpoint from `vb`; a missing
    /// or mis-shaped tensor is an error naming it.
    pub fn new(cfg: &ClipConfig, vb: VarBuilder) -> Result<Self> {
        let (t, v) = (&cfg.text_config, &cfg.vision_config);
        Ok(Self {
            vision_model: VisionTransformer::new(v, vb.pp("vision_model"))?,
            text_model: TextTransformer::new(t, vb.pp("text_model"))?,
            visual_projection: Linear::load(
                v.hidden_size,
                cfg.projection_dim,
                false,
                vb.pp("visual_projection"),
            )?
            .into_panels(),
            text_projection: Linear::load(
                t.hidden_size,
                cfg.projection_dim,
                false,
                vb.pp("text_projection"),
            )?
            .into_panels(),
            logit_scale: vb
                .get((), "logit_scale")?
                .to_dtype(DType::F32)?
                .to_scalar::<f32>()?,
            cfg: cfg.clone(),
        })
    }

    /// The configuration the model was built with.
    pub fn config(&self) -> &ClipConfig {
        &self.cfg
    }

    /// `exp(logit_scale)` (100 for the OpenAI checkpoints).
    pub fn logit_scale(&self) -> f32 {
        self.logit_scale.exp()
    }

    /// The text tower (pooling rules, pooled outputs).
    pub fn text_model(&self) -> &TextTransformer {
        &self.text_model
    }

    /// `(B, 3, S, S)` → `(B, width)` post-normed class tokens (transformers' `pooler_output`).
    pub fn vision_pooled(&self, pixel_values: &Tensor) -> Result<Tensor> {
        let (b, v) = self.vision_model.forward_pooled(pixel_values)?;
        Tensor::from_vec(v, (b, self.cfg.vision_config.hidden_size), &Device::Cpu)
    }

    /// `(B, S, S)` normalized pixels → `(B, projection_dim)` image features (not normalized).
    pub fn get_image_features(&self, pixel_values: &Tensor) -> Result<Tensor> {
        let (b, v) = self.vision_model.forward_pooled(pixel_values)?;
        let f = self.visual_projection.forward(&v, b)?;
        Tensor::from_vec(f, (b, self.cfg.projection_dim), &Device::Cpu)
    }

    /// `(B, L)` integer ids → `(B, width)` pooled text states (transformers' `pooler_output`).
    pub fn text_pooled(&self, input_ids: &Tensor) -> Result<Tensor> {
        let (b, l) = input_ids.dims2()?;
        let ids = ids_u32(input_ids)?;
        let v = self.text_model.forward_pooled(&ids, b, l)?;
        Tensor::from_vec(v, (b, self.cfg.text_config.hidden_size), &Device::Cpu)
    }

    /// `(B, L)` integer ids → `(B, projection_dim)` text features (not normalized).
    pub fn get_text_features(&self, input_ids: &Tensor) -> Result<Tensor> {
        let (b, l) = input_ids.dims2()?;
        let ids = ids_u32(input_ids)?;
        self.text_features_from_ids(&ids, b, l)
    }

    /// Text features from `batch` row-major id sequences of length `seq`.
    pub fn text_features_from_ids(&self, ids: &[u32], batch: usize, seq: usize) -> Result<Tensor> {
        let v = self.text_model.forward_pooled(ids, batch, seq)?;
        let f = self.text_projection.forward(&v, batch)?;
        Tensor::from_vec(f, (batch, self.cfg.projection_dim), &Device::Cpu)
    }

    /// [`Self::get_image_features`], recording the vision tower's stages (see
    /// [`VisionTransformer::forward_taps`]) and the projection as `image.embeds`
    /// (`[B, projection_dim]`, not normalized) in `taps`.
    pub fn image_features_taps(&self, pixel_values: &Tensor, taps: &mut Taps) -> Result<Tensor> {
        let (b, v) = self.vision_model.forward_taps(pixel_values, taps)?;
        let f = self.visual_projection.forward(&v, b)?;
        let p = self.cfg.projection_dim;
        taps.push("image.embeds", vec![b, p], f.clone(), Tier::ENCODER);
        Tensor::from_vec(f, (b, p), &Device::Cpu)
    }

    /// [`Self::text_features_from_ids`], recording the text tower's stages (see
    /// [`TextTransformer::forward_taps`]) and the projection as `text.embeds`
    /// (`[batch, projection_dim]`, not normalized) in `taps`.
    pub fn text_features_taps(
        &self,
        ids: &[u32],
        batch: usize,
        seq: usize,
        taps: &mut Taps,
    ) -> Result<Tensor> {
        let v = self.text_model.forward_taps(ids, batch, seq, taps)?;
        let f = self.text_projection.forward(&v, batch)?;
        let p = self.cfg.projection_dim;
        taps.push("text.embeds", vec![batch, p], f.clone(), Tier::ENCODER);
        Tensor::from_vec(f, (batch, p), &Device::Cpu)
    }

    /// `(Bi, P)` image and `(Bt, P)` text features → `(Bi, Bt)` `logit_scale · cos`.
    pub fn logits_per_image(
        &self,
        image_features: &Tensor,
        text_features: &Tensor,
    ) -> Result<Tensor> {
        let i = l2_normalize(image_features)?;
        let t = l2_normalize(text_features)?;
        i.matmul(&t.t()?)? * f64::from(self.logit_scale())
    }
}

/// Index of the pooled token in one sequence, as transformers chooses it:
/// the first maximal id when `eos_token_id == 2` (legacy configs, incl. the
/// OpenAI checkpoints), else the first `eos_token_id`. Errors when there is none.
pub fn pooled_position(ids: &[u32], eos_token_id: u32) -> Result<usize> {
    let pos = if eos_token_id == 2 {
        ids.iter()
            .enumerate()
            .fold(None, |best: Option<(usize, u32)>, (i, &v)| match best {
                Some((_, bv)) if bv >= v => best,
                _ => Some((i, v)),
            })
            .map(|(i, _)| i)
    } else {
        ids.iter().position(|&v| v == eos_token_id)
    };
    match pos {
        Some(p) => Ok(p),
        None => bail!("token sequence {ids:?} has no end-of-text token {eos_token_id}"),
    }
}

/// Divides each row by its Euclidean norm.
pub fn l2_normalize(x: &Tensor) -> Result<Tensor> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(candle_core::D::Minus1)?.sqrt()?)
}

fn ids_u32(t: &Tensor) -> Result<Vec<u32>> {
    let v = t.to_dtype(DType::I64)?.flatten_all()?.to_vec1::<i64>()?;
    v.into_iter()
        .map(|x| {
            u32::try_from(x).map_err(|_| {
                candle_core::Error::Msg(format!("token id {x} is negative or too large"))
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::pooled_position;

    #[test]
    fn pooling_follows_transformers_rules() {
        // legacy (eos_token_id == 2): first occurrence of the largest id
        assert_eq!(pooled_position(&[49406, 320, 49407, 49407], 2).unwrap(), 2);
        // current configs: first occurrence of the end token, even if larger ids follow
        assert_eq!(pooled_position(&[712, 5, 713, 900], 713).unwrap(), 2);
        assert!(pooled_position(&[712, 5], 713).is_err());
        assert!(pooled_position(&[], 2).is_err());
    }
}
