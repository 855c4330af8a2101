//! qrm-fmi-host: loads an FMI 2.0 or 3.0 co-simulation FMU and steps it.
//!
//! [`Fmu::open`] unpacks the archive into a private temporary folder,
//! reads `modelDescription.xml` ([`ModelDescription`]), loads
//! `binaries/linux64/<id>.so` (FMI 2) or `binaries/x86_64-linux/<id>.so`
//! (FMI 3) and resolves the functions a co-simulation master calls;
//! [`Slave`] instantiates it and steps it. [`control`] binds an FMU to the
//! plant's sensor samples: `qrm control fmu`.
//!
//! The host is our own over `libloading` rather than an importer crate: it
//! needs a dozen functions of each version, typed errors that carry the
//! FMU's last logged message, and hooks around every call (a watchdog and
//! a crash report, [`spawn_watchdog`], [`install_crash_report`]).

pub mod control;
mod description;
mod fmi2;
mod fmi3;
mod log;
mod open;
mod slave;
mod watch;

#[cfg(test)]
mod fixture_tests;

pub use description::{
    Causality, CoSimulation, DefaultExperiment, DescriptionError, FmiVersion, ModelDescription,
    Variability, Variable,
};
pub use log::{last_message, set_verbose};
pub use open::{Fmu, OpenError};
pub use slave::{CallError, Failure, InstantiateError, Slave, Status, StepError};
pub use watch::{install_crash_report, spawn_watchdog};
