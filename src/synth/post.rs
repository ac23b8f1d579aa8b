//! Camera effects on the rendered colour image: background behind the table, motion blur,
//! per-channel gain and Gaussian sensor noise. Ground truth is not touched (blur is centred
//! on the exposure midpoint, as the GT pose is).

use image::RgbImage;
use rand::RngCore;
use rand_pcg::Pcg64;

/// Replaces pixels where nothing was rendered (`depth_mm == 0`) with the background.
pub fn composite_background(color: &mut RgbImage, depth_mm: &[f32], background: &RgbImage) {
    let (w, h) = color.dimensions();
    debug_assert_eq!(background.dimensions(), (w, h));
    let dst = color.as_mut();
    let src = background.as_raw();
    for (i, &d) in depth_mm.iter().enumerate() {
        if d <= 0.0 {
            dst[3 * i..3 * i + 3].copy_from_slice(&src[3 * i..3 * i + 3]);
        }
    }
}

/// Linear motion blur: the mean of `taps` samples along the segment (dx, dy) px centred on each
/// pixel (nearest-pixel sampling, clamped at the border).
pub fn motion_blur(img: &RgbImage, dx: f32, dy: f32) -> RgbImage {
    let (w, h) = img.dimensions();
    let len = (dx * dx + dy * dy).sqrt();
    let taps = (len.ceil() as usize + 1).clamp(2, 32);
    let offsets: Vec<(i32, i32)> = (0..taps)
        .map(|k| {
            let t = k as f32 / (taps - 1) as f32 - 0.5;
            ((t * dx).round() as i32, (t * dy).round() as i32)
        })
        .collect();
    let src = img.as_raw();
    let mut out = vec![0u8; src.len()];
    let inv = 1.0 / taps as f32;
    for v in 0..h as i32 {
        for u in 0..w as i32 {
            let mut acc = [0u32; 3];
            for &(ox, oy) in &offsets {
                let x = (u + ox).clamp(0, w as i32 - 1) as usize;
                let y = (v + oy).clamp(0, h as i32 - 1) as usize;
                let i = 3 * (y * w as usize + x);
                acc[0] += u32::from(src[i]);
                acc[1] += u32::from(src[i + 1]);
                acc[2] += u32::from(src[i + 2]);
            }
            let o = 3 * (v as usize * w as usize + u as usize);
            for c in 0..3 {
                out[o + c] = (acc[c] as f32 * inv + 0.5) as u8;
            }
        }
    }
    RgbImage::from_raw(w, h, out).unwrap_or_else(|| img.clone())
}

/// Multiplies each channel by `gain` and adds zero-mean noise of standard deviation `sigma`
/// (grey levels). The noise is Irwin–Hall (sum of four uniform bytes, rescaled to unit
/// variance): indistinguishable from Gaussian at 8 bits and ~10× cheaper to draw.
pub fn gain_and_noise(img: &mut RgbImage, gain: [f32; 3], sigma: f32, rng: &mut Pcg64) {
    // Sum of 4 uniform bytes: mean 510, variance 4 · (256² − 1) / 12.
    let scale = sigma / (4.0f32 * (65535.0 / 12.0)).sqrt();
    let data = img.as_mut();
    let mut chunks = data.chunks_exact_mut(6);
    for px in &mut chunks {
        let mut bytes = [0u8; 24];
        for k in 0..3 {
            bytes[8 * k..8 * k + 8].copy_from_slice(&rng.next_u64().to_le_bytes());
        }
        for c in 0..6 {
            let b = &bytes[4 * c..4 * c + 4];
            let sum = u32::from(b[0]) + u32::from(b[1]) + u32::from(b[2]) + u32::from(b[3]);
            let n = (sum as f32 - 510.0) * scale;
            let v = f32::from(px[c]) * gain[c % 3] + n;
            px[c] = v.clamp(0.0, 255.0).round() as u8;
        }
    }
    for (c, p) in chunks.into_remainder().iter_mut().enumerate() {
        let v = f32::from(*p) * gain[c % 3];
        *p = v.clamp(0.0, 255.0).round() as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noise_has_the_requested_spread_and_no_bias() {
        let mut img = RgbImage::from_pixel(200, 100, image::Rgb([128, 128, 128]));
        gain_and_noise(&mut img, [1.0; 3], 4.0, &mut Pcg64::seed_from_u64(1));
        let vals: Vec<f64> = img.as_raw().iter().map(|&v| f64::from(v)).collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        assert!((mean - 128.0).abs() < 0.1, "{mean}");
        assert!((sd - 4.0).abs() < 0.2, "{sd}");
    }

    #[test]
    fn blur_keeps_flat_images_and_spreads_edges() {
        let flat = RgbImage::from_pixel(20, 10, image::Rgb([50, 60, 70]));
        assert_eq!(motion_blur(&flat, 6.0, 2.0), flat);
        let mut edge = RgbImage::new(20, 1);
        for x in 10..20 {
            edge.put_pixel(x, 0, image::Rgb([255, 255, 255]));
        }
        let b = motion_blur(&edge, 8.0, 0.0);
        assert!(b.get_pixel(8, 0)[0] > 0 && b.get_pixel(11, 0)[0] < 255);
    }
}
