//! The simulated quadcopter, owned by the simulator: its true rigid body ([`airframe`]), the
//! corrected 12-state model of MATH.md §1 driven by four rotor forces (clipped to [0, f_max] as
//! physics does), fixed-step RK4, the aerodynamic disturbance schedule and a ground plane.
//! The stale-command policy ([`command`]) and the plant process's task ([`node`], on the
//! runtime's process shell) are here too. Depends on neither the controller nor the sensors
//! (a test reads `cargo metadata` to keep it so); the scenario files that describe a whole run
//! are the `scenario` crate's.

pub mod airframe;
pub mod command;
pub mod disturbance;
pub mod dynamics;
pub mod node;
pub mod plant;
pub mod rk4;
pub mod rotors;
pub mod setup;
pub mod true_vehicle;
pub mod turbulence;
pub mod wind;

pub use airframe::{Aero, Airframe};
pub use disturbance::{Channel, Disturbance, DisturbanceSchedule, Profile};
pub use dynamics::PlantState;
pub use plant::{Plant, Realism};
pub use rotors::{MotorsConfig, Rotors};
pub use setup::{InitialConfig, PlantConfig, PlantSetup};
pub use true_vehicle::{Payload, TruthConfig};
pub use turbulence::{DrydenConfig, Severity};
pub use wind::{AeroConfig, Gust};
