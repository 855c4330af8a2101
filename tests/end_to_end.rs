//! The end-to-end tests: each module drives the `qrm` binary, its clients
//! and its files as a user would. One test binary for them all: one
//! compile and one link instead of fifteen, and its test threads keep both
//! cores busy across the modules, where one binary after another waited for
//! each one's slowest test.

mod common;

mod c_client;
mod cli_doc;
mod cli_offline;
mod delay;
mod exit_codes;
mod flight_log;
mod fmu_export;
mod fmu_host;
mod foxglove;
mod hardening;
mod hil;
mod housekeeping;
mod latency_study;
mod link;
mod ownership;
mod python_client;
mod safety;
mod tuning;
