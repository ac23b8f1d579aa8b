//! The pipeline's answer for one detection, and its stage timings.

use nalgebra::Point2;

use super::{Detection2D, Status};
use crate::features::RenderCheck;
use crate::geometry::Pose;

/// Per-stage durations of one detection, µs (the batched network time is split evenly).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Timings {
    /// Crop + inference + decode, this detection's share of the batch.
    pub keypoints_us: f64,
    /// PnP RANSAC + refinement.
    pub pnp_us: f64,
    /// Feature computation.
    pub features_us: f64,
    /// Detector evaluation.
    pub detector_us: f64,
    /// Meta Pose-Full: rendering the object at the pose (0 when not run).
    pub render_us: f64,
    /// Meta Pose-Full: the network on the render.
    pub render_keypoints_us: f64,
    /// Meta Pose-Full: mask consistency.
    pub mask_us: f64,
    /// The translation detector: its features and score (0 when not run).
    pub translation_us: f64,
    /// Repair of a flagged pose: hypotheses and their scores (0 when not run).
    pub repair_us: f64,
}

/// The pipeline's answer for one detection.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectResult {
    /// Index of the detection in the frame's input order.
    pub detection: usize,
    /// The class id as given.
    pub class_id: String,
    /// BOP object id, when the object is known.
    pub obj_id: Option<u32>,
    /// Keypoints (px, distorted image as the network saw it) and confidences, card order.
    pub keypoints: Vec<(Point2<f64>, f64)>,
    /// The pose (model → camera, mm), when solved: PnP's, or the repair's when
    /// [`ObjectResult::repair`] is set.
    pub pose: Option<Pose>,
    /// Keypoints above the confidence threshold, given to PnP.
    pub keypoints_used: usize,
    /// Indices of the PnP inliers (of the repaired pose's PnP when repaired).
    pub inliers: Vec<usize>,
    /// Failure probability P(rotation error > τ) of `pose`, when scored.
    pub p_fail: Option<f64>,
    /// The rotation detector's decision threshold in force (t*, `thresholds` or the risk gate).
    pub threshold: Option<f64>,
    /// The verdict: `Some(true)` = predicted failure (of the rotation, or of the translation
    /// when the pipeline gates on it), `Some(false)` = accepted.
    pub failed: Option<bool>,
    /// The translation detector's score of `pose`, when the object has one.
    pub translation: Option<TranslationScore>,
    /// Set when repair replaced the flagged PnP pose: what it replaced.
    pub repair: Option<Repaired>,
    /// Scored, or why not.
    pub status: Status,
    /// Stage timings.
    pub timings: Timings,
    /// Render and mask consistency, when the pipeline runs Meta Pose-Full and the pose exists.
    pub render: Option<RenderCheck>,
    /// The render-free feature row of `pose` (what the temporal detector extends); empty when
    /// the features were not computed.
    pub features: Vec<f64>,
    /// Tracking in the fixed frame (`fixed_frame`), when the frame was tracked.
    pub temporal: Option<TemporalOutcome>,
}

/// What tracking in the fixed frame found for one result and did to its verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct TemporalOutcome {
    /// The features against the track's earlier frames.
    pub features: crate::temporal::TemporalFeatures,
    /// The track's consensus in this image's camera frame (model → camera, mm), when any.
    pub consensus_camera: Option<Pose>,
    /// The single-frame failure probability, when the temporal detector replaced it in
    /// [`ObjectResult::p_fail`] (and its t* [`ObjectResult::threshold`]).
    pub single_p_fail: Option<f64>,
    /// The stability gate rejected a pose the detector accepted.
    pub held: bool,
}

impl ObjectResult {
    /// The result of detection `index` before (or instead of) any stage: no keypoints, no pose,
    /// the given status; the object id is looked up in `card`.
    pub fn empty(
        index: usize,
        d: &Detection2D,
        card: &crate::keypoints::ModelCard,
        status: Status,
    ) -> Self {
        Self {
            detection: index,
            class_id: d.class_id.clone(),
            obj_id: card.object(&d.class_id).map(|o| o.id),
            keypoints: Vec::new(),
            pose: None,
            keypoints_used: 0,
            inliers: Vec::new(),
            p_fail: None,
            threshold: None,
            failed: None,
            translation: None,
            repair: None,
            status,
            timings: Timings::default(),
            render: None,
            features: Vec::new(),
            temporal: None,
        }
    }
}

/// The translation detector's answer for one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TranslationScore {
    /// P(translation error > share · diameter).
    pub p_fail: f64,
    /// Its detector's t*.
    pub threshold: f64,
    /// `p_fail ≥ threshold`: predicted translation failure.
    pub failed: bool,
}

/// The flagged PnP pose that repair replaced, and the replacement's origin.
#[derive(Debug, Clone, PartialEq)]
pub struct Repaired {
    /// PnP's pose on every used keypoint (model → camera, mm).
    pub original_pose: Pose,
    /// Its failure probability (at or above the threshold: it was flagged).
    pub original_p_fail: f64,
    /// Its PnP inliers.
    pub original_inliers: Vec<usize>,
    /// The keypoints the replacement's PnP left out, ascending.
    pub left_out: Vec<usize>,
}
