//! Heatmap decoding: argmax, then per axis a parabola through the log of the peak and its two
//! neighbours (exact for a sampled Gaussian), offset clamped to ±0.5 cell and skipped at the
//! border; confidence = the peak value. Identical to `train/geometry.py::decode_heatmaps`.

use nalgebra::Point2;

/// The decoded peak of one heatmap channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Continuous heatmap position (hx, hy), cell centres at integers.
    pub position: Point2<f64>,
    /// Peak value (the keypoint's confidence s).
    pub value: f32,
}

#[inline]
fn log_offset(lm: f32, c: f32, lp: f32) -> f64 {
    let eps = 1e-10f64;
    let (lm, c, lp) = (
        f64::from(lm).max(eps).ln(),
        f64::from(c).max(eps).ln(),
        f64::from(lp).max(eps).ln(),
    );
    let den = lm - 2.0 * c + lp;
    if den < 0.0 {
        (0.5 * (lm - lp) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// Decodes one `height × width` channel (row-major).
pub fn decode_channel(hm: &[f32], width: usize, height: usize) -> Peak {
    let mut best = 0;
    for (i, &v) in hm.iter().enumerate().take(width * height) {
        // First maximum wins, as numpy's argmax.
        if v > hm[best] {
            best = i;
        }
    }
    let (iy, ix) = (best / width, best % width);
    let peak = hm[best];
    let dx = if ix > 0 && ix + 1 < width {
        log_offset(hm[best - 1], peak, hm[best + 1])
    } else {
        0.0
    };
    let dy = if iy > 0 && iy + 1 < height {
        log_offset(hm[best - width], peak, hm[best + width])
    } else {
        0.0
    };
    Peak {
        position: Point2::new(ix as f64 + dx, iy as f64 + dy),
        value: peak,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn gaussian(m: usize, cx: f64, cy: f64, sigma: f64) -> Vec<f32> {
        let mut hm = vec![0.0f32; m * m];
        for y in 0..m {
            for x in 0..m {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                hm[y * m + x] = (-0.5 * d2 / (sigma * sigma)).exp() as f32;
            }
        }
        hm
    }

    #[test]
    fn border_peak_is_not_refined() {
        let hm = gaussian(8, 0.3, 7.0, 1.0);
        let p = decode_channel(&hm, 8, 8);
        assert_eq!(p.position.x, 0.0);
        assert_eq!(p.position.y, 7.0);
    }

    proptest! {
        /// A synthetic Gaussian at a known sub-pixel position is recovered to ≤ 0.0025 cell, i.e.
        /// ≤ 0.05 image px even for a crop as wide as a 640 px image on 32 cells (the
        /// refinement is exact for a sampled Gaussian up to f32 rounding).
        #[test]
        fn recovers_subpixel_gaussian(cx in 1.0f64..30.0, cy in 1.0f64..30.0, sigma in 1.0f64..2.0) {
            let hm = gaussian(32, cx, cy, sigma);
            let p = decode_channel(&hm, 32, 32);
            prop_assert!((p.position.x - cx).abs() <= 0.0025 && (p.position.y - cy).abs() <= 0.0025,
                "({cx}, {cy}) → {:?}", p.position);
            prop_assert!(p.value > 0.6);
        }
    }
}
