//! Hybrid position/velocity observer: strap-down propagation of the IMU's NED acceleration at
//! the IMU rate, and a Kalman correction whenever a GPS sample arrives, for random
//! inter-sample times. Per axis the state is [p, v, b, c] (b: NED acceleration bias; c: the
//! offset of the axis's relative reference, the barometer's bias on z; unused, and exactly
//! zero with zero variance, on x and y and without a barometer).
//!
//! Barometer: a scalar correction of z with H = [1, 0, 0, 1] (it reads p + c) at the time of
//! the newest state; its own latency (a conversion, milliseconds) is below one IMU period. A
//! consumer GPS's vertical error is a slow Gauss–Markov process: fused as white noise of its
//! total σ it would drag the barometer's relative altitude along with it, so with a barometer
//! the vertical fix is weighted as what it is over a flight (`gps_position_std_aided`).
//!
//! Latency: a GPS sample is compared with the estimate at its time of validity, taken from a
//! ring buffer of past states; the correction is then carried forward to now through the
//! (exact) transition of the [p, v, b] chain, and into the buffered states after the stamp.
//!
//! Continuity: the internal state jumps at a correction, but the *output* is the state minus a
//! pending correction that decays with a time constant and a rate limit, so the estimate the
//! controller sees moves smoothly.

use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector3, Vector4};

#[derive(Debug, Clone, Copy, Default)]
struct Entry {
    t: f64,
    x: [Vector4<f64>; 3],
    p: [Matrix4<f64>; 3],
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverTuning {
    pub accel_noise_density: f64,
    pub accel_bias_walk: f64,
    /// Per axis (x, y, z): horizontal, horizontal, vertical.
    pub gps_position_std: [f64; 3],
    pub gps_velocity_std: f64,
    pub gate_sigma: f64,
    pub spread_tau: f64,
    pub max_position_rate: f64,
    pub max_velocity_rate: f64,
    pub latency_compensation: bool,
    /// The barometer, when one is fused.
    pub baro: Option<BaroTuning>,
}

/// What the observer assumes of the barometer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroTuning {
    /// White altitude noise (m, 1σ).
    pub noise_std: f64,
    /// Random walk of its bias (m/√s).
    pub bias_walk: f64,
    /// Samples it is zeroed on (their mean offset from the altitude estimate).
    pub zeroing_samples: u32,
    /// The GPS vertical position noise to assume while the barometer is fresh (m, 1σ).
    pub gps_position_std_aided: f64,
}

/// Outcome of offering a GPS sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GpsVerdict {
    Accepted,
    /// Innovation beyond the gate on some axis (normalized value).
    Gated(f64),
    /// Older than the buffered history.
    TooOld,
}

/// Outcome of offering a barometer sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BaroVerdict {
    Accepted,
    /// Innovation beyond the gate (normalized value).
    Gated(f64),
    /// No barometer in the tuning.
    NotConfigured,
}

/// History length: 1 s at 100 Hz, 0.5 s at 1 kHz... sized for ≥ 250 ms of latency at 1 kHz.
pub const HISTORY: usize = 512;

#[derive(Debug, Clone)]
pub struct HybridObserver {
    tune: ObserverTuning,
    t: f64,
    x: [Vector4<f64>; 3],
    p: [Matrix4<f64>; 3],
    history: Vec<Entry>,
    head: usize,
    len: usize,
    pending_p: Vector3<f64>,
    pending_v: Vector3<f64>,
    last_accel: Vector3<f64>,
    /// Stamp of the last accepted GPS sample.
    pub last_fix: Option<f64>,
    /// Position innovation of the last accepted sample (m).
    pub last_innovation: Vector3<f64>,
    pub accepted: u64,
    /// Barometer samples accepted, and the stamp of the newest.
    pub baro_accepted: u64,
    pub last_baro: Option<f64>,
    /// Whether GPS fixes are weighted as aided by the barometer (it is fresh).
    aided: bool,
}

/// Index of the offset state c in an axis's state.
const C: usize = 3;

fn transition(h: f64) -> Matrix4<f64> {
    Matrix4::new(
        1.0,
        h,
        -0.5 * h * h,
        0.0,
        0.0,
        1.0,
        -h,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

/// The process noise of an IMU outage of `g` s with an unseen acceleration of variance `a2`.
fn outage_noise(g: f64, a2: f64) -> Matrix4<f64> {
    let g = g.max(0.0);
    let mut q = Matrix4::zeros();
    q[(0, 0)] = g.powi(4) / 4.0;
    q[(0, 1)] = g.powi(3) / 2.0;
    q[(1, 0)] = g.powi(3) / 2.0;
    q[(1, 1)] = g * g;
    q * a2
}

impl HybridObserver {
    /// Starts at rest at `position` (a pre-flight fix) with the given initial uncertainty.
    pub fn new(tune: ObserverTuning, t0: f64, position: &Vector3<f64>) -> Self {
        // c is set when the barometer is zeroed (its first sample).
        let p0 = |i: usize| {
            Matrix4::from_diagonal(&Vector4::new(
                tune.gps_position_std[i].powi(2),
                0.05f64.powi(2),
                0.1f64.powi(2),
                0.0,
            ))
        };
        let x = [0, 1, 2].map(|i| Vector4::new(position[i], 0.0, 0.0, 0.0));
        let mut s = Self {
            tune,
            t: t0,
            x,
            p: [p0(0), p0(1), p0(2)],
            history: vec![Entry::default(); HISTORY],
            head: 0,
            len: 0,
            pending_p: Vector3::zeros(),
            pending_v: Vector3::zeros(),
            last_accel: Vector3::zeros(),
            last_fix: None,
            last_innovation: Vector3::zeros(),
            accepted: 0,
            baro_accepted: 0,
            last_baro: None,
            aided: false,
        };
        s.remember();
        s
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    /// Output position and velocity (internal state minus the pending correction).
    pub fn position(&self) -> Vector3<f64> {
        Vector3::new(self.x[0][0], self.x[1][0], self.x[2][0]) - self.pending_p
    }

    pub fn velocity(&self) -> Vector3<f64> {
        Vector3::new(self.x[0][1], self.x[1][1], self.x[2][1]) - self.pending_v
    }

    pub fn bias(&self) -> Vector3<f64> {
        Vector3::new(self.x[0][2], self.x[1][2], self.x[2][2])
    }

    /// Bias-corrected NED acceleration of the last propagation.
    pub fn acceleration(&self) -> Vector3<f64> {
        self.last_accel - self.bias()
    }

    /// The barometer's estimated bias (m, on the down axis: it reads p + c).
    pub fn baro_offset(&self) -> f64 {
        self.x[2][C]
    }

    /// Position standard deviation per axis (m).
    pub fn position_std(&self) -> Vector3<f64> {
        Vector3::new(self.p[0][(0, 0)], self.p[1][(0, 0)], self.p[2][(0, 0)]).map(f64::sqrt)
    }

    /// Moves part of the bias estimate elsewhere (the attitude filter took it over as tilt),
    /// keeping the modelled acceleration unchanged.
    pub fn shift_bias(&mut self, delta: &Vector3<f64>) {
        for i in 0..3 {
            self.x[i][2] += delta[i];
        }
    }

    fn remember(&mut self) {
        let idx = (self.head + self.len) % HISTORY;
        self.history[idx] = Entry {
            t: self.t,
            x: self.x,
            p: self.p,
        };
        if self.len < HISTORY {
            self.len += 1;
        } else {
            self.head = (self.head + 1) % HISTORY;
        }
    }

    /// Widens the position/velocity uncertainty after an IMU outage of `gap` seconds during
    /// which the vehicle may have had an unseen acceleration of `accel_std` (1σ, constant over
    /// the gap): Q = a²·[[g⁴/4, g³/2], [g³/2, g²]]. Without it the first fixes after the outage
    /// fail the innovation gate and the estimate never comes back.
    ///
    /// The buffered states from inside the gap are widened too (by the time since its start):
    /// a latency-compensated fix is judged against the state at its stamp.
    pub fn widen(&mut self, gap: f64, accel_std: f64) {
        let a2 = accel_std * accel_std;
        let q = |g: f64| outage_noise(g, a2);
        let start = self.t - gap.max(0.0);
        let now = q(gap);
        for i in 0..3 {
            self.p[i] += now;
            // What the vehicle did unseen also shows after the outage as unexplained
            // acceleration (the attitude bridged on held gyro samples is off): the bias state
            // must be free to take it, and the attitude filter then moves it into tilt.
            self.p[i][(2, 2)] += a2;
        }
        for k in 0..self.len {
            let e = &mut self.history[(self.head + k) % HISTORY];
            if e.t > start {
                let w = q(e.t - start);
                for i in 0..3 {
                    e.p[i] += w;
                }
            }
        }
    }

    /// Starts over at a fix (time `t`) after a long outage: position and velocity from it with
    /// the fix's own uncertainty, the learned bias and its uncertainty kept (a property of the
    /// sensor, not of the flight), the history and pending corrections dropped. Allocates
    /// nothing.
    pub fn restart(&mut self, t: f64, position: &Vector3<f64>, velocity: &Vector3<f64>) {
        self.t = t;
        for i in 0..3 {
            let (pbb, pcc) = (self.p[i][(2, 2)], self.p[i][(C, C)]);
            self.x[i] = Vector4::new(position[i], velocity[i], self.x[i][2], self.x[i][C]);
            self.p[i] = Matrix4::from_diagonal(&Vector4::new(
                self.gps_position_std(i).powi(2),
                self.tune.gps_velocity_std.powi(2),
                pbb,
                pcc,
            ));
        }
        self.head = 0;
        self.len = 0;
        self.pending_p = Vector3::zeros();
        self.pending_v = Vector3::zeros();
        self.last_fix = Some(t);
        self.last_innovation = Vector3::zeros();
        self.accepted += 1;
        self.remember();
    }

    /// The GPS position noise assumed on axis `i` now.
    fn gps_position_std(&self, i: usize) -> f64 {
        match (i, self.tune.baro) {
            (2, Some(b)) if self.aided => b.gps_position_std_aided,
            _ => self.tune.gps_position_std[i],
        }
    }

    /// Whether GPS fixes are weighted as aided by a fresh barometer (the caller judges
    /// freshness: a lost barometer leaves the vertical to the GPS alone).
    pub fn set_baro_aiding(&mut self, aided: bool) {
        self.aided = aided && self.tune.baro.is_some();
    }

    /// Offers a barometer altitude (m, up) valid at `stamp`; applied to the newest state.
    ///
    /// The first `zeroing_samples` zero the barometer against the estimated altitude (the
    /// take-off point, as a flight stack zeroes its barometer on the ground): their mean
    /// offset is its bias, known to its noise over their number, and from then on it measures
    /// altitude relative to there. Taking the offset as an unknown state instead would let
    /// its first sample split the power-up bias (metres) between the offset and the altitude
    /// by their prior variances.
    pub fn correct_baro(&mut self, stamp: f64, altitude: f64) -> BaroVerdict {
        let Some(b) = self.tune.baro else {
            return BaroVerdict::NotConfigured;
        };
        if !altitude.is_finite() {
            return BaroVerdict::Gated(f64::INFINITY);
        }
        let zeroing = u64::from(b.zeroing_samples.max(1));
        if self.baro_accepted < zeroing {
            // Running mean of the offset −altitude − p̂ (the estimate's own motion removed).
            let n = self.baro_accepted as f64;
            let offset = -altitude - self.position()[2];
            self.x[2][C] = (self.x[2][C] * n + offset) / (n + 1.0);
            for k in 0..4 {
                self.p[2][(C, k)] = 0.0;
                self.p[2][(k, C)] = 0.0;
            }
            self.p[2][(C, C)] = b.noise_std.powi(2) / (n + 1.0);
            self.keep_newest();
            self.baro_accepted += 1;
            // Aiding starts once it is zeroed.
            self.last_baro = (self.baro_accepted == zeroing).then_some(stamp);
            return BaroVerdict::Accepted;
        }
        let (x, p) = (self.x[2], self.p[2]);
        // It reads the down position plus its bias: −altitude = p + c.
        let y = -altitude - (x[0] + x[C]);
        let s = p[(0, 0)] + p[(0, C)] + p[(C, 0)] + p[(C, C)] + b.noise_std.powi(2);
        if s.is_nan() || s <= 0.0 {
            return BaroVerdict::Gated(f64::INFINITY);
        }
        let z = y.abs() / s.sqrt();
        if z > self.tune.gate_sigma {
            return BaroVerdict::Gated(z);
        }
        let ph = p.column(0) + p.column(C);
        let k = ph / s;
        let dx = k * y;
        self.x[2] += dx;
        self.p[2] -= k * ph.transpose();
        self.p[2] = (self.p[2] + self.p[2].transpose()) * 0.5;
        self.pending_p[2] += dx[0];
        self.pending_v[2] += dx[1];
        self.keep_newest();
        self.baro_accepted += 1;
        self.last_baro = Some(stamp);
        BaroVerdict::Accepted
    }

    /// The newest buffered state is the current one: keep it so after a correction at the
    /// current time (a later latency-compensated fix is judged against it).
    fn keep_newest(&mut self) {
        if self.len > 0 {
            let idx = (self.head + self.len - 1) % HISTORY;
            if self.history[idx].t == self.t {
                self.history[idx].x = self.x;
                self.history[idx].p = self.p;
            }
        }
    }

    /// Oldest stamp a GPS sample may carry.
    pub fn oldest(&self) -> f64 {
        if self.len == 0 {
            self.t
        } else {
            self.history[self.head].t
        }
    }

    /// Strap-down step to `t` with the measured NED acceleration R̂ f_b + g e3 (bias included).
    pub fn propagate(&mut self, t: f64, accel_ned: &Vector3<f64>) {
        let h = (t - self.t).max(0.0);
        self.t = t;
        self.last_accel = *accel_ned;
        let f = transition(h);
        let g = Vector4::new(0.5 * h * h, h, 0.0, 0.0);
        let n2 = self.tune.accel_noise_density.powi(2);
        let mut q = Matrix4::zeros();
        q[(0, 0)] = h * h * h / 3.0 * n2;
        q[(0, 1)] = h * h / 2.0 * n2;
        q[(1, 0)] = h * h / 2.0 * n2;
        q[(1, 1)] = h * n2;
        q[(2, 2)] = self.tune.accel_bias_walk.powi(2) * h;
        let qc = self.tune.baro.map_or(0.0, |b| b.bias_walk.powi(2) * h);
        for i in 0..3 {
            self.x[i] = f * self.x[i] + g * accel_ned[i];
            self.p[i] = f * self.p[i] * f.transpose() + q;
            if i == 2 {
                self.p[i][(C, C)] += qc;
            }
        }
        self.spread(h);
        self.remember();
    }

    fn spread(&mut self, h: f64) {
        let beta = (-h / self.tune.spread_tau).exp();
        let step = |pending: &mut Vector3<f64>, max_rate: f64| {
            for v in pending.iter_mut() {
                let d = (*v * (1.0 - beta)).clamp(-max_rate * h, max_rate * h);
                *v -= d;
            }
        };
        step(&mut self.pending_p, self.tune.max_position_rate);
        step(&mut self.pending_v, self.tune.max_velocity_rate);
    }

    /// Index of the newest buffered state at or before `t`.
    fn find(&self, t: f64) -> Option<usize> {
        (0..self.len)
            .rev()
            .map(|k| (self.head + k) % HISTORY)
            .find(|&i| self.history[i].t <= t + 1e-9)
    }

    /// Offers a GPS fix valid at `stamp` (s) with position and velocity.
    pub fn correct(
        &mut self,
        stamp: f64,
        position: &Vector3<f64>,
        velocity: &Vector3<f64>,
    ) -> GpsVerdict {
        let (tv, base) = if self.tune.latency_compensation {
            match self.find(stamp) {
                Some(i) => (stamp, self.history[i]),
                None => return GpsVerdict::TooOld,
            }
        } else {
            (
                self.t,
                Entry {
                    t: self.t,
                    x: self.x,
                    p: self.p,
                },
            )
        };
        // Bring the buffered state from its own time to the stamp (less than one IMU step).
        let gap = (tv - base.t).max(0.0);
        let fg = transition(gap);
        let r = |i: usize| {
            Matrix2::from_diagonal(&Vector2::new(
                self.gps_position_std(i).powi(2),
                self.tune.gps_velocity_std.powi(2),
            ))
        };
        let mut gains = [Matrix4x2::zeros(); 3];
        let mut innov = [Vector2::zeros(); 3];
        let mut worst = 0.0f64;
        let mut pv = [Matrix4::zeros(); 3];
        for i in 0..3 {
            let x = fg * base.x[i];
            let p = fg * base.p[i] * fg.transpose();
            let y = Vector2::new(position[i] - x[0], velocity[i] - x[1]);
            let s = p.fixed_view::<2, 2>(0, 0).into_owned() + r(i);
            worst = worst
                .max(y[0].abs() / s[(0, 0)].sqrt())
                .max(y[1].abs() / s[(1, 1)].sqrt());
            let Some(s_inv) = s.try_inverse() else {
                return GpsVerdict::Gated(f64::INFINITY);
            };
            gains[i] = p.fixed_view::<4, 2>(0, 0).into_owned() * s_inv;
            innov[i] = y;
            pv[i] = p;
        }
        if worst > self.tune.gate_sigma {
            return GpsVerdict::Gated(worst);
        }
        for i in 0..3 {
            let k = gains[i];
            let dx = k * innov[i];
            // K H P: H picks the first two rows of P.
            let khp = k * Matrix2x4::from(pv[i].fixed_view::<2, 4>(0, 0));
            // From the stamp to the newest state; backwards (the exact inverse transition)
            // when the fix is newer than it (it arrived before the IMU sample of its instant):
            // applying the stamp's update unmapped to the older, smaller covariance drove P
            // negative once P was wide (after an outage).
            let now = transition(self.t - tv);
            let dx_now = now * dx;
            self.x[i] += dx_now;
            self.p[i] -= now * khp * now.transpose();
            self.p[i] = (self.p[i] + self.p[i].transpose()) * 0.5;
            self.pending_p[i] += dx_now[0];
            self.pending_v[i] += dx_now[1];
            // Newest first; stop at the stamp: older states are untouched by this fix.
            for k2 in (0..self.len).rev() {
                let e = &mut self.history[(self.head + k2) % HISTORY];
                if e.t <= tv {
                    break;
                }
                let f = transition(e.t - tv);
                e.x[i] += f * dx;
                e.p[i] -= f * khp * f.transpose();
            }
        }
        self.last_innovation = Vector3::new(innov[0][0], innov[1][0], innov[2][0]);
        self.last_fix = Some(stamp);
        self.accepted += 1;
        GpsVerdict::Accepted
    }
}

/// Buffered states a checkpoint keeps (the newest): enough for the GPS latency at an IMU rate
/// of 100 Hz (0.32 s against 0.11 s of latency and 0.03 s of jitter). A fix older than what
/// was kept is refused as too old for a moment after a resume.
pub const HISTORY_SAVED: usize = 32;

impl Snapshotable for HybridObserver {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.f64(&mut self.t);
        for i in 0..3 {
            s.matrix(&mut self.x[i]);
            s.matrix(&mut self.p[i]);
        }
        let mut n = self.len.min(HISTORY_SAVED);
        s.usize(&mut n, HISTORY_SAVED + 1);
        if s.is_loading() {
            self.head = 0;
            self.len = n;
        }
        let first = (self.head + self.len - n) % HISTORY;
        for k in 0..n {
            let e = &mut self.history[(first + k) % HISTORY];
            s.f64(&mut e.t);
            for i in 0..3 {
                s.matrix(&mut e.x[i]);
                s.matrix(&mut e.p[i]);
            }
        }
        s.matrix(&mut self.pending_p);
        s.matrix(&mut self.pending_v);
        s.matrix(&mut self.last_accel);
        s.opt_f64(&mut self.last_fix);
        s.matrix(&mut self.last_innovation);
        s.u64(&mut self.accepted);
        s.u64(&mut self.baro_accepted);
        s.opt_f64(&mut self.last_baro);
        s.bool(&mut self.aided);
        if (0..3).any(|i| (0..4).any(|k| self.p[i][(k, k)] < 0.0)) {
            s.refuse("observer covariance (a negative variance)");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tune() -> ObserverTuning {
        ObserverTuning {
            accel_noise_density: 0.02,
            accel_bias_walk: 0.005,
            gps_position_std: [0.02; 3],
            gps_velocity_std: 0.02,
            gate_sigma: 6.0,
            spread_tau: 0.05,
            max_position_rate: 0.3,
            max_velocity_rate: 3.0,
            latency_compensation: true,
            baro: None,
        }
    }

    #[test]
    fn learns_an_acceleration_bias_from_gps() {
        // Truly at rest, the accelerometer reads +0.1 m/s² on x: GPS must reveal the bias.
        let mut o = HybridObserver::new(tune(), 0.0, &Vector3::zeros());
        let a = Vector3::new(0.1, 0.0, 0.0);
        for k in 1..=3000 {
            let t = k as f64 * 0.01;
            o.propagate(t, &a);
            if k % 10 == 0 {
                o.correct(t, &Vector3::zeros(), &Vector3::zeros());
            }
        }
        assert!((o.bias()[0] - 0.1).abs() < 0.01, "{}", o.bias());
        assert!(o.position().norm() < 0.01);
    }

    #[test]
    fn output_is_continuous_at_a_correction() {
        let mut o = HybridObserver::new(tune(), 0.0, &Vector3::zeros());
        o.propagate(0.01, &Vector3::zeros());
        let before = o.position();
        assert_eq!(
            o.correct(0.01, &Vector3::new(0.03, 0.0, 0.0), &Vector3::zeros()),
            GpsVerdict::Accepted
        );
        assert!((o.position() - before).norm() < 1e-12);
        o.propagate(0.02, &Vector3::zeros());
        assert!(o.position()[0] > before[0]);
    }
}

#[cfg(test)]
mod widen_tests {
    use super::*;

    fn tune() -> ObserverTuning {
        ObserverTuning {
            accel_noise_density: 0.02,
            accel_bias_walk: 0.005,
            gps_position_std: [0.0075; 3],
            gps_velocity_std: 0.02,
            gate_sigma: 6.0,
            spread_tau: 0.1,
            max_position_rate: 0.2,
            max_velocity_rate: 3.0,
            latency_compensation: true,
            baro: None,
        }
    }

    #[test]
    fn widening_keeps_the_covariance_positive_definite() {
        let mut o = HybridObserver::new(tune(), 0.0, &Vector3::zeros());
        for k in 1..=300 {
            o.propagate(k as f64 * 0.01, &Vector3::zeros());
            if k % 10 == 0 {
                o.correct(k as f64 * 0.01, &Vector3::zeros(), &Vector3::zeros());
            }
        }
        o.widen(0.51, 3.0);
        for k in 301..=330 {
            o.propagate(k as f64 * 0.01, &Vector3::zeros());
            if k == 310 {
                // The first fix, well off the bridged estimate: accepted (the gate opened), and
                // the update keeps P positive definite.
                let v = o.correct(
                    3.1,
                    &Vector3::new(0.3, 0.0, 0.0),
                    &Vector3::new(0.8, 0.0, 0.0),
                );
                assert_eq!(v, GpsVerdict::Accepted);
            }
            for i in 0..3 {
                let p = o.p[i];
                assert!(p[(0, 0)] > 0.0 && p[(1, 1)] > 0.0, "k {k}: {p}");
                assert!(p.determinant() > -1e-12, "k {k}: {p}");
            }
        }
    }
}
