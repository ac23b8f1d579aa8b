//! Why a detection was not scored: the statuses every result carries, with their wire names.

use crate::features::FeatureError;
use crate::keypoints::CropError;
use crate::pnp::PnpError;
use crate::sync::DropReason;

/// Why a detection was not scored (or `Ok`).
///
/// On the wire (records.jsonl's `status` / `reason`, `PoseFailure.status` / `reason`) a status
/// is its [`Status::name`] and its [`Status::reason`] text.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Scored: pose, failure probability and verdict are set.
    Ok,
    /// Pose estimated, but no failure detector for this object and τ.
    NoDetector,
    /// The network does not know the object.
    UnknownObject,
    /// The object is not in the `classes` allow-list.
    ExcludedClass,
    /// The box cannot be cropped (no area, off the image, non-finite).
    BadBox(CropError),
    /// Fewer than 4 keypoints above the confidence threshold.
    TooFewKeypoints,
    /// PnP failed (degenerate keypoints, no consensus, …).
    PnpFailed(PnpError),
    /// Features (or the score on them) could not be computed.
    FeatureFailed(FeatureFailure),
    /// The frame's inputs could not be used (undecodable image, no camera info, no image for
    /// these detections, …).
    BadInput {
        /// Which input, and what was wrong with it.
        reason: InputReason,
        /// Human-readable detail.
        detail: String,
    },
}

/// Why a frame's inputs could not be used: the specific reason of [`Status::BadInput`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum InputReason {
    /// The image message could not be decoded (encoding, size).
    BadImage,
    /// The camera info could not be turned into a camera model.
    BadCameraInfo,
    /// No camera info near the image's stamp.
    NoCameraInfo,
    /// The matcher dropped the detections (no image matched them, or a full queue).
    Dropped(DropReason),
    /// A newer frame arrived while the network was busy (live node only).
    StaleFrame,
    /// The network failed on the whole frame.
    NetworkFailed,
}

impl InputReason {
    /// The reason's name in counters and on the wire (`no_camera_info`, `queue_full`, …).
    pub fn name(self) -> &'static str {
        match self {
            InputReason::BadImage => "bad_image",
            InputReason::BadCameraInfo => "bad_camera_info",
            InputReason::NoCameraInfo => "no_camera_info",
            InputReason::Dropped(d) => d.name(),
            InputReason::StaleFrame => "stale_frame",
            InputReason::NetworkFailed => "network_failed",
        }
    }
}

/// Why the features of a posed detection, or its score, could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureFailure {
    /// The render-free features.
    #[error(transparent)]
    Features(#[from] FeatureError),
    /// Meta Pose-Full's render and mask features.
    #[error("full features: {0}")]
    FullFeatures(FeatureError),
    /// Meta Pose-Full's render check (its error's text: render errors are not `Clone`).
    #[error("render check: {0}")]
    RenderCheck(String),
    /// The translation features (a model keypoint behind the camera, an empty box or spread).
    #[error("translation features: the box or the projected model is degenerate")]
    Translation,
    /// The detector refused the feature row (its error's text).
    #[error("{0}")]
    Detector(String),
}

impl Status {
    /// A status for inputs that could not be used.
    pub fn bad_input(reason: InputReason, detail: impl Into<String>) -> Self {
        Status::BadInput {
            reason,
            detail: detail.into(),
        }
    }

    /// For [`Status::BadInput`], the specific reason; `None` for every other status.
    pub fn input_reason(&self) -> Option<InputReason> {
        match self {
            Status::BadInput { reason, .. } => Some(*reason),
            _ => None,
        }
    }

    /// A short machine-readable name (`ok`, `no_detector`, …) for counters and reports.
    pub fn name(&self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::NoDetector => "no_detector",
            Status::UnknownObject => "unknown_object",
            Status::ExcludedClass => "excluded_class",
            Status::BadBox(_) => "bad_box",
            Status::TooFewKeypoints => "too_few_keypoints",
            Status::PnpFailed(_) => "pnp_failed",
            Status::FeatureFailed(_) => "feature_failed",
            Status::BadInput { .. } => "bad_input",
        }
    }

    /// The wire text of why (e.g. `no_camera_info: no camera info near this stamp`, or the PnP
    /// error's message); `None` for the statuses whose name says it all.
    pub fn reason(&self) -> Option<String> {
        match self {
            Status::BadBox(e) => Some(e.to_string()),
            Status::PnpFailed(e) => Some(e.to_string()),
            Status::FeatureFailed(e) => Some(e.to_string()),
            Status::BadInput { reason, detail } => Some(format!("{}: {detail}", reason.name())),
            Status::Ok
            | Status::NoDetector
            | Status::UnknownObject
            | Status::ExcludedClass
            | Status::TooFewKeypoints => None,
        }
    }
}

impl std::fmt::Display for Status {
    /// The name, then the reason text when there is one (`pnp_failed: …`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.reason() {
            Some(r) => write!(f, "{}: {r}", self.name()),
            None => f.write_str(self.name()),
        }
    }
}
