//! What one controller cycle was given (controller → recorder): its timing, the previous
//! cycle's deadline verdict and the exact samples the task drained, so `quadctl replay` can
//! feed the same `ControllerTask` the same inputs. Which samples a cycle drained depends on
//! when they arrived against its wake-up, which no publication stamp tells afterwards; the
//! controller itself says it, like Copper's per-cycle copper lists.
//!
//! A cycle usually drains one IMU sample and at most one GPS and barometer sample: one part.
//! After a stall the backlog goes out in further parts of the same cycle (`part`/`parts`).

use crate::header::Header;
#[cfg(test)]
use crate::header::Message;
use crate::invalid::InvalidReason;
use crate::messages::{BaroSample, GpsSample, ImuSample, StateMeasurement};
use crate::names::Topic;
use bytemuck::{Pod, Zeroable};
use core::mem::size_of;
use iceoryx2::prelude::*;
use serde::Serialize;

/// Bytes of one part's sample area: four IMU samples, or one IMU, GPS and barometer sample.
pub const CYCLE_RECORD_BYTES: usize = 512;
/// Most parts one cycle can need: drain buffers of 64 IMU, 16 GPS, 64 baro and 64 sampled-truth
/// samples, packed.
pub const MAX_CYCLE_PARTS: usize = 64;

/// How the controller instance that ran a cycle had started (`CycleRecord::start`, set on an
/// instance's first cycle only).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleStart {
    /// Not an instance's first cycle.
    Continuing = 0,
    /// The run's first instance.
    First = 1,
    /// A restarted instance resumed its predecessor's checkpoint of `resume_cycle`.
    Resumed = 2,
    /// A restarted instance started cold (no checkpoint, or it was refused).
    Cold = 3,
}

impl CycleStart {
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Continuing,
            1 => Self::First,
            2 => Self::Resumed,
            3 => Self::Cold,
            _ => return None,
        })
    }
}

/// One part of a cycle's inputs.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable, Serialize)]
#[type_name("quad::CycleRecord")]
pub struct CycleRecord {
    /// `stamp_ns`: the cycle's scheduled instant; `seq`: per part.
    pub header: Header,
    /// The run's start instant t0 the task counts its boundaries from.
    pub run_start_ns: u64,
    pub cycle_index: u64,
    pub scheduled_ns: u64,
    pub woke_ns: u64,
    pub lateness_ns: u64,
    pub prev_exec_ns: u64,
    /// `header.seq` of the motor command this cycle published.
    pub command_seq: u64,
    /// `start = Resumed`: the resumed checkpoint's cycle, the instant the resume was judged at,
    /// and the stamp of the IMU sample it was checked against (0: none).
    pub resume_cycle: u64,
    pub resume_ns: u64,
    pub resume_imu_stamp_ns: u64,
    /// The controller process's instance (0 first, +1 per restart).
    pub instance: u32,
    pub part: u8,
    pub parts: u8,
    /// Samples in this part's `data`, in this order: IMU, GPS, barometer, sampled truth.
    pub n_imu: u8,
    pub n_gps: u8,
    pub n_baro: u8,
    pub n_meas: u8,
    /// 1: the previous cycle's verdict follows (not on an instance's first cycle).
    pub prev_verdict: u8,
    /// The previous cycle's deadline verdict: missed, and escalated to the failsafe.
    pub prev_missed: u8,
    pub prev_escalated: u8,
    /// A `CycleStart`.
    pub start: u8,
    pub reserved: [u8; 2],
    /// The samples' `repr(C)` bytes, back to back (`raw` carries them in a record).
    #[serde(skip)]
    pub data: [u8; CYCLE_RECORD_BYTES],
}

impl Default for CycleRecord {
    fn default() -> Self {
        Self::zeroed()
    }
}

const IMU_B: usize = size_of::<ImuSample>();
const GPS_B: usize = size_of::<GpsSample>();
const BARO_B: usize = size_of::<BaroSample>();
const MEAS_B: usize = size_of::<StateMeasurement>();

/// A cycle's drained samples, by topic.
#[derive(Debug, Clone, Copy, Default)]
pub struct CycleSamples<'a> {
    pub imu: &'a [ImuSample],
    pub gps: &'a [GpsSample],
    pub baro: &'a [BaroSample],
    pub measured: &'a [StateMeasurement],
}

fn put<M: Pod>(data: &mut [u8], at: &mut usize, items: &[M], from: &mut usize) -> u8 {
    let b = size_of::<M>();
    let mut n = 0u8;
    while *from < items.len() && *at + b <= data.len() && n < u8::MAX {
        data[*at..*at + b].copy_from_slice(bytemuck::bytes_of(&items[*from]));
        *at += b;
        *from += 1;
        n += 1;
    }
    n
}

impl CycleRecord {
    /// Packs `samples` into `parts` (each a copy of `self` with its own sample area) and returns
    /// how many parts it used; `None` if `parts` holds too few. Allocation-free.
    pub fn pack(&self, samples: &CycleSamples, parts: &mut [CycleRecord]) -> Option<usize> {
        let mut from = [0usize; 4];
        let mut used = 0;
        loop {
            let done = from[0] == samples.imu.len()
                && from[1] == samples.gps.len()
                && from[2] == samples.baro.len()
                && from[3] == samples.measured.len();
            if done && used > 0 {
                break;
            }
            let p = parts.get_mut(used)?;
            *p = *self;
            p.data = [0; CYCLE_RECORD_BYTES];
            let mut at = 0;
            p.n_imu = put(&mut p.data, &mut at, samples.imu, &mut from[0]);
            p.n_gps = put(&mut p.data, &mut at, samples.gps, &mut from[1]);
            p.n_baro = put(&mut p.data, &mut at, samples.baro, &mut from[2]);
            p.n_meas = put(&mut p.data, &mut at, samples.measured, &mut from[3]);
            p.part = used as u8;
            used += 1;
            if used > u8::MAX as usize {
                return None;
            }
        }
        for p in &mut parts[..used] {
            p.parts = used as u8;
        }
        Some(used)
    }

    fn section(&self, skip: usize, b: usize, n: u8) -> impl Iterator<Item = &[u8]> {
        self.data[skip..skip + b * n as usize].chunks_exact(b)
    }

    fn offsets(&self) -> [usize; 4] {
        let imu = 0;
        let gps = imu + IMU_B * self.n_imu as usize;
        let baro = gps + GPS_B * self.n_gps as usize;
        let meas = baro + BARO_B * self.n_baro as usize;
        [imu, gps, baro, meas]
    }

    /// This part's IMU samples (call only on a validated record).
    pub fn imu(&self) -> impl Iterator<Item = ImuSample> + '_ {
        self.section(self.offsets()[0], IMU_B, self.n_imu)
            .map(bytemuck::pod_read_unaligned)
    }

    pub fn gps(&self) -> impl Iterator<Item = GpsSample> + '_ {
        self.section(self.offsets()[1], GPS_B, self.n_gps)
            .map(bytemuck::pod_read_unaligned)
    }

    pub fn baro(&self) -> impl Iterator<Item = BaroSample> + '_ {
        self.section(self.offsets()[2], BARO_B, self.n_baro)
            .map(bytemuck::pod_read_unaligned)
    }

    pub fn measured(&self) -> impl Iterator<Item = StateMeasurement> + '_ {
        self.section(self.offsets()[3], MEAS_B, self.n_meas)
            .map(bytemuck::pod_read_unaligned)
    }

    fn check_payload(&self) -> Result<(), InvalidReason> {
        let bytes = IMU_B * self.n_imu as usize
            + GPS_B * self.n_gps as usize
            + BARO_B * self.n_baro as usize
            + MEAS_B * self.n_meas as usize;
        if bytes > CYCLE_RECORD_BYTES {
            return Err(InvalidReason::OutOfRange {
                field: "cycle_record.n_*",
                allowed: "samples within the 512-byte area",
            });
        }
        if self.parts == 0 || self.part >= self.parts {
            return Err(InvalidReason::OutOfRange {
                field: "cycle_record.part",
                allowed: "part < parts",
            });
        }
        if self.prev_verdict > 1 || self.prev_missed > 1 || self.prev_escalated > 1 {
            return Err(InvalidReason::OutOfRange {
                field: "cycle_record.prev_*",
                allowed: "0 or 1",
            });
        }
        if CycleStart::from_u8(self.start).is_none() {
            return Err(InvalidReason::OutOfRange {
                field: "cycle_record.start",
                allowed: "0..=3 (a CycleStart)",
            });
        }
        Ok(())
    }
}

crate::messages::impl_message!(CycleRecord, Topic::Cycle);

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(i: u64) -> ImuSample {
        ImuSample {
            header: Header::new(1, i, 1000 + i, 2000 + i),
            gyro: [i as f64, f64::NAN, -0.0],
            ..ImuSample::default()
        }
    }

    #[test]
    fn a_cycle_packs_into_parts_and_unpacks_bit_for_bit() {
        let imus: Vec<ImuSample> = (0..11).map(imu).collect();
        let gps = [GpsSample {
            header: Header::new(1, 7, 5, 6),
            pos_ned: [1.0, 2.0, 3.0],
            ..GpsSample::default()
        }];
        let baro = [BaroSample {
            header: Header::new(1, 3, 5, 6),
            altitude_m: 4.5,
        }];
        let samples = CycleSamples {
            imu: &imus,
            gps: &gps,
            baro: &baro,
            measured: &[],
        };
        let mut parts = [CycleRecord::default(); MAX_CYCLE_PARTS];
        let template = CycleRecord {
            cycle_index: 42,
            ..CycleRecord::default()
        };
        let n = template.pack(&samples, &mut parts).expect("fits");
        assert_eq!(n, 3, "4 + 4 + 3 IMU, then GPS and baro");
        let mut back_imu = Vec::new();
        let mut back_gps = Vec::new();
        let mut back_baro = Vec::new();
        for (k, p) in parts[..n].iter().enumerate() {
            assert_eq!((p.part as usize, p.parts as usize), (k, n));
            assert_eq!(p.cycle_index, 42);
            p.validate_payload().expect("valid");
            back_imu.extend(p.imu());
            back_gps.extend(p.gps());
            back_baro.extend(p.baro());
        }
        assert_eq!(
            bytemuck::cast_slice::<_, u8>(&back_imu),
            bytemuck::cast_slice::<_, u8>(&imus)
        );
        assert_eq!(back_gps, gps);
        assert_eq!(back_baro, baro);
        // An empty cycle is still one part.
        assert_eq!(template.pack(&CycleSamples::default(), &mut parts), Some(1));
        assert_eq!(parts[0].n_imu, 0);
        // Too few parts: refused, not truncated.
        assert_eq!(template.pack(&samples, &mut parts[..2]), None);
    }

    #[test]
    fn the_largest_drain_fits_the_parts() {
        let imus = [ImuSample::default(); 64];
        let gps = [GpsSample::default(); 16];
        let baro = [BaroSample::default(); 64];
        let meas = [StateMeasurement::default(); 64];
        let samples = CycleSamples {
            imu: &imus,
            gps: &gps,
            baro: &baro,
            measured: &meas,
        };
        let mut parts = [CycleRecord::default(); MAX_CYCLE_PARTS];
        assert!(CycleRecord::default().pack(&samples, &mut parts).is_some());
    }

    #[test]
    fn counts_beyond_the_area_are_refused() {
        let r = CycleRecord {
            n_imu: 5,
            parts: 1,
            ..CycleRecord::default()
        };
        assert!(r.validate_payload().is_err());
    }
}
