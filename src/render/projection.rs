//! The exact pinhole projection from K into wgpu clip space.
//!
//! A camera-frame point (x, y, z) (OpenCV: x right, y down, z forward) lands at the pixel
//! `u = (fx·x + s·y)/z + cx`, `v = fy·y/z + cy`, where pixel (0, 0)'s **centre** is at (0, 0)
//! (OpenCV / BOP). wgpu rasterises a pixel whose centre sits at framebuffer coordinates
//! (u + 0.5, v + 0.5), with NDC x = −1 at the left edge and NDC y = +1 at the **top** edge, so
//!
//! `ndc_x = 2(u + 0.5)/W − 1`, `ndc_y = 1 − 2(v + 0.5)/H`, `ndc_z = f(z − n) / (z(f − n))`,
//!
//! with clip w = z. Forgetting the half pixel shifts the image by 0.5 px; forgetting the y flip
//! mirrors it. Both are pinned by the renderer's analytic tests (`tests/render.rs`).

use crate::camera::Intrinsics;

/// Column-major 4×4 matrix (`m[column][row]`), the layout WGSL's `mat4x4<f32>` expects.
pub type Mat4 = [[f32; 4]; 4];

/// Camera → clip matrix for a `width × height` image with intrinsics `k`, depth range
/// `near_mm..far_mm` (mapped to NDC z 0..1). `offset_px` shifts the image origin: the
/// projection then renders the sub-window whose top-left pixel is `offset_px` of the full image
/// (used for the bbox-cropped silhouettes); pass `[0.0, 0.0]` for the full image.
pub fn projection(
    k: &Intrinsics,
    width: u32,
    height: u32,
    offset_px: [f64; 2],
    near_mm: f32,
    far_mm: f32,
) -> Mat4 {
    let (w, h) = (width as f64, height as f64);
    let cx = k.cx - offset_px[0];
    let cy = k.cy - offset_px[1];
    // Rows of the clip matrix acting on (x, y, z, 1).
    let r0 = [
        2.0 * k.fx / w,
        2.0 * k.skew / w,
        2.0 * (cx + 0.5) / w - 1.0,
        0.0,
    ];
    let r1 = [0.0, -2.0 * k.fy / h, 1.0 - 2.0 * (cy + 0.5) / h, 0.0];
    let (n, f) = (near_mm as f64, far_mm as f64);
    let r2 = [0.0, 0.0, f / (f - n), -f * n / (f - n)];
    let r3 = [0.0, 0.0, 1.0, 0.0];
    let rows = [r0, r1, r2, r3];
    let mut m = [[0.0f32; 4]; 4];
    for (c, col) in m.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = rows[r][c] as f32;
        }
    }
    m
}

/// Applies a column-major matrix to a point (x, y, z, 1).
pub fn apply(m: &Mat4, p: [f64; 3]) -> [f64; 4] {
    let mut out = [0.0f64; 4];
    for (r, o) in out.iter_mut().enumerate() {
        *o = m[0][r] as f64 * p[0] + m[1][r] as f64 * p[1] + m[2][r] as f64 * p[2] + m[3][r] as f64;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn pixel_centres_map_to_ndc_with_half_pixel_and_y_flip() {
        let k = Intrinsics {
            fx: 572.4,
            fy: 573.6,
            cx: 325.3,
            cy: 242.0,
            skew: 0.7,
        };
        let m = projection(&k, 640, 480, [0.0, 0.0], 10.0, 5000.0);
        for p in [
            [10.0, -20.0, 700.0],
            [-150.0, 90.0, 1200.0],
            [0.0, 0.0, 10.0],
        ] {
            let px = k.project(&Vector3::new(p[0], p[1], p[2])).unwrap();
            let c = apply(&m, p);
            let (nx, ny) = (c[0] / c[3], c[1] / c[3]);
            assert!((nx - (2.0 * (px.x + 0.5) / 640.0 - 1.0)).abs() < 1e-5);
            assert!((ny - (1.0 - 2.0 * (px.y + 0.5) / 480.0)).abs() < 1e-5);
            assert!((c[3] - p[2]).abs() < 1e-3);
        }
        let near = apply(&m, [0.0, 0.0, 10.0]);
        let far = apply(&m, [0.0, 0.0, 5000.0]);
        assert!((near[2] / near[3]).abs() < 1e-5);
        assert!((far[2] / far[3] - 1.0).abs() < 1e-5);
    }

    #[test]
    fn offset_window_matches_full_image_pixels() {
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            skew: 0.0,
        };
        let m = projection(&k, 100, 50, [200.0, 300.0], 10.0, 5000.0);
        let p = [30.0, 40.0, 600.0];
        let px = k.project(&Vector3::new(p[0], p[1], p[2])).unwrap();
        let c = apply(&m, p);
        let u_local = ((c[0] / c[3]) + 1.0) / 2.0 * 100.0 - 0.5;
        let v_local = (1.0 - c[1] / c[3]) / 2.0 * 50.0 - 0.5;
        assert!((u_local + 200.0 - px.x).abs() < 1e-3);
        assert!((v_local + 300.0 - px.y).abs() < 1e-3);
    }
}
