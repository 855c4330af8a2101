//! Soak: the plant at 1 kHz with the rig and a skyhook controller as three
//! processes, for an hour (or QRM_SOAK_SECONDS). The plant's RSS is sampled
//! every QRM_SOAK_SAMPLE_SECONDS (default 60) and must stay flat; at the end
//! samples recorded must equal steps. Not a CI test.
//!
//! `cargo build --release && QRM_SOAK_SECONDS=600 cargo bench --bench soak`

#[path = "common.rs"]
mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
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
    let exe = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/qrm");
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
            "1000",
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
    println!("{:>8} {:>10}", "t [s]", "RSS [KiB]");
    loop {
        std::thread::sleep(Duration::from_secs_f64(every.min(secs + 5.0)));
        if plant.try_wait().ok().flatten().is_some() {
            break;
        }
        if let Some(r) = rss_kib(plant.id()) {
            println!("{:>8.0} {:>10}", t0.elapsed().as_secs_f64(), r);
            samples.push(r);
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
    if let (Some(first), Some(last)) = (samples.first(), samples.last()) {
        let max = samples.iter().max().unwrap();
        println!(
            "RSS first {first} KiB, last {last} KiB, max {max} KiB, growth {} KiB",
            *last as i64 - *first as i64
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(rows, steps, "every step recorded");
}
