//! The one pipeline every front end (live node, bag replay, dataset evaluation) runs:
//! frame → crops → keypoint network (one batched run) → PnP → features → detector →
//! exactly one [`ObjectResult`] per input detection, scored or carrying the reason it was not.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use nalgebra::{Point2, Vector3};

use crate::camera::Camera;
use crate::detector::{DetectorError, DetectorFile};
#[cfg(feature = "render")]
use crate::features::extend_with_render_check;
use crate::features::{render_free_into, FeatureInput, RenderCheck};
use crate::geometry::Pose;
use crate::keypoints::{CropRequest, CropWindow, KeypointNetwork, NetworkError, RgbView};
use crate::mask::LabelImage;
use crate::pnp::{solve_ransac, PnpParams, PnpProblem};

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
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "reason")]
pub enum Status {
    /// Scored: pose, failure probability and verdict are set.
    Ok,
    /// Pose estimated, but no failure detector for this object and τ.
    NoDetector,
    /// The network does not know the object.
    UnknownObject,
    /// The box cannot be cropped (no area, off the image, non-finite).
    BadBox(String),
    /// Fewer than 4 keypoints above the confidence threshold.
    TooFewKeypoints,
    /// PnP failed (degenerate keypoints, no consensus, …).
    PnpFailed(String),
    /// Features could not be computed.
    FeatureFailed(String),
    /// The frame's inputs could not be used (undecodable image, no camera info, no image for
    /// these detections); the text starts with the specific reason.
    BadInput(String),
}

impl Status {
    /// For [`Status::BadInput`], the specific reason's name (the text before the first `:`,
    /// e.g. `no_camera_info`); `None` for every other status.
    pub fn input_reason(&self) -> Option<&str> {
        match self {
            Status::BadInput(s) => Some(s.split(':').next().unwrap_or(s)),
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
            Status::BadInput(_) => "bad_input",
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
    network: KeypointNetwork,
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
    /// A pipeline over a loaded network, without detectors (poses only).
    pub fn new(network: KeypointNetwork, config: PipelineConfig) -> Self {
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

    /// A SHA-256 digest of each loaded detector, by object name (empty without detectors).
    pub fn detector_digests(&self) -> std::collections::BTreeMap<String, String> {
        self.detectors
            .iter()
            .map(|(name, d)| {
                let text = serde_json::to_string(d).expect("a detector serialises");
                (name.clone(), crate::digest::text_sha256(&text))
            })
            .collect()
    }

    /// The network (its card names the objects).
    pub fn network(&self) -> &KeypointNetwork {
        &self.network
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
                results[i].status = Status::BadBox(e.to_string());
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
                    r.status = Status::PnpFailed(e.to_string());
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
                r.status = Status::FeatureFailed(e.to_string());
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
                match checker.check(&mut self.network, &input) {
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
                            r.status = Status::FeatureFailed(format!("full features: {e}"));
                            continue;
                        }
                    }
                    Err(e) => {
                        tracing::warn!(object = %obj.name, error = %e, "render check failed");
                        r.status = Status::FeatureFailed(format!("render check: {e}"));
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
                Err(e) => r.status = Status::FeatureFailed(e.to_string()),
            }
            r.timings.detector_us = t3.elapsed().as_secs_f64() * 1e6;
        }
        Ok(results)
    }
}
