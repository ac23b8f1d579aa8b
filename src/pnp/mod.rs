//! Robust PnP for the small, outlier-heavy problems keypoint networks produce (4–12 points,
//! a third of them wrong): RANSAC over Lambda Twist P3P samples with MSAC scoring, local
//! optimisation of every new best model, and a final Levenberg–Marquardt refinement of the
//! reprojection error over the inliers.
//!
//! The pose maps model → camera (`x_cam = R · x_model + t`, t in the model points' unit, mm in
//! metapose). Image points are undistorted pixels (OpenCV convention); undistort with
//! [`crate::camera::Camera::undistort_pixel`] first when the lens has distortion.
//!
//! Parity with `cv2.solvePnPRansac(..., flags=SOLVEPNP_P3P)` is tested in
//! `tests/opencv_interop.rs` and described in `PARITY.md`: same threshold semantics (a point is
//! an inlier when its reprojection error is < `reprojection_px`), same adaptive iteration rule
//! `N = log(1 − confidence) / log(1 − w^s)`, at least 4 inliers required.

mod p3p;
mod refine;
mod weights;

pub use p3p::{lambda_twist, P3pPose, P3pSolutions};
pub use refine::LmSettings;
pub use weights::PnpWeights;

use nalgebra::{Matrix3, Point2, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::camera::{CameraError, Intrinsics};
use crate::geometry::{is_rotation, nearest_rotation, orthonormality_error, Pose};
use refine::{refine_pose, residual_px, Correspondence};

/// Minimum number of correspondences (three for P3P, one to disambiguate) and of inliers.
pub const MIN_POINTS: usize = 4;

/// Every returned rotation satisfies `|R Rᵀ − I|∞ ≤ ROTATION_TOLERANCE` and `det R > 0`.
pub const ROTATION_TOLERANCE: f64 = 1e-9;

/// Largest drift from SO(3) that the refinement's rounding may accumulate before the final
/// projection onto SO(3); more than this means a defect, and the problem is refused.
const ROTATION_DRIFT_TOLERANCE: f64 = 1e-6;

/// Why a PnP problem could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PnpError {
    /// Fewer usable correspondences than the solver needs.
    #[error("too few points: {required} required, {actual} given")]
    TooFewPoints {
        /// Minimum count.
        required: usize,
        /// Usable count (positive weight, finite).
        actual: usize,
    },
    /// The object and image point lists (or weights) have different lengths.
    #[error("length mismatch: {object} object points, {image} image points, {weights} weights")]
    LengthMismatch {
        /// Object point count.
        object: usize,
        /// Image point count.
        image: usize,
        /// Weight count (equal to `object` when no weights are given).
        weights: usize,
    },
    /// A coordinate or weight is NaN or infinite.
    #[error("non-finite {what} at index {index}")]
    NonFinite {
        /// Which input: "object point", "image point" or "weight".
        what: &'static str,
        /// Index of the correspondence.
        index: usize,
    },
    /// A weight is negative.
    #[error("negative weight {weight} at index {index}")]
    NegativeWeight {
        /// Index of the correspondence.
        index: usize,
        /// The weight.
        weight: f64,
    },
    /// The geometry does not determine a pose (collinear or coincident points).
    #[error("degenerate configuration: {reason}")]
    Degenerate {
        /// What is degenerate.
        reason: &'static str,
    },
    /// The camera matrix is unusable.
    #[error("invalid camera: {0}")]
    Camera(#[from] CameraError),
    /// No hypothesis reached the minimum number of inliers.
    #[error("no consensus: best hypothesis has {best_inliers} inliers, {required} required")]
    NoConsensus {
        /// Inliers of the best hypothesis (0 when no sample gave a pose).
        best_inliers: usize,
        /// Minimum inlier count.
        required: usize,
    },
    /// The refined rotation is not in SO(3) to [`ROTATION_TOLERANCE`]: refused rather than
    /// returned (a solver defect guard; no input should reach it).
    #[error("solution is not a rotation: |R Rᵀ − I|∞ = {orthonormality_error:e}, det R = {det}")]
    NotARotation {
        /// Largest element of `|R Rᵀ − I|`.
        orthonormality_error: f64,
        /// Determinant of R.
        det: f64,
    },
    /// The solved pose puts an inlier at or behind the camera plane.
    #[error("solution places inlier {index} behind the camera (z = {z_mm} mm)")]
    BehindCamera {
        /// Index of the offending correspondence.
        index: usize,
        /// Its depth, mm.
        z_mm: f64,
    },
}

/// RANSAC settings. The defaults are the paper's (and OpenCV's defaults for the call the paper
/// makes): 100 iterations, 8 px, confidence 0.99.
#[derive(Debug, Clone, Copy)]
pub struct PnpParams {
    /// Upper bound on RANSAC iterations (samples).
    pub max_iterations: usize,
    /// Inlier threshold on the reprojection error, px.
    pub reprojection_px: f64,
    /// Probability of drawing at least one all-inlier sample; drives the adaptive count.
    pub confidence: f64,
    /// Seed of the sampler; the same seed and input give the same result.
    pub seed: u64,
    /// Refine the final pose on its inliers (and polish each new best hypothesis).
    pub refine: bool,
    /// Settings of the Levenberg–Marquardt refinement.
    pub lm: LmSettings,
}

impl Default for PnpParams {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            reprojection_px: 8.0,
            confidence: 0.99,
            seed: 0,
            refine: true,
            lm: LmSettings::default(),
        }
    }
}

/// A PnP problem: correspondences between model points and their observed pixels.
#[derive(Debug, Clone, Copy)]
pub struct PnpProblem<'a> {
    /// Pinhole intrinsics of the (undistorted) image, px.
    pub intrinsics: &'a Intrinsics,
    /// Model points, mm, model frame.
    pub object_points_mm: &'a [Vector3<f64>],
    /// Observed pixels, undistorted, OpenCV convention.
    pub image_points_px: &'a [Point2<f64>],
    /// Optional non-negative weights (e.g. keypoint confidences); zero excludes a point.
    pub weights: Option<&'a [f64]>,
}

/// A solved pose with its consensus.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpSolution {
    /// Model → camera pose, translation in mm.
    pub pose: Pose,
    /// Indices of the inliers (reprojection error < threshold), ascending.
    pub inliers: Vec<usize>,
    /// Root-mean-square reprojection error over the inliers, px (unweighted).
    pub inlier_rmse_px: f64,
    /// RANSAC iterations (samples) drawn.
    pub iterations: usize,
}

/// Checks the input and returns the correspondences with positive weight.
fn validated(problem: &PnpProblem<'_>) -> Result<(Vec<Correspondence>, Vec<usize>), PnpError> {
    problem.intrinsics.validate()?;
    let n = problem.object_points_mm.len();
    let weights_len = problem.weights.map_or(n, <[f64]>::len);
    if problem.image_points_px.len() != n || weights_len != n {
        return Err(PnpError::LengthMismatch {
            object: n,
            image: problem.image_points_px.len(),
            weights: weights_len,
        });
    }
    let mut cs = Vec::with_capacity(n);
    let mut index = Vec::with_capacity(n);
    for i in 0..n {
        let x = problem.object_points_mm[i];
        let uv = problem.image_points_px[i];
        if !x.iter().all(|v| v.is_finite()) {
            return Err(PnpError::NonFinite {
                what: "object point",
                index: i,
            });
        }
        if !(uv.x.is_finite() && uv.y.is_finite()) {
            return Err(PnpError::NonFinite {
                what: "image point",
                index: i,
            });
        }
        let w = problem.weights.map_or(1.0, |w| w[i]);
        if !w.is_finite() {
            return Err(PnpError::NonFinite {
                what: "weight",
                index: i,
            });
        }
        if w < 0.0 {
            return Err(PnpError::NegativeWeight {
                index: i,
                weight: w,
            });
        }
        if w > 0.0 {
            cs.push(Correspondence {
                x_mm: x,
                uv_px: Vector2::new(uv.x, uv.y),
                weight: w,
            });
            index.push(i);
        }
    }
    if cs.len() < MIN_POINTS {
        return Err(PnpError::TooFewPoints {
            required: MIN_POINTS,
            actual: cs.len(),
        });
    }
    check_geometry(&cs)?;
    Ok((cs, index))
}

/// Rejects coincident and collinear point sets (model side and image side).
fn check_geometry(cs: &[Correspondence]) -> Result<(), PnpError> {
    let model: Vec<Vector3<f64>> = cs.iter().map(|c| c.x_mm).collect();
    let image: Vec<Vector3<f64>> = cs
        .iter()
        .map(|c| Vector3::new(c.uv_px.x, c.uv_px.y, 0.0))
        .collect();
    for (pts, coincident, collinear) in [
        (
            &model,
            "fewer than 4 distinct model points",
            "model points are collinear",
        ),
        (
            &image,
            "fewer than 4 distinct image points",
            "image points are collinear",
        ),
    ] {
        let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let mut cov = Matrix3::zeros();
        for p in pts {
            let d = p - mean;
            cov += d * d.transpose();
        }
        let scale = cov.trace();
        let tol = 1e-12 * scale.max(f64::MIN_POSITIVE);
        let mut distinct: Vec<&Vector3<f64>> = Vec::with_capacity(pts.len());
        for p in pts.iter() {
            if distinct
                .iter()
                .all(|q| (p - *q).norm_squared() > tol.max(1e-18))
            {
                distinct.push(p);
            }
        }
        if distinct.len() < MIN_POINTS || scale <= 0.0 {
            return Err(PnpError::Degenerate { reason: coincident });
        }
        let eig = cov.symmetric_eigenvalues();
        let mut e = [eig[0], eig[1], eig[2]];
        e.sort_by(|a, b| b.total_cmp(a));
        // Second moment across the line, relative to along it: (1e-5 relative spread)².
        if e[1] <= 1e-10 * e[0] {
            return Err(PnpError::Degenerate { reason: collinear });
        }
    }
    Ok(())
}

/// Number of samples needed to draw one all-inlier sample of size `s` with probability
/// `confidence` at inlier ratio `w` (OpenCV's `RANSACUpdateNumIters`).
fn adaptive_iterations(confidence: f64, w: f64, s: i32, max: usize) -> usize {
    let denom = 1.0 - w.powi(s);
    if denom <= f64::EPSILON {
        return 0;
    }
    let num = (1.0 - confidence).max(f64::MIN_POSITIVE).ln();
    let d = denom.ln();
    if d >= 0.0 {
        return max;
    }
    let n = (num / d).ceil();
    if n.is_finite() && n < max as f64 {
        n.max(0.0) as usize
    } else {
        max
    }
}

/// A scored hypothesis.
#[derive(Clone, Copy)]
struct Hypothesis {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    /// MSAC cost: Σ w · min(e², thr²).
    score: f64,
    inliers: usize,
}

/// Scores a pose on every correspondence; stops early once the cost exceeds `bound`.
#[inline]
fn score(
    k: &Intrinsics,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    cs: &[Correspondence],
    thr2: f64,
    bound: f64,
) -> (f64, usize) {
    let mut cost = 0.0;
    let mut inliers = 0;
    for c in cs {
        let e2 = residual_px(k, r, t, c).map_or(thr2, |e| e.norm_squared());
        if e2 < thr2 {
            inliers += 1;
            cost += c.weight * e2;
        } else {
            cost += c.weight * thr2;
        }
        if cost > bound {
            return (cost, inliers);
        }
    }
    (cost, inliers)
}

fn inlier_set(
    k: &Intrinsics,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    cs: &[Correspondence],
    thr2: f64,
) -> Vec<usize> {
    (0..cs.len())
        .filter(|&i| residual_px(k, r, t, &cs[i]).is_some_and(|e| e.norm_squared() < thr2))
        .collect()
}

/// Inner threshold factor of the local optimisation: the first refinement of a hypothesis
/// uses the points within `LO_THRESHOLD_FACTOR ×` the inlier threshold, so that a hypothesis
/// from a noisy minimal sample (whose fourth inlier may sit just outside the threshold) can
/// still be pulled onto the consensus (LO-RANSAC, Chum et al. 2003).
const LO_THRESHOLD_FACTOR: f64 = 2.0;

/// Local optimisation. First, refinements on the m points of smallest residual, for every m
/// from `max(4, inliers)` up to the count within the relaxed threshold (at most 3 tries), keep
/// the best by MSAC cost; then refinement on the inliers, re-selected until stable (≤ 4
/// rounds). A refinement is kept only when it lowers the MSAC cost or adds inliers. Returns
/// the inlier set of the final hypothesis.
fn polish(
    k: &Intrinsics,
    h: &mut Hypothesis,
    cs: &[Correspondence],
    thr2: f64,
    lm: &LmSettings,
    scratch: &mut Vec<Correspondence>,
) -> Vec<usize> {
    let relaxed2 = thr2 * LO_THRESHOLD_FACTOR * LO_THRESHOLD_FACTOR;
    let mut order: Vec<(f64, usize)> = (0..cs.len())
        .map(|i| {
            let e2 = residual_px(k, &h.rotation, &h.translation, &cs[i])
                .map_or(f64::INFINITY, |e| e.norm_squared());
            (e2, i)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let strict = order.iter().take_while(|(e2, _)| *e2 < thr2).count();
    let relaxed = order.iter().take_while(|(e2, _)| *e2 < relaxed2).count();
    let start = strict.max(MIN_POINTS);
    let mut improve = |h: &mut Hypothesis, subset: &mut dyn Iterator<Item = usize>| {
        scratch.clear();
        scratch.extend(subset.map(|i| cs[i]));
        let (mut r, mut t) = (h.rotation, h.translation);
        refine_pose(k, &mut r, &mut t, scratch, lm);
        let (s, n) = score(k, &r, &t, cs, thr2, f64::INFINITY);
        let better = s < h.score || n > h.inliers;
        if better {
            *h = Hypothesis {
                rotation: r,
                translation: t,
                score: s,
                inliers: n,
            };
        }
        better
    };
    let base = *h;
    let mut grown = base;
    for m in (start..=relaxed).take(3) {
        let mut trial = base;
        if improve(&mut trial, &mut order[..m].iter().map(|&(_, i)| i)) && trial.score < grown.score
        {
            grown = trial;
        }
    }
    *h = grown;
    let mut inl = inlier_set(k, &h.rotation, &h.translation, cs, thr2);
    for _ in 0..4 {
        if inl.len() < MIN_POINTS || !improve(h, &mut inl.iter().copied()) {
            break;
        }
        let next = inlier_set(k, &h.rotation, &h.translation, cs, thr2);
        if next == inl {
            break;
        }
        inl = next;
    }
    inl
}

/// Solves a PnP problem robustly.
///
/// # Errors
/// [`PnpError`] for invalid input (too few points, non-finite values, negative weights,
/// collinear or coincident points, singular K), when no hypothesis gathers [`MIN_POINTS`]
/// inliers, or when the result would put an inlier behind the camera. An `Ok` rotation is
/// always in SO(3) to [`ROTATION_TOLERANCE`] ([`PnpError::NotARotation`] otherwise).
///
/// # Examples
/// ```
/// use metapose::camera::Intrinsics;
/// use metapose::pnp::{solve_ransac, PnpParams, PnpProblem};
/// use nalgebra::{Point2, Vector3};
///
/// let k = Intrinsics::from_k(&[572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0]).unwrap();
/// let model = [
///     Vector3::new(40.0, 0.0, 0.0), Vector3::new(0.0, 40.0, 0.0),
///     Vector3::new(0.0, 0.0, 40.0), Vector3::new(-30.0, -30.0, 10.0),
///     Vector3::new(20.0, -25.0, -30.0),
/// ];
/// let t = Vector3::new(10.0, -5.0, 700.0);
/// let pixels: Vec<Point2<f64>> = model.iter().map(|x| k.project(&(x + t)).unwrap()).collect();
/// let problem = PnpProblem { intrinsics: &k, object_points_mm: &model, image_points_px: &pixels, weights: None };
/// let sol = solve_ransac(&problem, &PnpParams::default()).unwrap();
/// assert!((sol.pose.translation_mm - t).norm() < 1e-6);
/// assert_eq!(sol.inliers.len(), 5);
/// ```
pub fn solve_ransac(problem: &PnpProblem<'_>, params: &PnpParams) -> Result<PnpSolution, PnpError> {
    let (cs, original_index) = validated(problem)?;
    let k = problem.intrinsics;
    let n = cs.len();
    let thr2 = params.reprojection_px * params.reprojection_px;
    let bearings: Vec<Vector3<f64>> = cs
        .iter()
        .map(|c| k.bearing(Point2::new(c.uv_px.x, c.uv_px.y)))
        .collect();

    let mut rng = Pcg64Mcg::seed_from_u64(params.seed);
    let mut best: Option<Hypothesis> = None;
    let mut needed = params.max_iterations;
    let mut iterations = 0;
    let mut scratch = Vec::with_capacity(n);
    while iterations < needed {
        iterations += 1;
        let i0 = rng.random_range(0..n);
        let mut i1 = rng.random_range(0..n - 1);
        if i1 >= i0 {
            i1 += 1;
        }
        let (lo, hi) = (i0.min(i1), i0.max(i1));
        let mut i2 = rng.random_range(0..n - 2);
        if i2 >= lo {
            i2 += 1;
        }
        if i2 >= hi {
            i2 += 1;
        }
        let sols = lambda_twist(
            [bearings[i0], bearings[i1], bearings[i2]],
            [cs[i0].x_mm, cs[i1].x_mm, cs[i2].x_mm],
        );
        for p in sols.as_slice() {
            let bound = best.map_or(f64::INFINITY, |b| b.score);
            let (s, inl) = score(k, &p.rotation, &p.translation, &cs, thr2, bound);
            // Until some hypothesis has a consensus (≥ 4 inliers), every hypothesis supported
            // by its sample (3 inliers) is polished: local optimisation may pull a near-miss
            // fourth point in. Exact minimal solutions tie on cost, so "better" alone would
            // polish only the first of them.
            let searching = best.is_none_or(|b| b.inliers < MIN_POINTS);
            let better = best.is_none_or(|b| s < b.score);
            if inl < 3 || !(better || searching) {
                continue;
            }
            let mut h = Hypothesis {
                rotation: p.rotation,
                translation: p.translation,
                score: s,
                inliers: inl,
            };
            if params.refine {
                // Local optimisation (LO-RANSAC) of each new best.
                polish(k, &mut h, &cs, thr2, &params.lm, &mut scratch);
            }
            if let Some(b) = best {
                let wins = if b.inliers < MIN_POINTS || h.inliers < MIN_POINTS {
                    (h.inliers, -h.score) > (b.inliers, -b.score)
                } else {
                    h.score < b.score
                };
                if !wins {
                    continue;
                }
            }
            best = Some(h);
            needed = needed.min(adaptive_iterations(
                params.confidence,
                h.inliers as f64 / n as f64,
                3,
                params.max_iterations,
            ));
        }
    }

    let Some(mut h) = best else {
        return Err(PnpError::NoConsensus {
            best_inliers: 0,
            required: MIN_POINTS,
        });
    };
    let inl = if params.refine {
        polish(k, &mut h, &cs, thr2, &params.lm, &mut scratch)
    } else {
        inlier_set(k, &h.rotation, &h.translation, &cs, thr2)
    };
    if inl.len() < MIN_POINTS {
        return Err(PnpError::NoConsensus {
            best_inliers: inl.len(),
            required: MIN_POINTS,
        });
    }
    let drift = orthonormality_error(&h.rotation);
    let rotation = nearest_rotation(&h.rotation)
        .filter(|r| drift <= ROTATION_DRIFT_TOLERANCE && is_rotation(r, ROTATION_TOLERANCE));
    let Some(rotation) = rotation else {
        return Err(PnpError::NotARotation {
            orthonormality_error: drift,
            det: h.rotation.determinant(),
        });
    };
    h.rotation = rotation;
    for &i in &inl {
        let z = (h.rotation * cs[i].x_mm + h.translation).z;
        if !(z > 0.0) {
            return Err(PnpError::BehindCamera {
                index: original_index[i],
                z_mm: z,
            });
        }
    }
    let sq: f64 = inl
        .iter()
        .filter_map(|&i| residual_px(k, &h.rotation, &h.translation, &cs[i]))
        .map(|e| e.norm_squared())
        .sum();
    Ok(PnpSolution {
        pose: Pose::new(h.rotation, h.translation),
        inliers: inl.iter().map(|&i| original_index[i]).collect(),
        inlier_rmse_px: (sq / inl.len() as f64).sqrt(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{axis_angle, rotation_error_deg};
    use proptest::prelude::*;
    use rand::Rng;

    fn lmo() -> Intrinsics {
        Intrinsics::from_k(&[
            572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
        ])
        .unwrap()
    }

    fn model() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(45.0, 10.0, -20.0),
            Vector3::new(-40.0, 35.0, 15.0),
            Vector3::new(5.0, -50.0, 40.0),
            Vector3::new(30.0, 40.0, 35.0),
            Vector3::new(-25.0, -30.0, -35.0),
            Vector3::new(0.0, 5.0, 50.0),
            Vector3::new(-45.0, -5.0, 5.0),
            Vector3::new(20.0, -20.0, -45.0),
        ]
    }

    fn project_all(k: &Intrinsics, pose: &Pose, pts: &[Vector3<f64>]) -> Vec<Point2<f64>> {
        pts.iter()
            .map(|x| k.project(&pose.transform(x)).unwrap())
            .collect()
    }

    fn solve(
        k: &Intrinsics,
        x: &[Vector3<f64>],
        uv: &[Point2<f64>],
        w: Option<&[f64]>,
    ) -> Result<PnpSolution, PnpError> {
        solve_ransac(
            &PnpProblem {
                intrinsics: k,
                object_points_mm: x,
                image_points_px: uv,
                weights: w,
            },
            &PnpParams::default(),
        )
    }

    #[test]
    fn exact_recovery_without_noise() {
        let k = lmo();
        let gt = Pose::new(
            axis_angle(Vector3::new(0.2, 1.0, -0.4), 2.1),
            Vector3::new(-60.0, 40.0, 850.0),
        );
        let x = model();
        let uv = project_all(&k, &gt, &x);
        let sol = solve(&k, &x, &uv, None).unwrap();
        let err = rotation_error_deg(&sol.pose.rotation, &gt.rotation);
        assert!(err < 1e-6, "rotation error {err}°");
        assert!((sol.pose.translation_mm - gt.translation_mm).norm() < 1e-6);
        assert_eq!(sol.inliers, (0..8).collect::<Vec<_>>());
        assert!(sol.inlier_rmse_px < 1e-8);
    }

    #[test]
    fn outliers_are_rejected() {
        let k = lmo();
        let gt = Pose::new(
            axis_angle(Vector3::new(1.0, 0.0, 0.3), 0.6),
            Vector3::new(20.0, -10.0, 700.0),
        );
        let x = model();
        let mut uv = project_all(&k, &gt, &x);
        uv[1].x += 60.0;
        uv[4].y -= 45.0;
        uv[6] += nalgebra::Vector2::new(-30.0, 80.0);
        let sol = solve(&k, &x, &uv, None).unwrap();
        assert_eq!(sol.inliers, vec![0, 2, 3, 5, 7]);
        assert!(rotation_error_deg(&sol.pose.rotation, &gt.rotation) < 1e-6);
    }

    #[test]
    fn zero_weight_excludes_a_point_and_indices_stay_original() {
        let k = lmo();
        let gt = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 600.0));
        let x = model();
        let mut uv = project_all(&k, &gt, &x);
        uv[0].x += 100.0;
        let mut w = vec![1.0; x.len()];
        w[0] = 0.0;
        let sol = solve(&k, &x, &uv, Some(&w)).unwrap();
        assert_eq!(sol.inliers, (1..8).collect::<Vec<_>>());
    }

    #[test]
    fn same_seed_same_result() {
        let k = lmo();
        let gt = Pose::new(
            axis_angle(Vector3::new(0.0, 1.0, 1.0), 1.0),
            Vector3::new(0.0, 0.0, 900.0),
        );
        let x = model();
        let mut uv = project_all(&k, &gt, &x);
        for (i, p) in uv.iter_mut().enumerate() {
            p.x += (i as f64 * 1.7).sin() * 1.5;
            p.y += (i as f64 * 2.3).cos() * 1.5;
        }
        uv[3].x += 70.0;
        let a = solve(&k, &x, &uv, None).unwrap();
        let b = solve(&k, &x, &uv, None).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn degenerate_inputs_are_typed_errors() {
        let k = lmo();
        let gt = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 600.0));
        let x = model();
        let uv = project_all(&k, &gt, &x);
        assert_eq!(
            solve(&k, &x[..3], &uv[..3], None),
            Err(PnpError::TooFewPoints {
                required: 4,
                actual: 3
            })
        );
        assert!(matches!(
            solve(&k, &x, &uv[..7], None),
            Err(PnpError::LengthMismatch { .. })
        ));
        let mut bad = uv.clone();
        bad[2].y = f64::NAN;
        assert_eq!(
            solve(&k, &x, &bad, None),
            Err(PnpError::NonFinite {
                what: "image point",
                index: 2
            })
        );
        let line: Vec<Vector3<f64>> = (0..6)
            .map(|i| Vector3::new(i as f64 * 10.0, i as f64 * 5.0, 0.0))
            .collect();
        let uv_line = project_all(&k, &gt, &line);
        assert!(matches!(
            solve(&k, &line, &uv_line, None),
            Err(PnpError::Degenerate { .. })
        ));
        let same = vec![x[0]; 6];
        assert!(matches!(
            solve(&k, &same, &uv[..6], None),
            Err(PnpError::Degenerate { .. })
        ));
        let mut coincident = x[..6].to_vec();
        coincident[3] = coincident[0];
        coincident[4] = coincident[1];
        coincident[5] = coincident[2];
        assert!(matches!(
            solve(&k, &coincident, &uv[..6], None),
            Err(PnpError::Degenerate { .. })
        ));
        let singular = Intrinsics { fx: 0.0, ..lmo() };
        assert!(matches!(
            solve(&singular, &x, &uv, None),
            Err(PnpError::Camera(_))
        ));
        let w = vec![-1.0; 8];
        assert!(matches!(
            solve(&k, &x, &uv, Some(&w)),
            Err(PnpError::NegativeWeight { index: 0, .. })
        ));
    }

    #[test]
    fn points_behind_the_camera_give_no_junk_pose() {
        // The object straddles the camera plane: half of its points have z < 0, so the
        // pixels given for them are those of the mirrored points. No valid pose exists.
        let k = lmo();
        let x = model();
        let gt = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 10.0));
        let uv: Vec<Point2<f64>> = x
            .iter()
            .map(|p| {
                let c = gt.transform(p);
                k.normalized_to_pixel(Point2::new(c.x / c.z, c.y / c.z))
            })
            .collect();
        match solve(&k, &x, &uv, None) {
            Err(_) => {}
            Ok(sol) => {
                // If a pose is returned it must be consistent: every inlier in front.
                for &i in &sol.inliers {
                    assert!(sol.pose.transform(&x[i]).z > 0.0);
                }
            }
        }
    }

    /// The drill detection that came out of RANSAC as a non-rotation (det R = 3.06,
    /// |R Rᵀ − I|∞ = 2.02) with 4 of 10 inliers: refused or answered with a rotation.
    #[test]
    fn regression_non_rotation_from_a_degenerate_inlier_set() {
        let k = Intrinsics::from_k(&[
            574.9997341369108,
            0.0,
            328.1029278205382,
            0.0,
            576.5345237341368,
            241.65452903624632,
            0.0,
            0.0,
            1.0,
        ])
        .unwrap();
        let x: Vec<Vector3<f64>> = [
            [-0.0, -1.22, 99.4],
            [0.87, 99.39, 45.84],
            [9.29, 8.34, -6.44],
            [0.79, -103.56, 78.21],
            [21.09, -36.96, -90.06],
            [-21.59, 35.45, 47.38],
            [-26.63, -4.64, -59.65],
            [23.49, 49.9, -53.43],
            [-1.28, -45.4, 56.1],
            [18.4, 58.33, 86.62],
        ]
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]))
        .collect();
        let uv: Vec<Point2<f64>> = [
            [349.96063149823715, 379.46315370441346],
            [376.1403165166797, 333.8027296313731],
            [438.2665229999644, 393.62073355760856],
            [350.7949770944009, 470.811896539504],
            [531.7652911596398, 408.23348313809834],
            [392.2507732212875, 388.12746144405605],
            [494.4047087515327, 380.5884055704777],
            [487.3971154972387, 358.102749789177],
            [387.35399917717314, 427.9401134310933],
            [347.4214457781053, 341.70041254948995],
        ]
        .iter()
        .map(|p| Point2::new(p[0], p[1]))
        .collect();
        for seed in 0..50 {
            let params = PnpParams {
                seed,
                ..PnpParams::default()
            };
            let problem = PnpProblem {
                intrinsics: &k,
                object_points_mm: &x,
                image_points_px: &uv,
                weights: None,
            };
            match solve_ransac(&problem, &params) {
                Ok(sol) => assert_rotation(&sol.pose.rotation),
                Err(e) => assert!(
                    matches!(
                        e,
                        PnpError::NoConsensus { .. }
                            | PnpError::NotARotation { .. }
                            | PnpError::BehindCamera { .. }
                    ),
                    "seed {seed}: {e}"
                ),
            }
        }
    }

    fn assert_rotation(r: &Matrix3<f64>) {
        let e = crate::geometry::orthonormality_error(r);
        assert!(e <= ROTATION_TOLERANCE, "|R Rᵀ − I|∞ = {e:e}");
        assert!(
            (r.determinant() - 1.0).abs() <= 1e-9,
            "det R = {}",
            r.determinant()
        );
    }

    /// A random problem of the kinds that break solvers: `n` points of which `outliers` are
    /// replaced by random pixels, a `flat`ness that squashes the model towards a plane and a
    /// `thin`ness towards a line, pixel noise `noise_px`.
    #[allow(clippy::too_many_arguments)]
    fn hard_problem(
        k: &Intrinsics,
        n: usize,
        outliers: usize,
        flat: f64,
        thin: f64,
        noise_px: f64,
        pose: &Pose,
        rng: &mut Pcg64Mcg,
    ) -> (Vec<Vector3<f64>>, Vec<Point2<f64>>) {
        let x: Vec<Vector3<f64>> = (0..n)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-100.0..100.0),
                    rng.random_range(-100.0..100.0) * (1.0 - thin),
                    rng.random_range(-100.0..100.0) * (1.0 - flat) * (1.0 - thin),
                )
            })
            .collect();
        let uv = x
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if i < outliers {
                    Point2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0))
                } else {
                    let c = pose.transform(p);
                    let q = k.normalized_to_pixel(Point2::new(c.x / c.z, c.y / c.z));
                    Point2::new(
                        q.x + rng.random_range(-noise_px..=noise_px),
                        q.y + rng.random_range(-noise_px..=noise_px),
                    )
                }
            })
            .collect();
        (x, uv)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn random_poses_are_recovered(
            ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in -1.0f64..1.0, angle in 0.0f64..std::f64::consts::PI,
            tx in -100.0f64..100.0, ty in -80.0f64..80.0, tz in 500.0f64..1200.0,
            seed in 0u64..1000,
        ) {
            prop_assume!(Vector3::new(ax, ay, az).norm() > 0.1);
            let k = lmo();
            let gt = Pose::new(axis_angle(Vector3::new(ax, ay, az), angle), Vector3::new(tx, ty, tz));
            let x = model();
            let uv = project_all(&k, &gt, &x);
            let params = PnpParams { seed, ..PnpParams::default() };
            let sol = solve_ransac(&PnpProblem { intrinsics: &k, object_points_mm: &x, image_points_px: &uv, weights: None }, &params).unwrap();
            prop_assert!(rotation_error_deg(&sol.pose.rotation, &gt.rotation) < 1e-6);
            prop_assert!((sol.pose.translation_mm - gt.translation_mm).norm() < 1e-5);
        }
    }

    proptest! {
        // Each case is one RANSAC solve (~0.1 ms): many cases are cheap.
        #![proptest_config(ProptestConfig::with_cases(3000))]
        #[test]
        fn every_ok_rotation_is_in_so3(
            n in 4usize..13, outlier_share in 0.0f64..0.75,
            flat in prop_oneof![Just(0.0), 0.9f64..1.0, Just(1.0)],
            thin in prop_oneof![Just(0.0), 0.95f64..1.0],
            noise_px in prop_oneof![Just(0.0), 0.0f64..4.0],
            ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in -1.0f64..1.0, angle in 0.0f64..std::f64::consts::PI,
            tz in 250.0f64..2000.0, seed in 0u64..1_000_000,
        ) {
            prop_assume!(Vector3::new(ax, ay, az).norm() > 0.1);
            let k = lmo();
            let pose = Pose::new(axis_angle(Vector3::new(ax, ay, az), angle), Vector3::new(0.0, 0.0, tz));
            let mut rng = Pcg64Mcg::seed_from_u64(seed);
            let outliers = ((n as f64) * outlier_share) as usize;
            let (x, uv) = hard_problem(&k, n, outliers, flat, thin, noise_px, &pose, &mut rng);
            let params = PnpParams { seed, ..PnpParams::default() };
            let problem = PnpProblem { intrinsics: &k, object_points_mm: &x, image_points_px: &uv, weights: None };
            if let Ok(sol) = solve_ransac(&problem, &params) {
                let e = crate::geometry::orthonormality_error(&sol.pose.rotation);
                prop_assert!(e <= ROTATION_TOLERANCE, "|R Rᵀ − I|∞ = {:e}", e);
                prop_assert!((sol.pose.rotation.determinant() - 1.0).abs() <= 1e-9);
            }
        }
    }
}
