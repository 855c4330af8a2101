//! qrm-bridge: the hard-rate plant service. Wire types, iceoryx2 services,
//! the step loop with its pacing, and the latency records.

pub mod clock;
pub mod config;
pub mod intake;
pub mod jitter;
pub mod pacing;
pub mod records;
pub mod replay;
pub mod rt;
pub mod run_folder;
pub mod runner;
pub mod safety;
pub mod service;
pub mod services;
pub mod signals;
pub mod wire;
