//! The bridge that carries a run's iceoryx2 topics between hosts (hardware in the loop, fleets;
//! issue 15), its pure parts first: nothing here opens a socket, reads a clock or spawns a
//! thread, so every rule is tested without a network.
//!
//! - [`key`]: the Zenoh key expression of a topic, `quad/<vehicle>/<topic>`, and back.
//! - [`frame`]: one relayed message: the `msgs` bytes behind a small header that carries the
//!   layout version, the run id, the topic and the relay's own stamp and sequence; a frame of
//!   another layout, run or topic is refused with its reason, and counted.
//! - [`clock_sync`]: the offset between the two hosts' CLOCK_MONOTONIC from NTP-style
//!   exchanges over the link (minimum-delay filter), with its uncertainty and drift, so sample
//!   age and freshness keep their meaning across hosts.
//! - [`clock_discipline`]: the plant side's run clock steered onto the controller's rate, so
//!   long runs keep the samples on the controller's boundaries.
//! - [`latest`]: newest-sample-wins slots between the network side and the local publisher.
//! - [`endpoint`]: `--listen` / `--connect` values checked before a session opens.
//! - [`role`]: which side of a split run sends which topic.
//! - [`session`]: how the two sides agree on one run (the plant side hosts, the controller
//!   side joins), and the clock exchanges' wire form.
//! - [`restamp`]: a relayed message's instants moved onto the receiving host's clock.
//! - [`credentials`]: the run's TLS files and the Zenoh access control built on them.

pub mod clock_discipline;
pub mod clock_sync;
pub mod credentials;
pub mod endpoint;
pub mod frame;
pub mod key;
pub mod latest;
pub mod restamp;
pub mod role;
pub mod session;

/// A tiny deterministic generator for the tests (no dependency).
#[cfg(test)]
pub(crate) mod test_rng {
    /// Uniform in [0, 1).
    pub struct Lcg(pub u64);
    impl Lcg {
        pub fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }
}
