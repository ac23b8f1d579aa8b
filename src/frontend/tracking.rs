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

    /// The fixed frame.
    pub fn fixed_frame(&self) -> &str {
        &self.fixed_frame
    }

    /// Tracks created so far.
    pub fn tracks_created(&self) -> u64 {
        self.tracker.tracks_created()
    }

    /// Tracks one frame at τ (degrees): fills each posed result's `temporal`, and applies the
    /// temporal detector and the stability gate to its verdict. Unscorable frames are left
    /// alone.
    ///
    /// # Errors
    /// The TF lookup's error when the fixed frame ← image frame transform is not known at the
    /// image's stamp; the frame's results are then untouched.
    pub fn apply(
        &mut self,
        frame: &mut RanFrame,
        tf: &TransformBuffer,
        tau_deg: f64,
    ) -> Result<(), LookupError> {
        let Some((_, camera)) = &frame.scene else {
            return Ok(());
        };
        let stamp = frame.header.stamp.to_nanos();
        let world_from_camera = tf.lookup(&self.fixed_frame, &frame.header.frame_id, stamp)?;
        let camera_from_world = world_from_camera.inverse();
        let tracked: Vec<usize> = frame
            .results
            .iter()
            .enumerate()
            .filter(|(_, r)| {
                r.pose.is_some()
                    && matches!(r.status, Status::Ok | Status::NoDetector)
                    && r.obj_id.is_some_and(|id| self.tracker.object(id).is_some())
            })
            .map(|(i, _)| i)
            .collect();
        let observations: Vec<Observation> = tracked
            .iter()
            .filter_map(|&i| {
                let r = &frame.results[i];
                Some(Observation {
                    obj_id: r.obj_id?,
                    pose_camera: r.pose?,
                    bbox_px: frame.detections[r.detection].detection.bbox_px,
                })
            })
            .collect();
        let estimates =
            self.tracker
                .update(stamp, &world_from_camera, &camera.intrinsics, &observations);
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
                history.push(accepted);
                if history.len() > gate.n {
                    history.remove(0);
                }
            }
            r.temporal = Some(outcome);
        }
        let live = self.tracker.live_track_ids();
        self.history.retain(|id, _| live.contains(id));
        Ok(())
    }
}
