//! What a scene comes with: the image (a path, encoded bytes or decoded
//! pixels), optionally its segments (a mask folder, a list of PNG masks, COCO
//! RLEs or masks already decoded) and an aligned depth image with the colour
//! intrinsics. [`SceneInput::load`] reads and checks all of it through a
//! [`PathPolicy`] before any network runs, so a bad file fails fast and a
//! FIFO or a device never blocks.

use std::path::{Path, PathBuf};

use image::{DynamicImage, RgbImage};
use serde_json::Value;
use tog_kernels::BitMask;

use super::error::{Field, ServiceError};
use super::files::{PathPolicy, Want};
use crate::kb::decode_segmentation;
use crate::pose::{DepthMap, Intrinsics};

/// Metres per depth unit when none is given (RealSense D400 default).
pub const DEFAULT_DEPTH_SCALE: f64 = 0.001;
/// Side of the window the robust (median) depth is taken over, by default.
pub const DEFAULT_DEPTH_WINDOW: usize = 5;

/// An image: where it comes from.
#[derive(Debug, Clone)]
pub enum ImageSource {
    /// A PNG or JPEG file (the format is taken from its content).
    Path(PathBuf),
    /// PNG or JPEG bytes (e.g. a camera driver's frame, an upload).
    Bytes(Vec<u8>),
    /// PNG or JPEG bytes, base64-encoded (standard alphabet, padded), as a
    /// JSON request carries them.
    Base64(String),
    /// Decoded RGB pixels.
    Rgb(RgbImage),
}

/// Segments given with a scene, instead of running a segmenter.
#[derive(Debug, Clone)]
pub enum SegmentsSource {
    /// A folder of PNG masks (non-zero = segment, sorted by file name), or a
    /// JSON file: a list of COCO RLEs `{size, counts}` (or of objects with a
    /// `segmentation`), bare or under `"segments"`.
    Path(PathBuf),
    /// PNG mask files, in this order.
    Pngs(Vec<PathBuf>),
    /// COCO RLEs as JSON, in the forms [`SegmentsSource::Path`] reads.
    Rle(Value),
    /// Decoded masks, image-sized.
    Masks(Vec<BitMask>),
}

/// An aligned depth image and the camera geometry a grasp pose needs.
#[derive(Debug, Clone)]
pub struct DepthSource {
    /// A 16-bit grayscale PNG aligned to the colour image (0 = no measurement).
    pub image: ImageSource,
    /// The colour camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// Metres per depth unit.
    pub scale: f64,
    /// Base ← camera 4×4 row-major transform (the pose is in the camera frame without it).
    pub base_from_camera: Option<[[f64; 4]; 4]>,
    /// Side of the window the robust depth is taken over.
    pub window: usize,
}

impl DepthSource {
    /// `image` with `intrinsics`, the default scale and window, no transform.
    pub fn new(image: ImageSource, intrinsics: Intrinsics) -> Self {
        DepthSource {
            image,
            intrinsics,
            scale: DEFAULT_DEPTH_SCALE,
            base_from_camera: None,
            window: DEFAULT_DEPTH_WINDOW,
        }
    }

    /// The depth PNG at `depth` with the intrinsics JSON at `intrinsics`
    /// and, if given, the base ← camera JSON at `base_from_camera`
    /// ([`read_intrinsics`], [`read_matrix`]); the default scale and window.
    pub fn from_files(
        files: &PathPolicy,
        depth: &Path,
        intrinsics: &Path,
        base_from_camera: Option<&Path>,
    ) -> Result<Self, ServiceError> {
        let mut d = DepthSource::new(
            ImageSource::Path(depth.to_path_buf()),
            read_intrinsics(files, intrinsics)?,
        );
        d.base_from_camera = base_from_camera
            .map(|p| read_matrix(files, p))
            .transpose()?;
        Ok(d)
    }
}

/// Depth decoded and checked against the scene.
#[derive(Debug, Clone)]
pub struct Depth {
    /// The depth map, aligned to colour.
    pub map: DepthMap,
    /// Colour intrinsics.
    pub intrinsics: Intrinsics,
    /// Base ← camera transform, row-major.
    pub base_from_camera: Option<[[f64; 4]; 4]>,
    /// Side of the window the robust depth is taken over.
    pub window: usize,
}

impl Depth {
    /// The 3-D pose of `grasp` (see [`crate::pose::grasp_pose`]).
    pub fn pose(&self, grasp: &crate::types::Grasp) -> crate::Result<crate::pose::GraspPose> {
        crate::pose::grasp_pose(
            grasp,
            &self.map,
            &self.intrinsics,
            self.base_from_camera.as_ref(),
            self.window,
        )
    }
}

/// One camera frame and what comes with it.
#[derive(Debug, Clone)]
pub struct SceneInput {
    /// The RGB image.
    pub image: ImageSource,
    /// Given segments (without them the framework's segmenter runs).
    pub segments: Option<SegmentsSource>,
    /// Aligned depth, for the grasp's robot pose.
    pub depth: Option<DepthSource>,
}

/// A scene input read and checked: what [`super::Session::prepare_loaded`] takes.
#[derive(Debug, Clone)]
pub struct LoadedScene {
    /// The image's pixels.
    pub image: RgbImage,
    /// The image's path, when it came from a file (records name it).
    pub image_path: Option<PathBuf>,
    /// The given segments, image-sized.
    pub segments: Option<Vec<BitMask>>,
    /// The depth, aligned to the image.
    pub depth: Option<Depth>,
}

impl SceneInput {
    /// A scene of `image` alone.
    pub fn new(image: ImageSource) -> Self {
        SceneInput {
            image,
            segments: None,
            depth: None,
        }
    }

    /// With given segments.
    pub fn with_segments(mut self, segments: SegmentsSource) -> Self {
        self.segments = Some(segments);
        self
    }

    /// With aligned depth.
    pub fn with_depth(mut self, depth: DepthSource) -> Self {
        self.depth = Some(depth);
        self
    }

    /// Reads and checks the image, the segments and the depth, opening files
    /// only as `files` allows.
    pub fn load(self, files: &PathPolicy) -> Result<LoadedScene, ServiceError> {
        let image_path = match &self.image {
            ImageSource::Path(p) => Some(p.clone()),
            _ => None,
        };
        let image = decode_image(files, Field::Image, self.image)?.to_rgb8();
        let (w, h) = image.dimensions();
        let segments = self
            .segments
            .map(|s| read_segments(files, s, w as usize, h as usize))
            .transpose()?;
        let depth = self
            .depth
            .map(|d| read_depth(files, d, Some((w, h))))
            .transpose()?;
        Ok(LoadedScene {
            image,
            image_path,
            segments,
            depth,
        })
    }
}

/// Reads the regular file `path` of `field` as `files` allows.
fn read_file(files: &PathPolicy, field: Field, path: &Path) -> Result<Vec<u8>, ServiceError> {
    files
        .read(field.name(), path)
        .map_err(|m| ServiceError::bad(field, m))
}

/// Decodes an image of `field` (PNG or JPEG, told apart by content).
pub fn decode_image(
    files: &PathPolicy,
    field: Field,
    source: ImageSource,
) -> Result<DynamicImage, ServiceError> {
    match source {
        ImageSource::Path(p) => {
            let bytes = read_file(files, field, &p)?;
            image::load_from_memory(&bytes)
                .map_err(|e| ServiceError::bad(field, format!("{field} {p:?}: {e}")))
        }
        ImageSource::Bytes(bytes) => image::load_from_memory(&bytes).map_err(|e| {
            ServiceError::bad(
                field,
                format!("{field}: the bytes are not a PNG or JPEG image ({e}); a truncated upload looks like this"),
            )
        }),
        ImageSource::Base64(text) => {
            use base64::Engine as _;
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(text.trim())
                .map_err(|e| {
                    ServiceError::bad(
                        field,
                        format!("{field}_base64: not valid base64 ({e}); send the file's bytes base64-encoded (standard alphabet, with padding)"),
                    )
                })?;
            image::load_from_memory(&bytes).map_err(|e| {
                ServiceError::bad(
                    field,
                    format!("{field}_base64: not a PNG or JPEG image ({e}); a truncated upload looks like this"),
                )
            })
        }
        ImageSource::Rgb(img) => Ok(DynamicImage::ImageRgb8(img)),
    }
}

/// Decodes `source`'s 16-bit depth PNG; with `aligned_to`, it must have
/// those `(width, height)` dimensions.
pub fn read_depth(
    files: &PathPolicy,
    source: DepthSource,
    aligned_to: Option<(u32, u32)>,
) -> Result<Depth, ServiceError> {
    let what = match &source.image {
        ImageSource::Path(p) => format!("depth {p:?}"),
        _ => "depth".to_string(),
    };
    let bad = |m: String| ServiceError::bad(Field::Depth, m);
    let img = decode_image(files, Field::Depth, source.image)?;
    let DynamicImage::ImageLuma16(d) = img else {
        return Err(bad(format!(
            "{what}: expected a 16-bit grayscale PNG, got {:?}",
            img.color()
        )));
    };
    if let Some(dims) = aligned_to {
        if d.dimensions() != dims {
            return Err(bad(format!(
                "{what} is {:?}, the colour image is {dims:?}; depth must be aligned to colour",
                d.dimensions()
            )));
        }
    }
    let (w, h) = d.dimensions();
    let map = DepthMap::new(w as usize, h as usize, d.into_raw(), source.scale)
        .map_err(|e| bad(format!("{what}: {e}")))?;
    Ok(Depth {
        map,
        intrinsics: source.intrinsics,
        base_from_camera: source.base_from_camera,
        window: source.window,
    })
}

/// Reads a JSON file of `field`.
fn read_json_file(files: &PathPolicy, field: Field, path: &Path) -> Result<Value, ServiceError> {
    let bytes = read_file(files, field, path)?;
    serde_json::from_slice(&bytes)
        .map_err(|e| ServiceError::bad(field, format!("{}: not valid JSON ({e})", path.display())))
}

/// Reads colour intrinsics `{fx, fy, ppx, ppy}` from a JSON file.
pub fn read_intrinsics(files: &PathPolicy, path: &Path) -> Result<Intrinsics, ServiceError> {
    serde_json::from_value(read_json_file(files, Field::Intrinsics, path)?).map_err(|e| {
        ServiceError::bad(
            Field::Intrinsics,
            format!("{}: expected {{fx, fy, ppx, ppy}} ({e})", path.display()),
        )
    })
}

/// Reads a base ← camera 4×4 row-major matrix from a JSON file: a bare
/// array or `{"matrix": ...}`.
pub fn read_matrix(files: &PathPolicy, path: &Path) -> Result<[[f64; 4]; 4], ServiceError> {
    let v = read_json_file(files, Field::BaseFromCamera, path)?;
    let m = v.get("matrix").cloned().unwrap_or(v);
    serde_json::from_value(m).map_err(|e| {
        ServiceError::bad(
            Field::BaseFromCamera,
            format!("{}: expected a 4x4 array of numbers ({e})", path.display()),
        )
    })
}

/// Whether `p` names a PNG mask.
fn is_png(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
}

/// The masks of `source`, each `width`×`height`.
pub fn read_segments(
    files: &PathPolicy,
    source: SegmentsSource,
    width: usize,
    height: usize,
) -> Result<Vec<BitMask>, ServiceError> {
    let bad = |m: String| ServiceError::bad(Field::Segments, m);
    match source {
        SegmentsSource::Path(path) => {
            let resolved = files
                .check(Field::Segments.name(), &path, Want::FileOrFolder)
                .map_err(bad)?;
            if resolved.is_dir() {
                let entries = std::fs::read_dir(&resolved).map_err(|e| {
                    bad(format!(
                        "listing the segments folder {}: {e}",
                        path.display()
                    ))
                })?;
                let mut pngs: Vec<PathBuf> = entries
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| is_png(p))
                    .collect();
                pngs.sort();
                read_pngs(files, &pngs, width, height)
            } else {
                let v = read_json_file(files, Field::Segments, &path)?;
                decode_rles(&v, width, height).map_err(|m| bad(format!("{}: {m}", path.display())))
            }
        }
        SegmentsSource::Pngs(pngs) => read_pngs(files, &pngs, width, height),
        SegmentsSource::Rle(v) => decode_rles(&v, width, height).map_err(bad),
        SegmentsSource::Masks(masks) => {
            if let Some((i, m)) = masks
                .iter()
                .enumerate()
                .find(|(_, m)| (m.width(), m.height()) != (width, height))
            {
                return Err(bad(format!(
                    "segment [{i}]: mask is {}x{}, the scene is {width}x{height}",
                    m.width(),
                    m.height()
                )));
            }
            Ok(masks)
        }
    }
}

fn read_pngs(
    files: &PathPolicy,
    pngs: &[PathBuf],
    width: usize,
    height: usize,
) -> Result<Vec<BitMask>, ServiceError> {
    let bad = |m: String| ServiceError::bad(Field::Segments, m);
    pngs.iter()
        .map(|f| {
            let bytes = read_file(files, Field::Segments, f)?;
            let img = image::load_from_memory(&bytes)
                .map_err(|e| bad(format!("reading the segment mask {}: {e}", f.display())))?
                .to_luma8();
            if (img.width() as usize, img.height() as usize) != (width, height) {
                return Err(bad(format!(
                    "{}: mask is {}x{}, the scene is {width}x{height}",
                    f.display(),
                    img.width(),
                    img.height()
                )));
            }
            Ok(BitMask::from_gray(&img))
        })
        .collect()
}

fn decode_rles(v: &Value, width: usize, height: usize) -> Result<Vec<BitMask>, String> {
    let Some(list) = v.get("segments").unwrap_or(v).as_array() else {
        return Err(
            "expected a JSON list of COCO RLEs {size, counts} (or of objects with a `segmentation`)"
                .into(),
        );
    };
    list.iter()
        .enumerate()
        .map(|(i, item)| {
            let seg = item.get("segmentation").unwrap_or(item);
            decode_segmentation(Some(seg), height, width).map_err(|m| format!("segment [{i}]: {m}"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(img: &DynamicImage) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn masks_from_a_folder_a_list_and_bytes_agree() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = image::GrayImage::new(6, 4);
        a.put_pixel(1, 1, image::Luma([255]));
        let mut b = image::GrayImage::new(6, 4);
        b.put_pixel(5, 3, image::Luma([1]));
        a.save(dir.path().join("0.png")).unwrap();
        b.save(dir.path().join("1.png")).unwrap();
        std::fs::write(dir.path().join("notes.txt"), b"not a mask").unwrap();
        let files = PathPolicy::default();
        let from_dir =
            read_segments(&files, SegmentsSource::Path(dir.path().into()), 6, 4).unwrap();
        let list = vec![dir.path().join("0.png"), dir.path().join("1.png")];
        let from_list = read_segments(&files, SegmentsSource::Pngs(list), 6, 4).unwrap();
        assert_eq!(from_dir, from_list);
        assert_eq!(
            from_dir.iter().map(BitMask::area).collect::<Vec<_>>(),
            [1, 1]
        );
        assert!(from_dir[1].get(5, 3));
        let e = read_segments(&files, SegmentsSource::Path(dir.path().into()), 5, 4).unwrap_err();
        assert!(
            matches!(&e, ServiceError::BadInput { field: Field::Segments, message } if message.contains("mask is 6x4, the scene is 5x4")),
            "{e}"
        );
        let e = read_segments(&files, SegmentsSource::Masks(from_dir.clone()), 6, 5).unwrap_err();
        assert!(e.to_string().contains("segment [0]"), "{e}");
        let bytes = png(&DynamicImage::ImageLuma8(a));
        let img = decode_image(&files, Field::Image, ImageSource::Bytes(bytes.clone())).unwrap();
        assert_eq!(img.width(), 6);
        let e = decode_image(
            &files,
            Field::Image,
            ImageSource::Bytes(bytes[..bytes.len() / 2].to_vec()),
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                ServiceError::BadInput {
                    field: Field::Image,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn depth_must_be_16_bit_and_aligned() {
        let k = Intrinsics {
            fx: 1.0,
            fy: 1.0,
            ppx: 0.0,
            ppy: 0.0,
        };
        let files = PathPolicy::default();
        let d16 =
            DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(4, 3, image::Luma([500u16])));
        let ok = read_depth(
            &files,
            DepthSource::new(ImageSource::Bytes(png(&d16)), k),
            Some((4, 3)),
        )
        .unwrap();
        assert_eq!(ok.window, DEFAULT_DEPTH_WINDOW);
        let e = read_depth(
            &files,
            DepthSource::new(ImageSource::Bytes(png(&d16)), k),
            Some((5, 3)),
        )
        .unwrap_err();
        assert!(e.to_string().contains("must be aligned"), "{e}");
        let d8 = DynamicImage::ImageLuma8(image::GrayImage::new(4, 3));
        let e = read_depth(
            &files,
            DepthSource::new(ImageSource::Bytes(png(&d8)), k),
            None,
        )
        .unwrap_err();
        assert!(e.to_string().contains("16-bit"), "{e}");
    }
}
