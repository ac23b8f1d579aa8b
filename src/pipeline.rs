//! The one pipeline every front end (live node, bag replay, dataset evaluation) runs:
//! frame → crops → keypoint network (one batched run) → PnP → features → detector →
//! exactly one [`ObjectResult`] per input detection, scored or carrying the reason it was not.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use nalgebra::{Point2, Vector3};

use crate::camera::Camera;
use crate::detector::risk::{GateChoice, RiskTarget};
use crate::detector::{DetectorError, DetectorFile};
#[cfg(feature = "render")]
use crate::features::extend_with_render_check;
use crate::features::{render_free_into, FeatureError, FeatureInput, RenderCheck};
use crate::geometry::Pose;
use crate::keypoints::{CropError, CropRequest, CropWindow, KeypointModel, NetworkError, RgbView};
use crate::mask::LabelImage;
use crate::pnp::{solve_ransac, PnpError, PnpParams, PnpProblem};
use crate::sync::DropReason;

/// A 2D detection box entering the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection2D {
    /// Object name or BOP id as a string (ROS `class_id`).
    pub class_id: String,
    /// Box `[x, y, w, h]`, image px (OpenCV convention).
    pub bbox_px: [f64; 4],
}

/// One camera frame: the image, its camera and the detections in it.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// RGB image.
    pub image: RgbView<'a>,
    /// Camera model (intrinsics + distortion) of the image.
    pub camera: &'a Camera,
    /// Detections, in input order.
    pub detections: &'a [Detection2D],
    /// An external segmenter's instance labels for this image (label `i + 1` = detection `i`),
    /// used by Meta Pose-Full instead of the mask head when present and of the image's size.
    pub labels: Option<&'a LabelImage>,
}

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
            Status::Ok | Status::NoDetector | Status::UnknownObject | Status::TooFewKeypoints => {
                None
            }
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
    /// The PnP pose (model → camera, mm), when solved.
    pub pose: Option<Pose>,
    /// Keypoints above the confidence threshold, given to PnP.
    pub keypoints_used: usize,
    /// Indices of the PnP inliers.
    pub inliers: Vec<usize>,
    /// Failure probability P(rotation error > τ), when scored.
    pub p_fail: Option<f64>,
    /// The detector's decision threshold t*.
    pub threshold: Option<f64>,
    /// `Some(true)` = predicted failure, `Some(false)` = accepted.
    pub failed: Option<bool>,
    /// Scored, or why not.
    pub status: Status,
    /// Stage timings.
    pub timings: Timings,
    /// Render and mask consistency, when the pipeline runs Meta Pose-Full and the pose exists.
    pub render: Option<RenderCheck>,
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
            status,
            timings: Timings::default(),
            render: None,
        }
    }
}

/// Weight of a keypoint in PnP, given its confidence s above the pipeline's `min_confidence`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PnpWeights {
    /// Every such keypoint weighs 1 (the paper).
    Binary,
    /// It weighs s: confident keypoints dominate the MSAC cost and the refinement.
    Confidence,
}

impl std::str::FromStr for PnpWeights {
    type Err = String;
    /// `binary` or `confidence`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "binary" => Ok(PnpWeights::Binary),
            "confidence" => Ok(PnpWeights::Confidence),
            _ => Err(format!("pnp weights {s:?}: expected binary or confidence")),
        }
    }
}

/// What the risk gate decided for one object ([`Pipeline::apply_risk_gate`]).
#[derive(Debug, Clone, PartialEq)]
pub enum GateDecision {
    /// The object's calibration gave this choice (threshold 0 when nothing is certified).
    Gated(GateChoice),
    /// The detector has no calibration data: the object accepts nothing.
    NoCalibration,
    /// An explicit `thresholds.<object>` stays in force.
    Explicit,
}

/// Pipeline settings.
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// Keypoints with confidence above this take part in PnP (0.3, as the paper).
    pub min_confidence: f64,
    /// How the keypoints that take part weigh in PnP's scoring and refinement.
    pub pnp_weights: PnpWeights,
    /// PnP RANSAC settings.
    pub pnp: PnpParams,
    /// τ of the detectors to apply, degrees.
    pub tau_deg: f64,
    /// Decision thresholds on the failure probability that replace a detector's trained t*,
    /// by object name (a robot that must be more or less cautious with one object).
    pub thresholds: HashMap<String, f64>,
}

impl PipelineConfig {
    /// Every setting in a canonical text form (thresholds sorted by object), so that equal
    /// configurations give equal text: the records cache keys on it.
    pub fn fingerprint(&self) -> String {
        let mut thresholds: Vec<_> = self.thresholds.iter().collect();
        thresholds.sort_by(|a, b| a.0.cmp(b.0));
        format!(
            "min_confidence={:?} pnp_weights={:?} tau_deg={:?} pnp={:?} thresholds={:?}",
            self.min_confidence, self.pnp_weights, self.tau_deg, self.pnp, thresholds
        )
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            min_confidence: 0.3,
            pnp_weights: PnpWeights::Binary,
            pnp: PnpParams::default(),
            tau_deg: 5.0,
            thresholds: HashMap::new(),
        }
    }
}

/// The pipeline: network, detectors and settings, reused across frames.
#[derive(Debug)]
pub struct Pipeline {
    network: Box<dyn KeypointModel>,
    detectors: HashMap<String, DetectorFile>,
    config: PipelineConfig,
    features: Vec<f64>,
    /// Each card object's keypoints (mm), converted once.
    model_keypoints: Vec<Vec<Vector3<f64>>>,
    /// The card's objects (a copy, so that results can name them while the network runs).
    objects: Vec<crate::keypoints::CardObject>,
    /// Meta Pose-Full's renderer, when enabled.
    #[cfg(feature = "render")]
    full: Option<crate::render_check::RenderChecker>,
}

impl Pipeline {
    /// A pipeline over a loaded network (the product's is [`crate::keypoints::KeypointNetwork`]),
    /// without detectors (poses only).
    pub fn new(network: impl KeypointModel + 'static, config: PipelineConfig) -> Self {
        let network: Box<dyn KeypointModel> = Box::new(network);
        let objects = network.card().objects.clone();
        let model_keypoints = network
            .card()
            .objects
            .iter()
            .map(|o| o.keypoints())
            .collect();
        Self {
            network,
            detectors: HashMap::new(),
            config,
            features: Vec::new(),
            model_keypoints,
            objects,
            #[cfg(feature = "render")]
            full: None,
        }
    }

    /// Runs Meta Pose-Full's render and mask consistency for every posed detection from now
    /// on (`ObjectResult::render`); the network then also runs its mask head.
    ///
    /// # Errors
    /// [`NetworkError::NoMaskOutput`] when the model has no mask output.
    #[cfg(feature = "render")]
    pub fn enable_full(
        &mut self,
        checker: crate::render_check::RenderChecker,
    ) -> Result<(), NetworkError> {
        if !self.network.has_masks() {
            return Err(NetworkError::NoMaskOutput {
                model: self.network.card().model.clone(),
            });
        }
        self.full = Some(checker);
        Ok(())
    }

    /// True when Meta Pose-Full runs.
    pub fn full_enabled(&self) -> bool {
        #[cfg(feature = "render")]
        return self.full.is_some();
        #[cfg(not(feature = "render"))]
        false
    }

    /// Loads `<dir>/<object>.yaml` for every object of the model card that has one.
    ///
    /// # Errors
    /// [`DetectorError`] for a file that exists but cannot be read.
    pub fn load_detectors(&mut self, dir: &Path) -> Result<usize, DetectorError> {
        for o in &self.network.card().objects {
            let path = dir.join(format!("{}.yaml", o.name));
            if path.exists() {
                self.detectors
                    .insert(o.name.clone(), DetectorFile::load(&path)?);
            }
        }
        Ok(self.detectors.len())
    }

    /// Adds (or replaces) the detectors of one object (`file.object`, a model-card name).
    pub fn insert_detectors(&mut self, file: DetectorFile) {
        self.detectors.insert(file.object.clone(), file);
    }

    /// Puts the risk gate in force: each loaded object's threshold at the pipeline's τ becomes
    /// the one its detector's calibration certifies for `target` ([`crate::detector::risk`]),
    /// or 0 (every pose rejected) when nothing is certified or the detector has no
    /// calibration. An object with an explicit `thresholds` entry keeps it. Returns what was
    /// decided per object.
    pub fn apply_risk_gate(&mut self, target: RiskTarget) -> BTreeMap<String, GateDecision> {
        let mut out = BTreeMap::new();
        for (object, file) in &self.detectors {
            if self.config.thresholds.contains_key(object) {
                out.insert(object.clone(), GateDecision::Explicit);
                continue;
            }
            let Some(det) = file
                .detectors
                .iter()
                .find(|d| d.tau_deg == self.config.tau_deg)
            else {
                continue;
            };
            let decision = match &det.calibration {
                Some(c) => GateDecision::Gated(c.gate(target)),
                None => GateDecision::NoCalibration,
            };
            let threshold = match &decision {
                GateDecision::Gated(c) => c.threshold.unwrap_or(0.0),
                _ => 0.0,
            };
            self.config.thresholds.insert(object.clone(), threshold);
            out.insert(object.clone(), decision);
        }
        out
    }

    /// A SHA-256 digest of each loaded detector, by object name (empty without detectors).
    pub fn detector_digests(&self) -> BTreeMap<String, String> {
        self.detectors
            .iter()
            .map(|(name, d)| {
                let text = serde_json::to_string(d).expect("a detector serialises");
                (name.clone(), crate::digest::text_sha256(&text))
            })
            .collect()
    }

    /// The network (its card names the objects).
    pub fn network(&self) -> &dyn KeypointModel {
        self.network.as_ref()
    }

    /// The settings.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// Runs the pipeline on one frame.
    ///
    /// # Errors
    /// [`NetworkError`] only for failures that concern the whole frame (onnxruntime failing, an
    /// image buffer shorter than its size); every per-detection problem is a [`Status`].
    pub fn process(&mut self, frame: &Frame<'_>) -> Result<Vec<ObjectResult>, NetworkError> {
        frame.image.check()?;
        let card = self.network.card();
        let mut results: Vec<ObjectResult> = frame
            .detections
            .iter()
            .enumerate()
            .map(|(i, d)| ObjectResult::empty(i, d, card, Status::Ok))
            .collect();
        let mut requests = Vec::new();
        let mut owners = Vec::new();
        for (i, d) in frame.detections.iter().enumerate() {
            let Ok(object) = self.network.object_index(&d.class_id) else {
                results[i].status = Status::UnknownObject;
                continue;
            };
            if let Err(e) = CropWindow::from_box(
                d.bbox_px,
                card.crop.factor,
                frame.image.width,
                frame.image.height,
            ) {
                results[i].status = Status::BadBox(e);
                continue;
            }
            requests.push(CropRequest {
                object,
                bbox_px: d.bbox_px,
            });
            owners.push(i);
        }
        let t0 = Instant::now();
        let preds = if self.full_enabled() {
            self.network.predict_with_masks(&frame.image, &requests)?
        } else {
            self.network.predict(&frame.image, &requests)?
        };
        // The mask head (Full only) is booked under mask consistency, not the network.
        let head_us = if self.full_enabled() {
            self.network.last_mask_head_us()
        } else {
            0.0
        };
        let n = requests.len().max(1) as f64;
        let share_us = (t0.elapsed().as_secs_f64() * 1e6 - head_us) / n;
        #[cfg(feature = "render")]
        let head_share_us = head_us / n;
        let intrinsics = frame.camera.intrinsics;
        for ((req, pred), &i) in requests.iter().zip(preds).zip(&owners) {
            let r = &mut results[i];
            r.timings.keypoints_us = share_us;
            let obj = &self.objects[req.object];
            let model = &self.model_keypoints[req.object];
            // PnP and features work on undistorted pixels.
            let undistorted: Vec<Point2<f64>> = pred
                .keypoints_px
                .iter()
                .map(|p| frame.camera.undistort_pixel(*p))
                .collect();
            r.keypoints = pred
                .keypoints_px
                .iter()
                .copied()
                .zip(pred.confidences.iter().copied())
                .collect();
            let weights: Vec<f64> = pred
                .confidences
                .iter()
                .map(|&s| match self.config.pnp_weights {
                    _ if !(s > self.config.min_confidence) => 0.0,
                    PnpWeights::Binary => 1.0,
                    PnpWeights::Confidence => s,
                })
                .collect();
            r.keypoints_used = weights.iter().filter(|&&w| w > 0.0).count();
            if r.keypoints_used < crate::pnp::MIN_POINTS {
                r.status = Status::TooFewKeypoints;
                continue;
            }
            let t1 = Instant::now();
            let sol = solve_ransac(
                &PnpProblem {
                    intrinsics: &intrinsics,
                    object_points_mm: model,
                    image_points_px: &undistorted,
                    weights: Some(&weights),
                },
                &self.config.pnp,
            );
            r.timings.pnp_us = t1.elapsed().as_secs_f64() * 1e6;
            let sol = match sol {
                Ok(s) => s,
                Err(e) => {
                    r.status = Status::PnpFailed(e);
                    continue;
                }
            };
            r.pose = Some(sol.pose);
            r.inliers = sol.inliers;
            let t2 = Instant::now();
            let features_input = FeatureInput {
                intrinsics: &intrinsics,
                pose: &sol.pose,
                model_keypoints_mm: model,
                keypoints_px: &undistorted,
                confidences: &pred.confidences,
            };
            let feat = render_free_into(&features_input, &mut self.features);
            r.timings.features_us = t2.elapsed().as_secs_f64() * 1e6;
            if let Err(e) = feat {
                r.status = Status::FeatureFailed(e.into());
                continue;
            }
            #[cfg(feature = "render")]
            if let (Some(checker), Some(grid)) = (self.full.as_mut(), pred.mask.as_deref()) {
                use crate::render_check::Observed;
                let observed = match frame.labels {
                    Some(l) if l.width == frame.image.width && l.height == frame.image.height => {
                        Observed::Labels(l, LabelImage::label_of(i))
                    }
                    _ => Observed::Grid(grid),
                };
                let input = crate::render_check::CheckInput {
                    intrinsics: &intrinsics,
                    width: frame.image.width,
                    height: frame.image.height,
                    request: *req,
                    obj_id: obj.id,
                    pose: &sol.pose,
                    observed,
                    window: pred.window,
                };
                match checker.check(self.network.as_mut(), &input) {
                    Ok((check, t)) => {
                        r.timings.render_us = t.render_us;
                        r.timings.render_keypoints_us = t.network_us;
                        r.timings.mask_us = t.mask_us + head_share_us;
                        // Meta Pose-Full's detectors read the full feature row: the render-free
                        // row already in `self.features`, extended.
                        let full =
                            extend_with_render_check(&features_input, &check, &mut self.features);
                        r.render = Some(check);
                        if let Err(e) = full {
                            r.status = Status::FeatureFailed(FeatureFailure::FullFeatures(e));
                            continue;
                        }
                    }
                    Err(e) => {
                        tracing::warn!(object = %obj.name, error = %e, "render check failed");
                        r.status =
                            Status::FeatureFailed(FeatureFailure::RenderCheck(e.to_string()));
                        continue;
                    }
                }
            }
            let Some(det) = self.detectors.get(&obj.name).and_then(|f| {
                f.detectors
                    .iter()
                    .find(|d| d.tau_deg == self.config.tau_deg)
            }) else {
                r.status = Status::NoDetector;
                continue;
            };
            let t3 = Instant::now();
            match det.probability(&self.features) {
                Ok(p) => {
                    let threshold = self
                        .config
                        .thresholds
                        .get(&obj.name)
                        .copied()
                        .unwrap_or(det.threshold);
                    r.p_fail = Some(p);
                    r.threshold = Some(threshold);
                    // As `Detector::is_failure`, against the threshold in force.
                    r.failed = Some(p >= threshold);
                }
                Err(e) => r.status = Status::FeatureFailed(FeatureFailure::Detector(e.to_string())),
            }
            r.timings.detector_us = t3.elapsed().as_secs_f64() * 1e6;
        }
        Ok(results)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, PlumbBob};
    use crate::detector::{Calibration, Detector, TrainingInfo};
    use crate::geometry::{axis_angle, rotation_error_deg, translation_error_mm};
    use crate::keypoints::card::{CropSpec, InputSpec, OutputSpec};
    use crate::keypoints::{CardObject, KeypointPrediction, ModelCard};

    const K: usize = 8;

    /// A keypoint "network" that places each keypoint where the object's model keypoint projects
    /// under a known pose (distorted pixels, as a real network sees them), plus chosen offsets.
    #[derive(Debug)]
    struct Placed {
        card: ModelCard,
        camera: Camera,
        pose: Pose,
        confidences: Vec<f64>,
        offsets_px: Vec<(usize, [f64; 2])>,
    }

    impl KeypointModel for Placed {
        fn card(&self) -> &ModelCard {
            &self.card
        }

        fn predict(
            &mut self,
            image: &RgbView<'_>,
            requests: &[CropRequest],
        ) -> Result<Vec<KeypointPrediction>, NetworkError> {
            requests
                .iter()
                .map(|r| {
                    let window = CropWindow::from_box(
                        r.bbox_px,
                        self.card.crop.factor,
                        image.width,
                        image.height,
                    )?;
                    let mut keypoints_px: Vec<Point2<f64>> = self.card.objects[r.object]
                        .keypoints()
                        .iter()
                        .map(|x| self.camera.project(&self.pose.transform(x)).unwrap())
                        .collect();
                    for (i, [du, dv]) in &self.offsets_px {
                        keypoints_px[*i] += nalgebra::Vector2::new(*du, *dv);
                    }
                    Ok(KeypointPrediction {
                        window,
                        keypoints_px,
                        confidences: self.confidences.clone(),
                        mask: None,
                    })
                })
                .collect()
        }
    }

    /// One object, `cube` (BOP id 1): the 8 corners of a 80 mm cube.
    fn card() -> ModelCard {
        let corners = (0..K)
            .map(|i| {
                let c = |bit: usize| if i >> bit & 1 == 1 { 40.0 } else { -40.0 };
                [c(0), c(1), c(2)]
            })
            .collect();
        ModelCard {
            model: "placed".into(),
            input: InputSpec {
                name: "input".into(),
                height: 128,
                width: 128,
                channel_order: "rgb".into(),
                mean: [0.0; 3],
                std: [1.0; 3],
            },
            output: OutputSpec {
                name: "heatmaps".into(),
                channels: K,
                height: 32,
                width: 32,
            },
            crop: CropSpec { factor: 1.25 },
            objects: vec![CardObject {
                id: 1,
                name: "cube".into(),
                channel_start: 0,
                channel_count: K,
                keypoints_mm: corners,
                extent_mm: None,
            }],
            mask_output: None,
        }
    }

    fn camera() -> Camera {
        Camera::pinhole(Intrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 320.0,
            cy: 240.0,
            skew: 0.0,
        })
    }

    fn pose() -> Pose {
        Pose::new(
            axis_angle(nalgebra::Vector3::new(1.0, 2.0, 0.5), 0.7),
            nalgebra::Vector3::new(20.0, -10.0, 600.0),
        )
    }

    fn placed(camera: Camera) -> Placed {
        Placed {
            card: card(),
            camera,
            pose: pose(),
            confidences: vec![0.9; K],
            offsets_px: Vec::new(),
        }
    }

    fn cube(bbox_px: [f64; 4]) -> Detection2D {
        Detection2D {
            class_id: "cube".into(),
            bbox_px,
        }
    }

    const BOX: [f64; 4] = [250.0, 160.0, 140.0, 140.0];

    fn run(
        pipeline: &mut Pipeline,
        camera: &Camera,
        detections: &[Detection2D],
    ) -> Vec<ObjectResult> {
        let data = vec![0u8; 640 * 480 * 3];
        let image = RgbView {
            width: 640,
            height: 480,
            stride: 640 * 3,
            data: &data,
        };
        pipeline
            .process(&Frame {
                image,
                camera,
                detections,
                labels: None,
            })
            .expect("no frame-wide failure")
    }

    fn assert_pose_is(r: &ObjectResult, tolerance_deg: f64, tolerance_mm: f64) {
        let p = r.pose.expect("a pose");
        let rot = rotation_error_deg(&p.rotation, &pose().rotation);
        let trans = translation_error_mm(&p.translation_mm, &pose().translation_mm);
        assert!(rot < tolerance_deg, "rotation error {rot}°");
        assert!(trans < tolerance_mm, "translation error {trans} mm");
    }

    #[test]
    fn placed_keypoints_give_back_the_constructed_pose() {
        let cam = camera();
        let mut pipeline = Pipeline::new(placed(cam), PipelineConfig::default());
        let r = run(&mut pipeline, &cam, &[cube(BOX)]);
        assert_eq!(r.len(), 1);
        // No detectors loaded: posed, not scored.
        assert_eq!(r[0].status, Status::NoDetector);
        assert_eq!(r[0].obj_id, Some(1));
        assert_eq!(r[0].keypoints_used, K);
        assert_eq!(r[0].inliers, (0..K).collect::<Vec<_>>());
        assert_pose_is(&r[0], 1e-6, 1e-6);
        assert!(r[0].keypoints.iter().all(|&(_, s)| s == 0.9));
        assert_eq!((r[0].p_fail, r[0].failed), (None, None));
    }

    #[test]
    fn distorted_keypoints_are_undistorted_before_pnp() {
        let cam = Camera {
            distortion: PlumbBob::from_coefficients(&[-0.25, 0.08, 0.001, -0.0005, 0.0]).unwrap(),
            ..camera()
        };
        let mut pipeline = Pipeline::new(placed(cam), PipelineConfig::default());
        let r = run(&mut pipeline, &cam, &[cube(BOX)]);
        assert_pose_is(&r[0], 1e-4, 1e-3);
        // The result keeps the keypoints as the network saw them (distorted pixels).
        let first = cam.project(&pose().transform(&card().objects[0].keypoints()[0]));
        assert_eq!(r[0].keypoints[0].0, first.unwrap());
    }

    /// A detector reading only `d_repr[2]` and `u[0]` (unit scale, zero mean):
    /// p = σ(−4 + 0.1·d_repr[2] + 10·u[0]).
    fn hand_detector() -> DetectorFile {
        let n = crate::features::feature_count(K);
        let mut weights = vec![0.0; n];
        weights[(K * K - K) + 2] = 0.1;
        weights[(K * K - K) + K] = 10.0;
        DetectorFile {
            object: "cube".into(),
            detectors: vec![Detector {
                object: "cube".into(),
                tau_deg: 5.0,
                feature_names: crate::features::feature_names(K),
                mean: vec![0.0; n],
                scale: vec![1.0; n],
                weights,
                bias: -4.0,
                threshold: 0.4,
                c: 1.0,
                trained_on: TrainingInfo {
                    dataset: "by hand".into(),
                    split: "none".into(),
                    samples: 0,
                    failures: 0,
                },
                calibration: None,
            }],
        }
    }

    #[test]
    fn an_outlier_is_left_out_and_scored_as_computed_by_hand() {
        let cam = camera();
        let mut net = placed(cam);
        // Keypoint 2 is 50 px off: RANSAC leaves it out, the pose stays exact, and
        // d_repr[2] = t_z · 50 px = 0.6 m · 50 px = 30 px·m; u[0] = 1 − 0.9 = 0.1.
        net.offsets_px = vec![(2, [30.0, 40.0])];
        let mut pipeline = Pipeline::new(net, PipelineConfig::default());
        pipeline.insert_detectors(hand_detector());
        let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
        assert_eq!(r.status, Status::Ok);
        assert_eq!(r.inliers, vec![0, 1, 3, 4, 5, 6, 7]);
        assert_pose_is(r, 1e-6, 1e-6);
        // z = −4 + 0.1·30 + 10·0.1 = 0.
        let p = r.p_fail.unwrap();
        assert!((p - 0.5).abs() < 1e-9, "p = {p}");
        assert_eq!((r.threshold, r.failed), (Some(0.4), Some(true)));

        // A robot's own threshold for the object replaces t*.
        let config = PipelineConfig {
            thresholds: HashMap::from([("cube".to_string(), 0.6)]),
            ..Default::default()
        };
        let mut net = placed(cam);
        net.offsets_px = vec![(2, [30.0, 40.0])];
        let mut pipeline = Pipeline::new(net, config);
        pipeline.insert_detectors(hand_detector());
        let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
        assert_eq!((r.threshold, r.failed), (Some(0.6), Some(false)));
    }

    #[test]
    fn the_risk_gate_puts_the_certified_threshold_in_force() {
        let cam = camera();
        let target = RiskTarget {
            risk: 0.1,
            confidence: 0.9,
        };
        let gated = |calibration: Option<Calibration>, config: PipelineConfig| {
            let mut net = placed(cam);
            net.offsets_px = vec![(2, [30.0, 40.0])];
            let mut pipeline = Pipeline::new(net, config);
            let mut file = hand_detector();
            file.detectors[0].calibration = calibration;
            pipeline.insert_detectors(file);
            let decision = pipeline.apply_risk_gate(target).remove("cube").unwrap();
            (decision, run(&mut pipeline, &cam, &[cube(BOX)]).remove(0))
        };
        // Calibration as in detector::risk's hand-made case: λ = 0.305 certified; this pose's
        // p = 0.5 is then rejected.
        let p: Vec<f64> = (1..=40).map(|i| f64::from(i) / 100.0).collect();
        let failed: Vec<bool> = (1..=40).map(|i| i > 30).collect();
        let cal = Calibration::new("by hand", &p, &failed);
        let (decision, r) = gated(Some(cal.clone()), PipelineConfig::default());
        assert!(
            matches!(decision, GateDecision::Gated(ref c) if c.accepted == 30),
            "{decision:?}"
        );
        assert_eq!((r.threshold, r.failed), (Some(0.305), Some(true)));
        // No calibration: the object accepts nothing.
        let (decision, r) = gated(None, PipelineConfig::default());
        assert_eq!(decision, GateDecision::NoCalibration);
        assert_eq!((r.threshold, r.failed), (Some(0.0), Some(true)));
        // Too little calibration for the target: nothing certified, nothing accepted.
        let few = Calibration::new("by hand", &p[..20], &failed[..20]);
        let (decision, r) = gated(Some(few), PipelineConfig::default());
        assert!(matches!(decision, GateDecision::Gated(ref c) if c.threshold.is_none()));
        assert_eq!(r.failed, Some(true));
        // An explicit threshold stays in force.
        let config = PipelineConfig {
            thresholds: HashMap::from([("cube".to_string(), 0.6)]),
            ..Default::default()
        };
        let (decision, r) = gated(Some(cal), config);
        assert_eq!(decision, GateDecision::Explicit);
        assert_eq!((r.threshold, r.failed), (Some(0.6), Some(false)));
    }

    #[test]
    fn every_detection_gets_one_result_in_input_order() {
        let cam = camera();
        let mut pipeline = Pipeline::new(placed(cam), PipelineConfig::default());
        let dets = [
            Detection2D {
                class_id: "sphere".into(),
                bbox_px: BOX,
            },
            cube([100.0, 100.0, f64::NAN, 50.0]),
            cube([2000.0, 100.0, 50.0, 50.0]),
            cube(BOX),
        ];
        let r = run(&mut pipeline, &cam, &dets);
        assert_eq!(
            r.iter().map(|r| r.detection).collect::<Vec<_>>(),
            [0, 1, 2, 3]
        );
        assert_eq!(r[0].status, Status::UnknownObject);
        assert_eq!(r[0].obj_id, None);
        assert!(matches!(
            r[1].status,
            Status::BadBox(CropError::EmptyBox { .. })
        ));
        assert!(matches!(
            r[2].status,
            Status::BadBox(CropError::OffImage { .. })
        ));
        assert_eq!(r[1].obj_id, Some(1));
        assert_eq!(r[3].status, Status::NoDetector);
        assert_pose_is(&r[3], 1e-6, 1e-6);
    }

    #[test]
    fn too_few_confident_keypoints_are_not_posed() {
        let cam = camera();
        let mut net = placed(cam);
        // Three above the default 0.3, one exactly at it (not above), four below.
        net.confidences = vec![0.9, 0.8, 0.31, 0.3, 0.2, 0.1, 0.0, 0.29];
        let mut pipeline = Pipeline::new(net, PipelineConfig::default());
        let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
        assert_eq!(r.status, Status::TooFewKeypoints);
        assert_eq!(r.keypoints_used, 3);
        assert!(r.pose.is_none());
        assert_eq!(r.keypoints.len(), K);
    }

    #[test]
    fn collapsed_keypoints_fail_pnp_with_its_typed_error() {
        let cam = camera();
        let mut net = placed(cam);
        // Every keypoint moved onto the first one's pixel.
        let at = |i: usize| {
            let x = card().objects[0].keypoints()[i];
            cam.project(&pose().transform(&x)).unwrap()
        };
        let first = at(0);
        net.offsets_px = (1..K)
            .map(|i| {
                let d = first - at(i);
                (i, [d.x, d.y])
            })
            .collect();
        let mut pipeline = Pipeline::new(net, PipelineConfig::default());
        let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
        let Status::PnpFailed(e) = &r.status else {
            panic!("expected pnp_failed, got {:?}", r.status);
        };
        assert_eq!(r.status.reason(), Some(e.to_string()));
        assert!(r.pose.is_none());
    }

    #[test]
    fn statuses_keep_their_wire_names_and_texts() {
        let s = Status::bad_input(InputReason::NoCameraInfo, "no camera info near this stamp");
        assert_eq!(s.name(), "bad_input");
        assert_eq!(s.input_reason(), Some(InputReason::NoCameraInfo));
        assert_eq!(
            s.reason().as_deref(),
            Some("no_camera_info: no camera info near this stamp")
        );
        assert_eq!(
            s.to_string(),
            "bad_input: no_camera_info: no camera info near this stamp"
        );
        let dropped = Status::bad_input(
            InputReason::Dropped(DropReason::QueueFull),
            "no image matched these detections",
        );
        assert_eq!(
            dropped.reason().as_deref(),
            Some("queue_full: no image matched these detections")
        );
        let pnp = Status::PnpFailed(PnpError::Degenerate {
            reason: "collinear points",
        });
        assert_eq!(
            pnp.reason().as_deref(),
            Some("degenerate configuration: collinear points")
        );
        let full = Status::FeatureFailed(FeatureFailure::FullFeatures(
            FeatureError::NonPositiveDepth { t_z_mm: -1.0 },
        ));
        assert_eq!(
            full.reason().as_deref(),
            Some("full features: pose depth t_z = -1 mm is not positive")
        );
        assert_eq!(Status::TooFewKeypoints.reason(), None);
        assert_eq!(Status::Ok.to_string(), "ok");
    }

    #[test]
    fn full_needs_a_model_with_masks() {
        let mut net = placed(camera());
        assert!(!net.has_masks());
        let err = net
            .predict_with_masks(
                &RgbView {
                    width: 1,
                    height: 1,
                    stride: 3,
                    data: &[0, 0, 0],
                },
                &[],
            )
            .unwrap_err();
        assert!(matches!(err, NetworkError::NoMaskOutput { .. }));
    }
}
