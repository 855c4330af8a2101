//! `qrm plant`: the plant service.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use qrm_bridge::config::PlantConfig;
use qrm_bridge::config::WaitKind;
use qrm_bridge::pacing::OverrunPolicy;
use qrm_bridge::plant_service::{
    default_record_dir, run_plant, FolderError, PlanError, PlantError, PlantOptions, RunPlan,
};
use qrm_bridge::safety::{Limits, Watchdog};
use qrm_bridge::step_loop::{Mode, Source};
use qrm_plant::Scenario;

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
    let plan = RunPlan::resolve(opts)
        .map_err(|e| {
            let hint = plan_hint(&e, a.delay_steps.is_some());
            with_flag_hint(anyhow::Error::new(e), hint)
        })
        .context("the plant could not run")?;
    // Every setting is good: from here on the run finishes whoever reads
    // (or stops reading) its output.
    qrm_bridge::signals::ignore_sigpipe();
    announce_interlocks(plan.config(), a.no_limits);
    let stop = qrm_bridge::signals::install();
    let report = run_plant(plan, stop)
        .map_err(|e| {
            let hint = run_hint(&e);
            with_flag_hint(anyhow::Error::new(e), hint)
        })
        .context("the plant could not run")?;
    if !a.no_plots {
        if let Err(e) = qrm_view::plant_run::plots(&report) {
            qrm_bridge::note!("qrm plant: warning: plots not drawn: {e:#}");
        }
    }
    if a.json {
        qrm_bridge::out!("{}\n", serde_json::to_string_pretty(&report.summary)?);
    } else {
        qrm_bridge::out!("{}", qrm_view::plant_run::summary_text(&report));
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

/// The flag to change for an error of the library, which names what is
/// wrong but not the command line.
fn run_hint(e: &PlantError) -> Option<&'static str> {
    match e {
        PlantError::Folder(FolderError::RunExists { .. }) => {
            Some("choose another --record folder, or pass --overwrite to replace it")
        }
        PlantError::Folder(FolderError::InUse { .. }) => Some("choose another --record folder"),
        PlantError::Folder(FolderError::Log(qrm_bridge::flight_log::FlightLogError::NoSpace {
            ..
        })) => Some("shorten the run (--duration-s) or record elsewhere (--record DIR)"),
        _ => None,
    }
}

fn plan_hint(e: &PlanError, delay_flag: bool) -> Option<&'static str> {
    let PlanError::Invalid(f) = e else {
        return None;
    };
    match f.field.as_str() {
        "delay_profile" if f.allowed.starts_with("a run with the same step") => {
            Some("--rate-hz (or the scenario's dt_s) must give the recorded run's step")
        }
        "delay_profile" => Some(
            "--delay-profile replays a realtime run folder with --mode lockstep, an external \
             --road or --damper, and no --delay-steps",
        ),
        "delay_steps" if delay_flag => Some("--delay-steps needs --mode lockstep"),
        "delay_steps" => Some(
            "the scenario's delay_steps act in lockstep only: run it with --mode lockstep, or \
             without them with --delay-steps 0",
        ),
        _ => None,
    }
}

fn with_flag_hint(e: anyhow::Error, hint: Option<&str>) -> anyhow::Error {
    match hint {
        Some(h) => anyhow::anyhow!("{e}; {h}"),
        None => e,
    }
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
            WaitArg::Sleep => WaitKind::Sleep,
            WaitArg::Spin => WaitKind::Spin,
            WaitArg::Hybrid => WaitKind::Hybrid,
        };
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

/// The run folder's files, for the demo's listing.
pub fn listing(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.sort();
    v
}
