//! Standardisation and L2-regularised logistic regression, solved to convergence by Newton's
//! method: the optimum scikit-learn's `StandardScaler` + `LogisticRegression(C, lbfgs)` aim at.
//!
//! Objective (scikit-learn's, intercept not penalised):
//! `½‖w‖² + C · Σ_i log(1 + exp(−y_i (w·x_i + b)))`, y_i ∈ {−1, +1}.
//! scikit-learn's lbfgs stops at `tol = 1e-4` by default; this solver stops when the gradient's
//! largest component is below 1e-10, so it equals scikit-learn run with a tight `tol`
//! (see `PARITY.md`).

use nalgebra::{DMatrix, DVector};

/// Why a model could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// All training labels are the same: no decision boundary exists.
    #[error("training data has only one class ({positives} failures of {samples} samples)")]
    OneClass {
        /// Training samples.
        samples: usize,
        /// Failures among them.
        positives: usize,
    },
    /// Rows differ in width from the first row, or from the label count.
    #[error("shape mismatch: {rows} rows, {labels} labels, row {row} has {width} columns, expected {expected}")]
    Shape {
        /// Number of rows.
        rows: usize,
        /// Number of labels.
        labels: usize,
        /// First offending row.
        row: usize,
        /// Its width.
        width: usize,
        /// Expected width.
        expected: usize,
    },
    /// A feature value is NaN or infinite.
    #[error("non-finite feature at row {row}, column {column}")]
    NonFinite {
        /// Row index.
        row: usize,
        /// Column index.
        column: usize,
    },
}

/// Per-column z-scoring `(x − mean) / scale`, scale = population standard deviation (ddof 0),
/// 1 for a constant column (`StandardScaler`'s rule).
#[derive(Debug, Clone, PartialEq)]
pub struct Standardizer {
    /// Column means.
    pub mean: Vec<f64>,
    /// Column scales.
    pub scale: Vec<f64>,
}

impl Standardizer {
    /// Fits means and scales to the rows.
    pub fn fit(rows: &[Vec<f64>]) -> Self {
        let d = rows.first().map_or(0, Vec::len);
        let n = rows.len().max(1) as f64;
        let mut mean = vec![0.0; d];
        for r in rows {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0.0; d];
        for r in rows {
            for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
                *s += (v - m) * (v - m);
            }
        }
        let scale = var
            .iter()
            .map(|s| {
                let sd = (s / n).sqrt();
                // StandardScaler treats near-constant columns (relative to the mean) as constant.
                if sd < 10.0 * f64::EPSILON {
                    1.0
                } else {
                    sd
                }
            })
            .collect();
        Self { mean, scale }
    }

    /// Writes the standardised row into `out`.
    #[inline]
    pub fn apply_into(&self, row: &[f64], out: &mut [f64]) {
        for (((o, v), m), s) in out.iter_mut().zip(row).zip(&self.mean).zip(&self.scale) {
            *o = (v - m) / s;
        }
    }
}

/// A fitted logistic regression on standardised features.
#[derive(Debug, Clone, PartialEq)]
pub struct Logistic {
    /// Coefficients, one per standardised feature.
    pub weights: Vec<f64>,
    /// Intercept.
    pub bias: f64,
}

#[inline]
fn sigmoid(z: f64) -> f64 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// `log(1 + exp(z))` without overflow.
#[inline]
fn softplus(z: f64) -> f64 {
    if z > 0.0 {
        z + (-z).exp().ln_1p()
    } else {
        z.exp().ln_1p()
    }
}

impl Logistic {
    /// Probability of the positive class for a standardised row.
    #[inline]
    pub fn probability(&self, x: &[f64]) -> f64 {
        let z: f64 = self.bias + self.weights.iter().zip(x).map(|(w, v)| w * v).sum::<f64>();
        sigmoid(z)
    }

    /// Fits to standardised rows `x` with labels (`true` = positive) and inverse regularisation
    /// strength `c` (scikit-learn's `C`).
    ///
    /// # Errors
    /// [`FitError`] for one class only, ragged rows or non-finite values.
    pub fn fit(x: &[Vec<f64>], labels: &[bool], c: f64) -> Result<Self, FitError> {
        let n = x.len();
        let d = x.first().map_or(0, Vec::len);
        for (row, r) in x.iter().enumerate() {
            if r.len() != d || labels.len() != n {
                return Err(FitError::Shape {
                    rows: n,
                    labels: labels.len(),
                    row,
                    width: r.len(),
                    expected: d,
                });
            }
            if let Some(column) = r.iter().position(|v| !v.is_finite()) {
                return Err(FitError::NonFinite { row, column });
            }
        }
        let positives = labels.iter().filter(|&&l| l).count();
        if positives == 0 || positives == n {
            return Err(FitError::OneClass {
                samples: n,
                positives,
            });
        }
        // Design matrix with a trailing column of ones for the intercept.
        let m = d + 1;
        let a = DMatrix::from_fn(n, m, |i, j| if j < d { x[i][j] } else { 1.0 });
        let y = DVector::from_fn(n, |i, _| if labels[i] { 1.0 } else { -1.0 });
        let objective = |theta: &DVector<f64>| {
            let z = &a * theta;
            let loss: f64 = z.iter().zip(y.iter()).map(|(z, y)| softplus(-y * z)).sum();
            let reg: f64 = theta.rows(0, d).norm_squared() * 0.5;
            reg + c * loss
        };
        let mut theta = DVector::<f64>::zeros(m);
        let mut f = objective(&theta);
        for _ in 0..100 {
            let z = &a * &theta;
            // d/dz of softplus(−y z) = −y σ(−y z); second derivative σ(z)(1 − σ(z)).
            let g_loss = DVector::from_fn(n, |i, _| -y[i] * sigmoid(-y[i] * z[i]));
            let h_diag = DVector::from_fn(n, |i, _| {
                let p = sigmoid(z[i]);
                p * (1.0 - p)
            });
            let mut grad = a.transpose() * g_loss * c;
            for j in 0..d {
                grad[j] += theta[j];
            }
            if grad.amax() < 1e-10 {
                break;
            }
            let mut weighted = a.clone();
            for (i, mut row) in weighted.row_iter_mut().enumerate() {
                row *= h_diag[i] * c;
            }
            let mut hess = a.transpose() * weighted;
            for j in 0..d {
                hess[(j, j)] += 1.0;
            }
            // A tiny ridge keeps the intercept direction positive definite on separable data.
            hess[(d, d)] += 1e-12;
            let Some(chol) = hess.cholesky() else { break };
            let step = chol.solve(&grad);
            // Backtracking line search on the objective.
            let mut t = 1.0;
            let mut improved = false;
            for _ in 0..30 {
                let cand = &theta - &step * t;
                let fc = objective(&cand);
                if fc <= f - 1e-4 * t * grad.dot(&step) || (fc <= f && t < 1e-3) {
                    theta = cand;
                    f = fc;
                    improved = true;
                    break;
                }
                t *= 0.5;
            }
            if !improved {
                break;
            }
        }
        Ok(Self {
            weights: theta.rows(0, d).iter().copied().collect(),
            bias: theta[d],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardizer_matches_population_std() {
        let rows = vec![vec![1.0, 5.0], vec![3.0, 5.0]];
        let s = Standardizer::fit(&rows);
        assert_eq!(s.mean, vec![2.0, 5.0]);
        assert_eq!(s.scale, vec![1.0, 1.0]); // std of {1, 3} is 1; constant column → 1
        let mut out = [0.0; 2];
        s.apply_into(&[3.0, 5.0], &mut out);
        assert_eq!(out, [1.0, 0.0]);
    }

    #[test]
    fn gradient_vanishes_at_the_fit() {
        let x: Vec<Vec<f64>> = (0..40)
            .map(|i| vec![(i as f64 * 0.37).sin(), (i as f64 * 0.11).cos()])
            .collect();
        let labels: Vec<bool> = x.iter().map(|r| r[0] + 0.3 * r[1] > 0.1).collect();
        let mut noisy = labels.clone();
        noisy[3] = !noisy[3];
        noisy[17] = !noisy[17];
        let m = Logistic::fit(&x, &noisy, 1.0).unwrap();
        // ∂/∂w_j: w_j + C Σ (p_i − y01_i) x_ij = 0, and Σ (p_i − y01_i) = 0 for the intercept.
        let mut g = [m.weights[0], m.weights[1], 0.0];
        for (r, &l) in x.iter().zip(&noisy) {
            let e = m.probability(r) - f64::from(u8::from(l));
            g[0] += e * r[0];
            g[1] += e * r[1];
            g[2] += e;
        }
        assert!(g.iter().all(|v| v.abs() < 1e-9), "{g:?}");
    }

    #[test]
    fn one_class_is_an_error() {
        let x = vec![vec![1.0], vec![2.0]];
        assert!(matches!(
            Logistic::fit(&x, &[true, true], 1.0),
            Err(FitError::OneClass {
                samples: 2,
                positives: 2
            })
        ));
        assert!(matches!(
            Logistic::fit(&[vec![f64::NAN]], &[true], 1.0),
            Err(FitError::NonFinite { row: 0, column: 0 })
        ));
    }
}
