//! The `Controller` trait and the feedback-linearizing core shared by both laws: reference
//! shaping, the auxiliary control ν of eq. (22), the Δ-solve of eq. (9)/(11), the dynamic
//! extension and the motor allocation. The laws differ only in where y, y', … and b come from.

use crate::config::{ConfigError, Design};
use crate::extension::ThrustExtension;
use crate::model::{self, VehicleParams};
use crate::reference::{ReferenceShaper, ShapedReference};
use crate::snapshot::{Snapshot, Snapshotable};
use nalgebra::{Vector3, Vector4};

/// What the controller knows of the vehicle at a sample. In lockstep mode this is the sampled
/// (optionally noisy) true state; with sensors it is the estimator's output. ADRC reads only
/// the position and the attitude; FL reads everything.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// NED position (m).
    pub position: Vector3<f64>,
    /// NED velocity (m/s).
    pub velocity: Vector3<f64>,
    /// Roll, pitch, yaw (rad).
    pub euler: Vector3<f64>,
    /// Body rates p, q, r (rad/s).
    pub rates: Vector3<f64>,
    /// NED acceleration (m/s²): R·f_b + g e3 from the accelerometer's specific force.
    pub acceleration: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    pub measurement: Measurement,
    /// Raw set-point (x_d, y_d, z_d, ψ_d), before the differentiators.
    pub setpoint: Vector4<f64>,
    /// The measurement was taken at this step's instant. False when none came for it (a
    /// sample lost or late on a link) and the last one is held: observers then predict without
    /// correcting, since a held sample read as new tells a high-gain observer the vehicle
    /// stopped for a period (seen: ADRC's b̂ at 2·10⁵ and 582 N commanded after one lost sample).
    pub sampled: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Commanded rotor forces f1..f4 (N), not clipped: the plant clips, as physics does.
    pub rotor_forces: [f64; 4],
    /// (u1, u2, u3, u4) = (ζ, τ2, τ3, τ4).
    pub u: Vector4<f64>,
    pub tau: Vector4<f64>,
    pub nu: Vector4<f64>,
    /// Disturbance vector used by the law: ESO estimate (ADRC) or nominal b(x) (FL).
    pub b_used: Vector4<f64>,
    /// The shaped reference of this sample.
    pub reference: ShapedReference,
    pub zeta: f64,
    pub xi: f64,
    /// Whether any commanded rotor force is outside [0, f_max].
    pub saturated: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    Adrc,
    Fl,
    /// PX4-style cascade (position P → velocity PID → attitude P → rate PID).
    Cascade,
    /// Incremental nonlinear dynamic inversion (Smeur et al. 2016, Tal & Karaman 2018).
    Indi,
}

impl ControllerKind {
    /// Every kind, in the order reports list them.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Adrc,
        ControllerKind::Fl,
        ControllerKind::Cascade,
        ControllerKind::Indi,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Adrc => "adrc",
            ControllerKind::Fl => "fl",
            ControllerKind::Cascade => "cascade",
            ControllerKind::Indi => "indi",
        }
    }

    /// The kind named `name` (as [`ControllerKind::name`] spells it).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The law of this kind for `design`: the one place a kind becomes a controller (add a
    /// new law here).
    pub fn build(self, design: &Design) -> Result<Box<dyn Controller>, ConfigError> {
        Ok(match self {
            ControllerKind::Adrc => Box::new(crate::AdrcController::new(design)?),
            ControllerKind::Fl => Box::new(crate::FlController::new(design)?),
            ControllerKind::Cascade => Box::new(crate::CascadeController::new(design)?),
            ControllerKind::Indi => Box::new(crate::IndiController::new(design)?),
        })
    }
}

pub trait Controller {
    fn kind(&self) -> ControllerKind;
    /// Puts every internal state at the hover equilibrium on `setpoint` (ζ = m g).
    fn reset(&mut self, measurement: &Measurement, setpoint: &Vector4<f64>);
    /// Restarts in flight from `measurement` without a bump: references and observers start
    /// on the measured output *and its rates*, so the law does not first brake the vehicle to
    /// rest (or fight a velocity its observers do not know). Allocation-free.
    fn restart_in_flight(&mut self, measurement: &Measurement);
    /// One control sample. Allocation-free.
    fn step(&mut self, input: &ControlInput) -> ControlOutput;
    /// Visits the law's dynamic state (observers, shapers, integrators, the dynamic
    /// extension): the controller task's checkpoint. Allocation-free.
    fn snapshot(&mut self, s: &mut Snapshot);
}

/// ψ̇ from the body rates (ZYX Euler kinematics), 0 at the pitch singularity.
pub fn yaw_rate(euler: &Vector3<f64>, rates: &Vector3<f64>) -> f64 {
    let (sphi, cphi) = euler[0].sin_cos();
    let ctheta = euler[1].cos();
    if ctheta.abs() < 1e-6 {
        return 0.0;
    }
    (rates[1] * sphi + rates[2] * cphi) / ctheta
}

/// Output derivatives of one sample for the four chains: position (y, y', y'', y''') per axis,
/// yaw (ψ, ψ').
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputDerivatives {
    pub position: [[f64; 4]; 3],
    pub yaw: [f64; 2],
}

/// Largest |roll|, |pitch| used in the Δ-solve: Δ is singular at cφ = 0 and undefined at
/// cθ = 0, so the solve never gets closer than this.
const TILT_LIMIT: f64 = 1.4;

impl Snapshotable for FlCore {
    fn snapshot(&mut self, s: &mut Snapshot) {
        self.shaper.snapshot(s);
        self.thrust.snapshot(s);
    }
}

#[derive(Debug, Clone)]
pub struct FlCore {
    pub design: Design,
    pub shaper: ReferenceShaper,
    pub thrust: ThrustExtension,
}

impl FlCore {
    pub fn new(design: &Design) -> Result<Self, ConfigError> {
        let p = design.params;
        Ok(Self {
            shaper: ReferenceShaper::new(design)?,
            thrust: ThrustExtension::new(
                p.hover_thrust(),
                0.05 * p.hover_thrust(),
                4.0 * p.f_max,
                design.period,
            ),
            design: design.clone(),
        })
    }

    pub fn params(&self) -> &VehicleParams {
        &self.design.params
    }

    pub fn reset(&mut self, setpoint: &Vector4<f64>) {
        self.shaper.reset(setpoint);
        self.thrust.reset(self.design.params.hover_thrust());
    }

    /// Bumpless restart: the references start on the measured output, moving with it.
    pub fn restart_from(&mut self, m: &Measurement) {
        self.shaper.reset_on(m);
        self.thrust.reset(self.design.params.hover_thrust());
    }

    /// The attitude the Δ-solve uses: the measured one, with roll and pitch kept off the
    /// singularity.
    pub fn solve_attitude(euler: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            euler[0].clamp(-TILT_LIMIT, TILT_LIMIT),
            euler[1].clamp(-TILT_LIMIT, TILT_LIMIT),
            euler[2],
        )
    }

    /// ν of eq. (22), τ = Δ⁻¹(ν − b), allocation, and the advance of ζ, ξ and the shapers.
    pub fn apply(
        &mut self,
        y: &OutputDerivatives,
        b: &Vector4<f64>,
        euler: &Vector3<f64>,
        setpoint: &Vector4<f64>,
    ) -> ControlOutput {
        let r = self.shaper.output();
        let gp = self.design.position_gamma;
        let gy = self.design.yaw_gamma;
        let mut nu = Vector4::zeros();
        for i in 0..3 {
            let chi = &r.position[i];
            let mut v = chi[4];
            for j in 0..4 {
                v -= gp[j] * (y.position[i][j] - chi[j]);
            }
            nu[i] = v;
        }
        nu[3] =
            r.yaw[2] - gy[0] * (wrap_angle(y.yaw[0] - r.yaw[0])) - gy[1] * (y.yaw[1] - r.yaw[1]);
        let zeta = self.thrust.zeta;
        let xi = self.thrust.xi;
        let att = Self::solve_attitude(euler);
        let tau = model::solve_delta(&self.design.params, &att, zeta, &(nu - b));
        let u = Vector4::new(zeta, tau[1], tau[2], tau[3]);
        let rotor_forces = model::allocate(&self.design.params, &u);
        let f_max = self.design.params.f_max;
        let saturated = rotor_forces.iter().any(|&f| !(0.0..=f_max).contains(&f));
        self.thrust.step(tau[0]);
        self.shaper.step(setpoint);
        ControlOutput {
            rotor_forces,
            u,
            tau,
            nu,
            b_used: *b,
            reference: r,
            zeta,
            xi,
            saturated,
        }
    }
}

/// Wraps an angle difference to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut w = a % two_pi;
    if w > std::f64::consts::PI {
        w -= two_pi;
    } else if w <= -std::f64::consts::PI {
        w += two_pi;
    }
    w
}
