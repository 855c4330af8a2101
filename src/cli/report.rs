//! `qrm report RUN_DIR`: what a recorded realtime run's latency cost. The
//! run beside two lockstep resimulations with the same controller: with no
//! delay at all, and with the run's own delay profile (which command acted
//! at each step); the comfort, tire-load and travel figures side by side.

use std::path::Path;

use anyhow::{bail, Context, Result};
use qrm_bridge::flight_log::{FlightLogReader, FILE_NAME};
use qrm_bridge::latency_study::{point_from_log, LatencyPoint, METRICS};
use qrm_bridge::run_folder::{check_output, write_atomic, OutputKind};
use qrm_view::report::Measured;

use super::args::ReportArgs;
use super::lockstep_run::{law_cmd, recorded, resimulate, Recorded};

/// The controller for the resimulations: the one given, or `qrm control`
/// with the scenario's own law.
fn controller_cmd(a: &ReportArgs, r: &Recorded) -> Result<String> {
    match &a.controller_cmd {
        Some(c) => Ok(c.clone()),
        None => law_cmd(r),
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
    check_output(&out_dir, OutputKind::Folder).context("--out")?;
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("--out: cannot create {}", out_dir.display()))?;
    let cmd = controller_cmd(a, &r)?;
    let (m, zero) = measure(&r, &cmd, &log, &out_dir)?;
    let json = serde_json::json!({
        "run": r.dir,
        "controller": cmd,
        "steps": r.steps,
        "realtime": m.realtime,
        "zero_delay_resimulation": m.zero,
        "delay_profile_resimulation": m.profile,
        "resimulation_identical_to_the_run": m.identical,
        "latency_cost_pct": METRICS.iter().map(|x| (x.to_string(), serde_json::json!(m.cost(x)))).collect::<serde_json::Map<_, _>>(),
    });
    let path = out_dir.join("report.json");
    write_atomic(&path, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    qrm_view::figures::report(&out_dir.join("report.png"), &log, &zero, &r.dir)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{}", m.text(&r.dir, r.steps, &cmd, &out_dir));
    }
    Ok(0)
}

/// The run and its two resimulations into `out_dir`, measured; the
/// zero-delay resimulation's log.
fn measure(
    r: &Recorded,
    cmd: &str,
    log: &FlightLogReader,
    out_dir: &Path,
) -> Result<(Measured, FlightLogReader)> {
    let point = |log: &FlightLogReader| -> Result<LatencyPoint> {
        Ok(point_from_log(
            &r.params,
            &r.scenario,
            0,
            f64::NAN,
            log,
            None,
        )?)
    };
    let realtime = point(log)?;
    let zero_dir = out_dir.join("zero-delay");
    let zero = resimulate(r, cmd, &["--delay-steps", "0"], &zero_dir, "zero")?;
    let dir_arg = r.dir.display().to_string();
    let profile_dir = out_dir.join("delay-profile");
    let profiled = resimulate(
        r,
        cmd,
        &["--delay-profile", &dir_arg],
        &profile_dir,
        "profile",
    )?;
    let identical = log.len() == profiled.len()
        && log
            .records()
            .zip(profiled.records())
            .all(|(x, y)| x.state == y.state && x.inputs == y.inputs);
    let m = Measured {
        realtime,
        zero: point(&zero)?,
        profile: point(&profiled)?,
        identical,
    };
    Ok((m, zero))
}
