//! Helpers shared by the end-to-end tests: child processes that die with
//! the test, unique instance names, scratch folders.

pub mod fmi;
pub mod hlog;

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const QRM: &str = env!("CARGO_BIN_EXE_qrm");

/// Every end-to-end test runs in this one process: a name that two tests
/// (two threads) ask for would let one see or remove the other's plant or
/// folder. The second asker fails, naming the name.
fn claim(kind: &str, name: &str) {
    use std::collections::HashMap;
    use std::sync::Mutex;
    use std::thread::ThreadId;
    static CLAIMED: Mutex<Option<HashMap<String, ThreadId>>> = Mutex::new(None);
    let me = std::thread::current().id();
    let mut claimed = CLAIMED.lock().unwrap_or_else(|e| e.into_inner());
    let owner = *claimed
        .get_or_insert_with(HashMap::new)
        .entry(format!("{kind} {name}"))
        .or_insert(me);
    assert!(
        owner == me,
        "{kind} name `{name}` is used by two tests: give one of them another"
    );
}

pub fn instance(test: &str) -> String {
    claim("instance", test);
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
    claim("scratch", name);
    let dir = std::env::temp_dir().join(format!("qrm-hil-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

/// A child process that is killed if the test panics. Its standard error is
/// read as it comes (so a test can wait for a line), its standard output
/// when it ends.
pub struct Proc(pub Option<Child>, pub &'static str, StderrTap);

/// The child's standard error, collected by a thread as it is written.
#[derive(Default)]
pub struct StderrTap {
    text: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl StderrTap {
    fn start(child: &mut Child) -> StderrTap {
        let text = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let reader = child.stderr.take().map(|mut err| {
            let text = text.clone();
            std::thread::spawn(move || {
                use std::io::Read;
                let mut buf = [0u8; 4096];
                while let Ok(n) = err.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    text.lock().unwrap().extend_from_slice(&buf[..n]);
                }
            })
        });
        StderrTap { text, reader }
    }

    fn now(&self) -> String {
        String::from_utf8_lossy(&self.text.lock().unwrap()).into_owned()
    }

    /// Everything the child wrote, once its end of the pipe is closed.
    fn all(&mut self) -> Vec<u8> {
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        std::mem::take(&mut *self.text.lock().unwrap())
    }
}

impl Proc {
    pub fn spawn(role: &'static str, args: &[&str]) -> Proc {
        let mut cmd = Command::new(QRM);
        cmd.args(args).current_dir(env!("CARGO_MANIFEST_DIR"));
        Proc::start(role, &mut cmd)
    }

    /// Starts `cmd` (any program) with its output piped.
    pub fn start(role: &'static str, cmd: &mut Command) -> Proc {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{role} starts: {e}"));
        let tap = StderrTap::start(&mut child);
        Proc(Some(child), role, tap)
    }

    /// Waits up to `limit`; kills on overrun.
    pub fn finish(mut self, limit: Duration) -> Output {
        let mut child = self.0.take().unwrap();
        let t0 = Instant::now();
        loop {
            if child.try_wait().unwrap().is_some() {
                let mut out = child.wait_with_output().unwrap();
                out.stderr = self.2.all();
                return out;
            }
            if t0.elapsed() > limit {
                let _ = child.kill();
                let _ = child.wait_with_output();
                panic!(
                    "{} did not finish in {limit:?} (a hang guard): {}",
                    self.1,
                    String::from_utf8_lossy(&self.2.all())
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits until the child's standard error holds the whole line with
    /// `needle` (a hang guard of `limit`): what follows the needle on its
    /// line, a step number say, may arrive in a later read of the pipe.
    /// Returns what it wrote so far. Panics, with that text, if the child
    /// ends first.
    pub fn wait_stderr(&mut self, needle: &str, limit: Duration) -> String {
        let t0 = Instant::now();
        let whole_line = |t: &str| t.find(needle).is_some_and(|i| t[i..].contains('\n'));
        loop {
            let text = self.2.now();
            if whole_line(&text) {
                return text;
            }
            let ended = self
                .0
                .as_mut()
                .is_some_and(|c| c.try_wait().ok().flatten().is_some());
            if ended {
                // Read what it wrote last before judging.
                let text = String::from_utf8_lossy(&self.2.all()).into_owned();
                assert!(
                    text.contains(needle),
                    "{} ended before writing {needle:?}: {text}",
                    self.1
                );
                return text;
            }
            assert!(
                t0.elapsed() < limit,
                "{} wrote no {needle:?} in {limit:?} (a hang guard): {text}",
                self.1
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// What the child has written to standard error so far.
    // Only the link's tests (the zenoh feature) read it as it comes.
    #[cfg_attr(not(feature = "zenoh"), allow(dead_code))]
    pub fn stderr_now(&self) -> String {
        self.2.now()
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

/// Polls `ready` every 5 ms until it gives a value; `limit` is a hang
/// guard, never a verdict: past it the test fails naming `what`.
pub fn wait_for<T>(what: &str, limit: Duration, mut ready: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = ready() {
            return v;
        }
        assert!(
            t0.elapsed() < limit,
            "waited {limit:?} (a hang guard) for {what}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The hang guard of a start-up wait: a plant starts in a fraction of a
/// second; this is for a machine loaded many times over.
pub const START_LIMIT: Duration = Duration::from_secs(60);

/// Waits until the plant on `inst` has published a stats snapshot at or
/// past `step` (its services are up and it is stepping); returns the step.
/// Stats come in the plant's slack, every 100 ms of wall time by default.
pub fn wait_steps(inst: &str, step: u64) -> u64 {
    let port = wait_for(&format!("the plant's stats on {inst}"), START_LIMIT, || {
        qrm_protocol::ports::StatsPort::open(inst, "test-readiness").ok()
    });
    wait_for(
        &format!("a stats snapshot of {inst} at step {step} or later"),
        START_LIMIT,
        || match port.stats.receive() {
            Ok(Some(s)) if s.payload().step >= step => Some(s.payload().step),
            _ => None,
        },
    )
}

/// The source whose owner [`wait_owner`] waits for.
#[derive(Clone, Copy, Debug)]
pub enum Owned {
    Road,
    Damper,
}

/// Waits until a sample of the plant on `inst` names process `pid` as the
/// owner of `source` (the client is connected and its commands are taken).
pub fn wait_owner(inst: &str, source: Owned, pid: u32) {
    let ports = wait_for(
        &format!("the plant's samples on {inst}"),
        START_LIMIT,
        || qrm_protocol::ports::ClientPorts::open(inst, "test-owner", false).ok(),
    );
    wait_for(
        &format!("a sample of {inst} naming process {pid} as the {source:?} owner"),
        START_LIMIT,
        || match ports.sensors.receive() {
            Ok(Some(s)) => {
                let s = s.payload();
                let owner = match source {
                    Owned::Road => s.road_owner_pid,
                    Owned::Damper => s.damper_owner_pid,
                };
                (owner == pid).then_some(())
            }
            _ => None,
        },
    );
}

/// The file every skipped test adds its line to; `.ci/run` empties it
/// before the tests and counts its lines after them.
pub const SKIPS_FILE: &str = concat!(env!("CARGO_TARGET_TMPDIR"), "/skipped-tests.txt");

/// A test that cannot run here says so: `SKIP test: why` on standard error
/// (written past the harness's capture, so it shows for a passing test too)
/// and in [`SKIPS_FILE`]. The caller returns right after.
pub fn skip(test: &str, why: &str) {
    use std::io::Write;
    let line = format!("SKIP {test}: {why}\n");
    let _ = std::io::stderr().write_all(line.as_bytes());
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(SKIPS_FILE)
    {
        let _ = f.write_all(line.as_bytes());
    }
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
        "60",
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
    wait_owner(&inst, Owned::Damper, owner.pid());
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
    // The plant ends when the test has seen what it needs; its owner with it.
    signal(plant.pid(), 15);
    check(&plant.finish(START_LIMIT), "plant");
    check(&owner.finish(START_LIMIT), "owner");
    err
}

/// Run folder `run` copied to `to` as a realtime run: its records, under a
/// header that says realtime. A plant takes a delay profile from a realtime
/// run only, and the records of a lockstep run with `--delay-steps N` are
/// those of a realtime run in which every command acted N steps after its
/// sample.
pub fn as_realtime_run(run: &std::path::Path, to: &std::path::Path) {
    use qrm_bridge::flight_log::{FlightLog, FlightLogReader, StepSink, FILE_NAME};
    std::fs::create_dir_all(to).unwrap();
    for f in ["scenario.toml", "rover.toml"] {
        std::fs::copy(run.join(f), to.join(f)).unwrap();
    }
    let log = FlightLogReader::open(&run.join(FILE_NAME)).unwrap();
    let mut header = log.header().clone();
    assert_eq!(header.run.mode, qrm_bridge::step_loop::Mode::Lockstep);
    header.run.mode = qrm_bridge::step_loop::Mode::Realtime;
    let mut out = FlightLog::create(&to.join(FILE_NAME), &header, log.len()).unwrap();
    for c in log.changes() {
        out.note_change(&c);
    }
    for r in log.records() {
        out.begin(&r);
        out.commit(r.compute_ns);
    }
    assert_eq!(out.finish().unwrap(), log.len());
}

/// The shared-memory files of an iceoryx2 prefix of a test's own
/// (`/dev/shm/<prefix>*`), removed when the test ends, well or not:
/// iceoryx2 keeps some (its node management file) after its last process.
pub struct ShmPrefix(pub String);

impl Drop for ShmPrefix {
    fn drop(&mut self) {
        let Ok(entries) = std::fs::read_dir("/dev/shm") else {
            return;
        };
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&self.0) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}
