//! Self-consistency across time in the evaluation: [`annotate`] runs the
//! [`Tracker`](crate::temporal::Tracker) over a dataset's images in order (camera poses from
//! `scene_camera.json`, one fixed world frame per scene) and gives each scored detection its
//! [`TemporalFeatures`](crate::temporal::TemporalFeatures) (method `metapose-temporal` reads
//! them) and its consensus pose's error; [`assess`] measures, from the protocol's per-fold
//! verdicts, how often each gate flips along a track, what the accepted poses' failure rate is,
//! and what replacing a flagged pose by its track's consensus does. The report's `temporal`
//! block holds both.

use std::collections::BTreeMap;

use serde::Serialize;

use super::protocol::ProtocolOutcome;
use super::records::Record;
use crate::bop::ModelInfo;
use crate::camera::Intrinsics;
use crate::geometry::{rotation_error_deg, symmetry_transforms, Pose};
use crate::temporal::{
    symmetric_distance_deg, ObjectGeometry, Observation, StabilityGate, TemporalConfig, Tracker,
};

/// A track stands in for a flagged frame (consensus repair) with at least this many earlier
/// frames, this share of them agreeing.
pub const CONFIDENT_TRACK: (usize, f64) = (5, 0.5);

/// Continuous symmetries are sampled this finely for the tracker, rad (10°: agreement is
/// judged at `agree_deg`, not at the accuracy of the error metric).
pub const TRACKER_SYMMETRY_STEP_RAD: f64 = 0.1745;

/// The tracker's view of each object of `models_info.json`: diameter, bounding box,
/// symmetries (continuous ones sampled every [`TRACKER_SYMMETRY_STEP_RAD`]).
pub fn objects_from_models_info(info: &BTreeMap<u32, ModelInfo>) -> BTreeMap<u32, ObjectGeometry> {
    info.iter()
        .map(|(&id, m)| {
            let symmetries = symmetry_transforms(
                &m.discrete_symmetries(),
                &m.continuous_symmetries(),
                TRACKER_SYMMETRY_STEP_RAD,
            )
            .into_iter()
            .skip(1) // the identity
            .collect();
            (
                id,
                ObjectGeometry::new(
                    m.diameter,
                    [m.min_x, m.min_y, m.min_z],
                    [m.size_x, m.size_y, m.size_z],
                    symmetries,
                ),
            )
        })
        .collect()
}

/// A rotation this far between consecutive estimates of one track, while they agree up to
/// the object's symmetry, is a symmetry flip, degrees.
pub const FLIP_DEG: f64 = 90.0;

/// Symmetry flips between consecutive estimates of one symmetric object's tracks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SymmetryFlips {
    /// Object name.
    pub object: String,
    /// Consecutive estimate pairs along its tracks.
    pub pairs: usize,
    /// Pairs that flipped (rotation > [`FLIP_DEG`] apart, within `agree_deg` up to symmetry).
    pub flips: usize,
    /// The same pairs after each estimate is re-expressed by the symmetry nearest its track's
    /// consensus (what the node publishes with `fixed_frame`).
    pub flips_canonical: usize,
}

/// What [`annotate`] saw.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Tracking {
    /// Images with a camera pose (their estimates were tracked).
    pub frames: usize,
    /// Tracks created.
    pub tracks: u64,
    /// Images without a camera pose: scored without temporal features.
    pub tf_missing: usize,
    /// Symmetry flips of the symmetric objects.
    pub symmetric: Vec<SymmetryFlips>,
}

/// Record indices in image order: bag, scene, image, instance.
fn image_order(records: &[Record]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..records.len()).collect();
    order.sort_by_key(|&i| (image_key(&records[i]), records[i].inst));
    order
}

/// The image a record belongs to: bag, scene, image.
fn image_key(r: &Record) -> (Option<&str>, u32, u32) {
    (r.bag.as_deref(), r.scene_id, r.im_id)
}

/// Runs the tracker over `records` image by image (a new scene or bag starts afresh; image
/// `im_id` at `im_id · period_ns`), camera poses `world_to_camera` by (scene, image), and fills
/// each tracked record's `temporal` and `consensus_err_deg`. `names` maps object ids to names.
pub fn annotate(
    records: &mut [Record],
    world_to_camera: &BTreeMap<(u32, u32), Pose>,
    objects: &BTreeMap<u32, ObjectGeometry>,
    names: &BTreeMap<u32, String>,
    config: TemporalConfig,
    period_ns: u64,
) -> Tracking {
    let order = image_order(records);
    let mut tracker = Tracker::new(config, objects.clone());
    let mut out = Tracking::default();
    let mut flips: BTreeMap<u32, SymmetryFlips> = BTreeMap::new();
    // Per track: the last canonical pose in the world.
    let mut last_canonical: BTreeMap<u64, Pose> = BTreeMap::new();
    let mut scene: Option<(Option<String>, u32)> = None;
    let images: Vec<Vec<usize>> = order
        .chunk_by(|&a, &b| image_key(&records[a]) == image_key(&records[b]))
        .map(<[usize]>::to_vec)
        .collect();
    for image in images {
        let (bag, scene_id, im_id) = image_key(&records[image[0]]);
        let key = (bag.map(str::to_string), scene_id, im_id);
        let this_scene = (key.0.clone(), key.1);
        if scene.as_ref() != Some(&this_scene) {
            tracker.reset();
            scene = Some(this_scene);
        }
        let Some(w2c) = world_to_camera.get(&(key.1, key.2)) else {
            out.tf_missing += 1;
            continue;
        };
        let Ok(intrinsics) = Intrinsics::from_k(&records[image[0]].k) else {
            out.tf_missing += 1;
            continue;
        };
        out.frames += 1;
        let world_from_camera = w2c.inverse();
        // (record index, what the tracker sees of it), for the posed records of known objects.
        let (tracked, observations): (Vec<usize>, Vec<Observation>) = image
            .iter()
            .filter(|&&i| records[i].has_pose() && objects.contains_key(&records[i].obj_id))
            .filter_map(|&i| {
                let r = &records[i];
                let observation = Observation {
                    obj_id: r.obj_id,
                    pose_camera: r.pose()?,
                    bbox_px: r.bbox,
                };
                Some((i, observation))
            })
            .unzip();
        let estimates = tracker.update(
            u64::from(key.2) * period_ns,
            &world_from_camera,
            &intrinsics,
            &observations,
        );
        for ((&i, estimate), o) in tracked.iter().zip(estimates).zip(&observations) {
            let Some(e) = estimate else { continue };
            let r = &mut records[i];
            let r_gt = Pose::from_row_major(&r.r_gt, &r.t_gt).rotation;
            r.consensus_err_deg = e
                .consensus_world
                .map(|c| rotation_error_deg(&(w2c.compose(&c)).rotation, &r_gt));
            r.temporal = Some(e.features);
            let geometry = &objects[&o.obj_id];
            if geometry.is_symmetric() {
                let f = flips.entry(o.obj_id).or_insert_with(|| SymmetryFlips {
                    object: names.get(&o.obj_id).cloned().unwrap_or_default(),
                    pairs: 0,
                    flips: 0,
                    flips_canonical: 0,
                });
                let flipped = |plain: f64, sym: f64| plain > FLIP_DEG && sym <= config.agree_deg;
                let canonical = world_from_camera.compose(&e.canonical_camera);
                if let Some(previous) = last_canonical.get(&e.features.track_id) {
                    f.pairs += 1;
                    f.flips += usize::from(flipped(
                        e.features.previous_plain_deg,
                        e.features.previous_deg,
                    ));
                    let plain = rotation_error_deg(&canonical.rotation, &previous.rotation);
                    let sym = symmetric_distance_deg(
                        &canonical.rotation,
                        &previous.rotation,
                        &geometry.symmetries,
                    );
                    f.flips_canonical += usize::from(flipped(plain, sym));
                }
                // Already the symmetric equivalent nearest the track's consensus.
                last_canonical.insert(e.features.track_id, canonical);
            }
        }
    }
    out.tracks = tracker.tracks_created();
    out.symmetric = flips.into_values().collect();
    out
}

/// One gate's behaviour along the tracks.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct GateBehaviour {
    /// Verdict changes between consecutive tested frames of a track, per 100 frames.
    pub flips_per_100: f64,
    /// Share of tested frames accepted.
    pub accepted: f64,
    /// Failure rate (rotation error > τ) among the accepted frames.
    pub accepted_failure_rate: f64,
}

/// Replacing a flagged pose by its confident track's consensus, over the tested frames.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ConsensusRepair {
    /// Flagged frames whose track was confident (the consensus stood in).
    pub replaced: usize,
    /// … of which the PnP pose had failed and the consensus succeeds.
    pub repaired: usize,
    /// … of which the PnP pose had succeeded and the consensus fails.
    pub harmed: usize,
    /// Failure rate of all tested frames before the replacement.
    pub eps_before: f64,
    /// … and after.
    pub eps_after: f64,
}

/// One row of the temporal block's gate table (τ, object or `all`), summed over the
/// protocol's folds (each frame counted once per detector that tested it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateRow {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Object name or `all`.
    pub object: String,
    /// Tested frames (summed over folds).
    pub frames: usize,
    /// Meta Pose's single-frame gate (the verdict at t*).
    pub single: GateBehaviour,
    /// The same verdicts through the [`StabilityGate`].
    pub stability: GateBehaviour,
    /// `metapose-temporal`'s verdict at its t*, when it ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temporal: Option<GateBehaviour>,
    /// Meta Pose's flagged frames replaced by the consensus of a confident track.
    pub consensus_repair: ConsensusRepair,
}

/// The protocol's test verdicts of one method: per training fold, record index → accepted.
pub fn verdicts(
    outcome: &ProtocolOutcome,
    owner: &BTreeMap<String, Vec<usize>>,
) -> BTreeMap<usize, BTreeMap<usize, bool>> {
    let mut out: BTreeMap<usize, BTreeMap<usize, bool>> = BTreeMap::new();
    for (object, folds) in &outcome.predictions {
        for (fold, fp) in folds.iter().enumerate() {
            for (&j, &failed) in fp.index.iter().zip(&fp.verdict) {
                out.entry(fold)
                    .or_default()
                    .insert(owner[object][j], !failed);
            }
        }
    }
    out
}

#[derive(Default)]
struct Tally {
    frames: usize,
    flips: usize,
    accepted: usize,
    accepted_failed: usize,
}

impl Tally {
    fn push(&mut self, accepted: bool, previous: Option<bool>, failed: bool) {
        self.frames += 1;
        self.flips += usize::from(previous.is_some_and(|p| p != accepted));
        self.accepted += usize::from(accepted);
        self.accepted_failed += usize::from(accepted && failed);
    }

    fn behaviour(&self) -> GateBehaviour {
        let n = self.frames.max(1) as f64;
        GateBehaviour {
            flips_per_100: 100.0 * self.flips as f64 / n,
            accepted: self.accepted as f64 / n,
            accepted_failure_rate: if self.accepted == 0 {
                f64::NAN
            } else {
                self.accepted_failed as f64 / self.accepted as f64
            },
        }
    }
}

/// The gates' behaviour at τ per object and over all objects, from Meta Pose's test verdicts
/// (`single`) and, when it ran, `metapose-temporal`'s; a flagged frame's consensus stands in
/// when its track is `confident` (at least `min_history` earlier frames, `min_agreement`
/// agreeing).
pub fn assess(
    records: &[Record],
    names: &BTreeMap<u32, String>,
    single: &BTreeMap<usize, BTreeMap<usize, bool>>,
    temporal: Option<&BTreeMap<usize, BTreeMap<usize, bool>>>,
    tau_deg: f64,
    gate: &StabilityGate,
    confident: (usize, f64),
) -> Vec<GateRow> {
    let order = image_order(records);
    #[derive(Default)]
    struct Acc {
        single: Tally,
        stability: Tally,
        temporal: Tally,
        repair: ConsensusRepair,
        failed_before: usize,
        failed_after: usize,
    }
    let mut acc: BTreeMap<String, Acc> = BTreeMap::new();
    for (fold, tested) in single {
        // Per track: previous verdicts of each gate, and the single gate's history.
        let mut last: BTreeMap<u64, (bool, bool, Option<bool>, Vec<bool>)> = BTreeMap::new();
        for &i in &order {
            let r = &records[i];
            let (Some(&accepted), Some(f), Some(err)) = (tested.get(&i), r.temporal, r.rot_err_deg)
            else {
                continue;
            };
            let failed = err > tau_deg;
            let name = names.get(&r.obj_id).cloned().unwrap_or_default();
            let temporal_accepted = temporal.and_then(|t| t.get(fold)?.get(&i).copied());
            let previous = last.remove(&f.track_id);
            let entry = previous.as_ref();
            let history: &[bool] = entry.map_or(&[], |e| &e.3);
            let stable = gate.passes(accepted, &f, history);
            for key in [name, "all".to_string()] {
                let a = acc.entry(key).or_default();
                a.single.push(accepted, entry.map(|e| e.0), failed);
                a.stability.push(stable, entry.map(|e| e.1), failed);
                if let Some(t) = temporal_accepted {
                    a.temporal.push(t, entry.and_then(|e| e.2), failed);
                }
                let replace = !accepted && f.confident(confident.0, confident.1);
                let after = match (replace, r.consensus_err_deg) {
                    (true, Some(c)) => {
                        a.repair.replaced += 1;
                        a.repair.repaired += usize::from(failed && c <= tau_deg);
                        a.repair.harmed += usize::from(!failed && c > tau_deg);
                        c > tau_deg
                    }
                    _ => failed,
                };
                a.failed_before += usize::from(failed);
                a.failed_after += usize::from(after);
            }
            let mut h = previous.map(|e| e.3).unwrap_or_default();
            gate.remember(&mut h, accepted);
            last.insert(f.track_id, (accepted, stable, temporal_accepted, h));
        }
    }
    acc.into_iter()
        .map(|(object, a)| {
            let n = a.single.frames.max(1) as f64;
            GateRow {
                tau_deg,
                object,
                frames: a.single.frames,
                single: a.single.behaviour(),
                stability: a.stability.behaviour(),
                temporal: (a.temporal.frames > 0).then(|| a.temporal.behaviour()),
                consensus_repair: ConsensusRepair {
                    eps_before: a.failed_before as f64 / n,
                    eps_after: a.failed_after as f64 / n,
                    ..a.repair
                },
            }
        })
        .collect()
}

/// Failure rates at τ of the consensus pose and of the single-frame pose, over the detections
/// whose track had a consensus: `(consensus, single, detections)`.
pub fn consensus_failure_rates(records: &[Record], tau_deg: f64) -> (f64, f64, usize) {
    let (mut c, mut s, mut n) = (0usize, 0usize, 0usize);
    for r in records {
        if let (Some(ce), Some(e)) = (r.consensus_err_deg, r.rot_err_deg) {
            n += 1;
            c += usize::from(ce > tau_deg);
            s += usize::from(e > tau_deg);
        }
    }
    let rate = |k: usize| {
        if n == 0 {
            f64::NAN
        } else {
            k as f64 / n as f64
        }
    };
    (rate(c), rate(s), n)
}

/// Consensus against single frames at one τ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ConsensusRate {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Failure rate of the consensus pose.
    pub consensus: f64,
    /// Failure rate of the single-frame poses of the same detections.
    pub single: f64,
}

/// The report's `temporal` block.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TemporalBlock {
    /// Images with a camera pose (tracked).
    pub frames: usize,
    /// Tracks created.
    pub tracks: u64,
    /// Images without a camera pose (scored without temporal features).
    pub tf_missing: usize,
    /// Failure rate (τ = 5°) of the consensus pose over the detections that had one.
    pub eps_consensus: f64,
    /// The same detections' single-frame failure rate at τ = 5°.
    pub eps_single: f64,
    /// Detections whose track had a consensus.
    pub consensus_detections: usize,
    /// Consensus against single frames at every τ of the report.
    pub consensus_rates: Vec<ConsensusRate>,
    /// The stability gate used in `gates`.
    pub stability_gate: StabilityGate,
    /// The tracker's settings.
    pub tracker: TemporalConfig,
    /// The gates along the tracks, per τ and object.
    pub gates: Vec<GateRow>,
    /// Symmetry flips of the symmetric objects.
    pub symmetric: Vec<SymmetryFlips>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::temporal::TemporalFeatures;

    fn record(scene: u32, im: u32, track: u64, err: f64, consensus_err: Option<f64>) -> Record {
        let line = format!(
            r#"{{"scene_id":{scene},"im_id":{im},"obj_id":1,"inst":0,"status":"ok","visib_fract":1.0,"bbox":[0,0,10,10],"K":[600,0,320,0,600,240,0,0,1],"R":[1,0,0,0,1,0,0,0,1],"t":[0,0,500],"R_gt":[1,0,0,0,1,0,0,0,1],"t_gt":[0,0,500],"keypoints":[],"rot_err_deg":{err},"rot_err_sym_deg":{err},"trans_err_mm":0,"fold":0}}"#
        );
        let mut r: Record = serde_json::from_str(&line).unwrap();
        r.temporal = Some(TemporalFeatures {
            track_id: track,
            history: im as usize,
            consensus_deg: 1.0,
            consensus_plain_deg: 1.0,
            consensus_mm: 1.0,
            consensus_share: 0.01,
            agreement: 1.0,
            previous_deg: 1.0,
            previous_plain_deg: 1.0,
        });
        r.consensus_err_deg = consensus_err;
        r
    }

    #[test]
    fn flips_acceptance_and_consensus_repair_by_hand() {
        // One track of six frames; the single-frame gate accepts A R A R A A (one fold).
        let errs = [1.0, 8.0, 2.0, 9.0, 1.0, 1.0];
        let records: Vec<Record> = errs
            .iter()
            .enumerate()
            .map(|(k, &e)| record(0, k as u32, 1, e, Some(2.0)))
            .collect();
        let accepted = [true, false, true, false, true, true];
        let single = BTreeMap::from([(0, (0..6).zip(accepted).collect::<BTreeMap<_, _>>())]);
        let names = BTreeMap::from([(1, "cat".to_string())]);
        let gate = StabilityGate {
            k: 2,
            n: 3,
            ..StabilityGate::default()
        };
        let rows = assess(&records, &names, &single, None, 5.0, &gate, (1, 0.5));
        let all = rows.iter().find(|r| r.object == "all").unwrap();
        assert_eq!(all.frames, 6);
        // A→R→A→R→A: four flips in six frames.
        assert!((all.single.flips_per_100 - 400.0 / 6.0).abs() < 1e-9);
        assert_eq!(all.single.accepted, 4.0 / 6.0);
        assert_eq!(all.single.accepted_failure_rate, 0.0);
        // Stability (2 of the last 3): frame 0 has one accepted → no; frame 2 (A R A) yes;
        // frame 4 (A R A) yes; frame 5 (R A A) yes: R R A R A A, three flips.
        assert!((all.stability.flips_per_100 - 300.0 / 6.0).abs() < 1e-9);
        assert_eq!(all.stability.accepted, 3.0 / 6.0);
        // Frames 1 and 3 are flagged (history ≥ 1, agreement 1): the consensus (2°) repairs both.
        let c = all.consensus_repair;
        assert_eq!((c.replaced, c.repaired, c.harmed), (2, 2, 0));
        assert_eq!((c.eps_before, c.eps_after), (2.0 / 6.0, 0.0));
        let (eps_c, eps_s, n) = consensus_failure_rates(&records, 5.0);
        assert_eq!((eps_c, eps_s, n), (0.0, 2.0 / 6.0, 6));
    }
}
