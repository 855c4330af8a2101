//! One lockstep plant run with the processes that answer it, recorded into a
//! folder: what `qrm study latency --controller-cmd` and `qrm report` run;
//! and the resimulation of a recorded realtime run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use qrm_bridge::config::PlantConfig;
use qrm_bridge::flight_log::{FlightLogReader, FILE_NAME};
use qrm_bridge::run_folder::write_atomic;
use qrm_bridge::safety::Limits;
use qrm_bridge::step_loop::{Mode, Source};
use qrm_plant::{Controller, Params, Scenario};

/// Who answers the plant's samples.
pub struct Answerers<'a> {
    /// A shell command with `{instance}` where the instance goes (the damper).
    pub controller: Option<&'a str>,
    /// `qrm rig` plays this scenario's road (the road).
    pub rig: Option<&'a Path>,
}

/// `qrm plant --mode lockstep` of `scenario` (and `rover`) with `plant_args`,
/// recorded into `dir` (emptied first), with `answerers` started beside it
/// on a fresh instance named after `tag`. Returns the plant's output; a
/// helper still running 5 s after the plant ended is stopped.
pub fn lockstep_run(
    tag: &str,
    scenario: &Path,
    rover: Option<&Path>,
    plant_args: &[&str],
    answerers: &Answerers<'_>,
    dir: &Path,
) -> Result<Output> {
    let exe = std::env::current_exe()?;
    let instance = format!("{tag}-{}", std::process::id());
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    let mut plant = Command::new(&exe);
    plant.args(["plant", "--scenario"]).arg(scenario);
    if let Some(r) = rover {
        plant.arg("--rover").arg(r);
    }
    let plant = plant
        .args(["--instance", &instance, "--mode", "lockstep"])
        .args(plant_args)
        .args(["--no-plots", "--json", "--record"])
        .arg(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot start the plant")?;
    // Their stdout is not read; their stderr goes to ours (a pipe nobody
    // reads would stop a talkative controller, and the plant with it).
    let mut helpers = Vec::new();
    if let Some(cmd) = answerers.controller {
        helpers.push(
            Command::new("sh")
                .arg("-c")
                .arg(cmd.replace("{instance}", &instance))
                .stdout(Stdio::null())
                .spawn()
                .with_context(|| format!("cannot start `{cmd}`"))?,
        );
    }
    if let Some(road) = answerers.rig {
        helpers.push(
            Command::new(&exe)
                .args([
                    "rig",
                    "--instance",
                    &instance,
                    "--wait",
                    "poll",
                    "--scenario",
                ])
                .arg(road)
                .stdout(Stdio::null())
                .spawn()
                .context("cannot start qrm rig")?,
        );
    }
    let out = plant.wait_with_output()?;
    // A helper stops on the plant's final sample; one that does not is stopped.
    let deadline = Instant::now() + Duration::from_secs(5);
    for h in &mut helpers {
        while h.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if h.try_wait()?.is_none() {
            let _ = h.kill();
            let _ = h.wait();
        }
    }
    Ok(out)
}

/// A recorded realtime run: its folder's own files.
pub struct Recorded {
    /// The run folder.
    pub dir: PathBuf,
    scenario_path: PathBuf,
    /// Its scenario.toml.
    pub scenario: Scenario,
    rover_path: PathBuf,
    /// Its rover.toml.
    pub params: Params,
    road: Source,
    damper: Source,
    /// The run's command limits (its internal sources passed them too).
    limits: Limits,
    /// The steps in its log.
    pub steps: u64,
}

/// The realtime run in folder `dir`, one with an external source.
pub fn recorded(dir: &Path) -> Result<Recorded> {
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

/// `qrm control` running the recorded scenario's own law.
pub fn law_cmd(r: &Recorded) -> Result<String> {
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
pub fn resimulate(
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
    write_atomic(&settings, toml::to_string(&config)?.as_bytes())
        .with_context(|| format!("cannot write {}", settings.display()))?;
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
