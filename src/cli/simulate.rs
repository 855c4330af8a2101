//! `qrm simulate`: an offline run of a scenario.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::ProgressBar;
use qrm_bridge::export::{trajectory_to, write_trajectory};
use qrm_bridge::flight_log::{
    ChangeRecord, FlightLog, FlightLogReader, LogHeader, LogRecord, RunIdentity, StepSink,
};
use qrm_bridge::plant_service::{note_tune_beyond_the_end, window_within};
use qrm_bridge::run_folder::{check_output, temp_path, OutputKind};
use qrm_bridge::safety::Limits;
use qrm_bridge::step_loop::{EndReason, RunConfig, RunCounts, RunOutcome, StepLoop};
use qrm_bridge::tuning::{Schedule, Settings};
use qrm_plant::road::load_phases;
use qrm_plant::{DelaySteps, Params, RideMetrics, RideSummary, Sample, Scenario, Setup};
use qrm_view::figures::TrajectoryPlot;
use qrm_view::limits::limits_line;
use qrm_view::table::ride_table;
use serde_json::json;

use super::args::SimulateArgs;
use super::shared::{load_rover, progress_bar};

/// The run as planned from the flags.
struct Planned {
    params: Params,
    rover: String,
    scenario: Scenario,
    steps: u64,
    limits: Limits,
    delay: DelaySteps,
    /// The CSV goes to standard output (`--out -`).
    to_stdout: bool,
}

/// Exit status 0, or 1 when the run stopped for an e-stop (a fault, as in `qrm plant`).
pub fn run(a: &SimulateArgs) -> Result<i32> {
    let plan = plan(a)?;
    let setup = Setup::new(plan.params, &plan.scenario).context("cannot start the simulation")?;
    let eq = setup.equilibrium;
    // As `qrm plant --duration-s`: the ride window cut to the run, and the
    // scenario's changes past its end named.
    let s = &plan.scenario;
    let window_s = window_within(s.metrics_window_s, plan.steps as f64 * s.dt_s());
    note_tune_beyond_the_end("qrm simulate", s, plan.steps);
    let log_path = log_path(a, plan.to_stdout)?;
    let ran = step_loop(a, &plan, setup, &log_path).and_then(|outcome| {
        let metrics = RideMetrics::new(window_s, s.dt_s(), plan.params.a, &eq);
        let plot = TrajectoryPlot::new(plan.steps, eq.z_st_m);
        let written = write_csv(a, plan.to_stdout, &log_path, metrics, plot)
            .with_context(|| format!("cannot write {}", a.out.display()))?;
        Ok((outcome, written))
    });
    let _ = std::fs::remove_file(&log_path);
    let (outcome, (metrics, plot)) = ran?;
    let dt_s = plan.scenario.dt_s();
    match outcome.end {
        EndReason::EStop { step, cause, value } => {
            eprintln!(
                "qrm simulate: e-stop in step {step} (t = {} s): {cause} ({value}); the trajectory up to it is in {}",
                step as f64 * dt_s,
                a.out.display()
            );
            return Ok(1);
        }
        EndReason::Stopped => eprintln!(
            "qrm simulate: stopped by {} after {} of {} steps; the trajectory so far is in {}",
            qrm_bridge::signals::received().unwrap_or("a signal"),
            outcome.counts.steps,
            plan.steps,
            a.out.display()
        ),
        _ => {}
    }
    if let Some(png) = &a.plot {
        let s = &plan.scenario;
        let title = format!(
            "{} ({}, {}, {})",
            a.scenario.display(),
            s.road.kind(),
            s.integrator,
            s.inputs
        );
        plot.draw(png, &title)?;
    }
    // With the CSV on standard output, the report goes to standard error.
    let mut out: Box<dyn Write> = if plan.to_stdout {
        Box::new(std::io::stderr())
    } else {
        Box::new(std::io::stdout())
    };
    report(&mut out, a, &plan, &outcome.counts, &metrics.summary())?;
    Ok(0)
}

/// The scenario with the flags' overrides, the rover, the limits and delays.
fn plan(a: &SimulateArgs) -> Result<Planned> {
    let (params, rover) = load_rover(&a.rover)?;
    let mut scenario = Scenario::load(&a.scenario).context("cannot use the scenario")?;
    if let Some(dt) = a.dt {
        scenario = scenario.with_dt(dt).with_context(|| {
            format!(
                "--dt {} does not fit the scenario",
                qrm_plant::error::show_number(dt)
            )
        })?;
    }
    if let Some(i) = a.integrator {
        scenario.integrator = i;
    }
    if let Some(i) = a.inputs {
        scenario.inputs = i;
    }
    if let Some(path) = &a.phases {
        let phases = load_phases(path).context("cannot use --phases")?;
        scenario
            .replace_phases(phases)
            .context("cannot use --phases")?;
    }
    // `-`: the CSV goes to standard output, everything else to standard error.
    let to_stdout = a.out.as_os_str() == "-";
    if !to_stdout {
        check_output(&a.out, OutputKind::File).context("--out")?;
    }
    if let Some(png) = &a.plot {
        check_output(png, OutputKind::File).context("--plot")?;
    }
    let steps = match a.duration_s {
        Some(d) => qrm_plant::scenario::steps_in(d, scenario.dt_ns).context("--duration-s")?,
        None => scenario.steps,
    };
    // The internal sources pass the limits a `qrm plant` with the same
    // settings applies (so lockstep equals offline where they bite too).
    let limits = match (a.no_limits, &a.config) {
        (true, _) => Limits::none(),
        (false, Some(p)) => {
            qrm_bridge::config::PlantConfig::load(p)
                .context("--config")?
                .limits
        }
        (false, None) => qrm_bridge::config::PlantConfig::default().limits,
    };
    let delay = a
        .delay_steps
        .unwrap_or(scenario.delay_steps)
        .resolve(true)
        .context("--delay-steps")?;
    Ok(Planned {
        params,
        rover,
        scenario,
        steps,
        limits,
        delay,
        to_stdout,
    })
}

/// The flight log's file: beside the CSV, or in the temporary folder for
/// a CSV on standard output.
fn log_path(a: &SimulateArgs, to_stdout: bool) -> Result<PathBuf> {
    if to_stdout {
        return Ok(temp_path(&std::env::temp_dir().join("qrm-simulate.qlog")));
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(temp_path(&a.out.with_extension("qlog")))
}

/// The CSV from the flight log at `log_path`; the ride metrics and the
/// plot's points taken on the way.
fn write_csv(
    a: &SimulateArgs,
    to_stdout: bool,
    log_path: &Path,
    mut metrics: RideMetrics,
    mut plot: TrajectoryPlot,
) -> Result<(RideMetrics, TrajectoryPlot)> {
    let reader = FlightLogReader::open(log_path)?;
    let mut push = |x: &Sample| {
        metrics.push(x);
        plot.push(x);
    };
    if to_stdout {
        let out = std::io::BufWriter::with_capacity(1 << 20, std::io::stdout().lock());
        trajectory_to(&reader, out, &mut push)?;
    } else {
        write_trajectory(&reader, &a.out, &mut push)?;
    }
    Ok((metrics, plot))
}

/// The plant's own step loop, with the IPC side swapped out
/// (Mode::Offline), into a flight log at `log_path`, closed after the last
/// step; the CSV is made from it.
fn step_loop(
    a: &SimulateArgs,
    plan: &Planned,
    setup: Setup,
    log_path: &Path,
) -> Result<RunOutcome> {
    let (s, steps) = (&plan.scenario, plan.steps);
    let identity = RunIdentity {
        limits: plan.limits,
        ..RunIdentity::offline(s, steps, &a.scenario.display().to_string(), &plan.rover)
    };
    let log = FlightLog::create(log_path, &LogHeader::new(identity), steps)
        .with_context(|| format!("cannot record the run beside {}", a.out.display()))?;
    let stop = qrm_bridge::signals::install();
    let cfg = RunConfig {
        delay: plan.delay,
        limits: plan.limits,
        ..RunConfig::offline(steps, s.dt_ns)
    };
    let start = Settings::at_start(&plan.params, &s.controller, &cfg);
    let schedule =
        Schedule::for_scenario(&s.tune, &start, &setup.plant).context("the scenario's [[tune]]")?;
    let sink = Progress {
        log,
        // A short run ends before a bar could say anything.
        bar: match steps {
            0..500_000 => ProgressBar::hidden(),
            _ => progress_bar(steps, "{bar:40} {pos}/{len} steps, {eta} left"),
        },
    };
    let (outcome, Progress { log, bar }) = StepLoop::offline(setup, &cfg, sink)
        .with_schedule(schedule)
        .run(stop);
    bar.finish_and_clear();
    log.finish()
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    Ok(outcome)
}

/// The run's report: JSON, or the text and the ride metrics' table.
fn report(
    out: &mut dyn Write,
    a: &SimulateArgs,
    plan: &Planned,
    counts: &RunCounts,
    summary: &RideSummary,
) -> Result<()> {
    let (s, delay, limits) = (&plan.scenario, plan.delay, &plan.limits);
    if a.json {
        let json = json!({
            "scenario": a.scenario,
            "rover": plan.rover,
            "steps": plan.steps,
            "dt_s": s.dt_s(),
            "integrator": s.integrator.name(),
            "inputs": s.inputs.name(),
            "delay_steps": delay,
            "tuning_changes_applied": counts.tuning.applied,
            "limits": limits,
            "no_limits": a.no_limits,
            // As summary.json's: what the limits did to each source.
            "counts": {
                "road": counts.road,
                "damper": counts.damper,
            },
            "trajectory": a.out,
            "metrics": summary,
        });
        writeln!(out, "{}", serde_json::to_string_pretty(&json)?)?;
        return Ok(());
    }
    let delayed = if delay.any() {
        format!(", controller delayed {} steps", delay.damper)
    } else {
        String::new()
    };
    writeln!(
        out,
        "{}: {} steps of {} s ({}, inputs {}{delayed}), rover {}",
        a.scenario.display(),
        plan.steps,
        s.dt_s(),
        s.integrator,
        s.inputs,
        plan.rover
    )?;
    writeln!(out, "trajectory: {}", a.out.display())?;
    writeln!(out, "{}", limits_line(limits, a.no_limits, counts))?;
    for e in &s.tune {
        writeln!(
            out,
            "tuned: {} = {} from step {} (t = {} s)",
            e.name, e.value, e.at_step, e.at_s
        )?;
    }
    if let Some(png) = &a.plot {
        writeln!(out, "plot: {}", png.display())?;
    }
    write!(out, "\nRide metrics\n{}", ride_table(summary))?;
    Ok(())
}
/// The flight log, with the progress bar moved along every 65 536 steps.
struct Progress {
    log: FlightLog,
    bar: ProgressBar,
}

impl StepSink for Progress {
    #[inline]
    fn begin(&mut self, rec: &LogRecord) {
        if rec.step % 65_536 == 0 {
            self.bar.set_position(rec.step);
        }
        self.log.begin(rec);
    }
    #[inline]
    fn push_with(&mut self, make: impl FnOnce() -> LogRecord) {
        if self.log.len() % 65_536 == 0 {
            self.bar.set_position(self.log.len());
        }
        self.log.push_with(make);
    }
    #[inline]
    fn commit(&mut self, compute_ns: u64) {
        self.log.commit(compute_ns);
    }
    fn change_room(&self) -> bool {
        self.log.change_room()
    }
    #[inline]
    fn upkeep_in_flight(&mut self) {
        self.log.upkeep_in_flight();
    }
    fn note_change(&mut self, change: &ChangeRecord) {
        self.log.note_change(change);
    }
}
