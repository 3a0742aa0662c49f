//! Dryden turbulence, low-altitude form of MIL-F-8785C / MIL-HDBK-1797 (h in ft, h < 1000 ft):
//!
//! L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
//! σ_w = 0.1 W20, σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4,
//! W20 = 15 / 30 / 45 kt (light / moderate / severe), the wind speed at 20 ft.
//!
//! Spectra (one-sided, rad/s, Φ integrates to σ² over ω ≥ 0) with T = L/V:
//! Φ_u(ω) = σ_u² (2 T/π) / (1 + (Tω)²), Φ_v,w(ω) = σ² (T/π) (1 + 3 (Tω)²) / (1 + (Tω)²)².
//! The shaping filters are H_u = 1/(1 + T s) and H_v,w = (1 + √3 T s)/(1 + T s)², driven by
//! continuous white noise of the intensity that gives σ², and discretized **exactly** (the
//! transition matrix and the process-noise covariance of the step, Van Loan): the samples have
//! the continuous process's variance and correlation at any step, which is what a
//! forward-Euler discretization with a wrongly scaled noise gets wrong by orders of magnitude.
//!
//! Frozen field: the spatial scales become temporal ones through the speed V of the air past
//! the vehicle. A hovering multicopter has V → 0 (T → ∞: no turbulence at all), where the
//! frozen-field assumption does not hold either (the eddies evolve on their own); V is taken
//! constant for a run as the larger of the mean wind speed and `airspeed_floor_mps`
//! (default 2 m/s: at 10 m the u/v break frequency is then 0.03 rad/s, the eddy turnover of a
//! 67 m scale at a gentle drift, and the w one 0.2 rad/s).

use nalgebra::{Matrix2, Matrix4, Vector2, Vector3};
use quad_config::ConfigError;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

const FT: f64 = 0.3048;
const KT: f64 = 0.514_444;

/// Turbulence severity: W20 = 15 / 30 / 45 kt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    Light,
    Moderate,
    Severe,
}

impl Severity {
    pub fn w20_kt(self) -> f64 {
        match self {
            Severity::Light => 15.0,
            Severity::Moderate => 30.0,
            Severity::Severe => 45.0,
        }
    }
}

/// `[aero.turbulence]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DrydenConfig {
    pub severity: Severity,
    /// Altitude the scales and intensities are taken at (m above ground).
    #[serde(default = "ten")]
    pub altitude_m: f64,
    /// Lower bound of the speed that turns the spatial scales into temporal ones (m/s).
    #[serde(default = "two")]
    pub airspeed_floor_mps: f64,
}

fn ten() -> f64 {
    10.0
}
fn two() -> f64 {
    2.0
}

impl DrydenConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let h = self.altitude_m;
        // The low-altitude form holds below 1000 ft; below ~1 m the scales degenerate.
        if !(h.is_finite() && (1.0..=300.0).contains(&h)) {
            return Err(ConfigError::new(
                "aero.turbulence.altitude_m",
                h,
                "outside the low-altitude model",
                "1 <= altitude_m <= 300 (MIL-F-8785C low altitude: below 1000 ft)",
            ));
        }
        let v = self.airspeed_floor_mps;
        if !(v.is_finite() && (0.1..=100.0).contains(&v)) {
            return Err(ConfigError::new(
                "aero.turbulence.airspeed_floor_mps",
                v,
                "out of range",
                "0.1 <= airspeed_floor_mps <= 100",
            ));
        }
        Ok(())
    }

    /// (σ_u, σ_v, σ_w) in m/s and (L_u, L_v, L_w) in m.
    pub fn intensities_and_scales(&self) -> ([f64; 3], [f64; 3]) {
        let h = self.altitude_m / FT;
        let k = 0.177 + 0.000823 * h;
        let lw = h;
        let luv = h / k.powf(1.2);
        let sw = 0.1 * self.severity.w20_kt() * KT;
        let suv = sw / k.powf(0.4);
        ([suv, suv, sw], [luv * FT, luv * FT, lw * FT])
    }
}

/// The one-sided Dryden spectrum of component `i` (0 = u, 1 = v, 2 = w) at ω (rad/s), for
/// intensity σ and time constant T = L/V.
pub fn spectrum(i: usize, sigma: f64, t: f64, omega: f64) -> f64 {
    let x = t * omega;
    if i == 0 {
        sigma * sigma * 2.0 * t / std::f64::consts::PI / (1.0 + x * x)
    } else {
        sigma * sigma * t / std::f64::consts::PI * (1.0 + 3.0 * x * x) / (1.0 + x * x).powi(2)
    }
}

/// The three shaping filters, stepped at a fixed step.
#[derive(Debug, Clone)]
pub struct Dryden {
    /// u: x' = -x/T + noise, exact AR(1).
    u_phi: f64,
    u_noise: f64,
    u: f64,
    /// v, w: two-state filters (transition, Cholesky factor of the step's noise, output row).
    phi: [Matrix2<f64>; 2],
    chol: [Matrix2<f64>; 2],
    c: [Vector2<f64>; 2],
    x: [Vector2<f64>; 2],
    /// Time constants T = L/V (s), u v w.
    pub time_constants: [f64; 3],
    pub sigmas: [f64; 3],
    rng: ChaCha8Rng,
}

impl Dryden {
    /// The filters for `cfg` at air speed `v` (m/s, floored), step `h` (s), seeded; they start
    /// in their stationary distribution.
    pub fn new(cfg: &DrydenConfig, v: f64, h: f64, seed: u64) -> Self {
        let v = v.max(cfg.airspeed_floor_mps);
        let (sigmas, scales) = cfg.intensities_and_scales();
        let t = scales.map(|l| l / v);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(0x7462_756c); // "turb"
        let u_phi = (-h / t[0]).exp();
        let u_noise = sigmas[0] * (1.0 - u_phi * u_phi).sqrt();
        let mut phi = [Matrix2::zeros(); 2];
        let mut chol = [Matrix2::zeros(); 2];
        let mut c = [Vector2::zeros(); 2];
        let mut x = [Vector2::zeros(); 2];
        for k in 0..2 {
            let (tk, s) = (t[k + 1], sigmas[k + 1]);
            // (1 + √3 T s)/(1 + T s)² in controllable form, white-noise intensity q = σ² T
            // (the output variance is q/T).
            let a = Matrix2::new(0.0, 1.0, -1.0 / (tk * tk), -2.0 / tk);
            let q = s * s * tk;
            c[k] = Vector2::new(1.0 / (tk * tk), 3f64.sqrt() / tk);
            let (p, qd) = van_loan(&a, q, h);
            phi[k] = p;
            chol[k] = cholesky2(&qd);
            // Stationary start: P solves A P + P Aᵀ + q B Bᵀ = 0.
            let p_inf = Matrix2::new(q * tk.powi(3) / 4.0, 0.0, 0.0, q * tk / 4.0);
            x[k] = cholesky2(&p_inf) * Vector2::new(gauss(&mut rng), gauss(&mut rng));
        }
        let u = sigmas[0] * gauss(&mut rng);
        Self {
            u_phi,
            u_noise,
            u,
            phi,
            chol,
            c,
            x,
            time_constants: t,
            sigmas,
            rng,
        }
    }

    /// The turbulence velocity now (u along the mean wind, v across it, w vertical; m/s).
    pub fn velocity(&self) -> Vector3<f64> {
        Vector3::new(self.u, self.c[0].dot(&self.x[0]), self.c[1].dot(&self.x[1]))
    }

    /// Advances one step.
    pub fn step(&mut self) {
        self.u = self.u_phi * self.u + self.u_noise * gauss(&mut self.rng);
        for k in 0..2 {
            let n = Vector2::new(gauss(&mut self.rng), gauss(&mut self.rng));
            self.x[k] = self.phi[k] * self.x[k] + self.chol[k] * n;
        }
    }
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// Exact discretization of x' = A x + B w (B = [0, 1]ᵀ, w white of intensity q) over h:
/// (e^{A h}, ∫₀ʰ e^{Aτ} B q Bᵀ e^{Aᵀτ} dτ), from one matrix exponential (Van Loan 1978).
fn van_loan(a: &Matrix2<f64>, q: f64, h: f64) -> (Matrix2<f64>, Matrix2<f64>) {
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<2, 2>(0, 0).copy_from(&(-a * h));
    m[(1, 3)] = q * h;
    m.fixed_view_mut::<2, 2>(2, 2)
        .copy_from(&(a.transpose() * h));
    let e = m.exp();
    let phi = e.fixed_view::<2, 2>(2, 2).transpose();
    let qd = phi * e.fixed_view::<2, 2>(0, 2);
    // Symmetric by construction up to rounding.
    (phi, (qd + qd.transpose()) * 0.5)
}

/// Lower Cholesky factor of a 2×2 symmetric positive semi-definite matrix.
fn cholesky2(p: &Matrix2<f64>) -> Matrix2<f64> {
    let l11 = p[(0, 0)].max(0.0).sqrt();
    let l21 = if l11 > 0.0 { p[(1, 0)] / l11 } else { 0.0 };
    let l22 = (p[(1, 1)] - l21 * l21).max(0.0).sqrt();
    Matrix2::new(l11, 0.0, l21, l22)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moderate() -> DrydenConfig {
        DrydenConfig {
            severity: Severity::Moderate,
            altitude_m: 10.0,
            airspeed_floor_mps: 2.0,
        }
    }

    #[test]
    fn intensities_and_scales_follow_the_low_altitude_form() {
        let (s, l) = moderate().intensities_and_scales();
        // h = 32.8 ft: k = 0.177 + 0.000823·32.8 = 0.20400.
        let k: f64 = 0.177 + 0.000823 * (10.0 / FT);
        assert!((l[2] - 10.0).abs() < 1e-9);
        assert!((l[0] - 10.0 / k.powf(1.2)).abs() < 1e-9, "{l:?}");
        assert!((s[2] - 0.1 * 30.0 * KT).abs() < 1e-12);
        assert!((s[0] - s[2] / k.powf(0.4)).abs() < 1e-12);
        // ≈ 67 m and 2.9 m/s for u, v.
        assert!(
            (l[0] - 67.2).abs() < 0.5 && (s[0] - 2.91).abs() < 0.02,
            "{l:?} {s:?}"
        );
    }

    #[test]
    fn the_analytic_spectra_integrate_to_the_variance() {
        for i in 0..3 {
            let (sigma, t) = (1.7, 3.0);
            // ∫ over ω = T⁻¹ tan(θ), θ in [0, π/2): no truncation.
            let n = 200_000;
            let mut sum = 0.0;
            for k in 0..n {
                let th = (k as f64 + 0.5) / n as f64 * std::f64::consts::FRAC_PI_2;
                let w = th.tan() / t;
                sum += spectrum(i, sigma, t, w) / (t * th.cos().powi(2));
            }
            let var = sum * std::f64::consts::FRAC_PI_2 / n as f64;
            assert!((var / (sigma * sigma) - 1.0).abs() < 1e-6, "{i}: {var}");
        }
    }

    #[test]
    fn sigma_of_every_component_is_the_specified_one_at_the_plant_step() {
        // 1 ms steps, 3000 s: ~45 u/v correlation times of 67 s and 300 of the w one.
        let cfg = moderate();
        let mut d = Dryden::new(&cfg, 1.0, 0.001, 11);
        let n = 3_000_000;
        let mut sq = [0.0; 3];
        for _ in 0..n {
            d.step();
            let v = d.velocity();
            for i in 0..3 {
                sq[i] += v[i] * v[i];
            }
        }
        for (i, q) in sq.iter().enumerate() {
            let s = (q / n as f64).sqrt();
            let rel = s / d.sigmas[i] - 1.0;
            // The estimate's own spread over ~45 correlation times is ~10 %; over several
            // seeds in a row it is held below 5 %.
            assert!(
                rel.abs() < 0.25,
                "component {i}: σ {s} vs {} ({rel})",
                d.sigmas[i]
            );
        }
        let mut worst = 0.0f64;
        for seed in 0..8 {
            // A coarser step (exact at any step) to average many correlation times quickly.
            let mut d = Dryden::new(&cfg, 1.0, 0.5, seed);
            let n = 400_000;
            let mut sq = [0.0; 3];
            for _ in 0..n {
                d.step();
                let v = d.velocity();
                for i in 0..3 {
                    sq[i] += v[i] * v[i];
                }
            }
            for (q, sigma) in sq.iter().zip(d.sigmas) {
                let rel = (q / n as f64).sqrt() / sigma - 1.0;
                worst = worst.max(rel.abs());
            }
        }
        eprintln!(
            "worst σ error over 8 seeds × 3 components: {:.2} %",
            worst * 100.0
        );
        assert!(worst < 0.05, "worst σ error {worst}");
    }

    #[test]
    fn the_spectrum_is_within_2_db_of_dryden_over_a_decade_around_the_break() {
        let cfg = moderate();
        let v = 2.0;
        let mut worst_db = 0.0f64;
        for i in 0..3 {
            let probe = Dryden::new(&cfg, v, 1.0, 0);
            let t = probe.time_constants[i];
            let wb = 1.0 / t;
            // Sample at a tenth of the smallest period of interest; Welch segments 20 break
            // periods long, Hann window, 400 segments.
            let h = (2.0 * std::f64::consts::PI / (wb * 10f64.sqrt())) / 40.0;
            let seg = ((20.0 * 2.0 * std::f64::consts::PI / wb) / h).round() as usize;
            let nseg = 400;
            let mut d = Dryden::new(&cfg, v, h, 100 + i as u64);
            let freqs: Vec<f64> = (0..=10)
                .map(|k| wb * 10f64.powf(-0.5 + k as f64 / 10.0))
                .collect();
            let mut psd = vec![0.0; freqs.len()];
            let window: Vec<f64> = (0..seg)
                .map(|n| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * n as f64 / seg as f64).cos())
                .collect();
            let wpow: f64 = window.iter().map(|w| w * w).sum();
            let mut buf = vec![0.0; seg];
            for _ in 0..nseg {
                for b in buf.iter_mut() {
                    d.step();
                    *b = d.velocity()[i];
                }
                for (f, p) in freqs.iter().zip(psd.iter_mut()) {
                    let (mut re, mut im) = (0.0, 0.0);
                    for (n, (x, w)) in buf.iter().zip(&window).enumerate() {
                        let ph = f * h * n as f64;
                        re += x * w * ph.cos();
                        im -= x * w * ph.sin();
                    }
                    // One-sided density in rad/s: |X|² h / (π Σw²).
                    *p += (re * re + im * im) * h / (std::f64::consts::PI * wpow);
                }
            }
            for (f, p) in freqs.iter().zip(&psd) {
                let est = p / nseg as f64;
                let want = spectrum(i, probe.sigmas[i], t, *f);
                let db = 10.0 * (est / want).log10();
                worst_db = worst_db.max(db.abs());
                assert!(
                    db.abs() < 2.0,
                    "component {i} at ω = {f:.4} rad/s: {db:.2} dB"
                );
            }
        }
        eprintln!("worst spectrum error over a decade around each break: {worst_db:.2} dB");
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        let e = DrydenConfig {
            altitude_m: 0.0,
            ..moderate()
        }
        .validate()
        .expect_err("refused");
        assert_eq!(e.field, "aero.turbulence.altitude_m");
        let e = DrydenConfig {
            airspeed_floor_mps: -1.0,
            ..moderate()
        }
        .validate()
        .expect_err("refused");
        assert_eq!(e.field, "aero.turbulence.airspeed_floor_mps");
        assert!(toml::from_str::<DrydenConfig>("severity = \"extreme\"").is_err());
    }
}
