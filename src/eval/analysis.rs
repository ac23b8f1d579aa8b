//! Analyses behind the report's plots and tables, beside the protocol's headline numbers:
//!
//! - [`pooled`]: the pooled test predictions of one method at one τ, read from
//!   [`Record::p_fail`] (each detection's failure probability is the mean over the k − 1
//!   detectors of the reverse k-fold protocol that tested it, filled in by
//!   [`evaluate`](super::report::evaluate)); the reliability diagrams, violins, ROC and PR curves
//!   and the visibility table are all computed from these.
//! - [`roc_curve`] and [`pr_curve`]: the curves whose areas are
//!   [`auroc`] and [`auprc`](crate::metrics::auprc), point for point as scikit-learn's
//!   `roc_curve` (without `drop_intermediate`) and `precision_recall_curve`.
//! - [`reliability`]: 10-bin reliability diagram data, binned exactly as
//!   [`ece`](crate::metrics::ece).
//! - [`by_visibility`]: the paper's occlusion table: failure rate ε_τ and AUROC per bin of
//!   occlusion 1 − `visib_fract` (0–20 %, …, 80–100 %), serialisable and as markdown.
//! - [`sample_efficiency`]: AUROC against the number of training samples per object: each
//!   training fold of the protocol subsampled (seeded) to n ∈ {10, 20, 50, 100, 200, all}, the
//!   protocol re-run, mean ± std over folds and repeats.
//!
//! Labels here are the geodesic ones (rotation error > τ), as the stored `p_fail` are.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use nalgebra::Vector3;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use super::protocol::{ObjectSamples, Summary};
use super::records::Record;
use super::report::{Method, ProtocolSettings};
use crate::detector::{Detector, TrainingInfo};
use crate::metrics::auroc;

/// The key of a method's pooled test prediction at τ in [`Record::p_fail`], e.g. `metapose@5`.
pub fn p_fail_key(method: &str, tau_deg: f64) -> String {
    format!("{method}@{tau_deg}")
}

/// The methods with a pooled test prediction at τ in any record, Meta Pose variants first, then
/// the others in alphabetical order.
pub fn methods_at(records: &[Record], tau_deg: f64) -> Vec<String> {
    let suffix = format!("@{tau_deg}");
    let set: BTreeSet<&str> = records
        .iter()
        .flat_map(|r| r.p_fail.keys())
        .filter_map(|k| k.strip_suffix(suffix.as_str()))
        .collect();
    let mut v: Vec<String> = set.into_iter().map(str::to_string).collect();
    v.sort_by_key(|m| (!m.starts_with("metapose"), m.clone()));
    v
}

/// True when a record is labelled in the protocol: it has a fold (it was scored) and a
/// geodesic rotation error.
fn labelled(r: &Record) -> Option<f64> {
    r.fold?;
    r.rot_err_deg
}

/// Pooled test predictions of one method at one τ.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Pooled {
    /// `true` = failure (geodesic rotation error > τ).
    pub labels: Vec<bool>,
    /// Predicted failure probability: mean over the k − 1 detectors that tested the detection.
    pub p_fail: Vec<f64>,
}

impl Pooled {
    /// Number of failures.
    pub fn failures(&self) -> usize {
        self.labels.iter().filter(|&&l| l).count()
    }
}

/// The pooled test predictions of `method` at `tau_deg`: every record with a fold, a geodesic
/// rotation error and a finite `p_fail["<method>@<τ>"]`, in record order.
pub fn pooled(records: &[Record], method: &str, tau_deg: f64) -> Pooled {
    let key = p_fail_key(method, tau_deg);
    let mut out = Pooled::default();
    for r in records {
        let (Some(err), Some(&p)) = (labelled(r), r.p_fail.get(&key)) else {
            continue;
        };
        if p.is_finite() {
            out.labels.push(err > tau_deg);
            out.p_fail.push(p);
        }
    }
    out
}

/// ROC curve points (false positive rate, true positive rate), from (0, 0) through one point
/// per distinct score (highest first) to (1, 1); its trapezoidal area is [`auroc`]. Empty when
/// a class is missing or the lengths differ.
pub fn roc_curve(labels: &[bool], scores: &[f64]) -> Vec<(f64, f64)> {
    if labels.len() != scores.len() {
        return Vec::new();
    }
    let curve = crate::metrics::binary_clf_curve(labels, scores);
    let Some(&(n_neg, n_pos, _)) = curve.last() else {
        return Vec::new();
    };
    if n_neg == 0.0 || n_pos == 0.0 {
        return Vec::new();
    }
    std::iter::once((0.0, 0.0))
        .chain(curve.iter().map(|&(fp, tp, _)| (fp / n_neg, tp / n_pos)))
        .collect()
}

/// Precision–recall curve points (recall, precision), one per distinct score from the highest
/// down, as scikit-learn's `precision_recall_curve` (reversed, without its final (0, 1)
/// point); the step sum Σ (R_k − R_{k−1}) P_k over them is
/// [`auprc`](crate::metrics::auprc). Empty when there are no failures or the lengths differ.
pub fn pr_curve(labels: &[bool], scores: &[f64]) -> Vec<(f64, f64)> {
    if labels.len() != scores.len() {
        return Vec::new();
    }
    let curve = crate::metrics::binary_clf_curve(labels, scores);
    let Some(&(_, n_pos, _)) = curve.last() else {
        return Vec::new();
    };
    if n_pos == 0.0 {
        return Vec::new();
    }
    curve
        .iter()
        .map(|&(fp, tp, _)| (tp / n_pos, tp / (tp + fp)))
        .collect()
}

/// One bin of a reliability diagram.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReliabilityBin {
    /// Lower edge of the bin on the predicted probability.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Detections whose predicted failure probability falls into the bin.
    pub count: usize,
    /// Mean predicted failure probability in the bin (NaN when empty).
    pub mean_predicted: f64,
    /// Observed failure frequency in the bin (NaN when empty).
    pub observed: f64,
}

/// Reliability diagram data: `bins` equal-width bins on [0, 1], a probability p falling into
/// bin ⌊p · bins⌋ (p = 1 into the last), exactly as [`ece`](crate::metrics::ece) bins them, so
/// that ECE = Σ count · |observed − mean_predicted| / n.
pub fn reliability(labels: &[bool], p_fail: &[f64], bins: usize) -> Vec<ReliabilityBin> {
    let bins = bins.max(1);
    let mut count = vec![0usize; bins];
    let mut pos = vec![0.0; bins];
    let mut conf = vec![0.0; bins];
    for (&l, &p) in labels.iter().zip(p_fail) {
        let b = ((p.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        count[b] += 1;
        pos[b] += f64::from(u8::from(l));
        conf[b] += p;
    }
    (0..bins)
        .map(|b| {
            let n = count[b] as f64;
            ReliabilityBin {
                lo: b as f64 / bins as f64,
                hi: (b + 1) as f64 / bins as f64,
                count: count[b],
                mean_predicted: if count[b] > 0 { conf[b] / n } else { f64::NAN },
                observed: if count[b] > 0 { pos[b] / n } else { f64::NAN },
            }
        })
        .collect()
}

/// Lower edges of the occlusion bins, percent; each bin is 20 points wide.
pub const OCCLUSION_BINS_PCT: [f64; 5] = [0.0, 20.0, 40.0, 60.0, 80.0];

/// The occlusion bin of a visible fraction: occlusion = 1 − `visib_fract`, bins [0, 20 %),
/// [20, 40 %), [40, 60 %), [60, 80 %), [80, 100 %]; i.e. `visib_fract` in (0.8, 1] → 0,
/// (0.6, 0.8] → 1, …, [0, 0.2] → 4. Compared on `visib_fract` itself, so that 0.8 is exactly
/// 20 % occlusion (1 − 0.8 is not exactly 0.2 in floating point). `None` for NaN.
pub fn occlusion_bin(visib_fract: f64) -> Option<usize> {
    if visib_fract.is_nan() {
        return None;
    }
    Some(
        [0.8, 0.6, 0.4, 0.2]
            .iter()
            .take_while(|&&e| !(visib_fract > e))
            .count(),
    )
}

/// One row of the occlusion table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisibilityBin {
    /// Occlusion range, percent `[lo, hi)` (the last bin includes 100 %).
    pub occlusion_pct: [f64; 2],
    /// The same range as `visib_fract` `(lo, hi]` (the last bin includes 0).
    pub visib_fract: [f64; 2],
    /// Labelled detections in the bin.
    pub detections: usize,
    /// Failures among them (geodesic rotation error > τ).
    pub failures: usize,
    /// ε_τ = failures / detections; `null` for an empty bin.
    pub failure_rate: Option<f64>,
    /// Per method, the AUROC of its pooled test predictions in the bin; `null` where only one
    /// class is present.
    pub auroc: BTreeMap<String, Option<f64>>,
    /// Per method, how many of the bin's detections have a test prediction.
    pub predicted: BTreeMap<String, usize>,
}

/// The occlusion table at one τ (the paper's table of failure rate and detector quality per
/// occlusion level).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisibilityTable {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Label variant: always `geodesic` (the stored test predictions are geodesic).
    pub labels: String,
    /// The methods of the AUROC columns, in display order.
    pub methods: Vec<String>,
    /// Five bins, least occluded first.
    pub bins: Vec<VisibilityBin>,
    /// Labelled detections without a (finite) `visib_fract`, left out of every bin.
    pub without_visibility: usize,
}

/// The occlusion table at `tau_deg`, from the records' pooled test predictions.
///
/// A detection enters when it is labelled (it has a fold, i.e. it was scored by
/// [`evaluate`](super::report::evaluate), and a geodesic rotation error) and has a finite
/// `visib_fract`; it counts towards ε_τ of its bin whether or not a method predicted it, and
/// towards a method's AUROC when it has that method's `p_fail` at τ. The methods are those of
/// [`methods_at`].
pub fn by_visibility(records: &[Record], tau_deg: f64) -> VisibilityTable {
    let methods = methods_at(records, tau_deg);
    let n_bins = OCCLUSION_BINS_PCT.len();
    let mut labels: Vec<Vec<bool>> = vec![Vec::new(); n_bins];
    // Per bin, per method: (labels, scores).
    type Scored = (Vec<bool>, Vec<f64>);
    let mut preds: Vec<BTreeMap<&str, Scored>> = vec![BTreeMap::new(); n_bins];
    let mut without_visibility = 0;
    for r in records {
        let Some(err) = labelled(r) else { continue };
        let Some(b) = r
            .visib_fract
            .filter(|v| v.is_finite())
            .and_then(occlusion_bin)
        else {
            without_visibility += 1;
            continue;
        };
        let failed = err > tau_deg;
        labels[b].push(failed);
        for m in &methods {
            if let Some(&p) = r.p_fail.get(&p_fail_key(m, tau_deg)) {
                if p.is_finite() {
                    let e = preds[b].entry(m.as_str()).or_default();
                    e.0.push(failed);
                    e.1.push(p);
                }
            }
        }
    }
    let bins = (0..n_bins)
        .map(|b| {
            let lo = OCCLUSION_BINS_PCT[b];
            let hi = lo + 20.0;
            let failures = labels[b].iter().filter(|&&l| l).count();
            let detections = labels[b].len();
            let mut auroc_by = BTreeMap::new();
            let mut predicted = BTreeMap::new();
            for m in &methods {
                let (l, p) = preds[b]
                    .get(m.as_str())
                    .map(|(l, p)| (l.as_slice(), p.as_slice()))
                    .unwrap_or((&[], &[]));
                let a = auroc(l, p).ok().filter(|a| !a.is_nan());
                auroc_by.insert(m.clone(), a);
                predicted.insert(m.clone(), l.len());
            }
            VisibilityBin {
                occlusion_pct: [lo, hi],
                visib_fract: [1.0 - hi / 100.0, 1.0 - lo / 100.0],
                detections,
                failures,
                failure_rate: (detections > 0).then(|| failures as f64 / detections as f64),
                auroc: auroc_by,
                predicted,
            }
        })
        .collect();
    VisibilityTable {
        tau_deg,
        labels: "geodesic".into(),
        methods,
        bins,
        without_visibility,
    }
}

/// The occlusion tables as a markdown section for `report.md`: per τ, one row per occlusion
/// bin with the detections, ε_τ and each method's AUROC, in %.
pub fn visibility_markdown(tables: &[VisibilityTable]) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "## Failure rate and detector quality by occlusion\n");
    let _ = writeln!(
        md,
        "Occlusion = 1 − visib_fract. Pooled test predictions (each detection's probability is the mean over the k − 1 detectors that tested it), geodesic labels. ε_τ and AUROC in %.\n"
    );
    let pct = |x: Option<f64>| x.map_or("–".to_string(), |v| format!("{:.1}", 100.0 * v));
    for t in tables {
        let _ = write!(md, "| τ = {}° occlusion | detections | ε_τ |", t.tau_deg);
        for m in &t.methods {
            let _ = write!(md, " AUROC {m} |");
        }
        let _ = writeln!(md);
        let _ = writeln!(md, "|---|---|---|{}", "---|".repeat(t.methods.len()));
        for b in &t.bins {
            let _ = write!(
                md,
                "| {:.0}–{:.0} % | {} | {} |",
                b.occlusion_pct[0],
                b.occlusion_pct[1],
                b.detections,
                pct(b.failure_rate)
            );
            for m in &t.methods {
                let _ = write!(md, " {} |", pct(b.auroc.get(m).copied().flatten()));
            }
            let _ = writeln!(md);
        }
        if t.without_visibility > 0 {
            let _ = writeln!(
                md,
                "\n{} labelled detections without visib_fract are left out.",
                t.without_visibility
            );
        }
        let _ = writeln!(md);
    }
    md
}

/// Settings of [`sample_efficiency`].
#[derive(Debug, Clone, PartialEq)]
pub struct EfficiencySettings {
    /// Training samples per object and fold to subsample to (each below the fold's size).
    pub sizes: Vec<usize>,
    /// Also run on the full training folds (the protocol itself).
    pub include_all: bool,
    /// Seeded subsamples per size (the full folds are run once: there is nothing to draw).
    pub repeats: usize,
    /// Seed of the subsampling.
    pub seed: u64,
}

impl Default for EfficiencySettings {
    /// n ∈ {10, 20, 50, 100, 200, all}, 5 repeats, seed 0.
    fn default() -> Self {
        Self {
            sizes: vec![10, 20, 50, 100, 200],
            include_all: true,
            repeats: 5,
            seed: 0,
        }
    }
}

/// One point of a sample-efficiency curve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EfficiencyPoint {
    /// Requested training samples per object; `None` = the full training fold.
    pub requested: Option<usize>,
    /// Mean training samples per object actually used (a fold smaller than the request is used
    /// whole).
    pub train_samples: f64,
    /// AUROC of the test predictions pooled over objects within a fold (the report's `all`),
    /// mean ± std over folds × repeats.
    pub auroc: Summary,
    /// (repeat, fold) runs with an AUROC.
    pub runs: usize,
    /// (repeat, fold, object) trainings skipped because the subsample held one class only.
    pub skipped: usize,
}

/// AUROC against training-set size for one method at one τ.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleEfficiency {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Method name.
    pub method: String,
    /// Label variant (`geodesic` from [`sample_efficiency_all`]).
    pub labels: String,
    /// k of the protocol.
    pub folds: usize,
    /// One point per size, ascending, the full folds last.
    pub points: Vec<EfficiencyPoint>,
}

/// Sample efficiency of one method at one τ: reverse k-fold as in
/// [`reverse_kfold`](super::protocol::reverse_kfold), with each object's training fold
/// replaced by a seeded random subsample of n of its samples (the whole fold when it has n or
/// fewer); the test set of each detector stays the full other k − 1 folds. Per (repeat, fold),
/// the AUROC of the test predictions pooled over objects; per n, mean ± std over all
/// (repeat, fold) runs. A training subsample with one class only yields no detector and is
/// counted in [`EfficiencyPoint::skipped`]; its object's test samples are left out of that
/// run, as in the protocol.
pub fn sample_efficiency(
    samples: &BTreeMap<String, ObjectSamples>,
    feature_names: &dyn Fn(&str) -> Vec<String>,
    k: usize,
    tau_deg: f64,
    method: &str,
    settings: &EfficiencySettings,
) -> SampleEfficiency {
    let mut requests: Vec<Option<usize>> = {
        let mut s = settings.sizes.clone();
        s.sort_unstable();
        s.dedup();
        s.into_iter().map(Some).collect()
    };
    if settings.include_all {
        requests.push(None);
    }
    let points = requests
        .into_iter()
        .map(|req| {
            let repeats = if req.is_some() {
                settings.repeats.max(1)
            } else {
                1
            };
            let (mut values, mut used, mut skipped) = (Vec::new(), Vec::new(), 0);
            for rep in 0..repeats {
                let seed = settings
                    .seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add((req.unwrap_or(0) as u64) << 20)
                    .wrapping_add(rep as u64);
                let mut rng = Pcg64Mcg::seed_from_u64(seed);
                for fold in 0..k {
                    let (mut l_all, mut p_all) = (Vec::new(), Vec::new());
                    for (object, s) in samples {
                        let mut train: Vec<usize> =
                            (0..s.rows.len()).filter(|&i| s.folds[i] == fold).collect();
                        if let Some(n) = req {
                            if n < train.len() {
                                let mut pick: Vec<usize> = sample(&mut rng, train.len(), n)
                                    .into_iter()
                                    .map(|j| train[j])
                                    .collect();
                                pick.sort_unstable();
                                train = pick;
                            }
                        }
                        if train.is_empty() {
                            continue;
                        }
                        let rows: Vec<Vec<f64>> =
                            train.iter().map(|&i| s.rows[i].clone()).collect();
                        let labels: Vec<bool> = train.iter().map(|&i| s.labels[i]).collect();
                        let info = TrainingInfo {
                            dataset: String::new(),
                            split: format!("fold {fold} of {k}, subsample {req:?}"),
                            samples: rows.len(),
                            failures: labels.iter().filter(|&&l| l).count(),
                        };
                        let Ok(det) = Detector::train(
                            object,
                            tau_deg,
                            feature_names(object),
                            &rows,
                            &labels,
                            info,
                        ) else {
                            skipped += 1;
                            continue;
                        };
                        used.push(train.len() as f64);
                        for i in (0..s.rows.len()).filter(|&i| s.folds[i] != fold) {
                            if let Ok(p) = det.probability(&s.rows[i]) {
                                if p.is_finite() {
                                    l_all.push(s.labels[i]);
                                    p_all.push(p);
                                }
                            }
                        }
                    }
                    if let Ok(a) = auroc(&l_all, &p_all) {
                        if !a.is_nan() {
                            values.push(a);
                        }
                    }
                }
            }
            EfficiencyPoint {
                requested: req,
                train_samples: Summary::of(&used).mean,
                auroc: Summary::of(&values),
                runs: values.len(),
                skipped,
            }
        })
        .collect();
    SampleEfficiency {
        tau_deg,
        method: method.to_string(),
        labels: "geodesic".into(),
        folds: k,
        points,
    }
}

/// [`sample_efficiency`] for every τ of the protocol and both methods of the report
/// ([`Method::MetaPose`], [`Method::MaxConfidence`]), on geodesic labels, from records whose
/// folds [`evaluate`](super::report::evaluate) has filled in (records without a fold, a
/// rotation error, a model or a feature row are left out, as in the protocol).
pub fn sample_efficiency_all(
    records: &[Record],
    model_keypoints: &BTreeMap<u32, (String, Vec<Vector3<f64>>)>,
    protocol: &ProtocolSettings,
    settings: &EfficiencySettings,
) -> Vec<SampleEfficiency> {
    let mut out = Vec::new();
    for &tau in &protocol.taus_deg {
        for method in [Method::MetaPose, Method::MaxConfidence] {
            let mut samples: BTreeMap<String, ObjectSamples> = BTreeMap::new();
            let mut columns: BTreeMap<String, Vec<String>> = BTreeMap::new();
            for r in records {
                let (Some(fold), Some(err)) = (r.fold, r.rot_err_deg) else {
                    continue;
                };
                let Some((name, model)) = model_keypoints.get(&r.obj_id) else {
                    continue;
                };
                let Some(row) = method.row(r, model) else {
                    continue;
                };
                let s = samples.entry(name.clone()).or_default();
                s.rows.push(row);
                s.labels.push(err > tau);
                s.folds.push(fold);
                columns
                    .entry(name.clone())
                    .or_insert_with(|| method.columns(model.len()));
            }
            let names = |o: &str| columns.get(o).cloned().unwrap_or_default();
            out.push(sample_efficiency(
                &samples,
                &names,
                protocol.folds,
                tau,
                method.name(),
                settings,
            ));
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::eval::protocol::assign_folds;
    use crate::metrics::auprc;
    use rand::Rng;

    /// A record with only what the analyses read.
    pub(crate) fn rec(obj_id: u32, visib: f64, err_deg: f64, p: &[(&str, f64)]) -> Record {
        Record {
            bag: None,
            stamp_ns: None,
            scene_id: 0,
            im_id: 0,
            obj_id,
            inst: 0,
            status: "ok".into(),
            reason: None,
            visib_fract: Some(visib),
            bbox: [0.0; 4],
            k: [0.0; 9],
            r: None,
            t: None,
            r_gt: [0.0; 9],
            t_gt: [0.0; 3],
            keypoints: Vec::new(),
            rot_err_deg: Some(err_deg),
            rot_err_sym_deg: Some(err_deg),
            trans_err_mm: None,
            fold: Some(0),
            p_fail: p.iter().map(|&(k, v)| (k.to_string(), v)).collect(),
            conformal: None,
            render: None,
            temporal: None,
            consensus_err_deg: None,
            timing_us: BTreeMap::new(),
        }
    }

    #[test]
    fn occlusion_bin_edges() {
        assert_eq!(occlusion_bin(1.0), Some(0));
        assert_eq!(occlusion_bin(0.81), Some(0));
        assert_eq!(occlusion_bin(0.8), Some(1)); // exactly 20 % occluded
        assert_eq!(occlusion_bin(0.6), Some(2));
        assert_eq!(occlusion_bin(0.2), Some(4));
        assert_eq!(occlusion_bin(0.0), Some(4));
        assert_eq!(occlusion_bin(f64::NAN), None);
    }

    #[test]
    fn visibility_table_known_answer() {
        let mut records = vec![
            // Bin 0 (visib 0.9): 1 failure of 4; metapose ranks perfectly, max-confidence
            // inversely.
            rec(
                1,
                0.9,
                1.0,
                &[("metapose@5", 0.1), ("max-confidence@5", 0.9)],
            ),
            rec(
                1,
                0.9,
                2.0,
                &[("metapose@5", 0.2), ("max-confidence@5", 0.8)],
            ),
            rec(
                1,
                0.95,
                3.0,
                &[("metapose@5", 0.3), ("max-confidence@5", 0.7)],
            ),
            rec(
                2,
                1.0,
                9.0,
                &[("metapose@5", 0.9), ("max-confidence@5", 0.1)],
            ),
            // Bin 2 (visib 0.5): 2 failures of 3; metapose: one swap → AUROC 1/2.
            rec(
                1,
                0.5,
                1.0,
                &[("metapose@5", 0.6), ("max-confidence@5", 0.5)],
            ),
            rec(
                1,
                0.5,
                7.0,
                &[("metapose@5", 0.9), ("max-confidence@5", 0.5)],
            ),
            rec(
                1,
                0.45,
                8.0,
                &[("metapose@5", 0.4), ("max-confidence@5", 0.5)],
            ),
            // Bin 4 (visib 0.1): only failures → AUROC undefined.
            rec(2, 0.1, 20.0, &[("metapose@5", 0.9)]),
            // Left out: no visibility; not scored (no fold).
            rec(1, f64::NAN, 20.0, &[("metapose@5", 0.9)]),
        ];
        let mut unscored = rec(1, 0.9, 20.0, &[]);
        unscored.fold = None;
        records.push(unscored);
        let t = by_visibility(&records, 5.0);
        assert_eq!(t.methods, ["metapose", "max-confidence"]);
        assert_eq!(t.without_visibility, 1);
        let b = &t.bins;
        assert_eq!(b.len(), 5);
        assert_eq!(b[0].occlusion_pct, [0.0, 20.0]);
        assert!((b[0].visib_fract[0] - 0.8).abs() < 1e-12);
        assert_eq!((b[0].detections, b[0].failures), (4, 1));
        assert_eq!(b[0].failure_rate, Some(0.25));
        assert_eq!(b[0].auroc["metapose"], Some(1.0));
        assert_eq!(b[0].auroc["max-confidence"], Some(0.0));
        assert_eq!((b[1].detections, b[1].failure_rate), (0, None));
        assert_eq!(b[1].auroc["metapose"], None);
        assert_eq!((b[2].detections, b[2].failures), (3, 2));
        assert!((b[2].failure_rate.unwrap() - 2.0 / 3.0).abs() < 1e-15);
        assert_eq!(b[2].auroc["metapose"], Some(0.5));
        assert_eq!(b[2].auroc["max-confidence"], Some(0.5)); // all tied
        assert_eq!((b[4].detections, b[4].failures), (1, 1));
        assert_eq!(b[4].auroc["metapose"], None);
        assert_eq!(b[4].predicted["max-confidence"], 0);
        // At τ = 10 nobody has predictions: labels only.
        let t10 = by_visibility(&records, 10.0);
        assert!(t10.methods.is_empty());
        assert_eq!(t10.bins[4].failures, 1);
        let md = visibility_markdown(std::slice::from_ref(&t));
        assert!(md.contains("| 0–20 % | 4 | 25.0 | 100.0 | 0.0 |"), "{md}");
        assert!(md.contains("| 20–40 % | 0 | – | – | – |"), "{md}");
        let json = serde_json::to_value(&t).unwrap();
        assert_eq!(json["bins"][1]["failure_rate"], serde_json::Value::Null);
    }

    #[test]
    fn curves_match_metrics() {
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let labels: Vec<bool> = (0..300).map(|_| rng.random_bool(0.3)).collect();
        // Rounded scores: many ties.
        let scores: Vec<f64> = labels
            .iter()
            .map(|&l| ((f64::from(u8::from(l)) * 0.3 + rng.random::<f64>()) * 20.0).round() / 20.0)
            .collect();
        let roc = roc_curve(&labels, &scores);
        assert_eq!(roc[0], (0.0, 0.0));
        assert_eq!(*roc.last().unwrap(), (1.0, 1.0));
        let area: f64 = roc
            .windows(2)
            .map(|w| (w[1].0 - w[0].0) * (w[1].1 + w[0].1) / 2.0)
            .sum();
        assert!((area - auroc(&labels, &scores).unwrap()).abs() < 1e-12);
        let pr = pr_curve(&labels, &scores);
        let mut ap = 0.0;
        let mut r0 = 0.0;
        for &(r, p) in &pr {
            ap += (r - r0) * p;
            r0 = r;
        }
        assert!((ap - auprc(&labels, &scores).unwrap()).abs() < 1e-12);
        assert!(roc_curve(&[true, true], &[0.1, 0.2]).is_empty());
        assert!(pr_curve(&[false], &[0.1]).is_empty());
    }

    #[test]
    fn reliability_bins_sum_to_ece() {
        let labels = [true, false, false, true, true, false];
        let p = [0.05, 0.05, 0.55, 0.58, 1.0, 0.95];
        let bins = reliability(&labels, &p, 10);
        assert_eq!(bins.len(), 10);
        assert_eq!(bins[0].count, 2);
        assert_eq!(bins[0].observed, 0.5);
        assert!((bins[5].mean_predicted - 0.565).abs() < 1e-12);
        assert_eq!(bins[9].count, 2);
        assert!(bins[3].observed.is_nan());
        let n = labels.len() as f64;
        let from_bins: f64 = bins
            .iter()
            .filter(|b| b.count > 0)
            .map(|b| b.count as f64 * (b.observed - b.mean_predicted).abs() / n)
            .sum();
        let e = crate::metrics::ece(&labels, &p, 10).unwrap();
        assert!((from_bins - e).abs() < 1e-12);
    }

    #[test]
    fn pooled_reads_geodesic_labels_and_skips_unpredicted() {
        let records = vec![
            rec(1, 0.9, 6.0, &[("metapose@5", 0.7)]),
            rec(1, 0.9, 4.0, &[("metapose@5", 0.2)]),
            rec(1, 0.9, 4.0, &[("metapose@10", 0.2)]),
        ];
        let p = pooled(&records, "metapose", 5.0);
        assert_eq!(p.labels, [true, false]);
        assert_eq!(p.p_fail, [0.7, 0.2]);
        assert_eq!(p.failures(), 1);
        assert_eq!(methods_at(&records, 10.0), ["metapose"]);
    }

    /// Two objects, an informative feature plus noise columns (many columns make small training
    /// sets overfit, as Meta Pose's 72 features do).
    fn informative_samples(n: usize, seed: u64) -> BTreeMap<String, ObjectSamples> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut samples = BTreeMap::new();
        for object in ["cat", "drill"] {
            let labels: Vec<bool> = (0..n).map(|_| rng.random_bool(0.4)).collect();
            let rows = labels
                .iter()
                .map(|&l| {
                    let mut row = vec![f64::from(u8::from(l)) + rng.random::<f64>() * 1.5];
                    row.extend((0..8).map(|_| rng.random::<f64>()));
                    row
                })
                .collect();
            samples.insert(
                object.to_string(),
                ObjectSamples {
                    rows,
                    labels,
                    folds: assign_folds(n, 5, 3),
                },
            );
        }
        samples
    }

    #[test]
    fn sample_efficiency_improves_with_data() {
        let samples = informative_samples(800, 1);
        let names = |_: &str| (0..9).map(|i| format!("x{i}")).collect::<Vec<_>>();
        let settings = EfficiencySettings {
            sizes: vec![10, 40, 100],
            include_all: true,
            repeats: 3,
            seed: 2,
        };
        let eff = sample_efficiency(&samples, &names, 5, 5.0, "test", &settings);
        assert_eq!(eff.points.len(), 4);
        let req: Vec<Option<usize>> = eff.points.iter().map(|p| p.requested).collect();
        assert_eq!(req, [Some(10), Some(40), Some(100), None]);
        // Each fold holds 160 samples per object.
        assert_eq!(eff.points[1].train_samples, 40.0);
        assert_eq!(eff.points[3].train_samples, 160.0);
        assert_eq!(eff.points[3].runs, 5);
        let a: Vec<f64> = eff.points.iter().map(|p| p.auroc.mean).collect();
        // Monotone-ish: every step up by at least −0.01, and a clear gain overall.
        for w in a.windows(2) {
            assert!(w[1] > w[0] - 0.01, "{a:?}");
        }
        assert!(a[3] - a[0] > 0.08, "{a:?}");
        assert!(a[3] > 0.85, "{a:?}");
        // Subsamples vary between repeats, the full folds do not.
        assert!(eff.points[0].auroc.std > eff.points[3].auroc.std, "{eff:?}");
        // Seeded.
        assert_eq!(
            eff,
            sample_efficiency(&samples, &names, 5, 5.0, "test", &settings)
        );
    }

    #[test]
    fn sample_efficiency_counts_one_class_subsamples() {
        let mut samples = informative_samples(200, 3);
        // Make one object nearly all successes: tiny subsamples hold one class only.
        let s = samples.get_mut("cat").unwrap();
        for (i, l) in s.labels.iter_mut().enumerate() {
            *l = i % 40 == 0;
        }
        let names = |_: &str| (0..9).map(|i| format!("x{i}")).collect::<Vec<_>>();
        let settings = EfficiencySettings {
            sizes: vec![5],
            include_all: false,
            repeats: 3,
            seed: 0,
        };
        let eff = sample_efficiency(&samples, &names, 5, 5.0, "test", &settings);
        assert!(eff.points[0].skipped > 0, "{eff:?}");
        assert!(eff.points[0].runs > 0);
    }
}
