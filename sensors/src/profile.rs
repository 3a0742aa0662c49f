//! Sensor profiles of a scenario: `truth` (sampled true state, no emulated sensors), `paper`
//! (the paper's ideal-ish HIL sensors), `realistic` (M8-class GPS and a consumer barometer)
//! and `rtk` (RTK-fixed F9P-class GPS), each a full IMU + GPS (+ barometer) configuration
//! that individual sections can replace.

use crate::baro::BaroConfig;
use crate::gps::GpsConfig;
use crate::imu::ImuConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SensorProfile {
    /// The controller reads the sampled true state (issue-2 reproduction).
    #[default]
    Truth,
    Paper,
    Realistic,
    /// RTK-fixed dual-band receiver (u-blox F9P class): centimetre position.
    Rtk,
}

impl SensorProfile {
    pub fn name(self) -> &'static str {
        match self {
            SensorProfile::Truth => "truth",
            SensorProfile::Paper => "paper",
            SensorProfile::Realistic => "realistic",
            SensorProfile::Rtk => "rtk",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "truth" => Some(Self::Truth),
            "paper" => Some(Self::Paper),
            "realistic" => Some(Self::Realistic),
            "rtk" => Some(Self::Rtk),
            _ => None,
        }
    }

    pub fn imu(self) -> ImuConfig {
        ImuConfig::mpu6050()
    }

    pub fn gps(self) -> GpsConfig {
        match self {
            SensorProfile::Realistic => GpsConfig::realistic(),
            SensorProfile::Rtk => GpsConfig::rtk(),
            _ => GpsConfig::paper(),
        }
    }

    /// The profile's barometer: the consumer one on `realistic` (its GPS alone leaves the
    /// altitude metres off); none on `paper` (the reproduction) and `rtk` (centimetre vertical
    /// already).
    pub fn baro(self) -> Option<BaroConfig> {
        match self {
            SensorProfile::Realistic => Some(BaroConfig::consumer()),
            _ => None,
        }
    }
}

/// `[sensors]` of a scenario: a profile, and optional full replacements of its IMU/GPS parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SensorsConfig {
    #[serde(default)]
    pub profile: SensorProfile,
    /// Replaces the profile's IMU configuration when given.
    pub imu: Option<ImuConfig>,
    /// Replaces the profile's GPS configuration when given.
    pub gps: Option<GpsConfig>,
    /// Whether the vehicle has a barometer; absent: the profile's choice (`realistic` has
    /// one), or yes when `[sensors.baro]` is given.
    pub barometer: Option<bool>,
    /// Replaces the profile's barometer configuration when given.
    pub baro: Option<BaroConfig>,
}

impl SensorsConfig {
    pub fn imu_config(&self) -> ImuConfig {
        self.imu.unwrap_or_else(|| self.profile.imu())
    }

    pub fn gps_config(&self) -> GpsConfig {
        self.gps.clone().unwrap_or_else(|| self.profile.gps())
    }

    /// The barometer the vehicle has, if any (never on sampled truth).
    pub fn baro_config(&self) -> Option<BaroConfig> {
        if self.profile == SensorProfile::Truth || self.barometer == Some(false) {
            return None;
        }
        // `barometer = true` on a profile without one fits the consumer barometer.
        self.baro
            .or_else(|| self.profile.baro())
            .or_else(|| (self.barometer == Some(true)).then(BaroConfig::consumer))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_barometer_asked_for_is_fitted_on_every_profile_but_truth() {
        let with = |profile, barometer| SensorsConfig {
            profile,
            barometer,
            ..Default::default()
        };
        for p in [
            SensorProfile::Paper,
            SensorProfile::Rtk,
            SensorProfile::Realistic,
        ] {
            assert!(with(p, Some(true)).baro_config().is_some(), "{p:?}");
            assert!(with(p, Some(false)).baro_config().is_none(), "{p:?}");
        }
        assert!(with(SensorProfile::Paper, None).baro_config().is_none());
        assert!(with(SensorProfile::Realistic, None).baro_config().is_some());
        assert!(with(SensorProfile::Truth, Some(true))
            .baro_config()
            .is_none());
    }
}
