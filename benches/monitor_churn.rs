//! Monitors coming and going beside a realtime plant: 20 `qrm monitor`
//! processes start and go (SIGKILL, SIGTERM) during a 1 kHz run, and the
//! step plus its slack (where a monitor's connection is set up) is read from
//! the flight log: the longest, and its percentiles. The loop's promise is
//! that no step with its slack takes two periods; this prints how close it
//! comes on this machine. `tests/housekeeping.rs` checks the same run's logic.
//!
//! `cargo build --release && cargo bench --bench monitor_churn`
//! (QRM_BENCH_SECONDS: the run's length, default 7).

#[path = "common.rs"]
mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

const PERIOD_NS: u64 = 1_000_000;

fn main() {
    println!("machine: {}", common::machine());
    let exe = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/qrm");
    assert!(exe.exists(), "build first: cargo build --release");
    let secs = common::seconds(7.0);
    let instance = format!("churn-{}", std::process::id());
    let dir = std::env::temp_dir().join(&instance);
    let record = dir.join("run");
    let plant = Command::new(&exe)
        .args([
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
        ])
        .arg(&instance)
        .args(["--rate-hz", "1000", "--duration-s", &secs.to_string()])
        .args(["--no-plots", "--json", "--record"])
        .arg(&record)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("qrm plant starts");
    // The monitors come and go through the run: one every run/25.
    let gap = Duration::from_secs_f64(secs / 25.0);
    std::thread::sleep(gap);
    for i in 0..20 {
        let mut m = Command::new(&exe)
            .args([
                "monitor",
                "--instance",
                &instance,
                "--json",
                "--interval-ms",
                "10",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("qrm monitor starts");
        std::thread::sleep(gap / 2);
        let sig = if i % 2 == 0 {
            libc::SIGKILL
        } else {
            libc::SIGTERM
        };
        // SAFETY: a child of ours.
        unsafe { libc::kill(m.id() as i32, sig) };
        let _ = m.wait();
        std::thread::sleep(gap / 2);
    }
    let out = plant.wait_with_output().expect("the plant ends");
    assert!(out.status.success(), "the plant failed");
    let log = qrm_bridge::flight_log::FlightLogReader::open(&record.join("steps.qlog"))
        .expect("the run's flight log");
    let (mut with_slack, mut compute, mut slack) = (
        common::histogram(),
        common::histogram(),
        common::histogram(),
    );
    let mut over_two_periods = 0;
    let mut worst = (0, 0, 0, 0);
    for r in log.records() {
        let t = r.compute_ns + r.slack_ns;
        let _ = with_slack.record(t.max(1));
        let _ = compute.record(r.compute_ns.max(1));
        let _ = slack.record(r.slack_ns.max(1));
        over_two_periods += u64::from(t >= 2 * PERIOD_NS);
        if t > worst.1 {
            worst = (r.step, t, r.compute_ns, r.slack_ns);
        }
    }
    println!(
        "{} steps at 1 kHz, 20 monitors coming and going (10 SIGKILL, 10 SIGTERM)",
        log.len()
    );
    println!("{}", common::header());
    println!("{}", common::row("step + slack", &with_slack));
    println!("{}", common::row("step (compute)", &compute));
    println!("{}", common::row("slack work", &slack));
    println!(
        "longest step with its slack: {:.1} us at step {} (compute {:.1} us, slack {:.1} us); \
         {over_two_periods} of {} steps took two periods or more",
        worst.1 as f64 / 1e3,
        worst.0,
        worst.2 as f64 / 1e3,
        worst.3 as f64 / 1e3,
        log.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
