//! Loop margins at hover (issue 14, item 5): each controller's loop broken at the plant input one
//! wrench channel at a time and measured in lockstep ([`response`]), its delay, phase and gain
//! margins ([`analysis`]), and the cross-check by hover flights with ever more delay or motor lag
//! ([`sweep`]). `quadctl margins` prints them; `quadctl baselines` writes them to
//! `docs/baselines.md`.

pub mod analysis;
pub mod response;
pub mod sweep;

use analysis::{lag_margin, margins, FrequencyPoint, Margins};
use anyhow::Result;
use control_core::controller::ControllerKind;
use response::{frequency_response, hover, log_grid, Channel};
use scenario::Scenario;
use std::fmt::Write as _;
use sweep::{first_failing, Sweep};

/// How the margins are measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarginOptions {
    /// The measured band (rad/s) and its density.
    pub from_rad_s: f64,
    pub to_rad_s: f64,
    pub points_per_decade: usize,
    /// Added to the scenario's `[motors] delay_s` (s): the real-time stack's one plant step.
    pub computation_delay_s: f64,
    /// Fly the lockstep sweeps (delay, and lag where the scenario has none).
    pub sweep: bool,
    /// Sweep limits (s).
    pub max_delay_s: f64,
    pub max_lag_s: f64,
    /// The lag sweep's grid (s).
    pub lag_step_s: f64,
}

impl Default for MarginOptions {
    fn default() -> Self {
        Self {
            from_rad_s: 0.3,
            // Below the 100 Hz command's Nyquist frequency (314 rad/s).
            to_rad_s: 250.0,
            points_per_decade: 16,
            computation_delay_s: 0.001,
            sweep: true,
            max_delay_s: 0.3,
            max_lag_s: 0.3,
            lag_step_s: 0.001,
        }
    }
}

/// One controller's margins at hover.
#[derive(Debug, Clone)]
pub struct ControllerMargins {
    pub kind: ControllerKind,
    /// Per channel, in [`Channel::ALL`]'s order.
    pub channels: Vec<(Channel, Margins)>,
    /// The smallest delay margin over the channels: the added delay predicted to destabilize.
    pub predicted_delay_s: Option<f64>,
    /// The smallest lag margin over the channels (None where the scenario has a motor lag of
    /// its own, which a symmetric lag would replace, not add to).
    pub predicted_lag_s: Option<f64>,
    /// First failing added delay / symmetric lag of the lockstep sweep (None: not flown —
    /// `MarginOptions::sweep` — or none up to the limit).
    pub failing_delay_s: Option<f64>,
    pub failing_lag_s: Option<f64>,
    /// The measured loops, per channel.
    pub responses: Vec<(Channel, Vec<FrequencyPoint>)>,
}

fn min_of(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    v.flatten().reduce(f64::min)
}

/// The margins of `kind` flying `base`'s vehicle at hover.
pub fn controller_margins(
    base: &Scenario,
    kind: ControllerKind,
    o: &MarginOptions,
) -> Result<ControllerMargins> {
    let s = hover(base, o.computation_delay_s);
    let omegas = log_grid(o.from_rad_s, o.to_rad_s, o.points_per_decade);
    let mut responses = Vec::new();
    let mut channels = Vec::new();
    for c in Channel::ALL {
        let r = frequency_response(&s, kind, c, &omegas)?;
        channels.push((c, margins(&r)));
        responses.push((c, r));
    }
    let lagless = base
        .motors
        .is_none_or(|m| m.tau_up_s == 0.0 && m.tau_down_s == 0.0);
    let predicted_delay_s = min_of(channels.iter().map(|(_, m)| m.delay_margin_s));
    let predicted_lag_s = if lagless {
        min_of(
            responses
                .iter()
                .map(|(_, r)| lag_margin(r, o.max_lag_s, o.lag_step_s)),
        )
    } else {
        None
    };
    let (mut failing_delay_s, mut failing_lag_s) = (None, None);
    if o.sweep {
        failing_delay_s = first_failing(&s, kind, Sweep::Delay, base.plant.step_s, o.max_delay_s)?;
        if lagless {
            failing_lag_s = first_failing(&s, kind, Sweep::Lag, o.lag_step_s, o.max_lag_s)?;
        }
    }
    Ok(ControllerMargins {
        kind,
        channels,
        predicted_delay_s,
        predicted_lag_s,
        failing_delay_s,
        failing_lag_s,
        responses,
    })
}

fn ms(v: Option<f64>) -> String {
    v.map_or("—".to_string(), |v| format!("{:.1}", 1e3 * v))
}

fn joined(m: &ControllerMargins, f: impl Fn(&Margins) -> Option<f64>, digits: usize) -> String {
    m.channels
        .iter()
        .map(|(_, c)| f(c).map_or("—".to_string(), |v| format!("{v:.digits$}")))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// "predicted / first failing (ratio)".
fn check(predicted: Option<f64>, failing: Option<f64>, swept: bool, limit: f64) -> String {
    let fail = match (swept, failing) {
        (false, _) => "not flown".to_string(),
        (true, None) => format!("none ≤ {:.0}", 1e3 * limit),
        (true, Some(f)) => ms(Some(f)),
    };
    let ratio = match (predicted, failing) {
        (Some(p), Some(f)) if p > 0.0 => format!(" ({:.2}×)", f / p),
        _ => String::new(),
    };
    format!("{} / {fail}{ratio}", ms(predicted))
}

/// The margins as a markdown table, one row per `(label, margins)`.
pub fn table(rows: &[(String, ControllerMargins)], o: &MarginOptions) -> String {
    let mut t = String::from(
        "| controller | delay margin (ms) thrust / roll / pitch / yaw | phase margin (°) | \
         gain margin (dB) | crossover (rad/s) | added delay (ms): predicted / first failing | \
         symmetric lag (ms): predicted / first failing |\n|---|---|---|---|---|---|---|\n",
    );
    for (label, m) in rows {
        let lag = if m.predicted_lag_s.is_none() && m.failing_lag_s.is_none() {
            "— (the scenario's own lag)".to_string()
        } else {
            check(m.predicted_lag_s, m.failing_lag_s, o.sweep, o.max_lag_s)
        };
        let _ = writeln!(
            t,
            "| {label} | {} | {} | {} | {} | {} | {lag} |",
            joined(m, |c| c.delay_margin_s.map(|d| 1e3 * d), 1),
            joined(m, |c| c.phase_margin_deg, 0),
            joined(m, |c| c.gain_margin_db(), 1),
            joined(m, |c| c.crossover_rad_s, 1),
            check(
                m.predicted_delay_s,
                m.failing_delay_s,
                o.sweep,
                o.max_delay_s
            ),
        );
    }
    t
}
