//! Reading colour and 16-bit depth images, with errors that name the file.
//!
//! Every decode runs under [`decode_limits`]: at most [`MAX_IMAGE_SIDE`] pixels a side
//! and [`MAX_DECODE_ALLOC`] bytes of decoder allocations, so a corrupt or hostile header
//! claiming a huge image is a [`RgbdError::BadImage`] instead of an allocation failure.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use image::{DynamicImage, ImageReader, Limits};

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

/// Largest width or height, in pixels, an image may have (RGB-D datasets store at most
/// about 1300 x 1000).
pub const MAX_IMAGE_SIDE: u32 = 16_384;

/// Largest total of the decoder's allocations, output image included, in bytes (1 GiB: an
/// 8-bit RGBA image of [`MAX_IMAGE_SIDE`] squared).
pub const MAX_DECODE_ALLOC: u64 = 1 << 30;

/// The limits every image is decoded under ([`MAX_IMAGE_SIDE`], [`MAX_DECODE_ALLOC`]).
pub fn decode_limits() -> Limits {
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_DECODE_ALLOC);
    limits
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
        image::ImageError::Limits(limit) => bad_image(
            path,
            format!(
                "{limit} (images may be at most {MAX_IMAGE_SIDE} pixels a side and need at \
                 most {} MiB to decode)",
                MAX_DECODE_ALLOC >> 20
            ),
        ),
        other => bad_image(path, other.to_string()),
    }
}

/// A reader of `path` with its format guessed from the content and [`decode_limits`] set.
fn open_reader(path: &Path) -> Result<ImageReader<BufReader<File>>, RgbdError> {
    let mut reader = ImageReader::open(path)
        .map_err(|e| io_error(path, e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, e))?;
    if reader.format().is_none() {
        return Err(bad_image(path, "unrecognised image format"));
    }
    reader.limits(decode_limits());
    Ok(reader)
}

/// Decodes an image, guessing the format from its content (a PNG named `.jpg` still
/// reads). A missing file is [`RgbdError::Io`], an undecodable one, or one beyond
/// [`decode_limits`], [`RgbdError::BadImage`].
fn decode(path: &Path) -> Result<DynamicImage, RgbdError> {
    open_reader(path)?
        .decode()
        .map_err(|e| decode_error(path, e))
}

/// Width and height from the image header, without decoding the pixels; a header beyond
/// [`MAX_IMAGE_SIDE`] is [`RgbdError::BadImage`].
pub fn image_size(path: &Path) -> Result<(u32, u32), RgbdError> {
    open_reader(path)?
        .into_dimensions()
        .map_err(|e| decode_error(path, e))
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
    use std::path::PathBuf;

    use super::*;

    /// CRC-32 (IEEE) as PNG chunks use it.
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    /// A PNG of a signature, an IHDR chunk, the first bytes of a zlib stream and IEND: a
    /// header without pixels.
    fn png_header(width: u32, height: u32, bit_depth: u8, colour_type: u8) -> Vec<u8> {
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut chunk = |kind: &[u8], data: &[u8]| {
            out.extend((data.len() as u32).to_be_bytes());
            let body: Vec<u8> = kind.iter().chain(data).copied().collect();
            out.extend(&body);
            out.extend(crc32(&body).to_be_bytes());
        };
        let mut ihdr = Vec::new();
        ihdr.extend(width.to_be_bytes());
        ihdr.extend(height.to_be_bytes());
        ihdr.extend([bit_depth, colour_type, 0, 0, 0]);
        chunk(b"IHDR", &ihdr);
        chunk(b"IDAT", &[0x78, 0x9c]);
        chunk(b"IEND", &[]);
        out
    }

    fn scratch(name: &str, bytes: &[u8]) -> PathBuf {
        let path =
            std::env::temp_dir().join(format!("anchorreg-image-io-{}-{name}", std::process::id()));
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn headers_beyond_the_decode_limits_are_bad_images() {
        // 20000 x 20000 16-bit grey: wider than MAX_IMAGE_SIDE.
        let wide = scratch("wide.png", &png_header(20_000, 20_000, 16, 0));
        // 16384 x 16384 16-bit RGBA: within the side limit, 2 GiB to decode.
        let heavy = scratch("heavy.png", &png_header(16_384, 16_384, 16, 6));
        for path in [&wide, &heavy] {
            let err = read_depth(path).expect_err("beyond the limits");
            assert!(matches!(err, RgbdError::BadImage { .. }), "{err}");
            assert!(err.to_string().contains("16384 pixels a side"), "{err}");
            assert!(matches!(read_color(path), Err(RgbdError::BadImage { .. })));
        }
        assert!(matches!(image_size(&wide), Err(RgbdError::BadImage { .. })));
        assert_eq!(image_size(&heavy).unwrap(), (16_384, 16_384));
        // One row one pixel too wide: small to decode, refused by the side limit alone.
        let row = scratch("row.png", &png_header(MAX_IMAGE_SIDE + 1, 1, 8, 0));
        assert!(matches!(image_size(&row), Err(RgbdError::BadImage { .. })));
        assert!(matches!(read_color(&row), Err(RgbdError::BadImage { .. })));
        for path in [wide, heavy, row] {
            let _ = std::fs::remove_file(path);
        }
    }

    #[test]
    fn invalid_depth_values_become_zero() {
        let m = depth_to_metres(&[0, 1000, 65535, 5000], 1e-3);
        assert_eq!(m, vec![0.0, 1.0, 0.0, 5.0]);
    }
}
