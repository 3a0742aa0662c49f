//! The library behind the `quadctl` command: lockstep runs that compose the plant, the sampled
//! measurement and a controller in simulated time, their summaries, CSV time series and plots.

pub mod bridge_bench;
pub mod campaign;
pub mod doctor;
pub mod lockstep;
pub mod lockstep_record;
pub mod margins;
pub mod netns;
#[cfg(feature = "plots")]
pub mod plots;
pub mod progress;
pub mod realtime;
pub mod replay;
pub mod report;
pub mod run_report;
pub mod soak;
pub mod summary;
pub mod sweep;
pub mod truth;
