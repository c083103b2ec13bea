//! Frequency responses from periodic multisines.
//!
//! A multisine repeats exactly every period, so after the transient every
//! period is one independent realization of the response: the frequency
//! response at each excited line is `Σ Yₚ·Xₚ* / Σ |Xₚ|²` over the periods,
//! its scatter between periods gives its uncertainty and the coherence
//! `|Σ Yₚ·Xₚ*|² / (Σ|Xₚ|²·Σ|Yₚ|²)` says how much of the output is the
//! linear response to the input (1: all of it; noise, friction and other
//! nonlinearities lower it).

use std::f64::consts::{PI, TAU};

use nalgebra::Complex;
use serde::Serialize;

use crate::stats::{Estimate, FitError};

/// A sum of cosines on whole harmonics of `1 / period`, Schroeder phases
/// (a low crest factor), scaled to a given peak.
#[derive(Debug, Clone, PartialEq)]
pub struct Multisine {
    /// Samples per period.
    pub period_samples: usize,
    /// Time between samples, s.
    pub sample_period_s: f64,
    /// Excited harmonics (line `l` is at `l / (period_samples · sample_period_s)` Hz).
    pub lines: Vec<usize>,
    /// Amplitude of each line (equal for all).
    pub amplitude: f64,
    phases: Vec<f64>,
}

impl Multisine {
    /// Lines log-spaced from `f_min_hz` to `f_max_hz`, at most `max_lines`,
    /// every harmonic used at most once; the sum's peak is `peak`.
    pub fn log_spaced(
        period_samples: usize,
        sample_period_s: f64,
        f_min_hz: f64,
        f_max_hz: f64,
        max_lines: usize,
        peak: f64,
    ) -> Self {
        let f0 = 1.0 / (period_samples as f64 * sample_period_s);
        let lo = (f_min_hz / f0).ceil().max(1.0);
        let hi = (f_max_hz / f0).floor().min((period_samples / 2 - 1) as f64);
        let mut lines: Vec<usize> = (0..max_lines.max(2))
            .map(|i| {
                let r = i as f64 / (max_lines.max(2) - 1) as f64;
                (lo * (hi / lo).powf(r)).round() as usize
            })
            .collect();
        lines.dedup();
        Self::with_lines(period_samples, sample_period_s, lines, peak)
    }

    /// Every harmonic from `f_min_hz` to `f_max_hz`.
    pub fn dense(
        period_samples: usize,
        sample_period_s: f64,
        f_min_hz: f64,
        f_max_hz: f64,
        peak: f64,
    ) -> Self {
        let f0 = 1.0 / (period_samples as f64 * sample_period_s);
        let lo = (f_min_hz / f0).ceil().max(1.0) as usize;
        let hi = ((f_max_hz / f0).floor() as usize).min(period_samples / 2 - 1);
        Self::with_lines(period_samples, sample_period_s, (lo..=hi).collect(), peak)
    }

    fn with_lines(
        period_samples: usize,
        sample_period_s: f64,
        lines: Vec<usize>,
        peak: f64,
    ) -> Self {
        let k = lines.len().max(1) as f64;
        let phases = (1..=lines.len())
            .map(|i| -PI * (i * (i - 1)) as f64 / k)
            .collect();
        let mut m = Self {
            period_samples: period_samples.max(4),
            sample_period_s,
            lines,
            amplitude: 1.0,
            phases,
        };
        let max = (0..m.period_samples)
            .map(|n| m.value(n).abs())
            .fold(0.0, f64::max);
        m.amplitude = if max > 0.0 { peak / max } else { 0.0 };
        m
    }

    /// The signal at sample `n` (any `n`: it repeats every period).
    pub fn value(&self, n: usize) -> f64 {
        let n = n % self.period_samples;
        let w = TAU * n as f64 / self.period_samples as f64;
        self.amplitude
            * self
                .lines
                .iter()
                .zip(&self.phases)
                .map(|(&l, &p)| (w * l as f64 + p).cos())
                .sum::<f64>()
    }

    /// Length of one period, s.
    pub fn period_s(&self) -> f64 {
        self.period_samples as f64 * self.sample_period_s
    }

    /// Frequency of harmonic `l`, Hz.
    pub fn line_hz(&self, l: usize) -> f64 {
        l as f64 / self.period_s()
    }
}

/// The response at one line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrfPoint {
    /// Frequency of the line, Hz.
    pub frequency_hz: f64,
    /// Real part of the response H (output units per input unit).
    pub re: f64,
    /// Imaginary part of H.
    pub im: f64,
    /// 20·log₁₀|H|, dB.
    pub gain_db: f64,
    /// Standard uncertainty of the gain, dB.
    pub gain_std_db: f64,
    /// ∠H, degrees, unwrapped from the lowest line up.
    pub phase_deg: f64,
    /// Coherence of output and input at the line, 0 to 1 (see the module doc).
    pub coherence: f64,
}

impl FrfPoint {
    /// H as a complex number.
    pub fn h(&self) -> Complex<f64> {
        Complex::new(self.re, self.im)
    }

    /// |H|, linear (not dB).
    pub fn magnitude(&self) -> f64 {
        self.h().norm()
    }
}

fn dft_line(x: &[f64], line: usize) -> Complex<f64> {
    let n = x.len() as f64;
    let mut acc = Complex::new(0.0, 0.0);
    // Rotate a phasor instead of calling sin/cos per sample; renormalize
    // now and then against rounding.
    let step = Complex::from_polar(1.0, -TAU * line as f64 / n);
    let mut w = Complex::new(1.0, 0.0);
    for (i, &v) in x.iter().enumerate() {
        acc += w * v;
        w *= step;
        if i % 256 == 255 {
            w /= w.norm();
        }
    }
    acc
}

/// The frequency response from `input` to `output` (equal lengths, sampled
/// with the multisine's period), the first `skip_periods` periods left out
/// as transient. Phases are unwrapped from the lowest line up.
pub fn frequency_response(
    ms: &Multisine,
    input: &[f64],
    output: &[f64],
    skip_periods: usize,
) -> Result<Vec<FrfPoint>, FitError> {
    let n = ms.period_samples;
    let len = input.len().min(output.len());
    let periods = (len / n).saturating_sub(skip_periods);
    if periods < 2 {
        return Err(FitError::TooFew {
            what: "frequency response (whole periods after the transient)",
            needed: 2,
            got: periods,
        });
    }
    if input[..len]
        .iter()
        .chain(&output[..len])
        .any(|v| !v.is_finite())
    {
        return Err(FitError::Degenerate {
            what: "frequency response",
            why: "non-finite samples",
        });
    }
    let mut out = Vec::with_capacity(ms.lines.len());
    let mut prev_phase: Option<f64> = None;
    for &l in &ms.lines {
        let mut sxy = Complex::new(0.0, 0.0);
        let (mut sxx, mut syy) = (0.0, 0.0);
        let mut per = Vec::with_capacity(periods);
        for p in skip_periods..skip_periods + periods {
            let x = dft_line(&input[p * n..(p + 1) * n], l);
            let y = dft_line(&output[p * n..(p + 1) * n], l);
            sxy += y * x.conj();
            sxx += x.norm_sqr();
            syy += y.norm_sqr();
            if x.norm() > 0.0 {
                per.push(y / x);
            }
        }
        if sxx <= 0.0 {
            continue;
        }
        let h = sxy / sxx;
        let coherence = if syy > 0.0 {
            (sxy.norm_sqr() / (sxx * syy)).min(1.0)
        } else {
            0.0
        };
        let m = per.len().max(1) as f64;
        let spread = (per.iter().map(|hp| (hp - h).norm_sqr()).sum::<f64>() / (m - 1.0).max(1.0))
            .sqrt()
            / m.sqrt();
        let mag = h.norm();
        let mut phase = h.arg().to_degrees();
        if let Some(pp) = prev_phase {
            while phase - pp > 180.0 {
                phase -= 360.0;
            }
            while phase - pp < -180.0 {
                phase += 360.0;
            }
        }
        prev_phase = Some(phase);
        out.push(FrfPoint {
            frequency_hz: ms.line_hz(l),
            re: h.re,
            im: h.im,
            gain_db: 20.0 * mag.max(1e-300).log10(),
            gain_std_db: if mag > 0.0 {
                20.0 / std::f64::consts::LN_10 * spread / mag
            } else {
                f64::INFINITY
            },
            phase_deg: phase,
            coherence,
        });
    }
    Ok(out)
}

/// A resonance found in a response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Resonance {
    /// The undamped natural frequency of the fitted mode.
    pub frequency_hz: Estimate,
    /// Its damping ratio (the fitted one: friction and lags included).
    pub damping_ratio: f64,
    /// The largest gain measured, dB.
    pub gain_db: f64,
    /// Lines used by the fit.
    pub lines: usize,
}

/// The mode behind the largest gain among the lines with coherence of at
/// least `min_coherence`: a second-order mode has
/// `1/|H|² ∝ (f_n² − f²)² + (2ζ f_n f)²`, a quadratic in `u = f²`, so a
/// linear least-squares fit of `1/|H|²` against `(1, u, u²)` over the lines
/// within 6 dB of the peak gives `f_n = (p₀/p₂)^¼` and `ζ` from `p₁`, with
/// the uncertainty from the fit's covariance (its residuals include the
/// distortion by lags, friction and noise). None when the peak is at the
/// band's edge or the fit is not a resonance.
pub fn resonance(frf: &[FrfPoint], min_coherence: f64) -> Option<Resonance> {
    let ok: Vec<&FrfPoint> = frf
        .iter()
        .filter(|p| p.coherence >= min_coherence)
        .collect();
    let (i, _) = ok
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.gain_db.total_cmp(&b.1.gain_db))?;
    if i == 0 || i + 1 >= ok.len() {
        // A maximum at the edge of the band is not a resonance inside it.
        return None;
    }
    let main = fit_mode(&ok, i, 6.0)?;
    // How much the answer depends on the band fitted: a pure second-order
    // mode gives the same f_n for any band; lags, friction and a second
    // mode do not. The largest change for a band of 3 or 10 dB is added
    // to the uncertainty.
    let structural = [3.0, 10.0]
        .iter()
        .filter_map(|&db| fit_mode(&ok, i, db))
        .map(|r| (r.frequency_hz.value - main.frequency_hz.value).abs())
        .fold(0.0, f64::max);
    Some(Resonance {
        frequency_hz: Estimate::new(
            main.frequency_hz.value,
            (main.frequency_hz.std.powi(2) + structural.powi(2)).sqrt(),
        ),
        ..main
    })
}

/// The second-order fit over the lines within `floor_db` of the peak at
/// `i` (see [`resonance`]).
fn fit_mode(ok: &[&FrfPoint], i: usize, floor_db: f64) -> Option<Resonance> {
    let best = ok[i];
    let floor = best.gain_db - floor_db;
    let mut lo = i;
    while lo > 0 && ok[lo - 1].gain_db >= floor {
        lo -= 1;
    }
    let mut hi = i;
    while hi + 1 < ok.len() && ok[hi + 1].gain_db >= floor {
        hi += 1;
    }
    let band = &ok[lo..=hi];
    if band.len() < 5 || lo == 0 || hi + 1 == ok.len() {
        return None;
    }
    // Scale u to order one for the normal equations.
    let f_ref = best.frequency_hz;
    let rows: Vec<Vec<f64>> = band
        .iter()
        .map(|p| {
            let u = (p.frequency_hz / f_ref).powi(2);
            vec![1.0, u, u * u]
        })
        .collect();
    let peak_mag = best.magnitude();
    let y: Vec<f64> = band
        .iter()
        .map(|p| (peak_mag / p.magnitude()).powi(2))
        .collect();
    let fit = crate::stats::linear_fit("resonance", &rows, &y, None).ok()?;
    let (p0, p1, p2) = (fit.params[0], fit.params[1], fit.params[2]);
    if p0 <= 0.0 || p2 <= 0.0 {
        return None;
    }
    let r = (p0 / p2).sqrt(); // (f_n / f_ref)²
    let f_n = f_ref * r.sqrt();
    // p₁/p₂ = (4ζ² − 2)·r
    let zeta = ((p1 / p2 / r + 2.0) / 4.0).max(0.0).sqrt();
    // f_n ∝ (p₀/p₂)^¼: relative variance from the covariance.
    let c = &fit.covariance;
    let g0 = 0.25 / p0;
    let g2 = -0.25 / p2;
    let rel_var = g0 * g0 * c[(0, 0)] + 2.0 * g0 * g2 * c[(0, 2)] + g2 * g2 * c[(2, 2)];
    Some(Resonance {
        frequency_hz: Estimate::new(f_n, f_n * rel_var.max(0.0).sqrt()),
        damping_ratio: zeta,
        gain_db: best.gain_db,
        lines: band.len(),
    })
}

/// Figures of a closed loop's reference response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopFigures {
    /// Gain at the lowest line, dB (0 for perfect tracking).
    pub low_frequency_gain_db: f64,
    /// Where the gain first falls 3 dB below the low-frequency gain.
    pub bandwidth_hz: Option<Estimate>,
}

/// Bandwidth from a closed loop's reference-to-output response.
pub fn loop_figures(frf: &[FrfPoint]) -> Option<LoopFigures> {
    let first = frf.first()?;
    let reference = first.gain_db;
    let limit = reference - 3.0;
    let mut bandwidth = None;
    for w in frf.windows(2) {
        let (a, b) = (w[0], w[1]);
        if a.gain_db >= limit && b.gain_db < limit {
            let (la, lb) = (a.frequency_hz.ln(), b.frequency_hz.ln());
            let r = (a.gain_db - limit) / (a.gain_db - b.gain_db);
            let f = (la + r * (lb - la)).exp();
            // Uncertainty: the gains' scatter through the local slope, and
            // a quarter of the bracket for interpolating between lines.
            let slope_db_per_ln = (b.gain_db - a.gain_db) / (lb - la);
            let gain_std =
                (a.gain_std_db.powi(2) + b.gain_std_db.powi(2) + first.gain_std_db.powi(2)).sqrt();
            let ln_std = ((gain_std / slope_db_per_ln.abs().max(1e-9)).powi(2)
                + ((lb - la) / 4.0).powi(2))
            .sqrt();
            bandwidth = Some(Estimate::new(f, f * ln_std));
            break;
        }
    }
    Some(LoopFigures {
        low_frequency_gain_db: reference,
        bandwidth_hz: bandwidth,
    })
}

/// Stability margins of a loop, from its sensitivity measured by injecting
/// a disturbance `d` at the controller's output: `S = u/d` (with `u` the
/// command actually applied, controller output plus `d`), `L = 1/S − 1`.
/// The gain margin is taken at the first phase crossover above the gain
/// crossover (below it, a loop with integrators or a double integrator in
/// the plant passes −180° without that meaning instability).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Margins {
    /// `−20·log|L|` where the phase of L crosses −180° (None: no crossing
    /// inside the measured band).
    pub gain_margin_db: Option<f64>,
    /// Where the phase of L crosses −180° (the first crossing above the
    /// gain crossover), Hz; None as for `gain_margin_db`.
    pub phase_crossover_hz: Option<f64>,
    /// `180° + ∠L` where |L| crosses 1 (None: no crossing in the band).
    pub phase_margin_deg: Option<f64>,
    /// Where |L| first falls through 1, Hz; None as for `phase_margin_deg`.
    pub gain_crossover_hz: Option<f64>,
    /// Largest |S| measured (the modulus margin is its inverse), dB.
    pub peak_sensitivity_db: f64,
}

/// Margins from a measured sensitivity (see [`Margins`]); lines with a
/// coherence under 0.8 are left out (where the loop's gain is high the
/// controller cancels most of the injection and what is left is mostly
/// sensor quantization and friction: such lines say nothing about L).
pub fn margins(sensitivity: &[FrfPoint]) -> Option<Margins> {
    let pts: Vec<(f64, Complex<f64>)> = sensitivity
        .iter()
        .filter(|p| p.coherence >= 0.8 && p.magnitude() > 0.0)
        .map(|p| {
            (
                p.frequency_hz,
                Complex::new(1.0, 0.0) / p.h() - Complex::new(1.0, 0.0),
            )
        })
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let peak = sensitivity
        .iter()
        .map(|p| p.gain_db)
        .fold(f64::NEG_INFINITY, f64::max);
    // Unwrapped phase of L along frequency.
    let mut phase = Vec::with_capacity(pts.len());
    let mut prev: Option<f64> = None;
    for (_, l) in &pts {
        let mut ph = l.arg().to_degrees();
        if let Some(pp) = prev {
            while ph - pp > 180.0 {
                ph -= 360.0;
            }
            while ph - pp < -180.0 {
                ph += 360.0;
            }
        }
        prev = Some(ph);
        phase.push(ph);
    }
    let lerp = |x0: f64, x1: f64, r: f64| x0 + r * (x1 - x0);
    let mut out = Margins {
        gain_margin_db: None,
        phase_crossover_hz: None,
        phase_margin_deg: None,
        gain_crossover_hz: None,
        peak_sensitivity_db: peak,
    };
    for i in 1..pts.len() {
        let (fa, la) = pts[i - 1];
        let (fb, lb) = pts[i];
        let (ga, gb) = (20.0 * la.norm().log10(), 20.0 * lb.norm().log10());
        if out.phase_margin_deg.is_none() && ga >= 0.0 && gb < 0.0 {
            let r = ga / (ga - gb);
            out.gain_crossover_hz = Some(lerp(fa, fb, r));
            out.phase_margin_deg = Some(180.0 + lerp(phase[i - 1], phase[i], r));
        }
        // −180° modulo 360 (the unwrapped phase may start a turn away).
        let (pa, pb) = (phase[i - 1] + 180.0, phase[i] + 180.0);
        let turn = (pa / 360.0).floor();
        let (pa, pb) = (pa - 360.0 * turn, pb - 360.0 * turn);
        if out.gain_margin_db.is_none()
            && out.gain_crossover_hz.is_some_and(|fc| fa >= fc)
            && pa >= 0.0
            && pb < 0.0
        {
            let r = pa / (pa - pb);
            out.phase_crossover_hz = Some(lerp(fa, fb, r));
            out.gain_margin_db = Some(-lerp(ga, gb, r));
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A discrete second-order system excited by the multisine.
    fn simulate(ms: &Multisine, periods: usize, f_n: f64, zeta: f64) -> (Vec<f64>, Vec<f64>) {
        let dt = ms.sample_period_s;
        let w = TAU * f_n;
        let (mut x, mut v) = (0.0, 0.0);
        let mut input = Vec::new();
        let mut output = Vec::new();
        let sub = 20;
        for n in 0..ms.period_samples * periods {
            let u = ms.value(n);
            for _ in 0..sub {
                let h = dt / sub as f64;
                let a = w * w * (u - x) - 2.0 * zeta * w * v;
                v += a * h;
                x += v * h;
            }
            input.push(u);
            output.push(x);
        }
        (input, output)
    }

    #[test]
    fn multisine_peak_and_lines() {
        let ms = Multisine::log_spaced(2000, 1e-3, 1.0, 100.0, 30, 2.0);
        let peak = (0..2000).map(|n| ms.value(n).abs()).fold(0.0, f64::max);
        assert!((peak - 2.0).abs() < 1e-9);
        assert!(ms.lines.windows(2).all(|w| w[1] > w[0]));
        assert!((ms.line_hz(ms.lines[0]) - 1.0).abs() < 0.5);
        let d = Multisine::dense(1000, 1e-3, 50.0, 60.0, 1.0);
        assert_eq!(d.lines, (50..=60).collect::<Vec<_>>());
    }

    #[test]
    fn finds_resonance_and_bandwidth_of_a_second_order_system() {
        let ms = Multisine::dense(1000, 1e-3, 20.0, 200.0, 1.0);
        let (u, y) = simulate(&ms, 4, 100.0, 0.05);
        let frf = frequency_response(&ms, &u, &y, 1).unwrap();
        let r = resonance(&frf, 0.9).unwrap();
        assert!((r.frequency_hz.value - 100.0).abs() < 1.5, "{r:?}");
        assert!(frf.iter().all(|p| p.coherence > 0.99));

        let ms = Multisine::log_spaced(2000, 1e-3, 1.0, 200.0, 40, 1.0);
        let (u, y) = simulate(&ms, 4, 20.0, 0.7);
        let frf = frequency_response(&ms, &u, &y, 1).unwrap();
        let lf = loop_figures(&frf).unwrap();
        assert!(lf.bandwidth_hz.is_some());
        // A second-order low pass with ζ = 0.7 has its −3 dB point at f_n.
        let bw = lf.bandwidth_hz.unwrap();
        assert!((bw.value - 20.0).abs() < 1.5, "{lf:?}");
        assert!(lf.low_frequency_gain_db.abs() < 0.1);
    }

    #[test]
    fn margins_of_a_known_loop() {
        // L = K / (s (τs + 1)) at lines 0.1..100 Hz: |L| = 1 where
        // ω·sqrt(1 + (ωτ)²) = K; PM = 90° − atan(ωτ); no phase crossover.
        let (k, tau) = (50.0, 0.01);
        let pts: Vec<FrfPoint> = (1..1000)
            .map(|i| {
                let f = i as f64 * 0.1;
                let s = Complex::new(0.0, TAU * f);
                let l = k / (s * (s * tau + 1.0));
                let sens = Complex::new(1.0, 0.0) / (l + 1.0);
                FrfPoint {
                    frequency_hz: f,
                    re: sens.re,
                    im: sens.im,
                    gain_db: 20.0 * sens.norm().log10(),
                    gain_std_db: 0.0,
                    phase_deg: sens.arg().to_degrees(),
                    coherence: 1.0,
                }
            })
            .collect();
        let m = margins(&pts).unwrap();
        // ω_c solves ω²(1 + ω²τ²) = K²: ω_c ≈ 41.4 rad/s, PM ≈ 67.5°.
        let wc = (((1.0 + 4.0 * k * k * tau * tau).sqrt() - 1.0) / (2.0 * tau * tau)).sqrt();
        let pm = 90.0 - (wc * tau).atan().to_degrees();
        assert!(
            (m.gain_crossover_hz.unwrap() - wc / TAU).abs() < 0.05,
            "{m:?}"
        );
        assert!((m.phase_margin_deg.unwrap() - pm).abs() < 0.5, "{m:?}");
        assert!(m.gain_margin_db.is_none());
    }

    #[test]
    fn short_or_bad_data_is_an_error() {
        let ms = Multisine::dense(100, 1e-3, 10.0, 20.0, 1.0);
        assert!(frequency_response(&ms, &[0.0; 150], &[0.0; 150], 0).is_err());
        let mut y = vec![0.0; 400];
        y[3] = f64::NAN;
        assert!(frequency_response(&ms, &[0.0; 400], &y, 0).is_err());
        assert!(resonance(&[], 0.5).is_none());
        assert!(loop_figures(&[]).is_none());
        assert!(margins(&[]).is_none());
    }
}
