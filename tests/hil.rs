//! End-to-end tests of the plant service: real processes over real shared
//! memory. Each test uses its own instance name, so they run in parallel and
//! never see each other's services; processes are killed if a test fails.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

mod common;

use common::{check, instance, scratch, Proc, QRM};

fn simulate_sampled(scenario: &str, out: &Path) -> Vec<u8> {
    let o = Command::new(QRM)
        .args([
            "simulate",
            "--scenario",
            scenario,
            "--inputs",
            "sampled",
            "--out",
            out.to_str().unwrap(),
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    check(&o, "simulate");
    std::fs::read(out).unwrap()
}

/// Plant in lockstep with the rig and a controller: returns trajectory.csv.
fn lockstep_run(test: &str, scenario: &str, law: &[&str], dir: &Path) -> Vec<u8> {
    let (record, v) = common::lockstep_run(test, scenario, law, dir);
    assert_eq!(v["end"]["reason"], "completed", "{v}");
    assert_eq!(v["steps"], v["steps_planned"]);
    assert_eq!(v["trajectory_rows"], v["steps"]);
    assert_eq!(v["inputs"], "sampled", "an external road arrives sampled");
    std::fs::read(record.join("trajectory.csv")).unwrap()
}

fn first_difference(a: &[u8], b: &[u8]) -> String {
    let (a, b) = (String::from_utf8_lossy(a), String::from_utf8_lossy(b));
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        if x != y {
            return format!("line {}:\n  offline:  {x}\n  lockstep: {y}", i + 1);
        }
    }
    format!("lengths {} vs {}", a.lines().count(), b.lines().count())
}

#[test]
fn lockstep_passive_matches_offline_sampled_bit_for_bit() {
    let dir = scratch("lockstep-passive");
    let scenario = "config/scenarios/iso8608_class_c.toml";
    let offline = simulate_sampled(scenario, &dir.join("offline.csv"));
    let first = lockstep_run("lp1", scenario, &["passive"], &dir.join("a"));
    assert!(
        offline == first,
        "differs at {}",
        first_difference(&offline, &first)
    );
    let second = lockstep_run("lp2", scenario, &["passive"], &dir.join("b"));
    assert!(first == second, "two lockstep runs differ");
    assert_eq!(String::from_utf8_lossy(&first).lines().count(), 12_001);
}

#[test]
fn lockstep_skyhook_matches_offline_skyhook_bit_for_bit() {
    let dir = scratch("lockstep-skyhook");
    // demo.toml's controller is skyhook 2000 N s/m, 400 N m.
    let scenario = "config/scenarios/demo.toml";
    let offline = simulate_sampled(scenario, &dir.join("offline.csv"));
    let law = ["skyhook", "--c-sky-n-s-m", "2000", "--max-torque-nm", "400"];
    let run = lockstep_run("ls1", scenario, &law, &dir.join("a"));
    assert!(
        offline == run,
        "differs at {}",
        first_difference(&offline, &run)
    );
    // The torque column is not trivially zero.
    let text = String::from_utf8_lossy(&run);
    let nonzero = text
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(13) != Some("0.0"))
        .count();
    assert!(nonzero > 4000, "{nonzero} rows with torque");
    // A different gain gives a different trajectory: the comparison can fail.
    let other = lockstep_run(
        "ls2",
        scenario,
        &["skyhook", "--c-sky-n-s-m", "2100", "--max-torque-nm", "400"],
        &dir.join("b"),
    );
    assert!(other != offline);
}

#[test]
fn realtime_records_one_entry_per_step() {
    let dir = scratch("realtime");
    let inst = instance("rt");
    let record = dir.join("run");
    let scenario = "config/scenarios/demo.toml";
    let plant = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            scenario,
            "--instance",
            &inst,
            "--mode",
            "realtime",
            "--rate-hz",
            "1000",
            "--duration-s",
            "3",
            "--damper",
            "external",
            "--record",
            record.to_str().unwrap(),
            "--json",
        ],
    );
    let ctl = Proc::spawn(
        "control",
        &[
            "control",
            "skyhook",
            "--c-sky-n-s-m",
            "2000",
            "--instance",
            &inst,
            "--wait",
            "hybrid",
        ],
    );
    // A monitor sees live snapshots on qrm/<instance>/stats, about 10 a second.
    let t0 = std::time::Instant::now();
    let ports = loop {
        match qrm_bridge::ports::ClientPorts::open(&inst, "stats-probe", false) {
            Ok(p) => break p,
            Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("{e}"),
        }
    };
    let stats = ports.stats_subscriber().unwrap();
    let mut seen = Vec::new();
    while seen.len() < 5 && t0.elapsed() < Duration::from_secs(10) {
        if let Ok(Some(s)) = stats.receive() {
            let snap = *s.payload();
            if seen
                .last()
                .is_none_or(|l: &qrm_bridge::wire::LatencySnapshot| l.step != snap.step)
            {
                seen.push(snap);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(seen.len() >= 5, "{} snapshots", seen.len());
    let last = seen.last().unwrap();
    assert_eq!(last.version, qrm_bridge::wire::PROTOCOL_VERSION);
    assert!(
        last.step > 0 && last.histograms[0].count > 0 && last.rate_hz > 0.0,
        "{last:?}"
    );
    drop(stats);
    drop(ports);
    let summary = check(&plant.finish(Duration::from_secs(60)), "plant");
    check(&ctl.finish(Duration::from_secs(10)), "control");
    let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["steps"], 3000);
    assert_eq!(v["trajectory_rows"], 3000);
    let h = &v["histograms"];
    assert_eq!(h["wakeup_latency_ns"]["count"], 3000);
    assert_eq!(h["compute_ns"]["count"], 3000);
    assert!(h["wakeup_latency_corrected_ns"]["count"].as_u64().unwrap() >= 3000);
    let applied = v["counts"]["damper_commands"].as_u64().unwrap();
    // A loaded machine makes the controller miss some samples; most must arrive.
    assert!(applied > 1500, "{applied} commands applied");
    assert_eq!(
        h["round_trip_damper_ns"]["count"].as_u64().unwrap()
            + v["counts"]["round_trips_unmatched"].as_u64().unwrap(),
        applied
    );
    assert_eq!(
        h["command_age_damper_steps"]["count"].as_u64().unwrap(),
        applied
    );
    // In realtime a command acts one step after the sample it answers, at the earliest.
    assert!(h["command_age_damper_steps"]["p50"].as_u64().unwrap() >= 1);
    // The run folder is complete.
    let rows = std::fs::read_to_string(record.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(rows, 3001);
    let cmds = std::fs::read_to_string(record.join("commands.csv"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(cmds, 3001);
    for f in [
        "summary.json",
        "wakeup_latency_ns.hgrm",
        "compute_ns.hgrm",
        "round_trip_damper_ns.hgrm",
        "trajectory.png",
        "latency.png",
    ] {
        assert!(record.join(f).exists(), "{f} missing");
    }
    let hgrm = std::fs::read_to_string(record.join("wakeup_latency_ns.hgrm")).unwrap();
    assert!(hgrm.contains("Total count    =         3000"), "{hgrm}");
    // The interval log decodes with a reader of our own, not the crate that wrote it.
    let log = std::fs::read_to_string(record.join("latency.hlog")).unwrap();
    assert!(log.contains("#[Histogram log format version 1.3]"));
    let entries = common::hlog::read(&log);
    // One entry per histogram per second of the run.
    assert_eq!(entries.len() % 7, 0);
    let intervals = entries.len() / 7;
    assert!((3..=4).contains(&intervals), "{intervals} intervals");
    let wake: Vec<_> = entries
        .iter()
        .filter(|e| e.tag == "wakeup_latency_ns")
        .collect();
    assert_eq!(wake.iter().map(|e| e.total_count).sum::<u64>(), 3000);
    for (i, e) in wake.iter().enumerate() {
        assert_eq!(
            (e.significant_digits, e.lowest, e.highest),
            (3, 1, 3_600_000_000_000)
        );
        assert_eq!(e.start_s, i as f64, "entry {i} starts at its second");
        assert!(e.length_s <= 1.0 && (i + 1 == wake.len() || e.length_s == 1.0));
        assert!(
            i + 1 == wake.len() || e.total_count >= 900,
            "{} in second {i}",
            e.total_count
        );
    }
    let max_us = h["wakeup_latency_ns"]["max"].as_f64().unwrap();
    let worst = wake.iter().map(|e| e.max).fold(0.0, f64::max);
    assert!(
        (worst - max_us).abs() <= 1e-3 * max_us.max(1.0),
        "{worst} vs {max_us}"
    );
    let compute: Vec<_> = entries.iter().filter(|e| e.tag == "compute_ns").collect();
    assert_eq!(compute.iter().map(|e| e.total_count).sum::<u64>(), 3000);
    assert!(compute[0].counts.len() > 10, "a real distribution");
    // No temporary file is left behind.
    assert!(std::fs::read_dir(&record).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));
}

#[test]
fn sigterm_writes_a_complete_run_folder() {
    stopped_by(15, "SIGTERM");
}

#[test]
fn sighup_ends_a_run_like_sigterm() {
    // A closed terminal or SSH connection: a complete run folder, exit 0.
    stopped_by(1, "SIGHUP");
}

fn stopped_by(sig: i32, name: &str) {
    let dir = scratch(&format!("sig{sig}"));
    let inst = instance(&format!("sig{sig}"));
    let record = dir.join("run");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--record",
        record.to_str().unwrap(),
    ]);
    std::thread::sleep(Duration::from_millis(800));
    let pid = plant.0.as_ref().unwrap().id();
    common::signal(pid, sig);
    let out = plant.finish(Duration::from_secs(20));
    let summary = check(&out, &format!("plant after {name}"));
    let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["end"]["reason"], "stopped");
    assert_eq!(v["signal"], name);
    let steps = v["steps"].as_u64().unwrap();
    assert!(steps > 100 && steps < 60_000, "{steps}");
    let rows = std::fs::read_to_string(record.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1;
    assert_eq!(rows, steps);
    assert_eq!(
        v["histograms"]["wakeup_latency_ns"]["count"]
            .as_u64()
            .unwrap(),
        steps
    );
}

#[test]
fn a_second_plant_on_the_same_instance_is_refused() {
    let dir = scratch("second");
    let inst = instance("two");
    let first = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "3",
        "--record",
        dir.join("a").to_str().unwrap(),
    ]);
    std::thread::sleep(Duration::from_millis(500));
    let second = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "1",
        "--record",
        dir.join("b").to_str().unwrap(),
    ])
    .finish(Duration::from_secs(20));
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("another plant") && err.contains(&inst),
        "{err}"
    );
    check(&first.finish(Duration::from_secs(20)), "first plant");
}

#[test]
fn lockstep_refuses_to_start_without_its_sources() {
    let dir = scratch("timeout");
    let inst = instance("to");
    let record = dir.join("run");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--connect-timeout-s",
        "0.3",
        "--record",
        record.to_str().unwrap(),
    ])
    .finish(Duration::from_secs(20));
    assert!(!plant.status.success());
    let err = String::from_utf8_lossy(&plant.stderr);
    assert!(err.contains("damper"), "{err}");
}

#[test]
fn lockstep_controller_killed_mid_run_times_out_and_keeps_the_records() {
    let dir = scratch("killed");
    let inst = instance("kill");
    let record = dir.join("run");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--duration-s",
        "1000",
        "--lockstep-timeout-ms",
        "300",
        "--record",
        record.to_str().unwrap(),
    ]);
    let ctl = Proc::spawn(
        "control",
        &["control", "passive", "--instance", &inst, "--wait", "poll"],
    );
    std::thread::sleep(Duration::from_millis(700));
    drop(ctl); // SIGKILL
    let out = plant.finish(Duration::from_secs(30));
    assert_eq!(
        out.status.code(),
        Some(1),
        "a fault exits 1: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["end"]["reason"], "lockstep_timeout");
    assert_eq!(v["end"]["source"], "damper");
    let steps = v["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 1_000_000);
    // The step it waited in is the first one not integrated.
    assert_eq!(v["end"]["step"].as_u64().unwrap(), steps);
    let rows = std::fs::read_to_string(record.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1;
    assert_eq!(rows, steps);
}

#[test]
fn a_plant_starts_cleanly_over_the_stale_services_of_a_killed_one() {
    let dir = scratch("stale");
    let inst = instance("stale");
    let args = |d: &str, secs: &'static str| -> Vec<String> {
        [
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--duration-s",
            secs,
            "--record",
            dir.join(d).to_str().unwrap(),
            "--no-plots",
            "--json",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let a = args("a", "60");
    let first = Proc::spawn("plant", &a.iter().map(String::as_str).collect::<Vec<_>>());
    std::thread::sleep(Duration::from_millis(600));
    drop(first); // SIGKILL: its shared memory and node files stay behind
    let b = args("b", "0.5");
    let out = Proc::spawn("plant", &b.iter().map(String::as_str).collect::<Vec<_>>())
        .finish(Duration::from_secs(30));
    let v: serde_json::Value =
        serde_json::from_str(&check(&out, "plant after a killed one")).unwrap();
    assert_eq!(v["steps"], 500);
}

#[test]
fn the_rust_example_controller_drives_the_plant_like_the_internal_skyhook() {
    // Built by `cargo test --workspace` beside the qrm binary.
    let example = Path::new(QRM).parent().unwrap().join("examples/skyhook");
    assert!(example.exists(), "{} not built", example.display());
    common::external_skyhook_matches_offline("example", &mut Command::new(&example));
}

#[test]
fn monitors_stream_the_stats_until_the_plant_ends() {
    let dir = scratch("monitor");
    let inst = instance("mon");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "1.5",
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
    let monitors: Vec<Proc> = (0..3)
        .map(|_| {
            Proc::spawn(
                "monitor",
                &[
                    "monitor",
                    "--instance",
                    &inst,
                    "--json",
                    "--interval-ms",
                    "50",
                ],
            )
        })
        .collect();
    check(&plant.finish(Duration::from_secs(30)), "plant");
    for m in monitors {
        let text = check(&m.finish(Duration::from_secs(15)), "monitor");
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert!(lines.len() >= 5, "{} snapshots", lines.len());
        let last = lines.last().unwrap();
        assert!(last["flags"].as_str().unwrap().contains("final"), "{last}");
        assert_eq!(last["step"], 1500);
        assert_eq!(last["histograms"]["wakeup_latency_ns"]["count"], 1500);
        // Steps only grow.
        assert!(lines
            .windows(2)
            .all(|w| w[0]["step"].as_u64() <= w[1]["step"].as_u64()));
    }
    let err = String::from_utf8_lossy(
        &Command::new(QRM)
            .args(["monitor", "--instance", "nobody-here", "--timeout-s", "0.2"])
            .output()
            .unwrap()
            .stderr,
    )
    .into_owned();
    assert!(err.contains("no plant"), "{err}");
}

#[test]
fn bench_loop_reports_the_loop_beside_its_raw_baselines() {
    let out = Command::new(QRM)
        .args([
            "bench",
            "loop",
            "--lockstep",
            "--duration-s",
            "0.5",
            "--json",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let text = check(&out, "bench loop");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for k in ["loop", "raw_iceoryx2", "udp", "unix"] {
        let count = v[k]["count"].as_u64().unwrap();
        assert!(count >= 400, "{k}: {count}");
        for q in [
            "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns",
        ] {
            assert!(v[k][q].as_u64().unwrap() > 0, "{k}.{q}");
        }
        assert!(v[k]["p50_ns"].as_u64() <= v[k]["max_ns"].as_u64());
    }
    assert!(v["machine"]["cores"].as_u64().unwrap() >= 1);
    assert_eq!(v["wait"], "poll");
}

#[test]
fn bench_jitter_compares_every_wait_strategy_with_clock_nanosleep() {
    let out = Command::new(QRM)
        .args(["bench", "jitter", "--rounds", "1", "--json"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&check(&out, "bench jitter")).unwrap();
    for (rate, n) in [("1000_hz", 1000), ("10000_hz", 10_000)] {
        for k in [
            "cyclictest method (clock_nanosleep)",
            "qrm sleep",
            "qrm hybrid",
            "qrm spin",
        ] {
            assert_eq!(v[rate][k]["count"].as_u64().unwrap(), n, "{rate} {k}");
        }
        assert!(
            v[rate]["hybrid_p99_over_clock_nanosleep_p99"]
                .as_f64()
                .unwrap()
                > 0.0
        );
    }
}
