//! Injected delays: a command answering sample k acts over step k + N, in
//! lockstep (external sources and the internal controller) and offline; a
//! delay profile in which every command acted N steps after its sample
//! resimulates as `--delay-steps N`, bit for bit; and a realtime run is its
//! own profile's resimulation, equal to lockstep with `--delay-steps 1` up
//! to its first command that did not act one step after its sample.

use crate::common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{check, instance, qrm, scratch, Owned, Proc};
use qrm_bridge::flight_log::{record_bits, FlightLogReader, FILE_NAME};
use qrm_protocol::ports::StatsPort;
use qrm_protocol::wire::{sensor_flags, LatencySnapshot, HISTOGRAM_NAMES};

const SCENARIO: &str = "config/scenarios/demo.toml";

/// A realtime run's hang guard: it ends by a signal once the test saw what it needs.
const LONG_RUN_S: &str = "120";

fn simulate(out: &Path, extra: &[&str]) -> Vec<u8> {
    let mut args = vec![
        "simulate",
        "--scenario",
        SCENARIO,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    check(&qrm(&args), "simulate");
    std::fs::read(out).unwrap()
}

/// `qrm plant` of the demo scenario with an external damper, recorded into `record`.
fn damper_plant(inst: &str, record: &Path, extra: &[&str]) -> Proc {
    let mut args = vec![
        "plant",
        "--scenario",
        SCENARIO,
        "--instance",
        inst,
        "--damper",
        "external",
        "--record",
        record.to_str().unwrap(),
        "--no-plots",
        "--json",
    ];
    args.extend_from_slice(extra);
    Proc::spawn("plant", &args)
}

/// A plant with an external skyhook (`qrm control skyhook`, the scenario's
/// law); returns the run folder and the summary.
fn plant_with_skyhook(
    test: &str,
    dir: &Path,
    plant_args: &[&str],
) -> (std::path::PathBuf, serde_json::Value) {
    let inst = instance(test);
    let record = dir.join(test);
    let plant = damper_plant(&inst, &record, plant_args);
    let ctl = Proc::spawn(
        "control",
        &["control", "skyhook", "--instance", &inst, "--wait", "poll"],
    );
    let summary = check(&plant.finish(Duration::from_secs(120)), "plant");
    check(&ctl.finish(Duration::from_secs(30)), "control");
    (record, serde_json::from_str(&summary).unwrap())
}

/// The newest stats snapshot of `inst` that satisfies `ready` (a hang guard
/// of [`common::START_LIMIT`]).
fn wait_stats(
    port: &StatsPort,
    what: &str,
    mut ready: impl FnMut(&LatencySnapshot) -> bool,
) -> LatencySnapshot {
    common::wait_for(what, common::START_LIMIT, || match port.stats.receive() {
        Ok(Some(s)) if ready(s.payload()) => Some(*s.payload()),
        _ => None,
    })
}

fn stats_port(inst: &str) -> StatsPort {
    common::wait_for(&format!("the stats of {inst}"), common::START_LIMIT, || {
        StatsPort::open(inst, "delay-test").ok()
    })
}

fn histogram(name: &str) -> usize {
    HISTOGRAM_NAMES.iter().position(|n| *n == name).unwrap()
}

/// What the summary counts of the damper agree with in the flight log:
/// steps, steps in fallback, entries into it and returns from it, commands
/// applied and their ages.
fn counts_agree_with_the_log(run: &Path, v: &serde_json::Value) {
    let log = FlightLogReader::open(&run.join(FILE_NAME)).unwrap();
    let rows = std::fs::read_to_string(run.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1;
    assert_eq!(v["steps"], log.len(), "{v}");
    assert_eq!(v["trajectory_rows"], rows, "{v}");
    let d = &v["counts"]["damper"];
    let (mut fallback, mut entered, mut left, mut fresh, mut oldest) = (0, 0, 0, 0, 0);
    let mut was = false;
    for r in log.records() {
        let now = r.bits & record_bits::DAMPER_FALLBACK != 0;
        fallback += u64::from(now);
        entered += u64::from(now && !was);
        left += u64::from(!now && was);
        was = now;
        if r.bits & record_bits::DAMPER_FRESH != 0 {
            fresh += 1;
            oldest = oldest.max(r.step - r.damper_answers_step);
        }
    }
    assert_eq!(d["fallback_steps"], fallback, "{d}");
    assert_eq!(d["timeouts"], entered, "{d}");
    assert_eq!(d["recoveries"], left, "{d}");
    let age = &v["histograms"]["command_age_damper_steps"];
    assert_eq!(age["count"], fresh, "{age}");
    assert_eq!(age["max"], oldest, "{age}");
    assert!(d["accepted"].as_u64().unwrap() >= fresh, "{d}");
}

#[test]
fn an_external_controller_delayed_n_steps_equals_the_internal_one_delayed_offline() {
    let dir = scratch("delay-lockstep");
    let offline0 = simulate(&dir.join("offline0.csv"), &[]);
    assert_eq!(
        simulate(&dir.join("offline0b.csv"), &["--delay-steps", "0"]),
        offline0,
        "--delay-steps 0 is today's run"
    );
    let offline3 = simulate(&dir.join("offline3.csv"), &["--delay-steps", "3"]);
    assert_ne!(offline3, offline0, "a delay changes the run");
    for (n, offline) in [("0", &offline0), ("3", &offline3)] {
        let (run, v) = plant_with_skyhook(
            &format!("lock{n}"),
            &dir,
            &["--mode", "lockstep", "--delay-steps", n],
        );
        assert_eq!(v["delay_steps"], n.parse::<u64>().unwrap(), "{v}");
        let traj = std::fs::read(run.join("trajectory.csv")).unwrap();
        assert!(
            &traj == offline,
            "lockstep --delay-steps {n} differs from simulate --delay-steps {n}"
        );
        // Every sample says the delay in force, and every command acted N steps after its sample.
        let log = FlightLogReader::open(&run.join(FILE_NAME)).unwrap();
        let n: u64 = n.parse().unwrap();
        for r in log.records() {
            assert_eq!(u64::from(r.flags >> 16 & 0xff), n, "step {}", r.step);
            if r.step >= n && r.step > 0 {
                assert!(r.bits & record_bits::DAMPER_FRESH != 0, "step {}", r.step);
                assert_eq!(r.damper_answers_step + n, r.step);
            }
        }
        assert_eq!(v["histograms"]["command_age_damper_steps"]["p50"], n);
    }
}

#[test]
fn a_rig_puts_the_plate_where_the_road_is_when_its_delayed_command_acts() {
    let dir = scratch("delay-rig");
    let offline = simulate(&dir.join("offline.csv"), &["--inputs", "sampled"]);
    let inst = instance("delay-rig");
    let record = dir.join("run");
    let plant = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            SCENARIO,
            "--instance",
            &inst,
            "--mode",
            "lockstep",
            "--road",
            "external",
            "--delay-steps",
            "road=2",
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let rig = Proc::spawn(
        "rig",
        &[
            "rig",
            "--instance",
            &inst,
            "--scenario",
            SCENARIO,
            "--wait",
            "poll",
        ],
    );
    check(&plant.finish(Duration::from_secs(120)), "plant");
    check(&rig.finish(Duration::from_secs(10)), "rig");
    // The plate acts two steps late, but the rig aimed two steps ahead: the
    // first two steps hold the road's start, then the same road as offline.
    let got = std::fs::read_to_string(record.join("trajectory.csv")).unwrap();
    let want = String::from_utf8(offline).unwrap();
    let (got, want): (Vec<&str>, Vec<&str>) = (got.lines().collect(), want.lines().collect());
    assert_eq!(got.len(), want.len());
    let u_col = got[0].split(',').position(|c| c == "u_m").unwrap();
    let u = |l: &str| l.split(',').nth(u_col).unwrap().parse::<f64>().unwrap();
    for k in 3..got.len() {
        assert_eq!(u(got[k]), u(want[k]), "plate at row {k}");
    }
}

#[test]
fn delays_are_refused_in_realtime_and_out_of_range() {
    for (args, words) in [
        (
            vec!["--mode", "realtime", "--delay-steps", "2"],
            vec!["delay_steps", "lockstep"],
        ),
        (
            vec!["--mode", "lockstep", "--delay-steps", "256"],
            vec!["delay_steps", "[0, 255]"],
        ),
        (
            vec!["--mode", "lockstep", "--delay-steps", "road=1"],
            vec!["delay_steps.road", "external road"],
        ),
    ] {
        let mut a = vec![
            "plant",
            "--scenario",
            SCENARIO,
            "--instance",
            "never-up",
            "--duration-s",
            "1",
        ];
        a.extend_from_slice(&args);
        let out = qrm(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(words.iter().all(|w| err.contains(w)), "{args:?}: {err}");
    }
}

/// The first step (after step 0) of a realtime run that did not apply a
/// fresh command answering the step before, if any.
fn first_step_not_at_age_one(run: &Path) -> Option<u64> {
    let log = FlightLogReader::open(&run.join(FILE_NAME)).unwrap();
    let first = log
        .records()
        .skip(1)
        .find(|r| r.bits & record_bits::DAMPER_FRESH == 0 || r.damper_answers_step + 1 != r.step)
        .map(|r| r.step);
    first
}

#[test]
fn a_profile_of_commands_n_steps_old_resimulates_as_lockstep_delayed_n_steps() {
    let dir = scratch("delay-age-n");
    let mut runs = Vec::new();
    for n in ["1", "2"] {
        let (lock, v) = plant_with_skyhook(
            &format!("age{n}-lock"),
            &dir,
            &[
                "--mode",
                "lockstep",
                "--delay-steps",
                n,
                "--duration-s",
                "2",
            ],
        );
        let profile = dir.join(format!("age{n}-as-realtime"));
        common::as_realtime_run(&lock, &profile);
        let (resim, w) = plant_with_skyhook(
            &format!("age{n}-resim"),
            &dir,
            &[
                "--mode",
                "lockstep",
                "--delay-profile",
                profile.to_str().unwrap(),
            ],
        );
        assert_eq!(w["steps"], v["steps"], "{w}");
        assert_eq!(
            w["delay_steps"]["damper"], 0,
            "the profile, not a delay, says when: {w}"
        );
        let traj = std::fs::read(lock.join("trajectory.csv")).unwrap();
        assert!(
            std::fs::read(resim.join("trajectory.csv")).unwrap() == traj,
            "the profile of --delay-steps {n} resimulates as another run"
        );
        // Every command of the resimulation acted n steps after its sample.
        let n: u64 = n.parse().unwrap();
        let log = FlightLogReader::open(&resim.join(FILE_NAME)).unwrap();
        for r in log.records().skip(n as usize) {
            assert!(r.bits & record_bits::DAMPER_FRESH != 0, "step {}", r.step);
            assert_eq!(r.damper_answers_step + n, r.step);
        }
        runs.push(traj);
    }
    // A delay off by one step is another run.
    assert!(runs[0] != runs[1]);
}

/// A realtime plant and skyhook that keep their CPU when the tests around
/// them load the machine (SCHED_FIFO for both, the controller sleeping on
/// `tick`: a spinning FIFO task would buy the kernel's RT throttling); the
/// run folder and the summary, or why this machine cannot.
fn realtime_with_skyhook(
    test: &str,
    dir: &Path,
    plant_args: &[&str],
) -> (std::path::PathBuf, serde_json::Value) {
    let inst = instance(test);
    let record = dir.join(test);
    let mut args = vec!["--mode", "realtime"];
    // With SCHED_FIFO (root and chrt) more of the run is on time, so more
    // of it is compared; the verdict holds either way.
    // SAFETY: geteuid has no preconditions.
    let fifo =
        unsafe { libc::geteuid() } == 0 && Command::new("chrt").arg("--version").output().is_ok();
    if fifo {
        args.extend_from_slice(&["--priority", "60"]);
    }
    args.extend_from_slice(plant_args);
    let plant = damper_plant(&inst, &record, &args);
    let mut cmd = if fifo {
        let mut c = Command::new("chrt");
        c.args(["-f", "50", common::QRM]);
        c
    } else {
        Command::new(common::QRM)
    };
    cmd.args(["control", "skyhook"])
        .args(["--instance", &inst, "--wait", "event"])
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    let ctl = Proc::start("control", &mut cmd);
    let summary = check(&plant.finish(Duration::from_secs(120)), "plant");
    check(&ctl.finish(Duration::from_secs(30)), "control");
    (record, serde_json::from_str(&summary).unwrap())
}

#[test]
fn a_realtime_run_is_lockstep_delayed_one_step_until_its_first_late_command() {
    let dir = scratch("delay-age1");
    let rate = ["--rate-hz", "1000", "--duration-s", "2"];
    let (run, v) = realtime_with_skyhook("delay-rt", &dir, &rate);
    counts_agree_with_the_log(&run, &v);
    let rt = std::fs::read_to_string(run.join("trajectory.csv")).unwrap();
    // Whatever the machine did to the run, its own profile repeats it.
    let (resim, w) = plant_with_skyhook(
        "rt-resim",
        &dir,
        &[
            "--mode",
            "lockstep",
            "--delay-profile",
            run.to_str().unwrap(),
            "--duration-s",
            "2",
        ],
    );
    assert_eq!(w["steps"], v["steps"]);
    assert_eq!(
        w["counts"]["damper"]["fallback_steps"],
        v["counts"]["damper"]["fallback_steps"]
    );
    assert!(
        std::fs::read_to_string(resim.join("trajectory.csv")).unwrap() == rt,
        "the resimulation of the realtime run differs from it"
    );
    // Up to its first command that did not act one step after its sample,
    // the run is lockstep with --delay-steps 1 (row 1 + k is step k; step
    // m's inputs are the first that may differ).
    let mut args = vec!["--mode", "lockstep", "--delay-steps", "1"];
    args.extend_from_slice(&rate);
    let (lockstep, _) = plant_with_skyhook("rt-lock1", &dir, &args);
    let lock = std::fs::read_to_string(lockstep.join("trajectory.csv")).unwrap();
    let (rt, lock): (Vec<&str>, Vec<&str>) = (rt.lines().collect(), lock.lines().collect());
    assert_eq!(rt.len(), lock.len());
    let agree = first_step_not_at_age_one(&run).map_or(rt.len(), |m| 1 + m as usize);
    for i in 0..agree {
        assert_eq!(rt[i], lock[i], "row {i} of the {agree} that must agree");
    }
    eprintln!(
        "every command acted one step after its sample for {} of {} steps",
        agree - 1,
        rt.len() - 1
    );
}

/// A python with the qrm_client package: $QRM_PYTHON (CI) or the venv the
/// Python tests make; `None` (the test says so and skips) without one.
fn python() -> Option<std::path::PathBuf> {
    if let Ok(p) = std::env::var("QRM_PYTHON") {
        return Some(p.into());
    }
    let venv = Path::new(common::QRM)
        .parent()?
        .parent()?
        .join("qrm-py-venv/bin/python");
    venv.exists().then_some(venv)
}

/// The skyhook law, late now and then: every 97th sample it answers after
/// 2.5 ms and, in realtime, lets the sample that came meanwhile go by, so
/// that its late command is the one that acts, 3 steps after its sample.
/// In lockstep it answers every sample (the plant waits for each).
const LAGGING_SKYHOOK: &str = "import math, sys, time\n\
import qrm_client as q\n\
c = q.PlantClient(sys.argv[1], 'qrm-lagging-skyhook')\n\
for s in c.samples():\n\
\x20   late = s.step % 97 == 50\n\
\x20   if late:\n\
\x20       time.sleep(0.0025)\n\
\x20   t = 2000.0 * s.z_dot_m_s * 0.4 * math.cos(s.beta_rad)\n\
\x20   c.send(torque_nm=min(max(t, -400.0), 400.0))\n\
\x20   if late and not s.flags & q.LOCKSTEP and not s.flags & q.FINAL:\n\
\x20       c.next_sample()\n";

#[test]
fn a_delay_profile_resimulates_a_realtime_run_with_late_commands_and_a_restart() {
    let Some(py) = python() else {
        return common::skip(
            "delay::a_delay_profile_resimulates_a_realtime_run_with_late_commands_and_a_restart",
            "no python with qrm_client (set QRM_PYTHON or run tests/python_client.rs first)",
        );
    };
    let dir = scratch("delay-profile");
    let controller = |inst: &str| {
        let mut c = Command::new(&py);
        c.args(["-c", LAGGING_SKYHOOK, inst]);
        Proc::start("lagging skyhook", &mut c)
    };
    let inst = instance("profile-rt");
    let rt = dir.join("realtime");
    let plant = damper_plant(
        &inst,
        &rt,
        &["--mode", "realtime", "--duration-s", LONG_RUN_S],
    );
    let stats = stats_port(&inst);
    let age = histogram("command_age_damper_steps");
    // The first controller answers, one of its commands acts late; killed,
    // the damper times out and falls back to 0 N m; a new process brings it
    // back; then the run ends.
    let first = controller(&inst);
    common::wait_owner(&inst, Owned::Damper, first.pid());
    wait_stats(&stats, "a command acting late", |s| {
        s.histograms[age].max >= 2
    });
    common::signal(first.pid(), 9);
    first.finish(Duration::from_secs(30));
    wait_stats(&stats, "the damper in its fallback", |s| {
        s.flags & sensor_flags::FALLBACK != 0
    });
    let second = controller(&inst);
    common::wait_owner(&inst, Owned::Damper, second.pid());
    wait_stats(&stats, "the damper out of its fallback", |s| {
        s.flags & sensor_flags::FALLBACK == 0
    });
    // The report compares ride metrics over the scenario's window (1-5 s):
    // the run covers it whenever the events above came.
    wait_stats(&stats, "the run past its ride window", |s| s.step >= 5000);
    common::signal(plant.pid(), 15);
    let v: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(60)), "plant")).unwrap();
    second.finish(Duration::from_secs(30));
    counts_agree_with_the_log(&rt, &v);
    let d = &v["counts"]["damper"];
    assert!(
        d["timeouts"].as_u64().unwrap() >= 1 && d["recoveries"].as_u64().unwrap() >= 1,
        "{d}"
    );
    assert!(
        v["histograms"]["command_age_damper_steps"]["max"]
            .as_u64()
            .unwrap()
            >= 2,
        "late commands: {}",
        v["histograms"]["command_age_damper_steps"]
    );
    // The same law in lockstep, answering every sample, late or not: the
    // profile picks the answers that acted, when they acted.
    let inst = instance("profile-ls");
    let ls = dir.join("lockstep");
    let plant = damper_plant(
        &inst,
        &ls,
        &[
            "--mode",
            "lockstep",
            "--delay-profile",
            rt.to_str().unwrap(),
            "--duration-s",
            LONG_RUN_S,
        ],
    );
    let ctl = controller(&inst);
    let w: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(120)), "plant")).unwrap();
    check(&ctl.finish(Duration::from_secs(30)), "lagging skyhook");
    assert_eq!(w["steps"], v["steps"]);
    assert_eq!(w["counts"]["damper"]["fallback_steps"], d["fallback_steps"]);
    let a = std::fs::read(rt.join("trajectory.csv")).unwrap();
    let b = std::fs::read(ls.join("trajectory.csv")).unwrap();
    assert!(a == b, "the resimulation differs from the realtime run");
    // `qrm report`: the run beside both resimulations, with `qrm control`
    // running the scenario's own law (the Python one's, bit for bit).
    let rep = dir.join("report");
    let out = qrm(&[
        "report",
        rt.to_str().unwrap(),
        "--out",
        rep.to_str().unwrap(),
        "--json",
    ]);
    let r: serde_json::Value = serde_json::from_str(&check(&out, "report")).unwrap();
    assert_eq!(r["resimulation_identical_to_the_run"], true, "{r}");
    assert_eq!(
        r["realtime"]["wk_rms_m_s2"],
        r["delay_profile_resimulation"]["wk_rms_m_s2"]
    );
    let cost = r["latency_cost_pct"]["wk_rms_m_s2"].as_f64().unwrap();
    assert!(cost.is_finite() && cost != 0.0, "{r}");
    assert!(rep.join("report.png").exists() && rep.join("report.json").exists());
    // Without the profile, lockstep is another run.
    let seconds = format!("{}", v["steps"].as_u64().unwrap() as f64 * 1e-3);
    let (plain, _) = plant_with_skyhook(
        "profile-plain",
        &dir,
        &["--mode", "lockstep", "--duration-s", &seconds],
    );
    let plain = std::fs::read_to_string(plain.join("trajectory.csv")).unwrap();
    let a = String::from_utf8(a).unwrap();
    assert!(
        a.lines().zip(plain.lines()).any(|(x, y)| x != y),
        "lockstep without the profile repeats the realtime run"
    );
}

#[test]
fn a_delay_profile_is_refused_where_it_cannot_apply() {
    let dir = scratch("delay-profile-bad");
    // A lockstep run's folder is no realtime profile.
    let (lock, _) = plant_with_skyhook(
        "lock-for-profile",
        &dir,
        &["--mode", "lockstep", "--duration-s", "1"],
    );
    for (args, words) in [
        (
            vec!["--mode", "lockstep", "--damper", "external"],
            vec!["DelayProfileError::NotRealtime"],
        ),
        (
            vec!["--mode", "realtime", "--damper", "external"],
            vec!["delay_profile", "--mode lockstep"],
        ),
        (
            vec!["--mode", "lockstep"],
            vec!["delay_profile", "external source"],
        ),
    ] {
        let mut a = vec![
            "plant",
            "--scenario",
            SCENARIO,
            "--instance",
            "never-up-profile",
        ];
        a.extend_from_slice(&args);
        a.extend_from_slice(&["--delay-profile", lock.to_str().unwrap()]);
        let out = qrm(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(words.iter().all(|w| err.contains(w)), "{args:?}: {err}");
    }
}
