//! The log's file format: the fixed header's offsets, the JSON header
//! (columns and the run's identity), the sizes, and the errors of opening
//! or creating a log. What the reader, the writer and the keeper share.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::change::{CHANGE_BYTES, CHANGE_CAPACITY};
use super::record::{COLUMNS, RECORD_BYTES};

use crate::safety::Limits;
use crate::words::{Mode, Source};

/// The file name of the log in a run folder.
pub const FILE_NAME: &str = "steps.qlog";
/// First bytes of every log.
pub const MAGIC: [u8; 8] = *b"QRMQLOG\0";
/// The format this code writes and reads.
pub const FORMAT_VERSION: u32 = 2;
/// Bytes before the JSON header.
pub(super) const FIXED_HEADER: usize = 64;
pub(super) const OFF_CAPACITY: usize = 24;
pub(super) const OFF_COMMITTED: usize = 32;
pub(super) const OFF_CLOSED: usize = 40;
pub(super) const OFF_CHANGES_AT: usize = 48;
pub(super) const OFF_CHANGES_CAPACITY: usize = 52;
pub(super) const OFF_CHANGES: usize = 56;
pub(super) const PAGE: usize = 4096;

const _: () = assert!(cfg!(target_endian = "little"), "the log is little endian");

/// What the run was: enough to export and replay it from the folder alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    /// The instance (`offline` for `qrm simulate`).
    pub instance: String,
    /// `realtime`, `lockstep` or `offline`.
    pub mode: Mode,
    /// The step \[ns\].
    pub dt_ns: u64,
    /// Steps the run was set up for (= records preallocated).
    pub steps_planned: u64,
    /// Road source.
    pub road: Source,
    /// Damper source.
    pub damper: Source,
    /// Integrator name.
    pub integrator: String,
    /// Internal input sampling (`exact` or `sampled`).
    pub inputs: String,
    /// The scenario file.
    pub scenario: String,
    /// The rover parameters' origin.
    pub rover: String,
    /// The writing process.
    pub pid: u32,
    /// Wall clock at the start, Unix time \[ns\].
    pub started_unix_ns: u64,
    /// The command limits at the start: internal sources pass them too,
    /// so a replay applies them again to an internal road. A log written
    /// before they did has none.
    #[serde(default = "Limits::none")]
    pub limits: Limits,
}

impl RunIdentity {
    /// An offline run of `scenario` for `steps` steps, internal sources, this
    /// process, now; other runs override the fields that differ.
    pub fn offline(scenario: &qrm_plant::Scenario, steps: u64, source: &str, rover: &str) -> Self {
        RunIdentity {
            instance: "offline".into(),
            mode: Mode::Offline,
            dt_ns: scenario.dt_ns,
            steps_planned: steps,
            road: Source::Internal,
            damper: Source::Internal,
            integrator: scenario.integrator.name().into(),
            inputs: scenario.inputs.name().into(),
            scenario: source.into(),
            rover: rover.into(),
            pid: std::process::id(),
            started_unix_ns: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            limits: Limits::none(),
        }
    }
}

/// One column of the records, as the JSON header lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Column {
    /// Name.
    pub name: String,
    /// `u64`, `u32` or `f64`.
    #[serde(rename = "type")]
    pub ty: String,
    /// SI unit (`1` for counts, `bits` for flags).
    pub unit: String,
    /// Byte offset in the record.
    pub offset: usize,
}

/// The JSON header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogHeader {
    /// `qrm-hil steps log`.
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// [`RECORD_BYTES`].
    pub record_bytes: usize,
    /// `little`.
    pub byte_order: String,
    /// The step \[ns\].
    pub dt_ns: u64,
    /// The record's columns.
    pub columns: Vec<Column>,
    /// The run.
    pub run: RunIdentity,
}

impl LogHeader {
    /// The header of a log of `run`.
    pub fn new(run: RunIdentity) -> LogHeader {
        let mut offset = 0;
        let columns = COLUMNS
            .iter()
            .map(|(name, ty, unit)| {
                let c = Column {
                    name: name.to_string(),
                    ty: ty.to_string(),
                    unit: unit.to_string(),
                    offset,
                };
                offset += if *ty == "u32" { 4 } else { 8 };
                c
            })
            .collect();
        LogHeader {
            format: "qrm-hil steps log".into(),
            format_version: FORMAT_VERSION,
            record_bytes: RECORD_BYTES,
            byte_order: "little".into(),
            dt_ns: run.dt_ns,
            columns,
            run,
        }
    }
}

/// Bytes a log of `records` records takes on disk, header included.
pub fn file_bytes(header_json_len: usize, records: u64) -> u64 {
    records_offset(header_json_len) as u64 + records * RECORD_BYTES as u64
}

/// Where the change table starts.
pub(super) fn header_bytes(json_len: usize) -> usize {
    (FIXED_HEADER + json_len).div_ceil(PAGE) * PAGE
}

/// Where the step records start: after the header and the change table.
pub(super) fn records_offset(json_len: usize) -> usize {
    header_bytes(json_len) + (CHANGE_CAPACITY * CHANGE_BYTES).div_ceil(PAGE) * PAGE
}

/// Why a log could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum FlightLogError {
    /// The file system has less room than the run needs.
    #[error(
        "FlightLogError::NoSpace: {} needs {needed} bytes ({:.1} MiB) for the run and has {available} ({:.1} MiB) free; \
         shorten the run or record it elsewhere",
        path.display(), *needed as f64 / 1048576.0, *available as f64 / 1048576.0
    )]
    NoSpace {
        /// Where.
        path: PathBuf,
        /// Bytes needed.
        needed: u64,
        /// Bytes free.
        available: u64,
    },
    /// An OS call failed.
    #[error("FlightLogError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a log this code reads.
    #[error("FlightLogError::Format: {}: {what}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

/// Free bytes for an unprivileged writer on the file system holding `dir`.
pub fn available_bytes(dir: &std::path::Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|_| std::io::Error::other("a path with a NUL byte"))?;
    // SAFETY: a valid C string and a zeroed statvfs to fill.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

/// Refuses when `dir` has fewer than `needed` bytes free.
pub fn check_space(dir: &std::path::Path, needed: u64) -> Result<(), FlightLogError> {
    let available = available_bytes(dir).map_err(|source| FlightLogError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    if available < needed {
        return Err(FlightLogError::NoSpace {
            path: dir.to_path_buf(),
            needed,
            available,
        });
    }
    Ok(())
}
