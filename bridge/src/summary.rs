//! What a finished plant run reports: `summary.json` and the report the
//! binary prints from.

use std::path::PathBuf;

use qrm_plant::RideSummary;
use serde::Serialize;

use crate::flight_log::FlightLogReader;
use crate::pacing::PaceCounts;
use crate::plan::RunPlan;
use crate::records::{LatencyRecords, SummaryJson};
use crate::run_folder::histogram_summaries;
use crate::step_loop::{EndReason, Mode, RunCounts, RunOutcome, Source};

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
        let c = qrm_protocol::ports::iox_config();
        IoxConfigUsed {
            source: qrm_protocol::ports::iox_config_source().to_string(),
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

/// What the loop and the export left for the summary.
pub struct FinishedRun {
    /// The changes applied.
    pub tuning: Vec<AppliedChange>,
    /// The loop's result.
    pub outcome: RunOutcome,
    /// Rows in `trajectory.csv`.
    pub rows: u64,
    /// Ride metrics.
    pub ride: Option<RideSummary>,
    /// Records in the log.
    pub log_records: u64,
    /// What the OS granted.
    pub realtime_setup: Vec<String>,
    /// The start-up times.
    pub startup: Startup,
}

/// `summary.json`'s content.
pub fn summarize(
    plan: &RunPlan,
    run: FinishedRun,
    files: std::collections::BTreeMap<String, crate::run_folder::FileDigest>,
) -> (RunSummary, LatencyRecords) {
    let (opts, scenario) = (&plan.options, &plan.scenario);
    let cfg = &opts.config;
    let outcome = run.outcome;
    let wall_s = outcome.wall_ns as f64 / 1e9;
    let dt_ns = scenario.dt_ns;
    let summary = RunSummary {
        instance: cfg.instance.clone(),
        mode: cfg.mode,
        dt_ns,
        rate_hz: 1e9 / dt_ns as f64,
        steps_planned: plan.steps,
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
        delay_steps: plan.delay_steps,
        delay_profile: opts.delay_profile.clone(),
        road: cfg.road,
        damper: cfg.damper,
        wait: cfg.wait_strategy().to_string(),
        overrun_policy: format!("{:?}", cfg.realtime.overrun),
        pace: outcome.pace,
        overrun_steps: outcome.overrun_steps.iter().copied().take(1000).collect(),
        counts: outcome.counts,
        histograms: histogram_summaries(&outcome.records),
        ride: run.ride,
        scenario: opts.scenario_path.clone(),
        rover: opts.rover.clone(),
        integrator: scenario.integrator.name().to_string(),
        inputs: crate::plan::inputs_applied(cfg, scenario).to_string(),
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
    (summary, outcome.records)
}
