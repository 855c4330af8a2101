//! End-to-end tests of the plant service: real processes over real shared
//! memory. Each test uses its own instance name, so they run in parallel and
//! never see each other's services; processes are killed if a test fails.

use std::io::BufRead;
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::common;

use common::{check, instance, scratch, signal, Proc, QRM, START_LIMIT};
use qrm_bridge::flight_log::{record_bits, FlightLogReader, LogRecord, NONE_NS};
use qrm_clients::{is_final, PlantClient, SampleWait};
use qrm_protocol::wire::{sensor_flags, LatencySnapshot};

/// The run's steps as its flight log holds them.
fn log_of(record: &Path) -> Vec<LogRecord> {
    FlightLogReader::open(&record.join(qrm_bridge::flight_log::FILE_NAME))
        .unwrap()
        .records()
        .collect()
}

/// The lines a child writes to its standard output, read as they come.
struct StdoutLines {
    lines: Arc<Mutex<Vec<String>>>,
    reader: std::thread::JoinHandle<()>,
}

impl StdoutLines {
    fn of(p: &mut Proc) -> StdoutLines {
        let out = p.0.as_mut().unwrap().stdout.take().unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let to = lines.clone();
        let reader = std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                to.lock().unwrap().push(line);
            }
        });
        StdoutLines { lines, reader }
    }

    fn count(&self) -> usize {
        self.lines.lock().unwrap().len()
    }

    /// Every line, once the child has closed its output.
    fn all(self) -> Vec<String> {
        self.reader.join().unwrap();
        std::mem::take(&mut *self.lines.lock().unwrap())
    }
}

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
            "event",
        ],
    );
    // A monitor sees live snapshots on qrm/<instance>/stats, then the final one.
    let port = common::wait_for("the plant's stats", START_LIMIT, || {
        qrm_protocol::ports::StatsPort::open(&inst, "stats-probe").ok()
    });
    let mut seen: Vec<LatencySnapshot> = Vec::new();
    common::wait_for("the final stats snapshot", START_LIMIT, || {
        if let Ok(Some(s)) = port.stats.receive() {
            let snap = *s.payload();
            if seen
                .last()
                .is_none_or(|l| l.publish_time_ns != snap.publish_time_ns)
            {
                seen.push(snap);
            }
        }
        seen.last()
            .is_some_and(|l| l.flags & sensor_flags::FINAL != 0)
            .then_some(())
    });
    drop(port);
    // The run lasts 3 s of wall time with a snapshot every 100 ms: the
    // ones before the final were published while it ran.
    assert!(
        seen.iter().any(|s| s.flags & sensor_flags::FINAL == 0),
        "no live snapshot: {seen:?}"
    );
    assert!(seen.windows(2).all(|w| w[0].step <= w[1].step));
    let last = seen.last().unwrap();
    assert_eq!(last.version, qrm_protocol::wire::PROTOCOL_VERSION);
    assert_eq!(last.step, 3000, "{last:?}");
    assert_eq!(last.histograms[0].count, 3000, "{last:?}");
    assert!(last.rate_hz > 0.0, "{last:?}");
    let summary = check(&plant.finish(START_LIMIT), "plant");
    check(&ctl.finish(START_LIMIT), "control");
    let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["steps"], 3000);
    assert_eq!(v["trajectory_rows"], 3000);
    let h = &v["histograms"];
    assert_eq!(h["wakeup_latency_ns"]["count"], 3000);
    assert_eq!(h["compute_ns"]["count"], 3000);
    assert!(h["wakeup_latency_corrected_ns"]["count"].as_u64().unwrap() >= 3000);
    // Every command applied is in the log, with its age and its round trip
    // (or counted unmatched). A loaded machine makes the controller miss
    // samples: how many arrive is the bench's to say, not this test's.
    let log = log_of(&record);
    assert_eq!(log.len(), 3000);
    let fresh: Vec<&LogRecord> = log
        .iter()
        .filter(|r| r.bits & record_bits::DAMPER_FRESH != 0)
        .collect();
    let applied = v["counts"]["damper_commands"].as_u64().unwrap();
    assert!(applied > 0, "the controller's commands were applied");
    assert_eq!(fresh.len() as u64, applied);
    let round_trips = log
        .iter()
        .filter(|r| r.damper_round_trip_ns != NONE_NS)
        .count() as u64;
    assert_eq!(
        h["round_trip_damper_ns"]["count"].as_u64().unwrap(),
        round_trips
    );
    assert_eq!(
        round_trips + v["counts"]["round_trips_unmatched"].as_u64().unwrap(),
        applied
    );
    assert_eq!(
        h["command_age_damper_steps"]["count"].as_u64().unwrap(),
        applied
    );
    // In realtime a command acts one step after the sample it answers, at the earliest.
    for r in &fresh {
        assert!(r.damper_answers_step < r.step, "{r:?}");
    }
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
    let hlog = std::fs::read_to_string(record.join("latency.hlog")).unwrap();
    assert!(hlog.contains("#[Histogram log format version 1.3]"));
    let entries = common::hlog::read(&hlog);
    // One entry per histogram per second of wall time a step woke in, each
    // with the steps the log says woke in that second.
    let t0 = log[0].woke_ns;
    let mut seconds: Vec<(u64, u64)> = Vec::new();
    for r in &log {
        let i = (r.woke_ns - t0) / 1_000_000_000;
        match seconds.last_mut() {
            Some((j, n)) if *j == i => *n += 1,
            _ => seconds.push((i, 1)),
        }
    }
    assert_eq!(entries.len(), 7 * seconds.len());
    let wake: Vec<_> = entries
        .iter()
        .filter(|e| e.tag == "wakeup_latency_ns")
        .collect();
    assert_eq!(wake.len(), seconds.len());
    for (i, (e, (second, steps))) in wake.iter().zip(&seconds).enumerate() {
        assert_eq!(
            (e.significant_digits, e.lowest, e.highest),
            (3, 1, 3_600_000_000_000)
        );
        assert_eq!(e.start_s, *second as f64, "entry {i} starts at its second");
        assert!(e.length_s <= 1.0 && (i + 1 == wake.len() || e.length_s == 1.0));
        assert_eq!(e.total_count, *steps, "entry {i}");
    }
    let max_us = h["wakeup_latency_ns"]["max"].as_f64().unwrap();
    let worst = wake.iter().map(|e| e.max).fold(0.0, f64::max);
    assert!(
        (worst - max_us).abs() <= 1e-3 * max_us.max(1.0),
        "{worst} vs {max_us}"
    );
    let compute: Vec<_> = entries.iter().filter(|e| e.tag == "compute_ns").collect();
    assert_eq!(compute.iter().map(|e| e.total_count).sum::<u64>(), 3000);
    let compute_max = h["compute_ns"]["max"].as_f64().unwrap();
    let worst = compute.iter().map(|e| e.max).fold(0.0, f64::max);
    assert!(
        (worst - compute_max).abs() <= 1e-3 * compute_max.max(1.0),
        "{worst} vs {compute_max}"
    );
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
    // Signalled mid-run: past step 100 of 60 000.
    let seen = common::wait_steps(&inst, 100);
    signal(plant.pid(), sig);
    let out = plant.finish(START_LIMIT);
    let summary = check(&out, &format!("plant after {name}"));
    let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["end"]["reason"], "stopped");
    assert_eq!(v["signal"], name);
    let steps = v["steps"].as_u64().unwrap();
    assert!(steps >= seen && steps < 60_000, "{steps} (seen {seen})");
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
    // The first one runs until the second has been refused.
    let first = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--record",
        dir.join("a").to_str().unwrap(),
    ]);
    common::wait_steps(&inst, 1);
    let second = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "1",
        "--record",
        dir.join("b").to_str().unwrap(),
    ])
    .finish(START_LIMIT);
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("another plant") && err.contains(&inst),
        "{err}"
    );
    assert!(
        !dir.join("b").exists(),
        "the refused plant recorded nothing"
    );
    signal(first.pid(), 15);
    let v: serde_json::Value =
        serde_json::from_str(&check(&first.finish(START_LIMIT), "first plant")).unwrap();
    assert_eq!(v["end"]["reason"], "stopped", "the first ran on: {v}");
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
        "--road",
        "external",
        "--damper",
        "external",
        "--duration-s",
        "60",
        // Long enough that a test thread starved on a loaded machine still
        // answers in time: only the killed controller's silence ends it.
        "--lockstep-timeout-ms",
        "5000",
        "--record",
        record.to_str().unwrap(),
    ]);
    let ctl = Proc::spawn(
        "control",
        &["control", "passive", "--instance", &inst, "--wait", "poll"],
    );
    // The test plays the road: a lockstep plant steps only as far as the
    // test answers, so the controller dies at step KILL_AT however fast the
    // machine, with the run far from its end. The road's answers go on after
    // the kill, so the damper's is the one the plant waits for in vain.
    const KILL_AT: u64 = 100;
    let mut rig = PlantClient::connect(&inst, "test-rig", SampleWait::Poll, START_LIMIT).unwrap();
    rig.enable_road().unwrap();
    let mut ctl = Some(ctl);
    loop {
        let s = rig.next_sample(START_LIMIT).unwrap();
        if is_final(&s) {
            break;
        }
        if s.step >= KILL_AT {
            if let Some(c) = ctl.take() {
                signal(c.pid(), 9);
                let out = c.finish(START_LIMIT);
                assert_eq!(out.status.code(), None, "killed mid-run");
            }
        }
        rig.send_road(&s, s.step * s.dt_ns, 0.0, 0.0).unwrap();
    }
    let out = plant.finish(START_LIMIT);
    assert_eq!(
        out.status.code(),
        Some(1),
        "a fault exits 1: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["end"]["reason"], "lockstep_timeout");
    assert_eq!(v["end"]["source"], "damper");
    // Killed while the plant waited for the road's answer to KILL_AT: the
    // controller had answered that sample, or not yet.
    let steps = v["steps"].as_u64().unwrap();
    assert!((KILL_AT..=KILL_AT + 1).contains(&steps), "{steps}");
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
    // Up, services made and stepping, then SIGKILL: its shared memory and
    // node files stay behind.
    common::wait_steps(&inst, 1);
    signal(first.pid(), 9);
    let out = first.finish(START_LIMIT);
    assert_eq!(out.status.code(), None, "killed mid-run");
    let b = args("b", "0.5");
    let out =
        Proc::spawn("plant", &b.iter().map(String::as_str).collect::<Vec<_>>()).finish(START_LIMIT);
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
        "60",
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
    let mut monitors: Vec<(Proc, StdoutLines)> = (0..3)
        .map(|_| {
            let mut m = Proc::spawn(
                "monitor",
                &[
                    "monitor",
                    "--instance",
                    &inst,
                    "--json",
                    "--interval-ms",
                    "50",
                    "--timeout-s",
                    "60",
                ],
            );
            let lines = StdoutLines::of(&mut m);
            (m, lines)
        })
        .collect();
    // The run goes on until every monitor has shown five snapshots of it.
    common::wait_for("five snapshots on every monitor", START_LIMIT, || {
        monitors.iter().all(|(_, l)| l.count() >= 5).then_some(())
    });
    signal(plant.pid(), 15);
    let v: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(START_LIMIT), "plant")).unwrap();
    let steps = v["steps"].as_u64().unwrap();
    for (m, l) in monitors.drain(..) {
        check(&m.finish(START_LIMIT), "monitor");
        let lines: Vec<serde_json::Value> = l
            .all()
            .iter()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert!(lines.len() >= 5, "{} snapshots", lines.len());
        let last = lines.last().unwrap();
        assert!(last["flags"].as_str().unwrap().contains("final"), "{last}");
        assert_eq!(last["step"], steps);
        assert_eq!(last["histograms"]["wakeup_latency_ns"]["count"], steps);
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
    // Its structure, not its figures: each run measured, its quantiles in order.
    for k in ["loop", "raw_iceoryx2", "udp", "unix"] {
        let count = v[k]["count"].as_u64().unwrap();
        assert!(count >= 1, "{k}: {count}");
        let q: Vec<u64> = [
            "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns",
        ]
        .iter()
        .map(|q| v[k][q].as_u64().unwrap_or_else(|| panic!("{k}.{q}: {v}")))
        .collect();
        assert!(q.windows(2).all(|w| w[0] <= w[1]), "{k}: {q:?}");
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
        // The ratio is of the p99s it printed (clock_nanosleep's at least 1 ns).
        let p99 = |k: &str| v[rate][k]["p99_ns"].as_u64().unwrap() as f64;
        assert_eq!(
            v[rate]["hybrid_p99_over_clock_nanosleep_p99"].as_f64(),
            Some(p99("qrm hybrid") / p99("cyclictest method (clock_nanosleep)").max(1.0)),
            "{rate}: {}",
            v[rate]
        );
    }
}
