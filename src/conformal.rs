//! Conformal keypoint prediction (Yang & Pavone, CVPR 2023), the paper's second baseline.
//!
//! Split conformal prediction on heatmap keypoints, as the reference implementation
//! (NVlabs/ConformalKeypoint, "ball" score) does it: a keypoint's nonconformity is the distance
//! of its true position from the prediction, in heatmap cells of its crop, scaled by the
//! heatmap peak, `a = s · ‖x_true − x_pred‖ · M / S` (crop side S px, M cells); an instance's
//! score is the largest over its keypoints, so that a set covers an instance when it covers all
//! of its keypoints at once. On a calibration split held apart from the detector's training and
//! test data, the `⌈(n + 1)(1 − α)⌉`-th smallest of the n instance scores is the quantile `q`;
//! the prediction set of a keypoint with confidence `s` is the disc of radius `q / s` cells
//! (`q · S / (s · M)` px) around its prediction, and all keypoints of an exchangeable instance
//! lie in their sets with probability ≥ 1 − α.
//!
//! Pose uncertainty is propagated by sampling: [`pose_spread`] draws a keypoint uniformly from
//! every prediction set, solves PnP on the draw, and summarises the rotation distances of the
//! sampled poses to the estimated pose (mean, variance, maximum; degrees) — the features the
//! baseline's logistic regression sees.

use nalgebra::{Point2, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::geometry::{rotation_error_deg, Pose};
use crate::pnp::{solve_ransac, PnpParams, PnpProblem};

/// Why a calibration could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConformalError {
    /// α must lie strictly between 0 and 1.
    #[error("miscoverage α = {alpha} is not in (0, 1)")]
    BadAlpha {
        /// The α given.
        alpha: f64,
    },
    /// Too few calibration scores for the requested coverage: `⌈(n + 1)(1 − α)⌉ > n`.
    #[error(
        "{scores} calibration scores cannot give coverage 1 − {alpha} (needs at least {needed})"
    )]
    TooFewScores {
        /// Finite scores available.
        scores: usize,
        /// The α asked for.
        alpha: f64,
        /// Scores needed.
        needed: usize,
    },
}

/// The nonconformity score of one keypoint: `s · ‖x_true − x_pred‖ · cells_per_px` (heatmap
/// cells; positions in image px, confidence s ∈ [0, 1], `cells_per_px` = M / S of its crop).
pub fn nonconformity(
    pred_px: Point2<f64>,
    confidence: f64,
    truth_px: Point2<f64>,
    cells_per_px: f64,
) -> f64 {
    confidence * (truth_px - pred_px).norm() * cells_per_px
}

/// One keypoint of an instance: prediction (px), confidence, true position (px).
pub type KeypointTruth = (Point2<f64>, f64, Point2<f64>);

/// An instance's score: the largest nonconformity over its keypoints (NaN when it has none).
pub fn instance_score(keypoints: &[KeypointTruth], cells_per_px: f64) -> f64 {
    keypoints
        .iter()
        .map(|(p, s, t)| nonconformity(*p, *s, *t, cells_per_px))
        .fold(f64::NAN, f64::max)
}

/// A split-conformal calibration of keypoint prediction sets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeypointCalibration {
    /// Miscoverage α (target coverage 1 − α).
    pub alpha: f64,
    /// The conformal quantile q of the instance scores, heatmap cells (a set's radius is q / s).
    pub quantile: f64,
    /// Calibration instances it was made from.
    pub scores: usize,
}

impl KeypointCalibration {
    /// Fits the quantile: the `⌈(n + 1)(1 − α)⌉`-th smallest finite score (1-based).
    ///
    /// # Errors
    /// [`ConformalError::BadAlpha`], or [`ConformalError::TooFewScores`] when that rank exceeds n.
    pub fn fit(scores: &[f64], alpha: f64) -> Result<Self, ConformalError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(ConformalError::BadAlpha { alpha });
        }
        let mut v: Vec<f64> = scores.iter().copied().filter(|x| x.is_finite()).collect();
        let n = v.len();
        // (n + 1)(1 − α) with a tolerance, so that e.g. 99 · 0.9 lands on 90 (not 90.0000…1).
        let needed = (((n + 1) as f64) * (1.0 - alpha) - 1e-9).ceil().max(1.0) as usize;
        if needed > n {
            return Err(ConformalError::TooFewScores {
                scores: n,
                alpha,
                needed,
            });
        }
        v.sort_by(f64::total_cmp);
        Ok(Self {
            alpha,
            quantile: v[needed - 1],
            scores: n,
        })
    }

    /// Radius of the prediction set of a keypoint with confidence `s` in a crop of
    /// `cells_per_px`, px (infinite for s ≤ 0).
    pub fn radius_px(&self, confidence: f64, cells_per_px: f64) -> f64 {
        if confidence > 0.0 && cells_per_px > 0.0 {
            self.quantile / (confidence * cells_per_px)
        } else {
            f64::INFINITY
        }
    }

    /// True when the prediction set of `pred_px` (confidence `s`) holds `truth_px`.
    pub fn covers(
        &self,
        pred_px: Point2<f64>,
        confidence: f64,
        truth_px: Point2<f64>,
        cells_per_px: f64,
    ) -> bool {
        nonconformity(pred_px, confidence, truth_px, cells_per_px) <= self.quantile
    }

    /// True when every keypoint of an instance lies in its set (what the calibration
    /// guarantees with probability ≥ 1 − α).
    pub fn covers_all(&self, keypoints: &[KeypointTruth], cells_per_px: f64) -> bool {
        keypoints
            .iter()
            .all(|(p, s, t)| self.covers(*p, *s, *t, cells_per_px))
    }
}

/// Settings of the pose sampling.
#[derive(Debug, Clone, Copy)]
pub struct Sampling {
    /// Poses drawn (the paper: 50).
    pub poses: usize,
    /// Keypoints with confidence above this take part in each PnP (the pipeline's 0.3).
    pub min_confidence: f64,
    /// PnP settings of each draw.
    pub pnp: PnpParams,
    /// Seed of the draws (combine with a per-detection value for independent detections).
    pub seed: u64,
}

impl Default for Sampling {
    fn default() -> Self {
        Self {
            poses: 50,
            min_confidence: 0.3,
            pnp: PnpParams::default(),
            seed: 0,
        }
    }
}

/// The baseline's features: rotation distances of the sampled poses to the estimated pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseSpread {
    /// Mean rotation distance, degrees.
    pub mean_deg: f64,
    /// Variance of the rotation distances (population), deg².
    pub var_deg2: f64,
    /// Largest rotation distance, degrees.
    pub max_deg: f64,
    /// Draws whose PnP failed; each counts as 180° (the most uncertain a rotation can be).
    pub failed: usize,
}

impl PoseSpread {
    /// Feature column names, in [`PoseSpread::features`] order.
    pub const NAMES: [&'static str; 3] = ["rot_dist_mean", "rot_dist_var", "rot_dist_max"];

    /// `[mean, variance, max]`, the logistic regression's input.
    pub fn features(&self) -> [f64; 3] {
        [self.mean_deg, self.var_deg2, self.max_deg]
    }
}

/// One detection's keypoints and estimated pose, as [`pose_spread`] needs them.
#[derive(Debug, Clone, Copy)]
pub struct SpreadInput<'a> {
    /// Pinhole intrinsics of the undistorted image, px.
    pub intrinsics: &'a Intrinsics,
    /// Model keypoints, mm, model frame.
    pub model_keypoints_mm: &'a [Vector3<f64>],
    /// Predicted keypoints, px (undistorted), same order.
    pub keypoints_px: &'a [Point2<f64>],
    /// Their confidences s.
    pub confidences: &'a [f64],
    /// The estimated (PnP) pose, model → camera, mm.
    pub pose: &'a Pose,
    /// Heatmap cells per image pixel of the detection's crop (M / S).
    pub cells_per_px: f64,
}

/// Draws `sampling.poses` keypoint sets uniformly from the prediction sets (a disc of radius
/// `q / s` cells around each keypoint with s above `min_confidence`), solves PnP on each and returns
/// the spread of their rotations around `input.pose`. Deterministic for a given seed.
pub fn pose_spread(
    input: &SpreadInput<'_>,
    calibration: &KeypointCalibration,
    sampling: &Sampling,
) -> PoseSpread {
    let weights: Vec<f64> = input
        .confidences
        .iter()
        .map(|&s| {
            if s > sampling.min_confidence {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let mut rng = Pcg64Mcg::seed_from_u64(sampling.seed);
    let mut draw = input.keypoints_px.to_vec();
    let mut distances = Vec::with_capacity(sampling.poses);
    let mut failed = 0;
    for _ in 0..sampling.poses {
        for (i, p) in input.keypoints_px.iter().enumerate() {
            if weights[i] > 0.0 {
                let radius = calibration.radius_px(input.confidences[i], input.cells_per_px);
                let r = radius * rng.random::<f64>().sqrt();
                let phi = std::f64::consts::TAU * rng.random::<f64>();
                draw[i] = Point2::new(p.x + r * phi.cos(), p.y + r * phi.sin());
            }
        }
        let solved = solve_ransac(
            &PnpProblem {
                intrinsics: input.intrinsics,
                object_points_mm: input.model_keypoints_mm,
                image_points_px: &draw,
                weights: Some(&weights),
            },
            &sampling.pnp,
        );
        match solved {
            Ok(s) => distances.push(rotation_error_deg(&s.pose.rotation, &input.pose.rotation)),
            Err(_) => {
                failed += 1;
                distances.push(180.0);
            }
        }
    }
    let n = distances.len().max(1) as f64;
    let mean = distances.iter().sum::<f64>() / n;
    let var = distances
        .iter()
        .map(|d| (d - mean) * (d - mean))
        .sum::<f64>()
        / n;
    let max = distances.iter().copied().fold(0.0, f64::max);
    PoseSpread {
        mean_deg: mean,
        var_deg2: var,
        max_deg: max,
        failed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::axis_angle;

    #[test]
    fn quantile_is_the_conformal_rank() {
        // n = 9, α = 0.2: ⌈10 · 0.8⌉ = 8th smallest.
        let scores = [9.0, 1.0, 8.0, 2.0, 7.0, 3.0, 6.0, 4.0, 5.0];
        let c = KeypointCalibration::fit(&scores, 0.2).unwrap();
        assert_eq!(c.quantile, 8.0);
        assert_eq!(c.scores, 9);
        // n = 99, α = 0.1: ⌈100 · 0.9⌉ = 90th smallest.
        let scores: Vec<f64> = (1..=99).map(f64::from).collect();
        assert_eq!(
            KeypointCalibration::fit(&scores, 0.1).unwrap().quantile,
            90.0
        );
        // NaN scores are left out.
        let c = KeypointCalibration::fit(&[1.0, f64::NAN, 2.0, 3.0, 4.0], 0.5).unwrap();
        assert_eq!((c.quantile, c.scores), (3.0, 4));
    }

    #[test]
    fn too_few_scores_and_bad_alpha_are_errors() {
        assert!(matches!(
            KeypointCalibration::fit(&[1.0, 2.0], 0.1),
            Err(ConformalError::TooFewScores { needed: 3, .. })
        ));
        assert!(matches!(
            KeypointCalibration::fit(&[1.0; 10], 0.0),
            Err(ConformalError::BadAlpha { .. })
        ));
        assert!(matches!(
            KeypointCalibration::fit(&[1.0; 10], f64::NAN),
            Err(ConformalError::BadAlpha { .. })
        ));
    }

    #[test]
    fn sets_scale_with_confidence_and_crop() {
        let c = KeypointCalibration {
            alpha: 0.1,
            quantile: 2.0,
            scores: 10,
        };
        // q = 2 cells, s = 0.5: 4 cells; at 0.25 cells per px (a 128 px crop, 32 cells): 16 px.
        assert_eq!(c.radius_px(0.5, 1.0), 4.0);
        assert_eq!(c.radius_px(0.5, 0.25), 16.0);
        assert_eq!(c.radius_px(0.0, 1.0), f64::INFINITY);
        let p = Point2::new(10.0, 10.0);
        assert!(c.covers(p, 0.5, Point2::new(25.9, 10.0), 0.25));
        assert!(!c.covers(p, 0.5, Point2::new(26.1, 10.0), 0.25));
        // An instance is covered when all of its keypoints are; its score is their maximum.
        let inst = [
            (p, 0.5, Point2::new(12.0, 10.0)),
            (p, 0.9, Point2::new(10.0, 15.0)),
        ];
        assert_eq!(
            instance_score(&inst, 0.25),
            (0.5f64 * 2.0 * 0.25).max(0.9 * 5.0 * 0.25)
        );
        assert!(c.covers_all(&inst, 0.25));
        let miss = [inst[0], (p, 0.9, Point2::new(10.0, 20.0))];
        assert!(!c.covers_all(&miss, 0.25));
        assert!(instance_score(&[], 1.0).is_nan());
    }

    #[test]
    fn coverage_matches_one_minus_alpha_on_exchangeable_data() {
        // Instances of 8 keypoints with errors drawn from one distribution for calibration and
        // test, crops of random size: the share of test instances with every keypoint in its set
        // is within ±2 % of 1 − α.
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let mut draw = |n: usize| -> Vec<(Vec<KeypointTruth>, f64)> {
            (0..n)
                .map(|_| {
                    let side: f64 = rng.random_range(40.0..300.0);
                    let kps = (0..8)
                        .map(|_| {
                            let s: f64 = rng.random_range(0.05..1.0);
                            let sigma = side / 32.0 * (1.0 + 4.0 * (1.0 - s));
                            let e = Point2::new(
                                sigma * (rng.random::<f64>() - 0.5) * 3.0,
                                sigma * (rng.random::<f64>() - 0.5) * 3.0,
                            );
                            (Point2::new(0.0, 0.0), s, e)
                        })
                        .collect();
                    (kps, 32.0 / side)
                })
                .collect()
        };
        let cal = draw(2000);
        let test = draw(20000);
        for alpha in [0.05, 0.1, 0.2] {
            let scores: Vec<f64> = cal.iter().map(|(k, c)| instance_score(k, *c)).collect();
            let c = KeypointCalibration::fit(&scores, alpha).unwrap();
            let covered = test.iter().filter(|(k, cpp)| c.covers_all(k, *cpp)).count();
            let coverage = covered as f64 / test.len() as f64;
            assert!(
                (coverage - (1.0 - alpha)).abs() < 0.02,
                "α {alpha}: {coverage}"
            );
        }
    }

    fn scene() -> (Intrinsics, Vec<Vector3<f64>>, Pose, Vec<Point2<f64>>) {
        let k = Intrinsics::from_k(&[572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0]).unwrap();
        let model: Vec<Vector3<f64>> = [
            [-40.0, -30.0, -20.0],
            [40.0, -30.0, -20.0],
            [40.0, 30.0, -20.0],
            [-40.0, 30.0, -20.0],
            [-40.0, -30.0, 25.0],
            [40.0, -30.0, 25.0],
            [40.0, 30.0, 25.0],
            [-40.0, 30.0, 25.0],
        ]
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]))
        .collect();
        let pose = Pose::new(
            axis_angle(Vector3::new(0.3, 1.0, 0.2), 0.7),
            Vector3::new(20.0, -10.0, 600.0),
        );
        let px = model
            .iter()
            .map(|x| k.project(&pose.transform(x)).unwrap())
            .collect();
        (k, model, pose, px)
    }

    #[test]
    fn spread_is_zero_for_point_sets_and_grows_with_the_radius() {
        let (k, model, pose, px) = scene();
        let s = vec![0.9; model.len()];
        let input = SpreadInput {
            intrinsics: &k,
            model_keypoints_mm: &model,
            keypoints_px: &px,
            confidences: &s,
            pose: &pose,
            cells_per_px: 1.0,
        };
        let at = |q: f64| {
            pose_spread(
                &input,
                &KeypointCalibration {
                    alpha: 0.1,
                    quantile: q,
                    scores: 100,
                },
                &Sampling::default(),
            )
        };
        let zero = at(0.0);
        assert!(zero.max_deg < 1e-6, "{zero:?}");
        assert_eq!(zero.failed, 0);
        let small = at(1.0);
        let large = at(8.0);
        assert!(
            small.mean_deg > 0.0 && small.mean_deg < large.mean_deg,
            "{small:?} {large:?}"
        );
        assert!(small.max_deg >= small.mean_deg && large.var_deg2 > small.var_deg2);
        // Deterministic for a seed.
        assert_eq!(at(8.0), large);
    }

    #[test]
    fn failed_draws_count_as_half_turns() {
        let (k, model, pose, px) = scene();
        // Only three keypoints above the confidence floor: PnP needs four, every draw fails.
        let s: Vec<f64> = (0..model.len())
            .map(|i| if i < 3 { 0.9 } else { 0.1 })
            .collect();
        let spread = pose_spread(
            &SpreadInput {
                intrinsics: &k,
                model_keypoints_mm: &model,
                keypoints_px: &px,
                confidences: &s,
                pose: &pose,
                cells_per_px: 1.0,
            },
            &KeypointCalibration {
                alpha: 0.1,
                quantile: 1.0,
                scores: 100,
            },
            &Sampling {
                poses: 5,
                ..Sampling::default()
            },
        );
        assert_eq!(spread.failed, 5);
        assert_eq!(
            (spread.mean_deg, spread.var_deg2, spread.max_deg),
            (180.0, 0.0, 180.0)
        );
    }
}
