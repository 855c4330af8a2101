//! qrm-bridge: the hard-rate plant service. Wire types, iceoryx2 services,
//! the step loop with its pacing, and the latency records.

pub mod clock;
pub mod pacing;
pub mod wire;
