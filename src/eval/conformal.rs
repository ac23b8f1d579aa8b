//! The conformal keypoint baseline over records: calibration on a held-apart split, coverage on
//! the evaluated one, and each record's pose-spread features (`Record::conformal`), which the
//! protocol then treats like any other method's features.

use std::collections::BTreeMap;

use nalgebra::{Point2, Vector3};
use serde::Serialize;

use super::records::Record;
use crate::camera::Intrinsics;
use crate::conformal::{
    instance_score, pose_spread, ConformalError, KeypointCalibration, KeypointTruth, Sampling,
    SpreadInput,
};
use crate::geometry::Pose;

/// The crop geometry the nonconformity is measured in: a detection's crop has side
/// `factor · max(w, h)` px and `grid` heatmap cells (the model card's `crop.factor` and heatmap
/// width).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropScale {
    /// Crop side over the box's larger side.
    pub factor: f64,
    /// Heatmap cells along the crop side.
    pub grid: usize,
}

impl CropScale {
    /// Heatmap cells per image pixel for a record's box (NaN for a box without extent).
    pub fn cells_per_px(&self, r: &Record) -> f64 {
        let side = self.factor * r.bbox[2].max(r.bbox[3]);
        if side > 0.0 {
            self.grid as f64 / side
        } else {
            f64::NAN
        }
    }
}

/// Each keypoint of a record with its true image position under the ground-truth pose:
/// `(predicted px, confidence, true px)`. Keypoints whose truth lies behind the camera, and
/// records with a malformed K, give nothing.
pub fn keypoint_truths(r: &Record, model_keypoints_mm: &[Vector3<f64>]) -> Vec<KeypointTruth> {
    let Ok(k) = Intrinsics::from_k(&r.k) else {
        return Vec::new();
    };
    if r.keypoints.len() != model_keypoints_mm.len() {
        return Vec::new();
    }
    let gt = Pose::from_row_major(&r.r_gt, &r.t_gt);
    r.keypoints
        .iter()
        .zip(model_keypoints_mm)
        .filter_map(|(p, x)| {
            let truth = k.project(&gt.transform(x))?;
            Some((Point2::new(p[0], p[1]), p[2], truth))
        })
        .collect()
}

/// Per-object split-conformal calibrations from the records of a calibration split: one
/// instance score (the largest keypoint nonconformity, heatmap cells) per record with
/// keypoints, scored or not (the sets do not depend on the pose).
///
/// # Errors
/// [`ConformalError`] for α outside (0, 1); an object with too few calibration instances is
/// left out (and logged), so it gets no conformal features.
pub fn calibrate(
    calibration: &[Record],
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    crop: CropScale,
    alpha: f64,
) -> Result<BTreeMap<u32, KeypointCalibration>, ConformalError> {
    let mut scores: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for r in calibration {
        let Some((_, model)) = model_keypoints.get(&r.obj_id) else {
            continue;
        };
        let truths = keypoint_truths(r, model);
        if !truths.is_empty() {
            scores
                .entry(r.obj_id)
                .or_default()
                .push(instance_score(&truths, crop.cells_per_px(r)));
        }
    }
    let mut out = BTreeMap::new();
    for (obj_id, s) in scores {
        match KeypointCalibration::fit(&s, alpha) {
            Ok(c) => {
                out.insert(obj_id, c);
            }
            Err(e @ ConformalError::BadAlpha { .. }) => return Err(e),
            Err(e) => tracing::warn!(obj_id, error = %e, "no conformal calibration"),
        }
    }
    Ok(out)
}

/// Coverage of one object's prediction sets on the evaluated split.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectCoverage {
    /// Object name.
    pub object: String,
    /// The conformal quantile q, heatmap cells (a set's radius is q / s cells).
    pub quantile_cells: f64,
    /// Calibration instances.
    pub calibration_instances: usize,
    /// Evaluated instances.
    pub test_instances: usize,
    /// Share of evaluated instances with every keypoint in its set (the guaranteed quantity).
    pub coverage: f64,
    /// Share of evaluated keypoints in their sets (marginal, for reference).
    pub keypoint_coverage: f64,
}

/// The conformal block of `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConformalSummary {
    /// Miscoverage α (target coverage 1 − α).
    pub alpha: f64,
    /// Where the calibration came from (dataset and split).
    pub calibration: String,
    /// Poses sampled per detection.
    pub poses: usize,
    /// Share of evaluated instances of calibrated objects with all keypoints in their sets.
    pub coverage: f64,
    /// Evaluated instances.
    pub test_instances: usize,
    /// Share of their keypoints in their sets (marginal).
    pub keypoint_coverage: f64,
    /// Per object.
    pub objects: Vec<ObjectCoverage>,
}

/// A stable per-detection seed, so that each detection's draws are independent of the others
/// and of the order records come in.
fn record_seed(r: &Record, base: u64) -> u64 {
    let mut h = base ^ 0x9e37_79b9_7f4a_7c15;
    for v in [
        u64::from(r.scene_id),
        u64::from(r.im_id),
        u64::from(r.obj_id),
        r.inst as u64,
    ] {
        h = (h ^ v).wrapping_mul(0x0100_0000_01b3).rotate_left(17);
    }
    h
}

/// Fills `Record::conformal` of every record with a pose (its keypoints' sets sampled, PnP on
/// each draw) and measures the sets' coverage on `records`.
pub fn annotate(
    records: &mut [Record],
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    calibrations: &BTreeMap<u32, KeypointCalibration>,
    crop: CropScale,
    sampling: &Sampling,
    calibration_name: &str,
) -> ConformalSummary {
    // Per object: (instances covered, instances, keypoints covered, keypoints).
    let mut counts: BTreeMap<u32, [usize; 4]> = BTreeMap::new();
    for r in records.iter_mut() {
        let (Some((_, model)), Some(cal)) =
            (model_keypoints.get(&r.obj_id), calibrations.get(&r.obj_id))
        else {
            continue;
        };
        let cells_per_px = crop.cells_per_px(r);
        let truths = keypoint_truths(r, model);
        if !truths.is_empty() {
            let c = counts.entry(r.obj_id).or_default();
            c[0] += usize::from(cal.covers_all(&truths, cells_per_px));
            c[1] += 1;
            c[2] += truths
                .iter()
                .filter(|(p, s, t)| cal.covers(*p, *s, *t, cells_per_px))
                .count();
            c[3] += truths.len();
        }
        let (Some(pose), Ok(k)) = (r.pose(), Intrinsics::from_k(&r.k)) else {
            continue;
        };
        if r.keypoints.len() != model.len() {
            continue;
        }
        let px: Vec<Point2<f64>> = r
            .keypoints
            .iter()
            .map(|p| Point2::new(p[0], p[1]))
            .collect();
        let s: Vec<f64> = r.keypoints.iter().map(|p| p[2]).collect();
        let t0 = std::time::Instant::now();
        let spread = pose_spread(
            &SpreadInput {
                intrinsics: &k,
                model_keypoints_mm: model,
                keypoints_px: &px,
                confidences: &s,
                pose: &pose,
                cells_per_px,
            },
            cal,
            &Sampling {
                seed: record_seed(r, sampling.seed),
                ..*sampling
            },
        );
        r.timing_us
            .insert("conformal".into(), t0.elapsed().as_secs_f64() * 1e6);
        r.conformal = Some(spread);
    }
    let share = |a: usize, b: usize| a as f64 / b.max(1) as f64;
    let objects: Vec<ObjectCoverage> = counts
        .iter()
        .map(|(id, c)| ObjectCoverage {
            object: model_keypoints[id].0.clone(),
            quantile_cells: calibrations[id].quantile,
            calibration_instances: calibrations[id].scores,
            test_instances: c[1],
            coverage: share(c[0], c[1]),
            keypoint_coverage: share(c[2], c[3]),
        })
        .collect();
    let sum = |k: usize| counts.values().map(|c| c[k]).sum::<usize>();
    ConformalSummary {
        alpha: calibrations.values().next().map_or(f64::NAN, |c| c.alpha),
        calibration: calibration_name.to_string(),
        poses: sampling.poses,
        coverage: share(sum(0), sum(1)),
        test_instances: sum(1),
        keypoint_coverage: share(sum(2), sum(3)),
        objects,
    }
}

/// The coverage table of `report.md`.
pub fn conformal_markdown(s: &ConformalSummary) -> String {
    use std::fmt::Write as _;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "## Conformal keypoint sets (α = {}, calibrated on {}, {} poses per detection)\n",
        s.alpha, s.calibration, s.poses
    );
    let _ = writeln!(
        md,
        "Coverage on this split: **{:.2} %** of {} instances with every keypoint in its set \
         (target {:.0} %); {:.2} % of their keypoints.\n",
        100.0 * s.coverage,
        s.test_instances,
        100.0 * (1.0 - s.alpha),
        100.0 * s.keypoint_coverage
    );
    let _ = writeln!(
        md,
        "| object | q (heatmap cells) | calibration instances | instances | coverage | keypoint coverage |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for o in &s.objects {
        let _ = writeln!(
            md,
            "| {} | {:.3} | {} | {} | {:.2} % | {:.2} % |",
            o.object,
            o.quantile_cells,
            o.calibration_instances,
            o.test_instances,
            100.0 * o.coverage,
            100.0 * o.keypoint_coverage
        );
    }
    md
}
