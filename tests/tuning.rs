//! Live tuning end to end: a change during a lockstep run equals the same
//! change scheduled offline, bit for bit; refused requests change nothing;
//! a hundred changes in a realtime run each act once, where their answer
//! said.

use crate::common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{check, instance, qrm, scratch, signal, Proc, QRM, START_LIMIT};
use qrm_clients::Tuner;
use qrm_protocol::params::{param_status, ParamRequest};

const DEMO: &str = "config/scenarios/demo.toml";

/// The demo scenario, `duration_s` long, with `[[tune]]` tables appended,
/// written into `dir` as `name`.
fn tuned_scenario(dir: &Path, name: &str, duration_s: f64, tune: &str) -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join(DEMO))
        .unwrap()
        .replace("duration_s = 5.0", &format!("duration_s = {duration_s:?}"))
        .replace(
            "window_end_s = 5.0",
            &format!("window_end_s = {duration_s:?}"),
        );
    let path = dir.join(name);
    std::fs::write(&path, format!("{text}\n{tune}")).unwrap();
    path.to_str().unwrap().to_string()
}

fn simulate(scenario: &str, out: &Path) -> Vec<u8> {
    check(
        &qrm(&[
            "simulate",
            "--scenario",
            scenario,
            "--out",
            out.to_str().unwrap(),
        ]),
        "simulate",
    );
    std::fs::read(out).unwrap()
}

fn rows(csv: &[u8]) -> Vec<&[u8]> {
    csv.split(|&b| b == b'\n').collect()
}

/// The header and the first `steps` rows of a trajectory CSV: what a run
/// stopped after that many steps recorded.
fn first_rows(csv: &[u8], steps: u64) -> &[u8] {
    let mut end = 0;
    for _ in 0..=steps {
        end += csv[end..].iter().position(|&b| b == b'\n').unwrap() + 1;
    }
    &csv[..end]
}

/// Stops the realtime plant with SIGTERM once it has run step `step`, and
/// returns its summary.json: a run as long as the test needs on any machine.
fn stop_after(plant: Proc, inst: &str, step: u64, record: &Path) -> serde_json::Value {
    common::wait_steps(inst, step + 1);
    signal(plant.pid(), 15);
    check(&plant.finish(START_LIMIT), "plant");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["end"]["reason"], "stopped");
    assert!(summary["steps"].as_u64().unwrap() > step, "{summary}");
    summary
}

#[test]
fn a_change_in_a_lockstep_run_equals_the_offline_schedule_bit_for_bit() {
    let dir = scratch("tune-lockstep");
    let scheduled = tuned_scenario(
        &dir,
        "tuned.toml",
        5.0,
        "[[tune]]\nat_s = 1.0\nc_s_nm_rad = 12000.0\n",
    );
    let offline = simulate(&scheduled, &dir.join("offline.csv"));
    let untuned = simulate(DEMO, &dir.join("untuned.csv"));
    let inst = instance("tune-ls");
    let record = dir.join("run");
    let plant = common::lockstep_damper_plant(DEMO, &inst, &record);
    // The example controller asks for the change before it answers sample 999.
    let example = Path::new(QRM)
        .parent()
        .unwrap()
        .join("examples/tuned_skyhook");
    let out = Command::new(&example)
        .args([&inst, "1000", "c_s_nm_rad", "12000"])
        .output()
        .unwrap();
    let said = check(&out, "tuned_skyhook");
    assert!(
        said.contains("c_s_nm_rad = 12000 N m/rad from step 1000"),
        "{said}"
    );
    check(&plant.finish(Duration::from_secs(60)), "plant");
    let live = std::fs::read(record.join("trajectory.csv")).unwrap();
    assert!(
        live == offline,
        "the lockstep run differs from the scheduled offline one"
    );
    // The change did act: the untuned run parts from it at step 1000, whose
    // row already has the new spring's outputs (the header is line 0, step k
    // line k + 1).
    let (l, u) = (rows(&live), rows(&untuned));
    assert!(l[..1001] == u[..1001], "steps before 1000 differ");
    assert!(l[1001] != u[1001], "step 1000 shows no change");
    let tuning = std::fs::read_to_string(record.join("tuning.csv")).unwrap();
    assert_eq!(
        tuning,
        "step,t_s,name,value,previous,source\n1000,1.0,c_s_nm_rad,12000.0,10000.0,request\n"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["counts"]["tuning"]["applied"], 1);
    assert_eq!(summary["tuning"][0]["step"], 1000);
    let replay = check(&qrm(&["replay", record.to_str().unwrap()]), "replay");
    assert!(replay.contains("every row identical"), "{replay}");
}

/// A realtime plant on `scenario` with internal sources: its trajectory is
/// the offline one, whatever the timing.
fn realtime_plant(inst: &str, record: &Path, scenario: &str) -> Proc {
    Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            scenario,
            "--instance",
            inst,
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
        ],
    )
}

#[test]
fn refused_requests_say_why_and_change_nothing() {
    let dir = scratch("tune-refused");
    let inst = instance("tune-rf");
    let record = dir.join("run");
    // Stopped once the requests are answered.
    let scenario = tuned_scenario(&dir, "long.toml", 60.0, "");
    let plant = realtime_plant(&inst, &record, &scenario);
    let mut tuner = Tuner::connect(&inst, START_LIMIT).unwrap();
    let cases: [(ParamRequest, u32, &str); 8] = [
        (
            ParamRequest::set("c_q", 1.0, 0, 0),
            param_status::UNKNOWN_NAME,
            "`c_q` is no parameter",
        ),
        (
            ParamRequest::set("c_s", 0.0, 0, 0),
            param_status::OUT_OF_RANGE,
            "c_s_nm_rad = 0 N m/rad: must be finite and in [1e-3, 1e9]",
        ),
        (
            ParamRequest::set("mu", f64::NAN, 0, 0),
            param_status::NOT_FINITE,
            "mu = NaN",
        ),
        (
            ParamRequest::set("c_z_n_m", 1e10, 0, 0),
            param_status::UNSTABLE,
            "rk4 at dt = 0.001 s would be unstable",
        ),
        (
            ParamRequest::set("limits.damper.torque_nm", 1500.0, 0, 0),
            param_status::LOOSER_LIMIT,
            "looser than the 1000 N m in force",
        ),
        (
            ParamRequest::set("m_c_kg", 150.0, 0, 0),
            param_status::NOT_TUNABLE,
            "static equilibrium",
        ),
        (
            ParamRequest {
                version: 1,
                ..ParamRequest::set("c_s", 12000.0, 0, 0)
            },
            param_status::WRONG_VERSION,
            "request version 1",
        ),
        (
            ParamRequest {
                op: 77,
                ..ParamRequest::get("c_s", 0)
            },
            param_status::BAD_REQUEST,
            "op 77",
        ),
    ];
    for (req, status, words) in cases {
        let r = tuner.request(req).unwrap();
        assert_eq!(r.status, status, "{}", r.reason());
        assert!(
            r.reason().contains(words),
            "`{}` lacks `{words}`",
            r.reason()
        );
    }
    // The command line says the same, exits 1, and the value stays.
    let out = qrm(&["set", "--instance", &inst, "c_s=-3"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("Refusal::OutOfRange"));
    // An absurd value is shown as typed, not as 300 digits.
    let out = qrm(&["set", "--instance", &inst, "c_s=1e-300"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("refused: c_s=1e-300: Refusal::OutOfRange: c_s_nm_rad = 1e-300 N m/rad"),
        "{err}"
    );
    let got = check(&qrm(&["get", "--instance", &inst, "c_s"]), "get");
    assert!(got.contains("c_s_nm_rad") && got.contains("10000"), "{got}");
    let summary = stop_after(plant, &inst, 0, &record);
    assert_eq!(summary["counts"]["tuning"]["refused"], 10);
    assert_eq!(summary["counts"]["tuning"]["applied"], 0);
    assert!(!record.join("tuning.csv").exists());
    // Nothing applied: the run is the offline one, as far as it went.
    let offline = simulate(&scenario, &dir.join("offline.csv"));
    let steps = summary["steps"].as_u64().unwrap();
    assert!(first_rows(&offline, steps) == std::fs::read(record.join("trajectory.csv")).unwrap());
}

#[test]
fn a_tuner_turned_away_by_held_slots_is_told_who_holds_them() {
    let dir = scratch("tune-full");
    let inst = instance("tune-full");
    let record = dir.join("run");
    let plant = realtime_plant(&inst, &record, &tuned_scenario(&dir, "long.toml", 60.0, ""));
    // Every client slot of `params` held, by this process.
    let held: Vec<Tuner> = (0..qrm_protocol::ports::MAX_PARAM_CLIENTS)
        .map(|_| Tuner::connect(&inst, START_LIMIT).unwrap())
        .collect();
    let out = qrm(&["set", "--instance", &inst, "c_s=12000"]);
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    let me = format!("process {} ", std::process::id());
    assert!(
        err.contains("ServiceError::ParamsFull") && err.contains(&me),
        "{err}"
    );
    // The slots given back: the next tuner gets through.
    drop(held);
    let got = check(&qrm(&["get", "--instance", &inst, "c_s"]), "get");
    assert!(got.contains("10000"), "{got}");
    let _ = stop_after(plant, &inst, 0, &record);
}

#[test]
fn a_hundred_realtime_changes_each_act_once_where_their_answer_said() {
    let dir = scratch("tune-realtime");
    let inst = instance("tune-rt");
    let record = dir.join("run");
    // Stopped once the last change has acted.
    let plant = realtime_plant(&inst, &record, &tuned_scenario(&dir, "long.toml", 60.0, ""));
    let mut tuner = Tuner::connect(&inst, START_LIMIT).unwrap();
    let mut said = Vec::new();
    for i in 0..100 {
        let (name, value) = match i % 3 {
            0 => ("c_s_nm_rad", 9000.0 + 20.0 * i as f64),
            1 => ("d_s_nm_s_rad", 700.0 + 5.0 * i as f64),
            _ => ("controller.c_sky_n_s_m", 1500.0 + 10.0 * i as f64),
        };
        let r = tuner.set(name, value).unwrap();
        said.push((r.step, name, value));
    }
    let summary = stop_after(plant, &inst, said.last().unwrap().0, &record);
    // Every change in the log once, at the step its answer named, in order.
    let tuning = std::fs::read_to_string(record.join("tuning.csv")).unwrap();
    let logged: Vec<(u64, String, f64)> = tuning
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[2].to_string(),
                f[3].parse().unwrap(),
            )
        })
        .collect();
    let expected: Vec<(u64, String, f64)> = said
        .iter()
        .map(|(s, n, v)| (*s, n.to_string(), *v))
        .collect();
    assert_eq!(logged, expected);
    let steps: Vec<u64> = said.iter().map(|s| s.0).collect();
    assert!(
        steps.windows(2).all(|w| w[0] < w[1]),
        "one change per step: {steps:?}"
    );
    // And the run is the offline one with these changes scheduled there.
    let tune: String = said
        .iter()
        .map(|(s, n, v)| {
            let (table, key) = n.split_once('.').map_or(("", *n), |(t, k)| (t, k));
            if table.is_empty() {
                format!("[[tune]]\nat_s = {}\n{key} = {v:?}\n", *s as f64 / 1000.0)
            } else {
                format!(
                    "[[tune]]\nat_s = {}\n{table}.{key} = {v:?}\n",
                    *s as f64 / 1000.0
                )
            }
        })
        .collect();
    let scenario = tuned_scenario(&dir, "tuned.toml", 60.0, &tune);
    let offline = simulate(&scenario, &dir.join("offline.csv"));
    let steps = summary["steps"].as_u64().unwrap();
    assert!(first_rows(&offline, steps) == std::fs::read(record.join("trajectory.csv")).unwrap());
    let replay = check(&qrm(&["replay", record.to_str().unwrap()]), "replay");
    assert!(replay.contains("every row identical"), "{replay}");
}

#[test]
fn a_delay_profile_resimulation_of_a_tuned_realtime_run_is_bit_exact() {
    let dir = scratch("tune-profile");
    // The realtime run is stopped once both changes have acted; the
    // resimulation runs as many steps as it did.
    let scenario = tuned_scenario(&dir, "long.toml", 60.0, "");
    let run = |inst: &str, record: &Path, wait: &str, extra: &[&str]| {
        let mut args = vec![
            "plant",
            "--scenario",
            &scenario,
            "--instance",
            inst,
            "--damper",
            "external",
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
        ];
        args.extend_from_slice(extra);
        let plant = Proc::spawn("plant", &args);
        let ctl = Proc::spawn(
            "control",
            &["control", "skyhook", "--instance", inst, "--wait", wait],
        );
        (plant, ctl)
    };
    let inst = instance("tune-prt");
    let rt = dir.join("realtime");
    let (plant, ctl) = run(&inst, &rt, "event", &[]);
    let mut tuner = Tuner::connect(&inst, START_LIMIT).unwrap();
    // Both changes while the controller's commands act, some steps apart.
    common::wait_owner(&inst, common::Owned::Damper, ctl.pid());
    let a = tuner.set("c_s", 13000.0).unwrap();
    common::wait_steps(&inst, a.step + 1);
    let b = tuner.set("d_s", 1200.0).unwrap();
    assert!(a.step < b.step, "{} then {}", a.step, b.step);
    stop_after(plant, &inst, b.step, &rt);
    check(&ctl.finish(START_LIMIT), "control");
    // The lockstep resimulation acts the commands and the changes where the run did.
    let inst = instance("tune-pls");
    let ls = dir.join("lockstep");
    let (plant, ctl) = run(
        &inst,
        &ls,
        "poll",
        &[
            "--mode",
            "lockstep",
            "--delay-profile",
            rt.to_str().unwrap(),
        ],
    );
    check(&plant.finish(START_LIMIT), "plant");
    check(&ctl.finish(START_LIMIT), "control");
    let x = std::fs::read(rt.join("trajectory.csv")).unwrap();
    let y = std::fs::read(ls.join("trajectory.csv")).unwrap();
    assert!(
        x == y,
        "the resimulation differs from the tuned realtime run"
    );
    let tuning = std::fs::read_to_string(ls.join("tuning.csv")).unwrap();
    assert!(
        tuning.contains(&format!("{},", a.step)) && tuning.contains(",recorded"),
        "{tuning}"
    );
}

/// A run shortened by `--duration-s` says which of its scenario's `[[tune]]`
/// changes it will not reach, and applies the ones it does.
#[test]
fn a_shortened_run_names_the_tune_changes_it_will_not_apply() {
    let inst = instance("tune-beyond");
    let out = qrm(&[
        "plant",
        "--scenario",
        "config/scenarios/tuning_steps.toml",
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--duration-s",
        "3",
        "--json",
        "--no-plots",
    ]);
    let stdout = check(&out, "plant");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("3 of the scenario's [[tune]] changes will not be applied")
            && err.contains("tune[1] at_s = 4")
            && err.contains("tune[2] at_s = 6")
            && !err.contains("tune[0]"),
        "{err}"
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["counts"]["tuning"]["applied"], 1, "{v}");
}
