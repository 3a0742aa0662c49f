//! The run clock's offset from a host's clock (issue 15): a line, so the processes following it
//! agree on it at every instant. `rt_runtime::clock` applies it.

use iceoryx2::prelude::ZeroCopySend;

const PPB: i128 = 1_000_000_000;

/// The run clock's offset from the host clock: D(h) = `offset_ns` + `rate_ppb`·(h − anchor)/1e9.
#[repr(C)]
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    bytemuck::Pod,
    bytemuck::Zeroable,
    ZeroCopySend,
)]
pub struct RunOffset {
    /// Host time the line is anchored at (ns).
    pub anchor_host_ns: u64,
    /// D at the anchor (ns).
    pub offset_ns: i64,
    /// dD/dh (parts per billion).
    pub rate_ppb: i64,
}

impl RunOffset {
    /// D at host time `host_ns` (ns).
    pub fn at(&self, host_ns: u64) -> i64 {
        let dt = host_ns as i128 - self.anchor_host_ns as i128;
        (self.offset_ns as i128 + self.rate_ppb as i128 * dt / PPB) as i64
    }

    pub fn is_zero(&self) -> bool {
        self.offset_ns == 0 && self.rate_ppb == 0
    }

    /// The host time whose run time is `run_ns`: h − D(h) = run_ns.
    pub fn host_of(&self, run_ns: u64) -> u64 {
        if self.is_zero() {
            return run_ns;
        }
        // h = run + D(h): D moves by at most 1e-3 of h's change, so two steps are exact to
        // well under a ns.
        let mut h = run_ns as i128 + self.offset_ns as i128;
        for _ in 0..3 {
            h = run_ns as i128 + self.at(h.max(0) as u64) as i128;
        }
        h.max(0) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_continuous_and_its_inverse_exact() {
        let o = RunOffset {
            anchor_host_ns: 5_000_000_000,
            offset_ns: 1_234_567,
            rate_ppb: 150_000,
        };
        assert_eq!(o.at(5_000_000_000), 1_234_567);
        assert_eq!(o.at(6_000_000_000), 1_234_567 + 150_000);
        assert_eq!(o.at(4_000_000_000), 1_234_567 - 150_000);
        for run in [3_000_000_000u64, 5_000_000_000, 9_876_543_210] {
            let h = o.host_of(run);
            let back = h as i128 - o.at(h) as i128;
            assert!((back - run as i128).abs() <= 1, "{run} -> {h} -> {back}");
        }
    }
}
