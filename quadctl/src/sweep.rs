//! Noise tolerance of the ADRC: for each ESO bandwidth scale, the largest white position-noise
//! σ (on a log grid) at which the paper scenario still runs without divergence, and what the
//! tracking costs there.

use crate::lockstep;
use crate::summary::ControllerSummary;
use control_core::config::ConfigError;
use control_core::controller::ControllerKind;
use scenario::Scenario;
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    pub eso_bandwidth_scale: f64,
    pub position_noise_std: f64,
    pub stable: bool,
    pub max_abs_error_xyz: f64,
    pub rms_error_xyz: f64,
    pub saturated_fraction: f64,
}

/// Stable means: no divergence, and the position never more than `max_error` from χ1.
pub fn stable(s: &ControllerSummary, max_error: f64) -> bool {
    !s.diverged && (0..3).all(|i| s.channel(i).max_abs_error < max_error)
}

pub fn noise_grid() -> Vec<f64> {
    // 1e-7 … 1e-1 m, three points a decade.
    let mut v = vec![0.0];
    for e in -7..=-1 {
        for m in [1.0, 2.0, 5.0] {
            v.push(m * 10f64.powi(e));
        }
    }
    v
}

pub fn point(
    base: &Scenario,
    scale: f64,
    sigma: f64,
    max_error: f64,
) -> Result<SweepPoint, ConfigError> {
    let mut s = base.clone();
    s.controller.eso_bandwidth_scale = scale;
    s.measurement.position_noise_std = sigma;
    let rec = lockstep::run(&s, ControllerKind::Adrc)?;
    let sum = ControllerSummary::from_record(&rec);
    Ok(SweepPoint {
        eso_bandwidth_scale: scale,
        position_noise_std: sigma,
        stable: stable(&sum, max_error),
        max_abs_error_xyz: (0..3)
            .map(|i| sum.channel(i).max_abs_error)
            .fold(0.0, f64::max),
        rms_error_xyz: (0..3).map(|i| sum.channel(i).rms_error).fold(0.0, f64::max),
        saturated_fraction: sum.saturated_fraction,
    })
}

/// One row of the ESO design comparison.
#[derive(Debug, Clone, Serialize)]
pub struct DesignRow {
    pub design: String,
    pub sensors: String,
    pub rms: [f64; 4],
    pub max: [f64; 4],
    pub force_std: f64,
    pub force_noise: f64,
    pub saturated_fraction: f64,
    pub diverged: bool,
}

/// The ESO input designs compared in docs/estimation.md: the paper's order-5 ESO on the
/// position at several bandwidths, and the order-3 acceleration ESO at several poles; on the
/// given sensor profile, plus the paper's design on truth as the reference row.
pub fn eso_designs(
    base: &Scenario,
    profile: sensors::SensorProfile,
) -> Result<Vec<DesignRow>, ConfigError> {
    use control_core::config::EsoDesign;
    use control_core::poles::Pole;
    let mut cases: Vec<(String, sensors::SensorProfile, EsoDesign, f64, f64)> = vec![(
        "paper ESO (order 5 on y), scale 1".into(),
        sensors::SensorProfile::Truth,
        EsoDesign::Paper,
        1.0,
        0.0,
    )];
    for scale in [1.0, 0.5, 0.25, 0.1] {
        cases.push((
            format!("paper ESO, scale {scale}"),
            profile,
            EsoDesign::Paper,
            scale,
            0.0,
        ));
    }
    for pole in [20.0, 40.0, 50.0, 60.0, 80.0] {
        cases.push((
            format!("accel ESO (order 3 on y''), poles 3 × −{pole}"),
            profile,
            EsoDesign::Accel,
            1.0,
            pole,
        ));
    }
    let mut rows = Vec::new();
    for (name, prof, design, scale, pole) in cases {
        let mut s = base.clone();
        s.sensors.profile = prof;
        s.controller.eso_design = design;
        s.controller.eso_bandwidth_scale = scale;
        if pole > 0.0 {
            s.controller.eso_accel_poles = vec![Pole::Real(-pole); 3];
        }
        let rec = lockstep::run(&s, ControllerKind::Adrc)?;
        let c = ControllerSummary::from_record(&rec);
        rows.push(DesignRow {
            design: name,
            sensors: prof.name().into(),
            rms: [0, 1, 2, 3].map(|i| c.channel(i).rms_error),
            max: [0, 1, 2, 3].map(|i| c.channel(i).max_abs_error),
            force_std: c.force_std,
            force_noise: c.force_noise,
            saturated_fraction: c.saturated_fraction,
            diverged: c.diverged,
        });
    }
    Ok(rows)
}

/// Markdown table of the rows.
pub fn design_table(rows: &[DesignRow]) -> String {
    let mut out = String::from(
        "| design | sensors | RMS x / y / z (m) | RMS ψ (rad) | max x / y / z (m) | max ψ (rad) | force std (N) | force noise (N) | saturated | diverged |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out += &format!(
            "| {} | {} | {:.4} / {:.4} / {:.4} | {:.4} | {:.3} / {:.3} / {:.3} | {:.3} | {:.3} | {:.4} | {:.4} | {} |\n",
            r.design,
            r.sensors,
            r.rms[0],
            r.rms[1],
            r.rms[2],
            r.rms[3],
            r.max[0],
            r.max[1],
            r.max[2],
            r.max[3],
            r.force_std,
            r.force_noise,
            r.saturated_fraction,
            if r.diverged { "yes" } else { "no" }
        );
    }
    out
}
