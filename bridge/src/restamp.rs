//! Stamps moved from the sending host's clock to the receiving host's. A relayed message keeps
//! the instants its sender read on its own CLOCK_MONOTONIC (sampling, publishing, cycle
//! boundaries); the receiving processes judge age and freshness on theirs, so the bridge maps
//! every absolute instant through the clock offset before publishing. Durations (lateness,
//! execution time, ages) are the same on both clocks and stay. Zero means "none" and stays.

use msgs::{
    BaroSample, ControllerTelemetry, CycleRecord, GpsSample, Header, ImuSample, MotorCommand,
    StateMeasurement, TruthState,
};

/// A message whose absolute instants can be moved to another clock.
pub trait Restamp {
    /// Every absolute instant `s` (ns) becomes `map(s)`.
    fn restamp(&mut self, map: &dyn Fn(u64) -> u64);
}

fn at(v: &mut u64, map: &dyn Fn(u64) -> u64) {
    if *v != 0 {
        *v = map(*v);
    }
}

fn header(h: &mut Header, map: &dyn Fn(u64) -> u64) {
    at(&mut h.stamp_ns, map);
    at(&mut h.publish_ns, map);
}

macro_rules! header_only {
    ($($t:ty),*) => {$(
        impl Restamp for $t {
            fn restamp(&mut self, map: &dyn Fn(u64) -> u64) {
                header(&mut self.header, map);
            }
        }
    )*};
}

header_only!(
    TruthState,
    ImuSample,
    GpsSample,
    StateMeasurement,
    BaroSample,
    ControllerTelemetry
);

impl Restamp for MotorCommand {
    fn restamp(&mut self, map: &dyn Fn(u64) -> u64) {
        header(&mut self.header, map);
        // The IMU stamp it was computed from: the plant measures sensor-to-actuator latency
        // against it on its own clock.
        at(&mut self.source_stamp_ns, map);
    }
}

impl Restamp for CycleRecord {
    fn restamp(&mut self, map: &dyn Fn(u64) -> u64) {
        header(&mut self.header, map);
        at(&mut self.run_start_ns, map);
        at(&mut self.scheduled_ns, map);
        at(&mut self.woke_ns, map);
        at(&mut self.resume_ns, map);
        at(&mut self.resume_imu_stamp_ns, map);
    }
}

/// `s − offset` with the offset rounded to the ns, in integers (a stamp past 2^53 ns, 104
/// days of uptime, would lose its last ns in a double), saturating at the clock's ends and
/// never 0 (which means none): the map of a peer stamp onto the local clock for a peer clock
/// `offset_ns` ahead of this one.
pub fn peer_to_local(offset_ns: f64) -> impl Fn(u64) -> u64 {
    // In i128, where every u64 stamp and any offset a double can hold (`as` saturates) fit.
    let off = offset_ns.round() as i128;
    move |s| (s as i128 - off).clamp(1, u64::MAX as i128) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_absolute_instant_moves_and_durations_stay() {
        let shift = |s: u64| s + 1_000;
        let mut m = MotorCommand {
            header: Header::new(7, 3, 500, 600),
            source_stamp_ns: 400,
            ..Default::default()
        };
        m.restamp(&shift);
        assert_eq!(
            (m.header.stamp_ns, m.header.publish_ns, m.source_stamp_ns),
            (1_500, 1_600, 1_400)
        );
        assert_eq!((m.header.run_id, m.header.seq), (7, 3));
        let mut none = MotorCommand {
            header: Header::new(7, 3, 500, 600),
            ..Default::default()
        };
        none.restamp(&shift);
        assert_eq!(none.source_stamp_ns, 0, "no source stays none");

        let mut c: CycleRecord = bytemuck::Zeroable::zeroed();
        c.header = Header::new(7, 0, 10, 11);
        c.run_start_ns = 1;
        c.scheduled_ns = 10;
        c.woke_ns = 12;
        c.lateness_ns = 2;
        c.prev_exec_ns = 5;
        c.resume_ns = 0;
        c.restamp(&shift);
        assert_eq!(
            (c.run_start_ns, c.scheduled_ns, c.woke_ns, c.resume_ns),
            (1_001, 1_010, 1_012, 0)
        );
        assert_eq!((c.lateness_ns, c.prev_exec_ns), (2, 5), "durations stay");

        let mut t: ControllerTelemetry = bytemuck::Zeroable::zeroed();
        t.header = Header::new(7, 0, 10, 11);
        t.lateness_ns = 9;
        t.input_age_ns = u64::MAX;
        t.restamp(&shift);
        assert_eq!(
            (t.header.stamp_ns, t.lateness_ns, t.input_age_ns),
            (1_010, 9, u64::MAX)
        );
    }

    #[test]
    fn a_peer_ahead_maps_back_and_the_ends_saturate() {
        let m = peer_to_local(5e9);
        assert_eq!(m(7_000_000_000), 2_000_000_000);
        assert_eq!(m(1_000), 1, "never 0 (which means none) nor below");
        let behind = peer_to_local(-2.4);
        assert_eq!(behind(10), 12);
        assert_eq!(peer_to_local(-1e30)(5), u64::MAX);
        assert_eq!(peer_to_local(1e30)(5), 1);
        // Exact past 2^53 ns.
        let big = (1u64 << 60) + 1;
        assert_eq!(peer_to_local(1.0)(big), 1u64 << 60);
    }
}
