//! Linear extended state observer of order r+1 = N for `y^(r) = b + v`, discretized exactly
//! (ZOH of the integrator chain) in the *current-observer* form of Miklosovic, Radke & Gao
//! (ACC 2006): the measurement of sample k corrects the estimate used by the control of the
//! same sample. Forward Euler at 100 Hz is unstable with the paper's poles (MATH.md §6); the
//! predictive form costs a sample of phase and diverged in closed loop.

use crate::poles::char_poly;
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{Complex, DMatrix, SMatrix, SVector};
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum EsoError {
    #[error("ESO of order {order} needs {order} poles, got {got}")]
    WrongPoleCount { order: usize, got: usize },
    #[error("sample period must be finite and > 0 s, got {0}")]
    BadPeriod(f64),
    #[error("observer gain placement failed (observability matrix is singular)")]
    Singular,
}

/// Exact ZOH discretization of the N-state integrator chain whose input enters state N−2
/// (the r-th derivative): Φ = exp(A T), Γ = ∫₀ᵀ exp(A s) ds B. A is nilpotent, so the series
/// terminates and both are exact.
pub fn chain_zoh<const N: usize>(period: f64) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
    let mut phi = SMatrix::<f64, N, N>::zeros();
    let mut fact = [1.0f64; 16];
    for k in 1..16 {
        fact[k] = fact[k - 1] * k as f64;
    }
    for i in 0..N {
        for j in i..N {
            phi[(i, j)] = period.powi((j - i) as i32) / fact[j - i];
        }
    }
    let mut gamma = SVector::<f64, N>::zeros();
    for i in 0..N - 1 {
        let k = N - 1 - i;
        gamma[i] = period.powi(k as i32) / fact[k];
    }
    (phi, gamma)
}

/// Continuous-time ESO gains β (= L at ε = 1): the coefficients of ∏(s − λk) so that the
/// error matrix E of eq. (19) has exactly the requested eigenvalues.
pub fn continuous_gains(poles: &[Complex<f64>]) -> Vec<f64> {
    let a = char_poly(poles);
    let n = a.len();
    (1..=n).map(|j| a[n - j]).collect()
}

/// The continuous error matrix E = A − L e1ᵀ of eq. (19) (ε = 1).
pub fn continuous_error_matrix(poles: &[Complex<f64>]) -> DMatrix<f64> {
    let beta = continuous_gains(poles);
    let n = beta.len();
    let mut e = DMatrix::zeros(n, n);
    for i in 0..n {
        e[(i, 0)] = -beta[i];
        if i + 1 < n {
            e[(i, i + 1)] = 1.0;
        }
    }
    e
}

#[derive(Debug, Clone)]
pub struct LinearEso<const N: usize> {
    phi: SMatrix<f64, N, N>,
    gamma: SVector<f64, N>,
    lc: SVector<f64, N>,
    /// Corrected estimate z_k (after the measurement update).
    z: SVector<f64, N>,
    /// Predicted estimate for the next sample.
    zp: SVector<f64, N>,
}

impl<const N: usize> LinearEso<N> {
    /// Places `eig(Φ − L_c C Φ) = exp(λ_i T)` with Ackermann's formula on the dual pair
    /// (Φᵀ, (CΦ)ᵀ). The chain is scaled by T^j first so the observability matrix is well
    /// conditioned (its raw entries span 14 orders of magnitude at T = 10 ms).
    pub fn new(poles: &[Complex<f64>], period: f64) -> Result<Self, EsoError> {
        if poles.len() != N {
            return Err(EsoError::WrongPoleCount {
                order: N,
                got: poles.len(),
            });
        }
        if !(period.is_finite() && period > 0.0) {
            return Err(EsoError::BadPeriod(period));
        }
        let (phi, gamma) = chain_zoh::<N>(period);
        // Scaled coordinates w_j = T^j z_j: Φs = S Φ S⁻¹, with S = diag(T^j).
        let s: Vec<f64> = (0..N).map(|j| period.powi(j as i32)).collect();
        let mut phis = DMatrix::<f64>::zeros(N, N);
        for i in 0..N {
            for j in 0..N {
                phis[(i, j)] = s[i] * phi[(i, j)] / s[j];
            }
        }
        let desired: Vec<Complex<f64>> = poles.iter().map(|l| (l * period).exp()).collect();
        let a = char_poly(&desired);
        let f = phis.transpose();
        // g = (C Φs)ᵀ; C = e1ᵀ is unchanged by the scaling (s[0] = 1).
        let g = phis.row(0).transpose();
        let mut w = DMatrix::<f64>::zeros(N, N);
        let mut col = g.clone_owned();
        for k in 0..N {
            w.set_column(k, &col);
            col = &f * &col;
        }
        // p(F) = F^N + a_{N-1} F^{N-1} + … + a0 I (Horner).
        let mut pf = DMatrix::<f64>::identity(N, N);
        for k in (0..N).rev() {
            pf = &pf * &f + DMatrix::<f64>::identity(N, N) * a[k];
        }
        let w_inv = w.try_inverse().ok_or(EsoError::Singular)?;
        let k_row = w_inv.row(N - 1) * pf;
        let mut lc = SVector::<f64, N>::zeros();
        for i in 0..N {
            // Undo the scaling: L = S⁻¹ Ls.
            lc[i] = k_row[i] / s[i];
        }
        Ok(Self {
            phi,
            gamma,
            lc,
            z: SVector::zeros(),
            zp: SVector::zeros(),
        })
    }

    /// Starts the observer at rest at output `y0` (hover equilibrium: all derivatives and b = 0).
    pub fn reset(&mut self, y0: f64) {
        self.zp = SVector::zeros();
        self.zp[0] = y0;
        self.z = self.zp;
    }

    /// Starts the observer on the known leading derivatives `x0` = [y, y', …] (the rest and
    /// b̂ at 0): a restart in flight, where the output is moving.
    pub fn reset_with(&mut self, x0: &[f64]) {
        self.zp = SVector::zeros();
        for (z, x) in self.zp.iter_mut().zip(x0) {
            *z = *x;
        }
        self.z = self.zp;
    }

    /// Measurement update with the output sample y_k; returns the corrected estimate z_k.
    pub fn correct(&mut self, y: f64) -> &SVector<f64, N> {
        let innovation = y - self.zp[0];
        self.z = self.zp + self.lc * innovation;
        &self.z
    }

    /// No output sample this step: the estimate is the prediction, uncorrected.
    pub fn coast(&mut self) -> &SVector<f64, N> {
        self.z = self.zp;
        &self.z
    }

    /// Time update with the input v_k = (Δ(x_k) τ_k)_i applied over the coming period.
    pub fn predict(&mut self, v: f64) {
        self.zp = self.phi * self.z + self.gamma * v;
    }

    /// Corrected estimate: [y, y', …, y^(r−1), b̂].
    pub fn estimate(&self) -> &SVector<f64, N> {
        &self.z
    }

    pub fn gain(&self) -> &SVector<f64, N> {
        &self.lc
    }

    /// Discrete error dynamics Φ − L_c C Φ; its spectral radius must be below 1.
    pub fn error_matrix(&self) -> DMatrix<f64> {
        let mut c_phi = SMatrix::<f64, 1, N>::zeros();
        c_phi.copy_from(&self.phi.row(0));
        let m = self.phi - self.lc * c_phi;
        DMatrix::from_iterator(N, N, m.iter().copied())
    }

    pub fn spectral_radius(&self) -> f64 {
        crate::poles::eigenvalues(&self.error_matrix())
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    }
}

impl<const N: usize> Snapshotable for LinearEso<N> {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.matrix(&mut self.z);
        s.matrix(&mut self.zp);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_position_poles() -> Vec<Complex<f64>> {
        vec![
            Complex::new(-28.28, 28.28),
            Complex::new(-28.28, -28.28),
            Complex::new(-169.68, 0.0),
            Complex::new(-226.24, 0.0),
            Complex::new(-282.8, 0.0),
        ]
    }

    #[test]
    fn zoh_matches_matrix_exponential() {
        let t = 0.01;
        let (phi, gamma) = chain_zoh::<5>(t);
        // Augmented [[A, B], [0, 0]] exponential gives Φ and Γ together.
        let mut m = DMatrix::<f64>::zeros(6, 6);
        for i in 0..4 {
            m[(i, i + 1)] = 1.0;
        }
        m[(3, 5)] = 1.0;
        let e = (m * t).exp();
        for i in 0..5 {
            for j in 0..5 {
                assert!((e[(i, j)] - phi[(i, j)]).abs() < 1e-14);
            }
            assert!((e[(i, 5)] - gamma[i]).abs() < 1e-14);
        }
    }

    #[test]
    fn current_observer_gains_match_math_md() {
        let eso = LinearEso::<5>::new(&paper_position_poles(), 0.01).unwrap();
        let want = [0.99935920, 151.766322, 12193.1668, 455367.284, 8299378.81];
        for (g, w) in eso.gain().iter().zip(want) {
            assert!((g - w).abs() / w < 1e-6, "{g} vs {w}");
        }
        let yaw = [
            Complex::new(-14.14, 14.14),
            Complex::new(-14.14, -14.14),
            Complex::new(-42.42, 0.0),
        ];
        let eso = LinearEso::<3>::new(&yaw, 0.01).unwrap();
        let want = [0.50687866, 11.3872409, 120.012979];
        for (g, w) in eso.gain().iter().zip(want) {
            assert!((g - w).abs() / w < 1e-6, "{g} vs {w}");
        }
    }

    #[test]
    fn continuous_gains_match_gains_json() {
        let beta = continuous_gains(&paper_position_poles());
        let want = [
            735.28,
            190342.4992,
            20445919.467008,
            854523633.8230681,
            17364738944.56266,
        ];
        for (b, w) in beta.iter().zip(want) {
            assert!((b - w).abs() / w < 1e-12);
        }
    }

    #[test]
    fn estimates_constant_disturbance() {
        // y'''' = b + v with b = 3 and v = 0: starting from rest the observer must find b.
        let mut eso = LinearEso::<5>::new(&paper_position_poles(), 0.01).unwrap();
        eso.reset(0.0);
        let (phi, gamma) = chain_zoh::<5>(0.01);
        let mut x = SVector::<f64, 5>::zeros();
        x[4] = 3.0;
        for _ in 0..300 {
            eso.correct(x[0]);
            eso.predict(0.0);
            let b = x[4];
            x = phi * x + gamma * 0.0;
            x[4] = b;
        }
        assert!((eso.estimate()[4] - 3.0).abs() < 1e-6);
    }

    /// The output moving at 1 m/s, no disturbance, one sample lost at step 100: the greatest
    /// |b̂| over the next 50 steps when the lost step (a) re-reads the last sample as new,
    /// (b) coasts on the prediction.
    fn b_after_a_lost_sample(coast: bool) -> f64 {
        let mut eso = LinearEso::<5>::new(&paper_position_poles(), 0.01).unwrap();
        let y = |k: usize| k as f64 * 0.01;
        eso.reset_with(&[0.0, 1.0]);
        let mut worst: f64 = 0.0;
        for k in 0..150 {
            if k == 100 {
                if coast {
                    eso.coast();
                } else {
                    eso.correct(y(k - 1));
                }
            } else {
                eso.correct(y(k));
            }
            if k >= 100 {
                worst = worst.max(eso.estimate()[4].abs());
            }
            eso.predict(0.0);
        }
        worst
    }

    #[test]
    fn a_lost_sample_coasts_instead_of_kicking_the_disturbance_estimate() {
        let (held, coasted) = (b_after_a_lost_sample(false), b_after_a_lost_sample(true));
        eprintln!("max abs b-hat after the lost sample: held {held:.1}, coasted {coasted:.2e}");
        // A 1 cm step the vehicle never made, through the paper's fast observer: b̂ in the
        // hundreds of m/s⁴ (an ADRC commanded 582 N after one lost sample over a link).
        assert!(held > 100.0, "held sample: b̂ up to {held}");
        assert!(coasted < 1e-6, "coasted: b̂ up to {coasted}");
    }
}
