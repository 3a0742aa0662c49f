//! State estimation from the IMU, GPS and (optionally) a barometer: an attitude filter (gyro integration corrected by the
//! accelerometer and the magnetometer, with gyro-bias estimation) and the hybrid observer for
//! position and velocity (strap-down propagation at the IMU rate, continuous corrections when
//! a GPS sample arrives, latency compensation). Samples that fail validation are rejected and
//! counted by the [`SampleGate`] and never reach the filters.

pub mod attitude;
pub mod config;
pub mod fusion;
pub mod gate;
pub mod hybrid_observer;
pub mod readings;

pub use attitude::AttitudeFilter;
pub use config::EstimatorConfig;
pub use fusion::{Estimator, EstimatorHealth, EstimatorOutput};
pub use gate::{RejectCounts, SampleGate};
pub use hybrid_observer::HybridObserver;
pub use readings::{BaroReading, GpsReading, ImuReading};
