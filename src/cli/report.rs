//! `qrm report RUN_DIR`: what a recorded realtime run's latency cost. The
//! run beside two lockstep resimulations with the same controller: with no
//! delay at all, and with the run's own delay profile (which command acted
//! at each step); the comfort, tire-load and travel figures side by side.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use qrm_bridge::config::PlantConfig;
use qrm_bridge::flight_log::{FlightLogReader, FILE_NAME};
use qrm_bridge::latency_study::{point_from_log, LatencyPoint, METRICS};
use qrm_bridge::safety::Limits;
use qrm_bridge::step_loop::{Mode, Source};
use qrm_plant::{Controller, Params, Scenario};

use super::args::ReportArgs;
use super::lockstep_run::{lockstep_run, Answerers};
use super::plot::{self, Series};
use super::write_atomic;

/// The run folder's own files.
pub(super) struct Recorded {
    pub(super) dir: PathBuf,
    scenario_path: PathBuf,
    pub(super) scenario: Scenario,
    rover_path: PathBuf,
    pub(super) params: Params,
    road: Source,
    damper: Source,
    /// The run's command limits (its internal sources passed them too).
    limits: Limits,
    pub(super) steps: u64,
}

pub(super) fn recorded(dir: &Path) -> Result<Recorded> {
    let log = FlightLogReader::open(&dir.join(FILE_NAME))
        .with_context(|| format!("{} is no run folder", dir.display()))?;
    let run = &log.header().run;
    if run.mode != Mode::Realtime {
        bail!(
            "{} is a {:?} run: a report compares a realtime run with its resimulations",
            dir.display(),
            run.mode
        );
    }
    if run.damper != Source::External && run.road != Source::External {
        bail!(
            "{} had no external controller or rig: nothing in it had a latency",
            dir.display()
        );
    }
    let scenario_path = dir.join("scenario.toml");
    let rover_path = dir.join("rover.toml");
    Ok(Recorded {
        dir: dir.to_path_buf(),
        scenario: Scenario::load(&scenario_path).context("the run's scenario.toml")?,
        params: Params::load(&rover_path).context("the run's rover.toml")?,
        scenario_path,
        rover_path,
        road: run.road,
        damper: run.damper,
        limits: run.limits,
        steps: log.len(),
    })
}

/// The controller for the resimulations: the one given, or `qrm control`
/// with the scenario's own law.
fn controller_cmd(a: &ReportArgs, r: &Recorded) -> Result<String> {
    match &a.controller_cmd {
        Some(c) => Ok(c.clone()),
        None => law_cmd(r),
    }
}

/// `qrm control` running the recorded scenario's own law.
pub(super) fn law_cmd(r: &Recorded) -> Result<String> {
    let exe = std::env::current_exe()?;
    let law = match r.scenario.controller {
        Controller::Passive {} => "passive".to_string(),
        Controller::Skyhook {
            c_sky_n_s_m,
            max_torque_nm,
        } => {
            let mut s = format!("skyhook --c-sky-n-s-m {c_sky_n_s_m}");
            if let Some(m) = max_torque_nm {
                let _ = write!(s, " --max-torque-nm {m}");
            }
            s
        }
        Controller::Constant { torque_nm } => format!("constant --torque-nm={torque_nm}"),
    };
    Ok(format!(
        "'{}' control {law} --rover '{}' --wait poll --instance {{instance}}",
        exe.display(),
        r.rover_path.display()
    ))
}

/// A lockstep resimulation of `r` recorded into `dir`.
pub(super) fn resimulate(
    r: &Recorded,
    cmd: &str,
    extra: &[&str],
    dir: &Path,
    tag: &str,
) -> Result<FlightLogReader> {
    let duration_s = (r.steps as f64 * r.scenario.dt_s()).to_string();
    // The run's own limits, not the working folder's settings: they act on
    // an internal source as on the commands.
    let settings = dir.with_extension("plant.toml");
    let config = PlantConfig {
        limits: r.limits,
        ..PlantConfig::default()
    };
    if let Some(parent) = settings.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    write_atomic(&settings, toml::to_string(&config)?.as_bytes())?;
    let settings_arg = settings.display().to_string();
    let mut args = vec![
        "--config",
        &settings_arg,
        "--duration-s",
        &duration_s,
        "--road",
        source(r.road),
        "--damper",
        source(r.damper),
    ];
    args.extend_from_slice(extra);
    let answerers = Answerers {
        controller: (r.damper == Source::External).then_some(cmd),
        rig: (r.road == Source::External).then_some(r.scenario_path.as_path()),
    };
    let out = lockstep_run(
        &format!("report-{tag}"),
        &r.scenario_path,
        Some(&r.rover_path),
        &args,
        &answerers,
        dir,
    )?;
    if !out.status.success() {
        bail!(
            "the {tag} resimulation failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(FlightLogReader::open(&dir.join(FILE_NAME))?)
}

fn source(s: Source) -> &'static str {
    match s {
        Source::Internal => "internal",
        Source::External => "external",
    }
}

pub fn run(a: &ReportArgs) -> Result<i32> {
    let dir = &a.run_dir;
    let log = FlightLogReader::open(&dir.join(FILE_NAME))
        .with_context(|| format!("{} is no run folder", dir.display()))?;
    let problems = qrm_bridge::replay::folder_problems(dir, &log, !a.ignore_digests)
        .context("cannot check the run folder")?;
    if !problems.is_empty() {
        bail!(
            "{} is not what the plant wrote (--ignore-digests reports on it anyway):\n  {}",
            dir.display(),
            problems.join("\n  ")
        );
    }
    let r = recorded(dir)?;
    let out_dir = a.out.clone().unwrap_or_else(|| r.dir.join("report"));
    qrm_bridge::run_folder::check_output(&out_dir, qrm_bridge::run_folder::OutputKind::Folder)
        .context("--out")?;
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("--out: cannot create {}", out_dir.display()))?;
    let cmd = controller_cmd(a, &r)?;
    let run_log = log;
    let measure = |log: &FlightLogReader| -> Result<LatencyPoint> {
        Ok(point_from_log(
            &r.params,
            &r.scenario,
            0,
            f64::NAN,
            log,
            None,
        )?)
    };
    let realtime = measure(&run_log)?;
    let zero = resimulate(
        &r,
        &cmd,
        &["--delay-steps", "0"],
        &out_dir.join("zero-delay"),
        "zero",
    )?;
    let dir_arg = r.dir.display().to_string();
    let profiled = resimulate(
        &r,
        &cmd,
        &["--delay-profile", &dir_arg],
        &out_dir.join("delay-profile"),
        "profile",
    )?;
    let zero_p = measure(&zero)?;
    let prof_p = measure(&profiled)?;
    let identical = run_log.len() == profiled.len()
        && run_log
            .records()
            .zip(profiled.records())
            .all(|(x, y)| x.state == y.state && x.inputs == y.inputs);
    let cost = |m: &str| {
        let (z, p) = (
            zero_p.metric(m).unwrap_or(f64::NAN),
            realtime.metric(m).unwrap_or(f64::NAN),
        );
        100.0 * (p - z) / z
    };
    let json = serde_json::json!({
        "run": r.dir,
        "controller": cmd,
        "steps": r.steps,
        "realtime": realtime,
        "zero_delay_resimulation": zero_p,
        "delay_profile_resimulation": prof_p,
        "resimulation_identical_to_the_run": identical,
        "latency_cost_pct": METRICS.iter().map(|m| (m.to_string(), serde_json::json!(cost(m)))).collect::<serde_json::Map<_, _>>(),
    });
    write_atomic(
        &out_dir.join("report.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    plot_report(&out_dir.join("report.png"), &run_log, &zero, &r.dir)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
        return Ok(0);
    }
    let mut rows = vec![vec![
        "metric".to_string(),
        "zero delay (lockstep)".into(),
        "delay profile (lockstep)".into(),
        "the realtime run".into(),
        "latency cost".into(),
    ]];
    for m in METRICS {
        rows.push(vec![
            m.to_string(),
            format!("{:.6}", zero_p.metric(m).unwrap_or(f64::NAN)),
            format!("{:.6}", prof_p.metric(m).unwrap_or(f64::NAN)),
            format!("{:.6}", realtime.metric(m).unwrap_or(f64::NAN)),
            format!("{:+.2} %", cost(m)),
        ]);
    }
    println!(
        "{}: {} realtime steps; controller for the resimulations: {cmd}",
        r.dir.display(),
        r.steps
    );
    print!("{}", super::output::table(&rows));
    println!(
        "\nthis loop's latency cost {:+.2} % of W_k comfort ({:+.2} % dynamic tire load)",
        cost("wk_rms_m_s2"),
        cost("dynamic_tire_load")
    );
    println!(
        "the delay-profile resimulation {} the realtime run{}",
        if identical { "repeats" } else { "differs from" },
        if identical {
            " bit for bit"
        } else {
            " (a controller that is not deterministic, or not the run's)"
        }
    );
    println!("wrote {}", out_dir.display());
    Ok(0)
}

fn plot_report(
    path: &Path,
    run: &FlightLogReader,
    zero: &FlightLogReader,
    dir: &Path,
) -> Result<()> {
    let stride = (run.len() / 20_000).max(1) as usize;
    let mut series = Vec::new();
    for (log, name) in [(zero, "zero delay"), (run, "realtime run")] {
        let mut z = Series::new("chassis acceleration z_ddot [m/s^2]", name);
        let mut t = Series::new("damper torque T_a [N m]", name);
        for rec in log.records().step_by(stride) {
            let s = rec.sample();
            let time = s.t_ns as f64 / 1e9;
            z.x.push(time);
            z.y.push(s.outputs.z_ddot_m_s2);
            t.x.push(time);
            t.y.push(s.inputs.t_a_nm);
        }
        series.push(z);
        series.push(t);
    }
    let title = format!(
        "qrm report {}: the realtime run against its zero-delay resimulation",
        dir.display()
    );
    plot::panels(path, &title, "t [s]", &series, false)
}
