//! How good the keypoints and poses are, per occlusion bin (the network's own quality, apart
//! from any failure detector): PCK at 5 px and mean error of the keypoints against the ground
//! truth projected with the record's K, and the rotation error distribution (median, ε5, ε10),
//! geodesic and up to the object's symmetries (a symmetric object's twin pose is no failure for
//! a grasp).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::analysis::occlusion_bin;
use super::records::Record;
use super::runtime::median;

/// One occlusion bin of [`accuracy_by_occlusion`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AccuracyBin {
    /// Occlusion range, percent (`"all"` row: [0, 100]).
    pub occlusion_pct: [f64; 2],
    /// Detections with keypoints.
    pub detections: usize,
    /// Keypoints compared.
    pub keypoints: usize,
    /// Share of keypoints within 5 px of the projected ground truth.
    pub pck5: Option<f64>,
    /// Mean keypoint error, px.
    pub mean_px: Option<f64>,
    /// Detections with a pose.
    pub posed: usize,
    /// Median geodesic rotation error of the posed detections, degrees.
    pub median_rot_deg: Option<f64>,
    /// Share of detections (posed or not) whose rotation error exceeds 5° (no pose = failure).
    pub eps5: Option<f64>,
    /// The same above 10°.
    pub eps10: Option<f64>,
    /// Median symmetry-aware rotation error (minimum over the object's discrete symmetries),
    /// degrees; equal to the geodesic one for objects without symmetries.
    pub median_rot_sym_deg: Option<f64>,
    /// Share of detections whose symmetry-aware rotation error exceeds 5° (no pose = failure).
    pub eps5_sym: Option<f64>,
    /// The same above 10°.
    pub eps10_sym: Option<f64>,
}

/// Rotation errors of one bin under one error definition: the posed detections' errors and
/// the failure counts over all detections.
#[derive(Default)]
struct RotationTally {
    errors: Vec<f64>,
    over5: usize,
    over10: usize,
}

impl RotationTally {
    /// Counts one detection: `err` its rotation error in degrees, `None` without a pose.
    fn add(&mut self, err: Option<f64>) {
        let e = err.unwrap_or(f64::INFINITY);
        if let Some(e) = err {
            self.errors.push(e);
        }
        self.over5 += usize::from(e > 5.0);
        self.over10 += usize::from(e > 10.0);
    }

    /// Median of the posed detections' errors, degrees.
    fn median(&self) -> Option<f64> {
        (!self.errors.is_empty()).then(|| median(self.errors.clone()))
    }
}

/// Five bins (least occluded first) and a last row over all detections with a visible fraction.
pub fn accuracy_by_occlusion(
    records: &[Record],
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
) -> Vec<AccuracyBin> {
    #[derive(Default)]
    struct Acc {
        dets: usize,
        kps: usize,
        within: usize,
        err_sum: f64,
        n: usize,
        geodesic: RotationTally,
        symmetric: RotationTally,
    }
    let mut bins: Vec<Acc> = (0..6).map(|_| Acc::default()).collect();
    for r in records {
        let Some(bin) = r.visib_fract.and_then(occlusion_bin) else {
            continue;
        };
        let Some((_, model)) = model_keypoints.get(&r.obj_id) else {
            continue;
        };
        let k = Matrix3::from_row_slice(&r.k);
        let rot = Matrix3::from_row_slice(&r.r_gt);
        let t = Vector3::from(r.t_gt);
        for b in [bin, 5] {
            let a = &mut bins[b];
            a.n += 1;
            a.geodesic.add(r.rot_err_deg);
            a.symmetric.add(r.rot_err_sym_deg.or(r.rot_err_deg));
            if r.keypoints.len() == model.len() {
                a.dets += 1;
                for (kp, x) in r.keypoints.iter().zip(model) {
                    let p = k * (rot * x + t);
                    if !(p.z > 0.0) {
                        continue;
                    }
                    let err = ((kp[0] - p.x / p.z).powi(2) + (kp[1] - p.y / p.z).powi(2)).sqrt();
                    a.kps += 1;
                    a.within += usize::from(err <= 5.0);
                    a.err_sum += err;
                }
            }
        }
    }
    let ranges = [
        [0.0, 20.0],
        [20.0, 40.0],
        [40.0, 60.0],
        [60.0, 80.0],
        [80.0, 100.0],
        [0.0, 100.0],
    ];
    bins.into_iter()
        .zip(ranges)
        .map(|(a, range)| {
            let frac = |x: usize, n: usize| (n > 0).then(|| x as f64 / n as f64);
            AccuracyBin {
                occlusion_pct: range,
                detections: a.dets,
                keypoints: a.kps,
                pck5: frac(a.within, a.kps),
                mean_px: (a.kps > 0).then(|| a.err_sum / a.kps as f64),
                posed: a.geodesic.errors.len(),
                median_rot_deg: a.geodesic.median(),
                eps5: frac(a.geodesic.over5, a.n),
                eps10: frac(a.geodesic.over10, a.n),
                median_rot_sym_deg: a.symmetric.median(),
                eps5_sym: frac(a.symmetric.over5, a.n),
                eps10_sym: frac(a.symmetric.over10, a.n),
            }
        })
        .collect()
}

/// The table as Markdown.
pub fn accuracy_markdown(bins: &[AccuracyBin]) -> String {
    let f = |v: Option<f64>, scale: f64, digits: usize| {
        v.map_or("–".to_string(), |x| format!("{:.*}", digits, x * scale))
    };
    let mut s = String::from(
        "## Keypoints and poses per occlusion level\n\n\
         | occlusion | detections | PCK@5 px | mean px | posed | median rot. err. | ε5 | ε10 | \
         up to symmetry: median | ε5 | ε10 |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (i, b) in bins.iter().enumerate() {
        let label = if i == 5 {
            "all".to_string()
        } else {
            format!("{:.0}–{:.0} %", b.occlusion_pct[0], b.occlusion_pct[1])
        };
        s.push_str(&format!(
            "| {label} | {} | {} | {} | {} | {}° | {} | {} | {}° | {} | {} |\n",
            b.detections,
            f(b.pck5, 100.0, 1),
            f(b.mean_px, 1.0, 1),
            b.posed,
            f(b.median_rot_deg, 1.0, 2),
            f(b.eps5, 1.0, 2),
            f(b.eps10, 1.0, 2),
            f(b.median_rot_sym_deg, 1.0, 2),
            f(b.eps5_sym, 1.0, 2),
            f(b.eps10_sym, 1.0, 2),
        ));
    }
    s.push_str(
        "\nε counts a detection without a pose as a failure. \"Up to symmetry\": the rotation \
         error minimised over the object's discrete symmetries (BOP `symmetries_discrete`).\n",
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(visib: f64, kp_offset: f64, rot_err: Option<f64>) -> Record {
        symmetric_record(visib, kp_offset, rot_err, rot_err)
    }

    fn symmetric_record(
        visib: f64,
        kp_offset: f64,
        rot_err: Option<f64>,
        rot_err_sym: Option<f64>,
    ) -> Record {
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 50.0, 0.0, 0.0, 1.0];
        // One keypoint at the model origin, object 500 mm ahead: projects to (50, 50).
        Record {
            bag: None,
            stamp_ns: None,
            scene_id: 0,
            im_id: 0,
            obj_id: 1,
            inst: 0,
            status: "ok".into(),
            reason: None,
            visib_fract: Some(visib),
            bbox: [0.0; 4],
            k,
            r: None,
            t: None,
            r_gt: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            t_gt: [0.0, 0.0, 500.0],
            keypoints: vec![[50.0 + kp_offset, 50.0, 0.9]],
            rot_err_deg: rot_err,
            rot_err_sym_deg: rot_err_sym,
            trans_err_mm: None,
            fold: None,
            p_fail: BTreeMap::new(),
            conformal: None,
            render: None,
            temporal: None,
            consensus_err_deg: None,
            timing_us: BTreeMap::new(),
        }
    }

    #[test]
    fn hand_counted_bins() {
        let model = BTreeMap::from([(1, ("o".to_string(), vec![Vector3::zeros()]))]);
        let recs = [
            record(0.95, 3.0, Some(2.0)),
            record(0.9, 8.0, Some(12.0)),
            record(0.1, 1.0, None),
        ];
        let bins = accuracy_by_occlusion(&recs, &model);
        assert_eq!(bins[0].keypoints, 2);
        assert_eq!(bins[0].pck5, Some(0.5));
        assert_eq!(bins[0].mean_px, Some(5.5));
        assert_eq!(bins[0].median_rot_deg, Some(7.0));
        assert_eq!(bins[0].eps5, Some(0.5));
        assert_eq!(bins[0].eps10, Some(0.5));
        assert_eq!(bins[4].posed, 0);
        assert_eq!(bins[4].eps10, Some(1.0), "no pose counts as a failure");
        assert_eq!(bins[5].detections, 3);
        assert!(accuracy_markdown(&bins).contains("| all | 3 |"));
        assert_eq!(
            bins[0].eps5_sym, bins[0].eps5,
            "no symmetries: the same figures"
        );
        assert_eq!(bins[0].median_rot_sym_deg, bins[0].median_rot_deg);
    }

    #[test]
    fn a_symmetric_twin_is_no_failure_up_to_symmetry() {
        let model = BTreeMap::from([(1, ("o".to_string(), vec![Vector3::zeros()]))]);
        // A half-turn flip (178° geodesic, 1° up to symmetry), a 7° pose and one without a pose.
        let recs = [
            symmetric_record(0.95, 0.0, Some(178.0), Some(1.0)),
            symmetric_record(0.95, 0.0, Some(7.0), Some(7.0)),
            symmetric_record(0.95, 0.0, None, None),
        ];
        let bins = accuracy_by_occlusion(&recs, &model);
        let b = &bins[0];
        assert_eq!((b.eps5, b.eps10), (Some(1.0), Some(2.0 / 3.0)));
        assert_eq!(
            (b.eps5_sym, b.eps10_sym),
            (Some(2.0 / 3.0), Some(1.0 / 3.0))
        );
        assert_eq!(b.median_rot_deg, Some(92.5));
        assert_eq!(b.median_rot_sym_deg, Some(4.0));
        assert!(accuracy_markdown(&bins).contains("| 92.50° | 1.00 | 0.67 | 4.00° | 0.67 | 0.33 |"));
    }
}
