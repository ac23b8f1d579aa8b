//! Repair of a flagged pose (not in the paper, which stops at flagging): alternative poses from
//! PnP on keypoint subsets that leave out the keypoints least consistent with the flagged pose,
//! each to be scored by the same failure detector; the least likely to have failed replaces the
//! flagged pose when the detector accepts it.
//!
//! Hypotheses, for the keypoints PnP used (weight > 0): every subset that leaves one of them
//! out, and the one that leaves out the two with the largest reprojection residual at the
//! flagged pose (`d_repr` without the t_z factor). Each is solved by the same RANSAC PnP.
//!
//! A hypothesis replaces the flagged pose only when the detector is clearly more confident in
//! it ([`Acceptance`]): below the threshold in force, and at most `max_ratio` times the flagged
//! pose's failure probability. Without the ratio, hypotheses that just cross the threshold
//! turn a success into a failure about half as often as they repair one.

use nalgebra::{Point2, Vector3};

use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::pnp::{solve_ransac, PnpParams, PnpProblem};

/// One alternative pose and the keypoints it leaves out.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    /// The pose PnP found without them (model → camera, mm).
    pub pose: Pose,
    /// Indices of the left-out keypoints, ascending.
    pub left_out: Vec<usize>,
    /// Indices of that PnP's inliers.
    pub inliers: Vec<usize>,
}

/// Whether the pipeline repairs flagged poses (`repair` parameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RepairMode {
    /// Flagged poses stay as they are.
    #[default]
    Off,
    /// PnP on keypoint subsets ([`hypotheses`]), scored by the same detector.
    Geometric,
}

impl std::str::FromStr for RepairMode {
    type Err = String;
    /// `off` or `geometric`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "off" => Ok(RepairMode::Off),
            "geometric" => Ok(RepairMode::Geometric),
            "recrop" => Err("repair \"recrop\" (a network pass on a re-centred crop) is not built; expected off or geometric".into()),
            _ => Err(format!("repair {s:?}: expected off or geometric")),
        }
    }
}

/// When a hypothesis may replace a flagged pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Acceptance {
    /// The detector's threshold in force: the hypothesis must score below it.
    pub threshold: f64,
    /// And at most this multiple of the flagged pose's failure probability (in (0, 1]).
    pub max_ratio: f64,
}

/// The default [`Acceptance::max_ratio`]: the replacement must halve the failure probability.
pub const DEFAULT_MAX_RATIO: f64 = 0.5;

/// The alternative poses for a flagged `pose` solved from `image_points_px` (undistorted) and
/// `weights` (0 = not used). Subsets with fewer than 5 used keypoints, and subsets PnP cannot
/// solve, give no hypothesis.
pub fn hypotheses(
    intrinsics: &Intrinsics,
    model_keypoints_mm: &[Vector3<f64>],
    image_points_px: &[Point2<f64>],
    weights: &[f64],
    pose: &Pose,
    params: &PnpParams,
) -> Vec<Hypothesis> {
    let used: Vec<usize> = (0..weights.len()).filter(|&i| weights[i] > 0.0).collect();
    if used.len() < 5 {
        return Vec::new();
    }
    let residual = |i: usize| {
        intrinsics
            .project(&pose.transform(&model_keypoints_mm[i]))
            .map_or(f64::INFINITY, |p| (p - image_points_px[i]).norm())
    };
    let mut by_residual = used.clone();
    by_residual.sort_by(|&a, &b| residual(b).total_cmp(&residual(a)));
    let mut subsets: Vec<Vec<usize>> = used.iter().map(|&i| vec![i]).collect();
    if used.len() >= 6 {
        let mut two = vec![by_residual[0], by_residual[1]];
        two.sort_unstable();
        subsets.push(two);
    }
    subsets
        .into_iter()
        .filter_map(|left_out| {
            let w: Vec<f64> = weights
                .iter()
                .enumerate()
                .map(|(i, &w)| if left_out.contains(&i) { 0.0 } else { w })
                .collect();
            let sol = solve_ransac(
                &PnpProblem {
                    intrinsics,
                    object_points_mm: model_keypoints_mm,
                    image_points_px,
                    weights: Some(&w),
                },
                params,
            )
            .ok()?;
            Some(Hypothesis {
                pose: sol.pose,
                left_out,
                inliers: sol.inliers,
            })
        })
        .collect()
}

/// The hypothesis with the lowest score (a failure probability), with its score, if
/// `acceptance` lets it replace a flagged pose whose score is `flagged_p`; hypotheses whose
/// score is not finite are passed over.
pub fn best_accepted(
    hypotheses: &[Hypothesis],
    score: impl Fn(&Pose) -> f64,
    flagged_p: f64,
    acceptance: Acceptance,
) -> Option<(&Hypothesis, f64)> {
    hypotheses
        .iter()
        .map(|h| (h, score(&h.pose)))
        .filter(|(_, p)| p.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .filter(|(_, p)| *p < acceptance.threshold && *p <= acceptance.max_ratio * flagged_p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{axis_angle, rotation_error_deg};

    #[test]
    fn leaving_out_the_corrupted_keypoint_recovers_the_pose() {
        let k = Intrinsics::from_k(&[600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]).unwrap();
        let truth = Pose::new(
            axis_angle(Vector3::new(0.3, 1.0, 0.2).normalize(), 0.7),
            Vector3::new(30.0, -20.0, 700.0),
        );
        let model: Vec<Vector3<f64>> = [
            [-50.0, -40.0, -30.0],
            [50.0, -40.0, -30.0],
            [50.0, 40.0, -30.0],
            [-50.0, 40.0, -30.0],
            [-40.0, -30.0, 35.0],
            [40.0, -30.0, 35.0],
            [40.0, 30.0, 35.0],
            [-40.0, 30.0, 35.0],
        ]
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]))
        .collect();
        let mut px: Vec<Point2<f64>> = model
            .iter()
            .map(|x| k.project(&truth.transform(x)).unwrap())
            .collect();
        // Keypoint 5 is 12 px off, just inside an inlier threshold of 20 px: the flagged pose
        // uses it and is bent by it.
        px[5] += nalgebra::Vector2::new(12.0, -9.0);
        let params = PnpParams {
            reprojection_px: 20.0,
            ..Default::default()
        };
        let weights = vec![1.0; 8];
        let flagged = solve_ransac(
            &PnpProblem {
                intrinsics: &k,
                object_points_mm: &model,
                image_points_px: &px,
                weights: Some(&weights),
            },
            &params,
        )
        .unwrap()
        .pose;
        let bent = rotation_error_deg(&flagged.rotation, &truth.rotation);
        assert!(bent > 0.5, "{bent}");
        let hyps = hypotheses(&k, &model, &px, &weights, &flagged, &params);
        // 8 leave-one-out subsets and the leave-two-out one.
        assert_eq!(hyps.len(), 9);
        let without_5 = hyps.iter().find(|h| h.left_out == [5]).unwrap();
        assert!(rotation_error_deg(&without_5.pose.rotation, &truth.rotation) < 1e-6);
        assert!(!without_5.inliers.contains(&5));
        // A score that knows the truth picks it; nothing below the threshold picks nothing,
        // nor a best score above max_ratio times the flagged pose's.
        let err = |p: &Pose| rotation_error_deg(&p.rotation, &truth.rotation);
        let accept = |threshold, max_ratio| Acceptance {
            threshold,
            max_ratio,
        };
        let (best, e) = best_accepted(&hyps, err, 2.0, accept(1.0, 0.5)).unwrap();
        assert!(best.left_out.contains(&5) && e < 1e-6);
        assert!(best_accepted(&hyps, |_| 0.9, 1.0, accept(0.5, 1.0)).is_none());
        assert!(best_accepted(&hyps, |_| 0.3, 0.8, accept(0.5, 0.5)).is_some());
        assert!(best_accepted(&hyps, |_| 0.3, 0.5, accept(0.5, 0.5)).is_none());
        // Too few used keypoints: no hypotheses.
        let few = [1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        assert!(hypotheses(&k, &model, &px, &few, &flagged, &params).is_empty());
    }
}
