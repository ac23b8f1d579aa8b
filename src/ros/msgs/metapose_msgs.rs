//! `metapose_msgs` (the `.msg` files in `msg/`): verdicts, re-estimation requests, ground truth.

use serde::{Deserialize, Serialize};

use super::geometry_msgs::Pose;
use super::std_msgs::Header;
use super::vision_msgs::BoundingBox2D;

/// `metapose_msgs/PoseFailure`: the verdict on one object's pose (see `msg/PoseFailure.msg`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseFailure {
    /// Id of the input `Detection2D`.
    pub id: String,
    /// Object name ("" if unknown).
    pub class_id: String,
    /// BOP object id (0 if unknown).
    pub object_id: u32,
    /// Input box, px.
    pub bbox: BoundingBox2D,
    /// False when no pose could be estimated.
    pub pose_valid: bool,
    /// The pose, model → camera, m (identity when not valid): PnP's, or the repair's.
    pub pose: Pose,
    /// Calibrated P(rotation error > `tau_deg`); NaN when unscored.
    pub failure_probability: f64,
    /// Decision threshold t*; NaN when there is no detector.
    pub threshold: f64,
    /// τ, degrees.
    pub tau_deg: f64,
    /// [`PoseFailure::ACCEPTED`], [`PoseFailure::REJECTED`] or [`PoseFailure::UNSCORED`].
    pub verdict: u8,
    /// `ok` or the machine-readable reason.
    pub status: String,
    /// Human-readable detail of a non-ok status.
    pub reason: String,
    /// Keypoints above the confidence threshold given to PnP.
    pub keypoints_used: u32,
    /// PnP inliers.
    pub inliers: u32,
    /// P(translation error > share · diameter); NaN without a translation detector.
    pub translation_failure_probability: f64,
    /// The translation detector's threshold; NaN without one.
    pub translation_threshold: f64,
    /// `pose` is the repair's; the flagged PnP pose is `original_pose`.
    pub repaired: bool,
    /// The PnP pose on all keypoints used, model → camera, m (= `pose` when not repaired).
    pub original_pose: Pose,
    /// Its P(rotation error > `tau_deg`); NaN when unscored.
    pub original_failure_probability: f64,
    /// The pose's track in the fixed frame (`fixed_frame`); 0 when not tracked.
    pub track_id: u32,
    /// The track had a consensus of its earlier frames.
    pub consensus_valid: bool,
    /// That consensus in this image's camera frame, model → camera, m (identity when not
    /// valid).
    pub consensus_pose: Pose,
    /// Rotation from `pose` to the consensus up to symmetry, degrees; NaN without one.
    pub consensus_rotation_deg: f64,
    /// Translation from `pose` to the consensus, m; NaN without one.
    pub consensus_translation_m: f64,
    /// Share of the track's earlier frames that agree with the consensus.
    pub track_agreement: f64,
    /// `failure_probability` and `threshold` are the temporal detector's.
    pub temporal_detector: bool,
    /// The single-frame detector's probability (= `failure_probability` without the temporal
    /// detector).
    pub single_frame_failure_probability: f64,
    /// Accepted by the detector, held back by the stability gate.
    pub held_by_stability_gate: bool,
}

impl PoseFailure {
    /// Trust the pose.
    pub const ACCEPTED: u8 = 0;
    /// Predicted failure.
    pub const REJECTED: u8 = 1;
    /// Could not be scored.
    pub const UNSCORED: u8 = 2;
}

/// `metapose_msgs/PoseFailureArray`: every object of one image, in input order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseFailureArray {
    /// The image's header.
    pub header: Header,
    /// One per input detection.
    pub objects: Vec<PoseFailure>,
    /// Last input received → publication, ms.
    pub latency_ms: f64,
}

/// `metapose_msgs/ReestimationRequest`: estimate this object again.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ReestimationRequest {
    /// The image's header.
    pub header: Header,
    /// Id of the input detection.
    pub id: String,
    /// Object name.
    pub class_id: String,
    /// BOP object id (0 if unknown).
    pub object_id: u32,
    /// Where the object was seen, px.
    pub bbox: BoundingBox2D,
    /// Whether `rejected_pose` holds a pose.
    pub pose_valid: bool,
    /// The rejected pose, m.
    pub rejected_pose: Pose,
    /// NaN when unscored.
    pub failure_probability: f64,
    /// `predicted_failure` (rotation), `predicted_translation_failure` (only the translation
    /// detector rejected the pose), `unstable_track` (only the stability gate held it back) or
    /// the status of an unscored object.
    pub reason: String,
}

/// `metapose_msgs/ObjectGroundTruth`: one instance's ground truth.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectGroundTruth {
    /// BOP object id.
    pub object_id: u32,
    /// Index in the image's `scene_gt` list.
    pub instance: u32,
    /// Model → camera, m.
    pub pose: Pose,
    /// Visible fraction.
    pub visib_fract: f64,
    /// Box of the visible part, px.
    pub bbox_visib: BoundingBox2D,
}

/// `metapose_msgs/GroundTruthArray`: ground truth of one image.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GroundTruthArray {
    /// The image's header.
    pub header: Header,
    /// BOP scene id.
    pub scene_id: u32,
    /// BOP image id.
    pub im_id: u32,
    /// Instances.
    pub objects: Vec<ObjectGroundTruth>,
}
