//! Point grids and crop boxes of segment-anything's `utils/amg.py`.

/// `build_point_grid(n)`: an `n × n` grid of `(x, y)` in `[0, 1]²`, x fastest,
/// with the same values as NumPy's `linspace(1/(2n), 1 - 1/(2n), n)`.
pub fn build_point_grid(n: usize) -> Vec<[f64; 2]> {
    let side = linspace_offset(n);
    let mut out = Vec::with_capacity(n * n);
    for &y in &side {
        for &x in &side {
            out.push([x, y]);
        }
    }
    out
}

/// NumPy's `linspace(offset, 1 - offset, n)` with `offset = 1 / (2n)`:
/// `start + i * step`, the last value exactly `stop`.
fn linspace_offset(n: usize) -> Vec<f64> {
    if n == 0 {
        return Vec::new();
    }
    let start = 1.0 / (2.0 * n as f64);
    let stop = 1.0 - start;
    if n == 1 {
        return vec![start];
    }
    let step = (stop - start) / (n - 1) as f64;
    let mut v: Vec<f64> = (0..n).map(|i| i as f64 * step + start).collect();
    v[n - 1] = stop;
    v
}

/// `build_all_layer_point_grids`: layer `i` has `int(n / scale^i)` points per side.
pub fn build_all_layer_point_grids(
    n: usize,
    n_layers: usize,
    scale_per_layer: usize,
) -> Vec<Vec<[f64; 2]>> {
    (0..=n_layers)
        .map(|i| {
            let div = (scale_per_layer as f64).powi(i as i32);
            build_point_grid((n as f64 / div) as usize)
        })
        .collect()
}

/// A crop `[x0, y0, x1, y1]` (exclusive end) and its layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CropBox {
    /// `[x0, y0, x1, y1]` in image pixels.
    pub xyxy: [usize; 4],
    /// 0 for the whole image, `i + 1` for crop layer `i`.
    pub layer: usize,
}

impl CropBox {
    /// Width × height.
    pub fn area(&self) -> usize {
        (self.xyxy[2] - self.xyxy[0]) * (self.xyxy[3] - self.xyxy[1])
    }
}

/// `generate_crop_boxes((h, w), n_layers, overlap_ratio)`: the whole image,
/// then for layer `i` a `2^(i+1)`-per-side grid of overlapping crops (x
/// outer, y inner, as upstream's `product(x0s, y0s)`).
pub fn generate_crop_boxes(
    h: usize,
    w: usize,
    n_layers: usize,
    overlap_ratio: f64,
) -> Vec<CropBox> {
    let mut out = vec![CropBox {
        xyxy: [0, 0, w, h],
        layer: 0,
    }];
    let short = h.min(w) as f64;
    let crop_len = |orig: usize, n: usize, overlap: usize| -> usize {
        ((overlap as f64 * (n as f64 - 1.0) + orig as f64) / n as f64).ceil() as usize
    };
    for i in 0..n_layers {
        let n = 1usize << (i + 1);
        let overlap = (overlap_ratio * short * (2.0 / n as f64)) as usize;
        let cw = crop_len(w, n, overlap);
        let ch = crop_len(h, n, overlap);
        let x0s: Vec<usize> = (0..n).map(|k| (cw.saturating_sub(overlap)) * k).collect();
        let y0s: Vec<usize> = (0..n).map(|k| (ch.saturating_sub(overlap)) * k).collect();
        for &x0 in &x0s {
            for &y0 in &y0s {
                out.push(CropBox {
                    xyxy: [x0, y0, (x0 + cw).min(w), (y0 + ch).min(h)],
                    layer: i + 1,
                });
            }
        }
    }
    out
}

/// `is_box_near_crop_edge` for one inclusive box in crop coordinates: true
/// when, after uncropping, a side is within `atol` of a crop edge that is not
/// within `atol` of the image edge.
pub fn is_box_near_crop_edge(b: [f32; 4], crop: [usize; 4], orig: [usize; 4], atol: f32) -> bool {
    let off = [
        crop[0] as f32,
        crop[1] as f32,
        crop[0] as f32,
        crop[1] as f32,
    ];
    (0..4).any(|i| {
        let v = b[i] + off[i];
        let near_crop = (v - crop[i] as f32).abs() <= atol;
        let near_img = (v - orig[i] as f32).abs() <= atol;
        near_crop && !near_img
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_centred_cells() {
        let g = build_point_grid(4);
        assert_eq!(g.len(), 16);
        assert_eq!(g[0], [0.125, 0.125]);
        assert_eq!(g[1], [0.375, 0.125]);
        assert_eq!(g[15], [0.875, 0.875]);
    }

    #[test]
    fn crop_boxes_match_upstream_for_640x480() {
        // Upstream: generate_crop_boxes((480, 640), 1, 512/1500)
        // → [[0,0,640,480],[0,0,402,322],[0,159,402,480],[239,0,640,322],[239,159,640,480]] (overlap int(163.84) = 163, crop 402×322).
        let b = generate_crop_boxes(480, 640, 1, 512.0 / 1500.0);
        let got: Vec<[usize; 4]> = b.iter().map(|c| c.xyxy).collect();
        assert_eq!(
            got,
            vec![
                [0, 0, 640, 480],
                [0, 0, 402, 322],
                [0, 159, 402, 480],
                [239, 0, 640, 322],
                [239, 159, 640, 480]
            ]
        );
    }

    #[test]
    fn edge_filter_ignores_image_edges() {
        let crop = [100, 0, 300, 200];
        let img = [0, 0, 300, 400];
        // Touches the crop's left edge (x = 100), which is inside the image.
        assert!(is_box_near_crop_edge(
            [5.0, 50.0, 60.0, 80.0],
            crop,
            img,
            20.0
        ));
        // Touches the crop's right edge, which is the image's right edge.
        assert!(!is_box_near_crop_edge(
            [50.0, 50.0, 199.0, 80.0],
            crop,
            img,
            20.0
        ));
    }
}
