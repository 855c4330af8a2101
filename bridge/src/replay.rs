//! `qrm replay RUN_DIR`: re-runs a recorded run offline through the step
//! loop, with the inputs of its `commands.csv` (and the copied
//! `scenario.toml` and `rover.toml`; dt, sources, integrator and input
//! sampling from the header of `steps.qlog`), and checks every trajectory
//! row bit for bit against `trajectory.csv`.
//!
//! The commands file holds what was applied at each step, after limits and
//! fallbacks, so late and missing commands of a realtime run replay as they
//! happened: an external plate as the first-order hold of `u_m, u_dot_m_s`,
//! the torque held over the step; an internal road from the scenario itself,
//! through the run's limits again.

use std::io::{BufRead, BufReader, Lines};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use qrm_plant::trajectory::format_row;
use qrm_plant::{Params, Scenario, Setup};
use serde::Serialize;

use crate::export::COMMAND_COLUMNS;
use crate::flight_log::{self, FlightLogReader, LogRecord, StepSink};
use crate::step_loop::{EndReason, Offline, RunConfig, Script, ScriptRow, Source, StepLoop};
use qrm_protocol::clock::MonotonicClock;

/// Why a replay could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file of the run folder is missing or unreadable.
    #[error("ReplayError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The run's flight log is missing or unreadable.
    #[error("ReplayError::Log: {0}")]
    Log(#[from] flight_log::FlightLogError),
    /// A file is not what the plant writes.
    #[error("ReplayError::Format: {}: line {line}: {what}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        what: String,
    },
}

/// The first row that differs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// Step index.
    pub step: u64,
    /// Recorded row.
    pub recorded: String,
    /// Replayed row.
    pub replayed: String,
    /// Columns that differ.
    pub columns: Vec<String>,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// What the folder check found before any comparison: row counts that
    /// are not the run's steps, files whose length or SHA-256 is not what
    /// `summary.json` recorded. Non-empty: nothing was compared.
    pub problems: Vec<String>,
    /// Steps replayed.
    pub steps: u64,
    /// Data rows in `trajectory.csv`.
    pub recorded_rows: u64,
    /// Every row identical.
    pub identical: bool,
    /// The first difference, if any.
    pub first_difference: Option<Difference>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn format_err(path: &Path, line: usize, what: impl Into<String>) -> ReplayError {
    ReplayError::Format {
        path: path.to_path_buf(),
        line,
        what: what.into(),
    }
}

type FileLines = Lines<BufReader<std::fs::File>>;

fn open_lines(path: &Path) -> Result<FileLines, ReplayError> {
    Ok(BufReader::new(qrm_plant::input_file::open_regular(path).map_err(io_err(path))?).lines())
}

/// The rows of `commands.csv` as the loop's script.
struct CommandsScript {
    path: PathBuf,
    lines: FileLines,
    error: Option<ReplayError>,
}

impl CommandsScript {
    fn parse(&mut self, k: u64) -> Result<Option<ScriptRow>, ReplayError> {
        let line_no = k as usize + 2;
        let Some(line) = self.lines.next() else {
            return Ok(None);
        };
        let line = line.map_err(io_err(&self.path))?;
        let f: Vec<&str> = line.split(',').collect();
        let num = |j: usize| -> Result<f64, ReplayError> {
            f.get(j).and_then(|v| v.parse::<f64>().ok()).ok_or_else(|| {
                format_err(
                    &self.path,
                    line_no,
                    format!("column {} is not a number", j + 1),
                )
            })
        };
        let step = num(0)? as u64;
        if step != k {
            return Err(format_err(
                &self.path,
                line_no,
                format!("step {step}, expected {k}"),
            ));
        }
        Ok(Some(ScriptRow {
            u_m: num(2)?,
            u_dot_m_s: num(3)?,
            t_a_nm: num(4)?,
        }))
    }
}

impl Script for CommandsScript {
    fn row(&mut self, k: u64) -> Option<ScriptRow> {
        match self.parse(k) {
            Ok(r) => r,
            Err(e) => {
                self.error = Some(e);
                None
            }
        }
    }
}

/// Compares each replayed row with the recorded one.
struct Comparer {
    path: PathBuf,
    names: Vec<String>,
    lines: FileLines,
    line: String,
    rows: u64,
    first_difference: Option<Difference>,
    error: Option<ReplayError>,
}

impl StepSink for Comparer {
    fn begin(&mut self, rec: &LogRecord) {
        let recorded = match self.lines.next() {
            Some(Ok(l)) => {
                self.rows += 1;
                l
            }
            Some(Err(e)) => {
                self.error.get_or_insert(io_err(&self.path)(e));
                return;
            }
            None => String::new(),
        };
        format_row(&rec.sample(), &mut self.line);
        let replayed = self.line.trim_end();
        if replayed == recorded || self.first_difference.is_some() {
            return;
        }
        let columns = replayed
            .split(',')
            .zip(recorded.split(','))
            .enumerate()
            .filter(|(_, (a, b))| a != b)
            .map(|(j, (a, b))| {
                format!(
                    "{}: recorded {b}, replayed {a}",
                    self.names.get(j).map_or("?", |s| s.as_str())
                )
            })
            .collect();
        self.first_difference = Some(Difference {
            step: rec.step,
            recorded,
            replayed: replayed.to_string(),
            columns,
        });
    }

    fn commit(&mut self, _compute_ns: u64) {}
}

/// The scenario and rover of a run folder, at the run's dt, integrator and sampling.
fn load_inputs(dir: &Path, log: &FlightLogReader) -> Result<(Scenario, Params), ReplayError> {
    let run = &log.header().run;
    let scenario_path = dir.join("scenario.toml");
    let text =
        qrm_plant::input_file::read_text(&scenario_path, qrm_plant::input_file::MAX_TEXT_BYTES)
            .map_err(io_err(&scenario_path))?;
    let bad = |e: &dyn std::fmt::Display| format_err(&scenario_path, 1, e.to_string());
    let mut scenario = Scenario::from_toml_str(&text, dir).map_err(|e| bad(&e))?;
    if scenario.dt_ns != run.dt_ns {
        scenario = scenario
            .with_dt(run.dt_ns as f64 / 1e9)
            .map_err(|e| bad(&e))?;
    }
    let log_err = |e: qrm_plant::FieldError| format_err(log.path(), 1, e.to_string());
    scenario.integrator = run.integrator.parse().map_err(log_err)?;
    scenario.inputs = run.inputs.parse().map_err(log_err)?;
    let rover_path = dir.join("rover.toml");
    let params =
        Params::load(&rover_path).map_err(|e| format_err(&rover_path, 1, e.to_string()))?;
    Ok((scenario, params))
}

/// Data rows of a CSV (lines after the header).
fn data_rows(path: &Path) -> Result<u64, ReplayError> {
    crate::run_folder::csv_rows(path).map_err(io_err(path))
}

/// What the folder check found.
struct FolderCheck {
    /// The run's steps (= the rows of both CSVs when `problems` is empty).
    steps: u64,
    /// Data rows of `trajectory.csv`.
    trajectory_rows: u64,
    /// What is not as the plant wrote it.
    problems: Vec<String>,
}

/// The folder check: both CSVs hold exactly the run's steps (`summary.json`,
/// else the log's records), and with `digests` every file `summary.json`
/// lists has its recorded length and SHA-256. A `summary.json` that is not
/// the plant's (not JSON, not an object, no `steps`) is an error; one whose
/// digests cannot be checked is a problem that only `--ignore-digests`
/// (`digests` false) passes.
fn check_folder(
    dir: &Path,
    log: &FlightLogReader,
    digests: bool,
) -> Result<FolderCheck, ReplayError> {
    let summary_path = dir.join("summary.json");
    let summary = read_summary(&summary_path)?;
    let (steps, from) = match &summary {
        Some(v) => (v.steps, "summary.json"),
        None => (log.len(), "steps.qlog"),
    };
    let mut problems = Vec::new();
    let mut trajectory_rows = 0;
    for name in ["trajectory.csv", "commands.csv"] {
        let rows = data_rows(&dir.join(name))?;
        if name == "trajectory.csv" {
            trajectory_rows = rows;
        }
        if rows != steps {
            problems.push(format!(
                "{name} has {rows} data rows; the run has {steps} steps ({from})"
            ));
        }
    }
    if digests {
        match &summary {
            Some(s) => problems.extend(digest_problems(dir, s.files.as_ref())),
            // A killed plant, or one whose disk filled, wrote none; a
            // folder may also have lost it: either way nothing vouches for
            // the files.
            None => problems.push(format!(
                "summary.json is missing ({}): the digests cannot be checked \
                 (--ignore-digests replays without them)",
                if log.closed() {
                    "its plant closed the log, so it wrote one unless its disk was full"
                } else {
                    "its plant was killed before writing one"
                }
            )),
        }
    }
    Ok(FolderCheck {
        steps,
        trajectory_rows,
        problems,
    })
}

/// What the folder check reads of `summary.json`.
struct SummaryFiles {
    steps: u64,
    /// `files`, if it is an object.
    files: Option<serde_json::Map<String, serde_json::Value>>,
}

/// `summary.json`, if the folder has one; an error naming it if it is not
/// a JSON object with the run's `steps`.
fn read_summary(path: &Path) -> Result<Option<SummaryFiles>, ReplayError> {
    let bytes = match qrm_plant::input_file::read_bytes(path, qrm_plant::input_file::MAX_TEXT_BYTES)
    {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err(path)(e)),
    };
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| format_err(path, 1, format!("not UTF-8 text ({e})")))?;
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format_err(path, e.line(), e.to_string()))?;
    let serde_json::Value::Object(mut o) = v else {
        return Err(format_err(
            path,
            1,
            "not a JSON object: not the plant's summary",
        ));
    };
    let steps = o.get("steps").and_then(|s| s.as_u64()).ok_or_else(|| {
        format_err(
            path,
            1,
            "no `steps` (a whole number): not the plant's summary",
        )
    })?;
    let files = match o.remove("files") {
        Some(serde_json::Value::Object(f)) => Some(f),
        _ => None,
    };
    Ok(Some(SummaryFiles { steps, files }))
}

/// Every file whose length or SHA-256 is not what `files` recorded, every
/// digested file present but not listed, and a `files` that is missing.
fn digest_problems(
    dir: &Path,
    files: Option<&serde_json::Map<String, serde_json::Value>>,
) -> Vec<String> {
    let Some(files) = files else {
        return vec![
            "summary.json has no `files` object: the digests cannot be checked \
             (--ignore-digests replays without them)"
                .into(),
        ];
    };
    let mut problems = Vec::new();
    for (name, want) in files {
        let want: crate::run_folder::FileDigest = match serde_json::from_value(want.clone()) {
            Ok(w) => w,
            Err(e) => {
                problems.push(format!("summary.json: files.{name}: {e}"));
                continue;
            }
        };
        match crate::run_folder::digest(&dir.join(name)) {
            Ok(got) if got == want => {}
            Ok(got) => problems.push(format!(
                "{name}: {} bytes, SHA-256 {}; summary.json recorded {} bytes, SHA-256 {}",
                got.bytes, got.sha256, want.bytes, want.sha256
            )),
            Err(e) => problems.push(format!("{name}: listed in summary.json, {e}")),
        }
    }
    for name in crate::run_folder::DIGESTED {
        if !files.contains_key(name) && std::fs::symlink_metadata(dir.join(name)).is_ok() {
            problems.push(format!(
                "{name}: in the folder, but summary.json records no digest of it"
            ));
        }
    }
    problems
}

/// What is not as the plant wrote it in the run folder `dir` of `log`:
/// row counts, and with `digests` every file's length and SHA-256 against
/// `summary.json` (an error if `summary.json` is not the plant's). Empty:
/// the folder is the run's.
pub fn folder_problems(
    dir: &Path,
    log: &FlightLogReader,
    digests: bool,
) -> Result<Vec<String>, ReplayError> {
    check_folder(dir, log, digests).map(|c| c.problems)
}

/// The recorded commands as a script, and the recorded trajectory to
/// compare with, both past their headers.
fn open_script_and_comparer(dir: &Path) -> Result<(CommandsScript, Comparer), ReplayError> {
    let cmd_path = dir.join("commands.csv");
    let traj_path = dir.join("trajectory.csv");
    let mut cmd_lines = open_lines(&cmd_path)?;
    match cmd_lines.next() {
        Some(Ok(h)) if h == COMMAND_COLUMNS => {}
        _ => {
            return Err(format_err(
                &cmd_path,
                1,
                format!("expected the header `{COMMAND_COLUMNS}`"),
            ))
        }
    }
    let mut traj_lines = open_lines(&traj_path)?;
    let header = match traj_lines.next() {
        Some(Ok(h)) => h,
        _ => return Err(format_err(&traj_path, 1, "no header")),
    };
    let script = CommandsScript {
        path: cmd_path,
        lines: cmd_lines,
        error: None,
    };
    let comparer = Comparer {
        path: traj_path,
        names: header.split(',').map(String::from).collect(),
        lines: traj_lines,
        line: String::with_capacity(400),
        rows: 0,
        first_difference: None,
        error: None,
    };
    Ok((script, comparer))
}

/// Replays `dir` and compares, after checking the folder (`digests`: the
/// files' SHA-256 too; without, a changed file is replayed to find where).
pub fn replay(dir: &Path, digests: bool) -> Result<ReplayReport, ReplayError> {
    let log = FlightLogReader::open(&dir.join(flight_log::FILE_NAME))?;
    let check = check_folder(dir, &log, digests)?;
    if !check.problems.is_empty() {
        return Ok(ReplayReport {
            problems: check.problems,
            steps: 0,
            recorded_rows: check.trajectory_rows,
            identical: false,
            first_difference: None,
        });
    }
    let (scenario, params) = load_inputs(dir, &log)?;
    let setup = Setup::new(params, &scenario)
        .map_err(|e| format_err(&dir.join("rover.toml"), 1, e.to_string()))?;
    // The check found commands.csv holding exactly the run's steps.
    let steps = check.steps;
    let (mut script, comparer) = open_script_and_comparer(dir)?;
    let road_too = log.header().run.road == Source::External;
    // An internal road passed the run's limits: it passes them again here
    // (the torque and an external plate come as applied, from the script).
    let cfg = RunConfig {
        limits: log.header().run.limits,
        ..RunConfig::offline(steps, scenario.dt_ns)
    };
    // The live-tuning changes act again where the run applied them (the
    // scenario's own `[[tune]]` among them: the log has every one).
    let schedule = crate::tuning::Schedule::from_log(&log)
        .map_err(|e| format_err(log.path(), 1, e.to_string()))?;
    let (outcome, mut cmp) = StepLoop::new(
        setup.plant,
        setup.inputs,
        &cfg,
        &Offline,
        &MonotonicClock,
        comparer,
    )
    .replaying(&mut script, road_too)
    .with_schedule(schedule)
    .run(&AtomicBool::new(false));
    if let Some(e) = script.error.take().or(cmp.error.take()) {
        return Err(e);
    }
    debug_assert!(!matches!(outcome.end, EndReason::ScriptEnded { .. }));
    let extra = cmp.lines.by_ref().count() as u64;
    Ok(ReplayReport {
        problems: Vec::new(),
        steps: outcome.counts.steps,
        recorded_rows: cmp.rows + extra,
        identical: cmp.first_difference.is_none() && extra == 0,
        first_difference: cmp.first_difference,
    })
}
