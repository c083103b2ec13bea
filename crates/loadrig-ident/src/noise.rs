//! Transducer zero and noise at rest.

use serde::Serialize;

use crate::stats::{Estimate, FitError, mean_with_error};

/// Zero and noise of a reading taken at rest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NoiseFit {
    /// Mean reading: the zero offset.
    pub offset: Estimate,
    /// Standard deviation of the noise before quantization (the reading's
    /// own step removed, Sheppard's correction).
    pub noise_std: Estimate,
    /// Standard deviation of the readings as they are.
    pub raw_std: f64,
    /// The reading's quantization step found in the data (0: none seen).
    pub quantization_step: f64,
    /// Finite readings used.
    pub samples: usize,
}

/// The smallest step between distinct values (the reading's resolution),
/// 0 when fewer than two distinct values occur.
pub fn quantization_step(x: &[f64]) -> f64 {
    let mut v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let span = v.last().copied().unwrap_or(0.0) - v.first().copied().unwrap_or(0.0);
    // Values that differ by less than a millionth of the span are one level
    // (the telemetry carries f32).
    let tol = span.abs() * 1e-6;
    v.windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > tol)
        .fold(0.0, |m: f64, d| if m == 0.0 { d } else { m.min(d) })
}

/// Offset and noise of `x`, readings at rest (e.g. the transducer with the
/// clutch released and the drive off).
pub fn noise_fit(x: &[f64]) -> Result<NoiseFit, FitError> {
    const BLOCKS: usize = 20;
    let x: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    let offset = mean_with_error(&x)?;
    let n = x.len();
    let var = x.iter().map(|v| (v - offset.value).powi(2)).sum::<f64>() / (n - 1) as f64;
    // The variance's own uncertainty from the spread of block variances.
    let b = n / BLOCKS;
    let block_vars: Vec<f64> = (0..BLOCKS)
        .map(|i| {
            let s = &x[i * b..(i + 1) * b];
            let m = s.iter().sum::<f64>() / b as f64;
            s.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (b - 1) as f64
        })
        .collect();
    let bm = block_vars.iter().sum::<f64>() / BLOCKS as f64;
    let var_err = (block_vars.iter().map(|v| (v - bm).powi(2)).sum::<f64>()
        / ((BLOCKS - 1) * BLOCKS) as f64)
        .sqrt();
    let q = quantization_step(&x);
    let correction = q * q / 12.0;
    let corrected = (var - correction).max(0.0);
    // Sheppard's correction is exact only for noise wide against the step:
    // half of it is counted as systematic uncertainty.
    let var_std = (var_err.powi(2) + (correction / 2.0).powi(2)).sqrt();
    let sigma = corrected.sqrt();
    let sigma_std = if sigma > 0.0 {
        var_std / (2.0 * sigma)
    } else {
        var_std.sqrt()
    };
    Ok(NoiseFit {
        offset,
        noise_std: Estimate::new(sigma, sigma_std),
        raw_std: var.sqrt(),
        quantization_step: q,
        samples: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic noise source (SplitMix64 + Box-Muller).
    pub(crate) fn gaussian(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        let mut u = move || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                let (a, b) = (u().max(1e-300), u());
                (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
            })
            .collect()
    }

    #[test]
    fn quantized_noise_is_recovered_within_its_uncertainty() {
        let q = 40.0 / 4096.0;
        for seed in 0..5 {
            let x: Vec<f64> = gaussian(2000, seed)
                .iter()
                .map(|g| ((0.02 + 0.01 * g) / q).round() * q)
                .collect();
            let f = noise_fit(&x).unwrap();
            assert!((f.quantization_step - q).abs() < 1e-9, "{f:?}");
            assert!(f.offset.covers(0.02, 3.0), "{f:?}");
            assert!(f.noise_std.covers(0.01, 3.0), "{f:?}");
            assert!(f.raw_std > f.noise_std.value);
        }
    }

    #[test]
    fn constant_or_short_input_does_not_panic() {
        let f = noise_fit(&[0.5; 100]).unwrap();
        assert_eq!(f.quantization_step, 0.0);
        assert_eq!(f.noise_std.value, 0.0);
        assert!(noise_fit(&[f64::NAN; 100]).is_err());
        assert!(noise_fit(&[]).is_err());
    }
}
