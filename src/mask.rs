//! Binary object masks and the paper's mask consistency (Meta Pose-Full, §3.3): the
//! one-directional Chamfer distance from the observed mask's boundary to the rendered mask's
//! boundary, and the share of observed boundary points within δ of the rendered boundary.
//!
//! Masks are windows of the image: `width × height` pixels, row-major, whose top-left pixel is
//! image pixel `(x0, y0)` (OpenCV convention: pixel centres at integer coordinates), so masks
//! from different sources compare in image pixels.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

/// The paper's coverage radius δ, px.
pub const COVERAGE_DELTA_PX: f64 = 2.0;

/// A binary mask over a window of the image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Image column of the window's first column, px.
    pub x0: i64,
    /// Image row of the window's first row, px.
    pub y0: i64,
    /// Window width, px.
    pub width: usize,
    /// Window height, px.
    pub height: usize,
    /// `width × height` flags, row-major; `true` = object.
    pub data: Vec<bool>,
}

impl Mask {
    /// An empty (all background) mask over a window.
    pub fn empty(x0: i64, y0: i64, width: usize, height: usize) -> Self {
        Self {
            x0,
            y0,
            width,
            height,
            data: vec![false; width * height],
        }
    }

    /// The flag of window pixel (col, row); `false` outside the window.
    pub fn at(&self, col: i64, row: i64) -> bool {
        col >= 0
            && row >= 0
            && (col as usize) < self.width
            && (row as usize) < self.height
            && self.data[row as usize * self.width + col as usize]
    }

    /// Object pixels.
    pub fn area(&self) -> usize {
        self.data.iter().filter(|&&b| b).count()
    }

    /// Boundary pixels (object pixels with a 4-neighbour that is background or outside the
    /// window), as image coordinates, px, in row-major order.
    pub fn boundary(&self) -> Vec<Point2<f64>> {
        let mut out = Vec::new();
        for row in 0..self.height as i64 {
            for col in 0..self.width as i64 {
                if self.at(col, row)
                    && !(self.at(col - 1, row)
                        && self.at(col + 1, row)
                        && self.at(col, row - 1)
                        && self.at(col, row + 1))
                {
                    out.push(Point2::new((self.x0 + col) as f64, (self.y0 + row) as f64));
                }
            }
        }
        out
    }
}

/// An instance label image from an external segmenter, aligned with the camera image: pixel
/// value `v > 0` belongs to detection `v − 1` of the detection array with the same stamp, 0 is
/// background. Row-major, `width × height`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelImage {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Labels, row-major.
    pub data: Vec<u16>,
}

impl LabelImage {
    /// The label of detection `index` (its position in the detection array): `index + 1`
    /// (0 is background; indices past `u16::MAX − 1` share the last label).
    pub fn label_of(index: usize) -> u16 {
        u16::try_from(index + 1).unwrap_or(u16::MAX)
    }

    /// The mask of label `value` over the image window of columns `[x0, x0 + width)` and rows
    /// `[y0, y0 + height)` (clipped reads: outside the label image is background).
    pub fn mask(&self, value: u16, x0: i64, y0: i64, width: usize, height: usize) -> Mask {
        let mut m = Mask::empty(x0, y0, width, height);
        for row in 0..height {
            let v = y0 + row as i64;
            if v < 0 || v >= self.height as i64 {
                continue;
            }
            for col in 0..width {
                let u = x0 + col as i64;
                if u >= 0 && u < self.width as i64 {
                    m.data[row * width + col] =
                        self.data[v as usize * self.width + u as usize] == value;
                }
            }
        }
        m
    }
}

/// Where an observed mask came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskSource {
    /// The keypoint network's mask head.
    #[default]
    Head,
    /// An external segmenter's label image.
    Segmenter,
}

/// Mask consistency of one detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MaskConsistency {
    /// Mean distance from each observed boundary point to the nearest rendered boundary
    /// point, px (one-directional Chamfer distance; not yet scaled by t_z).
    pub chamfer_px: f64,
    /// Share of observed boundary points within [`COVERAGE_DELTA_PX`] of the rendered boundary.
    pub coverage: f64,
    /// Observed boundary points.
    pub boundary_points: usize,
    /// Where the observed mask came from.
    #[serde(default)]
    pub source: MaskSource,
}

/// Compares an observed mask with the rendered one. An empty observed mask has nothing to
/// explain (Chamfer 0, coverage 1 would hide a miss, so it reports the distance as the window
/// diagonal and coverage 0, like an empty render); an empty render with a non-empty observation
/// is as far as the window allows.
pub fn consistency(observed: &Mask, rendered: &Mask, delta_px: f64) -> MaskConsistency {
    let obs = observed.boundary();
    let ren = rendered.boundary();
    if obs.is_empty() || ren.is_empty() {
        let diag = ((observed.width.pow(2) + observed.height.pow(2)) as f64).sqrt();
        return MaskConsistency {
            chamfer_px: diag.max(1.0),
            coverage: 0.0,
            boundary_points: obs.len(),
            source: MaskSource::Head,
        };
    }
    let mut sum = 0.0;
    let mut near = 0usize;
    for p in &obs {
        let d2 = ren
            .iter()
            .map(|q| (p - q).norm_squared())
            .fold(f64::INFINITY, f64::min);
        let d = d2.sqrt();
        sum += d;
        if d <= delta_px {
            near += 1;
        }
    }
    MaskConsistency {
        chamfer_px: sum / obs.len() as f64,
        coverage: near as f64 / obs.len() as f64,
        boundary_points: obs.len(),
        source: MaskSource::Head,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(x0: i64, y0: i64, n: usize, cx: f64, cy: f64, r: f64) -> Mask {
        let mut m = Mask::empty(x0, y0, n, n);
        for row in 0..n {
            for col in 0..n {
                let (u, v) = ((x0 + col as i64) as f64, (y0 + row as i64) as f64);
                m.data[row * n + col] = (u - cx).powi(2) + (v - cy).powi(2) <= r * r;
            }
        }
        m
    }

    fn square(x0: i64, y0: i64, n: usize, lo: usize, hi: usize) -> Mask {
        let mut m = Mask::empty(x0, y0, n, n);
        for row in lo..hi {
            for col in lo..hi {
                m.data[row * n + col] = true;
            }
        }
        m
    }

    #[test]
    fn detection_labels_start_at_one() {
        assert_eq!(LabelImage::label_of(0), 1);
        assert_eq!(LabelImage::label_of(65_534), u16::MAX);
        assert_eq!(LabelImage::label_of(70_000), u16::MAX);
    }

    #[test]
    fn boundary_of_a_square_is_its_ring() {
        let m = square(100, 50, 10, 2, 6); // 4 × 4 square
        let b = m.boundary();
        assert_eq!(b.len(), 12);
        assert_eq!(b[0], Point2::new(102.0, 52.0));
        assert_eq!(m.area(), 16);
        // A mask touching the window edge has its boundary there.
        assert_eq!(square(0, 0, 3, 0, 3).boundary().len(), 8);
    }

    #[test]
    fn identical_masks_give_zero_and_full_coverage() {
        let m = disc(10, 20, 40, 30.0, 40.0, 12.0);
        let c = consistency(&m, &m, COVERAGE_DELTA_PX);
        assert_eq!((c.chamfer_px, c.coverage), (0.0, 1.0));
        assert_eq!(c.boundary_points, m.boundary().len());
    }

    fn bar(col: usize, height: usize) -> Mask {
        let mut m = Mask::empty(5, 7, 20, height);
        for row in 0..height {
            m.data[row * 20 + col] = true;
        }
        m
    }

    #[test]
    fn a_shifted_mask_gives_the_shift() {
        // One-pixel bars: every pixel is boundary and its nearest rendered pixel is the one
        // `shift` columns away in the same row.
        for (shift, coverage) in [(0usize, 1.0), (1, 1.0), (2, 1.0), (3, 0.0), (7, 0.0)] {
            let c = consistency(&bar(4 + shift, 30), &bar(4, 30), COVERAGE_DELTA_PX);
            assert_eq!(c.chamfer_px, shift as f64, "shift {shift}");
            assert_eq!((c.coverage, c.boundary_points), (coverage, 30));
        }
        // Discs of radius 20 shifted by 5 px: the boundary distance averages 2·5/π ≈ 3.2 px
        // (pixelisation moves it by well under a pixel); half the boundary lies within 2 px.
        let a = disc(0, 0, 80, 40.0, 40.0, 20.0);
        let b = disc(0, 0, 80, 45.0, 40.0, 20.0);
        let c = consistency(&b, &a, COVERAGE_DELTA_PX);
        assert!(
            (c.chamfer_px - 10.0 / std::f64::consts::PI).abs() < 0.6,
            "{c:?}"
        );
        assert!(c.coverage > 0.2 && c.coverage < 0.6, "{c:?}");
    }

    #[test]
    fn label_images_give_one_detections_mask() {
        // 4 × 3 labels: detection 0 (label 1) in the left column, detection 1 (label 2) right.
        let labels = LabelImage {
            width: 4,
            height: 3,
            data: vec![1, 0, 0, 2, 1, 0, 2, 2, 1, 0, 0, 2],
        };
        let m = labels.mask(2, 2, 0, 3, 3);
        assert_eq!((m.x0, m.width), (2, 3));
        assert_eq!(
            m.data,
            [false, true, false, true, true, false, false, true, false]
        );
        // Outside the label image is background.
        assert_eq!(
            labels.mask(1, -1, -1, 2, 2).data,
            [false, false, false, true]
        );
    }

    #[test]
    fn empty_masks_are_maximally_inconsistent() {
        let m = square(0, 0, 30, 5, 20);
        let e = Mask::empty(0, 0, 30, 40);
        let c = consistency(&m, &e, COVERAGE_DELTA_PX);
        assert_eq!(c.coverage, 0.0);
        assert_eq!(c.chamfer_px, (30.0f64 * 30.0 + 30.0 * 30.0).sqrt());
        let c = consistency(&e, &m, COVERAGE_DELTA_PX);
        assert_eq!((c.coverage, c.boundary_points), (0.0, 0));
    }
}
