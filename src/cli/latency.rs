//! `qrm study latency`: what each step of delay costs the rig.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use qrm_bridge::flight_log::{FlightLogReader, FILE_NAME};
use qrm_bridge::latency_study::{
    finish, linear_margin, point_from_log, run_latency_study, LatencyPoint, LatencyStudy,
    LatencyStudyOptions,
};
use qrm_bridge::run_folder::{check_output, write_atomic, OutputKind};
use qrm_plant::{Params, Scenario, MAX_DELAY_STEPS};
use qrm_view::studies::{latency_csv, latency_text, profile_text};
use serde_json::Value;

use super::args::LatencyStudyArgs;
use super::lockstep_run::{law_cmd, lockstep_run, recorded, resimulate, Answerers};
use super::shared::{load_rover, progress_bar};

/// `A..B` (every `step`, both ends) or `a,b,c`.
fn parse_delays(text: &str, step: u32) -> Result<Vec<u32>> {
    let allowed = format!("whole steps in [0, {MAX_DELAY_STEPS}]");
    let num = |t: &str| -> Result<u32> {
        let n: u32 = t
            .trim()
            .parse()
            .with_context(|| format!("--delays: `{t}` is not a delay: {allowed}"))?;
        if n > MAX_DELAY_STEPS {
            bail!("--delays: {n} is not allowed: {allowed}");
        }
        Ok(n)
    };
    if let Some((a, b)) = text.split_once("..") {
        let (a, b) = (num(a)?, num(b)?);
        if b < a {
            bail!("--delays {text}: the range runs backwards");
        }
        if step == 0 || step > MAX_DELAY_STEPS {
            bail!("--step = {step} is not allowed: in [1, {MAX_DELAY_STEPS}]");
        }
        let mut v: Vec<u32> = (a..=b).step_by(step as usize).collect();
        if v.last() != Some(&b) {
            v.push(b);
        }
        return Ok(v);
    }
    text.split(',').map(num).collect()
}

pub fn run(a: &LatencyStudyArgs) -> Result<()> {
    check_output(&a.out, OutputKind::Folder).context("--out")?;
    let (p, rover) = load_rover(&a.rover)?;
    let scenario = Scenario::load(&a.scenario).context("cannot use the scenario")?;
    let opts = LatencyStudyOptions {
        delays: parse_delays(&a.delays, a.step)?,
        tolerance_pct: a.tolerance_pct,
        gain_z_dot_n_s: a.gain_n_s,
        threads: a.threads,
    };
    if let Some(g) = a.gain_n_s {
        anyhow::ensure!(
            g.is_finite() && g.abs() <= 1e9,
            "--gain-n-s = {g} is not allowed: a finite gain within 1e9 N s"
        );
    }
    let delays = opts.checked_delays().context("--delays")?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let t0 = Instant::now();
    let study = sweep(a, &p, &scenario, &opts, &delays)?;
    let profile = match &a.profile {
        Some(dir) => Some(profile_point(a, dir, &study)?),
        None => None,
    };
    let wall_s = t0.elapsed().as_secs_f64();
    let json = serde_json::json!({
        "scenario": a.scenario,
        "rover": rover,
        "controller": match &a.controller_cmd {
            Some(c) => c.clone(),
            None => scenario.controller.kind().to_string(),
        },
        "wall_s": wall_s,
        "study": study,
        "profile": profile,
    });
    let files = write_files(a, &study, &json, &rover)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{}", latency_text(&study, wall_s));
        if let Some(p) = &profile {
            println!("{}", profile_text(p));
        }
        println!("\nwrote {files}");
    }
    Ok(())
}

/// One run per delay: the internal controller's in threads, or an external
/// controller's one after the other; with a progress bar.
fn sweep(
    a: &LatencyStudyArgs,
    p: &Params,
    scenario: &Scenario,
    opts: &LatencyStudyOptions,
    delays: &[u32],
) -> Result<LatencyStudy> {
    let stop = qrm_bridge::signals::install();
    let template = "study latency {bar:40} {pos}/{len} delays, {eta} left";
    let progress = progress_bar(delays.len() as u64, template);
    let study = match &a.controller_cmd {
        None => run_latency_study(p, scenario, opts, stop, &|done, _| {
            progress.set_position(done as u64)
        })
        .context("the latency study failed")?,
        Some(cmd) => {
            let linear = linear_margin(p, scenario, delays, a.gain_n_s)?;
            let mut points = Vec::new();
            for (i, &n) in delays.iter().enumerate() {
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    bail!("stopped after {i} of {} delays", delays.len());
                }
                let radius = linear.radii[i].spectral_radius;
                points.push(external_point(a, p, scenario, cmd, n, radius)?);
                progress.set_position(i as u64 + 1);
            }
            finish(scenario, points, linear, a.tolerance_pct)
        }
    };
    progress.finish_and_clear();
    Ok(study)
}

/// latency.csv, latency.json and latency.png into the `--out` folder;
/// their names.
fn write_files(
    a: &LatencyStudyArgs,
    study: &LatencyStudy,
    json: &Value,
    rover: &str,
) -> Result<String> {
    let csv_path = a.out.join("latency.csv");
    let json_path = a.out.join("latency.json");
    let png_path = a.out.join("latency.png");
    for (path, bytes) in [
        (&csv_path, latency_csv(study).into_bytes()),
        (&json_path, serde_json::to_string_pretty(json)?.into_bytes()),
    ] {
        write_atomic(path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    qrm_view::figures::latency_study(&png_path, study, &a.scenario, rover)?;
    Ok(format!(
        "{}, {}, {}",
        csv_path.display(),
        json_path.display(),
        png_path.display()
    ))
}

/// A recorded realtime run's delay profile replayed in lockstep, measured,
/// and the fixed delay of the sweep whose W_k RMS is nearest it.
fn profile_point(a: &LatencyStudyArgs, dir: &Path, study: &LatencyStudy) -> Result<Value> {
    let r = recorded(dir)?;
    if (r.scenario.dt_s() - study.dt_s).abs() > 1e-15 {
        bail!(
            "--profile {}: its step is {} s, the study's {} s",
            dir.display(),
            r.scenario.dt_s(),
            study.dt_s
        );
    }
    let cmd = match &a.controller_cmd {
        Some(c) => c.clone(),
        None => law_cmd(&r)?,
    };
    let d = dir.display().to_string();
    let log = resimulate(
        &r,
        &cmd,
        &["--delay-profile", &d],
        &a.out.join("runs").join("profile"),
        "profile",
    )?;
    let point = point_from_log(&r.params, &r.scenario, 0, f64::NAN, &log, None)?;
    let run = point_from_log(
        &r.params,
        &r.scenario,
        0,
        f64::NAN,
        &FlightLogReader::open(&dir.join(FILE_NAME))?,
        None,
    )?;
    // A fixed delay it compares with only over runs of the same length.
    let equivalent = (r.steps == study.steps_per_run)
        .then(|| {
            study.points.iter().min_by(|x, y| {
                (x.wk_rms_m_s2 - point.wk_rms_m_s2)
                    .abs()
                    .total_cmp(&(y.wk_rms_m_s2 - point.wk_rms_m_s2).abs())
            })
        })
        .flatten()
        .map(|p| p.delay_steps);
    Ok(serde_json::json!({
        "run": d,
        "controller": cmd,
        "point": point,
        "realtime_run": run,
        "equivalent_delay_steps": equivalent,
    }))
}

/// One lockstep run at delay `n` with the external controller `cmd`.
fn external_point(
    a: &LatencyStudyArgs,
    p: &Params,
    scenario: &Scenario,
    cmd: &str,
    n: u32,
    radius: f64,
) -> Result<LatencyPoint> {
    let dir: PathBuf = a.out.join("runs").join(format!("delay-{n}"));
    let delay = n.to_string();
    let out = lockstep_run(
        &format!("latency-{n}"),
        &a.scenario,
        a.rover.rover.as_deref(),
        &["--damper", "external", "--delay-steps", &delay],
        &Answerers {
            controller: Some(cmd),
            rig: None,
        },
        &dir,
    )?;
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "the plant at delay {n} gave no summary ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )
    })?;
    let reason = summary["end"]["reason"].as_str().unwrap_or("unknown");
    let stopped_by = (reason != "completed").then(|| summary["end"].to_string());
    if reason == "lockstep_timeout" || reason == "sources_missing" {
        bail!(
            "the controller at delay {n} did not answer (`{cmd}`): {}",
            summary["end"]
        );
    }
    let log = FlightLogReader::open(&dir.join(FILE_NAME))?;
    Ok(point_from_log(p, scenario, n, radius, &log, stopped_by)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_parse_as_ranges_and_lists() {
        assert_eq!(parse_delays("0..4", 1).unwrap(), vec![0, 1, 2, 3, 4]);
        assert_eq!(parse_delays("0..40", 15).unwrap(), vec![0, 15, 30, 40]);
        assert_eq!(parse_delays("0,1,3,20", 1).unwrap(), vec![0, 1, 3, 20]);
        for bad in ["4..1", "0..300", "x", "1,,2"] {
            assert!(parse_delays(bad, 1).is_err(), "{bad}");
        }
        assert!(parse_delays("0..4", 0).is_err());
    }
}
