//! `qrm plant`: the plant service.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use qrm_bridge::config::PlantConfig;
use qrm_bridge::pacing::OverrunPolicy;
use qrm_bridge::plant_service::{default_record_dir, run_plant, PlantOptions, RunReport};
use qrm_bridge::safety::{Limits, Watchdog};
use qrm_bridge::step_loop::{Mode, Source};
use qrm_plant::Scenario;
use qrm_protocol::wire::HISTOGRAM_NAMES;
use qrm_view::plot::{self, Series};
use qrm_view::table::{percentile_header, ride_table, table};

use super::args::{ModeArg, OverrunArg, PlantArgs, SourceArg, WaitArg};
use super::shared::load_rover;

/// The plant's exit status for a finished run: 0 unless it stopped for a fault.
pub fn run(a: &PlantArgs) -> Result<i32> {
    let (params, rover) = load_rover(&a.rover)?;
    let scenario = Scenario::load(&a.scenario).context("cannot use the scenario")?;
    let config = merged_config(a)?;
    let record_dir = a
        .record
        .clone()
        .unwrap_or_else(|| default_record_dir(&config.instance));
    qrm_bridge::run_folder::check_output(&record_dir, qrm_bridge::run_folder::OutputKind::Folder)
        .context("--record")?;
    // From here on the run finishes whoever reads (or stops reading) its output.
    qrm_bridge::signals::ignore_sigpipe();
    announce_interlocks(&config, a.no_limits);
    let stop = qrm_bridge::signals::install();
    let opts = PlantOptions {
        no_limits: a.no_limits,
        overwrite: a.overwrite,
        scenario,
        scenario_path: a.scenario.clone(),
        params,
        rover,
        config,
        record_dir,
        delay_profile: a.delay_profile.clone(),
    };
    let report = run_plant(&opts, stop).context("the plant could not run")?;
    if !a.no_plots {
        if let Err(e) = plots(&report) {
            qrm_bridge::note!("qrm plant: warning: plots not drawn: {e:#}");
        }
    }
    if a.json {
        qrm_bridge::out!("{}\n", serde_json::to_string_pretty(&report.summary)?);
    } else {
        qrm_bridge::out!("{}", summary_text(&report));
    }
    let s = &report.summary;
    let share = s.pace.overruns as f64 / s.steps.max(1) as f64;
    if share > qrm_bridge::step_loop::OVERRUN_WARN_SHARE {
        qrm_bridge::note!(
            "qrm plant: warning: {} of {} steps ({:.1} %) overran their period and {} ticks were \
             skipped: this machine did not keep {} Hz (summary.json: pace)",
            s.pace.overruns,
            s.steps,
            100.0 * share,
            s.pace.skipped_ticks,
            s.rate_hz
        );
    }
    let fault = report.summary.end.is_fault();
    if fault {
        qrm_bridge::note!(
            "qrm plant: stopped for a fault: {} (records in {})",
            report.summary.end,
            report.dir.display()
        );
    }
    Ok(if fault { 1 } else { 0 })
}

/// One line with the interlocks in force; `--no-limits` in red on a terminal.
fn announce_interlocks(c: &PlantConfig, no_limits: bool) {
    use std::io::IsTerminal;
    qrm_bridge::note!(
        "qrm plant: interlocks in force: {}",
        c.limits.describe(&c.watchdog)
    );
    if no_limits {
        let (red, reset) = if std::io::stderr().is_terminal() {
            ("\x1b[1;31m", "\x1b[0m")
        } else {
            ("", "")
        };
        qrm_bridge::note!(
            "{red}qrm plant: WARNING: --no-limits: no command limit, no timeout, no fallback, no state \
             watchdog; only a non-finite state stops the run (recorded in summary.json){reset}"
        );
    }
}

/// The service settings of `--config FILE`, else the built-in defaults
/// (the shipped config/plant.toml's, checked equal by a test): what a run
/// does never depends on the folder it was started from.
pub fn base_config(file: Option<&Path>) -> Result<PlantConfig> {
    Ok(match file {
        Some(p) => PlantConfig::load(p)?,
        None => PlantConfig::default(),
    })
}

fn merged_config(a: &PlantArgs) -> Result<PlantConfig> {
    let mut c = base_config(a.config.as_deref())?;
    if let Some(v) = &a.instance {
        c.instance = v.clone();
    }
    if let Some(v) = a.mode {
        c.mode = match v {
            ModeArg::Realtime => Mode::Realtime,
            ModeArg::Lockstep => Mode::Lockstep,
        };
    }
    if a.rate_hz.is_some() {
        c.rate_hz = a.rate_hz;
    }
    if a.duration_s.is_some() {
        c.duration_s = a.duration_s;
    }
    if let Some(v) = a.wait {
        c.realtime.wait = match v {
            WaitArg::Sleep => "sleep",
            WaitArg::Spin => "spin",
            WaitArg::Hybrid => "hybrid",
        }
        .into();
    }
    if let Some(v) = a.margin_us {
        c.realtime.hybrid_margin_us = v;
    }
    let source = |s: SourceArg| match s {
        SourceArg::Internal => Source::Internal,
        SourceArg::External => Source::External,
    };
    if let Some(v) = a.road {
        c.road = source(v);
    }
    if let Some(v) = a.damper {
        c.damper = source(v);
    }
    c.realtime.overrun = overrun_policy(a, c.realtime.overrun)?;
    if let Some(v) = a.priority {
        c.realtime.priority = v;
    }
    if let Some(v) = &a.cpus {
        c.realtime.cpus = v.clone();
    }
    if a.mlock {
        c.realtime.mlock = true;
    }
    if a.lockstep_timeout_ms.is_some() {
        c.lockstep_timeout_ms = a.lockstep_timeout_ms.unwrap_or_default();
    }
    if let Some(v) = a.connect_timeout_s {
        c.connect_timeout_s = v;
    }
    if let Some(d) = a.delay_steps {
        c.delay_steps = Some(d);
    }
    if a.no_limits {
        c.limits = Limits::none();
        c.watchdog = Watchdog::none();
    }
    c.validate().context("flags")?;
    Ok(c)
}

/// The overrun policy the flags ask for, keeping the file's bound when the
/// flag names the file's own kind.
fn overrun_policy(a: &PlantArgs, file: OverrunPolicy) -> Result<OverrunPolicy> {
    let kind = a.overrun.unwrap_or(match file {
        OverrunPolicy::CatchUp { .. } => OverrunArg::CatchUp,
        OverrunPolicy::Skip {} => OverrunArg::Skip,
        OverrunPolicy::Halt { .. } => OverrunArg::Halt,
    });
    Ok(match kind {
        OverrunArg::CatchUp => OverrunPolicy::CatchUp {
            max_burst: a.max_burst.unwrap_or(match file {
                OverrunPolicy::CatchUp { max_burst } => max_burst,
                _ => 10,
            }),
        },
        OverrunArg::Skip => OverrunPolicy::Skip {},
        OverrunArg::Halt => OverrunPolicy::Halt {
            consecutive: a.halt_after.unwrap_or(match file {
                OverrunPolicy::Halt { consecutive } => consecutive,
                _ => 10,
            }),
        },
    })
    .and_then(|p| match (p, a.max_burst, a.halt_after) {
        (OverrunPolicy::CatchUp { .. }, _, Some(_)) | (OverrunPolicy::Halt { .. }, Some(_), _) => {
            anyhow::bail!(
                "--max-burst goes with --overrun catch_up, --halt-after with --overrun halt"
            )
        }
        (OverrunPolicy::Skip {}, Some(_), _) | (OverrunPolicy::Skip {}, _, Some(_)) => {
            anyhow::bail!("--overrun skip takes neither --max-burst nor --halt-after")
        }
        (p, _, _) => Ok(p),
    })
}

fn us(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1000.0)
}

/// The latency table and the run's facts, as printed at the end.
pub fn summary_text(r: &RunReport) -> String {
    let s = &r.summary;
    let mut out =
        format!(
        "qrm plant: instance {}, {:?}, {} Hz, {} of {} steps in {:.3} s ({:.0} steps/s), end: {}\n",
        s.instance, s.mode, s.rate_hz, s.steps, s.steps_planned, s.wall_s, s.achieved_rate_hz, s.end
    );
    out.push_str(&format!(
        "road {:?}, damper {:?}, wait {}, overruns {} (+{} in grace), skipped ticks {}, run folder {}\n",
        s.road, s.damper, s.wait, s.pace.overruns, s.pace.overruns_in_grace, s.pace.skipped_ticks, r.dir.display()
    ));
    for line in &s.realtime_setup {
        out.push_str(&format!("{line}\n"));
    }
    let mut rows = vec![percentile_header("histogram")];
    for name in HISTOGRAM_NAMES {
        let Some(h) = s.histograms.get(name) else {
            continue;
        };
        let steps = name.ends_with("_steps");
        let f = |v: u64| if steps { v.to_string() } else { us(v) };
        rows.push(vec![
            format!("{name}{}", if steps { "" } else { " [us]" }).replace("_ns [us]", " [us]"),
            h.count.to_string(),
            f(h.p50),
            f(h.p90),
            f(h.p99),
            f(h.p99_9),
            f(h.p99_99),
            f(h.max),
        ]);
    }
    out.push('\n');
    out.push_str(&table(&rows));
    if let Some(ride) = &s.ride {
        out.push_str("\nRide metrics\n");
        out.push_str(&ride_table(ride));
    }
    out
}

fn plots(r: &RunReport) -> Result<()> {
    // Trajectory, read back from the CSV exported from the flight log.
    let text = std::fs::read_to_string(r.dir.join("trajectory.csv"))?;
    let rows = text.lines().count().saturating_sub(1).max(1);
    let stride = rows.div_ceil(20_000);
    let cols = [
        (1, "z [m]"),
        (2, "beta [rad]"),
        (8, "z_ddot [m/s^2]"),
        (9, "F_z [N]"),
        (11, "u [m]"),
        (13, "T_a [N m]"),
    ];
    let mut series: Vec<Series> = cols.iter().map(|(_, n)| Series::new(n, n)).collect();
    for (i, line) in text.lines().skip(1).enumerate() {
        if i % stride != 0 {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        for (s, (c, _)) in series.iter_mut().zip(cols) {
            s.x.push(v[0]);
            s.y.push(v[c]);
        }
    }
    plot::panels(
        &r.dir.join("trajectory.png"),
        "trajectory",
        "t [s]",
        &series,
        false,
    )?;
    // Latency percentile curves: value against 1/(1 - percentile), as HdrHistogram plots them.
    let mut lat = Vec::new();
    for (name, h) in r.records.named() {
        if h.is_empty() || name.ends_with("_steps") {
            continue;
        }
        let mut s = Series::new("latency by percentile [us] vs 1/(1-p)", name);
        for v in h.iter_quantiles(5) {
            let q = v.quantile_iterated_to();
            if q >= 1.0 {
                break;
            }
            s.x.push(1.0 / (1.0 - q));
            // At least 1 ns, so the logarithmic axis can show it.
            s.y.push((v.value_iterated_to() as f64).max(1.0) / 1000.0);
        }
        lat.push(s);
    }
    if !lat.is_empty() {
        plot::panels_scaled(
            &r.dir.join("latency.png"),
            "latency percentiles",
            "1/(1-p): 10 = p90, 100 = p99, 1000 = p99.9",
            &lat,
            true,
            true,
        )?;
    }
    Ok(())
}

/// The run folder's files, for the demo's listing.
pub fn listing(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.sort();
    v
}
