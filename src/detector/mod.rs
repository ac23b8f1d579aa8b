//! The Meta Pose failure detector: per object and per τ, z-scoring, L2-regularised logistic
//! regression (C = 1 as the paper, or C chosen by inner cross-validation) and the decision threshold t* = argmax over the training samples of
//! (accuracy + F1). Gives a calibrated probability that the pose's rotation error exceeds τ.
//!
//! Saved to and loaded from `config/detectors/<object>.yaml` (one file per object, one entry
//! per τ), with the feature names it expects, so that a detector is never applied to columns it
//! was not trained on.

pub mod logistic;
pub mod risk;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::metrics::Confusion;
pub use logistic::{FitError, Logistic, Standardizer};

/// Why a detector could not be trained, loaded or applied.
#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    /// Fitting failed.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// The feature row does not match the detector's columns.
    #[error("detector for {object} at τ = {tau_deg}° expects {expected} features, got {actual}")]
    FeatureCount {
        /// Object name.
        object: String,
        /// Threshold on the rotation error, degrees.
        tau_deg: f64,
        /// Columns the detector was trained on.
        expected: usize,
        /// Columns given.
        actual: usize,
    },
    /// Reading or writing a detector file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A detector file is not valid YAML of the expected shape.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong, with serde_yaml's location.
        message: String,
    },
    /// The file holds no detector for the requested τ.
    #[error("{path}: no detector for τ = {tau_deg}° (has {available:?})")]
    MissingTau {
        /// The file.
        path: String,
        /// Requested τ, degrees.
        tau_deg: f64,
        /// τ values present.
        available: Vec<f64>,
    },
}

/// Where a detector's training data came from (recorded in its file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TrainingInfo {
    /// Dataset path or name.
    pub dataset: String,
    /// Split or fold description.
    pub split: String,
    /// Training samples.
    pub samples: usize,
    /// Failures among them.
    pub failures: usize,
}

/// A trained failure detector for one object at one τ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detector {
    /// Object name (model card).
    pub object: String,
    /// Threshold on the rotation error that defines a failure, degrees.
    pub tau_deg: f64,
    /// Feature columns, in order.
    pub feature_names: Vec<String>,
    /// Standardisation means, per column.
    pub mean: Vec<f64>,
    /// Standardisation scales, per column.
    pub scale: Vec<f64>,
    /// Logistic-regression coefficients on the standardised columns.
    pub weights: Vec<f64>,
    /// Intercept.
    pub bias: f64,
    /// Decision threshold t* on the failure probability: failure iff p ≥ t*.
    pub threshold: f64,
    /// Inverse regularisation strength used for fitting.
    pub c: f64,
    /// What it was trained on.
    pub trained_on: TrainingInfo,
    /// Its probabilities on held-out calibration poses, for the risk gate ([`risk`]); absent
    /// when it was trained without calibration data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
}

/// A detector's failure probabilities on poses it was neither trained nor tested on, with
/// their labels, in ascending order of probability: what the risk gate picks a threshold from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Where the poses came from (a records file, a split).
    pub source: String,
    /// Failure probability of each pose, ascending.
    pub p_fail: Vec<f64>,
    /// Whether each pose failed (rotation error above τ).
    pub failed: Vec<bool>,
}

impl Calibration {
    /// The probabilities and labels, sorted by probability (rows the detector cannot score
    /// are left out).
    pub fn new(source: &str, p_fail: &[f64], failed: &[bool]) -> Self {
        let pairs = risk::sorted_by_probability(p_fail, failed);
        Self {
            source: source.to_string(),
            p_fail: pairs.iter().map(|p| p.0).collect(),
            failed: pairs.iter().map(|p| p.1).collect(),
        }
    }

    /// The risk gate's threshold on these poses.
    pub fn gate(&self, target: risk::RiskTarget) -> risk::GateChoice {
        risk::choose_threshold(&self.p_fail, &self.failed, target)
    }
}

/// The threshold maximising accuracy + F1 over the given samples (failure iff p ≥ t), with the
/// candidates being the samples' own probabilities; ties go to the lowest threshold.
pub fn best_threshold(labels: &[bool], probabilities: &[f64]) -> f64 {
    let n = labels.len();
    if n == 0 {
        return 0.5;
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| probabilities[b].total_cmp(&probabilities[a]));
    let total_pos = labels.iter().filter(|&&l| l).count();
    // Start with nothing predicted positive (threshold above every probability).
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut best = (
        f64::NEG_INFINITY,
        1.0f64.max(probabilities[order[0]]) + 1e-9,
    );
    let mut rank = 0;
    while rank < n {
        let t = probabilities[order[rank]];
        while rank < n && probabilities[order[rank]] == t {
            if labels[order[rank]] {
                tp += 1;
            } else {
                fp += 1;
            }
            rank += 1;
        }
        let c = Confusion {
            tp,
            fp,
            tn: n - total_pos - fp,
            fn_: total_pos - tp,
        };
        let value = c.accuracy() + c.f1();
        if value >= best.0 {
            best = (value, t);
        }
    }
    best.1
}

/// How the logistic regression's inverse regularisation strength C is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Regularisation {
    /// A fixed C (the paper: 1).
    Fixed(f64),
    /// The C of [`C_GRID`] with the lowest mean log-loss over an inner `folds`-fold
    /// cross-validation on the training samples alone (C = 1 when no inner fold holds both
    /// classes).
    InnerCv {
        /// Inner folds.
        folds: usize,
    },
}

/// Candidate C values of [`Regularisation::InnerCv`].
pub const C_GRID: [f64; 5] = [0.001, 0.01, 0.1, 1.0, 10.0];

fn standardised(std: &Standardizer, rows: &[Vec<f64>]) -> Vec<Vec<f64>> {
    rows.iter()
        .map(|r| {
            let mut o = vec![0.0; r.len()];
            std.apply_into(r, &mut o);
            o
        })
        .collect()
}

/// Mean log-loss of each C of [`C_GRID`] over an inner k-fold split of the samples (sample i in
/// inner fold i mod k, after an order fixed by the labels' count so that both classes spread
/// over the folds); `None` for a C no inner fold could be fitted for.
pub fn inner_cv_losses(rows: &[Vec<f64>], labels: &[bool], k: usize) -> Vec<(f64, Option<f64>)> {
    // Stratified assignment: the j-th failure and the j-th success go to inner fold j mod k.
    let mut fold = vec![0usize; rows.len()];
    let (mut nf, mut ns) = (0usize, 0usize);
    for (i, &l) in labels.iter().enumerate() {
        let j = if l { &mut nf } else { &mut ns };
        fold[i] = *j % k.max(1);
        *j += 1;
    }
    C_GRID
        .iter()
        .map(|&c| {
            let (mut loss, mut n) = (0.0, 0usize);
            for f in 0..k.max(1) {
                let tr: Vec<usize> = (0..rows.len()).filter(|&i| fold[i] != f).collect();
                let te: Vec<usize> = (0..rows.len()).filter(|&i| fold[i] == f).collect();
                let tr_rows: Vec<Vec<f64>> = tr.iter().map(|&i| rows[i].clone()).collect();
                let tr_labels: Vec<bool> = tr.iter().map(|&i| labels[i]).collect();
                let std = Standardizer::fit(&tr_rows);
                let Ok(lr) = Logistic::fit(&standardised(&std, &tr_rows), &tr_labels, c) else {
                    continue;
                };
                for &i in &te {
                    let z = standardised(&std, std::slice::from_ref(&rows[i]));
                    let p = lr.probability(&z[0]).clamp(1e-12, 1.0 - 1e-12);
                    loss -= if labels[i] { p.ln() } else { (1.0 - p).ln() };
                    n += 1;
                }
            }
            (c, (n > 0).then(|| loss / n as f64))
        })
        .collect()
}

impl Detector {
    /// Trains a detector on feature rows and failure labels with the paper's C = 1.
    ///
    /// # Errors
    /// [`DetectorError::Fit`] for one class only, ragged rows or non-finite features.
    pub fn train(
        object: &str,
        tau_deg: f64,
        feature_names: Vec<String>,
        rows: &[Vec<f64>],
        labels: &[bool],
        trained_on: TrainingInfo,
    ) -> Result<Self, DetectorError> {
        Self::train_with(
            object,
            tau_deg,
            feature_names,
            rows,
            labels,
            trained_on,
            Regularisation::Fixed(1.0),
        )
    }

    /// Trains a detector with the given choice of C (then fitted on all the samples).
    ///
    /// # Errors
    /// [`DetectorError::Fit`] for one class only, ragged rows or non-finite features.
    pub fn train_with(
        object: &str,
        tau_deg: f64,
        feature_names: Vec<String>,
        rows: &[Vec<f64>],
        labels: &[bool],
        trained_on: TrainingInfo,
        regularisation: Regularisation,
    ) -> Result<Self, DetectorError> {
        let c = match regularisation {
            Regularisation::Fixed(c) => c,
            Regularisation::InnerCv { folds } => inner_cv_losses(rows, labels, folds)
                .into_iter()
                .filter_map(|(c, l)| l.map(|l| (c, l)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map_or(1.0, |(c, _)| c),
        };
        let std = Standardizer::fit(rows);
        let z = standardised(&std, rows);
        let lr = Logistic::fit(&z, labels, c)?;
        let p: Vec<f64> = z.iter().map(|r| lr.probability(r)).collect();
        let threshold = best_threshold(labels, &p);
        Ok(Self {
            object: object.to_string(),
            tau_deg,
            feature_names,
            mean: std.mean,
            scale: std.scale,
            weights: lr.weights,
            bias: lr.bias,
            threshold,
            c,
            trained_on,
            calibration: None,
        })
    }

    /// Scores held-out calibration rows and keeps the probabilities with their labels
    /// ([`Detector::calibration`]); a row the detector cannot score is left out.
    pub fn calibrate(&mut self, source: &str, rows: &[Vec<f64>], failed: &[bool]) {
        let p: Vec<f64> = rows
            .iter()
            .map(|r| self.probability(r).unwrap_or(f64::NAN))
            .collect();
        self.calibration = Some(Calibration::new(source, &p, failed));
    }

    /// Failure probability of one feature row (columns as [`Detector::feature_names`]).
    ///
    /// # Errors
    /// [`DetectorError::FeatureCount`] when the row's width differs from the detector's.
    #[inline]
    pub fn probability(&self, features: &[f64]) -> Result<f64, DetectorError> {
        if features.len() != self.weights.len() {
            return Err(DetectorError::FeatureCount {
                object: self.object.clone(),
                tau_deg: self.tau_deg,
                expected: self.weights.len(),
                actual: features.len(),
            });
        }
        let z = self.bias
            + features
                .iter()
                .zip(&self.weights)
                .zip(self.mean.iter().zip(&self.scale))
                .map(|((x, w), (m, s))| w * (x - m) / s)
                .sum::<f64>();
        Ok(if z >= 0.0 {
            1.0 / (1.0 + (-z).exp())
        } else {
            let e = z.exp();
            e / (1.0 + e)
        })
    }

    /// The verdict at the detector's threshold: `true` = predicted failure.
    pub fn is_failure(&self, probability: f64) -> bool {
        probability >= self.threshold
    }
}

/// A failure detector for the translation (not in the paper): the probability that
/// ‖t̂ − t‖ exceeds `share_of_diameter` · `diameter_mm`, from the render-free features followed
/// by [`crate::features::translation_features`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TranslationDetector {
    /// The failure label: translation error above this share of the object's diameter.
    pub share_of_diameter: f64,
    /// The object's diameter, mm (BOP `models_info.json`).
    pub diameter_mm: f64,
    /// The logistic regression and its t* (its `tau_deg` is 0: the label is the translation's).
    pub detector: Detector,
}

/// What tracking in a fixed frame needs of one object (`fixed_frame`), and its temporal
/// detectors: logistic regression on the render-free features followed by
/// [`crate::temporal::TemporalFeatures::row`] (method `metapose-temporal`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TemporalDetectors {
    /// The object's diameter, mm.
    pub diameter_mm: f64,
    /// Its bounding box's lowest corner, model frame, mm.
    pub bbox_min_mm: [f64; 3],
    /// Its bounding box's size, mm.
    pub bbox_size_mm: [f64; 3],
    /// Its symmetries as BOP 4×4 row-major transforms (translation mm), the identity excluded,
    /// continuous ones sampled.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub symmetries: Vec<[f64; 16]>,
    /// One detector per τ (none when the training split had no camera poses).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub detectors: Vec<Detector>,
}

impl TemporalDetectors {
    /// The tracker's view of the object.
    pub fn geometry(&self) -> crate::temporal::ObjectGeometry {
        crate::temporal::ObjectGeometry::new(
            self.diameter_mm,
            self.bbox_min_mm,
            self.bbox_size_mm,
            self.symmetries
                .iter()
                .map(crate::geometry::Symmetry::from_bop_4x4)
                .collect(),
        )
    }

    /// The temporal detector for τ (exact match, degrees), if any.
    pub fn for_tau(&self, tau_deg: f64) -> Option<&Detector> {
        self.detectors.iter().find(|d| d.tau_deg == tau_deg)
    }
}

/// The detectors of one object, one per τ and an optional translation detector: the content
/// of `config/detectors/<object>.yaml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorFile {
    /// Object name.
    pub object: String,
    /// One rotation detector per τ.
    pub detectors: Vec<Detector>,
    /// The translation detector, when trained (`train-detectors --models-info`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation: Option<TranslationDetector>,
    /// Tracking geometry and temporal detectors, when trained (`train-detectors --models-info`
    /// on records with temporal features).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temporal: Option<TemporalDetectors>,
}

impl DetectorFile {
    /// Writes the file as YAML.
    ///
    /// # Errors
    /// [`DetectorError::Io`] when the file cannot be written.
    pub fn save(&self, path: &Path) -> Result<(), DetectorError> {
        let text = serde_yaml::to_string(self).map_err(|e| DetectorError::Format {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|source| DetectorError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a file written by [`DetectorFile::save`].
    ///
    /// # Errors
    /// [`DetectorError::Io`] or [`DetectorError::Format`] (with the location of the problem).
    pub fn load(path: &Path) -> Result<Self, DetectorError> {
        let text = std::fs::read_to_string(path).map_err(|source| DetectorError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let file: Self = serde_yaml::from_str(&text).map_err(|e| DetectorError::Format {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let translation = file.translation.as_ref().map(|t| &t.detector);
        let temporal = file.temporal.iter().flat_map(|t| &t.detectors);
        for d in file.detectors.iter().chain(translation).chain(temporal) {
            let k = d.feature_names.len();
            if d.mean.len() != k || d.scale.len() != k || d.weights.len() != k {
                return Err(DetectorError::Format {
                    path: path.display().to_string(),
                    message: format!(
                        "detector at τ = {}°: {} feature names but {} means, {} scales, {} weights",
                        d.tau_deg,
                        k,
                        d.mean.len(),
                        d.scale.len(),
                        d.weights.len()
                    ),
                });
            }
        }
        Ok(file)
    }

    /// The rotation detector for τ (exact match, degrees), if the file has one.
    pub fn rotation(&self, tau_deg: f64) -> Option<&Detector> {
        self.detectors.iter().find(|d| d.tau_deg == tau_deg)
    }

    /// The detector for τ (exact match, degrees).
    ///
    /// # Errors
    /// [`DetectorError::MissingTau`] when the file has none for τ.
    pub fn for_tau(&self, tau_deg: f64, path: &Path) -> Result<&Detector, DetectorError> {
        self.rotation(tau_deg)
            .ok_or_else(|| DetectorError::MissingTau {
                path: path.display().to_string(),
                tau_deg,
                available: self.detectors.iter().map(|d| d.tau_deg).collect(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threshold_maximises_accuracy_plus_f1() {
        let labels = [false, false, true, false, true, true];
        let p = [0.1, 0.2, 0.3, 0.4, 0.8, 0.9];
        // t = 0.3 → predicted {0.3, 0.4, 0.8, 0.9}: TP 3, FP 1 → acc 5/6, F1 6/7 (1.690);
        // t = 0.8 → TP 2, FN 1: acc 5/6, F1 4/5 (1.633). Best is 0.3.
        assert_eq!(best_threshold(&labels, &p), 0.3);
    }

    #[test]
    fn train_predict_save_load() {
        let rows: Vec<Vec<f64>> = (0..60)
            .map(|i| vec![i as f64, ((i * 7) % 11) as f64])
            .collect();
        let labels: Vec<bool> = (0..60).map(|i| i > 30 || i % 9 == 0).collect();
        let names = vec!["a".to_string(), "b".to_string()];
        let d =
            Detector::train("cat", 5.0, names, &rows, &labels, TrainingInfo::default()).unwrap();
        let p_low = d.probability(&[2.0, 3.0]).unwrap();
        let p_high = d.probability(&[55.0, 3.0]).unwrap();
        assert!(p_low < 0.5 && p_high > 0.5);
        assert!(matches!(
            d.probability(&[1.0]),
            Err(DetectorError::FeatureCount { .. })
        ));
        let dir = std::env::temp_dir().join(format!("metapose-det-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cat.yaml");
        let mut file = DetectorFile {
            object: "cat".into(),
            detectors: vec![d.clone()],
            translation: None,
            temporal: None,
        };
        file.save(&path).unwrap();
        let back = DetectorFile::load(&path).unwrap();
        assert_eq!(back, file);
        // A file without a translation detector says nothing of one; one with it keeps it.
        assert!(!std::fs::read_to_string(&path)
            .unwrap()
            .contains("translation"));
        file.translation = Some(TranslationDetector {
            share_of_diameter: 0.1,
            diameter_mm: 120.0,
            detector: Detector {
                tau_deg: 0.0,
                ..d.clone()
            },
        });
        file.save(&path).unwrap();
        assert_eq!(DetectorFile::load(&path).unwrap(), file);
        // Tracking geometry and a temporal detector round-trip; the symmetry comes back as the
        // tracker's.
        let half_turn = crate::geometry::Symmetry {
            rotation: crate::geometry::axis_angle(nalgebra::Vector3::z(), std::f64::consts::PI),
            translation_mm: nalgebra::Vector3::new(0.0, 0.0, 4.0),
        };
        file.temporal = Some(TemporalDetectors {
            diameter_mm: 120.0,
            bbox_min_mm: [-10.0, -20.0, -30.0],
            bbox_size_mm: [20.0, 40.0, 60.0],
            symmetries: vec![half_turn.to_bop_4x4()],
            detectors: vec![d.clone()],
        });
        file.save(&path).unwrap();
        let with_temporal = DetectorFile::load(&path).unwrap();
        assert_eq!(with_temporal, file);
        let t = with_temporal.temporal.unwrap();
        assert_eq!(t.geometry().symmetries, vec![half_turn]);
        assert_eq!(
            t.geometry().corners_mm[7],
            nalgebra::Vector3::new(10.0, 20.0, 30.0)
        );
        assert!(t.for_tau(5.0).is_some() && t.for_tau(10.0).is_none());
        assert_eq!(
            back.for_tau(5.0, &path)
                .unwrap()
                .probability(&[55.0, 3.0])
                .unwrap(),
            p_high
        );
        assert!(matches!(
            back.for_tau(10.0, &path),
            Err(DetectorError::MissingTau { .. })
        ));
        std::fs::write(&path, "object: cat\ndetectors: [{tau_deg: x}]").unwrap();
        let err = DetectorFile::load(&path).unwrap_err().to_string();
        assert!(err.contains("cat.yaml"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// 140 samples, one informative column among 80 of noise (the shape of a Meta Pose fold):
    /// C = 1 nearly separates the training samples and is over-confident on new ones; the
    /// inner cross-validation picks a smaller C, with a lower log-loss on held-out samples.
    #[test]
    fn inner_cv_picks_a_smaller_c_when_features_outnumber_samples() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let mut make = |n: usize| -> (Vec<Vec<f64>>, Vec<bool>) {
            let labels: Vec<bool> = (0..n).map(|_| rng.random_bool(0.5)).collect();
            let rows = labels
                .iter()
                .map(|&l| {
                    let mut r: Vec<f64> = (0..80).map(|_| rng.random::<f64>()).collect();
                    r[0] = f64::from(u8::from(l)) + rng.random::<f64>() * 1.5;
                    r
                })
                .collect();
            (rows, labels)
        };
        let (rows, labels) = make(140);
        let (test_rows, test_labels) = make(2000);
        let names: Vec<String> = (0..80).map(|i| format!("f{i}")).collect();
        let train = |r| {
            Detector::train_with(
                "o",
                5.0,
                names.clone(),
                &rows,
                &labels,
                TrainingInfo::default(),
                r,
            )
            .unwrap()
        };
        let paper = train(Regularisation::Fixed(1.0));
        let cv = train(Regularisation::InnerCv { folds: 3 });
        assert_eq!(paper.c, 1.0);
        assert!(cv.c < 1.0, "chosen C {}", cv.c);
        let log_loss = |d: &Detector| {
            test_rows
                .iter()
                .zip(&test_labels)
                .map(|(r, &l)| {
                    let p = d.probability(r).unwrap().clamp(1e-12, 1.0 - 1e-12);
                    -if l { p.ln() } else { (1.0 - p).ln() }
                })
                .sum::<f64>()
                / test_rows.len() as f64
        };
        assert!(
            log_loss(&cv) < log_loss(&paper),
            "{} vs {}",
            log_loss(&cv),
            log_loss(&paper)
        );
        let losses = inner_cv_losses(&rows, &labels, 3);
        assert_eq!(losses.len(), C_GRID.len());
        assert!(losses.iter().all(|(_, l)| l.is_some()));
    }
}
