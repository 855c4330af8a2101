//! Helpers shared by the end-to-end tests: child processes that die with
//! the test, unique instance names, scratch folders.
#![allow(dead_code)] // each test binary uses part of it

pub mod hlog;

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const QRM: &str = env!("CARGO_BIN_EXE_qrm");

pub fn instance(test: &str) -> String {
    format!("t{}-{test}", std::process::id())
}

/// A scratch folder, removed when the test ends well (kept for a look
/// when it panics).
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

pub fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("qrm-hil-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

/// A child process that is killed if the test panics.
pub struct Proc(pub Option<Child>, pub &'static str);

impl Proc {
    pub fn spawn(role: &'static str, args: &[&str]) -> Proc {
        let child = Command::new(QRM)
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("qrm starts");
        Proc(Some(child), role)
    }

    /// Waits up to `limit`; kills on overrun.
    pub fn finish(mut self, limit: Duration) -> Output {
        let mut child = self.0.take().unwrap();
        let t0 = Instant::now();
        loop {
            if child.try_wait().unwrap().is_some() {
                return child.wait_with_output().unwrap();
            }
            if t0.elapsed() > limit {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!(
                    "{} did not finish in {limit:?}: {}",
                    self.1,
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `qrm ARGS` from the repository root, to completion.
pub fn qrm(args: &[&str]) -> Output {
    Command::new(QRM)
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

pub fn check(out: &Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what} failed ({}): {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Sends `sig` to `pid`.
pub fn signal(pid: u32, sig: i32) {
    extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: plain syscall on a child we started.
    unsafe { kill(pid as i32, sig) };
}

impl Proc {
    /// The child's pid.
    pub fn pid(&self) -> u32 {
        self.0.as_ref().map_or(0, |c| c.id())
    }
}

/// A lockstep run: the plant with `qrm rig` playing `scenario` and
/// `qrm control <law>`, recorded under `dir/run`. Returns the run folder and
/// the plant's summary.json.
pub fn lockstep_run(
    test: &str,
    scenario: &str,
    law: &[&str],
    dir: &std::path::Path,
) -> (PathBuf, serde_json::Value) {
    let inst = instance(test);
    let record = dir.join("run");
    let plant = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            scenario,
            "--instance",
            &inst,
            "--mode",
            "lockstep",
            "--road",
            "external",
            "--damper",
            "external",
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
            scenario,
            "--wait",
            "poll",
        ],
    );
    let mut args = vec!["control"];
    args.extend_from_slice(law);
    args.extend_from_slice(&["--instance", &inst, "--wait", "poll"]);
    let ctl = Proc::spawn("control", &args);
    let summary = check(&plant.finish(Duration::from_secs(120)), "plant");
    check(&rig.finish(Duration::from_secs(10)), "rig");
    check(&ctl.finish(Duration::from_secs(10)), "control");
    (
        record,
        serde_json::from_str(&summary).expect("summary.json on stdout"),
    )
}

/// Runs `controller` (given the instance as its last argument) against a
/// lockstep plant with the demo scenario's road and an external damper, and
/// checks the trajectory bit for bit against `qrm simulate` of the scenario,
/// whose internal skyhook (2000 N s/m, 400 N m) is the law every shipped
/// example implements. Returns the controller's stdout.
pub fn external_skyhook_matches_offline(test: &str, controller: &mut Command) -> String {
    let dir = scratch(test);
    let scenario = "config/scenarios/demo.toml";
    let offline = dir.join("offline.csv");
    let o = Command::new(QRM)
        .args([
            "simulate",
            "--scenario",
            scenario,
            "--out",
            offline.to_str().unwrap(),
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    check(&o, "simulate");
    let inst = instance(test);
    let record = dir.join("run");
    let plant = lockstep_damper_plant(scenario, &inst, &record);
    let out = check(&controller.arg(&inst).output().unwrap(), "controller");
    assert!(out.contains("answered 5001 samples"), "{out}");
    check(&plant.finish(Duration::from_secs(60)), "plant");
    // Same law, same bits: the external controller equals the internal skyhook.
    assert!(
        std::fs::read(offline).unwrap() == std::fs::read(record.join("trajectory.csv")).unwrap()
    );
    out
}

/// A lockstep plant of `scenario` with an external damper, recorded into `record`.
pub fn lockstep_damper_plant(scenario: &str, inst: &str, record: &std::path::Path) -> Proc {
    Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            scenario,
            "--instance",
            inst,
            "--mode",
            "lockstep",
            "--damper",
            "external",
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
        ],
    )
}

/// `qrm plant` on the demo scenario with `--json --no-plots` and `args`.
pub fn demo_plant(args: &[&str]) -> Proc {
    let mut v = vec![
        "plant",
        "--scenario",
        "config/scenarios/demo.toml",
        "--json",
        "--no-plots",
    ];
    v.extend_from_slice(args);
    Proc::spawn("plant", &v)
}

/// Runs `controller` (given the instance as its last argument) against a
/// realtime plant whose damper source `qrm control` already owns: the
/// controller must stop with exit status 1 and an error naming the owner's
/// process. Returns its stderr.
pub fn a_second_controller_is_told_the_owner(test: &str, controller: &mut Command) -> String {
    let dir = scratch(test);
    let inst = instance(test);
    let record = dir.join("run");
    let rec = record.to_str().unwrap();
    let plant = demo_plant(&[
        "--instance",
        &inst,
        "--record",
        rec,
        "--damper",
        "external",
        "--duration-s",
        "3",
    ]);
    let owner = Proc::spawn(
        "owner",
        &[
            "control",
            "constant",
            "--torque-nm",
            "5",
            "--instance",
            &inst,
            "--wait",
            "poll",
        ],
    );
    std::thread::sleep(Duration::from_millis(400));
    let out = controller
        .arg(&inst)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("process {} owns", owner.pid())),
        "the owner is named: {err}"
    );
    check(&owner.finish(Duration::from_secs(10)), "owner");
    check(&plant.finish(Duration::from_secs(10)), "plant");
    err
}
