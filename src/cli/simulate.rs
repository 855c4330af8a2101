//! `qrm simulate`: an offline run of a scenario.

use std::io::{IsTerminal, Write as _};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qrm_bridge::export::{trajectory_to, write_trajectory};
use qrm_bridge::flight_log::{
    FlightLog, FlightLogReader, LogHeader, LogRecord, RunIdentity, StepSink,
};
use qrm_bridge::plant_service::{note_tune_beyond_the_end, window_within};
use qrm_bridge::run_folder::{check_output, OutputKind};
use qrm_bridge::safety::Limits;
use qrm_bridge::step_loop::{EndReason, RunConfig, RunCounts, StepLoop};
use qrm_bridge::tuning::{Schedule, Settings};
use qrm_plant::road::load_phases;
use qrm_plant::{RideMetrics, Sample, Scenario, Setup};
use serde_json::json;

use super::args::SimulateArgs;
use super::output::ride_table;
use super::plot::{self, Series};
use qrm_bridge::run_folder::temp_path;

/// Exit status 0, or 1 when the run stopped for an e-stop (a fault, as in `qrm plant`).
pub fn run(a: &SimulateArgs) -> Result<i32> {
    let (p, rover) = super::load_rover(&a.rover)?;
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
    // The plant's own step loop, with the IPC side swapped out (Mode::Offline),
    // into a flight log beside the output; the CSV is made from it after the last step.
    let setup = Setup::new(p, &scenario).context("cannot start the simulation")?;
    let eq = setup.equilibrium;
    let steps = match a.duration_s {
        Some(d) => qrm_plant::scenario::steps_in(d, scenario.dt_ns).context("--duration-s")?,
        None => scenario.steps,
    };
    // As `qrm plant --duration-s`: the ride window cut to the run, and the
    // scenario's changes past its end named.
    let window_s = window_within(scenario.metrics_window_s, steps as f64 * scenario.dt_s());
    note_tune_beyond_the_end("qrm simulate", &scenario, steps);
    let log_path = if to_stdout {
        temp_path(&std::env::temp_dir().join("qrm-simulate.qlog"))
    } else {
        if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        temp_path(&a.out.with_extension("qlog"))
    };
    // The internal sources pass the limits a `qrm plant` with the same
    // settings applies (so lockstep equals offline where they bite too).
    let limits = if a.no_limits {
        Limits::none()
    } else {
        super::plant::base_config(a.config.as_deref())
            .context("--config")?
            .limits
    };
    let identity = RunIdentity {
        limits,
        ..RunIdentity::offline(&scenario, steps, &a.scenario.display().to_string(), &rover)
    };
    let log = FlightLog::create(&log_path, &LogHeader::new(identity), steps)
        .with_context(|| format!("cannot record the run beside {}", a.out.display()))?;
    let stop = qrm_bridge::signals::install();
    let delay = a
        .delay_steps
        .unwrap_or(scenario.delay_steps)
        .resolve(true)
        .context("--delay-steps")?;
    let cfg = RunConfig {
        delay,
        limits,
        ..RunConfig::offline(steps, scenario.dt_ns)
    };
    let start = Settings::at_start(&p, &scenario.controller, &cfg);
    let schedule = Schedule::for_scenario(&scenario.tune, &start, &setup.plant)
        .context("the scenario's [[tune]]")?;
    let sink = Progress {
        log,
        bar: progress(steps),
    };
    let (outcome, Progress { log, bar }) = StepLoop::offline(setup, &cfg, sink)
        .with_schedule(schedule)
        .run(stop);
    bar.finish_and_clear();
    let written = log.finish().map_err(anyhow::Error::from).and_then(|_| {
        let reader = FlightLogReader::open(&log_path)?;
        let mut sink = Sink {
            metrics: RideMetrics::new(window_s, scenario.dt_s(), p.a, &eq),
            series: plot_series(),
            stride: (steps / 20_000).max(1),
            z_st_m: eq.z_st_m,
        };
        if to_stdout {
            let out = std::io::stdout().lock();
            trajectory_to(
                &reader,
                std::io::BufWriter::with_capacity(1 << 20, out),
                &mut |s| sink.push(s),
            )?;
        } else {
            write_trajectory(&reader, &a.out, &mut |s| sink.push(s))?;
        }
        Ok(sink)
    });
    let _ = std::fs::remove_file(&log_path);
    let sink = written.with_context(|| format!("cannot write {}", a.out.display()))?;
    match outcome.end {
        EndReason::EStop { step, cause, value } => {
            eprintln!(
                "qrm simulate: e-stop in step {step} (t = {} s): {cause} ({value}); the trajectory up to it is in {}",
                step as f64 * scenario.dt_s(),
                a.out.display()
            );
            return Ok(1);
        }
        EndReason::Stopped => eprintln!(
            "qrm simulate: stopped by {} after {} of {steps} steps; the trajectory so far is in {}",
            qrm_bridge::signals::received().unwrap_or("a signal"),
            outcome.counts.steps,
            a.out.display()
        ),
        _ => {}
    }
    let series = sink.series;
    let metrics = sink.metrics;
    if let Some(png) = &a.plot {
        let title = format!(
            "{} ({}, {}, {})",
            a.scenario.display(),
            scenario.road.kind(),
            scenario.integrator,
            scenario.inputs
        );
        plot::panels(png, &title, "t [s]", &series, false)?;
    }
    let summary = metrics.summary();
    // With the CSV on standard output, the report goes to standard error.
    let mut report: Box<dyn std::io::Write> = if to_stdout {
        Box::new(std::io::stderr())
    } else {
        Box::new(std::io::stdout())
    };
    if a.json {
        let out = json!({
            "scenario": a.scenario,
            "rover": rover,
            "steps": steps,
            "dt_s": scenario.dt_s(),
            "integrator": scenario.integrator.name(),
            "inputs": scenario.inputs.name(),
            "delay_steps": delay,
            "tuning_changes_applied": outcome.counts.tuning.applied,
            "limits": limits,
            "no_limits": a.no_limits,
            // As summary.json's: what the limits did to each source.
            "counts": {
                "road": outcome.counts.road,
                "damper": outcome.counts.damper,
            },
            "trajectory": a.out,
            "metrics": summary,
        });
        writeln!(report, "{}", serde_json::to_string_pretty(&out)?)?;
    } else {
        writeln!(
            report,
            "{}: {steps} steps of {} s ({}, inputs {}{}), rover {rover}",
            a.scenario.display(),
            scenario.dt_s(),
            scenario.integrator,
            scenario.inputs,
            if delay.any() {
                format!(", controller delayed {} steps", delay.damper)
            } else {
                String::new()
            }
        )?;
        writeln!(report, "trajectory: {}", a.out.display())?;
        writeln!(
            report,
            "{}",
            limits_line(&limits, a.no_limits, &outcome.counts)
        )?;
        for e in &scenario.tune {
            writeln!(
                report,
                "tuned: {} = {} from step {} (t = {} s)",
                e.name, e.value, e.at_step, e.at_s
            )?;
        }
        if let Some(png) = &a.plot {
            writeln!(report, "plot: {}", png.display())?;
        }
        write!(report, "\nRide metrics\n{}", ride_table(&summary))?;
    }
    Ok(0)
}

/// The limits the internal sources passed, and how often each acted.
fn limits_line(limits: &Limits, no_limits: bool, counts: &RunCounts) -> String {
    if no_limits {
        return "limits: none (--no-limits)".into();
    }
    let acted = |name: &str, n: &[(&str, u64)]| {
        let parts: Vec<String> = n
            .iter()
            .filter(|(_, k)| *k > 0)
            .map(|(what, k)| format!("{what} {k}"))
            .collect();
        (!parts.is_empty()).then(|| format!("{name}: {}", parts.join(", ")))
    };
    let (r, d) = (&counts.road, &counts.damper);
    let road = acted(
        "road",
        &[
            ("stroke", r.amplitude_clamped + r.amplitude_rejected),
            ("velocity", r.rate_clamped + r.rate_rejected),
            (
                "acceleration",
                r.acceleration_clamped + r.acceleration_rejected,
            ),
        ],
    );
    let damper = acted(
        "damper",
        &[
            ("torque", d.amplitude_clamped + d.amplitude_rejected),
            ("torque rate", d.rate_clamped + d.rate_rejected),
        ],
    );
    let acted: Vec<String> = road.into_iter().chain(damper).collect();
    format!(
        "limits: {}; {}",
        limits.describe_commands(),
        if acted.is_empty() {
            "none acted".into()
        } else {
            format!("steps limited: {}", acted.join("; "))
        }
    )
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
    fn note_change(&mut self, change: &qrm_bridge::flight_log::ChangeRecord) {
        self.log.note_change(change);
    }
}

/// Feeds the metrics and keeps the plotted points of every row.
struct Sink {
    metrics: RideMetrics,
    series: Vec<Series>,
    stride: u64,
    z_st_m: f64,
}

impl Sink {
    fn push(&mut self, s: &Sample) {
        self.metrics.push(s);
        if s.step % self.stride == 0 {
            let t = s.t_s();
            for (ser, v) in self.series.iter_mut().zip([
                s.state.z_m - self.z_st_m,
                s.state.beta_rad,
                s.outputs.z_ddot_m_s2,
                s.outputs.fz_n,
                s.inputs.u_m,
                s.inputs.t_a_nm,
            ]) {
                ser.x.push(t);
                ser.y.push(v);
            }
        }
    }
}

fn plot_series() -> Vec<Series> {
    [
        ("z - z_st [m]", "z - z_st"),
        ("beta [rad]", "beta"),
        ("z_ddot [m/s^2]", "z_ddot"),
        ("F_z [N]", "F_z"),
        ("u [m]", "u"),
        ("T_a [N m]", "T_a"),
    ]
    .into_iter()
    .map(|(panel, name)| Series::new(panel, name))
    .collect()
}

fn progress(steps: u64) -> ProgressBar {
    if steps < 500_000 || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps, {eta} left")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}
