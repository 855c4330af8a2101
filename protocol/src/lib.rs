//! qrm-protocol: what a controller needs to talk to the plant, and nothing
//! of the plant itself. The `#[repr(C)]` payloads with their iceoryx2 type
//! names (`wire`), the services of an instance and how to open them
//! (`ports`), the clock every timestamp is taken on (`clock`) and the
//! histograms' bounds and percentiles (`histogram`). `docs/protocol.md` is
//! its contract.

pub mod clock;
pub mod histogram;
pub mod params;
pub mod ports;
pub mod wire;
