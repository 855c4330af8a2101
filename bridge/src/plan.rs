//! A plant run resolved once. The service settings (the config file with
//! the flags applied), the scenario and the rover become one validated,
//! typed plan before anything is opened: the loop's [`RunConfig`] (its
//! [`WaitStrategy`](crate::pacing::WaitStrategy) typed), the steps, the
//! schedule of changes, the delay profile, the flight log's identity. The
//! run is then one straight line (`plant_service::run_plant`): open
//! the run folder, run the loop, finish the folder, report.

use std::path::{Path, PathBuf};
use std::time::Instant;

use qrm_plant::scenario::steps_in;
use qrm_plant::{DelaySteps, FieldError, Params, Scenario, Setup};

use crate::config::{rate_to_dt_ns, PlantConfig};
use crate::flight_log::{self, FlightLogError, FlightLogReader, RunIdentity};
use crate::pacing::PacerConfig;
use crate::run_config::RunConfig;
use crate::step_loop::profile::{DelayProfile, DelayProfileError};
use crate::tuning::{Schedule, ScheduleError, Settings};
use crate::words::{Mode, Source};

/// What a plant run is asked to do, before it is resolved.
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
    /// The interlocks were turned off (the run's summary says so).
    pub no_limits: bool,
    /// Replace a run already in `record_dir`.
    pub overwrite: bool,
    /// Lockstep: act the commands as this recorded realtime run did.
    pub delay_profile: Option<PathBuf>,
}

/// Why a run cannot be planned; nothing was opened.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// A setting is out of range.
    #[error("PlanError::Invalid: {0}")]
    Invalid(#[from] FieldError),
    /// The rover cannot be set up (parameters, equilibrium).
    #[error("PlanError::Setup: {0}")]
    Setup(#[from] qrm_plant::SimulationError),
    /// The delay profile cannot be used.
    #[error("PlanError::Profile: {0}")]
    Profile(#[from] DelayProfileError),
    /// The resimulated run's flight log cannot be read.
    #[error("PlanError::ProfileLog: {0}")]
    ProfileLog(#[from] FlightLogError),
    /// The scenario's `[[tune]]` schedule (or a resimulated run's changes)
    /// cannot be used.
    #[error("PlanError::Tune: {0}")]
    Tune(#[from] ScheduleError),
}

/// A run, resolved and validated.
pub struct RunPlan {
    /// What was asked.
    pub options: PlantOptions,
    /// The scenario at the run's rate.
    pub scenario: Scenario,
    /// Steps to run.
    pub steps: u64,
    /// The loop's settings.
    pub run: RunConfig,
    /// The plant at step 0, its internal sources and its equilibrium.
    pub setup: Setup,
    /// The changes applied at known steps.
    pub schedule: Schedule,
    /// Lockstep resimulation: when each command acts.
    pub profile: Option<DelayProfile>,
    /// The command delays in force \[steps\].
    pub delay_steps: DelaySteps,
    /// The run's identity, as the flight log's header records it.
    pub identity: RunIdentity,
    /// When the plan began to be resolved: the service's start, for
    /// `summary.json` `startup.setup_s`.
    pub begun: Instant,
}

impl RunPlan {
    /// Resolves `options` into a plan, or says what is wrong.
    pub fn resolve(options: PlantOptions) -> Result<RunPlan, PlanError> {
        let begun = Instant::now();
        let cfg = &options.config;
        cfg.validate()?;
        let (scenario, mut steps) = planned(cfg, &options.scenario)?;
        let profile = match &options.delay_profile {
            Some(dir) => {
                let p = delay_profile(cfg, &scenario, dir)?;
                // A resimulation runs as long as the run it repeats.
                steps = steps.min(p.len());
                Some(p)
            }
            None => None,
        };
        let setup = Setup::new(options.params, &scenario)?;
        let delay_steps = cfg.delay_in_force(cfg.delay_steps.unwrap_or(scenario.delay_steps))?;
        let run = run_config(cfg, scenario.dt_ns, steps, delay_steps)?;
        let schedule = schedule(&options, &scenario, &setup, &run)?;
        let identity = identity(&options, &scenario, steps);
        Ok(RunPlan {
            options,
            scenario,
            steps,
            run,
            setup,
            schedule,
            profile,
            delay_steps,
            identity,
            begun,
        })
    }

    /// The service settings.
    pub fn config(&self) -> &PlantConfig {
        &self.options.config
    }
}

/// The scenario with the config's rate and duration applied; its steps.
fn planned(cfg: &PlantConfig, scenario: &Scenario) -> Result<(Scenario, u64), FieldError> {
    let mut scenario = scenario.clone();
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
) -> Result<DelayProfile, PlanError> {
    let given = dir.display().to_string();
    let refuse =
        |allowed: &str| PlanError::Invalid(FieldError::text("delay_profile", &given, allowed));
    if cfg.mode != Mode::Lockstep {
        return Err(refuse("a realtime run folder, replayed in lockstep"));
    }
    if cfg.delay_steps.is_some_and(|d| d.any()) || scenario.delay_steps.any() {
        return Err(refuse(
            "without delay_steps (the profile says when each command acts)",
        ));
    }
    if cfg.road != Source::External && cfg.damper != Source::External {
        return Err(refuse("a run with an external source, road or damper"));
    }
    let p = DelayProfile::load(dir)?;
    if p.dt_ns != scenario.dt_ns {
        return Err(refuse(&format!(
            "a run with the same step: it has dt {} ns, this run {} ns",
            p.dt_ns, scenario.dt_ns
        )));
    }
    Ok(p)
}

/// The loop's settings for `cfg`.
fn run_config(
    cfg: &PlantConfig,
    dt_ns: u64,
    steps: u64,
    delay: DelaySteps,
) -> Result<RunConfig, FieldError> {
    Ok(RunConfig {
        mode: cfg.mode,
        steps,
        road: cfg.road,
        damper: cfg.damper,
        pacer: PacerConfig {
            period_ns: dt_ns,
            wait: cfg.wait_strategy(),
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

/// A resimulation applies the changes its run applied (the scenario's
/// schedule among them); any other run its scenario's `[[tune]]`.
fn schedule(
    options: &PlantOptions,
    scenario: &Scenario,
    setup: &Setup,
    run: &RunConfig,
) -> Result<Schedule, PlanError> {
    Ok(match &options.delay_profile {
        Some(dir) => Schedule::from_log(&FlightLogReader::open(&dir.join(flight_log::FILE_NAME))?)?,
        None => {
            let start = Settings::at_start(&options.params, &scenario.controller, run);
            note_tune_beyond_the_end("qrm plant", scenario, run.steps);
            Schedule::for_scenario(&scenario.tune, &start, &setup.plant)?
        }
    })
}

/// The input sampling the run applies: an external road arrives sampled
/// (first-order hold of each command), whatever the scenario says.
pub fn inputs_applied(cfg: &PlantConfig, scenario: &Scenario) -> &'static str {
    match cfg.road {
        Source::External => qrm_plant::InputSampling::Sampled.name(),
        Source::Internal => scenario.inputs.name(),
    }
}

fn identity(options: &PlantOptions, scenario: &Scenario, steps: u64) -> RunIdentity {
    let cfg = &options.config;
    RunIdentity {
        instance: cfg.instance.clone(),
        mode: cfg.mode,
        road: cfg.road,
        damper: cfg.damper,
        inputs: inputs_applied(cfg, scenario).to_string(),
        limits: cfg.limits,
        ..RunIdentity::offline(
            scenario,
            steps,
            &options.scenario_path.display().to_string(),
            &options.rover,
        )
    }
}

/// A `[[tune]]` change at or after the run's last step (the run shortened
/// by its duration) is never applied: said (by `who`), not silently dropped.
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
