//! Channels-last feature maps: the activations the convolutional networks pass around.

use candle_core::{bail, Device, Result, Tensor};

/// A batch of feature maps stored channels-last (NHWC), row-major:
/// element `(n, y, x, c)` is `data[((n * height + y) * width + x) * channels + c]`.
///
/// Channels-last makes every output pixel of a convolution one row of a
/// matrix product (`pixels × in_channels · in_channels × out_channels`), so
/// 1×1 convolutions need no copy at all and k×k ones gather contiguous
/// channel runs.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    /// Images in the batch.
    pub batch: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Channels.
    pub channels: usize,
    /// `batch · height · width · channels` values, NHWC.
    pub data: Vec<f32>,
}

impl FeatureMap {
    /// A zero-filled map.
    pub fn zeros(batch: usize, height: usize, width: usize, channels: usize) -> Self {
        Self {
            batch,
            height,
            width,
            channels,
            data: vec![0.0; batch * height * width * channels],
        }
    }

    /// Wraps NHWC data; errors when its length does not match the dimensions.
    pub fn from_nhwc(
        data: Vec<f32>,
        batch: usize,
        height: usize,
        width: usize,
        channels: usize,
    ) -> Result<Self> {
        if data.len() != batch * height * width * channels {
            bail!(
                "feature map: {} values cannot be {batch}x{height}x{width}x{channels}",
                data.len()
            );
        }
        Ok(Self {
            batch,
            height,
            width,
            channels,
            data,
        })
    }

    /// Converts an NCHW tensor `(N, C, H, W)` (any float dtype) to a channels-last map.
    pub fn from_nchw(t: &Tensor) -> Result<Self> {
        let (n, c, h, w) = t.dims4()?;
        let data = t
            .to_dtype(candle_core::DType::F32)?
            .permute((0, 2, 3, 1))?
            .contiguous()?
            .flatten_all()?
            .to_vec1::<f32>()?;
        Self::from_nhwc(data, n, h, w, c)
    }

    /// The map as an NCHW tensor `(N, C, H, W)` on `device` (a copy).
    pub fn to_nchw(&self, device: &Device) -> Result<Tensor> {
        Tensor::from_slice(
            &self.data,
            (self.batch, self.height, self.width, self.channels),
            device,
        )?
        .permute((0, 3, 1, 2))?
        .contiguous()
    }

    /// Number of pixels over the whole batch (`N · H · W`): the rows of the map as a matrix.
    pub fn pixels(&self) -> usize {
        self.batch * self.height * self.width
    }

    /// The channel vector of pixel `(n, y, x)`.
    pub fn pixel(&self, n: usize, y: usize, x: usize) -> &[f32] {
        let o = ((n * self.height + y) * self.width + x) * self.channels;
        &self.data[o..o + self.channels]
    }

    /// Image `n` of the batch as its own map (a copy).
    pub fn image(&self, n: usize) -> Result<Self> {
        if n >= self.batch {
            bail!("feature map: image {n} of a batch of {}", self.batch);
        }
        let per = self.height * self.width * self.channels;
        Self::from_nhwc(
            self.data[n * per..(n + 1) * per].to_vec(),
            1,
            self.height,
            self.width,
            self.channels,
        )
    }
}
