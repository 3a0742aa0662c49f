//! Benches of the quadcopter stack, one module per measurement (issue 5):
//!
//! 1. [`step_cost`]: controller step (estimator + ESOs + differentiators + FL solve +
//!    allocation) and plant RK4 step cost;
//! 2. [`throughput`]: lockstep throughput of the paper scenario;
//! 3. [`jitter`]: the RT loop's wake-up lateness against cyclictest;
//! 4. [`ipc`]: one-way IPC latency across processes (iceoryx2 next-cycle / event / busy-poll,
//!    Unix datagram socket, UDP loopback);
//! 5. [`sensor_actuator`]: sensor-to-actuator latency in `quadctl run` (from its timing.json);
//! 6. [`load`]: the CPU + memory load under which 3 and 4 are repeated.
//!
//! [`stats`] and [`machine`] are shared; [`child`], [`proto`] and [`suite`] are the process
//! shell (`quad-bench` children, cyclictest, stress-ng); [`report`] writes bench.json,
//! bench.md and the `.hgrm` files. The `quad-bench` binary runs the child roles.

pub mod child;
pub mod ipc;
pub mod jitter;
pub mod load;
pub mod machine;
pub mod proto;
pub mod report;
pub mod sensor_actuator;
pub mod stats;
pub mod step_cost;
pub mod suite;
pub mod throughput;
