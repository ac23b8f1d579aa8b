//! The occlusion histogram: occlusion = 1 − `visib_fract` (truncation by the image edge counts
//! as occlusion, as in BOP's `visib_fract`), in five bins of 20 %.

use serde::Serialize;

/// LM-O's share of instances per occlusion bin (FIELD-NOTES.md: 0–20 %, 20–40 %, 40–60 %,
/// 60–80 %, 80–100 %).
pub const LMO_FRACTIONS: [f64; 5] = [0.60, 0.18, 0.11, 0.07, 0.05];

/// Bin labels.
pub const BIN_LABELS: [&str; 5] = ["0-20%", "20-40%", "40-60%", "60-80%", "80-100%"];

/// The bin of an occlusion fraction in [0, 1] (1.0 falls in the last bin).
pub fn bin_of(occlusion: f64) -> usize {
    ((occlusion.clamp(0.0, 1.0) * 5.0) as usize).min(4)
}

/// The target distribution for `--occlusion-shift x`: LM-O's shares reweighted by `e^{x·b}` for
/// bin b = 0..4 and renormalised (x = 0: LM-O; x = 1 puts ~45 % of instances above 60 %).
pub fn target_fractions(shift: f64) -> [f64; 5] {
    let mut w = [0.0; 5];
    for (b, (wb, p)) in w.iter_mut().zip(LMO_FRACTIONS).enumerate() {
        *wb = p * (shift * b as f64).exp();
    }
    let s: f64 = w.iter().sum();
    w.map(|v| v / s)
}

/// Counts per bin.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Histogram {
    /// Instances per bin.
    pub counts: [u64; 5],
}

impl Histogram {
    /// Adds one instance of the given occlusion.
    pub fn add(&mut self, occlusion: f64) {
        self.counts[bin_of(occlusion)] += 1;
    }

    /// Adds every count of another histogram.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts) {
            *a += b;
        }
    }

    /// Number of instances.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Share per bin (zeros when empty).
    pub fn fractions(&self) -> [f64; 5] {
        let n = self.total().max(1) as f64;
        self.counts.map(|c| c as f64 / n)
    }

    /// L1 distance between the shares of `self + extra` and `target`: what a view choice
    /// minimises.
    pub fn distance_with(&self, extra: &Histogram, target: &[f64; 5]) -> f64 {
        let mut h = *self;
        h.merge(extra);
        h.fractions()
            .iter()
            .zip(target)
            .map(|(a, b)| (a - b).abs())
            .sum()
    }

    /// A markdown table of this histogram beside LM-O's and the target.
    pub fn markdown(&self, target: &[f64; 5]) -> String {
        let f = self.fractions();
        let mut s = String::from(
            "| occlusion | LM-O | target | this split | instances |\n|---|---|---|---|---|\n",
        );
        for b in 0..5 {
            s.push_str(&format!(
                "| {} | {:.0} % | {:.1} % | {:.1} % | {} |\n",
                BIN_LABELS[b],
                100.0 * LMO_FRACTIONS[b],
                100.0 * target[b],
                100.0 * f[b],
                self.counts[b]
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_and_targets() {
        assert_eq!(bin_of(0.0), 0);
        assert_eq!(bin_of(0.1999), 0);
        assert_eq!(bin_of(0.2), 1);
        assert_eq!(bin_of(1.0), 4);
        let t = target_fractions(0.0);
        for (a, b) in t.iter().zip(LMO_FRACTIONS) {
            assert!((a - b / 1.01).abs() < 1e-12);
        }
        let hard = target_fractions(1.0);
        assert!(hard[4] > 0.2 && hard[0] < 0.3);
    }
}
