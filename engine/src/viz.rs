//! Per-stage overlay images of a [`Trace`], written atomically as PNGs.
//!
//! One image per stage: `01_segments.png` (kept segments, one colour each;
//! SSF-dropped ones outlined in grey), `02_object.png` (the chosen segment),
//! `03_task_region.png` (Q̂), `04_candidates.png` (every candidate in grey,
//! those with centre in Q̂ in yellow) and `05_grasp.png` (the selected grasp
//! as the gripper rectangle: jaws — the finger edges — in thick red, the
//! closing direction in blue). Stages the trace lacks still get an image
//! (the plain scene), so a directory always holds the same five files.

use std::path::{Path, PathBuf};

use image::RgbImage;
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::proposer::boundary::is_boundary;
use crate::types::{Grasp, Trace};

/// Distinct colours for segments, cycled.
const PALETTE: [[u8; 3]; 10] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
    [250, 190, 190],
];

fn blend(img: &mut RgbImage, x: u32, y: u32, colour: [u8; 3], alpha: f64) {
    if x >= img.width() || y >= img.height() {
        return;
    }
    let p = img.get_pixel_mut(x, y);
    for (v, c) in p.0.iter_mut().zip(colour) {
        *v = (*v as f64 * (1.0 - alpha) + c as f64 * alpha).round() as u8;
    }
}

/// Tints the pixels of `mask` with `colour` at opacity `alpha`.
pub fn fill_mask(img: &mut RgbImage, mask: &BitMask, colour: [u8; 3], alpha: f64) {
    let Some(b) = mask.bbox() else {
        return;
    };
    for y in b.y0..b.y1 {
        for x in b.x0..b.x1 {
            if mask.get(x as usize, y as usize) {
                blend(img, x, y, colour, alpha);
            }
        }
    }
}

/// Paints the boundary pixels of `mask`.
pub fn outline_mask(img: &mut RgbImage, mask: &BitMask, colour: [u8; 3]) {
    let Some(b) = mask.bbox() else {
        return;
    };
    for y in b.y0..b.y1 {
        for x in b.x0..b.x1 {
            if is_boundary(mask, x as usize, y as usize) {
                blend(img, x, y, colour, 1.0);
            }
        }
    }
}

/// Draws a line of `thickness` pixels (clipped to the image).
pub fn draw_line(img: &mut RgbImage, a: [f64; 2], b: [f64; 2], colour: [u8; 3], thickness: f64) {
    let r = (thickness / 2.0).max(0.5);
    // Clip the segment to the image grown by the pen radius (Liang–Barsky),
    // so far-away or huge coordinates cost nothing.
    let (d0, d1) = (b[0] - a[0], b[1] - a[1]);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let lim = [
        (-d0, a[0] + r + 1.0),
        (d0, img.width() as f64 + r - a[0]),
        (-d1, a[1] + r + 1.0),
        (d1, img.height() as f64 + r - a[1]),
    ];
    for (p, q) in lim {
        if !(p.is_finite() && q.is_finite()) {
            return;
        }
        if p == 0.0 {
            if q < 0.0 {
                return;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    if t0 > t1 {
        return;
    }
    let (a, b) = (
        [a[0] + t0 * d0, a[1] + t0 * d1],
        [a[0] + t1 * d0, a[1] + t1 * d1],
    );
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let steps = (len * 2.0).ceil().max(1.0) as usize;
    let ri = r.ceil() as i64;
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if ((dx * dx + dy * dy) as f64).sqrt() > r {
                    continue;
                }
                let (px, py) = (x.floor() as i64 + dx, y.floor() as i64 + dy);
                if px >= 0 && py >= 0 && px <= u32::MAX as i64 && py <= u32::MAX as i64 {
                    blend(img, px as u32, py as u32, colour, 1.0);
                }
            }
        }
    }
}

/// Draws a grasp rectangle: jaw (finger) edges in `jaw`, closing sides in `side`.
pub fn draw_grasp(img: &mut RgbImage, g: &Grasp, jaw: [u8; 3], side: [u8; 3], thickness: f64) {
    let c = g.corners();
    // corners: (-w/2,-h/2), (w/2,-h/2), (w/2,h/2), (-w/2,h/2) in the jaw frame.
    draw_line(img, c[0], c[1], side, (thickness / 2.0).max(1.0));
    draw_line(img, c[2], c[3], side, (thickness / 2.0).max(1.0));
    draw_line(img, c[1], c[2], jaw, thickness);
    draw_line(img, c[3], c[0], jaw, thickness);
}

/// Renders the five stage overlays of `trace` on `image`, as (file name, image).
pub fn render(image: &RgbImage, trace: &Trace) -> Result<Vec<(String, RgbImage)>> {
    let dims = (image.width() as usize, image.height() as usize);
    if dims != (trace.width, trace.height) {
        return Err(EngineError::Input(format!(
            "image is {}x{} but the trace is for a {}x{} scene",
            dims.0, dims.1, trace.width, trace.height
        )));
    }
    let check = |m: &BitMask, what: &str| {
        if m.dims() != dims {
            Err(EngineError::Input(format!(
                "trace {what} is {:?}, the image {dims:?}",
                m.dims()
            )))
        } else {
            Ok(())
        }
    };
    let mut segments = image.clone();
    for (i, s) in trace.segments_raw.iter().enumerate() {
        check(&s.mask, "segment")?;
        match trace.kept.iter().position(|&k| k == i) {
            Some(k) => fill_mask(&mut segments, &s.mask, PALETTE[k % PALETTE.len()], 0.5),
            None => outline_mask(&mut segments, &s.mask, [128, 128, 128]),
        }
    }
    let mut object = image.clone();
    if let Some(m) = &trace.object_mask {
        check(m, "object mask")?;
        fill_mask(&mut object, m, [0, 200, 0], 0.5);
        outline_mask(&mut object, m, [0, 255, 0]);
    }
    let mut region = image.clone();
    if let Some(m) = &trace.task_region {
        check(m, "task region")?;
        if let Some(o) = &trace.object_mask {
            outline_mask(&mut region, o, [0, 255, 0]);
        }
        fill_mask(&mut region, m, [255, 0, 255], 0.55);
    }
    let mut candidates = image.clone();
    for (i, g) in trace.candidates.iter().enumerate() {
        if !trace.in_region.contains(&i) {
            draw_grasp(&mut candidates, g, [160, 160, 160], [110, 110, 110], 1.0);
        }
    }
    for &i in &trace.in_region {
        if let Some(g) = trace.candidates.get(i) {
            draw_grasp(&mut candidates, g, [255, 230, 0], [200, 170, 0], 1.0);
        }
    }
    let mut grasp = region.clone();
    if let Some(g) = &trace.grasp {
        draw_grasp(&mut grasp, g, [255, 0, 0], [0, 90, 255], 3.0);
    }
    Ok(vec![
        ("01_segments.png".into(), segments),
        ("02_object.png".into(), object),
        ("03_task_region.png".into(), region),
        ("04_candidates.png".into(), candidates),
        ("05_grasp.png".into(), grasp),
    ])
}

/// Writes `img` to `path` atomically ([`crate::fsutil::write_atomic`]): a
/// reader never sees a partial PNG, concurrent writers never share a
/// temporary file.
pub fn write_png_atomic(path: &Path, img: &RgbImage) -> Result<()> {
    let mut png = std::io::Cursor::new(Vec::new());
    img.write_to(&mut png, image::ImageFormat::Png)
        .map_err(|e| EngineError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    crate::fsutil::write_atomic(path, png.get_ref())
}

/// Renders the overlays and writes them into `dir` (created if missing);
/// returns the written paths.
pub fn write_overlays(dir: &Path, image: &RgbImage, trace: &Trace) -> Result<Vec<PathBuf>> {
    let images = render(image, trace)?;
    std::fs::create_dir_all(dir).map_err(|e| EngineError::io(dir, e))?;
    let mut out = Vec::new();
    for (name, img) in images {
        let path = dir.join(name);
        write_png_atomic(&path, &img)?;
        out.push(path);
    }
    Ok(out)
}
