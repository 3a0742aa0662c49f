//! Sensor readings as the estimator consumes them (the emulators and the IPC messages produce
//! these). Stamps are times of validity in seconds of scenario time.

use nalgebra::Vector3;

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuReading {
    pub stamp: f64,
    /// Body rates (rad/s).
    pub gyro: Vector3<f64>,
    /// Specific force, body frame (m/s²): Rᵀ(a − g e3).
    pub accel: Vector3<f64>,
    /// Magnetic field, body frame (normalized).
    pub mag: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GpsReading {
    /// Time of validity (s); the reading may arrive later (latency).
    pub stamp: f64,
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaroReading {
    /// Time of validity (s).
    pub stamp: f64,
    /// Pressure altitude (m, up), with the sensor's bias: relative, not absolute, altitude.
    pub altitude: f64,
}
