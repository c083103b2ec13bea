//! Estimates with uncertainties, means of correlated samples, least squares.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// A value with its standard uncertainty (one standard deviation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// The best value, in the quantity's unit.
    pub value: f64,
    /// Its standard uncertainty, same unit, never negative.
    pub std: f64,
}

impl Estimate {
    /// `value` ± `std` (the sign of `std` is dropped).
    pub fn new(value: f64, std: f64) -> Self {
        Self {
            value,
            std: std.abs(),
        }
    }

    /// Whether `truth` lies within `k` standard uncertainties.
    pub fn covers(&self, truth: f64, k: f64) -> bool {
        (self.value - truth).abs() <= k * self.std
    }

    /// Relative error against `truth` (|value − truth| / |truth|).
    pub fn relative_error(&self, truth: f64) -> f64 {
        (self.value - truth).abs() / truth.abs()
    }
}

/// Why a fit could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer usable samples (or points, periods, pushes) than the fit needs.
    #[error("{what}: {needed} samples needed, {got} usable; run the experiment longer")]
    TooFew {
        /// The fit that failed, e.g. "mean", "friction (speeds per direction)".
        what: &'static str,
        /// The fewest it needs.
        needed: usize,
        /// How many were usable (finite, and of the kind asked for).
        got: usize,
    },
    /// Enough data, but they do not pin the fit down (non-finite samples,
    /// collinear regressors, a single torque level, ...).
    #[error("{what}: the data do not determine the fit ({why})")]
    Degenerate {
        /// The fit that failed, e.g. "inertia".
        what: &'static str,
        /// What is wrong with the data.
        why: &'static str,
    },
}

/// Mean of `x` and its standard error. Samples taken at 1 kHz are
/// correlated (filters, slow drifts), so the error comes from the spread of
/// the means of 20 consecutive blocks, not from `std / √n`.
pub fn mean_with_error(x: &[f64]) -> Result<Estimate, FitError> {
    const BLOCKS: usize = 20;
    let n = x.len();
    if n < BLOCKS * 2 {
        return Err(FitError::TooFew {
            what: "mean",
            needed: BLOCKS * 2,
            got: n,
        });
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    let b = n / BLOCKS;
    let means: Vec<f64> = (0..BLOCKS)
        .map(|i| x[i * b..(i + 1) * b].iter().sum::<f64>() / b as f64)
        .collect();
    let m = means.iter().sum::<f64>() / BLOCKS as f64;
    let var = means.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (BLOCKS - 1) as f64;
    Ok(Estimate::new(mean, (var / BLOCKS as f64).sqrt()))
}

/// Sample standard deviation (n − 1); NaN for fewer than two samples.
pub fn std_dev(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return f64::NAN;
    }
    mean_std(x).1
}

/// Mean and sample standard deviation (n − 1; 0 for a single sample).
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (m, 0.0);
    }
    (
        m,
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt(),
    )
}

/// A linear least-squares fit `y ≈ A·p`.
#[derive(Debug, Clone)]
pub struct LinearFit {
    /// The fitted `p`, in the order of `A`'s columns.
    pub params: Vec<f64>,
    /// Covariance of the parameters.
    pub covariance: DMatrix<f64>,
    /// RMS of the residuals (weighted residuals when weights were given).
    pub residual_rms: f64,
    /// Degrees of freedom: rows less parameters (at least 1).
    pub dof: usize,
}

impl LinearFit {
    /// Standard uncertainty of parameter `i` (panics past `params.len()`).
    pub fn std(&self, i: usize) -> f64 {
        self.covariance[(i, i)].max(0.0).sqrt()
    }

    /// Parameter `i` with its standard uncertainty (panics past `params.len()`).
    pub fn estimate(&self, i: usize) -> Estimate {
        Estimate::new(self.params[i], self.std(i))
    }
}

/// Least squares with optional per-row standard deviations `sigma`. The
/// covariance is scaled by the reduced χ² when that exceeds one (the model
/// explains the data worse than the stated errors say), so a misfit widens
/// the uncertainty instead of hiding.
pub fn linear_fit(
    what: &'static str,
    rows: &[Vec<f64>],
    y: &[f64],
    sigma: Option<&[f64]>,
) -> Result<LinearFit, FitError> {
    let n = rows.len().min(y.len());
    let p = rows.first().map_or(0, Vec::len);
    if p == 0 || n <= p {
        return Err(FitError::TooFew {
            what,
            needed: p + 1,
            got: n,
        });
    }
    let w = |i: usize| sigma.map_or(1.0, |s| 1.0 / s[i].max(f64::MIN_POSITIVE));
    let a = DMatrix::from_fn(n, p, |i, j| rows[i].get(j).copied().unwrap_or(0.0) * w(i));
    let b = DVector::from_fn(n, |i, _| y[i] * w(i));
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(FitError::Degenerate {
            what,
            why: "non-finite samples",
        });
    }
    let ata = a.transpose() * &a;
    let inv = ata.clone().try_inverse().ok_or(FitError::Degenerate {
        what,
        why: "the regressors are collinear",
    })?;
    let params = &inv * (a.transpose() * &b);
    let resid = &b - &a * &params;
    let dof = n - p;
    let chi2 = resid.norm_squared() / dof as f64;
    let scale = if sigma.is_some() { chi2.max(1.0) } else { chi2 };
    Ok(LinearFit {
        params: params.iter().copied().collect(),
        covariance: inv * scale,
        residual_rms: (resid.norm_squared() / n as f64).sqrt(),
        dof,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_fit_recovers_slope_and_intercept_with_covering_errors() {
        // y = 2x + 1 with a deterministic ±0.1 alternation.
        let rows: Vec<Vec<f64>> = (0..50).map(|i| vec![i as f64, 1.0]).collect();
        let y: Vec<f64> = (0..50)
            .map(|i| 2.0 * i as f64 + 1.0 + if i % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        let f = linear_fit("line", &rows, &y, None).unwrap();
        assert!(f.estimate(0).covers(2.0, 3.0), "{:?}", f.estimate(0));
        assert!(f.estimate(1).covers(1.0, 3.0), "{:?}", f.estimate(1));
        assert!(f.std(0) > 0.0 && f.std(0) < 0.01);
    }

    #[test]
    fn collinear_or_short_data_is_an_error_not_a_panic() {
        let rows = vec![vec![1.0, 2.0], vec![2.0, 4.0], vec![3.0, 6.0]];
        assert!(matches!(
            linear_fit("x", &rows, &[1.0, 2.0, 3.0], None),
            Err(FitError::Degenerate { .. })
        ));
        assert!(matches!(
            linear_fit("x", &rows[..1], &[1.0], None),
            Err(FitError::TooFew { .. })
        ));
        assert!(linear_fit("x", &[], &[], None).is_err());
        assert!(mean_with_error(&[1.0; 10]).is_err());
    }

    #[test]
    fn block_error_is_wider_than_naive_for_correlated_samples() {
        // A slow sine: neighbouring samples are strongly correlated.
        let x: Vec<f64> = (0..2000).map(|i| (i as f64 * 0.01).sin()).collect();
        let e = mean_with_error(&x).unwrap();
        let naive = std_dev(&x) / (x.len() as f64).sqrt();
        assert!(e.std > 3.0 * naive, "block {} naive {}", e.std, naive);
    }
}
