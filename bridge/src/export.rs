//! The run folder made from the flight log, after the last step (or by
//! `qrm export` for a run that was killed): `trajectory.csv`,
//! `commands.csv`, the ride metrics and every histogram.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use qrm_plant::trajectory::{format_f64, TrajectoryWriter};
use qrm_plant::{RideMetrics, RideSummary, Sample};

use crate::flight_log::{FlightLogError, FlightLogReader, LogRecord};
pub use crate::records::record_step;
use crate::records::LatencyRecords;

/// Columns of `commands.csv`.
pub const COMMAND_COLUMNS: &str =
    "step,t_s,u_m,u_dot_m_s,t_a_nm,road_seq,road_answers_step,damper_seq,damper_answers_step,flags";

/// Why a run folder could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The log is missing or not readable.
    #[error("ExportError::Log: {0}")]
    Log(#[from] FlightLogError),
    /// The log holds fewer steps than an existing CSV of the folder:
    /// rewriting it would lose rows.
    #[error(
        "ExportError::FewerRows: {} has {existing} rows and the log {log} steps; it is kept \
         (with --force it is replaced by the log's {log})", path.display()
    )]
    FewerRows {
        /// The CSV.
        path: PathBuf,
        /// Its rows now.
        existing: u64,
        /// The log's complete records.
        log: u64,
    },
    /// A file could not be written.
    #[error("ExportError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
}

/// What an export wrote.
#[derive(Debug, Clone)]
pub struct Exported {
    /// Rows in each CSV (= complete records in the log).
    pub rows: u64,
    /// Ride metrics over the scenario's window, if asked for.
    pub ride: Option<RideSummary>,
}

/// Writes `path` through a temporary file renamed into place at the end.
fn write_via_temp(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> Result<(), ExportError> {
    let err = |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    };
    let (tmp, file) = crate::run_folder::create_temp(path).map_err(err)?;
    let result = (|| {
        let mut w = BufWriter::with_capacity(1 << 20, file);
        f(&mut w)?;
        w.into_inner().map_err(|e| e.into_error())?.sync_data()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(err)
}

/// Writes the trajectory CSV to `w`, calling `each` with every row's sample.
pub fn trajectory_to<W: Write>(
    log: &FlightLogReader,
    w: W,
    each: &mut dyn FnMut(&Sample),
) -> io::Result<()> {
    let mut t = TrajectoryWriter::new(w)?;
    for r in log.records() {
        let s = r.sample();
        t.write(&s)?;
        each(&s);
    }
    t.finish().map(|_| ())
}

/// Writes the trajectory CSV file, calling `each` with every row's sample.
pub fn write_trajectory(
    log: &FlightLogReader,
    path: &Path,
    each: &mut dyn FnMut(&Sample),
) -> Result<u64, ExportError> {
    write_via_temp(path, |w| trajectory_to(log, w, each))?;
    Ok(log.len())
}

/// One `commands.csv` row, newline included, into `line`.
pub fn format_command_row(r: &LogRecord, buf: &mut ryu::Buffer, line: &mut String) {
    use std::fmt::Write as _;
    line.clear();
    let _ = write!(line, "{}", r.step);
    let t_s = r.t_ns as f64 / 1e9;
    for v in [t_s, r.inputs[0], r.inputs[1], r.inputs[2]] {
        line.push(',');
        line.push_str(format_f64(buf, v));
    }
    let _ = writeln!(
        line,
        ",{},{},{},{},{}",
        r.road_seq, r.road_answers_step, r.damper_seq, r.damper_answers_step, r.flags
    );
}

/// Writes `commands.csv`: what was applied at each step, after limits and
/// fallbacks, enough to replay the run.
pub fn write_commands(log: &FlightLogReader, path: &Path) -> Result<u64, ExportError> {
    write_via_temp(path, |w| {
        writeln!(w, "{COMMAND_COLUMNS}")?;
        let mut buf = ryu::Buffer::new();
        let mut line = String::with_capacity(256);
        for r in log.records() {
            format_command_row(&r, &mut buf, &mut line);
            w.write_all(line.as_bytes())?;
        }
        Ok(())
    })?;
    Ok(log.len())
}

/// The header of `tuning.csv`.
pub const TUNING_COLUMNS: &str = "step,t_s,name,value,previous,source";

/// `tuning.csv`: the live-tuning changes the run applied, one row each
/// (`source`: schedule, request or recorded); written only when there are.
pub fn write_tuning(log: &FlightLogReader, path: &Path) -> Result<usize, ExportError> {
    let changes = log.changes();
    if changes.is_empty() {
        return Ok(0);
    }
    let dt = log.header().dt_ns;
    write_via_temp(path, |w| {
        writeln!(w, "{TUNING_COLUMNS}")?;
        let mut buf = ryu::Buffer::new();
        for c in &changes {
            let source =
                crate::tuning::ChangeSource::from_code(c.source).map_or("unknown", |s| s.name());
            let t_s = c.step as f64 * dt as f64 / 1e9;
            write!(w, "{},{},{},", c.step, buf.format(t_s), c.name())?;
            write!(w, "{},", buf.format(c.value))?;
            writeln!(w, "{},{source}", buf.format(c.previous))?;
        }
        Ok(())
    })?;
    Ok(changes.len())
}

/// Every histogram, rebuilt from the records' timing fields (the same
/// values the loop recorded, so the same histograms).
pub fn rebuild_histograms(log: &FlightLogReader) -> LatencyRecords {
    let mut h = LatencyRecords::new();
    let dt = log.header().dt_ns;
    for r in log.records() {
        record_step(&mut h, &r, dt);
    }
    h
}

/// Writes both CSVs of `dir` from its log, with the ride metrics if given.
pub fn export_csvs(
    log: &FlightLogReader,
    dir: &Path,
    metrics: Option<RideMetrics>,
) -> Result<Exported, ExportError> {
    let mut metrics = metrics;
    let rows = write_trajectory(log, &dir.join("trajectory.csv"), &mut |s| {
        if let Some(m) = metrics.as_mut() {
            m.push(s);
        }
    })?;
    write_commands(log, &dir.join("commands.csv"))?;
    write_tuning(log, &dir.join("tuning.csv"))?;
    Ok(Exported {
        rows,
        ride: metrics.map(|m| m.summary()),
    })
}

/// What `qrm export` made of a run folder.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportReport {
    /// The folder.
    pub dir: PathBuf,
    /// Rows written to each CSV.
    pub rows: u64,
    /// Steps the run was set up for.
    pub steps_planned: u64,
    /// The plant closed its log after its last step (false: it was killed).
    pub closed: bool,
    /// Ride metrics, when the folder holds the scenario and rover copies.
    pub ride: Option<RideSummary>,
    /// Every histogram's percentiles, rebuilt from the records.
    pub histograms: std::collections::BTreeMap<&'static str, crate::records::SummaryJson>,
}

/// The ride metrics of a run folder's scenario and rover copies, if they load.
fn folder_metrics(dir: &Path, dt_ns: u64) -> Option<RideMetrics> {
    let text = std::fs::read_to_string(dir.join("scenario.toml")).ok()?;
    let mut scenario = qrm_plant::Scenario::from_toml_str(&text, dir).ok()?;
    if scenario.dt_ns != dt_ns {
        scenario = scenario.with_dt(dt_ns as f64 / 1e9).ok()?;
    }
    let params = qrm_plant::Params::load(&dir.join("rover.toml")).ok()?;
    let setup = qrm_plant::Setup::new(params, &scenario).ok()?;
    Some(RideMetrics::new(
        scenario.metrics_window_s,
        scenario.dt_s(),
        params.a,
        &setup.equilibrium,
    ))
}

/// Removes the lock file a killed plant left, if nobody holds it.
fn clear_stale_lock(dir: &Path) {
    use std::os::fd::AsRawFd;
    let path = dir.join(crate::run_folder::LOCK_FILE);
    if let Ok(f) = std::fs::File::open(&path) {
        // SAFETY: an open descriptor.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
            let _ = std::fs::remove_file(&path);
        }
    }
}

/// `qrm export RUN_DIR`: the CSVs, `.hgrm` files and `latency.hlog` of a
/// run folder from its log. A CSV with more rows than the log has steps is
/// kept unless `force`.
pub fn export_run(dir: &Path, force: bool) -> Result<ExportReport, ExportError> {
    clear_stale_lock(dir);
    let log = FlightLogReader::open(&dir.join(crate::flight_log::FILE_NAME))?;
    if !force {
        for name in ["trajectory.csv", "commands.csv"] {
            let path = dir.join(name);
            // A CSV not there (or not a file, replaced by the export) has none.
            let existing = crate::run_folder::csv_rows(&path).unwrap_or(0);
            if existing > log.len() {
                return Err(ExportError::FewerRows {
                    path,
                    existing,
                    log: log.len(),
                });
            }
        }
    }
    let metrics = folder_metrics(dir, log.header().dt_ns);
    let exported = export_csvs(&log, dir, metrics)?;
    let records = rebuild_histograms(&log);
    for (name, h) in records.named() {
        let path = dir.join(format!("{name}.hgrm"));
        crate::run_folder::write_atomic(
            &path,
            crate::records::percentile_distribution(h, 1.0).as_bytes(),
        )
        .map_err(|source| ExportError::Io { path, source })?;
    }
    if log.header().run.mode != crate::words::Mode::Offline {
        let started = std::time::UNIX_EPOCH
            + std::time::Duration::from_nanos(log.header().run.started_unix_ns);
        crate::run_folder::write_interval_log(
            dir,
            &log,
            started,
            std::time::Duration::from_secs(1),
        )
        .map_err(|source| ExportError::Io {
            path: dir.join("latency.hlog"),
            source,
        })?;
    }
    Ok(ExportReport {
        dir: dir.to_path_buf(),
        rows: exported.rows,
        steps_planned: log.header().run.steps_planned,
        closed: log.closed(),
        ride: exported.ride,
        histograms: crate::run_folder::histogram_summaries(&records),
    })
}
