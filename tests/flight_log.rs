//! The flight log end to end: a SIGKILLed plant loses no step a subscriber
//! saw, and a run the disk cannot hold is refused before it starts.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{check, instance, qrm, scratch, signal, Proc};

fn csv_rows(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect()
}

#[test]
fn a_sigkilled_plant_keeps_every_step_a_subscriber_saw() {
    let dir = scratch("killed");
    let inst = instance("killed");
    let rec = dir.join("run");
    let plant = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--rate-hz",
            "1000",
            "--duration-s",
            "30",
            "--damper",
            "external",
            "--connect-timeout-s",
            "0",
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    let ctl = Proc::spawn(
        "control",
        &[
            "control",
            "skyhook",
            "--instance",
            &inst,
            "--wait",
            "hybrid",
        ],
    );
    // Our own subscriber: the newest sample it has seen when the plant dies.
    let t0 = Instant::now();
    let ports = loop {
        match qrm_bridge::ports::ClientPorts::open(&inst, "kill-probe", false) {
            Ok(p) => break p,
            Err(_) if t0.elapsed() < Duration::from_secs(20) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("no plant: {e}"),
        }
    };
    let mut seen = 0u64;
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        if let Ok(Some(s)) = ports.sensors.receive() {
            seen = seen.max(s.payload().step);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    signal(plant.pid(), 9);
    let out = plant.finish(Duration::from_secs(10));
    assert_eq!(out.status.code(), None, "killed by a signal");
    drop(ctl);
    assert!(seen > 1000, "the run got going: {seen} steps seen");
    assert!(
        !rec.join("trajectory.csv").exists(),
        "no CSV before the export"
    );

    let exported = qrm(&["export", rec.to_str().unwrap(), "--json"]);
    let report: serde_json::Value = serde_json::from_str(&check(&exported, "export")).unwrap();
    assert_eq!(
        report["closed"], false,
        "the log says its writer did not close it"
    );
    // Sample `seen` is the state after step seen - 1, whose record goes to
    // the log right after that sample: at worst the kill fell in between.
    let rows = csv_rows(&rec.join("trajectory.csv"));
    assert!(
        rows.len() as u64 >= seen - 1,
        "{} rows exported, the subscriber saw sample {seen}",
        rows.len()
    );
    assert_eq!(report["rows"].as_u64().unwrap(), rows.len() as u64);
    assert_eq!(csv_rows(&rec.join("commands.csv")).len(), rows.len());
    // Rebuilt histograms: one wake-up and one compute entry per step.
    let h = &report["histograms"];
    assert_eq!(
        h["wakeup_latency_ns"]["count"].as_u64().unwrap(),
        rows.len() as u64
    );
    assert_eq!(
        h["compute_ns"]["count"].as_u64().unwrap(),
        rows.len() as u64
    );
    assert!(h["round_trip_damper_ns"]["count"].as_u64().unwrap() > 500);

    let replayed = qrm(&["replay", rec.to_str().unwrap()]);
    let text = check(&replayed, "replay");
    assert!(text.contains("every row identical"), "{text}");
}

#[test]
fn a_run_the_disk_cannot_hold_is_refused_before_it_starts() {
    let dir = scratch("tmpfs");
    let mnt = dir.join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args([
            "-t",
            "tmpfs",
            "-o",
            "size=1m",
            "tmpfs",
            mnt.to_str().unwrap(),
        ])
        .output();
    match mounted {
        Ok(o) if o.status.success() => {}
        Ok(o) => {
            println!(
                "skipped: cannot mount a 1 MiB tmpfs here ({})",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return;
        }
        Err(e) => {
            println!("skipped: no mount command ({e})");
            return;
        }
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&mnt);
    let rec = mnt.join("run");
    let t0 = Instant::now();
    let out = qrm(&[
        "plant",
        "--scenario",
        "config/scenarios/demo.toml",
        "--instance",
        &instance("tmpfs"),
        "--duration-s",
        "10",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("NoSpace") && err.contains("needs"), "{err}");
    assert!(err.contains(rec.to_str().unwrap()), "names where: {err}");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "refused at start, not after a run"
    );
    let left: Vec<_> = std::fs::read_dir(&mnt).unwrap().collect();
    assert!(left.is_empty(), "nothing left behind: {left:?}");
}
