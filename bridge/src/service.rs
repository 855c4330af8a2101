//! The plant service: one run of a scenario behind the iceoryx2 services,
//! from configuration to the run folder.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use qrm_plant::scenario::steps_in;
use qrm_plant::sim::initial_state;
use qrm_plant::{
    FieldError, InternalInputs, Model, Params, Plant, RideMetrics, RideSummary, Scenario,
};
use serde::Serialize;

use crate::clock::MonotonicClock;
use crate::config::{rate_to_dt_ns, PlantConfig};
use crate::pacing::{PaceCounts, PacerConfig};
use crate::records::{LatencyRecords, SummaryJson};
use crate::run_folder::{histogram_summaries, write_summary, Recorder};
use crate::runner::{run, wait_for_sources, EndReason, Mode, RunConfig, RunCounts, Source};
use crate::services::{PlantPorts, ServiceError};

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
}

/// Why a run could not start or finish its records.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// A setting is out of range.
    #[error("PlantError::Invalid: {0}")]
    Invalid(#[from] FieldError),
    /// The rover has no equilibrium to start from.
    #[error("PlantError::Equilibrium: {0}")]
    Equilibrium(#[from] qrm_plant::EquilibriumError),
    /// The services could not be set up.
    #[error("PlantError::Service: {0}")]
    Service(#[from] ServiceError),
    /// Lockstep needs every external source connected.
    #[error("PlantError::SourcesMissing: no {0} publisher connected within connect_timeout_s; lockstep cannot start without it")]
    SourcesMissing(String),
    /// The run folder could not be written.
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
    /// Times the recorder's channel was full.
    pub recorder_waits: u64,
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

/// Runs the plant service once.
pub fn run_plant(opts: &PlantOptions, stop: &AtomicBool) -> Result<RunReport, PlantError> {
    let cfg = &opts.config;
    cfg.validate()?;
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
    let dt_ns = scenario.dt_ns;
    let steps = match cfg.duration_s {
        Some(d) => steps_in(d, dt_ns)?,
        None => scenario.steps,
    };
    let model = Model::new(opts.params)?;
    let (x0, eq) = initial_state(&opts.params, &scenario)?;
    let plant = Plant::new(model, scenario.integrator, dt_ns, x0);
    let internal = InternalInputs::new(&scenario.road, scenario.controller, scenario.inputs, dt_ns);
    let wait = cfg.wait_strategy()?;
    let run_cfg = RunConfig {
        mode: cfg.mode,
        steps,
        road: cfg.road,
        damper: cfg.damper,
        pacer: PacerConfig {
            period_ns: dt_ns,
            wait,
            policy: cfg.realtime.overrun,
            grace_steps: cfg.realtime.grace_steps,
        },
        lockstep_timeout_ns: (cfg.lockstep_timeout_ms * 1e6) as u64,
        stats_interval_ns: (cfg.stats_interval_ms * 1e6) as u64,
        start_delay_ns: (cfg.realtime.start_delay_ms * 1e6) as u64,
        limits: cfg.limits,
        watchdog: cfg.watchdog,
    };

    let ports = PlantPorts::create(&cfg.instance)?;
    let clock = MonotonicClock;
    let missing = wait_for_sources(
        &ports,
        &run_cfg,
        &clock,
        (cfg.connect_timeout_s * 1e9) as u64,
        stop,
    );
    if !missing.is_empty()
        && cfg.mode == Mode::Lockstep
        && !stop.load(std::sync::atomic::Ordering::Relaxed)
    {
        return Err(PlantError::SourcesMissing(missing.join(" and ")));
    }
    let realtime_setup = if cfg.mode == Mode::Realtime {
        crate::rt::apply(&crate::rt::RtRequest {
            priority: cfg.realtime.priority,
            cpus: cfg.realtime.cpus.clone(),
            mlock: cfg.realtime.mlock,
        })
    } else {
        Vec::new()
    };
    let record_err = |source| PlantError::Record {
        dir: opts.record_dir.clone(),
        source,
    };
    let metrics = RideMetrics::new(
        scenario.metrics_window_s,
        scenario.dt_s(),
        opts.params.a,
        &eq,
    );
    let mut recorder = Recorder::create(&opts.record_dir, Some(metrics)).map_err(record_err)?;
    let started = std::time::SystemTime::now();
    let outcome = run(
        plant,
        internal,
        &ports,
        &run_cfg,
        &clock,
        stop,
        &mut recorder,
    );
    let waits = recorder.waits;
    let (rows, ride) = recorder.finish().map_err(record_err)?;
    let wall_s = outcome.wall_ns as f64 / 1e9;
    let summary = RunSummary {
        instance: cfg.instance.clone(),
        mode: cfg.mode,
        dt_ns,
        rate_hz: 1e9 / dt_ns as f64,
        steps_planned: steps,
        steps: outcome.counts.steps,
        trajectory_rows: rows,
        end: outcome.end.clone(),
        signal: crate::signals::received(),
        wall_s,
        achieved_rate_hz: if wall_s > 0.0 {
            outcome.counts.steps as f64 / wall_s
        } else {
            0.0
        },
        road: cfg.road,
        damper: cfg.damper,
        wait: wait.to_string(),
        overrun_policy: format!("{:?}", cfg.realtime.overrun),
        pace: outcome.pace,
        overrun_steps: outcome.overrun_steps.iter().copied().take(1000).collect(),
        counts: outcome.counts,
        histograms: histogram_summaries(&outcome.records),
        ride,
        scenario: opts.scenario_path.clone(),
        rover: opts.rover.clone(),
        integrator: scenario.integrator.name().to_string(),
        inputs: scenario.inputs.name().to_string(),
        realtime_setup,
        recorder_waits: waits,
    };
    write_summary(&opts.record_dir, &summary, &outcome.records).map_err(record_err)?;
    crate::run_folder::write_interval_log(
        &opts.record_dir,
        &outcome.records,
        started,
        std::time::Duration::from_nanos(outcome.wall_ns),
    )
    .map_err(record_err)?;
    // Keep a copy of the inputs beside the records, for replay.
    let scenario_copy = toml::to_string(&scenario.file).unwrap_or_default();
    let _ = crate::run_folder::write_atomic(
        &opts.record_dir.join("scenario.toml"),
        scenario_copy.as_bytes(),
    );
    let rover_copy = toml::to_string(&opts.params).unwrap_or_default();
    let _ =
        crate::run_folder::write_atomic(&opts.record_dir.join("rover.toml"), rover_copy.as_bytes());
    Ok(RunReport {
        summary,
        records: outcome.records,
        dir: opts.record_dir.clone(),
    })
}
