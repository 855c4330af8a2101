//! One lockstep plant run with the processes that answer it, recorded into a
//! folder: what `qrm study latency --controller-cmd` and `qrm report` run.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

/// Who answers the plant's samples.
pub(super) struct Answerers<'a> {
    /// A shell command with `{instance}` where the instance goes (the damper).
    pub controller: Option<&'a str>,
    /// `qrm rig` plays this scenario's road (the road).
    pub rig: Option<&'a Path>,
}

/// `qrm plant --mode lockstep` of `scenario` (and `rover`) with `plant_args`,
/// recorded into `dir` (emptied first), with `answerers` started beside it
/// on a fresh instance named after `tag`. Returns the plant's output; a
/// helper still running 5 s after the plant ended is stopped.
pub(super) fn lockstep_run(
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
