//! The plant service: one run of a scenario behind the iceoryx2 services,
//! from configuration to the run folder.
//!
//! Before the first step: the services, the run folder with copies of the
//! scenario and the rover, and the flight log preallocated for every step
//! (refused, with nothing left behind, when the disk lacks the room). After
//! the last one: the CSVs, the summary and the histograms, made from the log.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use qrm_plant::scenario::steps_in;
use qrm_plant::{FieldError, Params, RideMetrics, RideSummary, Scenario, Setup};
use serde::Serialize;

use crate::clock::MonotonicClock;
use crate::config::{rate_to_dt_ns, PlantConfig};
use crate::export::{export_csvs, ExportError};
use crate::flight_log::{self, FlightLog, FlightLogError, FlightLogReader, LogHeader, RunIdentity};
use crate::pacing::{PaceCounts, PacerConfig};
use crate::ports::{PlantPorts, ServiceError};
use crate::records::{LatencyRecords, SummaryJson};
use crate::run_folder::{histogram_summaries, write_atomic, write_summary};
use crate::step_loop::{wait_for_sources, EndReason, Mode, RunConfig, RunCounts, Source, StepLoop};
use crate::tuning::{Schedule, Settings};

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// The scenario (its road and controller are the internal sources).
    pub scenario: Scenario,
    /// Where it came from, for the summary.
    pub scenario_path: PathBuf,
    /// Rover parameters.
    pub params: Params,
    /// Where they came from, for the summary.
    pub rover: String,
    /// Service settings, flags already applied.
    pub config: PlantConfig,
    /// The run folder.
    pub record_dir: PathBuf,
    /// The interlocks were turned off by `--no-limits`.
    pub no_limits: bool,
    /// Replace a run already in `record_dir`.
    pub overwrite: bool,
    /// Lockstep: act the commands as this recorded realtime run did (`--delay-profile`).
    pub delay_profile: Option<PathBuf>,
}

/// Why a run could not start or finish its records.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// A setting is out of range.
    #[error("PlantError::Invalid: {0}")]
    Invalid(#[from] FieldError),
    /// The rover cannot be set up (parameters, equilibrium).
    #[error("PlantError::Setup: {0}")]
    Setup(#[from] qrm_plant::SimulationError),
    /// The services could not be set up.
    #[error("PlantError::Service: {0}")]
    Service(#[from] ServiceError),
    /// `--delay-profile` cannot be used.
    #[error("PlantError::Profile: {0}")]
    Profile(#[from] crate::step_loop::profile::DelayProfileError),
    /// Lockstep needs every external source connected.
    #[error("PlantError::SourcesMissing: no {0} publisher connected within connect_timeout_s; lockstep cannot start without it")]
    SourcesMissing(String),
    /// The flight log could not be made: no room for the run, or an OS error.
    #[error("PlantError::Log: {0}")]
    Log(#[from] FlightLogError),
    /// The scenario's `[[tune]]` schedule (or a resimulated run's changes) cannot be used.
    #[error("PlantError::Tune: {0}")]
    Tune(#[from] crate::tuning::ScheduleError),
    /// The CSVs could not be made from the log (it is kept: `qrm export`).
    #[error("PlantError::Export: {0}")]
    Export(#[from] ExportError),
    /// `--record` names a folder that holds another run.
    #[error("PlantError::RunExists: {} holds another run ({file}); choose another --record folder, or pass --overwrite to replace it", dir.display())]
    RunExists {
        /// The folder.
        dir: PathBuf,
        /// The file found.
        file: String,
    },
    /// Another plant is recording into the folder.
    #[error("PlantError::FolderInUse: {} is being recorded into by {holder}; choose another --record folder", dir.display())]
    FolderInUse {
        /// The folder.
        dir: PathBuf,
        /// Who holds its lock (`qrm-plant pid N`).
        holder: String,
    },
    /// The run folder could not be written.
    /// The run's steps are in its flight log, but the files made from it
    /// after the run (CSVs, histograms, summary) could not all be written.
    #[error(
        "PlantError::AfterRun: the run ({end}) and its {steps} steps are intact in {}; the files \
         made from them after the run could not all be written ({source}); make room, then \
         `qrm export {}` makes them from the log",
        dir.join(flight_log::FILE_NAME).display(), dir.display()
    )]
    AfterRun {
        /// The run folder.
        dir: PathBuf,
        /// Steps in the log.
        steps: u64,
        /// Why the run ended.
        end: EndReason,
        /// What failed.
        source: Box<PlantError>,
    },
    #[error("PlantError::Record: {}: {source}", dir.display())]
    Record {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The instance.
    pub instance: String,
    /// `realtime` or `lockstep`.
    pub mode: Mode,
    /// The step \[ns\].
    pub dt_ns: u64,
    /// 1e9 / dt_ns \[Hz\].
    pub rate_hz: f64,
    /// Steps the run was set up for.
    pub steps_planned: u64,
    /// Steps integrated (= rows in trajectory.csv = entries in the wake-up histogram in realtime).
    pub steps: u64,
    /// Rows written to trajectory.csv.
    pub trajectory_rows: u64,
    /// Why the run ended.
    pub end: EndReason,
    /// The signal that stopped it, if any.
    pub signal: Option<&'static str>,
    /// Wall time of the loop \[s\].
    pub wall_s: f64,
    /// Steps per wall second.
    pub achieved_rate_hz: f64,
    /// Injected command delays \[steps\] (lockstep).
    pub delay_steps: qrm_plant::DelaySteps,
    /// The realtime run whose delay profile this lockstep run replayed.
    pub delay_profile: Option<PathBuf>,
    /// Road source.
    pub road: Source,
    /// Damper source.
    pub damper: Source,
    /// Wait strategy (realtime).
    pub wait: String,
    /// Overrun policy (realtime).
    pub overrun_policy: String,
    /// Pacing counters.
    pub pace: PaceCounts,
    /// Step indices of the first 1000 overruns.
    pub overrun_steps: Vec<u64>,
    /// Loop counters.
    pub counts: RunCounts,
    /// Every histogram's percentiles.
    pub histograms: std::collections::BTreeMap<&'static str, SummaryJson>,
    /// Ride metrics over the scenario's window.
    pub ride: Option<RideSummary>,
    /// Scenario file.
    pub scenario: PathBuf,
    /// Rover parameters.
    pub rover: String,
    /// Integrator.
    pub integrator: String,
    /// Internal road sampling.
    pub inputs: String,
    /// What the OS granted of the real-time requests.
    pub realtime_setup: Vec<String>,
    /// How long the plant took to reach its first step.
    pub startup: Startup,
    /// Records in `steps.qlog` (= steps).
    pub log_records: u64,
    /// The live-tuning changes applied, in order (also `tuning.csv`);
    /// `counts.tuning` counts the requests.
    pub tuning: Vec<AppliedChange>,
    /// The command limits, timeouts and fallbacks in force (`"off"`: none).
    pub limits: crate::safety::Limits,
    /// The state watchdog in force.
    pub watchdog: crate::safety::Watchdog,
    /// Every interlock was turned off by `--no-limits`.
    pub no_limits: bool,
    /// The iceoryx2 configuration the services live under.
    pub iox_config: IoxConfigUsed,
    /// Length and SHA-256 of the run folder's data files (`qrm replay` checks them).
    pub files: std::collections::BTreeMap<String, crate::run_folder::FileDigest>,
}

/// The plant's start, as `summary.json` records it.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Startup {
    /// From the service's start to the loop's, less the wait for sources:
    /// the services, the run folder, the flight log, the loop's buffers
    /// (realtime: the first step follows `start_delay_ms` later) \[s\].
    pub setup_s: f64,
    /// Waiting for the external sources to connect \[s\].
    pub sources_wait_s: f64,
}

/// One live-tuning change, as `summary.json` lists it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AppliedChange {
    /// The first step the value acted over.
    pub step: u64,
    /// The tunable.
    pub name: String,
    /// The new value.
    pub value: f64,
    /// The value before.
    pub previous: f64,
    /// `schedule`, `request` or `recorded`.
    pub source: &'static str,
}

impl AppliedChange {
    /// The changes of a log.
    pub fn all(log: &FlightLogReader) -> Vec<AppliedChange> {
        log.changes()
            .iter()
            .map(|c| AppliedChange {
                step: c.step,
                name: c.name().to_string(),
                value: c.value,
                previous: c.previous,
                source: crate::tuning::ChangeSource::from_code(c.source)
                    .map_or("unknown", |s| s.name()),
            })
            .collect()
    }
}

/// The iceoryx2 configuration of a run, as `summary.json` records it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct IoxConfigUsed {
    /// `built-in` or the file given with `--iox-config`.
    pub source: String,
    /// iceoryx2's root folder.
    pub root_path: String,
    /// The prefix of its files.
    pub prefix: String,
}

impl IoxConfigUsed {
    /// This process's.
    pub fn now() -> IoxConfigUsed {
        let c = crate::ports::iox_config();
        IoxConfigUsed {
            source: crate::ports::iox_config_source().to_string(),
            root_path: c.global.root_path().to_string(),
            prefix: c.global.prefix.to_string(),
        }
    }
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// `summary.json`'s content.
    pub summary: RunSummary,
    /// The histograms.
    pub records: LatencyRecords,
    /// The run folder.
    pub dir: PathBuf,
}

/// A run folder name under `runs/` for `instance`, unique per start.
pub fn default_record_dir(instance: &str) -> PathBuf {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    Path::new("runs").join(format!("{instance}-{t}"))
}

/// The scenario with the config's rate and duration applied; its steps.
fn planned(opts: &PlantOptions) -> Result<(Scenario, u64), PlantError> {
    let cfg = &opts.config;
    let mut scenario = opts.scenario.clone();
    if let Some(rate) = cfg.rate_hz {
        let dt_ns = rate_to_dt_ns(rate)?;
        if dt_ns != scenario.dt_ns {
            scenario = scenario.with_dt(dt_ns as f64 / 1e9).map_err(|e| {
                FieldError::text(
                    "rate_hz",
                    rate.to_string(),
                    format!("a rate that fits the scenario: {e}"),
                )
            })?;
        }
    }
    let steps = match cfg.duration_s {
        Some(d) => steps_in(d, scenario.dt_ns)?,
        None => scenario.steps,
    };
    Ok((scenario, steps))
}

/// The profile of `dir` for a lockstep run of `scenario` with `cfg`.
fn delay_profile(
    cfg: &PlantConfig,
    scenario: &Scenario,
    dir: &Path,
) -> Result<crate::step_loop::profile::DelayProfile, PlantError> {
    let given = dir.display().to_string();
    let refuse =
        |allowed: &str| PlantError::Invalid(FieldError::text("delay_profile", &given, allowed));
    if cfg.mode != Mode::Lockstep {
        return Err(refuse(
            "a realtime run folder, replayed with --mode lockstep",
        ));
    }
    if cfg.delay_steps.is_some_and(|d| d.any()) || scenario.delay_steps.any() {
        return Err(refuse(
            "without --delay-steps (the profile says when each command acts)",
        ));
    }
    if cfg.road != Source::External && cfg.damper != Source::External {
        return Err(refuse(
            "a run with an external source (--road or --damper external)",
        ));
    }
    let p = crate::step_loop::profile::DelayProfile::load(dir)?;
    if p.dt_ns != scenario.dt_ns {
        return Err(refuse(&format!(
            "a run with the same step: it has dt {} ns, this run {} ns",
            p.dt_ns, scenario.dt_ns
        )));
    }
    Ok(p)
}

/// The interval of `latency.hlog`'s entries.
const HLOG_INTERVAL: std::time::Duration = std::time::Duration::from_secs(1);

/// The input sampling the run applied: an external road arrives sampled
/// (first-order hold of each command), whatever the scenario says.
fn inputs_applied(cfg: &PlantConfig, scenario: &Scenario) -> &'static str {
    match cfg.road {
        Source::External => qrm_plant::InputSampling::Sampled.name(),
        Source::Internal => scenario.inputs.name(),
    }
}

/// The ride-metric window cut to the run's length (`--duration-s` may be
/// shorter than the scenario); a run that ends before the window starts is
/// measured whole. `summary.json` `ride` records the window used.
pub fn window_within((start, end): (f64, f64), run_s: f64) -> (f64, f64) {
    let end = end.min(run_s);
    (if start < end { start } else { 0.0 }, end)
}

fn run_config(
    cfg: &PlantConfig,
    scenario: &Scenario,
    dt_ns: u64,
    steps: u64,
) -> Result<RunConfig, PlantError> {
    let delay = cfg.delay_in_force(cfg.delay_steps.unwrap_or(scenario.delay_steps))?;
    Ok(RunConfig {
        mode: cfg.mode,
        steps,
        road: cfg.road,
        damper: cfg.damper,
        pacer: PacerConfig {
            period_ns: dt_ns,
            wait: cfg.wait_strategy()?,
            policy: cfg.realtime.overrun,
            grace_steps: cfg.realtime.grace_steps,
        },
        lockstep_timeout_ns: (cfg.lockstep_timeout_ms * 1e6) as u64,
        stats_interval_ns: (cfg.stats_interval_ms * 1e6) as u64,
        start_delay_ns: (cfg.realtime.start_delay_ms * 1e6) as u64,
        limits: cfg.limits,
        watchdog: cfg.watchdog,
        delay,
    })
}

/// Bytes a run folder needs besides the log: the CSVs (rows of at most
/// ~330 and ~160 bytes) and the summary files.
fn export_bytes(steps: u64) -> u64 {
    steps * 500 + (1 << 20)
}

/// The run folder made ready before the first step.
struct RunFolder {
    dir: PathBuf,
    created: bool,
    /// Held for the run: a second plant cannot write here meanwhile.
    _lock: std::fs::File,
}

/// The lock file of a run folder in use (it names the holder).
pub const LOCK_FILE: &str = ".qrm-run.lock";
/// Files that say a folder holds a run.
const RUN_FILES: [&str; 4] = [
    flight_log::FILE_NAME,
    "summary.json",
    "trajectory.csv",
    "commands.csv",
];

/// Takes the folder's lock, or says who holds it.
fn lock_folder(dir: &Path) -> Result<std::fs::File, PlantError> {
    use std::io::{Read, Seek, Write};
    use std::os::fd::AsRawFd;
    let path = dir.join(LOCK_FILE);
    let io = |source| PlantError::Record {
        dir: dir.to_path_buf(),
        source,
    };
    let mut f = crate::run_folder::open_no_follow(
        &path,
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
        return Err(PlantError::FolderInUse {
            dir: dir.to_path_buf(),
            holder: holder.trim().to_string(),
        });
    }
    f.set_len(0).map_err(io)?;
    f.rewind().map_err(io)?;
    write!(f, "qrm-plant pid {}", std::process::id()).map_err(io)?;
    Ok(f)
}

/// The lock file goes with the writer, however the run ends.
impl Drop for RunFolder {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(self.dir.join(LOCK_FILE));
    }
}

impl RunFolder {
    /// Creates the folder, checks its room, writes the copies and the log.
    fn prepare(
        opts: &PlantOptions,
        scenario: &Scenario,
        identity: RunIdentity,
    ) -> Result<(RunFolder, FlightLog), PlantError> {
        let dir = opts.record_dir.clone();
        let record_err = |source| PlantError::Record {
            dir: dir.clone(),
            source,
        };
        let created = !dir.exists();
        if !created && !opts.overwrite {
            // A dangling link counts: it is something the run would replace.
            if let Some(f) = RUN_FILES
                .iter()
                .find(|f| std::fs::symlink_metadata(dir.join(f)).is_ok())
            {
                return Err(PlantError::RunExists {
                    dir,
                    file: f.to_string(),
                });
            }
        }
        std::fs::create_dir_all(&dir).map_err(record_err)?;
        let lock = lock_folder(&dir)?;
        let folder = RunFolder {
            dir,
            created,
            _lock: lock,
        };
        let steps = identity.steps_planned;
        let header = LogHeader::new(identity);
        let json_len = serde_json::to_vec(&header).map(|v| v.len()).unwrap_or(4096);
        let needed = flight_log::file_bytes(json_len, steps) + export_bytes(steps);
        let made = flight_log::check_space(&folder.dir, needed)
            .map_err(PlantError::from)
            .and_then(|_| folder.write_copies(scenario, &opts.params))
            .and_then(|_| {
                Ok(FlightLog::create(
                    &folder.dir.join(flight_log::FILE_NAME),
                    &header,
                    steps,
                )?)
            });
        match made {
            Ok(log) => Ok((folder, log)),
            Err(e) => {
                folder.undo();
                Err(e)
            }
        }
    }

    /// The inputs beside the records, for replay and export.
    fn write_copies(&self, scenario: &Scenario, params: &Params) -> Result<(), PlantError> {
        let err = |source| PlantError::Record {
            dir: self.dir.clone(),
            source,
        };
        let scenario_copy = toml::to_string(&scenario.file).unwrap_or_default();
        write_atomic(&self.dir.join("scenario.toml"), scenario_copy.as_bytes()).map_err(err)?;
        let rover_copy = toml::to_string(params).unwrap_or_default();
        write_atomic(&self.dir.join("rover.toml"), rover_copy.as_bytes()).map_err(err)
    }

    /// A run refused at start leaves nothing behind.
    fn undo(&self) {
        if self.created {
            let _ = std::fs::remove_dir_all(&self.dir);
        } else {
            for f in ["scenario.toml", "rover.toml", flight_log::FILE_NAME] {
                let _ = std::fs::remove_file(self.dir.join(f));
            }
        }
    }
}

/// A `[[tune]]` change at or after the run's last step (the run shortened
/// by `--duration-s`) is never applied: said (by `who`), not silently dropped.
pub fn note_tune_beyond_the_end(who: &str, scenario: &Scenario, steps: u64) {
    let beyond: Vec<String> = scenario
        .tune
        .iter()
        .filter(|e| e.at_step >= steps)
        .map(|e| format!("tune[{}] at_s = {} ({})", e.table, e.at_s, e.name))
        .collect();
    if !beyond.is_empty() {
        crate::note!(
            "{who}: the run ends at {} s, so {} of the scenario's [[tune]] changes will not be \
             applied: {}",
            steps as f64 * scenario.dt_ns as f64 * 1e-9,
            beyond.len(),
            beyond.join(", ")
        );
    }
}

/// The OS's real-time set-up on request, with the flight log's map kept
/// out of `mlock` and its keeper off the step's CPUs. One line per request.
fn realtime_setup(cfg: &PlantConfig, log: &FlightLog) -> Vec<String> {
    let mut granted = crate::rt::apply(&crate::rt::RtRequest {
        priority: cfg.realtime.priority,
        cpus: cfg.realtime.cpus.clone(),
        mlock: cfg.realtime.mlock,
        keep_unlocked: vec![log.map_range()],
    });
    if cfg.realtime.mlock {
        if let Err(e) = log.exempt_from_mlock() {
            granted.push(format!(
                "WARNING: the flight log stays locked ({e}): the resident size grows with the run"
            ));
        }
    }
    if let Err(e) = log.keep_upkeep_off(&cfg.realtime.cpus) {
        granted.push(format!(
            "WARNING: the flight log's keeper thread could not be kept off the step's CPUs ({e})"
        ));
    }
    granted
}

/// Runs the plant service once.
pub fn run_plant(opts: &PlantOptions, stop: &AtomicBool) -> Result<RunReport, PlantError> {
    let begun = std::time::Instant::now();
    let cfg = &opts.config;
    cfg.validate()?;
    let (scenario, mut steps) = planned(opts)?;
    let dt_ns = scenario.dt_ns;
    let profile = match &opts.delay_profile {
        Some(dir) => {
            let p = delay_profile(cfg, &scenario, dir)?;
            // A resimulation runs as long as the run it repeats.
            steps = steps.min(p.len());
            Some(p)
        }
        None => None,
    };
    let setup = Setup::new(opts.params, &scenario)?;
    let run_cfg = run_config(cfg, &scenario, dt_ns, steps)?;
    // A resimulation applies the changes its run applied (the scenario's
    // schedule among them); any other run its scenario's `[[tune]]`.
    let schedule = match &opts.delay_profile {
        Some(dir) => Schedule::from_log(&FlightLogReader::open(&dir.join(flight_log::FILE_NAME))?)?,
        None => {
            let start = Settings::at_start(&opts.params, &scenario.controller, &run_cfg);
            note_tune_beyond_the_end("qrm plant", &scenario, steps);
            Schedule::for_scenario(&scenario.tune, &start, &setup.plant)?
        }
    };
    let identity = RunIdentity {
        instance: cfg.instance.clone(),
        mode: cfg.mode,
        road: cfg.road,
        damper: cfg.damper,
        inputs: inputs_applied(cfg, &scenario).to_string(),
        limits: cfg.limits,
        ..RunIdentity::offline(
            &scenario,
            steps,
            &opts.scenario_path.display().to_string(),
            &opts.rover,
        )
    };
    let ports = PlantPorts::create(&cfg.instance)?;
    let (folder, log) = RunFolder::prepare(opts, &scenario, identity)?;
    let clock = MonotonicClock;
    let waiting = std::time::Instant::now();
    let missing = wait_for_sources(
        &ports,
        &run_cfg,
        &clock,
        (cfg.connect_timeout_s * 1e9) as u64,
        stop,
    );
    let sources_wait = waiting.elapsed();
    if !missing.is_empty()
        && cfg.mode == Mode::Lockstep
        && !stop.load(std::sync::atomic::Ordering::Relaxed)
    {
        drop(log);
        folder.undo();
        let names: Vec<&str> = missing.iter().map(|s| s.name()).collect();
        return Err(PlantError::SourcesMissing(names.join(" and ")));
    }
    let realtime_setup = if cfg.mode == Mode::Realtime {
        realtime_setup(cfg, &log)
    } else {
        Vec::new()
    };
    let started = std::time::SystemTime::now();
    let mut lp = StepLoop::new(setup.plant, setup.inputs, &run_cfg, &ports, &clock, log)
        .with_schedule(schedule);
    if let Some(p) = &profile {
        lp = lp.with_delay_profile(p);
    }
    let startup = Startup {
        setup_s: begun.elapsed().saturating_sub(sources_wait).as_secs_f64(),
        sources_wait_s: sources_wait.as_secs_f64(),
    };
    let (outcome, log) = lp.run(stop);
    // The loop is over: from here on nothing is in front of a deadline.
    let log_records = log.finish()?;
    // The steps are safe in the log; what follows is made from it, and a
    // failure here (a full disk) says so and how to make it again.
    let end = outcome.end;
    let made = (|| {
        let reader = FlightLogReader::open(&folder.dir.join(flight_log::FILE_NAME))?;
        let metrics = RideMetrics::new(
            window_within(scenario.metrics_window_s, steps as f64 * scenario.dt_s()),
            scenario.dt_s(),
            opts.params.a,
            &setup.equilibrium,
        );
        let exported = export_csvs(&reader, &folder.dir, Some(metrics))?;
        crate::run_folder::write_interval_log(&folder.dir, &reader, started, HLOG_INTERVAL)
            .map_err(|source| PlantError::Record {
                dir: folder.dir.clone(),
                source,
            })?;
        let run = FinishedRun {
            tuning: AppliedChange::all(&reader),
            steps_planned: steps,
            outcome,
            rows: exported.rows,
            ride: exported.ride,
            log_records,
            realtime_setup,
            startup,
        };
        finish_folder(opts, &scenario, &folder.dir, run)
    })();
    made.map_err(|source| PlantError::AfterRun {
        dir: folder.dir.clone(),
        steps: log_records,
        end,
        source: Box::new(source),
    })
}

/// What the loop and the export left for the summary.
struct FinishedRun {
    tuning: Vec<AppliedChange>,
    steps_planned: u64,
    outcome: crate::step_loop::RunOutcome,
    rows: u64,
    ride: Option<RideSummary>,
    log_records: u64,
    realtime_setup: Vec<String>,
    startup: Startup,
}

/// The `.hgrm`s, and last `summary.json` with every file's length and
/// SHA-256.
fn finish_folder(
    opts: &PlantOptions,
    scenario: &Scenario,
    dir: &Path,
    run: FinishedRun,
) -> Result<RunReport, PlantError> {
    let record_err = |source| PlantError::Record {
        dir: dir.to_path_buf(),
        source,
    };
    let records = &run.outcome.records;
    crate::run_folder::write_histograms(dir, records).map_err(record_err)?;
    let files = crate::run_folder::digests(dir).map_err(record_err)?;
    let (summary, records) = summarize(opts, scenario, run, files)?;
    write_summary(dir, &summary).map_err(record_err)?;
    Ok(RunReport {
        summary,
        records,
        dir: dir.to_path_buf(),
    })
}

/// `summary.json`'s content.
fn summarize(
    opts: &PlantOptions,
    scenario: &Scenario,
    run: FinishedRun,
    files: std::collections::BTreeMap<String, crate::run_folder::FileDigest>,
) -> Result<(RunSummary, LatencyRecords), PlantError> {
    let cfg = &opts.config;
    let outcome = run.outcome;
    let wall_s = outcome.wall_ns as f64 / 1e9;
    let dt_ns = scenario.dt_ns;
    let summary = RunSummary {
        instance: cfg.instance.clone(),
        mode: cfg.mode,
        dt_ns,
        rate_hz: 1e9 / dt_ns as f64,
        steps_planned: run.steps_planned,
        steps: outcome.counts.steps,
        trajectory_rows: run.rows,
        end: outcome.end,
        signal: crate::signals::received(),
        wall_s,
        achieved_rate_hz: if wall_s > 0.0 {
            outcome.counts.steps as f64 / wall_s
        } else {
            0.0
        },
        delay_steps: cfg.delay_in_force(cfg.delay_steps.unwrap_or(scenario.delay_steps))?,
        delay_profile: opts.delay_profile.clone(),
        road: cfg.road,
        damper: cfg.damper,
        wait: cfg.wait_strategy()?.to_string(),
        overrun_policy: format!("{:?}", cfg.realtime.overrun),
        pace: outcome.pace,
        overrun_steps: outcome.overrun_steps.iter().copied().take(1000).collect(),
        counts: outcome.counts,
        histograms: histogram_summaries(&outcome.records),
        ride: run.ride,
        scenario: opts.scenario_path.clone(),
        rover: opts.rover.clone(),
        integrator: scenario.integrator.name().to_string(),
        inputs: inputs_applied(cfg, scenario).to_string(),
        realtime_setup: run.realtime_setup,
        startup: run.startup,
        log_records: run.log_records,
        tuning: run.tuning,
        limits: cfg.limits,
        watchdog: cfg.watchdog,
        no_limits: opts.no_limits,
        iox_config: IoxConfigUsed::now(),
        files,
    };
    Ok((summary, outcome.records))
}
