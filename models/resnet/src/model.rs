//! The network: stem, four residual stages, global pooling and the `fc` head,
//! with every batch norm folded into its convolution at load.
//!
//! Tensor names are torchvision's (`conv1`, `bn1`, `layer{1..4}.{i}.conv{1,2,3}`,
//! `bn{1,2,3}`, `downsample.{0,1}`, `fc`); other namings (os_tog's
//! `module.feature_extractor.model.N.`) are mapped in `tog-weights` before the
//! model sees them.

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use tog_nn::conv::{global_avg_pool, max_pool2d, Activation, Conv2d, ConvSpec, FeatureMap};
use tog_nn::dense::Linear;
use tog_nn::taps::{Taps, Tier};

use crate::config::{Block, ResNetConfig};
use crate::error::{ResNetError, Result};

/// The outputs of the four stages (`layer1..layer4`), strides 4, 8, 16, 32.
#[derive(Clone, Debug)]
pub struct Pyramid {
    /// `layer1`: `(N, H/4, W/4, C2)`.
    pub c2: FeatureMap,
    /// `layer2`: stride 8.
    pub c3: FeatureMap,
    /// `layer3`: stride 16.
    pub c4: FeatureMap,
    /// `layer4`: stride 32.
    pub c5: FeatureMap,
}

#[derive(Clone, Debug)]
struct ResidualBlock {
    /// Bottleneck: conv1 (1×1), conv2 (3×3, stride), conv3 (1×1). Basic: conv1 (3×3, stride), conv2 (3×3).
    convs: Vec<Conv2d>,
    downsample: Option<Conv2d>,
}

impl ResidualBlock {
    fn load(
        cfg: &ResNetConfig,
        in_ch: usize,
        stage: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        let out_ch = cfg.stage_channels(stage);
        let eps = cfg.bn_eps;
        let conv = |i: usize, spec: ConvSpec| {
            Conv2d::load_with_batch_norm(
                spec,
                vb.pp(format!("conv{i}")),
                vb.pp(format!("bn{i}")),
                eps,
            )
        };
        let convs = match cfg.block {
            Block::Bottleneck => {
                let w = cfg.inner_width(stage);
                vec![
                    conv(1, ConvSpec::new(in_ch, w, 1))?,
                    conv(2, ConvSpec::new(w, w, 3).stride(stride).padding(1))?,
                    conv(3, ConvSpec::new(w, out_ch, 1))?,
                ]
            }
            Block::Basic => vec![
                conv(1, ConvSpec::new(in_ch, out_ch, 3).stride(stride).padding(1))?,
                conv(2, ConvSpec::new(out_ch, out_ch, 3).padding(1))?,
            ],
        };
        let downsample = if stride != 1 || in_ch != out_ch {
            Some(Conv2d::load_with_batch_norm(
                ConvSpec::new(in_ch, out_ch, 1).stride(stride),
                vb.pp("downsample.0"),
                vb.pp("downsample.1"),
                eps,
            )?)
        } else {
            None
        };
        Ok(Self { convs, downsample })
    }

    fn forward(&self, x: &FeatureMap) -> candle_core::Result<FeatureMap> {
        let (last, inner) = self
            .convs
            .split_last()
            .ok_or_else(|| candle_core::Error::Msg("residual block without convolutions".into()))?;
        let mut h = None::<FeatureMap>;
        for c in inner {
            h = Some(c.forward(h.as_ref().unwrap_or(x), Activation::Relu, None)?);
        }
        let identity = match &self.downsample {
            Some(d) => Some(d.forward(x, Activation::Identity, None)?),
            None => None,
        };
        last.forward(
            h.as_ref().unwrap_or(x),
            Activation::Relu,
            Some(identity.as_ref().unwrap_or(x)),
        )
    }
}

/// A torchvision ResNet at inference.
#[derive(Clone, Debug)]
pub struct ResNet {
    cfg: ResNetConfig,
    stem: Conv2d,
    stages: Vec<Vec<ResidualBlock>>,
    fc: Option<Linear>,
}

impl ResNet {
    /// Builds the network from torchvision-named tensors; `fc` is read only
    /// when `cfg.num_classes` is set. A missing tensor is an error naming it.
    pub fn new(cfg: &ResNetConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        cfg.validate()
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let stem = Conv2d::load_with_batch_norm(
            ConvSpec::new(3, cfg.stem_width, 7).stride(2).padding(3),
            vb.pp("conv1"),
            vb.pp("bn1"),
            cfg.bn_eps,
        )?;
        let mut in_ch = cfg.stem_width;
        let mut stages = Vec::with_capacity(4);
        for (s, &n) in cfg.layers.iter().enumerate() {
            let vb_s = vb.pp(format!("layer{}", s + 1));
            let mut blocks = Vec::with_capacity(n);
            for b in 0..n {
                let stride = if s > 0 && b == 0 { 2 } else { 1 };
                blocks.push(ResidualBlock::load(cfg, in_ch, s, stride, vb_s.pp(b))?);
                in_ch = cfg.stage_channels(s);
            }
            stages.push(blocks);
        }
        let fc = match cfg.num_classes {
            Some(n) => Some(Linear::load(in_ch, n, true, vb.pp("fc"))?),
            None => None,
        };
        Ok(Self {
            cfg: cfg.clone(),
            stem,
            stages,
            fc,
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &ResNetConfig {
        &self.cfg
    }

    fn check_input(&self, x: &FeatureMap) -> Result<()> {
        if x.channels != 3 {
            return Err(ResNetError::Input {
                message: format!("expected 3 input channels (RGB), got {}", x.channels),
            });
        }
        if x.height < 1 || x.width < 1 || x.batch == 0 {
            return Err(ResNetError::Input {
                message: format!("empty input batch {}x{}x{}", x.batch, x.height, x.width),
            });
        }
        Ok(())
    }

    /// Stem (`conv1`, `bn1`, ReLU, 3×3/2 max pool) then the four stages; the
    /// outputs of the stages from `keep_from` (0-based) on are returned, in
    /// order (each map is moved out, never copied). With `taps`, the stem's
    /// two outputs and every stage's are also copied into it (NCHW), in
    /// computing order.
    fn run(
        &self,
        x: &FeatureMap,
        keep_from: usize,
        mut taps: Option<&mut Taps>,
    ) -> Result<Vec<FeatureMap>> {
        self.check_input(x)?;
        let stem = self.stem.forward(x, Activation::Relu, None)?;
        // The running map; `None` right after a stage output was moved into `kept`,
        // which the next block then reads in place.
        let pooled = max_pool2d(&stem, 3, 2, 1)?;
        if let Some(t) = taps.as_deref_mut() {
            t.push_nchw("stem.conv_bn_relu", &stem, Tier::ENCODER);
            t.push_nchw("stem.maxpool", &pooled, Tier::ENCODER);
        }
        let mut running = Some(pooled);
        drop(stem);
        let mut kept = Vec::with_capacity(4);
        for (s, blocks) in self.stages.iter().enumerate() {
            for b in blocks {
                let input = match &running {
                    Some(m) => m,
                    None => kept.last().ok_or_else(|| ResNetError::Input {
                        message: "internal: no stage input".into(),
                    })?,
                };
                running = Some(b.forward(input)?);
            }
            if let (Some(t), Some(m)) = (taps.as_deref_mut(), running.as_ref()) {
                t.push_nchw(format!("layer{}", s + 1), m, Tier::ENCODER);
            }
            if s >= keep_from && s < 3 {
                kept.extend(running.take());
            }
        }
        kept.extend(running);
        Ok(kept)
    }

    /// C2..C5 of a normalized batch `(N, H, W, 3)` (channels-last).
    pub fn pyramid(&self, x: &FeatureMap) -> Result<Pyramid> {
        let mut it = self.run(x, 0, None)?.into_iter();
        match (it.next(), it.next(), it.next(), it.next()) {
            (Some(c2), Some(c3), Some(c4), Some(c5)) => Ok(Pyramid { c2, c3, c4, c5 }),
            _ => Err(ResNetError::Input {
                message: "internal: a stage produced no output".into(),
            }),
        }
    }

    /// The global-average-pooled C5 of each image (torchvision's `avgpool` +
    /// `flatten`, before `fc`): `N` vectors of `embedding_dim` values.
    pub fn pooled(&self, x: &FeatureMap) -> Result<Vec<Vec<f32>>> {
        let maps = self.run(x, 3, None)?;
        let c5 = maps.last().ok_or_else(|| ResNetError::Input {
            message: "internal: no C5".into(),
        })?;
        Ok(global_avg_pool(c5))
    }

    /// Every stage of a normalized batch as torchvision computes it, NCHW:
    /// `stem.conv_bn_relu` (`relu(bn1(conv1(x)))`), `stem.maxpool`,
    /// `layer1` … `layer4`, `pooled` (`[N, C5]`, `flatten(avgpool(layer4))`)
    /// and, with a head, `logits` (`[N, classes]`, `fc(pooled)`). Runs the
    /// same code as [`Self::pyramid`] / [`Self::pooled`] / [`Self::head`],
    /// copying each stage's output as it is computed. Tiers: the whole-network
    /// `ENCODER` tier for every tap (batch norm is folded into each
    /// convolution at load, so even the stem's first output is rounded
    /// differently from torch's conv-then-bn).
    pub fn taps(&self, x: &FeatureMap) -> Result<Taps> {
        let mut taps = Taps::new();
        let maps = self.run(x, 3, Some(&mut taps))?;
        let c5 = maps.last().ok_or_else(|| ResNetError::Input {
            message: "internal: no C5".into(),
        })?;
        let pooled = global_avg_pool(c5);
        let dim = pooled.first().map_or(0, Vec::len);
        taps.push(
            "pooled",
            vec![pooled.len(), dim],
            pooled.iter().flatten().copied().collect(),
            Tier::ENCODER,
        );
        if let Some(fc) = &self.fc {
            let logits = self.head(&pooled)?;
            taps.push(
                "logits",
                vec![logits.len(), fc.out_dim()],
                logits.into_iter().flatten().collect(),
                Tier::ENCODER,
            );
        }
        Ok(taps)
    }

    /// Whether the network has its `fc` classifier head.
    pub fn has_head(&self) -> bool {
        self.fc.is_some()
    }

    /// The `fc` head applied to pooled features: `N` vectors of `num_classes` logits.
    pub fn head(&self, pooled: &[Vec<f32>]) -> Result<Vec<Vec<f32>>> {
        let fc = self.fc.as_ref().ok_or_else(|| ResNetError::Config {
            message: "this network was built without a classifier head (num_classes = None)".into(),
        })?;
        let flat: Vec<f32> = pooled.iter().flatten().copied().collect();
        if flat.len() != pooled.len() * fc.in_dim() {
            return Err(ResNetError::Input {
                message: format!("pooled features are not {} wide", fc.in_dim()),
            });
        }
        let out = fc.forward(&flat, pooled.len())?;
        Ok(out
            .chunks_exact(fc.out_dim())
            .map(<[f32]>::to_vec)
            .collect())
    }

    /// Logits of a normalized batch.
    pub fn logits(&self, x: &FeatureMap) -> Result<Vec<Vec<f32>>> {
        self.head(&self.pooled(x)?)
    }

    /// [`Self::pyramid`] of an NCHW tensor, returned as NCHW tensors on `device`
    /// (`(N,3,H,W)` → C2..C5 `(N,C,H/4,W/4)` … `(N,C,H/32,W/32)`).
    pub fn pyramid_nchw(&self, x: &Tensor, device: &Device) -> Result<[Tensor; 4]> {
        let p = self.pyramid(&FeatureMap::from_nchw(x)?)?;
        Ok([
            p.c2.to_nchw(device)?,
            p.c3.to_nchw(device)?,
            p.c4.to_nchw(device)?,
            p.c5.to_nchw(device)?,
        ])
    }
}
