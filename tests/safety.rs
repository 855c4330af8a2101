//! Rig safety, faults survived and bit-exact replay: end-to-end tests with
//! real processes over real shared memory, each on its own instance.

use crate::common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{
    check, demo_plant as plant, instance, scratch, signal, wait_owner, Owned, Proc, QRM,
    START_LIMIT,
};
use qrm_bridge::flight_log::{record_bits, FlightLogReader, LogRecord};
use qrm_clients::{is_final, PlantClient, SampleWait};
use qrm_protocol::wire::{sensor_flags, DamperCommand, SensorSample, PROTOCOL_VERSION};

fn json(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// Waits until a sample of the plant on `inst` passes `ready` (`what` names
/// it for the hang guard).
fn wait_sample(inst: &str, what: &str, ready: impl Fn(&SensorSample) -> bool) -> SensorSample {
    let ports = common::wait_for(
        &format!("the plant's samples on {inst}"),
        START_LIMIT,
        || qrm_protocol::ports::ClientPorts::open(inst, "test-sample", false).ok(),
    );
    common::wait_for(what, START_LIMIT, || match ports.sensors.receive() {
        Ok(Some(s)) if ready(s.payload()) => Some(*s.payload()),
        _ => None,
    })
}

/// The run's steps as its flight log holds them.
fn log_of(rec: &Path) -> Vec<LogRecord> {
    FlightLogReader::open(&rec.join(qrm_bridge::flight_log::FILE_NAME))
        .unwrap()
        .records()
        .collect()
}

/// The `flags` column of commands.csv, row by row.
fn csv_flags(rec: &Path) -> Vec<u32> {
    std::fs::read_to_string(rec.join("commands.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect()
}

/// The damper's timeouts, recoveries and fallback steps as the log shows
/// them, checked against the summary's counts: the log flags every step run
/// in fallback; a timeout starts a run of them (or, the plant stalled
/// between a command's arrival and its step, restarts one at a fresh
/// command); a fresh command after a fallback step is a recovery. The
/// samples' FALLBACK flag (commands.csv) says the step before it ran in
/// fallback. Returns the log.
fn damper_fallbacks_agree(rec: &Path, v: &serde_json::Value) -> Vec<LogRecord> {
    let log = log_of(rec);
    assert_eq!(log.len() as u64, v["steps"].as_u64().unwrap());
    let fb = |k: usize| log[k].bits & record_bits::DAMPER_FALLBACK != 0;
    let fresh = |k: usize| log[k].bits & record_bits::DAMPER_FRESH != 0;
    let n = log.len();
    let entered = (0..n)
        .filter(|&k| fb(k) && (k == 0 || !fb(k - 1) || fresh(k)))
        .count() as u64;
    let recovered = (1..n).filter(|&k| fb(k - 1) && fresh(k)).count() as u64;
    let d = &v["counts"]["damper"];
    let got = |k: &str| d[k].as_u64().unwrap();
    assert_eq!(
        got("fallback_steps"),
        (0..n).filter(|&k| fb(k)).count() as u64,
        "{d}"
    );
    assert_eq!(got("timeouts"), entered, "{d}");
    assert_eq!(got("recoveries"), recovered, "{d}");
    // Every timeout ended in a recovery, but one still on when the run ended.
    assert_eq!(got("timeouts") - got("recoveries"), fb(n - 1) as u64, "{d}");
    let flags = csv_flags(rec);
    assert_eq!(flags.len(), n);
    for (k, f) in flags.iter().enumerate() {
        let flagged = f & sensor_flags::FALLBACK != 0;
        assert_eq!(flagged, k > 0 && fb(k - 1), "commands.csv row of step {k}");
    }
    log
}

#[test]
fn a_killed_controller_falls_back_and_a_new_one_recovers() {
    let dir = scratch("kill-ctl");
    let inst = instance("killctl");
    let rec = dir.join("run");
    // Ended by a signal once B owns the source.
    let p = plant(&[
        "--instance",
        &inst,
        "--rate-hz",
        "1000",
        "--duration-s",
        "60",
        "--damper",
        "external",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let skyhook = |name| {
        Proc::spawn(
            name,
            &["control", "skyhook", "--instance", &inst, "--wait", "event"],
        )
    };
    let a = skyhook("controller A");
    wait_owner(&inst, Owned::Damper, a.pid());
    signal(a.pid(), 9);
    assert_eq!(a.finish(START_LIMIT).status.code(), None, "A killed");
    wait_sample(&inst, "a sample flagged FALLBACK", |s| {
        s.flags & sensor_flags::FALLBACK != 0
    });
    let b = skyhook("controller B");
    // B's commands are taken: the step that took the first one left fallback.
    let s = wait_sample(&inst, "a sample naming B the damper's owner", |s| {
        s.damper_owner_pid == b.pid()
    });
    assert_eq!(s.flags & sensor_flags::FALLBACK, 0, "{s:?}");
    signal(p.pid(), 15);
    let out = p.finish(START_LIMIT);
    check(&b.finish(START_LIMIT), "controller B");
    let v = json(&out);
    assert_eq!(
        v["end"]["reason"], "stopped",
        "the plant never stops for it"
    );
    let d = &v["counts"]["damper"];
    assert!(
        d["timeouts"].as_u64().unwrap() >= 1 && d["recoveries"].as_u64().unwrap() >= 1,
        "{d}"
    );
    let log = damper_fallbacks_agree(&rec, &v);
    // Every fallback began within the timeout of the last command applied,
    // counted in steps. The timeout is wall time; each step waits for its
    // own deadline, and after a stall catch_up runs at most max_burst
    // deadlines already past: so at most timeout + max_burst + 2 steps.
    assert_eq!(v["limits"]["damper"]["timeout_ms"], 100.0);
    assert_eq!(v["dt_ns"], 1_000_000);
    assert_eq!(v["overrun_policy"], "CatchUp { max_burst: 10 }");
    // Clamp policies: every command the intake takes is applied.
    assert_eq!(
        d["amplitude_rejected"].as_u64().unwrap() + d["rate_rejected"].as_u64().unwrap(),
        0,
        "{d}"
    );
    const BOUND: usize = 100 + 10 + 2;
    let fb = |k: usize| log[k].bits & record_bits::DAMPER_FALLBACK != 0;
    for k in (1..log.len()).filter(|&k| fb(k) && !fb(k - 1)) {
        // The command held: first applied at step j (none yet: from the start).
        let seq = log[k].damper_seq;
        let mut j = k;
        while j > 0 && log[j - 1].damper_seq == seq {
            j -= 1;
        }
        assert!(
            seq == 0 || log[j].bits & record_bits::DAMPER_FRESH != 0,
            "step {j}"
        );
        assert!(
            k - j <= BOUND,
            "fallback at step {k}, {} steps after the last command (step {j})",
            k - j
        );
    }
    // And it ends: B's commands brought it out of fallback.
    let first = (0..log.len()).find(|&k| fb(k)).unwrap();
    assert!(
        (first..log.len()).any(|k| !fb(k) && log[k].bits & record_bits::DAMPER_FRESH != 0),
        "no recovery after step {first}"
    );
}

#[test]
fn a_new_plant_replaces_a_killed_one_and_the_controller_resumes() {
    let dir = scratch("kill-plant");
    let inst = instance("killplant");
    let plant_on = |d: &str| {
        plant(&[
            "--instance",
            &inst,
            "--duration-s",
            "60",
            "--damper",
            "external",
            "--record",
            dir.join(d).to_str().unwrap(),
        ])
    };
    let a = plant_on("a");
    let ctl = Proc::spawn(
        "controller",
        &[
            "control",
            "passive",
            "--instance",
            &inst,
            "--wait",
            "event",
            "--timeout-s",
            "0.5",
            "--resume-s",
            "60",
        ],
    );
    wait_owner(&inst, Owned::Damper, ctl.pid());
    signal(a.pid(), 9); // stale shared memory and a dead node stay behind
    assert_eq!(a.finish(START_LIMIT).status.code(), None, "killed mid-run");
    let b = plant_on("b");
    // The controller answers the new plant: its samples name it the owner
    // (only the new plant publishes now).
    wait_owner(&inst, Owned::Damper, ctl.pid());
    signal(b.pid(), 15);
    let out = b.finish(START_LIMIT);
    let v = json(&out);
    assert_eq!(v["end"]["reason"], "stopped");
    let applied = v["counts"]["damper_commands"].as_u64().unwrap();
    let fresh = log_of(&dir.join("b"))
        .iter()
        .filter(|r| r.bits & record_bits::DAMPER_FRESH != 0)
        .count() as u64;
    assert!(
        applied > 0 && applied == fresh,
        "{applied} applied, {fresh} in the log"
    );
    let c = ctl.finish(START_LIMIT);
    let text = check(&c, "controller");
    assert!(text.contains("final sample"), "{text}");
}

/// xorshift64*: the fuzzer's own generator, so a failure replays.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545F4914F6CDD1D)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[derive(Default, Debug, PartialEq)]
struct Sent {
    total: u64,
    wrong_version: u64,
    duplicate: u64,
    out_of_order: u64,
    non_finite: u64,
    clamped: u64,
    accepted: u64,
}

#[test]
fn fuzzed_commands_leave_the_plant_finite_within_limits_and_counted() {
    let dir = scratch("fuzz");
    let inst = instance("fuzz");
    let rec = dir.join("run");
    let cfg = dir.join("plant.toml");
    std::fs::write(
        &cfg,
        "[limits.damper]\ntorque_nm = { limit = 500.0, policy = \"clamp\" }\n",
    )
    .unwrap();
    let steps = 90_000u64;
    let p = plant(&[
        "--config",
        cfg.to_str().unwrap(),
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--duration-s",
        "90",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let mut client =
        PlantClient::connect(&inst, "fuzzer", SampleWait::Poll, Duration::from_secs(20)).unwrap();
    client.enable_damper().unwrap();
    let mut rng = Rng(0x9E3779B97F4A7C15);
    let mut sent = Sent::default();
    let mut seq = 0u64;
    let mut previous: Option<DamperCommand> = None;
    loop {
        let s = client.next_sample(Duration::from_secs(20)).unwrap();
        if is_final(&s) {
            break;
        }
        let k = s.step;
        let send = |c: DamperCommand, client: &mut PlantClient| {
            client.send_damper_raw(c).unwrap();
        };
        let base = DamperCommand {
            version: PROTOCOL_VERSION,
            flags: 0,
            seq: 0,
            answers_step: k,
            sent_time_ns: s.publish_time_ns,
            t_a_nm: 0.0,
        };
        if rng.unit() < 0.03 {
            seq += 1;
            send(
                DamperCommand {
                    version: PROTOCOL_VERSION + 1 + (rng.next() % 7) as u32,
                    seq,
                    ..base
                },
                &mut client,
            );
            sent.wrong_version += 1;
        }
        if let Some(prev) = previous.filter(|_| rng.unit() < 0.1) {
            send(prev, &mut client);
            sent.duplicate += 1;
        }
        if k >= 2 && rng.unit() < 0.1 {
            seq += 1;
            send(
                DamperCommand {
                    seq,
                    answers_step: k - 2,
                    t_a_nm: 1.0,
                    ..base
                },
                &mut client,
            );
            sent.out_of_order += 1;
        }
        // The answer: in range, over the limit, non-finite, or any bit pattern.
        let r = rng.unit();
        let t = if r < 0.4 {
            (rng.unit() - 0.5) * 800.0
        } else if r < 0.55 {
            (500.0 + rng.unit() * 1e6) * if rng.unit() < 0.5 { -1.0 } else { 1.0 }
        } else if r < 0.62 {
            1e300 * if rng.unit() < 0.5 { -1.0 } else { 1.0 }
        } else if r < 0.8 {
            [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN][(rng.next() % 4) as usize]
        } else {
            f64::from_bits(rng.next())
        };
        if !t.is_finite() {
            sent.non_finite += 1;
        } else {
            sent.accepted += 1;
            if t.abs() > 500.0 {
                sent.clamped += 1;
            }
        }
        seq += 1;
        let answer = DamperCommand {
            seq,
            t_a_nm: t,
            ..base
        };
        send(answer, &mut client);
        previous = Some(answer);
    }
    sent.total =
        sent.wrong_version + sent.duplicate + sent.out_of_order + sent.non_finite + sent.accepted;
    let out = p.finish(Duration::from_secs(60));
    let v = json(&out);
    assert_eq!(v["end"]["reason"], "completed");
    assert_eq!(v["steps"].as_u64().unwrap(), steps);
    assert!(sent.total >= 100_000, "{sent:?}");
    let d = &v["counts"]["damper"];
    let got = |k: &str| d[k].as_u64().unwrap();
    assert_eq!(got("received"), sent.total, "{d}");
    assert_eq!(got("wrong_version"), sent.wrong_version);
    assert_eq!(got("duplicate"), sent.duplicate);
    assert_eq!(got("out_of_order"), sent.out_of_order);
    assert_eq!(got("non_finite"), sent.non_finite);
    assert_eq!(got("accepted"), sent.accepted);
    assert_eq!(got("amplitude_clamped"), sent.clamped);
    assert_eq!(got("foreign_publisher") + got("from_the_future"), 0);
    // One log line for the wrong versions, however many were sent.
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("protocol version").count(), 1, "{err}");
    // The plant stayed finite and within its torque limit at every step.
    let text = std::fs::read_to_string(rec.join("trajectory.csv")).unwrap();
    let mut rows = 0;
    for line in text.lines().skip(1) {
        let vals: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert!(vals.iter().all(|x| x.is_finite()), "{line}");
        assert!(vals[13].abs() <= 500.0, "{line}");
        rows += 1;
    }
    assert_eq!(rows, steps);
}

fn run_lockstep(test: &str, scenario: &str, dir: &Path) -> std::path::PathBuf {
    common::lockstep_run(test, scenario, &["passive"], dir).0
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// The reference lockstep run: class C road by `qrm rig`, `qrm control passive`,
/// 12 s at 1 kHz. x86_64 Linux with glibc's libm (see plant/tests/determinism.rs).
const GOLDEN_LOCKSTEP_CLASS_C: u64 = 0x8839bb94a5da949c;

#[test]
fn the_reference_lockstep_trajectory_has_its_golden_hash() {
    let dir = scratch("golden");
    let rec = run_lockstep("gold", "config/scenarios/iso8608_class_c.toml", &dir);
    let bytes = std::fs::read(rec.join("trajectory.csv")).unwrap();
    let h = fnv1a(&bytes);
    assert_eq!(
        h, GOLDEN_LOCKSTEP_CLASS_C,
        "trajectory hash changed: {h:#018x}"
    );
}

fn replay(dir: &Path) -> (bool, String) {
    replay_with(dir, &[])
}

fn replay_with(dir: &Path, flags: &[&str]) -> (bool, String) {
    let out = Command::new(QRM)
        .args(["replay", dir.to_str().unwrap()])
        .args(flags)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

#[test]
fn replay_reproduces_lockstep_and_realtime_runs_bit_for_bit() {
    // Lockstep with an external rig and controller.
    let dir = scratch("replay-lock");
    let rec = run_lockstep("rplock", "config/scenarios/demo.toml", &dir);
    let (ok, text) = replay(&rec);
    assert!(ok && text.contains("every row identical"), "{text}");

    // Realtime with late and missing commands: the rig and the controller
    // start once the plant has stepped without them, and the controller is
    // killed before the end.
    let dir = scratch("replay-rt");
    let inst = instance("rprt");
    let rt = dir.join("run");
    let p = plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--road",
        "external",
        "--damper",
        "external",
        "--connect-timeout-s",
        "0",
        "--record",
        rt.to_str().unwrap(),
    ]);
    common::wait_steps(&inst, 200);
    let rig = Proc::spawn(
        "rig",
        &[
            "rig",
            "--instance",
            &inst,
            "--scenario",
            "config/scenarios/demo.toml",
            "--wait",
            "event",
        ],
    );
    let ctl = Proc::spawn(
        "control",
        &["control", "skyhook", "--instance", &inst, "--wait", "event"],
    );
    wait_owner(&inst, Owned::Road, rig.pid());
    wait_owner(&inst, Owned::Damper, ctl.pid());
    signal(ctl.pid(), 9);
    assert_eq!(
        ctl.finish(START_LIMIT).status.code(),
        None,
        "killed mid-run"
    );
    // Steps without it (past its timeout into fallback), and past the step
    // tampered with below; then the run is stopped.
    let killed_at = common::wait_steps(&inst, 0);
    common::wait_steps(&inst, (killed_at + 200).max(1100));
    signal(p.pid(), 15);
    let v = json(&p.finish(START_LIMIT));
    check(&rig.finish(START_LIMIT), "rig");
    assert_eq!(v["end"]["reason"], "stopped");
    assert!(v["counts"]["steps_without_command"].as_u64().unwrap() > 0);
    // Silent past the timeout before the controller came and after its kill.
    assert!(v["counts"]["damper"]["timeouts"].as_u64().unwrap() >= 2);
    let (ok, text) = replay(&rt);
    assert!(ok && text.contains("every row identical"), "{text}");

    // A tampered command is found, at its step.
    let cmds = rt.join("commands.csv");
    let text = std::fs::read_to_string(&cmds).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[1001].split(',').map(String::from).collect();
    f[4] = "123.0".into();
    lines[1001] = f.join(",");
    std::fs::write(&cmds, lines.join("\n") + "\n").unwrap();
    let (ok, text) = replay(&rt);
    assert!(
        !ok && text.contains("NOT REPLAYED") && text.contains("commands.csv: "),
        "{text}"
    );
    assert!(text.contains("SHA-256"), "{text}");
    // Told to replay anyway, it finds the step.
    let (ok, text) = replay_with(&rt, &["--ignore-digests"]);
    assert!(!ok && text.contains("first differing step 1000"), "{text}");
}

#[test]
fn replay_refuses_truncated_records() {
    let dir = scratch("replay-cut");
    let rec = run_lockstep("rpcut", "config/scenarios/demo.toml", &dir);
    let traj = rec.join("trajectory.csv");
    let text = std::fs::read_to_string(&traj).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for keep in [1usize, 300] {
        // The header alone, then 299 of the rows: both refused, even without the digests.
        std::fs::write(&traj, lines[..keep].join("\n") + "\n").unwrap();
        for flags in [&[][..], &["--ignore-digests"][..]] {
            let (ok, out) = replay_with(&rec, flags);
            assert!(!ok, "{keep} lines {flags:?}: {out}");
            let want = format!("trajectory.csv has {} data rows", keep - 1);
            assert!(out.contains(&want), "{out}");
        }
    }
    std::fs::write(&traj, text).unwrap();
    let (ok, out) = replay(&rec);
    assert!(ok && out.contains("every row identical"), "{out}");
}

#[test]
fn the_watchdog_e_stop_exits_1_naming_the_cause_with_the_records_kept() {
    let dir = scratch("estop");
    let cfg = dir.join("plant.toml");
    // A watchdog the bumpy demo road trips within a second.
    std::fs::write(&cfg, "[watchdog]\nmax_abs_z_m = 0.03\n").unwrap();
    let inst = instance("estop");
    let rec = dir.join("run");
    let out = plant(&[
        "--config",
        cfg.to_str().unwrap(),
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--record",
        rec.to_str().unwrap(),
    ])
    .finish(Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1));
    let v = json(&out);
    assert_eq!(v["end"]["reason"], "e_stop");
    assert_eq!(v["end"]["cause"], "|z| beyond watchdog.max_abs_z_m");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("max_abs_z_m"), "{err}");
    let steps = v["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 5000);
    let rows = std::fs::read_to_string(rec.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1;
    assert_eq!(rows, steps);
    let (ok, text) = replay(&rec);
    assert!(ok, "{text}");
}

#[test]
fn bad_plant_config_is_named_and_refused() {
    let dir = scratch("badcfg");
    for (text, needle) in [
        (
            "[limits.damper]\ntorque_nm = { limit = -5.0, policy = \"clamp\" }\n",
            "limits.damper.torque_nm.limit",
        ),
        (
            "[limits.road]\nstroke_m = { limit = 0.1, policy = \"bounce\" }\n",
            "bounce",
        ),
        (
            "[watchdog]\nmax_abs_beta_rad = nan\n",
            "watchdog.max_abs_beta_rad",
        ),
        (
            "[limits.road]\ntimeout_ms = 0.0\n",
            "limits.road.timeout_ms",
        ),
    ] {
        let cfg = dir.join("p.toml");
        std::fs::write(&cfg, text).unwrap();
        let out = plant(&[
            "--config",
            cfg.to_str().unwrap(),
            "--instance",
            &instance("badcfg"),
        ])
        .finish(Duration::from_secs(20));
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{needle}: {err}");
    }
}

/// `qrm plant` started from `cwd` (a folder with no config/plant.toml).
fn plant_elsewhere(cwd: &Path, args: &[&str]) -> Proc {
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/demo.toml");
    Proc::start(
        "plant",
        Command::new(QRM)
            .args([
                "plant",
                "--scenario",
                scenario.to_str().unwrap(),
                "--json",
                "--no-plots",
            ])
            .args(args)
            .current_dir(cwd),
    )
}

#[test]
fn without_a_config_file_the_rig_still_has_its_interlocks() {
    let dir = scratch("no-config");
    let inst = instance("nocfg");
    let rec = dir.join("run");
    let p = plant_elsewhere(
        &dir,
        &[
            "--instance",
            &inst,
            "--duration-s",
            "60",
            "--damper",
            "external",
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    let ctl = Proc::spawn(
        "control",
        &[
            "control",
            "constant",
            "--torque-nm",
            "900",
            "--instance",
            &inst,
            "--wait",
            "event",
        ],
    );
    wait_owner(&inst, Owned::Damper, ctl.pid());
    signal(ctl.pid(), 9); // its last torque must not be held
    assert_eq!(
        ctl.finish(START_LIMIT).status.code(),
        None,
        "killed mid-run"
    );
    wait_sample(&inst, "a sample flagged FALLBACK", |s| {
        s.flags & sensor_flags::FALLBACK != 0
    });
    signal(p.pid(), 15);
    let out = p.finish(START_LIMIT);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let v = json(&out);
    assert!(
        err.contains("interlocks in force: road: stroke 0.5 m clamp"),
        "{err}"
    );
    assert_eq!(v["no_limits"], false);
    assert_eq!(v["limits"]["damper"]["timeout_ms"], 100.0);
    assert_eq!(v["limits"]["damper"]["torque_nm"]["limit"], 1000.0);
    assert_eq!(v["watchdog"]["max_abs_z_m"], 0.5);
    // The 900 N m went through, then the run ended in fallback at T_a = 0.
    let log = damper_fallbacks_agree(&rec, &v);
    let d = &v["counts"]["damper"];
    assert_eq!(
        d["timeouts"].as_u64().unwrap(),
        d["recoveries"].as_u64().unwrap() + 1,
        "{d}"
    );
    assert!(
        log.iter().any(|r| r.inputs[2] == 900.0),
        "900 N m never applied"
    );
    let fallback: Vec<&LogRecord> = log
        .iter()
        .filter(|r| r.bits & record_bits::DAMPER_FALLBACK != 0)
        .collect();
    assert!(!fallback.is_empty());
    assert!(fallback.iter().all(|r| r.inputs[2] == 0.0));

    // Off takes a word: --no-limits, printed and recorded.
    let p = plant_elsewhere(
        &dir,
        &[
            "--instance",
            &inst,
            "--duration-s",
            "0.2",
            "--no-limits",
            "--record",
            dir.join("off").to_str().unwrap(),
        ],
    );
    let out = p.finish(Duration::from_secs(30));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let v = json(&out);
    assert!(err.contains("WARNING: --no-limits"), "{err}");
    assert!(
        err.contains("torque OFF") && err.contains("|z| OFF"),
        "{err}"
    );
    assert_eq!(v["no_limits"], true);
    assert_eq!(v["limits"]["damper"]["torque_nm"], "off");
    assert_eq!(v["watchdog"]["max_abs_beta_rad"], "off");
}

#[test]
fn a_run_folder_is_never_overwritten_unasked_nor_shared() {
    let dir = scratch("record-twice");
    let rec = dir.join("run");
    let rec_s = rec.to_str().unwrap();
    let first = plant(&[
        "--instance",
        &instance("rec1"),
        "--duration-s",
        "0.2",
        "--record",
        rec_s,
    ])
    .finish(Duration::from_secs(30));
    let first = json(&first);
    let before = std::fs::read(rec.join("trajectory.csv")).unwrap();
    assert!(
        !rec.join(".qrm-run.lock").exists(),
        "the lock goes with its writer"
    );

    // A second run into the same folder is refused and changes nothing.
    let out = plant(&[
        "--instance",
        &instance("rec2"),
        "--duration-s",
        "0.3",
        "--record",
        rec_s,
    ])
    .finish(Duration::from_secs(30));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("holds another run") && err.contains("--overwrite"),
        "{err}"
    );
    assert_eq!(std::fs::read(rec.join("trajectory.csv")).unwrap(), before);
    assert_eq!(first["steps"], 200);

    // --overwrite replaces it, but never while another plant records there.
    let long = plant(&[
        "--instance",
        &instance("rec3"),
        "--duration-s",
        "20",
        "--overwrite",
        "--record",
        rec_s,
    ]);
    common::wait_for("the long run's lock", START_LIMIT, || {
        rec.join(".qrm-run.lock").exists().then_some(())
    });
    let out = plant(&[
        "--instance",
        &instance("rec4"),
        "--duration-s",
        "0.2",
        "--overwrite",
        "--record",
        rec_s,
    ])
    .finish(Duration::from_secs(30));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("is being recorded into by qrm-plant pid"),
        "{err}"
    );
    signal(long.pid(), 15);
    let v = json(&long.finish(Duration::from_secs(30)));
    let rows = std::fs::read_to_string(rec.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1;
    assert_eq!(
        rows,
        v["steps"].as_u64().unwrap(),
        "the run that held the folder is whole"
    );
}
