//! Levenberg–Marquardt refinement of a pose on SE(3), minimising the (weighted) squared
//! reprojection error in pixels.
//!
//! Parametrisation: a left-multiplicative rotation update `R ← exp([ω]×) R` and an additive
//! translation update `t ← t + δ`, so the Jacobian of a camera-frame point `p = R x + t` is
//! `∂p/∂ω = −[R x]×`, `∂p/∂δ = I`; the rotation stays orthonormal to rounding.

use nalgebra::{Matrix2x3, Matrix3, Matrix6, Rotation3, Vector2, Vector3, Vector6};

use crate::camera::Intrinsics;

/// Stopping rules of the refinement.
#[derive(Debug, Clone, Copy)]
pub struct LmSettings {
    /// Maximum number of accepted or rejected steps.
    pub max_iterations: usize,
    /// Stop when the step's rotation (rad) and translation (relative to ‖t‖) are below this.
    pub step_tolerance: f64,
}

impl Default for LmSettings {
    fn default() -> Self {
        Self {
            max_iterations: 20,
            step_tolerance: 1e-10,
        }
    }
}

/// One correspondence as the refinement sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Correspondence {
    /// Model point, mm.
    pub x_mm: Vector3<f64>,
    /// Observed pixel (undistorted), px.
    pub uv_px: Vector2<f64>,
    /// Weight of the squared residual (≥ 0).
    pub weight: f64,
}

/// Residual in pixels of one correspondence under (R, t), or `None` if behind the camera.
#[inline]
pub(crate) fn residual_px(
    k: &Intrinsics,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    c: &Correspondence,
) -> Option<Vector2<f64>> {
    let p = r * c.x_mm + t;
    if !(p.z > 0.0) {
        return None;
    }
    let iz = 1.0 / p.z;
    let (xn, yn) = (p.x * iz, p.y * iz);
    Some(Vector2::new(
        k.fx * xn + k.skew * yn + k.cx - c.uv_px.x,
        k.fy * yn + k.cy - c.uv_px.y,
    ))
}

/// Weighted sum of squared residuals (px²); infinite if a point is behind the camera.
pub(crate) fn cost(
    k: &Intrinsics,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    cs: &[Correspondence],
) -> f64 {
    let mut sum = 0.0;
    for c in cs {
        match residual_px(k, r, t, c) {
            Some(e) => sum += c.weight * e.norm_squared(),
            None => return f64::INFINITY,
        }
    }
    sum
}

/// Refines (R, t) in place; returns the final cost (weighted px²).
pub(crate) fn refine_pose(
    k: &Intrinsics,
    r: &mut Matrix3<f64>,
    t: &mut Vector3<f64>,
    cs: &[Correspondence],
    settings: &LmSettings,
) -> f64 {
    let mut current = cost(k, r, t, cs);
    if !current.is_finite() {
        return current;
    }
    let mut lambda = 1e-3;
    for _ in 0..settings.max_iterations {
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for c in cs {
            if c.weight == 0.0 {
                continue;
            }
            let rx = *r * c.x_mm;
            let p = rx + *t;
            let iz = 1.0 / p.z;
            let (xn, yn) = (p.x * iz, p.y * iz);
            let e = Vector2::new(
                k.fx * xn + k.skew * yn + k.cx - c.uv_px.x,
                k.fy * yn + k.cy - c.uv_px.y,
            );
            // d(pixel)/d(p): [fx, skew; 0, fy] · [1/z, 0, −x/z²; 0, 1/z, −y/z²].
            let dn = Matrix2x3::new(iz, 0.0, -xn * iz, 0.0, iz, -yn * iz);
            let kk = nalgebra::Matrix2::new(k.fx, k.skew, 0.0, k.fy);
            let dp = kk * dn;
            // d(p)/d(ω) = −[R x]×.
            let skew_rx = Matrix3::new(0.0, -rx.z, rx.y, rx.z, 0.0, -rx.x, -rx.y, rx.x, 0.0);
            let dw = -dp * skew_rx;
            let mut j = nalgebra::Matrix2x6::<f64>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&dw);
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&dp);
            jtj += c.weight * j.transpose() * j;
            jtr += c.weight * j.transpose() * e;
        }
        let mut accepted = false;
        for _ in 0..8 {
            let mut a = jtj;
            for i in 0..6 {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = -chol.solve(&jtr);
            let w = Vector3::new(step[0], step[1], step[2]);
            let dt = Vector3::new(step[3], step[4], step[5]);
            let r_new = Rotation3::new(w).matrix() * *r;
            let t_new = *t + dt;
            let c_new = cost(k, &r_new, &t_new, cs);
            if c_new <= current {
                *r = r_new;
                *t = t_new;
                let small = w.norm() < settings.step_tolerance
                    && dt.norm() < settings.step_tolerance * t.norm().max(1.0);
                let converged = small || (current - c_new) <= 1e-15 * current;
                current = c_new;
                lambda = (lambda * 0.1).max(1e-12);
                accepted = true;
                if converged {
                    return current;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    current
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{axis_angle, rotation_error_deg};

    #[test]
    fn converges_from_a_perturbed_pose() {
        let k = Intrinsics::from_k(&[572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0]).unwrap();
        let r_gt = axis_angle(Vector3::new(1.0, 2.0, -0.5), 1.2);
        let t_gt = Vector3::new(30.0, -20.0, 800.0);
        let pts = [
            Vector3::new(50.0, 0.0, 10.0),
            Vector3::new(-50.0, 20.0, -10.0),
            Vector3::new(0.0, 60.0, 30.0),
            Vector3::new(10.0, -40.0, -40.0),
            Vector3::new(-30.0, -30.0, 50.0),
        ];
        let cs: Vec<Correspondence> = pts
            .iter()
            .map(|x| {
                let uv = k.project(&(r_gt * x + t_gt)).unwrap();
                Correspondence {
                    x_mm: *x,
                    uv_px: Vector2::new(uv.x, uv.y),
                    weight: 1.0,
                }
            })
            .collect();
        let mut r = axis_angle(Vector3::new(0.0, 1.0, 0.0), 0.1) * r_gt;
        let mut t = t_gt + Vector3::new(10.0, -5.0, 40.0);
        let c = refine_pose(&k, &mut r, &mut t, &cs, &LmSettings::default());
        assert!(c < 1e-16, "cost {c}");
        assert!(rotation_error_deg(&r, &r_gt) < 1e-7);
        assert!((t - t_gt).norm() < 1e-6);
        // Orthonormality is kept.
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
    }
}
