//! Pure control core of the quadcopter stack: the corrected feedback-linearization model
//! (MATH.md §1–§4, §7), pole placement, discrete extended state observers, reference
//! differentiators, the two control laws of the paper (ADRC, eq. (11), and standard FL,
//! eq. (9)) and the PX4-style cascade and INDI baselines behind one [`Controller`] trait, the GPS/IMU estimator and the failsafe law.
//!
//! Nothing here reads a clock, does I/O or allocates after construction: every piece is a plain
//! struct built by `new(config) -> Result<Self, ConfigError>` and advanced by `step`. The crate
//! depends on nalgebra, serde and thiserror only (a test in `tests/` reads `cargo metadata` to
//! keep it so): the runtime, the message bus and the processes live in other crates.

pub mod adrc;
pub mod cascade;
pub mod config;
pub mod controller;
pub mod differentiator;
pub mod eso;
pub mod estimator;
pub mod extension;
pub mod failsafe;
pub mod fl;
pub mod flight_mode;
pub mod indi;
pub mod model;
pub mod poles;
pub mod reference;
pub mod setpoint;
pub mod snapshot;
pub mod stall;

pub use adrc::AdrcController;
pub use cascade::CascadeController;
pub use config::{ConfigError, ControllerConfig};
pub use controller::{ControlInput, ControlOutput, Controller, Measurement};
pub use fl::FlController;
pub use indi::IndiController;
pub use model::{Aero, VehicleParams};
