//! The plant service: one run of a [`RunPlan`] behind the iceoryx2
//! services, in one straight line. Before the first step: the services,
//! the run folder ([`RunRecord::open`]: the copies of the scenario and the
//! rover, the flight log preallocated, refused with nothing left behind
//! when the disk lacks the room), the external sources awaited, the OS's
//! real-time set-up. Then the loop. After the last step: the folder
//! finished from the log ([`RunRecord::finish`]), and the report.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Instant, SystemTime};

use qrm_protocol::clock::MonotonicClock;
use qrm_protocol::ports::{PlantPorts, ServiceError};

pub use crate::plan::{note_tune_beyond_the_end, PlanError, PlantOptions, RunPlan};
pub use crate::run_record::{default_record_dir, window_within, FinishError, FolderError};
pub use crate::summary::{AppliedChange, IoxConfigUsed, RunReport, RunSummary, Startup};

use crate::config::PlantConfig;
use crate::flight_log::{self, FlightLog, FlightLogError};
use crate::run_record::RunRecord;
use crate::step_loop::{wait_for_sources, EndReason, Mode, StepLoop};

/// Why a planned run could not start or finish its records.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// The services could not be set up.
    #[error("PlantError::Service: {0}")]
    Service(#[from] ServiceError),
    /// The run folder could not be opened.
    #[error("PlantError::Folder: {0}")]
    Folder(#[from] FolderError),
    /// Lockstep needs every external source connected.
    #[error("PlantError::SourcesMissing: no {0} publisher connected within connect_timeout_s; lockstep cannot start without it")]
    SourcesMissing(String),
    /// The flight log could not be closed after the run.
    #[error("PlantError::Log: {0}")]
    Log(#[from] FlightLogError),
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
        source: FinishError,
    },
}

/// Runs the plant service once, as `plan` says.
pub fn run_plant(mut plan: RunPlan, stop: &AtomicBool) -> Result<RunReport, PlantError> {
    let cfg = plan.config();
    let ports = PlantPorts::create(&cfg.instance)?;
    let (mut record, log) = RunRecord::open(&plan)?;
    let clock = MonotonicClock;
    let waiting = Instant::now();
    let connect_ns = (cfg.connect_timeout_s * 1e9) as u64;
    let missing = wait_for_sources(&ports, &plan.run, &clock, connect_ns, stop);
    let sources_wait = waiting.elapsed();
    if !missing.is_empty() && cfg.mode == Mode::Lockstep && !stop.load(Ordering::Relaxed) {
        drop(log);
        record.undo();
        let names: Vec<&str> = missing.iter().map(|s| s.name()).collect();
        return Err(PlantError::SourcesMissing(names.join(" and ")));
    }
    record.started();
    let realtime_setup = match cfg.mode {
        Mode::Realtime => realtime_setup(cfg, &log),
        _ => Vec::new(),
    };
    let started = SystemTime::now();
    let setup = plan.setup.clone();
    let mut lp = StepLoop::new(setup.plant, setup.inputs, &plan.run, &ports, &clock, log)
        .with_schedule(std::mem::take(&mut plan.schedule));
    if let Some(p) = &plan.profile {
        lp = lp.with_delay_profile(p);
    }
    let startup = Startup {
        setup_s: plan
            .begun
            .elapsed()
            .saturating_sub(sources_wait)
            .as_secs_f64(),
        sources_wait_s: sources_wait.as_secs_f64(),
    };
    let (outcome, log) = lp.run(stop);
    // The loop is over: from here on nothing is in front of a deadline.
    let log_records = log.finish()?;
    // The steps are safe in the log; what follows is made from it, and a
    // failure here (a full disk) says so and how to make it again.
    let end = outcome.end;
    record
        .finish(
            &plan,
            outcome,
            log_records,
            (started, startup, realtime_setup),
        )
        .map_err(|source| PlantError::AfterRun {
            dir: record.dir().to_path_buf(),
            steps: log_records,
            end,
            source,
        })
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
