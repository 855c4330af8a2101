//! `qrm report RUN_DIR`: what a recorded realtime run's latency cost. The
//! run beside two lockstep resimulations with the same controller: with no
//! delay at all, and with the run's own delay profile (which command acted
//! at each step); the comfort, tire-load and travel figures side by side.

use std::path::Path;

use anyhow::{bail, Context, Result};
use qrm_bridge::flight_log::{FlightLogReader, FILE_NAME};
use qrm_bridge::latency_study::{point_from_log, LatencyPoint, METRICS};
use qrm_bridge::run_folder::{check_output, write_atomic, OutputKind};
use qrm_view::table::table;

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

/// The three runs, measured: the realtime run and its two resimulations.
struct Measured {
    realtime: LatencyPoint,
    zero: LatencyPoint,
    profile: LatencyPoint,
    /// The delay-profile resimulation repeats the run bit for bit.
    identical: bool,
}

impl Measured {
    /// What the loop's latency cost metric `m` against zero delay \[%\].
    fn cost(&self, m: &str) -> f64 {
        let z = self.zero.metric(m).unwrap_or(f64::NAN);
        let p = self.realtime.metric(m).unwrap_or(f64::NAN);
        100.0 * (p - z) / z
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
        print_report(&r, &cmd, &m, &out_dir);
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

fn print_report(r: &Recorded, cmd: &str, m: &Measured, out_dir: &Path) {
    let mut rows = vec![vec![
        "metric".to_string(),
        "zero delay (lockstep)".into(),
        "delay profile (lockstep)".into(),
        "the realtime run".into(),
        "latency cost".into(),
    ]];
    for x in METRICS {
        rows.push(vec![
            x.to_string(),
            format!("{:.6}", m.zero.metric(x).unwrap_or(f64::NAN)),
            format!("{:.6}", m.profile.metric(x).unwrap_or(f64::NAN)),
            format!("{:.6}", m.realtime.metric(x).unwrap_or(f64::NAN)),
            format!("{:+.2} %", m.cost(x)),
        ]);
    }
    println!(
        "{}: {} realtime steps; controller for the resimulations: {cmd}",
        r.dir.display(),
        r.steps
    );
    print!("{}", table(&rows));
    println!(
        "\nthis loop's latency cost {:+.2} % of W_k comfort ({:+.2} % dynamic tire load)",
        m.cost("wk_rms_m_s2"),
        m.cost("dynamic_tire_load")
    );
    println!(
        "the delay-profile resimulation {} the realtime run{}",
        if m.identical {
            "repeats"
        } else {
            "differs from"
        },
        if m.identical {
            " bit for bit"
        } else {
            " (a controller that is not deterministic, or not the run's)"
        }
    );
    println!("wrote {}", out_dir.display());
}
