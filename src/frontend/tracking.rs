//! Tracking in the fixed frame (`fixed_frame`), the step after the pipeline that the node and
//! the replay share: each scored frame's poses are mapped into the fixed frame through TF at
//! the image's stamp and given to the [`Tracker`]; each result gets its
//! [`TemporalOutcome`]. Where the object's detector file has a temporal detector for τ, its
//! probability (single-frame features plus the track's) replaces the single-frame one; with
//! the stability gate, an accepted pose whose track is not stable is held back.
//!
//! A frame whose transform is missing is scored as if tracking were off and the lookup's error
//! comes back for counting: tracking never drops a frame.

use std::collections::BTreeMap;

use super::frame::RanFrame;
use crate::detector::Detector;
use crate::geometry::Pose;
use crate::pipeline::{Pipeline, Status, TemporalOutcome};
use crate::temporal::{Observation, StabilityGate, TemporalConfig, Tracker};
use crate::tf::{LookupError, TransformBuffer};

/// The tracking step of one stream of frames.
#[derive(Debug, Clone)]
pub struct TrackingStage {
    fixed_frame: String,
    tracker: Tracker,
    /// Temporal detectors by BOP object id.
    detectors: BTreeMap<u32, Vec<Detector>>,
    stability: Option<StabilityGate>,
    /// Per live track: the single-frame gate's recent verdicts (`true` = accepted).
    history: BTreeMap<u64, Vec<bool>>,
}

impl TrackingStage {
    /// Tracks in `fixed_frame` the objects whose detector files (loaded in `pipeline`) carry
    /// tracking geometry; `stability` puts the stability gate on `~/accepted`.
    pub fn new(fixed_frame: &str, pipeline: &Pipeline, stability: Option<StabilityGate>) -> Self {
        let card = pipeline.network().card();
        let mut objects = BTreeMap::new();
        let mut detectors = BTreeMap::new();
        for (name, file) in pipeline.detector_files() {
            let (Some(t), Some(object)) = (&file.temporal, card.object(name)) else {
                tracing::info!(object = %name, "no tracking geometry in its detector file: not tracked");
                continue;
            };
            objects.insert(object.id, t.geometry());
            detectors.insert(object.id, t.detectors.clone());
        }
        Self {
            fixed_frame: fixed_frame.trim_start_matches('/').to_string(),
            tracker: Tracker::new(TemporalConfig::default(), objects),
            detectors,
            stability,
            history: BTreeMap::new(),
        }
    }

    /// Tracks created so far.
    pub fn tracks_created(&self) -> u64 {
        self.tracker.tracks_created()
    }

    /// The camera's pose in the fixed frame at the frame's stamp (fixed ← image frame, mm);
    /// `Ok(None)` for an unscorable frame, which is not tracked.
    ///
    /// # Errors
    /// The TF lookup's error when the transform is not known at the image's stamp.
    pub fn locate(
        &self,
        frame: &RanFrame,
        tf: &TransformBuffer,
    ) -> Result<Option<Pose>, LookupError> {
        if frame.scene.is_none() {
            return Ok(None);
        }
        let stamp = frame.header.stamp.to_nanos();
        tf.lookup(&self.fixed_frame, &frame.header.frame_id, stamp)
            .map(Some)
    }

    /// [`TrackingStage::locate`], then [`TrackingStage::track`].
    ///
    /// # Errors
    /// The TF lookup's error; the frame's results are then untouched.
    pub fn apply(
        &mut self,
        frame: &mut RanFrame,
        tf: &TransformBuffer,
        tau_deg: f64,
    ) -> Result<(), LookupError> {
        if let Some(world_from_camera) = self.locate(frame, tf)? {
            self.track(frame, &world_from_camera, tau_deg);
        }
        Ok(())
    }

    /// Tracks one scored frame at τ (degrees), the camera at `world_from_camera`: fills each
    /// posed result's `temporal`, and applies the temporal detector and the stability gate to
    /// its verdict.
    pub fn track(&mut self, frame: &mut RanFrame, world_from_camera: &Pose, tau_deg: f64) {
        let Some((_, camera)) = &frame.scene else {
            return;
        };
        let stamp = frame.header.stamp.to_nanos();
        let camera_from_world = world_from_camera.inverse();
        // (result index, what the tracker sees of it), for the posed results of tracked objects.
        let (tracked, observations): (Vec<usize>, Vec<Observation>) = frame
            .results
            .iter()
            .enumerate()
            .filter(|(_, r)| matches!(r.status, Status::Ok | Status::NoDetector))
            .filter_map(|(i, r)| {
                let obj_id = r.obj_id.filter(|&id| self.tracker.object(id).is_some())?;
                let observation = Observation {
                    obj_id,
                    pose_camera: r.pose?,
                    bbox_px: frame.detections[r.detection].detection.bbox_px,
                };
                Some((i, observation))
            })
            .unzip();
        let estimates =
            self.tracker
                .update(stamp, world_from_camera, &camera.intrinsics, &observations);
        for (&i, estimate) in tracked.iter().zip(estimates) {
            let Some(e) = estimate else { continue };
            let r = &mut frame.results[i];
            let mut outcome = TemporalOutcome {
                features: e.features,
                consensus_camera: e.consensus_world.map(|c| camera_from_world.compose(&c)),
                single_p_fail: None,
                held: false,
            };
            let detector = r
                .obj_id
                .and_then(|id| self.detectors.get(&id))
                .and_then(|v| v.iter().find(|d| d.tau_deg == tau_deg));
            if let (Some(det), Some(p0), Some(t0), Some(failed0)) =
                (detector, r.p_fail, r.threshold, r.failed)
            {
                let mut row = r.features.clone();
                row.extend(e.features.row());
                match det.probability(&row) {
                    Ok(p) => {
                        // A rotation the single-frame detector accepted but the verdict
                        // rejected: the translation detector vetoed it, and still does.
                        let translation_veto = failed0 && p0 < t0;
                        outcome.single_p_fail = Some(p0);
                        r.p_fail = Some(p);
                        r.threshold = Some(det.threshold);
                        r.failed = Some(det.is_failure(p) || translation_veto);
                    }
                    Err(err) => tracing::warn!(error = %err, "temporal detector refused the row"),
                }
            }
            let accepted = r.status == Status::Ok && r.failed == Some(false);
            if let Some(gate) = &self.stability {
                let history = self.history.entry(e.features.track_id).or_default();
                if accepted && !gate.passes(true, &e.features, history) {
                    r.failed = Some(true);
                    outcome.held = true;
                }
                gate.remember(history, accepted);
            }
            r.temporal = Some(outcome);
        }
        let live = self.tracker.live_track_ids();
        self.history.retain(|id, _| live.contains(id));
    }
}
