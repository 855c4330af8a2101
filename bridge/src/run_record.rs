//! The folder a plant run records into, from before its first step to
//! after its last: opened (locked against a second plant, checked for room,
//! the scenario and rover copied beside the preallocated flight log), and
//! finished (the CSVs, the interval log, the histograms and, last,
//! `summary.json` with every file's digest), all made from the log.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use qrm_plant::RideMetrics;

use crate::export::{export_csvs, ExportError};
use crate::files::{open_no_follow, write_atomic};
use crate::flight_log::{self, FlightLog, FlightLogError, FlightLogReader, LogHeader};
use crate::plan::RunPlan;
use crate::run_folder::{
    digests, write_histograms, write_interval_log, write_summary, DIGESTED, LOCK_FILE,
};
use crate::step_loop::RunOutcome;
use crate::summary::{summarize, AppliedChange, FinishedRun, RunReport, Startup};

/// Why a run folder cannot be opened; nothing is left behind.
#[derive(Debug, thiserror::Error)]
pub enum FolderError {
    /// The folder holds another run.
    #[error("FolderError::RunExists: {} holds another run ({file})", dir.display())]
    RunExists {
        /// The folder.
        dir: PathBuf,
        /// The file found.
        file: String,
    },
    /// Another plant is recording into the folder.
    #[error("FolderError::InUse: {} is being recorded into by {holder}", dir.display())]
    InUse {
        /// The folder.
        dir: PathBuf,
        /// Who holds its lock (`qrm-plant pid N`).
        holder: String,
    },
    /// The flight log could not be made: no room for the run, or an OS error.
    #[error("FolderError::Log: {0}")]
    Log(#[from] FlightLogError),
    /// The folder could not be written.
    #[error("FolderError::Io: {}: {source}", dir.display())]
    Io {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Why the files made from a finished run's log could not all be written
/// (the log itself is intact: `qrm export` makes them again).
#[derive(Debug, thiserror::Error)]
pub enum FinishError {
    /// The log could not be read back.
    #[error("FinishError::Log: {0}")]
    Log(#[from] FlightLogError),
    /// The CSVs could not be made.
    #[error("FinishError::Export: {0}")]
    Export(#[from] ExportError),
    /// A summary file could not be written.
    #[error("FinishError::Io: {}: {source}", dir.display())]
    Io {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Files that say a folder holds a run.
const RUN_FILES: [&str; 4] = [
    flight_log::FILE_NAME,
    "summary.json",
    "trajectory.csv",
    "commands.csv",
];

/// The interval of `latency.hlog`'s entries.
const HLOG_INTERVAL: std::time::Duration = std::time::Duration::from_secs(1);

/// A run folder name under `runs/` for `instance`, by the UTC time of the
/// start (`runs/demo-20261221T141305Z`); a second start in the same second
/// gets `-2`, `-3`, ...
pub fn default_record_dir(instance: &str) -> PathBuf {
    let secs = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let base = format!("{instance}-{}", utc_stamp(secs));
    let runs = Path::new("runs");
    (1..)
        .map(|n| match n {
            1 => runs.join(&base),
            n => runs.join(format!("{base}-{n}")),
        })
        .find(|p| std::fs::symlink_metadata(p).is_err())
        .expect("some name is free")
}

/// `YYYYMMDDTHHMMSSZ` of `secs` after the Unix epoch (UTC, ISO 8601 basic).
pub fn utc_stamp(secs: u64) -> String {
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Howard Hinnant's days-to-civil, for days since 1970-01-01.
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Bytes a run folder needs besides the log: the CSVs (rows of at most
/// ~330 and ~160 bytes) and the summary files.
fn export_bytes(steps: u64) -> u64 {
    steps * 500 + (1 << 20)
}

/// The run folder, open for a run.
pub struct RunRecord {
    dir: PathBuf,
    created: bool,
    /// The run the folder held, set aside (an overwrite) until this one
    /// starts: a start refused puts it back whole.
    replaced: Option<PathBuf>,
    /// Held for the run: a second plant cannot write here meanwhile.
    _lock: std::fs::File,
}

/// A file a run writes into its folder (what an overwrite sets aside): the
/// digested files, the summary, the plots and the histograms.
fn is_run_file(name: &str) -> bool {
    DIGESTED.contains(&name)
        || ["summary.json", "trajectory.png", "latency.png"].contains(&name)
        || name.ends_with(".hgrm")
}

/// The lock file goes with the writer, however the run ends.
impl Drop for RunRecord {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(self.dir.join(LOCK_FILE));
    }
}

impl RunRecord {
    /// Creates the folder of `plan` (or takes the one there, locked against
    /// a second plant first), checks its room, writes the copies and the
    /// flight log. A run already there is refused, or with `overwrite` set
    /// aside until [`Self::started`].
    pub fn open(plan: &RunPlan) -> Result<(RunRecord, FlightLog), FolderError> {
        let dir = plan.options.record_dir.clone();
        let created = !dir.exists();
        std::fs::create_dir_all(&dir).map_err(|source| FolderError::Io {
            dir: dir.clone(),
            source,
        })?;
        let lock = lock_folder(&dir)?;
        let mut record = RunRecord {
            dir,
            created,
            replaced: None,
            _lock: lock,
        };
        if !created {
            // A dangling link counts: it is something the run would replace.
            let held = RUN_FILES
                .iter()
                .find(|f| std::fs::symlink_metadata(record.dir.join(f)).is_ok());
            match held {
                Some(f) if !plan.options.overwrite => {
                    let file = f.to_string();
                    let dir = record.dir.clone();
                    return Err(FolderError::RunExists { dir, file });
                }
                Some(_) => record.set_aside()?,
                None => {}
            }
        }
        match record.make_log(plan) {
            Ok(log) => Ok((record, log)),
            Err(e) => {
                record.undo();
                Err(e)
            }
        }
    }

    /// Moves the run the folder holds into `.qrm-replaced-<pid>/`, never
    /// through a link planted among its files.
    fn set_aside(&mut self) -> Result<(), FolderError> {
        let aside = self
            .dir
            .join(format!(".qrm-replaced-{}", std::process::id()));
        std::fs::create_dir(&aside).map_err(|e| self.io(e))?;
        self.replaced = Some(aside.clone());
        let entries = std::fs::read_dir(&self.dir).map_err(|e| self.io(e))?;
        for entry in entries {
            let entry = entry.map_err(|e| self.io(e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if !is_run_file(&name) {
                continue;
            }
            let from = entry.path();
            let linked = std::fs::symlink_metadata(&from).is_ok_and(|m| m.file_type().is_symlink());
            let moved = if linked {
                Err(std::io::Error::other(format!(
                    "{} is a symbolic link: refused, nothing is written through it (remove the link)",
                    from.display()
                )))
            } else {
                std::fs::rename(&from, aside.join(&name))
            };
            if let Err(e) = moved {
                self.put_back();
                return Err(self.io(e));
            }
        }
        Ok(())
    }

    /// The run set aside goes back into the folder.
    fn put_back(&mut self) {
        let Some(aside) = self.replaced.take() else {
            return;
        };
        if let Ok(entries) = std::fs::read_dir(&aside) {
            for entry in entries.flatten() {
                let _ = std::fs::rename(entry.path(), self.dir.join(entry.file_name()));
            }
        }
        let _ = std::fs::remove_dir(&aside);
    }

    /// The run has started: the run it replaces is gone for good.
    pub fn started(&mut self) {
        if let Some(aside) = self.replaced.take() {
            let _ = std::fs::remove_dir_all(aside);
        }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn io(&self, source: std::io::Error) -> FolderError {
        FolderError::Io {
            dir: self.dir.clone(),
            source,
        }
    }

    fn make_log(&self, plan: &RunPlan) -> Result<FlightLog, FolderError> {
        let steps = plan.identity.steps_planned;
        let header = LogHeader::new(plan.identity.clone());
        let json_len = serde_json::to_vec(&header).map_or(4096, |v| v.len());
        let needed = flight_log::file_bytes(json_len, steps) + export_bytes(steps);
        flight_log::check_space(&self.dir, needed)?;
        // The inputs beside the records, for replay and export.
        let scenario = toml::to_string(&plan.scenario.file).unwrap_or_default();
        write_atomic(&self.dir.join("scenario.toml"), scenario.as_bytes())
            .map_err(|e| self.io(e))?;
        let rover = toml::to_string(&plan.options.params).unwrap_or_default();
        write_atomic(&self.dir.join("rover.toml"), rover.as_bytes()).map_err(|e| self.io(e))?;
        let path = self.dir.join(flight_log::FILE_NAME);
        Ok(FlightLog::create(&path, &header, steps)?)
    }

    /// A run refused at start leaves nothing behind, and a run it was to
    /// replace as it was.
    pub fn undo(&mut self) {
        if self.created {
            let _ = std::fs::remove_dir_all(&self.dir);
        } else {
            for f in ["scenario.toml", "rover.toml", flight_log::FILE_NAME] {
                let _ = std::fs::remove_file(self.dir.join(f));
            }
            self.put_back();
        }
    }

    /// After the run: every file made from the log, `summary.json` last.
    pub fn finish(
        &self,
        plan: &RunPlan,
        outcome: RunOutcome,
        log_records: u64,
        (started, startup, realtime_setup): (SystemTime, Startup, Vec<String>),
    ) -> Result<RunReport, FinishError> {
        let io = |source| FinishError::Io {
            dir: self.dir.clone(),
            source,
        };
        let reader = FlightLogReader::open(&self.dir.join(flight_log::FILE_NAME))?;
        let s = &plan.scenario;
        let metrics = RideMetrics::new(
            window_within(s.metrics_window_s, plan.steps as f64 * s.dt_s()),
            s.dt_s(),
            plan.options.params.a,
            &plan.setup.equilibrium,
        );
        let exported = export_csvs(&reader, &self.dir, Some(metrics))?;
        write_interval_log(&self.dir, &reader, started, HLOG_INTERVAL).map_err(io)?;
        write_histograms(&self.dir, &outcome.records).map_err(io)?;
        let run = FinishedRun {
            tuning: AppliedChange::all(&reader),
            outcome,
            rows: exported.rows,
            ride: exported.ride,
            log_records,
            realtime_setup,
            startup,
        };
        let files = digests(&self.dir).map_err(io)?;
        let (summary, records) = summarize(plan, run, files);
        write_summary(&self.dir, &summary).map_err(io)?;
        Ok(RunReport {
            summary,
            records,
            dir: self.dir.clone(),
        })
    }
}

/// Takes the folder's lock, or says who holds it.
fn lock_folder(dir: &Path) -> Result<std::fs::File, FolderError> {
    use std::io::{Read, Seek, Write};
    use std::os::fd::AsRawFd;
    let io = |source| FolderError::Io {
        dir: dir.to_path_buf(),
        source,
    };
    let mut f = open_no_follow(
        &dir.join(LOCK_FILE),
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false),
    )
    .map_err(io)?;
    // SAFETY: an open descriptor.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let mut holder = String::new();
        let _ = f.read_to_string(&mut holder);
        return Err(FolderError::InUse {
            dir: dir.to_path_buf(),
            holder: holder.trim().to_string(),
        });
    }
    f.set_len(0).map_err(io)?;
    f.rewind().map_err(io)?;
    write!(f, "qrm-plant pid {}", std::process::id()).map_err(io)?;
    Ok(f)
}

/// The ride-metric window cut to the run's length (a run may be shorter
/// than the scenario); a run that ends before the window starts is
/// measured whole. `summary.json` `ride` records the window used.
pub fn window_within((start, end): (f64, f64), run_s: f64) -> (f64, f64) {
    let end = end.min(run_s);
    (if start < end { start } else { 0.0 }, end)
}

#[cfg(test)]
mod tests {
    use super::utc_stamp;

    #[test]
    fn utc_stamps_are_civil_time() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        // 2026-12-21 14:13:05 UTC.
        assert_eq!(utc_stamp(1_797_862_385), "20261221T141305Z");
        // A leap day, and the last second of a century's non-leap year.
        assert_eq!(utc_stamp(951_782_400), "20000229T000000Z");
        assert_eq!(utc_stamp(4_107_542_399), "21000228T235959Z");
    }
}
