//! The paper's evaluation protocol: reverse k-fold cross-validation. The detections are split
//! into k seeded folds; for each fold, a detector per object is trained on that fold alone and
//! tested on the other k − 1; each metric is reported as mean ± std over the k folds, per object,
//! pooled over objects (`"all"`: every object's test predictions of a fold together) and as the
//! mean over objects (`"mean"`, the paper's "Avg" column).

use std::collections::BTreeMap;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::detector::{Detector, Regularisation, TrainingInfo};
use crate::metrics::{auprc, auroc, ece, Confusion};

/// Fold of each of `n` samples: a seeded permutation dealt round-robin into `k` folds (sizes
/// differ by at most one).
pub fn assign_folds(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut Pcg64Mcg::seed_from_u64(seed));
    let mut fold = vec![0; n];
    for (rank, &i) in order.iter().enumerate() {
        fold[i] = rank % k.max(1);
    }
    fold
}

/// Mean and standard deviation (population, ddof 0) over folds; NaN folds are left out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Mean over folds.
    pub mean: f64,
    /// Standard deviation over folds.
    pub std: f64,
}

impl Summary {
    /// Summarises per-fold values, ignoring NaN (a fold where the metric is undefined).
    pub fn of(values: &[f64]) -> Self {
        let v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
            };
        }
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        Self {
            mean,
            std: var.sqrt(),
        }
    }
}

/// The samples of one object for one method: feature rows, failure labels, folds.
#[derive(Debug, Clone, Default)]
pub struct ObjectSamples {
    /// Feature rows (one per detection), columns as `feature_names`.
    pub rows: Vec<Vec<f64>>,
    /// `true` = failure (rotation error > τ).
    pub labels: Vec<bool>,
    /// Fold of each row.
    pub folds: Vec<usize>,
}

/// One row of the report's results: a method at a τ on an object (or "all" / "mean").
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ResultRow {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Method name (`metapose`, `max-confidence`, …).
    pub method: String,
    /// Object name, `all` or `mean`.
    pub object: String,
    /// Share of failures among the evaluated detections.
    pub failure_rate: f64,
    /// Accuracy at the detector's threshold t*.
    pub accuracy: Summary,
    /// F1 of the failure class at t*.
    pub f1: Summary,
    /// Area under the ROC curve.
    pub auroc: Summary,
    /// Average precision.
    pub auprc: Summary,
    /// Expected calibration error, 10 bins.
    pub ece: Summary,
}

/// Per-fold metric values.
#[derive(Debug, Clone, Default)]
struct FoldMetrics {
    accuracy: Vec<f64>,
    f1: Vec<f64>,
    auroc: Vec<f64>,
    auprc: Vec<f64>,
    ece: Vec<f64>,
}

impl FoldMetrics {
    fn push(&mut self, labels: &[bool], p: &[f64], verdict: &[bool]) {
        if labels.is_empty() {
            return;
        }
        let c = Confusion::new(labels, verdict);
        self.accuracy.push(c.accuracy());
        self.f1.push(c.f1());
        self.auroc.push(auroc(labels, p).unwrap_or(f64::NAN));
        self.auprc.push(auprc(labels, p).unwrap_or(f64::NAN));
        self.ece.push(ece(labels, p, 10).unwrap_or(f64::NAN));
    }

    fn row(&self, tau_deg: f64, method: &str, object: &str, failure_rate: f64) -> ResultRow {
        ResultRow {
            tau_deg,
            method: method.to_string(),
            object: object.to_string(),
            failure_rate,
            accuracy: Summary::of(&self.accuracy),
            f1: Summary::of(&self.f1),
            auroc: Summary::of(&self.auroc),
            auprc: Summary::of(&self.auprc),
            ece: Summary::of(&self.ece),
        }
    }
}

/// The test predictions of one fold of one object: labels, probabilities, verdicts, and the
/// index of each into the object's samples.
#[derive(Debug, Clone, Default)]
pub struct FoldPredictions {
    /// Index into [`ObjectSamples::rows`].
    pub index: Vec<usize>,
    /// Failure labels.
    pub labels: Vec<bool>,
    /// Predicted failure probabilities.
    pub p_fail: Vec<f64>,
    /// Verdicts at t* (`true` = failure).
    pub verdict: Vec<bool>,
}

/// Everything reverse k-fold produced for one method at one τ.
#[derive(Debug, Clone)]
pub struct ProtocolOutcome {
    /// The report rows: one per object, then `all` and `mean`.
    pub rows: Vec<ResultRow>,
    /// Test predictions per object, per training fold.
    pub predictions: BTreeMap<String, Vec<FoldPredictions>>,
    /// The detector trained on each fold, per object (`None` where a fold had one class).
    pub detectors: BTreeMap<String, Vec<Option<Detector>>>,
    /// The object folds that got no detector, `object/fold` (their test samples are left out).
    pub untrained: Vec<String>,
    /// Object folds in all (objects × k).
    pub object_folds: usize,
}

/// Runs reverse k-fold for one method at one τ over every object.
///
/// A fold whose training part holds one class only gets no detector for that object; its test
/// samples are then left out of that fold's metrics (and counted nowhere else), as no calibrated
/// probability exists.
pub fn reverse_kfold(
    samples: &BTreeMap<String, ObjectSamples>,
    feature_names: &dyn Fn(&str) -> Vec<String>,
    k: usize,
    tau_deg: f64,
    method: &str,
    regularisation: Regularisation,
) -> ProtocolOutcome {
    let mut per_object: BTreeMap<String, FoldMetrics> = BTreeMap::new();
    let mut pooled = FoldMetrics::default();
    let mut mean_over_objects: Vec<FoldMetrics> = Vec::new();
    let mut predictions: BTreeMap<String, Vec<FoldPredictions>> = BTreeMap::new();
    let mut detectors: BTreeMap<String, Vec<Option<Detector>>> = BTreeMap::new();
    // Object folds that could not be trained, `object/fold`: one line for all of them.
    let mut missing: Vec<String> = Vec::new();
    for fold in 0..k {
        let (mut all_l, mut all_p, mut all_v) = (Vec::new(), Vec::new(), Vec::new());
        let mut this_fold = FoldMetrics::default();
        for (object, s) in samples {
            let train: Vec<usize> = (0..s.rows.len()).filter(|&i| s.folds[i] == fold).collect();
            let rows: Vec<Vec<f64>> = train.iter().map(|&i| s.rows[i].clone()).collect();
            let labels: Vec<bool> = train.iter().map(|&i| s.labels[i]).collect();
            let info = TrainingInfo {
                dataset: String::new(),
                split: format!("fold {fold} of {k}"),
                samples: rows.len(),
                failures: labels.iter().filter(|&&l| l).count(),
            };
            let trained = Detector::train_with(
                object,
                tau_deg,
                feature_names(object),
                &rows,
                &labels,
                info,
                regularisation,
            );
            let preds = match &trained {
                Ok(det) => {
                    let mut fp = FoldPredictions::default();
                    for i in (0..s.rows.len()).filter(|&i| s.folds[i] != fold) {
                        let p = det.probability(&s.rows[i]).unwrap_or(f64::NAN);
                        fp.index.push(i);
                        fp.labels.push(s.labels[i]);
                        fp.p_fail.push(p);
                        fp.verdict.push(det.is_failure(p));
                    }
                    fp
                }
                Err(e) => {
                    tracing::debug!(object, fold, method, tau_deg, error = %e, "no detector for this fold");
                    missing.push(format!("{object}/{fold}"));
                    FoldPredictions::default()
                }
            };
            let m = per_object.entry(object.clone()).or_default();
            m.push(&preds.labels, &preds.p_fail, &preds.verdict);
            let mut one = FoldMetrics::default();
            one.push(&preds.labels, &preds.p_fail, &preds.verdict);
            for (dst, src) in [
                (&mut this_fold.accuracy, &one.accuracy),
                (&mut this_fold.f1, &one.f1),
                (&mut this_fold.auroc, &one.auroc),
                (&mut this_fold.auprc, &one.auprc),
                (&mut this_fold.ece, &one.ece),
            ] {
                dst.extend_from_slice(src);
            }
            all_l.extend_from_slice(&preds.labels);
            all_p.extend_from_slice(&preds.p_fail);
            all_v.extend_from_slice(&preds.verdict);
            predictions.entry(object.clone()).or_default().push(preds);
            detectors
                .entry(object.clone())
                .or_default()
                .push(trained.ok());
        }
        pooled.push(&all_l, &all_p, &all_v);
        mean_over_objects.push(this_fold);
    }
    if !missing.is_empty() {
        tracing::debug!(
            method,
            tau_deg,
            untrained = missing.len(),
            of = k * samples.len(),
            which = %missing.join(" "),
            "object folds without a detector"
        );
    }
    let mut rows = Vec::new();
    let mut total = (0usize, 0usize);
    for (object, s) in samples {
        let failures = s.labels.iter().filter(|&&l| l).count();
        total.0 += failures;
        total.1 += s.labels.len();
        let rate = failures as f64 / s.labels.len().max(1) as f64;
        rows.push(per_object[object].row(tau_deg, method, object, rate));
    }
    let overall = total.0 as f64 / total.1.max(1) as f64;
    rows.push(pooled.row(tau_deg, method, "all", overall));
    // "mean": per fold, the mean over objects; then mean ± std over folds.
    let mut mean = FoldMetrics::default();
    for f in &mean_over_objects {
        let avg = |v: &[f64]| Summary::of(v).mean;
        mean.accuracy.push(avg(&f.accuracy));
        mean.f1.push(avg(&f.f1));
        mean.auroc.push(avg(&f.auroc));
        mean.auprc.push(avg(&f.auprc));
        mean.ece.push(avg(&f.ece));
    }
    let object_rates: Vec<f64> = samples
        .values()
        .map(|s| s.labels.iter().filter(|&&l| l).count() as f64 / s.labels.len().max(1) as f64)
        .collect();
    rows.push(mean.row(tau_deg, method, "mean", Summary::of(&object_rates).mean));
    ProtocolOutcome {
        rows,
        predictions,
        detectors,
        untrained: missing,
        object_folds: k * samples.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn folds_are_balanced_and_seeded() {
        let f = assign_folds(103, 5, 7);
        for k in 0..5 {
            let n = f.iter().filter(|&&x| x == k).count();
            assert!(n == 20 || n == 21, "fold {k} has {n}");
        }
        assert_eq!(f, assign_folds(103, 5, 7));
        assert_ne!(f, assign_folds(103, 5, 8));
    }

    #[test]
    fn summary_is_population_std() {
        let s = Summary::of(&[1.0, 3.0, f64::NAN]);
        assert_eq!((s.mean, s.std), (2.0, 1.0));
    }

    #[test]
    fn informative_feature_beats_noise() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut samples = BTreeMap::new();
        for object in ["cat", "drill"] {
            let n = 400;
            let labels: Vec<bool> = (0..n).map(|_| rng.random_bool(0.4)).collect();
            let rows: Vec<Vec<f64>> = labels
                .iter()
                .map(|&l| {
                    vec![
                        f64::from(u8::from(l)) + rng.random::<f64>() * 1.2,
                        rng.random::<f64>(),
                    ]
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
        let names = |_: &str| vec!["signal".to_string(), "noise".to_string()];
        let out = reverse_kfold(&samples, &names, 5, 5.0, "test", Regularisation::Fixed(1.0));
        assert_eq!(out.rows.len(), 4);
        let all = out.rows.iter().find(|r| r.object == "all").unwrap();
        assert!(all.auroc.mean > 0.85, "{all:?}");
        assert!(all.ece.mean < 0.1, "{all:?}");
        assert!(all.auroc.std < 0.05);
        // Every detection is tested k − 1 times, once per other fold.
        let preds = &out.predictions["cat"];
        assert_eq!(preds.len(), 5);
        assert_eq!(preds.iter().map(|p| p.index.len()).sum::<usize>(), 400 * 4);
    }
}
