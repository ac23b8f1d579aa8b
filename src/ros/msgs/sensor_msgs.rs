//! `sensor_msgs`: images and camera calibration.

use serde::{Deserialize, Serialize};

use super::std_msgs::Header;

/// `sensor_msgs/Image`: an uncompressed image, row-major, `(0, 0)` at the top-left.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Image {
    /// Acquisition time and optical frame.
    pub header: Header,
    /// Rows, px.
    pub height: u32,
    /// Columns, px.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `mono8`, …).
    pub encoding: String,
    /// 1 when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row (≥ width × bytes per pixel).
    pub step: u32,
    /// `step × height` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl Image {
    /// 8-bit RGB as an `rgb8` message (unpadded rows); `frontend::convert::image_to_rgb` reads it
    /// back.
    pub fn rgb8(header: Header, image: image::RgbImage) -> Self {
        let (width, height) = image.dimensions();
        Self {
            header,
            height,
            width,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 3 * width,
            data: image.into_raw(),
        }
    }
}

/// `sensor_msgs/CompressedImage`: a JPEG or PNG buffer.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Acquisition time and optical frame.
    pub header: Header,
    /// `jpeg` or `png` (image_transport also writes `rgb8; jpeg compressed bgr8`).
    pub format: String,
    /// The compressed file bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/RegionOfInterest`: a sub-window of the image, px.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost column.
    pub x_offset: u32,
    /// Topmost row.
    pub y_offset: u32,
    /// Rows (0 = full image).
    pub height: u32,
    /// Columns (0 = full image).
    pub width: u32,
    /// Whether the ROI should be rectified.
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`: calibration of the camera that took the image.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Same stamp and frame as the image it describes.
    pub header: Header,
    /// Image rows, px.
    pub height: u32,
    /// Image columns, px.
    pub width: u32,
    /// `plumb_bob` (k1 k2 p1 p2 k3), `rational_polynomial`, … (empty = no distortion).
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Camera matrix K, row-major, px.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix P (3×4), row-major.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1 = none).
    pub binning_x: u32,
    /// Vertical binning (0 or 1 = none).
    pub binning_y: u32,
    /// Region of interest (all zero = full image).
    pub roi: RegionOfInterest,
}
