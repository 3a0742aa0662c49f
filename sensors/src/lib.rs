//! Seeded sensor emulators, pure: the caller passes the true kinematics and the time, the
//! emulators return samples. Every random signal draws from its own ChaCha stream, so adding a
//! sensor never shifts the samples of the others, and the same seed gives the same samples bit
//! for bit.
//!
//! Discrete noise convention: a white noise of density N (unit/√Hz) sampled at f_s has the
//! per-sample standard deviation σ_d = N·√f_s. A bias random walk of density K (unit·√Hz⁻¹·s⁻¹,
//! i.e. unit/s/√Hz) grows by K·√Δt per step of Δt.

pub mod baro;
pub mod faults;
pub mod gps;
pub mod imu;
pub mod node;
pub mod noise;
pub mod profile;
pub mod setup;
pub mod stage;
pub mod truth;
pub mod wire;

pub use baro::{BaroConfig, BaroEmulator};
pub use gps::{GpsConfig, GpsEmulator, GpsSample};
pub use imu::{ImuConfig, ImuEmulator, ImuSample};
pub use profile::{SensorProfile, SensorsConfig};
pub use setup::SensorsSetup;
pub use stage::{SensorEvent, SensorStage};
pub use truth::{MeasurementConfig, TrueKinematics, TruthSampler};
