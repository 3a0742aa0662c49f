//! Messages of real-time mode: `#[repr(C)]` plain data shared zero-copy over iceoryx2, their
//! service names and the one function that opens every service with the same QoS.
//!
//! All types live in this one crate and carry pinned `quad::…` type names: iceoryx2 checks a
//! payload by name, size and alignment, and a struct defined twice (or renamed by a module
//! move) would be refused as incompatible. No control logic lives here.

pub mod cycle_record;
pub mod drain;
pub mod header;
pub mod inbox;
pub mod invalid;
pub mod messages;
pub mod names;
pub mod pooled_rc;
pub mod run_offset;
pub mod runenv;
pub mod seq;
pub mod service;
pub mod transport;
pub mod wire;

pub use cycle_record::{
    CycleRecord, CycleSamples, CycleStart, CYCLE_RECORD_BYTES, MAX_CYCLE_PARTS,
};
pub use drain::{drain_into, Drained};
pub use header::{first_stamped_after, Header, Message};
pub use inbox::{Inbox, FUTURE_TOLERANCE_NS};
pub use invalid::InvalidReason;
pub use messages::{
    BaroSample, ControllerCheckpoint, ControllerMode, ControllerTelemetry, FailsafeReason,
    GpsSample, HealthStats, ImuSample, MotorCommand, MotorMode, ProcessKind, RunClockOffset,
    RunControl, StateMeasurement, TruthState, CHECKPOINT_VERSION, CHECKPOINT_WORDS, GPS_POS_VALID,
    GPS_VEL_VALID, RUN_CLOCK_MAX_RATE_PPB,
};
pub use names::{NameError, ServiceNames, Topic};
pub use run_offset::RunOffset;
pub use runenv::{cleanup_dead_nodes, max_root_len, Role, RunEnv, RunEnvError};
pub use seq::{SeqEvent, SeqTracker};
pub use service::{
    listener, notifier, open_event, open_service, publisher, subscriber, Qos, ServiceError,
    DATA_EVENT, MAX_LOANS,
};
pub use transport::{prefill_publisher, RtIpc, Transport};

/// The iceoryx2 this crate was built against: use it, so every process runs one version.
pub use iceoryx2;
