//! Pure control core of the quadcopter stack: the corrected feedback-linearization model
//! (MATH.md §1–§4, §7), pole placement, discrete extended state observers, reference
//! differentiators and the two control laws of the paper (ADRC, eq. (11), and standard FL,
//! eq. (9)) behind one [`Controller`] trait.
//!
//! Nothing here reads a clock, does I/O or allocates after construction: every piece is a plain
//! struct built by `new(config) -> Result<Self, ConfigError>` and advanced by `step`.

pub mod adrc;
pub mod config;
pub mod controller;
pub mod differentiator;
pub mod eso;
pub mod estimator;
pub mod extension;
pub mod failsafe;
pub mod fl;
pub mod model;
pub mod node;
pub mod poles;
pub mod process;
pub mod reference;
pub mod rt;
pub mod setpoint;
pub mod stall;
pub mod task;

pub use adrc::AdrcController;
pub use config::{ConfigError, ControllerConfig};
pub use controller::{ControlInput, ControlOutput, Controller, Measurement};
pub use fl::FlController;
pub use model::{Aero, VehicleParams};
