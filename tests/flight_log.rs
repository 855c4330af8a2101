//! The flight log end to end: a SIGKILLed plant loses no step a subscriber
//! saw, and a run the disk cannot hold is refused before it starts.

use crate::common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{check, instance, qrm, scratch, signal, Proc, START_LIMIT};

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
    let dir = scratch("log-killed");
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
            "60",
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
        &["control", "skyhook", "--instance", &inst, "--wait", "event"],
    );
    common::wait_owner(&inst, common::Owned::Damper, ctl.pid());
    // Our own subscriber: the newest sample it has seen when the plant dies.
    let ports = common::wait_for("the plant's samples", START_LIMIT, || {
        qrm_protocol::ports::ClientPorts::open(&inst, "kill-probe", false).ok()
    });
    let mut seen = 0u64;
    common::wait_for("a sample past step 1000", START_LIMIT, || {
        if let Ok(Some(s)) = ports.sensors.receive() {
            seen = seen.max(s.payload().step);
        }
        (seen > 1000).then_some(())
    });
    signal(plant.pid(), 9);
    let out = plant.finish(Duration::from_secs(10));
    assert_eq!(out.status.code(), None, "killed by a signal");
    drop(ctl);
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
    // The rebuilt round trips are the log's, one per command applied that
    // answered a sample the plant still knew; the samples named the
    // controller the owner before the kill, so its commands are in the log.
    let log =
        qrm_bridge::flight_log::FlightLogReader::open(&rec.join(qrm_bridge::flight_log::FILE_NAME))
            .unwrap();
    let applied = log
        .records()
        .filter(|r| r.bits & qrm_bridge::flight_log::record_bits::DAMPER_FRESH != 0)
        .count() as u64;
    let round_trips = log
        .records()
        .filter(|r| r.damper_round_trip_ns != qrm_bridge::flight_log::NONE_NS)
        .count() as u64;
    assert!(
        applied > 0 && round_trips <= applied,
        "{round_trips} of {applied}"
    );
    assert_eq!(
        h["round_trip_damper_ns"]["count"].as_u64().unwrap(),
        round_trips
    );

    // No summary.json vouches for the files of a killed run: said, and
    // replayed when told to go without the digests.
    let refused = qrm(&["replay", rec.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&refused.stdout).contains("summary.json is missing"),
        "{}",
        String::from_utf8_lossy(&refused.stdout)
    );
    let replayed = qrm(&["replay", rec.to_str().unwrap(), "--ignore-digests"]);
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
    const TEST: &str = "flight_log::a_run_the_disk_cannot_hold_is_refused_before_it_starts";
    match mounted {
        Ok(o) if o.status.success() => {}
        Ok(o) => {
            let why = format!(
                "cannot mount a 1 MiB tmpfs here ({})",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return common::skip(TEST, &why);
        }
        Err(e) => return common::skip(TEST, &format!("no mount command ({e})")),
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&mnt);
    let rec = mnt.join("run");
    // The space is checked before the plant waits for its sources: a plant
    // that got past the check would wait here for a damper that never
    // connects, and the hang guard would say so.
    let out = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &instance("tmpfs"),
            "--duration-s",
            "10",
            "--damper",
            "external",
            "--connect-timeout-s",
            "600",
            "--record",
            rec.to_str().unwrap(),
        ],
    )
    .finish(START_LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("NoSpace") && err.contains("needs"), "{err}");
    assert!(err.contains(rec.to_str().unwrap()), "names where: {err}");
    assert!(
        out.stdout.is_empty(),
        "no run summary: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let left: Vec<_> = std::fs::read_dir(&mnt).unwrap().collect();
    assert!(left.is_empty(), "nothing left behind: {left:?}");
}

/// The log's header names the plant's quantities as the table of columns
/// does, with its units, where the record holds them (state, inputs,
/// outputs after `step` and `t_ns`).
#[test]
fn the_logs_columns_are_the_tables() {
    use qrm_bridge::flight_log::COLUMNS;
    use qrm_plant::columns::{INPUTS, OUTPUTS, STATE};
    let table: Vec<(&str, &str, &str)> = STATE
        .iter()
        .chain(&INPUTS)
        .chain(&OUTPUTS)
        .map(|c| (c.name, "f64", c.unit))
        .collect();
    assert_eq!(COLUMNS[..2], [("step", "u64", "1"), ("t_ns", "u64", "ns")]);
    assert_eq!(COLUMNS[2..2 + table.len()], table[..]);
}
