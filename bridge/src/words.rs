//! The words every part of the plant shares: how a run is paced (`Mode`),
//! where an input comes from (`Source`, `SourceKind`), why a run ended
//! (`EndReason`, `TripCause`). A leaf: it imports nothing of the crate, so
//! the safety checks, the intake, the flight log and the step loop all
//! speak of the same things without reaching into each other.

use std::fmt;

use serde::{Deserialize, Serialize, Serializer};

/// How the plant is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Paced by the wall clock; a command answering sample k acts over step k + 1.
    Realtime,
    /// No wall clock: each step waits for every external source's answer to
    /// sample k, which then acts over step k.
    Lockstep,
    /// No wall clock and no IPC (`qrm simulate`, `qrm replay`): as fast as
    /// possible, no timing recorded; the same loop as lockstep.
    Offline,
}

/// Where an input comes from, as configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The scenario's road or controller, inside the plant.
    Internal,
    /// Commands on `cmd/road` or `cmd/damper`.
    External,
}

/// One of the plant's two command sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// The rig plate, `cmd/road`.
    Road,
    /// The active damper, `cmd/damper`.
    Damper,
}

impl SourceKind {
    /// `road` or `damper`, as in messages and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            SourceKind::Road => "road",
            SourceKind::Damper => "damper",
        }
    }
}

impl fmt::Display for SourceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What tripped the e-stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TripCause {
    /// A state variable became NaN or infinite.
    NonFiniteState,
    /// |beta| beyond `watchdog.max_abs_beta_rad`.
    BetaLimit,
    /// |z| beyond `watchdog.max_abs_z_m`.
    ZLimit,
    /// A command carried `ESTOP_REQUEST`.
    Requested {
        /// The command service it came on.
        source: SourceKind,
        /// The requesting publisher's process (0: not known any more).
        pid: u32,
        /// It came from the source's owner (false: another publisher, or a
        /// source the plant ran internally).
        from_owner: bool,
    },
}

impl fmt::Display for TripCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TripCause::NonFiniteState => f.write_str("non-finite state"),
            TripCause::BetaLimit => f.write_str("|beta| beyond watchdog.max_abs_beta_rad"),
            TripCause::ZLimit => f.write_str("|z| beyond watchdog.max_abs_z_m"),
            TripCause::Requested {
                source,
                pid,
                from_owner,
            } => {
                write!(f, "e-stop requested on cmd/{source} by ")?;
                match pid {
                    0 => f.write_str("a publisher that has gone")?,
                    p => write!(f, "process {p}")?,
                }
                if !from_owner {
                    f.write_str(", not the source's owner")?;
                }
                Ok(())
            }
        }
    }
}

/// `summary.json` carries the cause as its sentence.
impl Serialize for TripCause {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum EndReason {
    /// Every step ran.
    Completed,
    /// SIGINT or SIGTERM.
    Stopped,
    /// The halt overrun policy stopped the run.
    Halted {
        /// The step.
        step: u64,
        /// Overruns in a row.
        consecutive: u64,
    },
    /// Lockstep: a source did not answer in time.
    LockstepTimeout {
        /// The silent source.
        source: SourceKind,
        /// The sample it did not answer.
        step: u64,
    },
    /// The e-stop tripped: the state watchdog or a command's request.
    EStop {
        /// The step at which it tripped.
        step: u64,
        /// Why.
        cause: TripCause,
        /// The offending value (the request's `seq` for a request).
        value: f64,
    },
    /// A replay's recorded inputs ended before its steps did.
    ScriptEnded {
        /// The first step without inputs.
        step: u64,
    },
}

impl EndReason {
    /// True when the run stopped by itself for a fault.
    pub fn is_fault(&self) -> bool {
        !matches!(self, EndReason::Completed | EndReason::Stopped)
    }
}

impl fmt::Display for EndReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EndReason::Completed => f.write_str("completed"),
            EndReason::Stopped => f.write_str("stopped by a signal"),
            EndReason::Halted { step, consecutive } => {
                write!(
                    f,
                    "halted at step {step} after {consecutive} overruns in a row"
                )
            }
            EndReason::LockstepTimeout { source, step } => {
                write!(
                    f,
                    "lockstep timeout: the {source} source did not answer sample {step}"
                )
            }
            EndReason::EStop { step, cause, value } => {
                write!(f, "e-stop at step {step}: {cause} ({value})")
            }
            EndReason::ScriptEnded { step } => {
                write!(f, "the recorded inputs end before step {step}")
            }
        }
    }
}
