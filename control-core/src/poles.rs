//! Pole placement helpers: monic characteristic polynomials from pole lists, so every gain in
//! the stack comes from the scenario's poles and none is typed in by hand.

use nalgebra::{Complex, DMatrix};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One pole as written in a scenario: a real number, or `[re, im]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Pole {
    Real(f64),
    Complex([f64; 2]),
}

impl Pole {
    pub fn to_complex(self) -> Complex<f64> {
        match self {
            Pole::Real(re) => Complex::new(re, 0.0),
            Pole::Complex([re, im]) => Complex::new(re, im),
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum PoleError {
    #[error("expected {expected} poles, got {got}")]
    WrongCount { expected: usize, got: usize },
    #[error("pole {re}{im:+}i is not in the open left half plane (allowed: real part < 0)")]
    NotStable { re: f64, im: f64 },
    #[error("pole {re}{im:+}i has no complex-conjugate partner in the list")]
    NoConjugate { re: f64, im: f64 },
    #[error("pole is not finite")]
    NotFinite,
}

/// Checks a continuous-time pole list: finite, `expected` entries, Re < 0, conjugates paired.
pub fn validate(poles: &[Pole], expected: usize) -> Result<Vec<Complex<f64>>, PoleError> {
    if poles.len() != expected {
        return Err(PoleError::WrongCount {
            expected,
            got: poles.len(),
        });
    }
    let c: Vec<Complex<f64>> = poles.iter().map(|p| p.to_complex()).collect();
    for z in &c {
        if !z.re.is_finite() || !z.im.is_finite() {
            return Err(PoleError::NotFinite);
        }
        if z.re >= 0.0 {
            return Err(PoleError::NotStable { re: z.re, im: z.im });
        }
    }
    check_conjugates(&c)?;
    Ok(c)
}

fn check_conjugates(c: &[Complex<f64>]) -> Result<(), PoleError> {
    let mut used = vec![false; c.len()];
    for i in 0..c.len() {
        if c[i].im == 0.0 || used[i] {
            continue;
        }
        let tol = 1e-9 * c[i].norm().max(1.0);
        let partner =
            (0..c.len()).find(|&j| j != i && !used[j] && (c[j] - c[i].conj()).norm() <= tol);
        match partner {
            Some(j) => {
                used[i] = true;
                used[j] = true;
            }
            None => {
                return Err(PoleError::NoConjugate {
                    re: c[i].re,
                    im: c[i].im,
                })
            }
        }
    }
    Ok(())
}

/// Coefficients of the monic polynomial ∏(s − λk), lowest power first and without the leading
/// 1: `[a0, a1, …, a_{n−1}]` for `s^n + a_{n−1} s^{n−1} + … + a0`. Conjugate pairs make the
/// imaginary parts cancel; they are dropped.
pub fn char_poly(poles: &[Complex<f64>]) -> Vec<f64> {
    let mut c = vec![Complex::new(1.0, 0.0)];
    for &p in poles {
        let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (k, &ck) in c.iter().enumerate() {
            next[k + 1] += ck;
            next[k] -= ck * p;
        }
        c = next;
    }
    c.pop();
    c.into_iter().map(|z| z.re).collect()
}

/// Companion matrix of `s^n + a_{n−1}s^{n−1} + … + a0` (last row −a), whose eigenvalues are the
/// polynomial's roots. Used to check placements.
pub fn companion(a: &[f64]) -> DMatrix<f64> {
    let n = a.len();
    let mut m = DMatrix::zeros(n, n);
    for i in 0..n.saturating_sub(1) {
        m[(i, i + 1)] = 1.0;
    }
    for (j, &aj) in a.iter().enumerate() {
        m[(n - 1, j)] = -aj;
    }
    m
}

/// Eigenvalues of a real square matrix, as complex numbers. The matrix is balanced first
/// (Parlett–Reinsch diagonal similarity): observer matrices mix entries from 1 to 1e10, and
/// the unbalanced QR iteration loses four or five digits on them.
pub fn eigenvalues(m: &DMatrix<f64>) -> Vec<Complex<f64>> {
    balance(m).complex_eigenvalues().iter().copied().collect()
}

/// Parlett–Reinsch balancing with powers of two (exact in floating point): returns D⁻¹ M D
/// with row and column norms of comparable size. Same eigenvalues, better conditioned.
pub fn balance(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    let mut a = m.clone();
    let mut converged = false;
    let mut sweeps = 0;
    while !converged && sweeps < 100 {
        converged = true;
        sweeps += 1;
        for i in 0..n {
            let c: f64 = (0..n).filter(|&j| j != i).map(|j| a[(j, i)].abs()).sum();
            let r: f64 = (0..n).filter(|&j| j != i).map(|j| a[(i, j)].abs()).sum();
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let mut f = 1.0;
            let (mut cc, mut rr) = (c, r);
            while cc < rr / 2.0 {
                cc *= 2.0;
                rr /= 2.0;
                f *= 2.0;
            }
            while cc >= rr * 2.0 {
                cc /= 2.0;
                rr *= 2.0;
                f /= 2.0;
            }
            if (cc + rr) < 0.95 * (c + r) {
                converged = false;
                for j in 0..n {
                    a[(i, j)] /= f;
                    a[(j, i)] *= f;
                }
            }
        }
    }
    a
}

/// Largest relative distance from each requested pole to the nearest computed eigenvalue
/// (and back), for tests and self-checks.
pub fn max_relative_mismatch(requested: &[Complex<f64>], got: &[Complex<f64>]) -> f64 {
    let one_way = |a: &[Complex<f64>], b: &[Complex<f64>]| {
        a.iter()
            .map(|x| {
                b.iter()
                    .map(|y| (x - y).norm() / x.norm().max(1e-300))
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max)
    };
    if requested.len() != got.len() {
        return f64::INFINITY;
    }
    one_way(requested, got).max(one_way(got, requested))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_real_pole() {
        let c = char_poly(&[Complex::new(-2.5, 0.0); 4]);
        assert_eq!(c, vec![39.0625, 62.5, 37.5, 10.0]);
    }

    #[test]
    fn complex_pair_gives_real_coefficients() {
        let c = char_poly(&[Complex::new(-1.0, 2.0), Complex::new(-1.0, -2.0)]);
        assert!((c[0] - 5.0).abs() < 1e-15 && (c[1] - 2.0).abs() < 1e-15);
    }

    #[test]
    fn rejects_unstable_and_unpaired() {
        assert!(matches!(
            validate(&[Pole::Real(1.0)], 1),
            Err(PoleError::NotStable { .. })
        ));
        assert!(matches!(
            validate(&[Pole::Complex([-1.0, 1.0]), Pole::Real(-1.0)], 2),
            Err(PoleError::NoConjugate { .. })
        ));
        assert!(matches!(
            validate(&[Pole::Real(-1.0)], 2),
            Err(PoleError::WrongCount { .. })
        ));
    }
}
