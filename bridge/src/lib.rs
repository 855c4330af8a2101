//! qrm-bridge: the hard-rate plant service. Wire types, iceoryx2 ports, the
//! step loop with its pacing, the flight log and the run folder made from it.

pub use qrm_protocol::{clock, note, out, params, ports, signals, wire};

pub mod config;
pub mod export;
pub mod flight_log;
pub mod intake;
pub mod jitter;
pub mod latency_study;
pub mod pacing;
pub mod plant_service;
pub mod records;
pub mod replay;
pub mod rt;
pub mod run_folder;
pub mod safety;
pub mod step_loop;
pub mod tuning;
