//! The controller process of real-time mode: [`task::ControllerTask`], the pure per-cycle
//! composition of the control core (inputs merged, freshness judged, flight mode decided, law
//! run, command produced) that lockstep flies too, and [`node::ControllerNode`], its iceoryx2
//! adapter. The control math is in `control-core`, the loop and the process shell in
//! `rt-runtime`.

pub mod checkpoint_store;
pub mod node;
pub mod process;
pub mod realtime;
pub mod task;
