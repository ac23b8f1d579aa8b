//! The one pipeline every front end (live node, bag replay, dataset evaluation) runs:
//! frame → crops → keypoint network (one batched run) → PnP → features → detector →
//! (repair of a flagged pose) → translation detector → exactly one [`ObjectResult`] per input
//! detection, scored or carrying the reason it was not.

mod result;
mod status;

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use nalgebra::{Point2, Vector3};

use crate::camera::Camera;
use crate::detector::risk::{GateChoice, RiskTarget};
use crate::detector::{Detector, DetectorError, DetectorFile};
#[cfg(feature = "render")]
use crate::features::extend_with_render_check;
use crate::features::{render_free, render_free_into, translation_features, FeatureInput};
use crate::keypoints::{CropRequest, CropWindow, KeypointModel, NetworkError, RgbView};
use crate::mask::LabelImage;
use crate::pnp::{solve_ransac, PnpParams, PnpProblem, PnpWeights};
use crate::repair::RepairMode;
pub use result::{ObjectResult, Repaired, TemporalOutcome, Timings, TranslationScore};
pub use status::{FeatureFailure, InputReason, Status};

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
    /// How the keypoints that take part weigh in PnP's scoring and refinement (default s⁴:
    /// the shipped network's keypoint error falls as s⁻², so s⁴ is its inverse variance;
    /// `train/error_by_confidence.py` measures the power for a network).
    pub pnp_weights: PnpWeights,
    /// PnP RANSAC settings.
    pub pnp: PnpParams,
    /// τ of the detectors to apply, degrees.
    pub tau_deg: f64,
    /// Decision thresholds on the failure probability that replace a detector's trained t*,
    /// by object name (a robot that must be more or less cautious with one object).
    pub thresholds: HashMap<String, f64>,
    /// The verdict also needs the translation detector to accept, for objects that have one.
    pub gate_translation: bool,
    /// Repair of flagged poses ([`crate::repair`]).
    pub repair: RepairMode,
    /// A repair hypothesis must score at most this multiple of the flagged pose's failure
    /// probability ([`crate::repair::Acceptance::max_ratio`]).
    pub repair_max_ratio: f64,
    /// Detector class id → model-card object name or BOP id, applied before the lookup.
    pub class_map: HashMap<String, String>,
    /// Only these model-card objects are estimated (empty = all); any other detection is
    /// [`Status::ExcludedClass`].
    pub classes: Vec<String>,
}

impl PipelineConfig {
    /// Every setting in a canonical text form (thresholds sorted by object), so that equal
    /// configurations give equal text: the records cache keys on it.
    pub fn fingerprint(&self) -> String {
        let mut thresholds: Vec<_> = self.thresholds.iter().collect();
        thresholds.sort_by(|a, b| a.0.cmp(b.0));
        let mut class_map: Vec<_> = self.class_map.iter().collect();
        class_map.sort();
        format!(
            "min_confidence={:?} pnp_weights={:?} tau_deg={:?} pnp={:?} thresholds={:?}{}{}{}",
            self.min_confidence,
            self.pnp_weights,
            self.tau_deg,
            self.pnp,
            thresholds,
            // Named only away from their defaults, so that keys made before they existed hold.
            if self.gate_translation {
                String::new()
            } else {
                " gate_translation=false".into()
            },
            match self.repair {
                RepairMode::Off => String::new(),
                mode => format!(" repair={mode:?} max_ratio={:?}", self.repair_max_ratio),
            },
            if class_map.is_empty() && self.classes.is_empty() {
                String::new()
            } else {
                format!(" class_map={class_map:?} classes={:?}", self.classes)
            }
        )
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            min_confidence: 0.3,
            pnp_weights: PnpWeights::Confidence { power: 4.0 },
            pnp: PnpParams::default(),
            tau_deg: 5.0,
            thresholds: HashMap::new(),
            gate_translation: true,
            repair: RepairMode::Off,
            repair_max_ratio: crate::repair::DEFAULT_MAX_RATIO,
            class_map: HashMap::new(),
            classes: Vec::new(),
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
            let Some(det) = file.rotation(self.config.tau_deg) else {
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

    /// Changes τ, degrees: from the next frame each object is scored by its detector for this
    /// τ (an object without one is `no_detector`).
    pub fn set_tau(&mut self, tau_deg: f64) {
        self.config.tau_deg = tau_deg;
    }

    /// Replaces `object`'s decision threshold (a `thresholds.<object>` entry) from the next
    /// frame on.
    pub fn set_threshold(&mut self, object: &str, threshold: f64) {
        self.config.thresholds.insert(object.to_string(), threshold);
    }

    /// The threshold in force for `object` at the pipeline's τ: its `thresholds` entry, else its
    /// detector's t*; `None` without a detector for τ.
    pub fn threshold_in_force(&self, object: &str) -> Option<f64> {
        let det = self.detectors.get(object)?.rotation(self.config.tau_deg)?;
        Some(
            self.config
                .thresholds
                .get(object)
                .copied()
                .unwrap_or(det.threshold),
        )
    }

    /// Every τ some loaded detector is trained for, degrees, ascending.
    pub fn detector_taus(&self) -> Vec<f64> {
        let mut taus: Vec<f64> = self
            .detectors
            .values()
            .flat_map(|f| f.detectors.iter().map(|d| d.tau_deg))
            .collect();
        taus.sort_by(f64::total_cmp);
        taus.dedup();
        taus
    }

    /// The loaded detector files by model-card object name.
    pub fn detector_files(&self) -> impl Iterator<Item = (&String, &DetectorFile)> {
        self.detectors.iter()
    }

    /// The objects with loaded detectors, by model-card name.
    pub fn detector_objects(&self) -> Vec<String> {
        let mut names: Vec<String> = self.detectors.keys().cloned().collect();
        names.sort();
        names
    }

    /// Runs the pipeline on one frame.
    ///
    /// # Errors
    /// [`NetworkError`] only for failures that concern the whole frame (onnxruntime failing, an
    /// image buffer shorter than its size); every per-detection problem is a [`Status`].
    pub fn process(&mut self, frame: &Frame<'_>) -> Result<Vec<ObjectResult>, NetworkError> {
        frame.image.check()?;
        let card = self.network.card();
        // The detector's class ids as model-card objects (`class_map`).
        let detections: Vec<Detection2D> = frame
            .detections
            .iter()
            .map(|d| Detection2D {
                class_id: self
                    .config
                    .class_map
                    .get(&d.class_id)
                    .unwrap_or(&d.class_id)
                    .clone(),
                bbox_px: d.bbox_px,
            })
            .collect();
        let mut results: Vec<ObjectResult> = detections
            .iter()
            .enumerate()
            .map(|(i, d)| ObjectResult::empty(i, d, card, Status::Ok))
            .collect();
        let mut requests = Vec::new();
        let mut owners = Vec::new();
        for (i, d) in detections.iter().enumerate() {
            let Ok(object) = self.network.object_index(&d.class_id) else {
                results[i].status = Status::UnknownObject;
                continue;
            };
            if !self.config.classes.is_empty()
                && !self.config.classes.iter().any(|c| {
                    let o = &card.objects[object];
                    *c == o.name || *c == o.id.to_string()
                })
            {
                results[i].status = Status::ExcludedClass;
                continue;
            }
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
        for ((req, pred), &i) in requests.iter().zip(preds).zip(&owners) {
            let r = &mut results[i];
            r.timings.keypoints_us = share_us;
            #[cfg(feature = "render")]
            {
                r.timings.mask_us = head_share_us;
            }
            self.score(frame, i, req, &pred, r);
        }
        Ok(results)
    }

    /// PnP, features, detector, repair and the translation detector for one detection whose
    /// keypoints the network predicted; the outcome (or why there is none) goes into `r`.
    fn score(
        &mut self,
        frame: &Frame<'_>,
        i: usize,
        req: &CropRequest,
        pred: &crate::keypoints::KeypointPrediction,
        r: &mut ObjectResult,
    ) {
        let intrinsics = frame.camera.intrinsics;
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
            .map(|&s| {
                self.config
                    .pnp_weights
                    .weight(s, self.config.min_confidence)
            })
            .collect();
        r.keypoints_used = weights.iter().filter(|&&w| w > 0.0).count();
        if r.keypoints_used < crate::pnp::MIN_POINTS {
            r.status = Status::TooFewKeypoints;
            return;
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
                return;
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
            return;
        }
        r.features.clone_from(&self.features);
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
                    r.timings.mask_us += t.mask_us;
                    // Meta Pose-Full's detectors read the full feature row: the render-free
                    // row already in `self.features`, extended.
                    let full =
                        extend_with_render_check(&features_input, &check, &mut self.features);
                    r.render = Some(check);
                    if let Err(e) = full {
                        r.status = Status::FeatureFailed(FeatureFailure::FullFeatures(e));
                        return;
                    }
                }
                Err(e) => {
                    tracing::warn!(object = %obj.name, error = %e, "render check failed");
                    r.status = Status::FeatureFailed(FeatureFailure::RenderCheck(e.to_string()));
                    return;
                }
            }
        }
        let Some((file, det)) = self
            .detectors
            .get(&obj.name)
            .and_then(|f| Some((f, f.rotation(self.config.tau_deg)?)))
        else {
            r.status = Status::NoDetector;
            return;
        };
        let t3 = Instant::now();
        let p = match det.probability(&self.features) {
            Ok(p) => p,
            Err(e) => {
                r.status = Status::FeatureFailed(FeatureFailure::Detector(e.to_string()));
                return;
            }
        };
        let threshold = self
            .config
            .thresholds
            .get(&obj.name)
            .copied()
            .unwrap_or(det.threshold);
        r.p_fail = Some(p);
        r.threshold = Some(threshold);
        // As `Detector::is_failure`, against the threshold in force.
        let mut rotation_failed = p >= threshold;
        r.timings.detector_us = t3.elapsed().as_secs_f64() * 1e6;
        if rotation_failed && self.config.repair != RepairMode::Off {
            let t4 = Instant::now();
            let hypotheses = crate::repair::hypotheses(
                &intrinsics,
                model,
                &undistorted,
                &weights,
                &sol.pose,
                &self.config.pnp,
            );
            let score = |pose: &crate::geometry::Pose| {
                render_free(&FeatureInput {
                    pose,
                    ..features_input
                })
                .ok()
                .and_then(|row| det.probability(&row).ok())
                .unwrap_or(f64::NAN)
            };
            let acceptance = crate::repair::Acceptance {
                threshold,
                max_ratio: self.config.repair_max_ratio,
            };
            if let Some((h, p_h)) = crate::repair::best_accepted(&hypotheses, score, p, acceptance)
            {
                r.repair = Some(Repaired {
                    original_pose: sol.pose,
                    original_p_fail: p,
                    original_inliers: std::mem::replace(&mut r.inliers, h.inliers.clone()),
                    left_out: h.left_out.clone(),
                });
                r.pose = Some(h.pose);
                r.p_fail = Some(p_h);
                if let Ok(row) = render_free(&FeatureInput {
                    pose: &h.pose,
                    ..features_input
                }) {
                    r.features = row;
                }
                rotation_failed = false;
            }
            r.timings.repair_us = t4.elapsed().as_secs_f64() * 1e6;
        }
        let mut failed = rotation_failed;
        if let Some(t) = &file.translation {
            let t5 = Instant::now();
            let pose = r.pose.unwrap_or(sol.pose);
            let input = FeatureInput {
                pose: &pose,
                ..features_input
            };
            let score = translation_score(&t.detector, &input, frame.detections[i].bbox_px);
            r.timings.translation_us = t5.elapsed().as_secs_f64() * 1e6;
            match score {
                Ok(s) => {
                    failed |= self.config.gate_translation && s.failed;
                    r.translation = Some(s);
                }
                Err(e) => {
                    r.status = Status::FeatureFailed(e);
                    return;
                }
            }
        }
        r.failed = Some(failed);
    }
}

/// The translation detector's score of the pose in `input`, for the detection box `bbox_px`.
fn translation_score(
    detector: &Detector,
    input: &FeatureInput<'_>,
    bbox_px: [f64; 4],
) -> Result<TranslationScore, FeatureFailure> {
    let mut row = render_free(input)?;
    row.extend(translation_features(input, bbox_px).ok_or(FeatureFailure::Translation)?);
    let p = detector
        .probability(&row)
        .map_err(|e| FeatureFailure::Detector(e.to_string()))?;
    Ok(TranslationScore {
        p_fail: p,
        threshold: detector.threshold,
        failed: detector.is_failure(p),
    })
}

#[cfg(test)]
mod tests;
