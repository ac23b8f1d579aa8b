//! The crop around a detection box and its bilinear resampling into the network input, in the
//! OpenCV/BOP pixel convention (the centre of the top-left pixel is (0, 0)), exactly as
//! `train/geometry.py` defines it for training:
//!
//! - box `[x, y, w, h]` (BOP `bbox_visib`: min column, min row, extents between pixel centres),
//!   centre `c = (x + w/2, y + h/2)`;
//! - side `S = factor · max(w, h)`, origin (top-left corner) `o = c − S/2`;
//! - input pixel (i, j) of N×N has its centre at image point `o + ((i, j) + 0.5) · S/N`;
//! - heatmap position (hx, hy) of M×M (cell centres at integers) is the image point
//!   `o + ((hx, hy) + 0.5) · S/M`.
//!
//! Taps outside the image read 0 (constant-zero border); the crop is never clamped into the image.

use nalgebra::Point2;

/// An 8-bit RGB image, row-major, 3 bytes per pixel, rows `stride` bytes apart.
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Bytes between the starts of consecutive rows (≥ 3 · width).
    pub stride: usize,
    /// Pixel data.
    pub data: &'a [u8],
}

/// Why a crop could not be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CropError {
    /// The box has no area or is not finite.
    #[error("box [{x}, {y}, {w}, {h}] has no area or is not finite")]
    EmptyBox {
        /// Left, px.
        x: f64,
        /// Top, px.
        y: f64,
        /// Width, px.
        w: f64,
        /// Height, px.
        h: f64,
    },
    /// The box does not overlap the image.
    #[error("box [{x}, {y}, {w}, {h}] lies outside the {width}×{height} image")]
    OffImage {
        /// Left, px.
        x: f64,
        /// Top, px.
        y: f64,
        /// Width, px.
        w: f64,
        /// Height, px.
        h: f64,
        /// Image width, px.
        width: usize,
        /// Image height, px.
        height: usize,
    },
    /// The image buffer is smaller than its stated size.
    #[error("image buffer of {len} bytes is too small for {width}×{height} with stride {stride}")]
    ShortBuffer {
        /// Buffer length, bytes.
        len: usize,
        /// Width, px.
        width: usize,
        /// Height, px.
        height: usize,
        /// Stride, bytes.
        stride: usize,
    },
}

impl RgbView<'_> {
    /// Checks that the buffer holds the stated image.
    ///
    /// # Errors
    /// [`CropError::ShortBuffer`] otherwise.
    pub fn check(&self) -> Result<(), CropError> {
        let need = if self.height == 0 {
            0
        } else {
            (self.height - 1) * self.stride + 3 * self.width
        };
        if self.stride < 3 * self.width || self.data.len() < need {
            return Err(CropError::ShortBuffer {
                len: self.data.len(),
                width: self.width,
                height: self.height,
                stride: self.stride,
            });
        }
        Ok(())
    }
}

/// The square crop window of a detection, image px.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropWindow {
    /// Top-left corner of the square, image px.
    pub origin_px: Point2<f64>,
    /// Side, image px.
    pub side_px: f64,
}

impl CropWindow {
    /// The crop of a box `[x, y, w, h]` (px) with side `factor · max(w, h)`.
    ///
    /// # Errors
    /// [`CropError`] for a box without area, non-finite, or entirely off the image.
    pub fn from_box(
        b: [f64; 4],
        factor: f64,
        width: usize,
        height: usize,
    ) -> Result<Self, CropError> {
        let [x, y, w, h] = b;
        if !b.iter().all(|v| v.is_finite()) || !(w > 0.0 || h > 0.0) || w < 0.0 || h < 0.0 {
            return Err(CropError::EmptyBox { x, y, w, h });
        }
        if x + w < -0.5 || y + h < -0.5 || x > width as f64 - 0.5 || y > height as f64 - 0.5 {
            return Err(CropError::OffImage {
                x,
                y,
                w,
                h,
                width,
                height,
            });
        }
        let side = factor * w.max(h);
        Ok(Self {
            origin_px: Point2::new(x + 0.5 * w - 0.5 * side, y + 0.5 * h - 0.5 * side),
            side_px: side,
        })
    }

    /// Image point of a continuous grid position (cell centres at integers) on an n×n grid.
    #[inline]
    pub fn grid_to_image(&self, g: Point2<f64>, n: usize) -> Point2<f64> {
        let s = self.side_px / n as f64;
        Point2::new(
            self.origin_px.x + (g.x + 0.5) * s,
            self.origin_px.y + (g.y + 0.5) * s,
        )
    }

    /// Continuous grid position on an n×n grid of an image point.
    #[inline]
    pub fn image_to_grid(&self, p: Point2<f64>, n: usize) -> Point2<f64> {
        let k = n as f64 / self.side_px;
        Point2::new(
            (p.x - self.origin_px.x) * k - 0.5,
            (p.y - self.origin_px.y) * k - 0.5,
        )
    }
}

/// Bilinear taps along one axis, zero outside `[0, size)`: (i0, i1, w0, w1).
#[inline]
fn taps(coord: f64, size: usize) -> (usize, usize, f32, f32) {
    let f = coord.floor();
    let i0 = f as i64;
    let i1 = i0 + 1;
    let a = (coord - f) as f32;
    let inside = |i: i64| i >= 0 && i < size as i64;
    let w0 = if inside(i0) { 1.0 - a } else { 0.0 };
    let w1 = if inside(i1) { a } else { 0.0 };
    let clamp = |i: i64| i.clamp(0, size as i64 - 1) as usize;
    (clamp(i0), clamp(i1), w0, w1)
}

/// Resamples the crop into `out` (planar CHW, n×n per channel, RGB) normalised as
/// `((v / 255) − mean[c]) / std[c]`, with the interpolation arithmetic of `train/geometry.py`
/// (f32 weights and sums, f64 positions).
///
/// # Panics
/// If `out` is shorter than `3 · n · n` (a caller bug, not an input error).
pub fn resample_normalised(
    image: &RgbView<'_>,
    window: &CropWindow,
    n: usize,
    mean: [f32; 3],
    std: [f32; 3],
    out: &mut [f32],
) {
    assert!(out.len() >= 3 * n * n, "output buffer too small");
    let s = window.side_px / n as f64;
    let xs: Vec<(usize, usize, f32, f32)> = (0..n)
        .map(|i| taps(window.origin_px.x + (i as f64 + 0.5) * s, image.width))
        .collect();
    let plane = n * n;
    for j in 0..n {
        let (y0, y1, wy0, wy1) = taps(window.origin_px.y + (j as f64 + 0.5) * s, image.height);
        let r0 = &image.data[y0 * image.stride..];
        let r1 = &image.data[y1 * image.stride..];
        for (i, &(x0, x1, wx0, wx1)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top = f32::from(r0[3 * x0 + c]) * wx0 + f32::from(r0[3 * x1 + c]) * wx1;
                let bot = f32::from(r1[3 * x0 + c]) * wx0 + f32::from(r1[3 * x1 + c]) * wx1;
                let v = top * wy0 + bot * wy1;
                out[c * plane + j * n + i] = (v / 255.0 - mean[c]) / std[c];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_of_a_box_and_its_mappings() {
        let w = CropWindow::from_box([100.0, 50.0, 80.0, 40.0], 1.25, 640, 480).unwrap();
        assert_eq!(w.side_px, 100.0);
        assert_eq!(w.origin_px, Point2::new(90.0, 20.0));
        // Input pixel 0's centre is half an input pixel (100/128/2 px) inside the corner.
        let p = w.grid_to_image(Point2::new(0.0, 0.0), 128);
        assert!((p.x - (90.0 + 0.5 * 100.0 / 128.0)).abs() < 1e-12);
        // The box centre maps to the grid centre, (n − 1)/2.
        let g = w.image_to_grid(Point2::new(140.0, 70.0), 32);
        assert!((g.x - 15.5).abs() < 1e-12 && (g.y - 15.5).abs() < 1e-12);
        let back = w.grid_to_image(g, 32);
        assert!((back - Point2::new(140.0, 70.0)).norm() < 1e-12);
    }

    #[test]
    fn bad_boxes() {
        assert!(matches!(
            CropWindow::from_box([10.0, 10.0, 0.0, 0.0], 1.25, 640, 480),
            Err(CropError::EmptyBox { .. })
        ));
        assert!(matches!(
            CropWindow::from_box([f64::NAN, 10.0, 5.0, 5.0], 1.25, 640, 480),
            Err(CropError::EmptyBox { .. })
        ));
        assert!(matches!(
            CropWindow::from_box([700.0, 10.0, 50.0, 50.0], 1.25, 640, 480),
            Err(CropError::OffImage { .. })
        ));
        assert!(matches!(
            CropWindow::from_box([-100.0, 10.0, 50.0, 50.0], 1.25, 640, 480),
            Err(CropError::OffImage { .. })
        ));
    }

    #[test]
    fn identity_resampling_reproduces_pixels_and_zero_border() {
        // A 4×4 image cropped with side 4 at origin (−0.5, −0.5) samples pixel centres exactly.
        let data: Vec<u8> = (0..48).map(|v| (v * 5) as u8).collect();
        let img = RgbView {
            width: 4,
            height: 4,
            stride: 12,
            data: &data,
        };
        img.check().unwrap();
        let win = CropWindow {
            origin_px: Point2::new(-0.5, -0.5),
            side_px: 4.0,
        };
        let mut out = vec![0.0f32; 48];
        resample_normalised(&img, &win, 4, [0.0; 3], [1.0 / 255.0; 3], &mut out);
        for j in 0..4 {
            for i in 0..4 {
                for c in 0..3 {
                    let expect = f32::from(data[j * 12 + i * 3 + c]);
                    assert!((out[c * 16 + j * 4 + i] - expect).abs() < 1e-3);
                }
            }
        }
        // Shifted half a pixel left of the image: the first column blends with the zero border.
        let win = CropWindow {
            origin_px: Point2::new(-1.0, -0.5),
            side_px: 4.0,
        };
        resample_normalised(&img, &win, 4, [0.0; 3], [1.0 / 255.0; 3], &mut out);
        assert!((out[0] - 0.5 * f32::from(data[0])).abs() < 1e-3);
    }
}
