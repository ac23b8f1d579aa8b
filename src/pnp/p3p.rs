//! Lambda Twist P3P (Persson & Nordberg, "Lambda Twist: An Accurate Fast Robust Perspective
//! Three Point (P3P) Solver", ECCV 2018): up to four model → camera poses from three
//! bearing / model-point correspondences.
//!
//! The method finds the depths λ of the three points from the three distance constraints
//! `‖λ_i y_i − λ_j y_j‖² = ‖x_i − x_j‖²`, whose two conics share a degenerate member found by one
//! real root of a cubic; the depths are polished by a few Gauss–Newton steps, and the rotation
//! follows in closed form from two difference vectors and their cross product.
//!
//! Numerical traps, each guarded and pinned by a test in this module:
//! - three collinear model points make the closing 3×3 system singular: rejected up front
//!   (`collinear_model_points_give_no_solution`);
//! - near-degenerate cubic leading coefficient (`p3 ≈ 0`): the solver reports no solution
//!   rather than dividing by it.
//! - a depth triple that the Newton polish cannot bring onto the three distance constraints
//!   (a spurious root of the quartic near a degenerate configuration) makes the closed-form
//!   `R = Y X⁻¹` a non-rigid linear map, det and singular values far from 1, that still
//!   reprojects its three points exactly: such triples are rejected, so every returned rotation
//!   is orthonormal to ~1e-8 (`non_rigid_depths_are_rejected`).

use nalgebra::{Matrix3, Vector3};

/// Largest relative residual of the three distance constraints, `Σ|λi² + λj² + b_ij λi λj −
/// a_ij| / Σ a_ij`, that a depth triple may keep after the Newton polish. Genuine roots reach
/// rounding level (~1e-15); a triple above this is not a rigid placement of the three points.
const DEPTH_RESIDUAL_TOLERANCE: f64 = 1e-9;

/// One candidate pose of a P3P solve, model → camera (x_cam = R · x_model + t).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct P3pPose {
    /// Rotation model → camera.
    pub rotation: Matrix3<f64>,
    /// Translation, in the model points' unit (mm in metapose).
    pub translation: Vector3<f64>,
}

/// Up to four poses; `len` of them are valid.
#[derive(Debug, Clone, Copy)]
pub struct P3pSolutions {
    poses: [P3pPose; 4],
    len: usize,
}

impl P3pSolutions {
    fn empty() -> Self {
        let zero = P3pPose {
            rotation: Matrix3::zeros(),
            translation: Vector3::zeros(),
        };
        Self {
            poses: [zero; 4],
            len: 0,
        }
    }

    /// The valid solutions.
    pub fn as_slice(&self) -> &[P3pPose] {
        &self.poses[..self.len]
    }
}

/// Real roots of `x² + b x + c`, computed without cancellation; `None` when complex.
#[inline]
fn quadratic_roots(b: f64, c: f64) -> Option<(f64, f64)> {
    let disc = b * b - 4.0 * c;
    if disc < 0.0 {
        return None;
    }
    let y = disc.sqrt();
    if b < 0.0 {
        let r1 = 0.5 * (-b + y);
        Some((r1, if r1 != 0.0 { c / r1 } else { 0.0 }))
    } else {
        let q = -b - y;
        let r2 = 0.5 * q;
        Some((if r2 != 0.0 { c / r2 } else { 0.0 }, r2))
    }
}

/// One real root of the monic cubic `x³ + b x² + c x + d` (the largest when there are three),
/// closed form then polished by Newton's method.
#[inline]
fn cubic_real_root(b: f64, c: f64, d: f64) -> f64 {
    // Depressed cubic t³ + p t + q with x = t − b/3.
    let b3 = b / 3.0;
    let p = c - b * b3;
    let q = 2.0 * b3 * b3 * b3 - b3 * c + d;
    let disc = (q * 0.5) * (q * 0.5) + (p / 3.0) * (p / 3.0) * (p / 3.0);
    let mut x = if disc > 0.0 {
        let s = disc.sqrt();
        let u = (-0.5 * q + s).cbrt();
        let v = (-0.5 * q - s).cbrt();
        u + v - b3
    } else if p < 0.0 {
        // Three real roots: trigonometric form, take the largest (k = 0).
        let m = 2.0 * (-p / 3.0).sqrt();
        let arg = ((3.0 * q) / (p * m)).clamp(-1.0, 1.0);
        m * (arg.acos() / 3.0).cos() - b3
    } else {
        -b3
    };
    for _ in 0..3 {
        let f = ((x + b) * x + c) * x + d;
        let df = (3.0 * x + 2.0 * b) * x + c;
        if df == 0.0 || !f.is_finite() {
            break;
        }
        let step = f / df;
        x -= step;
        if step.abs() <= 1e-15 * x.abs().max(1.0) {
            break;
        }
    }
    x
}

/// Eigen-decomposition of a symmetric 3×3 matrix known to have one zero eigenvalue.
/// Returns the eigenvectors as columns for (e1, e2, 0) with |e1| ≥ |e2|, and (e1, e2).
#[inline]
fn eig_with_known_zero(m: &Matrix3<f64>) -> (Matrix3<f64>, f64, f64) {
    // Null vector: cross product of two columns.
    let v3 = m.column(0).cross(&m.column(1));
    let v3 = v3 / v3.norm();
    let m01_sq = m[(0, 1)] * m[(0, 1)];
    let b = -m[(0, 0)] - m[(1, 1)] - m[(2, 2)];
    let c = -m01_sq - m[(0, 2)] * m[(0, 2)] - m[(1, 2)] * m[(1, 2)]
        + m[(0, 0)] * (m[(1, 1)] + m[(2, 2)])
        + m[(1, 1)] * m[(2, 2)];
    let (mut e1, mut e2) = quadratic_roots(b, c).unwrap_or((-0.5 * b, -0.5 * b));
    if e1.abs() < e2.abs() {
        std::mem::swap(&mut e1, &mut e2);
    }
    let mx0011 = -m[(0, 0)] * m[(1, 1)];
    let prec0 = m[(0, 1)] * m[(1, 2)] - m[(0, 2)] * m[(1, 1)];
    let prec1 = m[(0, 1)] * m[(0, 2)] - m[(0, 0)] * m[(1, 2)];
    let vec_for = |e: f64| {
        let tmp = 1.0 / (e * (m[(0, 0)] + m[(1, 1)]) + mx0011 - e * e + m01_sq);
        let a1 = -(e * m[(0, 2)] + prec0) * tmp;
        let a2 = -(e * m[(1, 2)] + prec1) * tmp;
        let rnorm = 1.0 / (a1 * a1 + a2 * a2 + 1.0).sqrt();
        Vector3::new(a1 * rnorm, a2 * rnorm, rnorm)
    };
    let v1 = vec_for(e1);
    let v2 = vec_for(e2);
    (Matrix3::from_columns(&[v1, v2, v3]), e1, e2)
}

/// Newton polish of the depths on the three distance equations
/// `λi² + λj² + b_ij λi λj = a_ij`; keeps the best iterate and returns its relative residual
/// `Σ|residual| / Σ a_ij`.
#[inline]
fn refine_depths(l: &mut Vector3<f64>, a: [f64; 3], b: [f64; 3]) -> f64 {
    let (a12, a13, a23) = (a[0], a[1], a[2]);
    let (b12, b13, b23) = (b[0], b[1], b[2]);
    let residual = |l: &Vector3<f64>| {
        Vector3::new(
            l[0] * l[0] + l[1] * l[1] + b12 * l[0] * l[1] - a12,
            l[0] * l[0] + l[2] * l[2] + b13 * l[0] * l[2] - a13,
            l[1] * l[1] + l[2] * l[2] + b23 * l[1] * l[2] - a23,
        )
    };
    let mut r = residual(l);
    let mut cost = r.abs().sum();
    for _ in 0..5 {
        if cost < 1e-12 * (a12 + a13 + a23) {
            break;
        }
        let j = Matrix3::new(
            2.0 * l[0] + b12 * l[1],
            2.0 * l[1] + b12 * l[0],
            0.0,
            2.0 * l[0] + b13 * l[2],
            0.0,
            2.0 * l[2] + b13 * l[0],
            0.0,
            2.0 * l[1] + b23 * l[2],
            2.0 * l[2] + b23 * l[1],
        );
        let Some(ji) = j.try_inverse() else { break };
        let cand = *l - ji * r;
        let rc = residual(&cand);
        let cc = rc.abs().sum();
        if cc < cost {
            *l = cand;
            r = rc;
            cost = cc;
        } else {
            break;
        }
    }
    cost / (a12 + a13 + a23)
}

/// Solves P3P for unit-or-not bearing vectors `y` (camera frame) of model points `x`.
///
/// Returns the poses with all three depths positive; empty when the configuration is
/// degenerate (collinear or coincident model points, parallel bearings) or has no real solution.
pub fn lambda_twist(y: [Vector3<f64>; 3], x: [Vector3<f64>; 3]) -> P3pSolutions {
    let mut out = P3pSolutions::empty();
    let (y1, y2, y3) = (y[0].normalize(), y[1].normalize(), y[2].normalize());
    let b12 = -2.0 * y1.dot(&y2);
    let b13 = -2.0 * y1.dot(&y3);
    let b23 = -2.0 * y2.dot(&y3);

    let d12 = x[0] - x[1];
    let d13 = x[0] - x[2];
    let d23 = x[1] - x[2];
    let d12xd13 = d12.cross(&d13);
    let a12 = d12.norm_squared();
    let a13 = d13.norm_squared();
    let a23 = d23.norm_squared();
    // Collinear or coincident model points: the rotation is not determined.
    if d12xd13.norm_squared() <= 1e-20 * a12 * a13 || a12 == 0.0 || a13 == 0.0 {
        return out;
    }

    let c31 = -0.5 * b13;
    let c23 = -0.5 * b23;
    let c12 = -0.5 * b12;
    let blob = c12 * c23 * c31 - 1.0;
    let s31_sq = 1.0 - c31 * c31;
    let s23_sq = 1.0 - c23 * c23;
    let s12_sq = 1.0 - c12 * c12;

    let p3 = a13 * (a23 * s31_sq - a13 * s23_sq);
    let p2 = 2.0 * blob * a23 * a13 + a13 * (2.0 * a12 + a13) * s23_sq + a23 * (a23 - a12) * s31_sq;
    let p1 =
        a23 * (a13 - a23) * s12_sq - a12 * a12 * s23_sq - 2.0 * a12 * (blob * a23 + a13 * s23_sq);
    let p0 = a12 * (a12 * s23_sq - a23 * s12_sq);
    if !(p3.abs() > 1e-300) || !p2.is_finite() || !p1.is_finite() || !p0.is_finite() {
        return out;
    }
    let g = cubic_real_root(p2 / p3, p1 / p3, p0 / p3);

    let a00 = a23 * (1.0 - g);
    let a01 = a23 * b12 * 0.5;
    let a02 = a23 * b13 * g * (-0.5);
    let a11 = a23 - a12 + a13 * g;
    let a12m = b23 * (a13 * g - a12) * 0.5;
    let a22 = g * (a13 - a23) - a12;
    let m = Matrix3::new(a00, a01, a02, a01, a11, a12m, a02, a12m, a22);
    let (v, l0, l1) = eig_with_known_zero(&m);
    if !(l0 != 0.0) || !v.iter().all(|e| e.is_finite()) {
        return out;
    }
    let vv = (-l1 / l0).max(0.0).sqrt();

    let mut depths: [Vector3<f64>; 4] = [Vector3::zeros(); 4];
    let mut n = 0;
    for s in [vv, -vv] {
        let w2 = 1.0 / (s * v[(0, 1)] - v[(0, 0)]);
        let w0 = (v[(1, 0)] - s * v[(1, 1)]) * w2;
        let w1 = (v[(2, 0)] - s * v[(2, 1)]) * w2;
        let a = 1.0 / ((a13 - a12) * w1 * w1 - a12 * b13 * w1 - a12);
        let b = (a13 * b12 * w1 - a12 * b13 * w0 - 2.0 * w0 * w1 * (a12 - a13)) * a;
        let c = ((a13 - a12) * w0 * w0 + a13 * b12 * w0 + a13) * a;
        let Some((tau1, tau2)) = quadratic_roots(b, c) else {
            continue;
        };
        for tau in [tau1, tau2] {
            if !(tau > 0.0) {
                continue;
            }
            let d = a23 / (tau * (b23 + tau) + 1.0);
            if !(d > 0.0) {
                continue;
            }
            let l2 = d.sqrt();
            let l3 = tau * l2;
            let l1 = w0 * l2 + w1 * l3;
            if l1 >= 0.0 && n < 4 {
                depths[n] = Vector3::new(l1, l2, l3);
                n += 1;
            }
        }
    }

    let Some(x_inv) = Matrix3::from_columns(&[d12, d13, d12xd13]).try_inverse() else {
        return out;
    };
    for l in depths.iter_mut().take(n) {
        let residual = refine_depths(l, [a12, a13, a23], [b12, b13, b23]);
        if !(residual <= DEPTH_RESIDUAL_TOLERANCE) {
            continue;
        }
        let ry1 = y1 * l[0];
        let ry2 = y2 * l[1];
        let ry3 = y3 * l[2];
        let yd1 = ry1 - ry2;
        let yd2 = ry1 - ry3;
        let y_m = Matrix3::from_columns(&[yd1, yd2, yd1.cross(&yd2)]);
        // Rigid to the depth tolerance once the depths satisfy the constraints (no projection
        // here: the solver projects its one final answer onto SO(3)).
        let rotation = y_m * x_inv;
        let translation = ry1 - rotation * x[0];
        if rotation.iter().all(|e| e.is_finite()) && translation.iter().all(|e| e.is_finite()) {
            out.poses[out.len] = P3pPose {
                rotation,
                translation,
            };
            out.len += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{axis_angle, rotation_error_deg};
    use proptest::prelude::*;

    fn solve_case(r: Matrix3<f64>, t: Vector3<f64>, x: [Vector3<f64>; 3]) -> P3pSolutions {
        let y = x.map(|p| r * p + t);
        lambda_twist(y, x)
    }

    #[test]
    fn recovers_a_constructed_pose() {
        let r = axis_angle(Vector3::new(0.3, -1.0, 0.5), 0.8);
        let t = Vector3::new(20.0, -35.0, 700.0);
        let x = [
            Vector3::new(50.0, 10.0, -20.0),
            Vector3::new(-40.0, 60.0, 15.0),
            Vector3::new(5.0, -70.0, 40.0),
        ];
        let sols = solve_case(r, t, x);
        assert!(!sols.as_slice().is_empty());
        let best = sols
            .as_slice()
            .iter()
            .map(|p| rotation_error_deg(&p.rotation, &r) + (p.translation - t).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-8, "best error {best}");
    }

    #[test]
    fn collinear_model_points_give_no_solution() {
        let x = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(10.0, 10.0, 10.0),
            Vector3::new(20.0, 20.0, 20.0),
        ];
        let sols = solve_case(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0), x);
        assert!(sols.as_slice().is_empty());
    }

    #[test]
    fn cubic_root_is_a_root() {
        for &(b, c, d) in &[
            (-6.0, 11.0, -6.0),
            (0.0, 0.0, -8.0),
            (1.0, 1.0, 1.0),
            (0.0, -3.0, 1.0),
        ] {
            let x: f64 = cubic_real_root(b, c, d);
            assert!(
                (((x + b) * x + c) * x + d).abs() < 1e-12,
                "{b} {c} {d}: {x}"
            );
        }
        assert!((cubic_real_root(-6.0, 11.0, -6.0) - 3.0).abs() < 1e-12);
    }

    /// Bearings and model points that need not come from one pose (random, or one point
    /// pulled onto the line of the other two): every candidate is a rotation and places the
    /// three points on their bearings at positive depth.
    fn assert_rigid_candidates(y: [Vector3<f64>; 3], x: [Vector3<f64>; 3]) {
        for p in lambda_twist(y, x).as_slice() {
            assert!(
                crate::geometry::is_rotation(&p.rotation, 1e-7),
                "not a rotation: {:?} (det {})",
                p.rotation,
                p.rotation.determinant()
            );
            for i in 0..3 {
                let c = p.rotation * x[i] + p.translation;
                let angle = c.normalize().dot(&y[i].normalize()).clamp(-1.0, 1.0).acos();
                // ~1e-6 rad at worst: the 1e-9 depth residual is the accepted slack.
                assert!(
                    c.z > 0.0 && angle < 1e-5,
                    "point {i}: z {} angle {angle}",
                    c.z
                );
            }
        }
    }

    #[test]
    fn non_rigid_depths_are_rejected() {
        // Nearly collinear model points under bearings of another triangle: the quartic has
        // roots whose depths do not satisfy the distance constraints.
        let x = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(100.0, 0.0, 0.0),
            Vector3::new(50.0, 0.5, 0.0),
        ];
        let y = [
            Vector3::new(-0.1, 0.0, 1.0),
            Vector3::new(0.1, 0.02, 1.0),
            Vector3::new(0.0, 0.15, 1.0),
        ];
        assert_rigid_candidates(y, x);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn recovers_random_poses(
            ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in -1.0f64..1.0, angle in 0.0f64..3.1,
            tx in -200.0f64..200.0, ty in -200.0f64..200.0, tz in 400.0f64..1500.0,
            pts in proptest::array::uniform9(-100.0f64..100.0),
        ) {
            prop_assume!(Vector3::new(ax, ay, az).norm() > 0.1);
            let x = [
                Vector3::new(pts[0], pts[1], pts[2]),
                Vector3::new(pts[3], pts[4], pts[5]),
                Vector3::new(pts[6], pts[7], pts[8]),
            ];
            // Well-conditioned triangles only (area not tiny against side lengths).
            let area2 = (x[0] - x[1]).cross(&(x[0] - x[2])).norm();
            prop_assume!(area2 > 0.05 * (x[0] - x[1]).norm_squared().max((x[0] - x[2]).norm_squared()));
            prop_assume!((x[0]-x[1]).norm() > 10.0 && (x[0]-x[2]).norm() > 10.0 && (x[1]-x[2]).norm() > 10.0);
            let r = axis_angle(Vector3::new(ax, ay, az), angle);
            let t = Vector3::new(tx, ty, tz);
            let sols = solve_case(r, t, x);
            let best = sols.as_slice().iter()
                .map(|p| rotation_error_deg(&p.rotation, &r))
                .fold(f64::INFINITY, f64::min);
            prop_assert!(best < 1e-6, "best rotation error {}°, {} solutions", best, sols.as_slice().len());
        }

        #[test]
        fn every_candidate_is_a_rotation(
            ys in proptest::array::uniform6(-1.0f64..1.0),
            pts in proptest::array::uniform9(-100.0f64..100.0),
            squash in 0.0f64..1.0,
        ) {
            let y = [
                Vector3::new(ys[0] * 0.6, ys[1] * 0.6, 1.0),
                Vector3::new(ys[2] * 0.6, ys[3] * 0.6, 1.0),
                Vector3::new(ys[4] * 0.6, ys[5] * 0.6, 1.0),
            ];
            let (a, b) = (
                Vector3::new(pts[0], pts[1], pts[2]),
                Vector3::new(pts[3], pts[4], pts[5]),
            );
            let c = Vector3::new(pts[6], pts[7], pts[8]);
            // squash → 1 pulls the third point onto the line through the first two.
            let on_line = a + (b - a) * 0.37;
            let x = [a, b, c * (1.0 - squash.powi(8)) + on_line * squash.powi(8)];
            assert_rigid_candidates(y, x);
        }
    }
}
