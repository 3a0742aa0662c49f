//! Stability margins of a loop from its frequency response: gain and phase crossovers
//! interpolated between measured frequencies, the delay margin (the pure delay that makes the
//! loop touch −1), the gain margins (the gain increase and decrease that do), and the first-order
//! lag the loop tolerates. Pure: tested on loops whose margins are known in closed form.

use nalgebra::Complex;
use std::f64::consts::PI;

/// The loop transfer L(jω) at one frequency (the negative-feedback convention: the closed loop
/// is 1/(1 + L)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrequencyPoint {
    /// rad/s.
    pub omega: f64,
    pub l: Complex<f64>,
}

/// What a loop tolerates before it touches −1. None: no crossover of that kind in the measured
/// band (the margin is beyond what the band shows).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Margins {
    /// Gain crossover of the smallest delay margin (rad/s).
    pub crossover_rad_s: Option<f64>,
    /// Phase margin there (deg).
    pub phase_margin_deg: Option<f64>,
    /// The added pure delay that makes the loop touch −1 (s).
    pub delay_margin_s: Option<f64>,
    /// The gain increase that does (×; > 1).
    pub gain_margin: Option<f64>,
    /// Its phase crossover (rad/s).
    pub phase_crossover_rad_s: Option<f64>,
    /// The gain decrease that does (×; < 1), for loops unstable at low gain.
    pub lower_gain_margin: Option<f64>,
}

impl Margins {
    pub fn gain_margin_db(&self) -> Option<f64> {
        self.gain_margin.map(|g| 20.0 * g.log10())
    }
}

/// Phases of `points` unwrapped to a continuous curve (rad).
fn unwrapped_phase(points: &[FrequencyPoint]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(points.len());
    for p in points {
        let raw = p.l.arg();
        let phase = match out.last() {
            None => raw,
            Some(prev) => raw - 2.0 * PI * ((raw - prev) / (2.0 * PI)).round(),
        };
        out.push(phase);
    }
    out
}

/// The margins of the loop sampled at `points` (ascending ω). Between two samples log|L| and the
/// unwrapped phase are interpolated linearly in log ω.
pub fn margins(points: &[FrequencyPoint]) -> Margins {
    let phase = unwrapped_phase(points);
    let logmag: Vec<f64> = points.iter().map(|p| p.l.norm().ln()).collect();
    let mut m = Margins::default();
    for i in 1..points.len() {
        let (w0, w1) = (points[i - 1].omega.ln(), points[i].omega.ln());
        let at = |s: f64| ((w0 + s * (w1 - w0)).exp(), s);
        // Gain crossover: |L| = 1.
        let (g0, g1) = (logmag[i - 1], logmag[i]);
        if g0.signum() != g1.signum() || g1 == 0.0 {
            let s = if g0 == g1 { 0.0 } else { g0 / (g0 - g1) };
            let (w, s) = at(s);
            let ph = phase[i - 1] + s * (phase[i] - phase[i - 1]);
            // The phase left before −180°, in [0, 2π): the delay that uses it up.
            let left = (ph + PI).rem_euclid(2.0 * PI);
            let delay = left / w;
            if m.delay_margin_s.is_none_or(|d| delay < d) {
                m.delay_margin_s = Some(delay);
                m.crossover_rad_s = Some(w);
                let pm = if left > PI { left - 2.0 * PI } else { left };
                m.phase_margin_deg = Some(pm.to_degrees());
            }
        }
        // Phase crossover: the phase passes −180° (mod 360°).
        let (p0, p1) = (phase[i - 1], phase[i]);
        let (k0, k1) = (
            ((p0 + PI) / (2.0 * PI)).floor(),
            ((p1 + PI) / (2.0 * PI)).floor(),
        );
        if k0 != k1 {
            let level = 2.0 * PI * k0.max(k1) - PI;
            let s = (level - p0) / (p1 - p0);
            let (w, s) = at(s);
            let mag = (g0 + s * (g1 - g0)).exp();
            let gm = 1.0 / mag;
            if gm > 1.0 {
                if m.gain_margin.is_none_or(|g| gm < g) {
                    m.gain_margin = Some(gm);
                    m.phase_crossover_rad_s = Some(w);
                }
            } else if m.lower_gain_margin.is_none_or(|g| gm > g) {
                m.lower_gain_margin = Some(gm);
            }
        }
    }
    m
}

/// The smallest symmetric first-order lag τ (s) that, added to the loop, uses up its phase
/// margin: the loop L/(1 + jωτ) touches −1. Searched up to `max_s` on a grid of `step_s`,
/// then refined by bisection; None when the loop stays clear of −1 up to `max_s`.
pub fn lag_margin(points: &[FrequencyPoint], max_s: f64, step_s: f64) -> Option<f64> {
    let stable = |tau: f64| {
        let lagged: Vec<FrequencyPoint> = points
            .iter()
            .map(|p| FrequencyPoint {
                omega: p.omega,
                l: p.l / Complex::new(1.0, p.omega * tau),
            })
            .collect();
        margins(&lagged).phase_margin_deg.is_none_or(|pm| pm > 0.0)
    };
    if !stable(0.0) {
        return Some(0.0);
    }
    let n = (max_s / step_s).ceil() as usize;
    let (mut lo, mut hi) = (0.0, None);
    for k in 1..=n {
        let tau = k as f64 * step_s;
        if stable(tau) {
            lo = tau;
        } else {
            hi = Some(tau);
            break;
        }
    }
    let mut hi = hi?;
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if stable(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(l: impl Fn(Complex<f64>) -> Complex<f64>) -> Vec<FrequencyPoint> {
        // 40 points per decade, 0.01 .. 1000 rad/s.
        (0..=200)
            .map(|k| {
                let omega = 10f64.powf(-2.0 + k as f64 / 40.0);
                FrequencyPoint {
                    omega,
                    l: l(Complex::new(0.0, omega)),
                }
            })
            .collect()
    }

    #[test]
    fn an_integrator_has_its_delay_margin_at_pi_over_two_omega_and_no_gain_margin() {
        // L = k/s: crossover k, phase margin 90°, delay margin π/(2k).
        let k = 4.0;
        let m = margins(&sample(|s| k / s));
        let w = m.crossover_rad_s.expect("crossover");
        assert!((w - k).abs() < 1e-9, "{w}");
        assert!((m.phase_margin_deg.expect("pm") - 90.0).abs() < 1e-9);
        assert!((m.delay_margin_s.expect("dm") - PI / (2.0 * k)).abs() < 1e-9);
        assert_eq!(m.gain_margin, None);
    }

    #[test]
    fn a_delayed_integrator_has_the_textbook_gain_margin() {
        // L = k e^{-sT}/s: phase −90° − ωT crosses −180° at ω = π/(2T), where |L| = 2kT/π.
        let (k, t) = (2.0, 0.05);
        let m = margins(&sample(|s| k * (-s * t).exp() / s));
        let wp = PI / (2.0 * t);
        assert!((m.phase_crossover_rad_s.expect("wp") - wp).abs() / wp < 1e-3);
        let gm = PI / (2.0 * k * t);
        assert!((m.gain_margin.expect("gm") - gm).abs() / gm < 1e-3, "{m:?}");
        // The delay margin is what is left of the 90°: π/(2k) − T.
        let dm = PI / (2.0 * k) - t;
        assert!((m.delay_margin_s.expect("dm") - dm).abs() < 1e-4, "{m:?}");
    }

    #[test]
    fn a_double_integrator_with_lead_reports_its_crossover_phase_margin_and_lag_margin() {
        // L = (kp + kd s)/s² (a PD on a double integrator): |L| = 1 at ω⁴ = kp² + kd²ω².
        let (kp, kd) = (4.0, 4.0);
        let m = margins(&sample(|s| (kp + kd * s) / (s * s)));
        let w2 = 0.5 * (kd * kd + (kd.powi(4) + 4.0 * kp * kp).sqrt());
        let w = w2.sqrt();
        assert!((m.crossover_rad_s.expect("wc") - w).abs() / w < 1e-3);
        let pm = (kd * w / kp).atan().to_degrees();
        assert!((m.phase_margin_deg.expect("pm") - pm).abs() < 0.05, "{m:?}");
        // The lag that uses the margin up: L/(1 + jωτ) through −1. At ω: |kp + j kd ω| =
        // ω²|1 + jωτ| and the phases sum to −180°: atan(kd ω/kp) = atan(ωτ).
        let tau = lag_margin(&sample(|s| (kp + kd * s) / (s * s)), 2.0, 0.001).expect("lag");
        let closest = |tau: f64| {
            (0..200_000)
                .map(|k| {
                    let omega = 0.01 + k as f64 * 1e-4;
                    let s = Complex::new(0.0, omega);
                    ((kp + kd * s) / (s * s) / Complex::new(1.0, omega * tau) + 1.0).norm()
                })
                .fold(f64::INFINITY, f64::min)
        };
        // At the lag margin some frequency puts L within a hair of −1; 20 % less stays clear.
        assert!(
            closest(tau) < 1e-3,
            "closest approach to −1: {} at tau {tau}",
            closest(tau)
        );
        assert!(closest(0.8 * tau) > 0.05);
    }

    #[test]
    fn a_loop_unstable_at_low_gain_reports_its_lower_gain_margin() {
        // L = k (s + 1)² / s³ (phase −270° at low ω rising through −180°): unstable below
        // some gain; the phase crosses −180° at ω = 1 (atan ω = 45° each), |L| = 2k/… there.
        let k = 3.0;
        let m = margins(&sample(|s| k * (s + 1.0) * (s + 1.0) / (s * s * s)));
        let l1 = {
            let s = Complex::new(0.0, 1.0);
            k * (s + 1.0) * (s + 1.0) / (s * s * s)
        };
        let expect = 1.0 / l1.norm();
        let got = m.lower_gain_margin.expect("lower gm");
        assert!((got - expect).abs() / expect < 1e-3, "{got} vs {expect}");
        assert_eq!(m.gain_margin, None);
    }
}
