//! COCO segmentations as they appear in annotation and prediction files:
//! polygon lists, compressed-string RLE and uncompressed (list) RLE, all
//! turned into one [`Rle`] exactly as pycocotools' `annToRLE` does
//! (polygons rasterised with `frPyObjects` and merged; RLE used as given).

use serde_json::Value;
use tog_kernels::rle::Rle;

use crate::json::{self, Origin};
use crate::Result;

/// Parses a segmentation value for an image of `height × width` pixels.
///
/// Accepted forms (pycocotools' `annToRLE`):
/// - `[[x0,y0,x1,y1,…], …]`: polygons (at least 3 points each, pixel
///   coordinates), rasterised as `frPyObjects` and merged into one mask;
///   `[]` is an empty mask (pycocotools would raise on it);
/// - `{"size":[h,w],"counts":"…"}`: compressed RLE;
/// - `{"size":[h,w],"counts":[…]}`: uncompressed RLE (column-major runs, zeros first).
///
/// An RLE's `size` must equal `[height, width]`.
pub(crate) fn parse(
    o: &dyn Origin,
    field: &str,
    v: &Value,
    height: usize,
    width: usize,
) -> Result<Rle> {
    match v {
        Value::Array(polys) => {
            let mut rings = Vec::with_capacity(polys.len());
            for (i, p) in polys.iter().enumerate() {
                let f = format!("{field}[{i}]");
                let coords = json::array(o, &f, p)?;
                if coords.len() < 6 || coords.len() % 2 != 0 {
                    return Err(o.err(
                        &f,
                        format!(
                            "a polygon needs an even number (at least 6) of coordinates x0,y0,x1,y1,…; found {}",
                            coords.len()
                        ),
                    ));
                }
                let mut ring = Vec::with_capacity(coords.len());
                for (j, c) in coords.iter().enumerate() {
                    ring.push(json::num(o, &format!("{f}[{j}]"), c)?);
                }
                rings.push(ring);
            }
            polygons_to_rle(&rings, height, width).map_err(|e| o.err(field, e.to_string()))
        }
        Value::Object(m) => {
            let size = json::array(
                o,
                &format!("{field}.size"),
                json::req(o, m, "size")
                    .map_err(|_| o.err(&format!("{field}.size"), "missing".into()))?,
            )?;
            if size.len() != 2 {
                return Err(o.err(
                    &format!("{field}.size"),
                    format!("expected [height, width], found {} values", size.len()),
                ));
            }
            let h = json::uint(o, &format!("{field}.size[0]"), &size[0])?;
            let w = json::uint(o, &format!("{field}.size[1]"), &size[1])?;
            if (h, w) != (height, width) {
                return Err(o.err(
                    &format!("{field}.size"),
                    format!("RLE is {h}x{w} (height x width) but the image is {height}x{width}"),
                ));
            }
            let cf = format!("{field}.counts");
            let counts = m
                .get("counts")
                .ok_or_else(|| o.err(&cf, "missing".into()))?;
            let rle = match counts {
                Value::String(s) => Rle::from_compressed(h, w, s),
                Value::Array(list) => {
                    let mut c = Vec::with_capacity(list.len());
                    for (j, x) in list.iter().enumerate() {
                        let n = json::uint(o, &format!("{cf}[{j}]"), x)?;
                        let n = u32::try_from(n).map_err(|_| {
                            o.err(
                                &format!("{cf}[{j}]"),
                                format!("run length {n} does not fit 32 bits"),
                            )
                        })?;
                        c.push(n);
                    }
                    Rle::new(h, w, c)
                }
                other => {
                    return Err(o.err(
                        &cf,
                        format!(
                            "expected a compressed string or a list of run lengths, found {}",
                            json::kind(other)
                        ),
                    ))
                }
            };
            rle.map_err(|e| o.err(&cf, e.to_string()))
        }
        other => Err(o.err(
            field,
            format!(
                "expected polygons (an array) or an RLE object, found {}",
                json::kind(other)
            ),
        )),
    }
}

/// Rasterises polygons as pycocotools' `frPyObjects` + `merge` (empty list: empty mask).
pub fn polygons_to_rle(
    rings: &[Vec<f64>],
    height: usize,
    width: usize,
) -> tog_kernels::Result<Rle> {
    if rings.is_empty() {
        return Rle::empty(height, width);
    }
    tog_kernels::polygon::polygons_to_rle(rings, height, width)
}
