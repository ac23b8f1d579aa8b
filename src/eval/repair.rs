//! Repair under the protocol: each posed detection is scored by a detector trained on another
//! fold than its own (it never saw the detection's label); when that detector flags it,
//! [`crate::repair`]'s hypotheses are scored by the same detector and the best one it accepts
//! ([`crate::repair::Acceptance`], the pipeline's rule) replaces the pose. Counts how many failures became successes and the reverse.

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::{Matrix3, Point2, Vector3};
use serde::Serialize;

use super::protocol::{ObjectSamples, ProtocolOutcome};
use super::records::Record;
use crate::camera::Intrinsics;
use crate::geometry::rotation_error_deg;
use crate::pnp::{PnpParams, PnpWeights};
use crate::repair::{best_accepted, hypotheses, Acceptance};

/// PnP as the pipeline ran it, for re-solving from a record's keypoints.
#[derive(Debug, Clone, Copy)]
pub struct RepairSettings {
    /// Keypoints with confidence above this take part.
    pub min_confidence: f64,
    /// How they weigh.
    pub pnp_weights: PnpWeights,
    /// RANSAC settings.
    pub pnp: PnpParams,
    /// A hypothesis must score at most this multiple of the flagged pose's probability.
    pub max_ratio: f64,
}

/// Repair at one τ over every object (`object: "all"`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RepairRow {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Always `all`.
    pub object: String,
    /// Share of posed detections whose rotation error exceeds τ, before repair.
    pub eps_before: f64,
    /// The same after repair.
    pub eps_after: f64,
    /// Failures turned into successes.
    pub repaired: usize,
    /// Successes turned into failures.
    pub harmed: usize,
    /// Detections the detector flagged (each gets the repair's hypotheses).
    pub flagged: usize,
    /// Flagged detections whose pose was replaced.
    pub replaced: usize,
    /// Posed detections counted.
    pub posed: usize,
    /// Extra time per flagged detection (hypotheses and their scoring), ms.
    pub ms_per_flagged: f64,
}

/// Repair of Meta Pose's flagged poses at `tau_deg`: `samples` and `owner` (record index of
/// each sample) are the protocol's for Meta Pose with geodesic labels, `outcome` its result.
pub fn assess(
    records: &[Record],
    samples: &BTreeMap<String, ObjectSamples>,
    owner: &BTreeMap<String, Vec<usize>>,
    outcome: &ProtocolOutcome,
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    tau_deg: f64,
    settings: &RepairSettings,
) -> RepairRow {
    let (mut before, mut after, mut repaired, mut harmed) = (0, 0, 0, 0);
    let (mut flagged, mut replaced, mut posed) = (0, 0, 0);
    let mut seconds = 0.0;
    for (object, s) in samples {
        let Some(detectors) = outcome.detectors.get(object) else {
            continue;
        };
        let k = detectors.len();
        for (j, row) in s.rows.iter().enumerate() {
            let r = &records[owner[object][j]];
            let (Some(err), Some(pose)) = (r.rot_err_deg, r.pose()) else {
                continue;
            };
            // A detector that never saw this detection: the next fold's (or the one after).
            let fold = s.folds[j];
            let Some(det) = (1..k)
                .map(|d| (fold + d) % k)
                .find_map(|g| detectors[g].as_ref())
            else {
                continue;
            };
            posed += 1;
            let failed = err > tau_deg;
            before += usize::from(failed);
            let mut new_err = err;
            let p = det.probability(row).unwrap_or(f64::NAN);
            if det.is_failure(p) {
                flagged += 1;
                let t0 = Instant::now();
                if let Some(e) = repaired_error(r, &pose, p, model_keypoints, det, settings) {
                    new_err = e;
                    replaced += 1;
                }
                seconds += t0.elapsed().as_secs_f64();
            }
            let failed_after = new_err > tau_deg;
            after += usize::from(failed_after);
            repaired += usize::from(failed && !failed_after);
            harmed += usize::from(!failed && failed_after);
        }
    }
    RepairRow {
        tau_deg,
        object: "all".into(),
        eps_before: before as f64 / posed.max(1) as f64,
        eps_after: after as f64 / posed.max(1) as f64,
        repaired,
        harmed,
        flagged,
        replaced,
        posed,
        ms_per_flagged: 1e3 * seconds / flagged.max(1) as f64,
    }
}

/// The rotation error (degrees) of the best hypothesis the detector accepts, if any.
fn repaired_error(
    r: &Record,
    pose: &crate::geometry::Pose,
    flagged_p: f64,
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    det: &crate::detector::Detector,
    settings: &RepairSettings,
) -> Option<f64> {
    let (_, model) = model_keypoints.get(&r.obj_id)?;
    let intrinsics = Intrinsics::from_k(&r.k).ok()?;
    let px: Vec<Point2<f64>> = r
        .keypoints
        .iter()
        .map(|k| Point2::new(k[0], k[1]))
        .collect();
    let weights: Vec<f64> = r
        .keypoints
        .iter()
        .map(|k| settings.pnp_weights.weight(k[2], settings.min_confidence))
        .collect();
    let hyps = hypotheses(&intrinsics, model, &px, &weights, pose, &settings.pnp);
    let score = |p: &crate::geometry::Pose| {
        r.features_at(model, p)
            .and_then(|f| det.probability(&f).ok())
            .unwrap_or(f64::NAN)
    };
    let acceptance = Acceptance {
        threshold: det.threshold,
        max_ratio: settings.max_ratio,
    };
    let (best, _) = best_accepted(&hyps, score, flagged_p, acceptance)?;
    Some(rotation_error_deg(
        &best.pose.rotation,
        &Matrix3::from_row_slice(&r.r_gt),
    ))
}

/// The report's section: ε before and after repair, repaired vs harmed, per τ.
pub fn repair_markdown(rows: &[RepairRow]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let mut md = String::from(
        "## Repair of flagged poses (Meta Pose; PnP without the least consistent keypoints)\n\n\
         | τ | posed | flagged | replaced | ε before | ε after | repaired | harmed | ms per flagged |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        md.push_str(&format!(
            "| {}° | {} | {} | {} | {:.3} | {:.3} | {} | {} | {:.2} |\n",
            r.tau_deg,
            r.posed,
            r.flagged,
            r.replaced,
            r.eps_before,
            r.eps_after,
            r.repaired,
            r.harmed,
            r.ms_per_flagged
        ));
    }
    md.push('\n');
    md
}
