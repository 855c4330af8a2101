//! Why a live-tuning request was refused, in the words a response carries.
//! A leaf of the tuning module: the table and the settings both refuse.

use qrm_plant::error::show_number;

use qrm_protocol::params::param_status;

/// ` unit` after a number, nothing for a dimensionless one (unit "1").
pub fn with_unit(unit: &str) -> String {
    if unit.is_empty() || unit == "1" {
        String::new()
    } else {
        format!(" {unit}")
    }
}

/// Why a request was refused; nothing changed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// No parameter has this name.
    #[error("Refusal::UnknownName: `{name}` is no parameter of the plant; `qrm get` lists the tunable ones")]
    UnknownName {
        /// The name asked for.
        name: String,
    },
    /// A known parameter that cannot change while the plant runs.
    #[error("Refusal::NotTunable: `{name}` {why}")]
    NotTunable {
        /// The name.
        name: String,
        /// Why.
        why: String,
    },
    /// NaN or infinite.
    #[error("Refusal::NotFinite: {name} = {}: the value must be a finite number", show_number(*.value))]
    NotFinite {
        /// The name.
        name: String,
        /// The value.
        value: f64,
    },
    /// Outside the range the config files allow.
    #[error("Refusal::OutOfRange: {name} = {}{}: must be {allowed}", show_number(*.value), with_unit(.unit))]
    OutOfRange {
        /// The name.
        name: String,
        /// The value.
        value: f64,
        /// Its unit.
        unit: &'static str,
        /// The allowed range, in words.
        allowed: String,
    },
    /// The integrator would be unstable at the run's dt.
    #[error("Refusal::Unstable: {name} = {}{}: {detail}", show_number(*.value), with_unit(.unit))]
    Unstable {
        /// The name.
        name: String,
        /// The value.
        value: f64,
        /// Its unit.
        unit: &'static str,
        /// The integrator, dt and amplification.
        detail: String,
    },
    /// A safety limit would become looser.
    #[error("Refusal::LooserLimit: {name} = {}{} is looser than the {}{} in force; a running plant only tightens a limit, unless the request allows looser ones (qrm set --allow-looser)", show_number(*.value), with_unit(.unit), show_number(*.current), with_unit(.unit))]
    LooserLimit {
        /// The name.
        name: String,
        /// The value asked for.
        value: f64,
        /// The one in force (inf: off).
        current: f64,
        /// Its unit.
        unit: &'static str,
    },
    /// A request of another protocol version.
    #[error(
        "Refusal::WrongVersion: request version {got}; this plant speaks version {}",
        qrm_protocol::wire::PROTOCOL_VERSION
    )]
    WrongVersion {
        /// The version in the request.
        got: u32,
    },
    /// An unknown op or a name that is not UTF-8.
    #[error("Refusal::BadRequest: {what}")]
    BadRequest {
        /// What is wrong.
        what: String,
    },
    /// LIST beyond the last tunable.
    #[error("Refusal::NoSuchIndex: index {index}; there are {count} tunables (0 to {})", count - 1)]
    NoSuchIndex {
        /// The index asked for.
        index: u32,
        /// How many there are.
        count: u32,
    },
    /// The run ends before the change could act.
    #[error(
        "Refusal::RunEnding: the change would act from step {step}, but the run has {steps} steps"
    )]
    RunEnding {
        /// The step it would act from.
        step: u64,
        /// The run's steps.
        steps: u64,
    },
    /// The run's log holds no more changes.
    #[error("Refusal::LogFull: the run's log holds at most {capacity} changes, all used")]
    LogFull {
        /// Changes a log holds.
        capacity: u64,
    },
}

impl Refusal {
    /// The [`param_status`] a response carries.
    pub fn status(&self) -> u32 {
        match self {
            Refusal::UnknownName { .. } => param_status::UNKNOWN_NAME,
            Refusal::NotTunable { .. } => param_status::NOT_TUNABLE,
            Refusal::NotFinite { .. } => param_status::NOT_FINITE,
            Refusal::OutOfRange { .. } => param_status::OUT_OF_RANGE,
            Refusal::Unstable { .. } => param_status::UNSTABLE,
            Refusal::LooserLimit { .. } => param_status::LOOSER_LIMIT,
            Refusal::WrongVersion { .. } => param_status::WRONG_VERSION,
            Refusal::BadRequest { .. } => param_status::BAD_REQUEST,
            Refusal::NoSuchIndex { .. } => param_status::NO_SUCH_INDEX,
            Refusal::RunEnding { .. } => param_status::RUN_ENDING,
            Refusal::LogFull { .. } => param_status::LOG_FULL,
        }
    }
}
