//! qrm-bridge: the hard-rate plant service. The run plan, the step loop with
//! its pacing, the flight log and the run folder made from it, over the wire
//! types and iceoryx2 ports of `qrm-protocol` (imported by its own name).

pub mod config;
pub mod export;
pub mod files;
pub mod flight_log;
pub mod intake;
pub mod jitter;
pub mod latency_study;
pub mod pacing;
pub mod plan;
pub mod plant_service;
pub mod records;
pub mod replay;
pub mod rt;
pub mod run_config;
pub mod run_folder;
pub mod run_record;
pub mod safety;
pub mod signals;
pub mod step_loop;
pub mod summary;
pub mod tuning;
pub mod words;
