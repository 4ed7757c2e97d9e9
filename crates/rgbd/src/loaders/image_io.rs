//! Reading colour and 16-bit depth images, with errors that name the file.

use std::path::Path;

use image::{DynamicImage, ImageReader};

use crate::RgbdError;

fn io_error(path: &Path, source: std::io::Error) -> RgbdError {
    RgbdError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn bad_image(path: &Path, reason: impl Into<String>) -> RgbdError {
    RgbdError::BadImage {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// A decoder error: truncated or malformed content is a bad image, other I/O failures
/// stay I/O errors.
fn decode_error(path: &Path, e: image::ImageError) -> RgbdError {
    match e {
        image::ImageError::IoError(source)
            if !matches!(
                source.kind(),
                std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::InvalidData
            ) =>
        {
            io_error(path, source)
        }
        image::ImageError::IoError(source) => {
            bad_image(path, format!("truncated or corrupt image data: {source}"))
        }
        other => bad_image(path, other.to_string()),
    }
}

/// Decodes an image, guessing the format from its content (a PNG named `.jpg` still
/// reads). A missing file is [`RgbdError::Io`], an undecodable one [`RgbdError::BadImage`].
fn decode(path: &Path) -> Result<DynamicImage, RgbdError> {
    let reader = ImageReader::open(path)
        .map_err(|e| io_error(path, e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, e))?;
    if reader.format().is_none() {
        return Err(bad_image(path, "unrecognised image format"));
    }
    reader.decode().map_err(|e| decode_error(path, e))
}

/// Width and height from the image header, without decoding the pixels.
pub fn image_size(path: &Path) -> Result<(u32, u32), RgbdError> {
    let reader = ImageReader::open(path)
        .map_err(|e| io_error(path, e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, e))?;
    if reader.format().is_none() {
        return Err(bad_image(path, "unrecognised image format"));
    }
    reader.into_dimensions().map_err(|e| decode_error(path, e))
}

/// An 8-bit RGB image, row-major.
#[derive(Debug, Clone)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `3 * width * height` bytes.
    pub data: Vec<u8>,
}

/// Reads a colour image as 8-bit RGB. Grey, grey-alpha and RGBA 8-bit images are
/// converted (alpha dropped); 16-bit and float colour images are rejected, since no
/// dataset here stores colour that way and a 16-bit file is more likely a depth map given
/// by mistake.
pub fn read_color(path: &Path) -> Result<RgbImage, RgbdError> {
    let img = decode(path)?;
    let (width, height) = (img.width(), img.height());
    let data = match img {
        DynamicImage::ImageRgb8(buf) => buf.into_raw(),
        DynamicImage::ImageRgba8(_)
        | DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLumaA8(_) => img.to_rgb8().into_raw(),
        other => {
            return Err(bad_image(
                path,
                format!("expected an 8-bit colour image, found {:?}", other.color()),
            ));
        }
    };
    Ok(RgbImage {
        width,
        height,
        data,
    })
}

/// A single-channel 16-bit depth image, row-major raw values.
#[derive(Debug, Clone)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` raw values.
    pub data: Vec<u16>,
}

/// Reads a single-channel 16-bit depth PNG. An 8-bit image is rejected: it cannot hold
/// millimetres (a common mistake is saving depth through an 8-bit image library path).
pub fn read_depth(path: &Path) -> Result<DepthImage, RgbdError> {
    let img = decode(path)?;
    let (width, height) = (img.width(), img.height());
    match img {
        DynamicImage::ImageLuma16(buf) => Ok(DepthImage {
            width,
            height,
            data: buf.into_raw(),
        }),
        DynamicImage::ImageLuma8(_) => Err(bad_image(
            path,
            "8-bit depth image; expected single-channel 16-bit depth",
        )),
        other => Err(bad_image(
            path,
            format!(
                "expected single-channel 16-bit depth, found {:?}",
                other.color()
            ),
        )),
    }
}

/// Converts raw depth to metres: `metres = raw * scale`; `0` and `65535` (saturated or
/// missing in 3DMatch and ScanNet exports) become `0.0`, the invalid marker.
pub fn depth_to_metres(raw: &[u16], scale: f32) -> Vec<f32> {
    raw.iter()
        .map(|&d| {
            if d == 0 || d == u16::MAX {
                0.0
            } else {
                f32::from(d) * scale
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_depth_values_become_zero() {
        let m = depth_to_metres(&[0, 1000, 65535, 5000], 1e-3);
        assert_eq!(m, vec![0.0, 1.0, 0.0, 5.0]);
    }
}
