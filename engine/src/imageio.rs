//! Reading images by their content, not their file name.
//!
//! `image::open` picks the decoder from the extension, so a JPEG saved as
//! `scene.png` (a common result of renaming, or of camera tools) fails with
//! "format could not be determined" or a PNG signature error. Every image a
//! user names goes through [`open_image`] instead: the format is taken from
//! the file's first bytes, and the extension is used only when the bytes
//! say nothing.

use std::path::Path;

use image::{DynamicImage, ImageReader};

/// Opens and decodes the image at `path`, whatever its extension says.
pub fn open_image(path: &Path) -> image::ImageResult<DynamicImage> {
    ImageReader::open(path)?.with_guessed_format()?.decode()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jpeg_named_png_decodes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.png");
        let img = image::RgbImage::from_pixel(8, 6, image::Rgb([200, 30, 40]));
        img.save_with_format(&path, image::ImageFormat::Jpeg)
            .unwrap();
        assert!(
            image::open(&path).is_err(),
            "the extension misleads image::open"
        );
        let back = open_image(&path).unwrap().to_rgb8();
        assert_eq!(back.dimensions(), (8, 6));
        let p = back.get_pixel(3, 3);
        assert!((i32::from(p[0]) - 200).abs() < 8, "{p:?}");
    }

    #[test]
    fn a_missing_file_is_an_io_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            open_image(&dir.path().join("none.png")),
            Err(image::ImageError::IoError(_))
        ));
    }
}
