//! The risk gate under the protocol: each fold's detector picks its threshold on the calibration
//! split ([`crate::detector::risk`]; never the test data), and the poses of the other folds show
//! what it achieves: the failure rate among the poses it accepts and the share it accepts.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::protocol::{ObjectSamples, ProtocolOutcome};
use crate::detector::risk::RiskTarget;
use crate::detector::Calibration;

/// The target risks the report assesses.
pub const RISK_TARGETS: [f64; 4] = [0.01, 0.02, 0.05, 0.10];

/// One object (or `all`) at one τ and target, pooled over the k folds' detectors and their
/// test poses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RiskGateRow {
    /// τ, degrees.
    pub tau_deg: f64,
    /// Object name, or `all` (every object's gate, pooled).
    pub object: String,
    /// Target failure rate among accepted poses.
    pub target: f64,
    /// Confidence of the bound.
    pub confidence: f64,
    /// Failure rate among the accepted test poses (`None` when nothing was accepted).
    pub achieved: Option<f64>,
    /// Share of the test poses accepted.
    pub coverage: f64,
    /// Test poses accepted (summed over folds: each pose is tested by k − 1 detectors).
    pub accepted: usize,
    /// Failures among them.
    pub failures: usize,
    /// Test poses scored (summed over folds).
    pub tested: usize,
    /// Calibration poses of the object (`all`: of every object).
    pub calibration_n: usize,
    /// Folds whose detector had a certified threshold (`all`: summed over objects).
    pub certified_folds: usize,
}

#[derive(Default)]
struct Tally {
    accepted: usize,
    failures: usize,
    tested: usize,
    calibration_n: usize,
    certified_folds: usize,
}

impl Tally {
    fn add(&mut self, o: &Tally) {
        self.accepted += o.accepted;
        self.failures += o.failures;
        self.tested += o.tested;
        self.calibration_n += o.calibration_n;
        self.certified_folds += o.certified_folds;
    }

    fn row(&self, tau_deg: f64, object: &str, target: RiskTarget) -> RiskGateRow {
        RiskGateRow {
            tau_deg,
            object: object.to_string(),
            target: target.risk,
            confidence: target.confidence,
            achieved: (self.accepted > 0).then(|| self.failures as f64 / self.accepted as f64),
            coverage: self.accepted as f64 / self.tested.max(1) as f64,
            accepted: self.accepted,
            failures: self.failures,
            tested: self.tested,
            calibration_n: self.calibration_n,
            certified_folds: self.certified_folds,
        }
    }
}

/// The gate of every object of `outcome` (one method at τ = `tau_deg`) at each target risk:
/// each fold's detector scores the object's `calibration` samples, chooses its threshold, and
/// is applied to that fold's test predictions. An object without calibration samples accepts
/// nothing.
pub fn assess(
    outcome: &ProtocolOutcome,
    calibration: &BTreeMap<String, ObjectSamples>,
    tau_deg: f64,
    targets: &[f64],
    confidence: f64,
) -> Vec<RiskGateRow> {
    // Each fold's detector scores the object's calibration poses once, for every target.
    let scored: BTreeMap<&str, Vec<Option<Calibration>>> = outcome
        .predictions
        .iter()
        .map(|(object, preds)| {
            let cal = calibration.get(object);
            let detectors = outcome.detectors.get(object);
            let per_fold = (0..preds.len())
                .map(|fold| {
                    let det = detectors?.get(fold)?.as_ref()?;
                    let cal = cal?;
                    let p: Vec<f64> = cal
                        .rows
                        .iter()
                        .map(|r| det.probability(r).unwrap_or(f64::NAN))
                        .collect();
                    Some(Calibration::new("calibration split", &p, &cal.labels))
                })
                .collect();
            (object.as_str(), per_fold)
        })
        .collect();
    let mut rows = Vec::new();
    for &risk in targets {
        let target = RiskTarget { risk, confidence };
        let mut all = Tally::default();
        for (object, preds) in &outcome.predictions {
            let mut t = Tally {
                calibration_n: calibration.get(object).map_or(0, |c| c.labels.len()),
                ..Tally::default()
            };
            for (fp, cal) in preds.iter().zip(&scored[object.as_str()]) {
                t.tested += fp.p_fail.len();
                let Some(lambda) = cal.as_ref().and_then(|c| c.gate(target).threshold) else {
                    continue;
                };
                t.certified_folds += 1;
                for (&p, &failed) in fp.p_fail.iter().zip(&fp.labels) {
                    if p < lambda {
                        t.accepted += 1;
                        t.failures += usize::from(failed);
                    }
                }
            }
            rows.push(t.row(tau_deg, object, target));
            all.add(&t);
        }
        rows.push(all.row(tau_deg, "all", target));
    }
    rows
}

/// The report's section: per τ, target vs achieved risk and coverage, `all` then per object.
pub fn risk_gate_markdown(rows: &[RiskGateRow]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let mut md = String::from(
        "## Risk gate (Meta Pose; thresholds certified on the calibration split, applied to the test folds)\n\n\
         | τ | object | target | achieved | coverage | accepted / tested | certified folds | calibration poses |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let mut sorted: Vec<&RiskGateRow> = rows.iter().collect();
    sorted.sort_by(|a, b| {
        a.tau_deg
            .total_cmp(&b.tau_deg)
            .then((a.object != "all").cmp(&(b.object != "all")))
            .then(a.object.cmp(&b.object))
            .then(a.target.total_cmp(&b.target))
    });
    for r in sorted {
        let achieved = r.achieved.map_or("– (accepts nothing)".to_string(), |a| {
            format!("{:.1} %", 100.0 * a)
        });
        let _ = writeln!(
            md,
            "| {}° | {} | {:.0} % | {} | {:.1} % | {} / {} | {} | {} |",
            r.tau_deg,
            r.object,
            100.0 * r.target,
            achieved,
            100.0 * r.coverage,
            r.accepted,
            r.tested,
            r.certified_folds,
            r.calibration_n
        );
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::Regularisation;
    use crate::eval::protocol::{assign_folds, reverse_kfold};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    /// One feature that separates failures: failure iff signal + noise > 1.
    fn samples(n: usize, seed: u64) -> ObjectSamples {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let rows: Vec<Vec<f64>> = (0..n).map(|_| vec![rng.random::<f64>() * 2.0]).collect();
        let labels = rows
            .iter()
            .map(|r| r[0] + 0.3 * (rng.random::<f64>() - 0.5) > 1.0)
            .collect();
        ObjectSamples {
            rows,
            labels,
            folds: assign_folds(n, 5, seed),
        }
    }

    #[test]
    fn thresholds_from_calibration_keep_the_risk_on_the_test_folds() {
        let test = BTreeMap::from([("cat".to_string(), samples(2000, 1))]);
        let names = |_: &str| vec!["signal".to_string()];
        let out = reverse_kfold(&test, &names, 5, 5.0, "t", Regularisation::Fixed(1.0));
        let cal = BTreeMap::from([("cat".to_string(), samples(1000, 2))]);
        let rows = assess(&out, &cal, 5.0, &RISK_TARGETS, 0.95);
        assert_eq!(rows.len(), 2 * RISK_TARGETS.len());
        for r in &rows {
            assert_eq!((r.tested, r.calibration_n), (4 * 2000, 1000), "{r:?}");
            assert!(r.certified_folds == 5, "{r:?}");
            let achieved = r.achieved.unwrap();
            assert!(achieved <= r.target, "{r:?}");
            // Half of the poses succeed; the gate accepts a good share of them.
            assert!(r.coverage > 0.2 && r.coverage <= 0.5 + 0.05, "{r:?}");
        }
        // A looser target accepts more.
        let cov: Vec<f64> = rows
            .iter()
            .filter(|r| r.object == "all")
            .map(|r| r.coverage)
            .collect();
        assert!(cov.windows(2).all(|w| w[0] <= w[1]), "{cov:?}");
        // Without calibration data the object accepts nothing.
        let rows = assess(&out, &BTreeMap::new(), 5.0, &[0.05], 0.95);
        assert_eq!(
            (rows[0].accepted, rows[0].achieved, rows[0].certified_folds),
            (0, None, 0)
        );
        assert!(risk_gate_markdown(&rows).contains("accepts nothing"));
    }
}
