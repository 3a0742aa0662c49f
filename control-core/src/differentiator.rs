//! Reference differentiators of eq. (25)–(28): they shape a raw (step) reference y_d into a
//! smooth χ = (y_d, y_d', …, y_d^(n−1)) whose derivatives the vehicle can follow with rotor
//! forces inside [0, f_max]. The linear one (LD, α = 1) is integrated exactly for a reference
//! held over the sample; the nonlinear one (ND, f_al) with fixed-step RK4 sub-steps.

use crate::poles::char_poly;
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{Complex, DMatrix, SMatrix, SVector};
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum DifferentiatorError {
    #[error("differentiator of order {order} needs {order} poles, got {got}")]
    WrongPoleCount { order: usize, got: usize },
    #[error("sample period must be finite and > 0 s, got {0}")]
    BadPeriod(f64),
    #[error("nd_alpha must be finite and > 0, got {0}")]
    BadAlpha(f64),
    #[error("nd_delta must be finite and > 0, got {0}")]
    BadDelta(f64),
}

/// f_al of eq. (26): |ρ|^α sgn ρ outside the linear zone |ρ| ≤ δ, ρ / δ^(1−α) inside.
pub fn fal(rho: f64, alpha: f64, delta: f64) -> f64 {
    if rho.abs() > delta {
        rho.abs().powf(alpha) * rho.signum()
    } else {
        rho / delta.powf(1.0 - alpha)
    }
}

/// Coefficients p1..pn of eq. (27) from the poles of A.
pub fn coefficients(poles: &[Complex<f64>]) -> Vec<f64> {
    char_poly(poles)
}

/// The LD matrix A of eq. (28) (companion form, last row −p).
pub fn ld_matrix(p: &[f64]) -> DMatrix<f64> {
    crate::poles::companion(p)
}

#[derive(Debug, Clone)]
enum Law<const N: usize> {
    /// Exact ZOH: χ⁺ = Φ χ + Γ y_d.
    Linear {
        phi: SMatrix<f64, N, N>,
        gamma: SVector<f64, N>,
    },
    /// χ_n' = −Σ p_i f_al(ρ_i), integrated with `substeps` RK4 steps per period.
    Nonlinear {
        alpha: f64,
        delta: f64,
        substeps: usize,
    },
}

#[derive(Debug, Clone)]
pub struct Differentiator<const N: usize> {
    p: SVector<f64, N>,
    law: Law<N>,
    period: f64,
    chi: SVector<f64, N>,
}

/// RK4 sub-steps per sample for the ND; with the paper's poles (|λ| ≤ 10 rad/s) and 10 ms,
/// 4 sub-steps keep the step error far below the reference resolution.
const ND_SUBSTEPS: usize = 4;

impl<const N: usize> Differentiator<N> {
    /// Linear differentiator (LD) with the given poles.
    pub fn linear(poles: &[Complex<f64>], period: f64) -> Result<Self, DifferentiatorError> {
        let p = Self::check(poles, period)?;
        let a = ld_matrix(p.as_slice());
        let mut aug = DMatrix::<f64>::zeros(N + 1, N + 1);
        aug.view_mut((0, 0), (N, N)).copy_from(&a);
        aug[(N - 1, N)] = p[0];
        let e = (aug * period).exp();
        let mut phi = SMatrix::<f64, N, N>::zeros();
        let mut gamma = SVector::<f64, N>::zeros();
        for i in 0..N {
            for j in 0..N {
                phi[(i, j)] = e[(i, j)];
            }
            gamma[i] = e[(i, N)];
        }
        Ok(Self {
            p,
            law: Law::Linear { phi, gamma },
            period,
            chi: SVector::zeros(),
        })
    }

    /// Nonlinear differentiator (ND, eq. (25)) with f_al(·, α, δ). α = 1 is the LD.
    pub fn nonlinear(
        poles: &[Complex<f64>],
        period: f64,
        alpha: f64,
        delta: f64,
    ) -> Result<Self, DifferentiatorError> {
        if !(alpha.is_finite() && alpha > 0.0) {
            return Err(DifferentiatorError::BadAlpha(alpha));
        }
        if !(delta.is_finite() && delta > 0.0) {
            return Err(DifferentiatorError::BadDelta(delta));
        }
        let p = Self::check(poles, period)?;
        Ok(Self {
            p,
            law: Law::Nonlinear {
                alpha,
                delta,
                substeps: ND_SUBSTEPS,
            },
            period,
            chi: SVector::zeros(),
        })
    }

    fn check(poles: &[Complex<f64>], period: f64) -> Result<SVector<f64, N>, DifferentiatorError> {
        if poles.len() != N {
            return Err(DifferentiatorError::WrongPoleCount {
                order: N,
                got: poles.len(),
            });
        }
        if !(period.is_finite() && period > 0.0) {
            return Err(DifferentiatorError::BadPeriod(period));
        }
        Ok(SVector::from_column_slice(&coefficients(poles)))
    }

    /// Starts at rest on y0.
    pub fn reset(&mut self, y0: f64) {
        self.chi = SVector::zeros();
        self.chi[0] = y0;
    }

    /// Starts on the leading derivatives `chi0` = [y, y', …] (the rest at 0).
    pub fn reset_with(&mut self, chi0: &[f64]) {
        self.chi = SVector::zeros();
        for (c, x) in self.chi.iter_mut().zip(chi0) {
            *c = *x;
        }
    }

    /// χ = (y_d, y_d', …, y_d^(N−1)) at the current sample.
    pub fn output(&self) -> &SVector<f64, N> {
        &self.chi
    }

    /// Advances one sample with the raw reference y_d held over it.
    pub fn step(&mut self, yd: f64) {
        match &self.law {
            Law::Linear { phi, gamma } => self.chi = phi * self.chi + gamma * yd,
            Law::Nonlinear {
                alpha,
                delta,
                substeps,
            } => {
                let h = self.period / *substeps as f64;
                for _ in 0..*substeps {
                    let f = |c: &SVector<f64, N>| self.rhs(c, yd, *alpha, *delta);
                    let k1 = f(&self.chi);
                    let k2 = f(&(self.chi + k1 * (h / 2.0)));
                    let k3 = f(&(self.chi + k2 * (h / 2.0)));
                    let k4 = f(&(self.chi + k3 * h));
                    self.chi += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
                }
            }
        }
    }

    fn rhs(&self, c: &SVector<f64, N>, yd: f64, alpha: f64, delta: f64) -> SVector<f64, N> {
        let mut d = SVector::<f64, N>::zeros();
        for i in 0..N - 1 {
            d[i] = c[i + 1];
        }
        let mut last = -self.p[0] * fal(c[0] - yd, alpha, delta);
        for i in 1..N {
            last -= self.p[i] * fal(c[i], alpha, delta);
        }
        d[N - 1] = last;
        d
    }
}

impl<const N: usize> Snapshotable for Differentiator<N> {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.matrix(&mut self.chi);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ld_poles() -> Vec<Complex<f64>> {
        vec![
            Complex::new(-1.0, 0.0),
            Complex::new(-5.0, 0.0),
            Complex::new(-8.0, 0.0),
            Complex::new(-15.0, 15.0),
            Complex::new(-15.0, -15.0),
        ]
    }

    #[test]
    fn ld_coefficients_match_gains_json() {
        let p = coefficients(&ld_poles());
        let want = [18000.0, 25050.0, 7930.0, 923.0, 44.0];
        for (a, b) in p.iter().zip(want) {
            assert!((a - b).abs() < 1e-9 * b);
        }
    }

    #[test]
    fn ld_tracks_step_with_zero_steady_state_error() {
        let mut d = Differentiator::<5>::linear(&ld_poles(), 0.01).unwrap();
        d.reset(0.0);
        for _ in 0..3000 {
            d.step(2.0);
        }
        assert!((d.output()[0] - 2.0).abs() < 1e-9);
        assert!(d.output().iter().skip(1).all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn nd_with_alpha_one_equals_ld() {
        let poles = [
            Complex::new(-1.0, 0.0),
            Complex::new(-5.0, 0.0),
            Complex::new(-10.0, 0.0),
        ];
        let mut ld = Differentiator::<3>::linear(&poles, 0.01).unwrap();
        let mut nd = Differentiator::<3>::nonlinear(&poles, 0.01, 1.0, 0.1).unwrap();
        ld.reset(0.0);
        nd.reset(0.0);
        for k in 0..500 {
            let yd = if k > 10 { 0.785 } else { 0.0 };
            ld.step(yd);
            nd.step(yd);
            assert!((ld.output() - nd.output()).norm() < 1e-6);
        }
    }

    #[test]
    fn fal_is_continuous_at_delta() {
        for alpha in [0.5, 1.0, 1.5] {
            let d = 0.2;
            assert!((fal(d, alpha, d) - fal(d + 1e-12, alpha, d)).abs() < 1e-9);
            assert!((fal(-d, alpha, d) - fal(-d - 1e-12, alpha, d)).abs() < 1e-9);
        }
    }
}
