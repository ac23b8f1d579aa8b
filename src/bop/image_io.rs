//! PNG/JPEG reading with errors that name the file, and fast PNG writing for generated data.

use std::io::BufWriter;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, GrayImage, ImageBuffer, ImageEncoder, Luma, RgbImage};

use super::BopError;

/// A depth map in mm, row-major, `0.0` where there is no measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Depth along the optical axis, mm, row-major (`v * width + u`); 0 = no depth.
    pub depth_mm: Vec<f32>,
}

impl DepthMap {
    /// Depth at pixel (u, v), mm (0 = none); `None` outside the image.
    pub fn get(&self, u: u32, v: u32) -> Option<f32> {
        (u < self.width && v < self.height).then(|| self.depth_mm[(v * self.width + u) as usize])
    }
}

fn decode(path: &Path) -> Result<DynamicImage, BopError> {
    let reader = image::ImageReader::open(path)
        .map_err(|source| BopError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| BopError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    reader.decode().map_err(|e| BopError::ImageDecode {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

fn check_size(path: &Path, w: u32, h: u32, expected: Option<(u32, u32)>) -> Result<(), BopError> {
    if let Some((ew, eh)) = expected {
        if (w, h) != (ew, eh) {
            return Err(BopError::ImageSize {
                path: path.to_path_buf(),
                expected_width: ew,
                expected_height: eh,
                actual_width: w,
                actual_height: h,
            });
        }
    }
    Ok(())
}

/// Reads a colour or grey image as RGB (grey replicated into the three channels).
///
/// # Errors
/// [`BopError::Io`], [`BopError::ImageDecode`] for a corrupt file, [`BopError::ImageSize`] when
/// `expected` (width, height) is given and differs.
pub fn read_rgb(path: &Path, expected: Option<(u32, u32)>) -> Result<RgbImage, BopError> {
    let img = decode(path)?;
    check_size(path, img.width(), img.height(), expected)?;
    Ok(match img {
        DynamicImage::ImageRgb8(i) => i,
        other => other.to_rgb8(),
    })
}

/// Reads a 16-bit (or 8-bit) single-channel depth PNG and scales it to mm.
///
/// # Errors
/// As [`read_rgb`], plus [`BopError::ImageFormat`] for a colour image.
pub fn read_depth_mm(
    path: &Path,
    depth_scale: f64,
    expected: Option<(u32, u32)>,
) -> Result<DepthMap, BopError> {
    let img = decode(path)?;
    check_size(path, img.width(), img.height(), expected)?;
    let (width, height) = (img.width(), img.height());
    let raw: Vec<u16> = match img {
        DynamicImage::ImageLuma16(i) => i.into_raw(),
        DynamicImage::ImageLuma8(i) => i.into_raw().into_iter().map(u16::from).collect(),
        other => {
            return Err(BopError::ImageFormat {
                path: path.to_path_buf(),
                expected: "a single-channel 16-bit depth image".into(),
                found: format!("{:?}", other.color()),
            })
        }
    };
    let depth_mm = raw
        .into_iter()
        .map(|d| (f64::from(d) * depth_scale) as f32)
        .collect();
    Ok(DepthMap {
        width,
        height,
        depth_mm,
    })
}

/// Reads a mask PNG (any non-zero grey value is inside).
///
/// # Errors
/// As [`read_rgb`], plus [`BopError::ImageFormat`] for a colour image.
pub fn read_mask(path: &Path, expected: Option<(u32, u32)>) -> Result<GrayImage, BopError> {
    let img = decode(path)?;
    check_size(path, img.width(), img.height(), expected)?;
    match img {
        DynamicImage::ImageLuma8(i) => Ok(i),
        DynamicImage::ImageLuma16(i) => Ok(GrayImage::from_fn(i.width(), i.height(), |x, y| {
            Luma([if i.get_pixel(x, y)[0] > 0 { 255 } else { 0 }])
        })),
        other => Err(BopError::ImageFormat {
            path: path.to_path_buf(),
            expected: "a single-channel mask".into(),
            found: format!("{:?}", other.color()),
        }),
    }
}

fn encode_err(path: &Path, e: impl std::fmt::Display) -> BopError {
    BopError::ImageEncode {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// Writes a PNG with fast settings (fdeflate's fastest mode, `Sub` filter): a 640×480 RGB image
/// in a few ms. The bytes depend only on the pixels, so output is deterministic.
fn write_png(
    path: &Path,
    data: &[u8],
    width: u32,
    height: u32,
    color: image::ExtendedColorType,
) -> Result<(), BopError> {
    let file = std::fs::File::create(path).map_err(|source| BopError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let w = BufWriter::with_capacity(1 << 20, file);
    PngEncoder::new_with_quality(w, CompressionType::Fast, FilterType::Sub)
        .write_image(data, width, height, color)
        .map_err(|e| encode_err(path, e))
}

/// Writes an RGB PNG.
///
/// # Errors
/// [`BopError::Io`] or [`BopError::ImageEncode`].
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<(), BopError> {
    write_png(
        path,
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
}

/// Writes an 8-bit grey PNG (masks: 0 / 255).
///
/// # Errors
/// [`BopError::Io`] or [`BopError::ImageEncode`].
pub fn write_gray_png(path: &Path, img: &GrayImage) -> Result<(), BopError> {
    write_png(
        path,
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::L8,
    )
}

/// Writes a 16-bit grey PNG (BOP depth, big-endian as PNG requires; the encoder converts).
///
/// # Errors
/// [`BopError::Io`] or [`BopError::ImageEncode`].
pub fn write_u16_png(path: &Path, width: u32, height: u32, values: &[u16]) -> Result<(), BopError> {
    let img: ImageBuffer<Luma<u16>, &[u16]> = ImageBuffer::from_raw(width, height, values)
        .ok_or_else(|| encode_err(path, "buffer length does not match width × height"))?;
    let bytes: Vec<u8> = img.as_raw().iter().flat_map(|v| v.to_ne_bytes()).collect();
    write_png(path, &bytes, width, height, image::ExtendedColorType::L16)
}

/// Depth in mm to BOP uint16 units: `round(d / depth_scale)`, 0 where there is no depth or the
/// value does not fit in 16 bits (beyond `65535 · depth_scale` mm).
pub fn depth_mm_to_u16(depth_mm: &[f32], depth_scale: f64) -> Vec<u16> {
    let inv = 1.0 / depth_scale;
    depth_mm
        .iter()
        .map(|&d| {
            let v = (f64::from(d) * inv).round();
            if d > 0.0 && v <= 65535.0 {
                v as u16
            } else {
                0
            }
        })
        .collect()
}
