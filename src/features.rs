//! Render-free Meta Pose features: the self-consistency of predicted keypoints under the PnP
//! pose (paper §3.2).
//!
//! For K predicted keypoints x_i (px, undistorted image, OpenCV convention) with confidences s_i,
//! model keypoints X_i (mm) and the PnP pose (R̂, t̂) with depth t_z (m):
//! - `d_rel[i,j]  = t_z · ‖x_i − x_j‖` for every ordered pair i ≠ j (K² − K values, row-major
//!   over (i, j) skipping the diagonal),
//! - `d_repr[i]   = t_z · ‖x_i − π(K, R̂, t̂, X_i)‖` (K values),
//! - `u[i]        = 1 − s_i` (K values).
//!
//! Multiplying pixel distances by t_z (in metres, so values are px·m) makes them independent of
//! the object's distance: an object twice as far is half as large in the image. Every keypoint
//! takes part, also those PnP left out. Column order is [`feature_names`]'s.

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::mask::MaskConsistency;

/// Why features could not be computed for a detection.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    /// The keypoint lists disagree in length with the object's model keypoints.
    #[error("keypoint count mismatch: model has {model}, prediction has {predicted} points and {confidences} confidences")]
    CountMismatch {
        /// Model keypoints.
        model: usize,
        /// Predicted image keypoints.
        predicted: usize,
        /// Predicted confidences.
        confidences: usize,
    },
    /// A predicted keypoint or confidence is NaN or infinite.
    #[error("non-finite {what} for keypoint {index}")]
    NonFinite {
        /// "keypoint" or "confidence".
        what: &'static str,
        /// Keypoint index.
        index: usize,
    },
    /// The pose has no positive depth, so the scale normalisation is undefined.
    #[error("pose depth t_z = {t_z_mm} mm is not positive")]
    NonPositiveDepth {
        /// The pose's t_z, mm.
        t_z_mm: f64,
    },
    /// A model keypoint is at or behind the camera under the pose.
    #[error("model keypoint {index} projects from behind the camera under the pose")]
    BehindCamera {
        /// Keypoint index.
        index: usize,
    },
}

/// What the render-free features are computed from.
#[derive(Debug, Clone, Copy)]
pub struct FeatureInput<'a> {
    /// Pinhole intrinsics of the undistorted image, px.
    pub intrinsics: &'a Intrinsics,
    /// The estimated pose (model → camera, mm).
    pub pose: &'a Pose,
    /// The object's model keypoints, mm, in model-card order.
    pub model_keypoints_mm: &'a [Vector3<f64>],
    /// Predicted keypoints, px, same order.
    pub keypoints_px: &'a [Point2<f64>],
    /// Predicted confidences s ∈ [0, 1] (heatmap peaks), same order.
    pub confidences: &'a [f64],
}

/// Number of render-free features for K keypoints: (K² − K) + K + K = K² + K.
pub const fn feature_count(k: usize) -> usize {
    k * k + k
}

/// Column names for K keypoints: `d_rel[i,j]` (i ≠ j, row-major), then `d_repr[i]`, then `u[i]`.
pub fn feature_names(k: usize) -> Vec<String> {
    let mut names = Vec::with_capacity(feature_count(k));
    for i in 0..k {
        for j in 0..k {
            if i != j {
                names.push(format!("d_rel[{i},{j}]"));
            }
        }
    }
    names.extend((0..k).map(|i| format!("d_repr[{i}]")));
    names.extend((0..k).map(|i| format!("u[{i}]")));
    names
}

/// Writes the render-free features into `out` (cleared first), in [`feature_names`] order.
///
/// # Errors
/// [`FeatureError`] for mismatched lengths, non-finite keypoints or confidences, t_z ≤ 0, or a
/// model keypoint behind the camera.
pub fn render_free_into(input: &FeatureInput<'_>, out: &mut Vec<f64>) -> Result<(), FeatureError> {
    let k = input.model_keypoints_mm.len();
    if input.keypoints_px.len() != k || input.confidences.len() != k {
        return Err(FeatureError::CountMismatch {
            model: k,
            predicted: input.keypoints_px.len(),
            confidences: input.confidences.len(),
        });
    }
    for (index, (p, s)) in input.keypoints_px.iter().zip(input.confidences).enumerate() {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(FeatureError::NonFinite {
                what: "keypoint",
                index,
            });
        }
        if !s.is_finite() {
            return Err(FeatureError::NonFinite {
                what: "confidence",
                index,
            });
        }
    }
    let t_z_mm = input.pose.translation_mm.z;
    if !(t_z_mm > 0.0) {
        return Err(FeatureError::NonPositiveDepth { t_z_mm });
    }
    let t_z_m = t_z_mm * 1e-3;
    out.clear();
    out.reserve(feature_count(k));
    let x = input.keypoints_px;
    for i in 0..k {
        for j in 0..k {
            if i != j {
                out.push(t_z_m * (x[i] - x[j]).norm());
            }
        }
    }
    for (i, model) in input.model_keypoints_mm.iter().enumerate() {
        let proj = input
            .intrinsics
            .project(&input.pose.transform(model))
            .ok_or(FeatureError::BehindCamera { index: i })?;
        out.push(t_z_m * (x[i] - proj).norm());
    }
    out.extend(input.confidences.iter().map(|s| 1.0 - s));
    Ok(())
}

/// The render-free features as a new vector; see [`render_free_into`].
///
/// # Errors
/// As [`render_free_into`].
pub fn render_free(input: &FeatureInput<'_>) -> Result<Vec<f64>, FeatureError> {
    let mut out = Vec::new();
    render_free_into(input, &mut out)?;
    Ok(out)
}

/// What Meta Pose-Full adds to a detection: the network's keypoints on a render of the object
/// at the estimated pose (same crop as the image's) and the mask consistency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderCheck {
    /// Keypoints predicted on the render, `[u, v, s]` (px, confidence), model-card order.
    pub keypoints: Vec<[f64; 3]>,
    /// Observed mask against the rendered one.
    pub mask: MaskConsistency,
}

/// Column names of Meta Pose-Full for K keypoints: [`feature_names`], then `d_render[i]`,
/// `d_center[i]`, `mask_chamfer`, `mask_coverage`.
pub fn full_feature_names(k: usize) -> Vec<String> {
    let mut names = feature_names(k);
    names.extend((0..k).map(|i| format!("d_render[{i}]")));
    names.extend((0..k).map(|i| format!("d_center[{i}]")));
    names.push("mask_chamfer".into());
    names.push("mask_coverage".into());
    names
}

/// Meta Pose-Full's features, in [`full_feature_names`] order: the render-free ones, then per
/// keypoint `d_render = t_z · ‖x_im − x_render‖` and `d_center = t_z · mean(‖x_im − c‖,
/// ‖x_repr − c‖, ‖x_render − c‖)` with `c` the centroid of the three, then `t_z · chamfer`
/// (px·m) and the boundary coverage (t_z in metres, as the render-free features).
///
/// # Errors
/// As [`render_free_into`], and [`FeatureError::CountMismatch`] when the render's keypoints
/// differ in number from the model's; a non-finite render keypoint is
/// [`FeatureError::NonFinite`] with `what = "render keypoint"`.
pub fn full_features(
    input: &FeatureInput<'_>,
    check: &RenderCheck,
) -> Result<Vec<f64>, FeatureError> {
    let mut out = Vec::new();
    render_free_into(input, &mut out)?;
    extend_with_render_check(input, check, &mut out)?;
    Ok(out)
}

/// Appends what [`full_features`] adds to a render-free row already in `out` (from
/// [`render_free_into`] on the same input), so that a caller holding that row does not compute
/// it twice. On error `out` is left as it was.
///
/// # Errors
/// As [`full_features`], for the render check's part.
pub fn extend_with_render_check(
    input: &FeatureInput<'_>,
    check: &RenderCheck,
    out: &mut Vec<f64>,
) -> Result<(), FeatureError> {
    let k = input.model_keypoints_mm.len();
    if check.keypoints.len() != k {
        return Err(FeatureError::CountMismatch {
            model: k,
            predicted: check.keypoints.len(),
            confidences: check.keypoints.len(),
        });
    }
    let t_z_m = input.pose.translation_mm.z * 1e-3;
    let mut centre = Vec::with_capacity(k);
    let mut render = Vec::with_capacity(k);
    for (i, (x, model)) in input
        .keypoints_px
        .iter()
        .zip(input.model_keypoints_mm)
        .enumerate()
    {
        let r = Point2::new(check.keypoints[i][0], check.keypoints[i][1]);
        if !(r.x.is_finite() && r.y.is_finite()) {
            return Err(FeatureError::NonFinite {
                what: "render keypoint",
                index: i,
            });
        }
        let repr = input
            .intrinsics
            .project(&input.pose.transform(model))
            .ok_or(FeatureError::BehindCamera { index: i })?;
        render.push(t_z_m * (x - r).norm());
        let c = Point2::from((x.coords + repr.coords + r.coords) / 3.0);
        centre.push(t_z_m * ((x - c).norm() + (repr - c).norm() + (r - c).norm()) / 3.0);
    }
    out.extend(render);
    out.extend(centre);
    out.push(t_z_m * check.mask.chamfer_px);
    out.push(check.mask.coverage);
    Ok(())
}

/// The max-confidence baseline's score: u* = max_i (1 − s_i) (higher = more likely failure).
pub fn max_uncertainty(confidences: &[f64]) -> f64 {
    confidences
        .iter()
        .map(|s| 1.0 - s)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Names of [`translation_features`], in order.
pub const TRANSLATION_FEATURE_NAMES: [&str; 6] = [
    "log_box_scale",
    "log_spread_ratio",
    "box_offset_x",
    "box_offset_y",
    "centroid_offset_x",
    "centroid_offset_y",
];

/// Features that see translation (above all depth) errors, which the rotation features barely
/// do: PnP fits the keypoints, so a wrong depth shows as disagreement between the model's
/// projected size and position at the pose and what the image says about the object:
/// - `log_box_scale`: ln of the detection box's size √(w·h) over that of the box around the
///   model keypoints projected at the pose (1 → 0 for a right depth; a pose too far gives > 0),
/// - `log_spread_ratio`: ln of the predicted keypoints' RMS spread about their centroid over
///   the projected model keypoints' spread,
/// - `box_offset_x|y`: detection box centre minus projected keypoint box centre, over √(w·h),
/// - `centroid_offset_x|y`: predicted keypoint centroid minus projected keypoint centroid, over
///   √(w·h).
///
/// `bbox_px` is the detection `[x, y, w, h]` (px). `None` when the box or a spread is empty, a
/// model keypoint projects behind the camera, or the inputs are not finite.
pub fn translation_features(input: &FeatureInput<'_>, bbox_px: [f64; 4]) -> Option<[f64; 6]> {
    let k = input.model_keypoints_mm.len();
    if k == 0 || input.keypoints_px.len() != k {
        return None;
    }
    let projected: Vec<Point2<f64>> = input
        .model_keypoints_mm
        .iter()
        .map(|x| input.intrinsics.project(&input.pose.transform(x)))
        .collect::<Option<_>>()?;
    let size = (bbox_px[2] * bbox_px[3]).sqrt();
    let (lo, hi) = projected.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), p| {
            (
                [lo[0].min(p.x), lo[1].min(p.y)],
                [hi[0].max(p.x), hi[1].max(p.y)],
            )
        },
    );
    let projected_size = ((hi[0] - lo[0]) * (hi[1] - lo[1])).sqrt();
    let centroid = |pts: &[Point2<f64>]| {
        let n = pts.len() as f64;
        let (sx, sy) = pts.iter().fold((0.0, 0.0), |(x, y), p| (x + p.x, y + p.y));
        Point2::new(sx / n, sy / n)
    };
    let spread = |pts: &[Point2<f64>], c: Point2<f64>| {
        (pts.iter().map(|p| (p - c).norm_squared()).sum::<f64>() / pts.len() as f64).sqrt()
    };
    let (cp, cq) = (centroid(input.keypoints_px), centroid(&projected));
    let (sp, sq) = (spread(input.keypoints_px, cp), spread(&projected, cq));
    let box_centre = Point2::new(bbox_px[0] + 0.5 * bbox_px[2], bbox_px[1] + 0.5 * bbox_px[3]);
    let projected_centre = Point2::new(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
    let out = [
        (size / projected_size).ln(),
        (sp / sq).ln(),
        (box_centre.x - projected_centre.x) / size,
        (box_centre.y - projected_centre.y) / size,
        (cp.x - cq.x) / size,
        (cp.y - cq.y) / size,
    ];
    out.iter().all(|v| v.is_finite()).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// Identity rotation, object 2 m away: a model point (X, Y, 0) mm projects to
    /// (320 + X/4, 240 + Y/4) px; four model keypoints on a 40 mm square.
    fn four_keypoint_case() -> (Intrinsics, Pose, [Vector3<f64>; 4]) {
        let k = Intrinsics::from_k(&[500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]).unwrap();
        let pose = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 2000.0));
        let model = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(40.0, 0.0, 0.0),
            Vector3::new(0.0, 40.0, 0.0),
            Vector3::new(40.0, 40.0, 0.0),
        ];
        (k, pose, model)
    }

    /// A constructed 4-keypoint case computed by hand.
    #[test]
    fn hand_computed_four_keypoints() {
        let (k, pose, model) = four_keypoint_case();
        // Reprojections: (320, 240), (330, 240), (320, 250), (330, 250).
        // Predictions: keypoint 3 is off by (3, 4) px → d_repr = 2 m · 5 px = 10.
        let pred = [
            Point2::new(320.0, 240.0),
            Point2::new(330.0, 240.0),
            Point2::new(320.0, 250.0),
            Point2::new(333.0, 254.0),
        ];
        let conf = [0.9, 0.8, 0.75, 0.2];
        let f = render_free(&FeatureInput {
            intrinsics: &k,
            pose: &pose,
            model_keypoints_mm: &model,
            keypoints_px: &pred,
            confidences: &conf,
        })
        .unwrap();
        assert_eq!(f.len(), 20);
        assert_eq!(feature_names(4).len(), 20);
        let d03 = 2.0 * (13.0f64 * 13.0 + 14.0 * 14.0).sqrt();
        let d13 = 2.0 * (3.0f64 * 3.0 + 14.0 * 14.0).sqrt();
        let d23 = 2.0 * (13.0f64 * 13.0 + 4.0 * 4.0).sqrt();
        let d12 = 2.0 * 200.0f64.sqrt();
        #[rustfmt::skip]
        let expect = [
            // d_rel[0,1], [0,2], [0,3], [1,0], [1,2], [1,3], [2,0], [2,1], [2,3], [3,0], [3,1], [3,2]
            20.0, 20.0, d03, 20.0, d12, d13, 20.0, d12, d23, d03, d13, d23,
            // d_repr[0..4]
            0.0, 0.0, 0.0, 10.0,
            // u[0..4]
            0.1, 0.2, 0.25, 0.8,
        ];
        for (i, (a, b)) in f.iter().zip(expect.iter()).enumerate() {
            assert!((a - b).abs() < 1e-12, "{}: {a} vs {b}", feature_names(4)[i]);
        }
        assert_eq!(feature_names(4)[2], "d_rel[0,3]");
        assert_eq!(feature_names(4)[15], "d_repr[3]");
        assert!((max_uncertainty(&conf) - 0.8).abs() < 1e-15);
    }

    #[test]
    fn full_features_by_hand() {
        let (k, pose, model) = four_keypoint_case();
        // Reprojections (320, 240), (330, 240), (320, 250), (330, 250); image keypoints on them
        // except keypoint 1 (+6 px in u); render keypoints on them except keypoint 2 (+3 px in v).
        let pred = [
            Point2::new(320.0, 240.0),
            Point2::new(336.0, 240.0),
            Point2::new(320.0, 250.0),
            Point2::new(330.0, 250.0),
        ];
        let conf = [0.9; 4];
        let check = RenderCheck {
            keypoints: vec![
                [320.0, 240.0, 0.9],
                [330.0, 240.0, 0.9],
                [320.0, 253.0, 0.9],
                [330.0, 250.0, 0.9],
            ],
            mask: MaskConsistency {
                chamfer_px: 1.5,
                coverage: 0.75,
                boundary_points: 40,
                source: crate::mask::MaskSource::Head,
            },
        };
        let input = FeatureInput {
            intrinsics: &k,
            pose: &pose,
            model_keypoints_mm: &model,
            keypoints_px: &pred,
            confidences: &conf,
        };
        let f = full_features(&input, &check).unwrap();
        let names = full_feature_names(4);
        assert_eq!(f.len(), names.len());
        assert_eq!(f.len(), 20 + 4 + 4 + 2);
        let free = render_free(&input).unwrap();
        assert_eq!(f[..20], free[..]);
        // Extending a render-free row gives the same full row.
        let mut row = free.clone();
        extend_with_render_check(&input, &check, &mut row).unwrap();
        assert_eq!(row, f);
        // d_render = 2 m · (0, 6, 3, 0) px.
        assert_eq!(f[20..24], [0.0, 12.0, 6.0, 0.0]);
        assert_eq!(names[20], "d_render[0]");
        // d_center, keypoint 1: points (336, 240), (330, 240), (330, 240) → centroid (332, 240);
        // distances 4, 2, 2 → mean 8/3 px · 2 m. Keypoint 2: (320, 250), (320, 250),
        // (320, 253) → centroid (320, 251); distances 1, 1, 2 → 4/3 · 2.
        let expect = [0.0, 16.0 / 3.0, 8.0 / 3.0, 0.0];
        for (a, b) in f[24..28].iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        assert_eq!(names[24], "d_center[0]");
        assert_eq!(f[28..], [3.0, 0.75]);
        assert_eq!(names[28..], ["mask_chamfer", "mask_coverage"]);
        let short = RenderCheck {
            keypoints: vec![[0.0; 3]; 3],
            ..check
        };
        assert!(matches!(
            full_features(&input, &short),
            Err(FeatureError::CountMismatch { .. })
        ));
    }

    #[test]
    fn distance_normalisation_makes_features_scale_free() {
        let k = Intrinsics::from_k(&[600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]).unwrap();
        let model = [
            Vector3::new(30.0, -10.0, 5.0),
            Vector3::new(-20.0, 25.0, -10.0),
            Vector3::new(5.0, 5.0, 40.0),
            Vector3::new(-15.0, -30.0, 20.0),
        ];
        let feats = |z: f64| {
            let pose = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, z));
            let pred: Vec<Point2<f64>> = model
                .iter()
                .map(|m| k.project(&pose.transform(m)).unwrap())
                .collect();
            render_free(&FeatureInput {
                intrinsics: &k,
                pose: &pose,
                model_keypoints_mm: &model,
                keypoints_px: &pred,
                confidences: &[1.0; 4],
            })
            .unwrap()
        };
        // Far away (object depth ≪ distance), d_rel barely changes with distance.
        let (a, b) = (feats(4000.0), feats(8000.0));
        for i in 0..12 {
            assert!(
                (a[i] - b[i]).abs() < 0.02 * a[i],
                "{i}: {} vs {}",
                a[i],
                b[i]
            );
        }
    }

    #[test]
    fn bad_input_is_a_reason() {
        let k = Intrinsics::from_k(&[600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]).unwrap();
        let model = [Vector3::zeros(); 4];
        let pred = [Point2::new(1.0, 1.0); 4];
        let mk = |pose: &Pose, pred: &[Point2<f64>], conf: &[f64]| {
            render_free(&FeatureInput {
                intrinsics: &k,
                pose,
                model_keypoints_mm: &model,
                keypoints_px: pred,
                confidences: conf,
            })
        };
        let good = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0));
        let behind = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, -500.0));
        assert!(matches!(
            mk(&behind, &pred, &[1.0; 4]),
            Err(FeatureError::NonPositiveDepth { .. })
        ));
        assert!(matches!(
            mk(&good, &pred[..3], &[1.0; 4]),
            Err(FeatureError::CountMismatch { .. })
        ));
        let mut nan = pred;
        nan[1].x = f64::NAN;
        assert_eq!(
            mk(&good, &nan, &[1.0; 4]),
            Err(FeatureError::NonFinite {
                what: "keypoint",
                index: 1
            })
        );
        assert!(matches!(
            mk(&good, &pred, &[1.0, f64::INFINITY, 1.0, 1.0]),
            Err(FeatureError::NonFinite {
                what: "confidence",
                ..
            })
        ));
    }

    #[test]
    fn translation_features_of_a_right_and_a_too_far_pose() {
        let (k, pose, model) = four_keypoint_case();
        // The predictions are the projections and the box is theirs: every feature is 0.
        let pred = [
            Point2::new(320.0, 240.0),
            Point2::new(330.0, 240.0),
            Point2::new(320.0, 250.0),
            Point2::new(330.0, 250.0),
        ];
        let conf = [1.0; 4];
        let input = |pose| FeatureInput {
            intrinsics: &k,
            pose,
            model_keypoints_mm: &model,
            keypoints_px: &pred,
            confidences: &conf,
        };
        let bbox = [320.0, 240.0, 10.0, 10.0];
        let f = translation_features(&input(&pose), bbox).unwrap();
        assert!(f.iter().all(|v| v.abs() < 1e-12), "{f:?}");
        // At 4 m the model projects to a 5 px square at (320..325, 240..245): the box and the
        // keypoints are twice its size (ln 2), their centres 2.5 px = 0.25 box off each way.
        let far = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 4000.0));
        let f = translation_features(&input(&far), bbox).unwrap();
        let ln2 = 2f64.ln();
        let want = [ln2, ln2, 0.25, 0.25, 0.25, 0.25];
        for (got, want) in f.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{f:?}");
        }
        assert_eq!(
            translation_features(&input(&pose), [0.0, 0.0, 0.0, 5.0]),
            None
        );
    }
}
