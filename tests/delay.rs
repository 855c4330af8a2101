//! Injected delays: a command answering sample k acts over step k + N, in
//! lockstep (external sources and the internal controller) and offline,
//! and a realtime run whose commands all had age 1 is a lockstep run with
//! `--delay-steps 1`, bit for bit.

mod common;

use std::path::Path;
use std::time::Duration;

use common::{check, instance, qrm, scratch, Proc};
use qrm_bridge::flight_log::{record_bits, FlightLogReader, FILE_NAME};
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

/// The realtime test judged on its timing runs alone; the others, which
/// start plants and controllers too, run beside each other.
static MACHINE: RwLock<()> = RwLock::new(());

fn alone() -> RwLockWriteGuard<'static, ()> {
    MACHINE.write().unwrap_or_else(|e| e.into_inner())
}

fn shared() -> RwLockReadGuard<'static, ()> {
    MACHINE.read().unwrap_or_else(|e| e.into_inner())
}

const SCENARIO: &str = "config/scenarios/demo.toml";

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
    check(&ctl.finish(Duration::from_secs(10)), "control");
    (record, serde_json::from_str(&summary).unwrap())
}

/// A realtime plant and skyhook that keep their CPU when the tests around
/// them load the machine: SCHED_FIFO for both where allowed (root), the
/// controller sleeping until shortly before each sample (a spinning FIFO
/// task would buy the kernel's RT throttling); otherwise as above.
fn realtime_with_skyhook(
    test: &str,
    dir: &Path,
    plant_args: &[&str],
) -> (std::path::PathBuf, serde_json::Value) {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return plant_with_skyhook(test, dir, plant_args);
    }
    let inst = instance(test);
    let record = dir.join(test);
    let mut args = vec!["--priority", "60"];
    args.extend_from_slice(plant_args);
    let plant = damper_plant(&inst, &record, &args);
    let ctl = std::process::Command::new("chrt")
        .args([
            "-f",
            "50",
            common::QRM,
            "control",
            "skyhook",
            "--instance",
            &inst,
            "--wait",
            "hybrid",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut ctl = ctl;
    let summary = check(&plant.finish(Duration::from_secs(120)), "plant");
    let _ = ctl.wait();
    (record, serde_json::from_str(&summary).unwrap())
}

#[test]
fn an_external_controller_delayed_n_steps_equals_the_internal_one_delayed_offline() {
    let _machine = shared();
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
    let _machine = shared();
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
fn a_realtime_run_with_every_command_at_age_one_is_lockstep_delayed_one_step() {
    let _machine = alone();
    let dir = scratch("delay-age1");
    let rate = ["--rate-hz", "1000", "--duration-s", "2"];
    let mut args = vec!["--mode", "lockstep", "--delay-steps", "1"];
    args.extend_from_slice(&rate);
    let (lockstep, _) = plant_with_skyhook("lock1", &dir, &args);
    let lock = std::fs::read_to_string(lockstep.join("trajectory.csv")).unwrap();
    let lock: Vec<&str> = lock.lines().collect();
    // On a shared machine a realtime run may lose a period to the OS now
    // and then (a command then acts a step late): the runs must agree on
    // every row up to the first such step, and a run without one whole.
    // Up to 30 runs: in a stalling stretch (seen: a lost period every
    // 2-6 ms for a minute) twelve were not enough; the bar stays the same.
    let (mut best, mut total) = (0, 0);
    for attempt in 0..30 {
        let mut args = vec!["--mode", "realtime"];
        args.extend_from_slice(&rate);
        let (run, _) = realtime_with_skyhook(&format!("rt{attempt}"), &dir, &args);
        let rt = std::fs::read_to_string(run.join("trajectory.csv")).unwrap();
        let rt: Vec<&str> = rt.lines().collect();
        assert_eq!(rt.len(), lock.len());
        // Row 1 + k is step k; step m's inputs are the first to differ.
        let agree = first_step_not_at_age_one(&run).map_or(rt.len(), |m| 1 + m as usize);
        for i in 0..agree {
            assert_eq!(rt[i], lock[i], "row {i} of {agree} that must agree");
        }
        if agree < rt.len() {
            assert_ne!(rt[agree..], lock[agree..], "a late command changes the run");
        }
        best = best.max(agree);
        total += agree;
        if best == rt.len() || (total >= 500 && best >= 100) {
            break;
        }
        eprintln!(
            "attempt {attempt}: a command acted late at row {agree}; the rows before it agree"
        );
    }
    // This VM takes a whole 1 ms period now and then (seen every ~0.5 s;
    // on an AMD VM with 3.5 % steal time, in bursts, the plant woken 1.6 ms
    // late): at least 500 rows compared, from runs of 100 or more at age 1
    // (a delay off by one step differs from the first command on).
    assert!(
        total >= 500 && best >= 100,
        "realtime runs kept every command at age 1 for only {best} steps ({total} rows compared)"
    );
    // And it is not a property of any delay: 2 steps differ.
    let mut args = vec!["--mode", "lockstep", "--delay-steps", "2"];
    args.extend_from_slice(&rate);
    let (lockstep2, _) = plant_with_skyhook("lock2", &dir, &args);
    let two = std::fs::read_to_string(lockstep2.join("trajectory.csv")).unwrap();
    assert!(two.lines().collect::<Vec<_>>() != lock);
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
    let _machine = shared();
    let Some(py) = python() else {
        eprintln!("skipped: no python with qrm_client (set QRM_PYTHON or run tests/python_client.rs first)");
        return;
    };
    let dir = scratch("delay-profile");
    let controller = |inst: &str| {
        std::process::Command::new(&py)
            .args(["-c", LAGGING_SKYHOOK, inst])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let inst = instance("profile-rt");
    let rt = dir.join("realtime");
    let plant = damper_plant(&inst, &rt, &["--mode", "realtime", "--duration-s", "3"]);
    // Killed after a second, restarted 0.4 s later: the damper times out
    // (100 ms), falls back to 0 N m, and recovers with the new process.
    let mut first = controller(&inst);
    std::thread::sleep(Duration::from_millis(1200));
    first.kill().unwrap();
    first.wait().unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let mut second = controller(&inst);
    let v: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(30)), "plant")).unwrap();
    let _ = second.wait();
    let d = &v["counts"]["damper"];
    assert!(
        d["timeouts"].as_u64().unwrap() >= 1 && d["fallback_steps"].as_u64().unwrap() > 0,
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
        ],
    );
    let mut ctl = controller(&inst);
    let w: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(60)), "plant")).unwrap();
    let _ = ctl.wait();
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
    let (plain, _) = plant_with_skyhook(
        "profile-plain",
        &dir,
        &["--mode", "lockstep", "--duration-s", "3"],
    );
    assert!(std::fs::read(plain.join("trajectory.csv")).unwrap() != a);
}

#[test]
fn a_delay_profile_is_refused_where_it_cannot_apply() {
    let _machine = shared();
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
