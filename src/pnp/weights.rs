//! How keypoints weigh in PnP, from their confidence s (the heatmap's peak value).

/// Weight of a keypoint in PnP, given its confidence s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PnpWeights {
    /// Every keypoint above the pipeline's `min_confidence` weighs 1 (the paper).
    Binary,
    /// It weighs s^power: confident keypoints dominate the MSAC cost and the refinement.
    /// Written `confidence` (power 1) or `confidence^P`.
    Confidence {
        /// Exponent of s, > 0.
        power: f64,
    },
}

impl PnpWeights {
    /// The keypoint's weight in PnP: 0 at or below `min_confidence` (it does not take part),
    /// else 1 or s^power.
    pub fn weight(self, s: f64, min_confidence: f64) -> f64 {
        match self {
            _ if !(s > min_confidence) => 0.0,
            PnpWeights::Binary => 1.0,
            PnpWeights::Confidence { power } => s.powf(power),
        }
    }
}

impl std::str::FromStr for PnpWeights {
    type Err = String;
    /// `binary`, `confidence` or `confidence^P` (P a positive number, e.g. `confidence^4`).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad =
            || format!("pnp weights {s:?}: expected binary, confidence or confidence^P (P > 0)");
        match s.split_once('^') {
            None if s == "binary" => Ok(PnpWeights::Binary),
            None if s == "confidence" => Ok(PnpWeights::Confidence { power: 1.0 }),
            Some(("confidence", p)) => match p.trim().parse::<f64>() {
                Ok(power) if power.is_finite() && power > 0.0 => {
                    Ok(PnpWeights::Confidence { power })
                }
                _ => Err(bad()),
            },
            _ => Err(bad()),
        }
    }
}

impl std::fmt::Display for PnpWeights {
    /// The form [`FromStr`](std::str::FromStr) reads.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PnpWeights::Binary => write!(f, "binary"),
            PnpWeights::Confidence { power } if *power == 1.0 => write!(f, "confidence"),
            PnpWeights::Confidence { power } => write!(f, "confidence^{power}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pnp_weights_parse_print_and_weigh() {
        for (text, w) in [
            ("binary", PnpWeights::Binary),
            ("confidence", PnpWeights::Confidence { power: 1.0 }),
            ("confidence^4", PnpWeights::Confidence { power: 4.0 }),
            ("confidence^0.5", PnpWeights::Confidence { power: 0.5 }),
        ] {
            assert_eq!(text.parse::<PnpWeights>().unwrap(), w);
            assert_eq!(w.to_string(), text);
        }
        for bad in [
            "heavy",
            "confidence^0",
            "confidence^-1",
            "confidence^x",
            "binary^2",
            "confidence^inf",
        ] {
            assert!(bad.parse::<PnpWeights>().is_err(), "{bad}");
        }
        // At or below min_confidence a keypoint does not take part, whatever the weighting.
        let quartic = PnpWeights::Confidence { power: 4.0 };
        assert_eq!(quartic.weight(0.3, 0.3), 0.0);
        assert_eq!(PnpWeights::Binary.weight(f64::NAN, 0.3), 0.0);
        assert_eq!(PnpWeights::Binary.weight(0.4, 0.3), 1.0);
        assert!((quartic.weight(0.5, 0.3) - 0.0625).abs() < 1e-15);
        assert!((PnpWeights::Confidence { power: 1.0 }.weight(0.7, 0.3) - 0.7).abs() < 1e-15);
    }
}
