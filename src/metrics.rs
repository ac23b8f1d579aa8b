//! Binary classification metrics, defined exactly as scikit-learn 1.9 computes them (ties
//! included): `accuracy_score`, `f1_score`, `roc_auc_score`, `average_precision_score`; and the
//! expected calibration error with equal-width bins.
//!
//! Labels: `true` = failure (the positive class). Scores: higher = more likely failure. Parity
//! with scikit-learn to 1e-12 is tested in `tests/sklearn_interop.rs`.

/// Why a metric could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    /// Labels and scores differ in length.
    #[error("{labels} labels but {scores} scores")]
    LengthMismatch {
        /// Label count.
        labels: usize,
        /// Score count.
        scores: usize,
    },
    /// There are no samples.
    #[error("no samples")]
    Empty,
    /// A score is NaN or infinite.
    #[error("score {index} is not finite")]
    NonFinite {
        /// Index of the sample.
        index: usize,
    },
}

fn check(labels: &[bool], scores: &[f64]) -> Result<(), MetricError> {
    if labels.len() != scores.len() {
        return Err(MetricError::LengthMismatch {
            labels: labels.len(),
            scores: scores.len(),
        });
    }
    if labels.is_empty() {
        return Err(MetricError::Empty);
    }
    if let Some(index) = scores.iter().position(|s| !s.is_finite()) {
        return Err(MetricError::NonFinite { index });
    }
    Ok(())
}

/// Cumulative (false positives, true positives, threshold) at each distinct score, from the
/// highest score down: scikit-learn's `_binary_clf_curve`. Shared by the metrics and the ROC
/// and PR curves of the plots.
pub fn binary_clf_curve(labels: &[bool], scores: &[f64]) -> Vec<(f64, f64, f64)> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let mut out = Vec::new();
    let (mut fp, mut tp) = (0.0, 0.0);
    for (rank, &i) in order.iter().enumerate() {
        if labels[i] {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        let last_of_tie = order
            .get(rank + 1)
            .is_none_or(|&next| scores[next] != scores[i]);
        if last_of_tie {
            out.push((fp, tp, scores[i]));
        }
    }
    out
}

/// Area under the ROC curve (trapezoidal over distinct thresholds), as `roc_auc_score`.
/// NaN when only one class is present (scikit-learn 1.9 warns and returns NaN).
///
/// # Errors
/// [`MetricError`] for mismatched lengths, no samples or non-finite scores.
pub fn auroc(labels: &[bool], scores: &[f64]) -> Result<f64, MetricError> {
    check(labels, scores)?;
    let curve = binary_clf_curve(labels, scores);
    let (n_neg, n_pos, _) = *curve.last().expect("non-empty");
    if n_pos == 0.0 || n_neg == 0.0 {
        return Ok(f64::NAN);
    }
    let mut area = 0.0;
    let (mut x0, mut y0) = (0.0, 0.0);
    for &(fp, tp, _) in &curve {
        let (x1, y1) = (fp / n_neg, tp / n_pos);
        area += (x1 - x0) * (y0 + y1) * 0.5;
        (x0, y0) = (x1, y1);
    }
    Ok(area)
}

/// Average precision, `Σ_k (R_k − R_{k−1}) P_k` over distinct thresholds, as
/// `average_precision_score`. 0 when there are no positives (scikit-learn's answer).
///
/// # Errors
/// [`MetricError`] for mismatched lengths, no samples or non-finite scores.
pub fn auprc(labels: &[bool], scores: &[f64]) -> Result<f64, MetricError> {
    check(labels, scores)?;
    let curve = binary_clf_curve(labels, scores);
    let n_pos = curve.last().expect("non-empty").1;
    if n_pos == 0.0 {
        return Ok(0.0);
    }
    let mut ap = 0.0;
    let mut r_prev = 0.0;
    for &(fp, tp, _) in &curve {
        let r = tp / n_pos;
        let p = tp / (tp + fp);
        ap += (r - r_prev) * p;
        r_prev = r;
    }
    Ok(ap)
}

/// Confusion counts of hard predictions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Confusion {
    /// Failures predicted as failures.
    pub tp: usize,
    /// Successes predicted as failures.
    pub fp: usize,
    /// Successes predicted as successes.
    pub tn: usize,
    /// Failures predicted as successes.
    pub fn_: usize,
}

impl Confusion {
    /// Counts from labels and predictions (`true` = failure).
    pub fn new(labels: &[bool], predicted: &[bool]) -> Self {
        let mut c = Self::default();
        for (&l, &p) in labels.iter().zip(predicted) {
            match (l, p) {
                (true, true) => c.tp += 1,
                (false, true) => c.fp += 1,
                (false, false) => c.tn += 1,
                (true, false) => c.fn_ += 1,
            }
        }
        c
    }

    /// Share of correct predictions (`accuracy_score`).
    pub fn accuracy(&self) -> f64 {
        (self.tp + self.tn) as f64 / (self.tp + self.fp + self.tn + self.fn_) as f64
    }

    /// F1 of the failure class, `2TP / (2TP + FP + FN)`; 0 when undefined (`f1_score`'s
    /// `zero_division` default).
    pub fn f1(&self) -> f64 {
        let d = 2 * self.tp + self.fp + self.fn_;
        if d == 0 {
            0.0
        } else {
            2.0 * self.tp as f64 / d as f64
        }
    }
}

/// Expected calibration error of failure probabilities with `bins` equal-width bins over
/// [0, 1] (bin b holds p with ⌊p·bins⌋ = b, p = 1 in the last):
/// `Σ_b (n_b / N) · |mean(label in b) − mean(p in b)|`.
///
/// # Errors
/// [`MetricError`] for mismatched lengths, no samples or non-finite probabilities.
pub fn ece(labels: &[bool], probabilities: &[f64], bins: usize) -> Result<f64, MetricError> {
    check(labels, probabilities)?;
    let bins = bins.max(1);
    let mut count = vec![0usize; bins];
    let mut pos = vec![0.0; bins];
    let mut conf = vec![0.0; bins];
    for (&l, &p) in labels.iter().zip(probabilities) {
        let b = ((p.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        count[b] += 1;
        pos[b] += f64::from(u8::from(l));
        conf[b] += p;
    }
    let n = labels.len() as f64;
    Ok((0..bins)
        .filter(|&b| count[b] > 0)
        .map(|b| (pos[b] - conf[b]).abs() / n)
        .sum())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_auroc_and_ap() {
        // Scores 0.9 (pos), 0.8 (neg), 0.8 (pos), 0.1 (neg).
        let labels = [true, false, true, false];
        let scores = [0.9, 0.8, 0.8, 0.1];
        // ROC points: (0, .5), (.5, 1), (1, 1) → area .5·.5/2·… = 0.875.
        assert!((auroc(&labels, &scores).unwrap() - 0.875).abs() < 1e-15);
        // PR: R .5 at P 1; then tie block → R 1 at P 2/3: AP = .5·1 + .5·2/3.
        assert!((auprc(&labels, &scores).unwrap() - (0.5 + 1.0 / 3.0)).abs() < 1e-15);
        assert!(auroc(&[true, true], &[0.1, 0.2]).unwrap().is_nan());
        assert_eq!(auprc(&[false, false], &[0.1, 0.2]).unwrap(), 0.0);
        assert_eq!(auroc(&[], &[]), Err(MetricError::Empty));
    }

    #[test]
    fn confusion_accuracy_f1_ece() {
        let labels = [true, true, false, false, true];
        let pred = [true, false, false, true, true];
        let c = Confusion::new(&labels, &pred);
        assert_eq!(
            c,
            Confusion {
                tp: 2,
                fp: 1,
                tn: 1,
                fn_: 1
            }
        );
        assert!((c.accuracy() - 0.6).abs() < 1e-15);
        assert!((c.f1() - 4.0 / 6.0).abs() < 1e-15);
        assert_eq!(Confusion::new(&[false], &[false]).f1(), 0.0);
        // Perfectly calibrated bins give 0; one bin off by 0.3 on half the data gives 0.15.
        assert!(ece(&[true, false], &[0.5, 0.5], 10).unwrap() < 1e-15);
        let e = ece(&[false, false, true, true], &[0.3, 0.3, 0.95, 0.95], 10).unwrap();
        assert!((e - (0.5 * 0.3 + 0.5 * 0.05)).abs() < 1e-12, "{e}");
    }
}
