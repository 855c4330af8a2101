//! Soak: the plant at 1 kHz (or QRM_SOAK_RATE_HZ) with the rig and a
//! skyhook controller as three processes, for an hour (or
//! QRM_SOAK_SECONDS). The plant's RSS is sampled every
//! QRM_SOAK_SAMPLE_SECONDS (default 60), with the page faults of its step
//! thread and of the flight log's keeper thread. At the end: the plant's
//! start-up (its own `summary.json` figure), the largest RSS, the steps
//! over 1 ms from the flight log, and the goals (first step within 0.5 s,
//! RSS under 256 MiB, no page fault of the step thread past its first
//! sample). Samples recorded must equal steps. Not a CI test.
//!
//! `cargo build --release && QRM_SOAK_SECONDS=600 QRM_SOAK_RATE_HZ=10000 cargo bench --bench soak`
//! (`QRM_SOAK_QRM=PATH`: run that qrm binary instead of target/release/qrm)

#[path = "common.rs"]
mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Minor and major page faults of thread `tid` of process `pid`.
fn thread_faults(pid: u32, tid: u32) -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/stat")).ok()?;
    // After the name's closing parenthesis: state is field 3, minflt 10, majflt 12.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some((f.get(7)?.parse().ok()?, f.get(9)?.parse().ok()?))
}

/// The thread of `pid` named `name`.
fn thread_named(pid: u32, name: &str) -> Option<u32> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .find(|tid| {
            std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/comm"))
                .is_ok_and(|c| c.trim() == name)
        })
}

fn main() {
    println!("machine: {}", common::machine());
    let secs: f64 = std::env::var("QRM_SOAK_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3600.0);
    let every: f64 = std::env::var("QRM_SOAK_SAMPLE_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60.0);
    let rate_hz: f64 = std::env::var("QRM_SOAK_RATE_HZ")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000.0);
    // QRM_SOAK_QRM: another qrm binary (an older build, to compare).
    let exe = std::env::var_os("QRM_SOAK_QRM")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/qrm")
        });
    assert!(exe.exists(), "build first: cargo build --release");
    let instance = format!("soak-{}", std::process::id());
    let dir = std::env::temp_dir().join(&instance);
    let scenario = "config/scenarios/demo.toml";
    let dur = secs.to_string();
    let mut plant = Command::new(&exe)
        .args([
            "plant",
            "--scenario",
            scenario,
            "--instance",
            &instance,
            "--rate-hz",
            &rate_hz.to_string(),
            "--duration-s",
            &dur,
            "--road",
            "external",
            "--damper",
            "external",
            "--record",
            dir.to_str().unwrap(),
            "--json",
            "--no-plots",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("plant");
    let client = |args: &[&str]| {
        Command::new(&exe)
            .args(args)
            .args([
                "--instance",
                &instance,
                "--wait",
                "hybrid",
                "--timeout-s",
                "30",
            ])
            .stdout(Stdio::null())
            .spawn()
            .expect("client")
    };
    let mut rig = client(&["rig", "--scenario", scenario]);
    let mut ctl = client(&["control", "skyhook", "--max-torque-nm", "400"]);
    let t0 = Instant::now();
    let mut samples = Vec::new();
    let pid = plant.id();
    let mut keeper = None;
    let mut step_faults = Vec::new();
    println!(
        "{:>8} {:>10} {:>22} {:>22}",
        "t [s]", "RSS [KiB]", "step thread faults", "log keeper faults"
    );
    loop {
        std::thread::sleep(Duration::from_secs_f64(every.min(secs + 5.0)));
        if plant.try_wait().ok().flatten().is_some() {
            break;
        }
        keeper = keeper.or_else(|| thread_named(pid, "qrm-log-keeper"));
        let faults = |tid: Option<u32>| {
            tid.and_then(|t| thread_faults(pid, t))
                .map(|(min, maj)| format!("{min} minor, {maj} major"))
                .unwrap_or_else(|| "-".into())
        };
        if let Some(r) = rss_kib(pid) {
            println!(
                "{:>8.0} {:>10} {:>22} {:>22}",
                t0.elapsed().as_secs_f64(),
                r,
                faults(Some(pid)),
                faults(keeper)
            );
            samples.push(r);
        }
        if let Some(f) = thread_faults(pid, pid) {
            step_faults.push(f.0 + f.1);
        }
    }
    let out = plant.wait_with_output().expect("plant output");
    let _ = rig.wait();
    let _ = ctl.wait();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary.json on stdout");
    let steps = v["steps"].as_u64().unwrap_or(0);
    let rows = v["trajectory_rows"].as_u64().unwrap_or(0);
    let wake = v["histograms"]["wakeup_latency_ns"]["count"]
        .as_u64()
        .unwrap_or(0);
    println!(
        "steps {steps}, trajectory rows {rows}, wake-up entries {wake}, end {}",
        v["end"]
    );
    println!(
        "overruns {} (+{} in grace)",
        v["pace"]["overruns"], v["pace"]["overruns_in_grace"]
    );
    let setup_s = v["startup"]["setup_s"].as_f64().unwrap_or(f64::NAN);
    println!(
        "start-up: {:.3} s to the first step (goal 0.5 s), {:.3} s more waiting for the rig and the controller",
        setup_s,
        v["startup"]["sources_wait_s"].as_f64().unwrap_or(f64::NAN)
    );
    let mut max_rss = 0;
    if let (Some(first), Some(last)) = (samples.first(), samples.last()) {
        max_rss = *samples.iter().max().unwrap();
        println!(
            "RSS first {first} KiB, last {last} KiB, max {max_rss} KiB (goal under {} KiB), growth {} KiB",
            256 * 1024,
            *last as i64 - *first as i64
        );
    }
    let late = step_faults.last().unwrap_or(&0) - step_faults.first().unwrap_or(&0);
    println!("page faults of the step thread after the first sample: {late} (goal 0)");
    let log = qrm_bridge::flight_log::FlightLogReader::open(&dir.join("steps.qlog"))
        .expect("the run's flight log");
    let (mut compute, mut wake, mut slack) = (0u64, 0u64, 0u64);
    let mut longest = (0, 0);
    for r in log.records() {
        compute += u64::from(r.compute_ns > 1_000_000);
        wake += u64::from(
            r.wakeup_latency_ns != qrm_bridge::flight_log::NONE_NS
                && r.wakeup_latency_ns > 1_000_000,
        );
        slack += u64::from(r.slack_ns > 1_000_000);
        longest = longest.max((r.compute_ns, r.step));
    }
    println!(
        "steps over 1 ms: compute {compute}, wake-up {wake}, slack work {slack}; the longest compute {:.3} ms (step {})",
        longest.0 as f64 / 1e6,
        longest.1
    );
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(rows, steps, "every step recorded");
    let met = |ok: bool| if ok { "met" } else { "MISSED" };
    println!(
        "goals: first step within 0.5 s {}, RSS under 256 MiB {}, no page fault of the step thread {}",
        met(setup_s <= 0.5),
        met(max_rss < 256 * 1024),
        met(late == 0)
    );
}
