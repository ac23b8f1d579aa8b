//! Heatmap decoding (the card's [`Decoding`]): argmax, then per axis a parabola through the log
//! of the peak and its two neighbours (exact for a sampled Gaussian), offset clamped to ±0.5
//! cell and skipped at the border; optionally on a DARK-modulated (Gaussian-blurred) copy of the
//! channel; or the argmax cell plus an offset head's vector there. Confidence = the raw
//! channel's peak value. Identical to `train/geometry.py::decode_heatmaps` /
//! `decode_heatmaps_modulated` / `decode_heatmaps_offsets`.

use nalgebra::Point2;

use super::card::Decoding;

/// The decoded peak of one heatmap channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Continuous heatmap position (hx, hy), cell centres at integers.
    pub position: Point2<f64>,
    /// Peak value (the keypoint's confidence s).
    pub value: f32,
}

#[inline]
fn log_offset(lm: f64, c: f64, lp: f64) -> f64 {
    let eps = 1e-10f64;
    let (lm, c, lp) = (lm.max(eps).ln(), c.max(eps).ln(), lp.max(eps).ln());
    let den = lm - 2.0 * c + lp;
    if den < 0.0 {
        (0.5 * (lm - lp) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// The first maximum of `at(0..n)` (numpy's argmax) and its value.
fn argmax(at: impl Fn(usize) -> f64, n: usize) -> (usize, f64) {
    let mut best = 0;
    let mut top = at(0);
    for i in 1..n {
        let v = at(i);
        if v > top {
            best = i;
            top = v;
        }
    }
    (best, top)
}

/// Argmax and the per-axis log-parabola on `at(i)`, the value of row-major cell `i`.
fn log_parabola(at: impl Fn(usize) -> f64, width: usize, height: usize) -> (Point2<f64>, f64) {
    let (best, top) = argmax(&at, width * height);
    let (iy, ix) = (best / width, best % width);
    let dx = if ix > 0 && ix + 1 < width {
        log_offset(at(best - 1), top, at(best + 1))
    } else {
        0.0
    };
    let dy = if iy > 0 && iy + 1 < height {
        log_offset(at(best - width), top, at(best + width))
    } else {
        0.0
    };
    (Point2::new(ix as f64 + dx, iy as f64 + dy), top)
}

/// Decodes one `height × width` channel (row-major) by the per-axis log-parabola.
pub fn decode_channel(hm: &[f32], width: usize, height: usize) -> Peak {
    let (position, top) = log_parabola(|i| f64::from(hm[i]), width, height);
    Peak {
        position,
        value: top as f32,
    }
}

/// Reusable buffers of [`Decoder`] (one channel's blur), so that decoding allocates nothing
/// per keypoint.
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    rule: Decoding,
    kernel: Vec<f64>,
    rows: Vec<f64>,
    blurred: Vec<f64>,
}

impl Decoder {
    /// A decoder for the card's rule.
    pub fn new(rule: Decoding) -> Self {
        let kernel = match rule {
            Decoding::LogParabola | Decoding::Offsets { .. } => Vec::new(),
            Decoding::ModulatedLogParabola { sigma_cells } => gaussian_kernel(sigma_cells),
        };
        Self {
            rule,
            kernel,
            rows: Vec::new(),
            blurred: Vec::new(),
        }
    }

    /// Decodes one `height × width` channel (row-major) by the decoder's rule; the
    /// [`Decoding::Offsets`] rule, which needs the offset channels, takes
    /// [`Decoder::decode_with_offsets`] (here it falls back to the log-parabola).
    pub fn decode(&mut self, hm: &[f32], width: usize, height: usize) -> Peak {
        match self.rule {
            Decoding::LogParabola | Decoding::Offsets { .. } => decode_channel(hm, width, height),
            Decoding::ModulatedLogParabola { .. } => {
                let raw_max = hm[..width * height]
                    .iter()
                    .fold(f32::NEG_INFINITY, |a, &b| a.max(b));
                self.modulate(hm, width, height, f64::from(raw_max));
                let blurred = &self.blurred;
                let (position, _) = log_parabola(|i| blurred[i], width, height);
                Peak {
                    position,
                    value: raw_max,
                }
            }
        }
    }

    /// Decodes one channel with the offset head's two channels for the same keypoint (`dx`,
    /// `dy`: row-major, the heatmap's grid, heatmap cells): by [`Decoding::Offsets`] the
    /// argmax cell plus the clamped offset there; any other rule ignores the offsets.
    pub fn decode_with_offsets(
        &mut self,
        hm: &[f32],
        dx: &[f32],
        dy: &[f32],
        width: usize,
        height: usize,
    ) -> Peak {
        let Decoding::Offsets { radius_cells: r } = self.rule else {
            return self.decode(hm, width, height);
        };
        let (best, top) = argmax(|i| f64::from(hm[i]), width * height);
        let (iy, ix) = (best / width, best % width);
        Peak {
            position: Point2::new(
                ix as f64 + f64::from(dx[best]).clamp(-r, r),
                iy as f64 + f64::from(dy[best]).clamp(-r, r),
            ),
            value: top as f32,
        }
    }

    /// DARK's modulation into `self.blurred`: negative values to 0, separable Gaussian blur with
    /// a zero border (along rows, then columns), rescaled so that its maximum is `raw_max` (all
    /// zeros stay zeros).
    fn modulate(&mut self, hm: &[f32], width: usize, height: usize, raw_max: f64) {
        let k = &self.kernel;
        blur_pass(
            k,
            |i| f64::from(hm[i]).max(0.0),
            &mut self.rows,
            width,
            height,
            1,
        );
        let rows = &self.rows;
        blur_pass(k, |i| rows[i], &mut self.blurred, width, height, width);
        let top = self.blurred.iter().fold(0.0f64, |a, &b| a.max(b));
        let scale = if top > 0.0 {
            raw_max.max(0.0) / top
        } else {
            0.0
        };
        for v in &mut self.blurred {
            *v *= scale;
        }
    }
}

/// One pass of a separable blur over a `height × width` row-major grid into `dst`: `stride` 1
/// along rows, `width` along columns; taps outside the grid read 0.
fn blur_pass(
    kernel: &[f64],
    at: impl Fn(usize) -> f64,
    dst: &mut Vec<f64>,
    width: usize,
    height: usize,
    stride: usize,
) {
    let r = kernel.len() / 2;
    let len = if stride == 1 { width } else { height };
    dst.clear();
    dst.resize(width * height, 0.0);
    for (i, out) in dst.iter_mut().enumerate() {
        let pos = if stride == 1 { i % width } else { i / width };
        let mut acc = 0.0;
        for (t, &w) in kernel.iter().enumerate() {
            let c = pos + t;
            if c >= r && c - r < len {
                acc += w * at(i + (c - r) * stride - pos * stride);
            }
        }
        *out = acc;
    }
}

/// Normalised Gaussian taps of radius ⌈3σ⌉ (σ in cells).
fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let r = (3.0 * sigma).ceil() as i64;
    let taps: Vec<f64> = (-r..=r)
        .map(|x| (-0.5 * (x as f64 / sigma).powi(2)).exp())
        .collect();
    let sum: f64 = taps.iter().sum();
    taps.into_iter().map(|t| t / sum).collect()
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

    #[test]
    fn modulated_rule_keeps_the_raw_peak_and_finds_the_stronger_blob() {
        // A narrow spike (one cell, value 1.0) beside a broad blob (peak 0.9): the raw argmax is
        // the spike; after the blur the blob's mass wins. The confidence stays the raw maximum.
        let mut hm = gaussian(32, 20.3, 10.6, 1.5);
        for v in &mut hm {
            *v *= 0.9;
        }
        hm[5 * 32 + 5] = 1.0;
        let plain = decode_channel(&hm, 32, 32);
        assert_eq!((plain.position.x, plain.position.y), (5.0, 5.0));
        let mut d = Decoder::new(Decoding::ModulatedLogParabola { sigma_cells: 1.25 });
        let p = d.decode(&hm, 32, 32);
        assert_eq!(p.value, 1.0);
        assert!(
            (p.position.x - 20.3).abs() < 0.01 && (p.position.y - 10.6).abs() < 0.01,
            "{p:?}"
        );
        // The plain rule through a Decoder is decode_channel.
        assert_eq!(
            Decoder::new(Decoding::LogParabola).decode(&hm, 32, 32),
            plain
        );
        // An all-zero channel decodes to cell 0 with confidence 0 (no NaN).
        let z = d.decode(&vec![0.0; 1024], 32, 32);
        assert_eq!((z.position.x, z.position.y, z.value), (0.0, 0.0, 0.0));
    }

    #[test]
    fn offset_rule_adds_the_clamped_offset_at_the_argmax_cell() {
        // Peak at cell (10, 8); the offset head says (0.3, -0.2) there and 5.0 elsewhere.
        let hm = gaussian(32, 10.0, 8.0, 1.25);
        let (mut dx, mut dy) = (vec![5.0f32; 1024], vec![5.0f32; 1024]);
        dx[8 * 32 + 10] = 0.3;
        dy[8 * 32 + 10] = -0.2;
        let mut d = Decoder::new(Decoding::Offsets { radius_cells: 2.0 });
        let p = d.decode_with_offsets(&hm, &dx, &dy, 32, 32);
        assert_eq!(p.value, 1.0);
        assert_eq!(
            (p.position.x, p.position.y),
            (10.0 + f64::from(0.3f32), 8.0 + f64::from(-0.2f32))
        );
        // A wild offset is clamped to the radius the head was trained on.
        dx[8 * 32 + 10] = -9.0;
        let p = d.decode_with_offsets(&hm, &dx, &dy, 32, 32);
        assert_eq!(p.position.x, 8.0);
        // Other rules ignore the offsets.
        let plain = decode_channel(&hm, 32, 32);
        assert_eq!(
            Decoder::new(Decoding::LogParabola).decode_with_offsets(&hm, &dx, &dy, 32, 32),
            plain
        );
    }

    proptest! {
        /// The modulated rule recovers a Gaussian's sub-cell centre too (the blur of a sampled
        /// Gaussian is a Gaussian up to the kernel's truncation at 3σ), away from the border.
        #[test]
        fn modulated_rule_recovers_subpixel_gaussian(cx in 4.0f64..27.0, cy in 4.0f64..27.0, sigma in 1.0f64..2.0) {
            let hm = gaussian(32, cx, cy, sigma);
            let p = Decoder::new(Decoding::ModulatedLogParabola { sigma_cells: 1.25 }).decode(&hm, 32, 32);
            prop_assert!((p.position.x - cx).abs() <= 0.01 && (p.position.y - cy).abs() <= 0.01,
                "({cx}, {cy}) → {:?}", p.position);
        }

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
