//! A gate with a stated risk: instead of a raw probability threshold, the planner states the
//! failure rate it accepts among the poses it is handed (`risk`, e.g. 0.02) and how sure it
//! wants to be of that bound (`confidence`, e.g. 0.95). On calibration data that neither trained
//! the detector nor is tested on, the gate takes the largest threshold λ (accept iff
//! p < λ) whose Clopper–Pearson upper bound on the failure rate among accepted poses is at most
//! `risk`, testing the thresholds in a fixed sequence from the strictest up and stopping at the
//! first that fails (Learn-then-Test with fixed-sequence testing: the family-wise error stays at
//! 1 − confidence with no correction). When even the strictest threshold that could be certified
//! fails, or there are too few calibration poses for any bound to reach `risk`, the object
//! accepts nothing.

use serde::{Deserialize, Serialize};

/// What the planner asks of the gate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RiskTarget {
    /// Largest failure rate among accepted poses, in (0, 1).
    pub risk: f64,
    /// Probability that the bound holds, in (0, 1).
    pub confidence: f64,
}

/// The threshold the gate chose on one object's calibration data, and the evidence for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateChoice {
    /// λ on the failure probability: a pose is accepted iff p < λ. `None`: no threshold is
    /// certified and the object accepts nothing.
    pub threshold: Option<f64>,
    /// Calibration poses (with a probability).
    pub calibration_n: usize,
    /// Calibration poses accepted at λ (0 without λ).
    pub accepted: usize,
    /// Failures among them.
    pub failures: usize,
    /// Clopper–Pearson upper bound on the failure rate among accepted poses at λ; without λ,
    /// the bound of the first threshold tested (`None` when none could be tested).
    pub upper_bound: Option<f64>,
    /// Calibration poses the strictest testable threshold must accept: below this many, even
    /// zero failures cannot bring the bound down to the risk.
    pub min_accepted: usize,
}

/// ln P(X ≤ k) for X ~ Binomial(n, p), 0 < p < 1.
fn ln_binomial_cdf(k: usize, n: usize, p: f64) -> f64 {
    let (lp, lq) = (p.ln(), (-p).ln_1p());
    let mut ln_choose = 0.0;
    let mut terms = Vec::with_capacity(k + 1);
    for i in 0..=k.min(n) {
        if i > 0 {
            ln_choose += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        terms.push(ln_choose + i as f64 * lp + (n - i) as f64 * lq);
    }
    let top = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    top + terms.iter().map(|t| (t - top).exp()).sum::<f64>().ln()
}

/// One-sided Clopper–Pearson upper bound on a rate after `k` events in `n` trials: the rate u
/// with P(X ≤ k | n, u) = 1 − `confidence`, so that the true rate exceeds u with probability at
/// most 1 − `confidence`. 1 for `n` = 0 or `k` ≥ `n`.
pub fn clopper_pearson_upper(k: usize, n: usize, confidence: f64) -> f64 {
    if n == 0 || k >= n {
        return 1.0;
    }
    let ln_delta = (1.0 - confidence).ln();
    // P(X ≤ k) falls as the rate rises: bisect for the crossing.
    let (mut lo, mut hi) = (k as f64 / n as f64, 1.0);
    for _ in 0..64 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if ln_binomial_cdf(k, n, mid) > ln_delta {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// The fewest accepted poses whose bound can reach `target.risk` (with no failure among them):
/// the smallest n with (1 − risk)ⁿ ≤ 1 − confidence.
pub fn min_accepted(target: RiskTarget) -> usize {
    let n = (1.0 - target.confidence).ln() / (-target.risk).ln_1p();
    let mut n = n.ceil().max(1.0) as usize;
    // Guard the rounding of the closed form with the bound itself.
    while n > 1 && clopper_pearson_upper(0, n - 1, target.confidence) <= target.risk {
        n -= 1;
    }
    while clopper_pearson_upper(0, n, target.confidence) > target.risk {
        n += 1;
    }
    n
}

/// The (probability, failed) pairs with a finite probability, in ascending order of probability
/// (successes before failures at equal probability).
pub fn sorted_by_probability(p_fail: &[f64], failed: &[bool]) -> Vec<(f64, bool)> {
    let mut pairs: Vec<(f64, bool)> = p_fail
        .iter()
        .zip(failed)
        .filter(|(p, _)| p.is_finite())
        .map(|(&p, &f)| (p, f))
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    pairs
}

/// Chooses the gate's threshold from calibration probabilities `p_fail` and their failure
/// labels (pairs with a non-finite probability are left out). Candidate thresholds lie between
/// consecutive distinct probabilities (accepting the lowest j), 1 above the highest; they are
/// tested from the strictest that accepts at least [`min_accepted`] poses upwards, and the last
/// one before the first failed test is kept.
pub fn choose_threshold(p_fail: &[f64], failed: &[bool], target: RiskTarget) -> GateChoice {
    let pairs = sorted_by_probability(p_fail, failed);
    let n = pairs.len();
    let m0 = min_accepted(target);
    let mut choice = GateChoice {
        threshold: None,
        calibration_n: n,
        accepted: 0,
        failures: 0,
        upper_bound: None,
        min_accepted: m0,
    };
    let mut failures = 0;
    for j in 1..=n {
        failures += usize::from(pairs[j - 1].1);
        let boundary = j == n || pairs[j].0 > pairs[j - 1].0;
        if !boundary || j < m0 {
            continue;
        }
        let u = clopper_pearson_upper(failures, j, target.confidence);
        if u > target.risk {
            if choice.threshold.is_none() {
                choice.upper_bound = Some(u);
            }
            break;
        }
        choice.threshold = Some(if j == n {
            1.0
        } else {
            0.5 * (pairs[j - 1].0 + pairs[j].0)
        });
        choice.accepted = j;
        choice.failures = failures;
        choice.upper_bound = Some(u);
    }
    choice
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn clopper_pearson_has_known_answers() {
        // k = 0: the bound is 1 − δ^(1/n) exactly.
        for n in [1usize, 10, 149, 1000] {
            let u = clopper_pearson_upper(0, n, 0.95);
            assert!(
                (u - (1.0 - 0.05f64.powf(1.0 / n as f64))).abs() < 1e-9,
                "{n}: {u}"
            );
        }
        // k = n − 1: P(X ≤ n − 1) = 1 − uⁿ = δ, so u = (1 − δ)^(1/n).
        let u = clopper_pearson_upper(9, 10, 0.95);
        assert!((u - 0.95f64.powf(0.1)).abs() < 1e-9, "{u}");
        // scipy.stats.beta.ppf(1 − δ, k + 1, n − k): k = 5, n = 100 and k = 1, n = 31.
        let u = clopper_pearson_upper(5, 100, 0.95);
        assert!((u - 0.102_253_38).abs() < 1e-7, "{u}");
        let u = clopper_pearson_upper(1, 31, 0.9);
        assert!((u - 0.119_769_24).abs() < 1e-7, "{u}");
        assert_eq!(clopper_pearson_upper(3, 3, 0.95), 1.0);
        assert_eq!(clopper_pearson_upper(0, 0, 0.95), 1.0);
        // More data at the same rate tightens the bound.
        assert!(clopper_pearson_upper(10, 1000, 0.95) < clopper_pearson_upper(1, 100, 0.95));
    }

    #[test]
    fn min_accepted_is_the_zero_failure_sample_size() {
        let t = RiskTarget {
            risk: 0.02,
            confidence: 0.95,
        };
        // (0.98)^149 = 0.0495 ≤ 0.05 < (0.98)^148 = 0.0505.
        assert_eq!(min_accepted(t), 149);
        let t = RiskTarget {
            risk: 0.1,
            confidence: 0.9,
        };
        assert_eq!(min_accepted(t), 22);
    }

    #[test]
    fn hand_made_calibration_gives_the_hand_computed_threshold() {
        // 30 successes at p = 0.01..0.30, then failures at p ≥ 0.31: risk 0.1, confidence 0.9
        // needs 22 accepted; all 30 successes certify (u = 1 − 0.1^(1/30) = 0.0739), the 31st
        // (one failure) gives 0.1198 > 0.1 and stops the sequence.
        let p: Vec<f64> = (1..=40).map(|i| f64::from(i) / 100.0).collect();
        let failed: Vec<bool> = (1..=40).map(|i| i > 30).collect();
        let c = choose_threshold(
            &p,
            &failed,
            RiskTarget {
                risk: 0.1,
                confidence: 0.9,
            },
        );
        assert_eq!((c.accepted, c.failures, c.calibration_n), (30, 0, 40));
        assert!((c.threshold.unwrap() - 0.305).abs() < 1e-12);
        assert!((c.upper_bound.unwrap() - (1.0 - 0.1f64.powf(1.0 / 30.0))).abs() < 1e-9);
        // Too few poses for any bound: accept nothing, and say how many would be needed.
        let c = choose_threshold(
            &p[..20],
            &failed[..20],
            RiskTarget {
                risk: 0.1,
                confidence: 0.9,
            },
        );
        assert_eq!((c.threshold, c.accepted, c.min_accepted), (None, 0, 22));
    }

    /// Over `trials` calibration draws of 2000 poses with p uniform and P(failure | p) = pᵉ
    /// (so that accepting p < λ fails at the rate λᵉ / (e + 1)): the share of draws whose
    /// threshold exceeds the risk, and the median threshold.
    fn draws(exponent: i32, target: RiskTarget, trials: usize) -> (f64, f64) {
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let mut violations = 0;
        let mut lambdas = Vec::new();
        for _ in 0..trials {
            let p: Vec<f64> = (0..2000).map(|_| rng.random::<f64>()).collect();
            let failed: Vec<bool> = p
                .iter()
                .map(|&q| rng.random::<f64>() < q.powi(exponent))
                .collect();
            let lambda = choose_threshold(&p, &failed, target)
                .threshold
                .unwrap_or(0.0);
            let risk = lambda.powi(exponent) / f64::from(exponent + 1);
            violations += usize::from(risk > target.risk);
            lambdas.push(lambda);
        }
        lambdas.sort_by(f64::total_cmp);
        (violations as f64 / trials as f64, lambdas[trials / 2])
    }

    #[test]
    fn the_stated_risk_holds_with_the_stated_confidence() {
        let target = RiskTarget {
            risk: 0.05,
            confidence: 0.9,
        };
        // The gate may exceed the risk in at most 1 − confidence of the calibration draws
        // (plus sampling slack over 400 trials), for a plain calibrated score (e = 1) and a
        // sharper one (e = 2).
        let mut medians = Vec::new();
        for exponent in [1, 2] {
            let (share, median) = draws(exponent, target, 400);
            assert!(
                share <= 0.1 + 0.045,
                "e = {exponent}: risk exceeded in {share} of the draws"
            );
            medians.push(median);
        }
        // And it is not vacuous: with e = 2 the risk allows λ = 0.387 and a bound from 2000
        // poses can certify about λ = 0.34 (λ²/3 + 1.28·√(λ²/3 / 2000λ) ≤ 0.05).
        assert!(
            medians[1] > 0.25 && medians[1] < 0.387,
            "median λ {}",
            medians[1]
        );
    }
}
