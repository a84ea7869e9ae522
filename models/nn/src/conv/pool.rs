//! Pooling on channels-last maps.

use candle_core::{bail, Result};
use rayon::prelude::*;

use super::feature::FeatureMap;

/// PyTorch's `MaxPool2d(kernel, stride, padding)` (floor mode, no dilation):
/// padded cells never win (they count as −∞).
pub fn max_pool2d(
    x: &FeatureMap,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> Result<FeatureMap> {
    if kernel == 0 || stride == 0 || 2 * padding > kernel {
        bail!("max pool: kernel {kernel}, stride {stride}, padding {padding} is not a valid pool");
    }
    let out_dim = |n: usize| {
        (n + 2 * padding)
            .checked_sub(kernel)
            .map(|r| r / stride + 1)
    };
    let (Some(oh), Some(ow)) = (out_dim(x.height), out_dim(x.width)) else {
        bail!(
            "max pool: input {}x{} is smaller than the kernel {kernel}",
            x.height,
            x.width
        );
    };
    let c = x.channels;
    let mut out = FeatureMap::zeros(x.batch, oh, ow, c);
    if out.data.is_empty() {
        return Ok(out);
    }
    out.data
        .par_chunks_mut(ow * c)
        .enumerate()
        .for_each(|(row, dst)| {
            let (n, oy) = (row / oh, row % oh);
            let y0 = (oy * stride) as isize - padding as isize;
            let ys = y0.max(0) as usize..((y0 + kernel as isize).min(x.height as isize)) as usize;
            for (ox, cell) in dst.chunks_exact_mut(c).enumerate() {
                let x0 = (ox * stride) as isize - padding as isize;
                let xs =
                    x0.max(0) as usize..((x0 + kernel as isize).min(x.width as isize)) as usize;
                cell.fill(f32::NEG_INFINITY);
                for y in ys.clone() {
                    for xx in xs.clone() {
                        max_into(cell, x.pixel(n, y, xx));
                    }
                }
            }
        });
    Ok(out)
}

crate::simd_dispatch!(
    /// `acc = max(acc, v)` elementwise (NaN in `v` propagates, as in PyTorch).
    fn max_into => max_into_imp(acc: &mut [f32], v: &[f32])
);

#[inline(always)]
fn max_into_imp(acc: &mut [f32], v: &[f32]) {
    for (a, &b) in acc.iter_mut().zip(v) {
        *a = if b > *a || b.is_nan() { b } else { *a };
    }
}

/// Mean over all pixels of each image: `(N, H, W, C) → N` vectors of `C`
/// (PyTorch's `AdaptiveAvgPool2d(1)` then flatten).
pub fn global_avg_pool(x: &FeatureMap) -> Vec<Vec<f32>> {
    let c = x.channels;
    let plane = x.height * x.width;
    (0..x.batch)
        .map(|n| {
            let mut acc = vec![0.0f64; c];
            for p in 0..plane {
                let o = (n * plane + p) * c;
                for (a, v) in acc.iter_mut().zip(&x.data[o..o + c]) {
                    *a += f64::from(*v);
                }
            }
            acc.iter()
                .map(|a| (a / plane.max(1) as f64) as f32)
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_matches_a_hand_computed_case_with_padding() {
        // 1x3x3x1: values 0..9; 3x3 stride 2 pad 1 → 2x2
        let x =
            FeatureMap::from_nhwc((0..9).map(|v| v as f32 - 4.0).collect(), 1, 3, 3, 1).unwrap();
        let y = max_pool2d(&x, 3, 2, 1).unwrap();
        assert_eq!((y.height, y.width), (2, 2));
        assert_eq!(y.data, vec![0.0, 1.0, 3.0, 4.0]);
        assert!(max_pool2d(&x, 3, 2, 2).is_err());
    }

    #[test]
    fn global_average_is_per_image_and_channel() {
        let x = FeatureMap::from_nhwc(vec![1.0, 10.0, 3.0, 30.0, 5.0, 50.0, 7.0, 70.0], 2, 1, 2, 2)
            .unwrap();
        assert_eq!(global_avg_pool(&x), vec![vec![2.0, 20.0], vec![6.0, 60.0]]);
    }

    #[test]
    fn every_simd_path_of_max_into_gives_the_baselines_bits() {
        use crate::simd::{compare_builds, each_build, test_values, Path};
        let acc = test_values(67, 7, 4.0);
        let v = test_values(67, 8, 4.0);
        let want = compare_builds("max_into", max_into::on, |f| {
            let mut a = acc.clone();
            f(&mut a, &v);
            a
        });
        let mut a = acc.clone();
        max_into(&mut a, &v);
        assert_eq!(a, want);
        // NaN in `v` propagates on every path (bits compared above cannot hold NaN).
        let mut nan = v.clone();
        nan[3] = f32::NAN;
        nan[66] = f32::NAN;
        each_build("max_into NaN", max_into::on, |p, f| {
            let mut a = acc.clone();
            f(&mut a, &nan);
            assert!(a[3].is_nan() && a[66].is_nan(), "{p}");
            assert_eq!(a.iter().filter(|x| x.is_nan()).count(), 2, "{p}");
        });
        assert!(max_into::on(Path::Baseline).is_some());
    }
}
