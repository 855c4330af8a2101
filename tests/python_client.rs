//! The Python client (clients/python) on both of its backends: the native
//! module (the Rust client through PyO3, `pip install ./clients/python`) and
//! the pure-Python one on the PyPI iceoryx2 package, pinned at 0.10.0, used
//! from the source folder as a machine without a Rust toolchain would. Its
//! ctypes twins match the Rust layout, and its skyhook controller drives the
//! plant in lockstep (bit for bit against the internal skyhook) and in realtime.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Duration;

use common::{check, instance, scratch, Proc, QRM};

/// The venv's python, with iceoryx2==0.10.0, numpy and this repository's
/// `qrm_client` package: $QRM_PYTHON (`.ci/run` makes the venv before the
/// tests), else target/qrm-py-venv if it was made as `.ci/run` makes it;
/// `None` without either (the tests say so and skip).
fn python() -> Option<&'static PathBuf> {
    static PY: OnceLock<Option<PathBuf>> = OnceLock::new();
    PY.get_or_init(|| {
        if let Some(p) = std::env::var_os("QRM_PYTHON") {
            let p = PathBuf::from(p);
            // Named on purpose (CI): one that cannot run the client is an
            // error of the set-up, not a test to skip.
            assert!(
                has_client(&p),
                "QRM_PYTHON={} cannot import iceoryx2, numpy and qrm_client._native",
                p.display()
            );
            return Some(p);
        }
        let target = Path::new(QRM).parent().unwrap().parent().unwrap();
        let py = target.join("qrm-py-venv/bin/python");
        has_client(&py).then_some(py)
    })
    .as_ref()
}

/// `py` runs and imports every module the tests use (from a folder that
/// holds no `qrm_client`, so the installed package is the one found).
fn has_client(py: &Path) -> bool {
    py.exists()
        && Command::new(py)
            .args(["-c", "import iceoryx2, numpy, qrm_client._native"])
            .current_dir(std::env::temp_dir())
            .output()
            .is_ok_and(|o| o.status.success())
}

/// False (after saying so) where there is no python to run `test` with.
fn have_python(test: &str) -> bool {
    let there = python().is_some();
    if !there {
        common::skip(
            &format!("python_client::{test}"),
            "no python with qrm_client: set QRM_PYTHON, or make target/qrm-py-venv \
             (python3 -m venv target/qrm-py-venv; pip install iceoryx2==0.10.0 numpy mcap; \
             pip install ./clients/python; .ci/run puts the test build's module there instead)",
        );
    }
    there
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Which `qrm_client` a Python process imports.
#[derive(Debug, Clone, Copy)]
enum Backend {
    /// The installed package, native module required.
    Native,
    /// The source folder on PYTHONPATH, no native module there: the
    /// pure-Python backend, as without a Rust toolchain.
    PureFromSource,
}

/// `python ARGS` in clients/python, importing `backend`.
fn py(backend: Backend) -> Command {
    let mut c = Command::new(python().expect("checked by have_python"));
    c.current_dir(client_dir());
    match backend {
        Backend::Native => c.env("QRM_CLIENT_BACKEND", "native"),
        Backend::PureFromSource => c
            .env_remove("QRM_CLIENT_BACKEND")
            .env("PYTHONPATH", client_dir().join("python")),
    };
    c
}

fn client_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/python")
}

#[test]
fn the_ctypes_twins_have_the_rust_layout() {
    if !have_python("the_ctypes_twins_have_the_rust_layout") {
        return;
    }
    use qrm_protocol::wire::{DamperCommand, RoadCommand, SensorSample};
    use std::mem::{offset_of, size_of};
    let script = "import qrm_client as q\n\
                  assert q.BACKEND == 'pure', q.BACKEND\n\
                  for c in (q.SensorSampleV2, q.RoadCommandV2, q.DamperCommandV2):\n\
                  \x20   print(c.type_name(), __import__('ctypes').sizeof(c), ' '.join(f'{n}={getattr(c, n).offset}' for n, _ in c._fields_))\n";
    let out = py(Backend::PureFromSource)
        .args(["-c", script])
        .output()
        .unwrap();
    let text = check(&out, "python layout");
    let expect = [
        format!(
            "qrm::SensorSampleV2 {} version=0 flags=4 step={} sim_time_ns={} publish_time_ns={} dt_ns={} z_m={}",
            size_of::<SensorSample>(),
            offset_of!(SensorSample, step),
            offset_of!(SensorSample, sim_time_ns),
            offset_of!(SensorSample, publish_time_ns),
            offset_of!(SensorSample, dt_ns),
            offset_of!(SensorSample, z_m)
        ),
        format!(
            "qrm::RoadCommandV2 {} version=0 flags=4 seq={} answers_step={} sim_time_ns={} sent_time_ns={} u_m={} u_dot_m_s={}",
            size_of::<RoadCommand>(),
            offset_of!(RoadCommand, seq),
            offset_of!(RoadCommand, answers_step),
            offset_of!(RoadCommand, sim_time_ns),
            offset_of!(RoadCommand, sent_time_ns),
            offset_of!(RoadCommand, u_m),
            offset_of!(RoadCommand, u_dot_m_s)
        ),
        format!(
            "qrm::DamperCommandV2 {} version=0 flags=4 seq={} answers_step={} sent_time_ns={} t_a_nm={}",
            size_of::<DamperCommand>(),
            offset_of!(DamperCommand, seq),
            offset_of!(DamperCommand, answers_step),
            offset_of!(DamperCommand, sent_time_ns),
            offset_of!(DamperCommand, t_a_nm)
        ),
    ];
    for e in expect {
        assert!(
            text.lines().any(|l| l.starts_with(&e)),
            "expected `{e}` in:\n{text}"
        );
    }
    let tail = format!(
        "t_a_nm={} road_seq={} damper_seq={} overruns={}",
        offset_of!(SensorSample, t_a_nm),
        offset_of!(SensorSample, road_seq),
        offset_of!(SensorSample, damper_seq),
        offset_of!(SensorSample, overruns)
    );
    assert!(text.contains(&tail), "{text}");
    // The native module's samples have the twins' fields, in wire order.
    let out = py(Backend::Native)
        .args([
            "-c",
            "import qrm_client as q, qrm_client._native as n\n\
             assert q.BACKEND == 'native', q.BACKEND\n\
             assert list(n.SAMPLE_FIELDS) == [f for f, _ in q.SensorSampleV2._fields_], n.SAMPLE_FIELDS\n\
             assert n.SAMPLE_BYTES == 208 and n.PROTOCOL_VERSION == q.PROTOCOL_VERSION\n\
             assert all(hasattr(n.Sample, f) for f in n.SAMPLE_FIELDS)\n",
        ])
        .output()
        .unwrap();
    check(&out, "native fields");
}

#[test]
fn the_native_python_skyhook_drives_a_lockstep_plant_bit_for_bit() {
    if !have_python("the_native_python_skyhook_drives_a_lockstep_plant_bit_for_bit") {
        return;
    }
    let mut c = py(Backend::Native);
    c.arg("skyhook.py");
    common::external_skyhook_matches_offline("pylock-native", &mut c);
}

#[test]
fn the_pure_python_skyhook_drives_a_lockstep_plant_bit_for_bit() {
    if !have_python("the_pure_python_skyhook_drives_a_lockstep_plant_bit_for_bit") {
        return;
    }
    let mut c = py(Backend::PureFromSource);
    c.arg("skyhook.py");
    common::external_skyhook_matches_offline("pylock-pure", &mut c);
}

/// skyhook.py as it is, its client waiting on the plant's `tick` event
/// (`wait="event"`): beside a realtime plant it sleeps between samples
/// rather than taking a core from the plant.
const EVENT_SKYHOOK: &str = "import functools, runpy, sys\n\
import qrm_client\n\
qrm_client.PlantClient = functools.partial(qrm_client.PlantClient, wait='event')\n\
sys.argv = ['skyhook.py'] + sys.argv[1:]\n\
runpy.run_path('skyhook.py', run_name='__main__')\n";

#[test]
fn the_python_skyhook_in_realtime_is_the_skyhook_delayed_one_step_until_a_late_command() {
    if !have_python(
        "the_python_skyhook_in_realtime_is_the_skyhook_delayed_one_step_until_a_late_command",
    ) {
        return;
    }
    use qrm_bridge::flight_log::{record_bits, FlightLogReader, FILE_NAME};
    let dir = scratch("py-realtime");
    let inst = instance("pyrt");
    let record = dir.join("run");
    // The plant waits for the controller's publisher before its first step.
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--damper",
        "external",
        "--connect-timeout-s",
        "60",
        "--record",
        record.to_str().unwrap(),
        "--mode",
        "realtime",
        "--rate-hz",
        "1000",
        "--duration-s",
        "2",
    ]);
    let out = py(Backend::Native)
        .args(["-c", EVENT_SKYHOOK, &inst])
        .output()
        .unwrap();
    let text = check(&out, "skyhook.py");
    assert!(text.contains("step cost p50"), "{text}");
    let v: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(120)), "plant")).unwrap();
    assert_eq!(v["end"]["reason"], "completed", "{v}");
    assert_eq!(v["steps"], 2000);
    // However many commands came in time, the summary and the log agree.
    let log: Vec<_> = FlightLogReader::open(&record.join(FILE_NAME))
        .unwrap()
        .records()
        .collect();
    assert_eq!(log.len(), 2000);
    let with = |bit: u32| log.iter().filter(|r| r.bits & bit != 0).count() as u64;
    let counts = &v["counts"];
    let applied = counts["damper_commands"].as_u64().unwrap();
    assert_eq!(applied, with(record_bits::DAMPER_FRESH), "{counts}");
    let damper = &counts["damper"];
    assert_eq!(
        damper["fallback_steps"].as_u64().unwrap(),
        with(record_bits::DAMPER_FALLBACK)
    );
    let still_out = log.last().unwrap().bits & record_bits::DAMPER_FALLBACK != 0;
    assert_eq!(
        damper["timeouts"].as_u64().unwrap(),
        damper["recoveries"].as_u64().unwrap() + u64::from(still_out),
        "{damper}"
    );
    let age = &v["histograms"]["command_age_damper_steps"];
    assert_eq!(age["count"].as_u64(), Some(applied), "{age}");
    for csv in ["trajectory.csv", "commands.csv"] {
        let rows = std::fs::read_to_string(record.join(csv))
            .unwrap()
            .lines()
            .count();
        assert_eq!(rows, 2001, "{csv}: a header and a row per step");
    }
    // Up to the first step whose command was not the answer to the sample
    // before it, the run is the internal skyhook delayed one step, bit for
    // bit (however early that step came).
    let offline = dir.join("offline.csv");
    check(
        &common::qrm(&[
            "simulate",
            "--scenario",
            "config/scenarios/demo.toml",
            "--duration-s",
            "2",
            "--delay-steps",
            "1",
            "--out",
            offline.to_str().unwrap(),
        ]),
        "simulate",
    );
    let first_late = log
        .iter()
        .skip(1)
        .find(|r| r.bits & record_bits::DAMPER_FRESH == 0 || r.damper_answers_step + 1 != r.step)
        .map_or(log.len(), |r| r.step as usize);
    let rt = std::fs::read_to_string(record.join("trajectory.csv")).unwrap();
    let sim = std::fs::read_to_string(&offline).unwrap();
    eprintln!("python skyhook in realtime: {first_late} steps before the first late command");
    // Line 1 + k is step k: its state is x_k, its torque the one over step k.
    let agree = 1 + first_late;
    let (rt, sim): (Vec<&str>, Vec<&str>) = (rt.lines().collect(), sim.lines().collect());
    assert_eq!(
        rt[..agree],
        sim[..agree],
        "the {first_late} steps before the first late command"
    );
}

#[test]
fn the_native_python_recorder_yields_numpy_batches_of_every_sample() {
    if !have_python("the_native_python_recorder_yields_numpy_batches_of_every_sample") {
        return;
    }
    recorder_yields_every_sample(Backend::Native, "pyrec-native");
}

#[test]
fn the_pure_python_recorder_yields_numpy_batches_of_every_sample() {
    if !have_python("the_pure_python_recorder_yields_numpy_batches_of_every_sample") {
        return;
    }
    recorder_yields_every_sample(Backend::PureFromSource, "pyrec-pure");
}

/// A recorder of `batch`-sample batches on `inst`: each sample's step,
/// z and beta (and its batch's length) into the file `argv[2]`, `reading
/// STEP` on stderr after the first batch, and at the end `missed N` (the
/// client's count) on stdout. With `pause`, it stops after the first batch
/// until a line comes on stdin.
fn recorder_script(batch: usize, pause: bool) -> String {
    format!(
        "import sys\n\
         from qrm_client import PlantClient\n\
         c = PlantClient(sys.argv[1], 'qrm-py-recorder', wait='event')\n\
         out = open(sys.argv[2], 'w')\n\
         for i, a in enumerate(c.samples(batch={batch})):\n\
         \x20   assert a.dtype.itemsize == 208 and len(a) <= {batch}\n\
         \x20   for r in a:\n\
         \x20       out.write(f\"{{int(r['step'])}} {{float(r['z_m'])!r}} {{float(r['beta_rad'])!r}} {{len(a)}}\\n\")\n\
         \x20   out.flush()\n\
         \x20   if i == 0:\n\
         \x20       print('reading', int(a['step'][-1]), file=sys.stderr, flush=True)\n\
         \x20       if {pause}:\n\
         \x20           sys.stdin.readline()\n\
         out.close()\n\
         print('missed', c.recorder_missed)\n",
        pause = if pause { "True" } else { "False" }
    )
}

/// What a recorder wrote: (step, z, beta, batch length) per sample.
fn recorded(path: &Path) -> Vec<(u64, f64, f64, usize)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(' ').collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect()
}

/// Steps lost between the samples recorded.
fn gaps(rows: &[(u64, f64, f64, usize)]) -> u64 {
    rows.windows(2).map(|w| w[1].0 - w[0].0 - 1).sum()
}

/// The `missed N` a recorder printed.
fn missed(out: &std::process::Output) -> u64 {
    let text = check(out, "recorder");
    text.trim()
        .strip_prefix("missed ")
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no `missed N` in {text}"))
}

fn recorder_yields_every_sample(backend: Backend, test: &str) {
    let dir = scratch(test);
    let inst = instance(test);
    let record = dir.join("run");
    let rec = record.to_str().unwrap();
    // Stopped by a signal once the recorder has read a few batches.
    let plant = common::demo_plant(&["--instance", &inst, "--record", rec, "--duration-s", "60"]);
    let file = dir.join("recorded.txt");
    let mut cmd = py(backend);
    cmd.args([
        "-c",
        &recorder_script(250, false),
        &inst,
        file.to_str().unwrap(),
    ]);
    let mut recorder = Proc::start("recorder", &mut cmd);
    let said = recorder.wait_stderr("reading ", common::START_LIMIT);
    let first: u64 = said
        .split("reading ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no step after `reading`: {said}"));
    // Four batches more from the plant, whatever the recorder makes of them.
    common::wait_steps(&inst, first + 1000);
    common::signal(plant.pid(), 15);
    let v: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(60)), "plant")).unwrap();
    let missed = missed(&recorder.finish(Duration::from_secs(60)));
    let rows = recorded(&file);
    // The plant's last sample (its final state, flagged FINAL) ends the recording.
    let last_step = v["steps"].as_u64().unwrap();
    assert_eq!(rows.last().unwrap().0, last_step);
    // Every sample from the first one seen to the last, or each one lost
    // counted: a recorder starved of the CPU past its buffer loses some.
    assert_eq!(gaps(&rows), missed, "gaps in step and recorder_missed");
    assert_eq!(rows.len() as u64 + missed, last_step - rows[0].0 + 1);
    let last_batch = rows.last().unwrap().3;
    assert!(
        rows[..rows.len() - last_batch].iter().all(|r| r.3 == 250),
        "every batch but the last is full"
    );
    // And each is the recorded state at its step, bit for bit.
    let csv = std::fs::read_to_string(record.join("trajectory.csv")).unwrap();
    let traj: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(traj.len() as u64, last_step);
    for (step, z, beta, _) in &rows[..rows.len() - 1] {
        let row = &traj[*step as usize];
        assert_eq!((row[1], row[2]), (*z, *beta), "step {step}");
    }
}

/// A recorder that stops reading for longer than its buffer holds loses
/// samples, and says how many: the gaps in `step` and `recorder_missed` agree.
#[test]
fn a_python_recorder_that_falls_behind_counts_what_it_missed() {
    if !have_python("a_python_recorder_that_falls_behind_counts_what_it_missed") {
        return;
    }
    for (backend, test) in [
        (Backend::Native, "pyrec-behind-native"),
        (Backend::PureFromSource, "pyrec-behind-pure"),
    ] {
        let dir = scratch(test);
        let inst = instance(test);
        // Stopped by a signal once the recorder has read again.
        let plant = common::demo_plant(&["--instance", &inst, "--duration-s", "60"]);
        let file = dir.join("recorded.txt");
        let mut cmd = py(backend);
        cmd.args([
            "-c",
            &recorder_script(100, true),
            &inst,
            file.to_str().unwrap(),
        ])
        .stdin(std::process::Stdio::piped());
        let mut recorder = Proc::start("recorder", &mut cmd);
        let said = recorder.wait_stderr("reading ", common::START_LIMIT);
        let first: u64 = said
            .split("reading ")
            .nth(1)
            .and_then(|t| t.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no step after `reading`: {said}"));
        // While it waits, the plant publishes 1500 samples past its first
        // batch: more than the recorder's buffer holds (RECORDER_BUFFER, 1024).
        common::wait_steps(&inst, first + 1500);
        let mut stdin = recorder.0.as_mut().unwrap().stdin.take().unwrap();
        std::io::Write::write_all(&mut stdin, b"go on\n").unwrap();
        drop(stdin);
        // It reads again: its next batch is on file before the plant stops.
        common::wait_for("the recorder's second batch", common::START_LIMIT, || {
            let lines = std::fs::read_to_string(&file).map_or(0, |t| t.matches('\n').count());
            (lines > 100).then_some(())
        });
        common::signal(plant.pid(), 15);
        let v: serde_json::Value =
            serde_json::from_str(&check(&plant.finish(Duration::from_secs(60)), "plant")).unwrap();
        let missed = missed(&recorder.finish(Duration::from_secs(60)));
        let rows = recorded(&file);
        let lost = gaps(&rows);
        // Samples first + 1 ..= first + 1499 were out before it read again,
        // and its buffer keeps the newest 1024.
        assert!(lost >= 1499 - 1024, "{backend:?}: {lost} samples lost");
        assert_eq!(lost, missed, "{backend:?}: gaps and recorder_missed");
        assert_eq!(
            rows.last().unwrap().0,
            v["steps"].as_u64().unwrap(),
            "{backend:?}: the last sample"
        );
    }
}

#[test]
fn a_second_python_controller_is_told_the_owner() {
    if !have_python("a_second_python_controller_is_told_the_owner") {
        return;
    }
    for (backend, test) in [
        (Backend::Native, "py-second-native"),
        (Backend::PureFromSource, "py-second-pure"),
    ] {
        let mut c = py(backend);
        c.arg(client_dir().join("skyhook.py"));
        let err = common::a_second_controller_is_told_the_owner(test, &mut c);
        assert!(err.contains("NotOwner"), "{backend:?}: {err}");
    }
}

#[test]
fn the_backend_choice_is_checked() {
    if !have_python("the_backend_choice_is_checked") {
        return;
    }
    let out = py(Backend::PureFromSource)
        .env("QRM_CLIENT_BACKEND", "native")
        .args(["-c", "import qrm_client"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("QRM_CLIENT_BACKEND=native") && err.contains("pip install ./clients/python"),
        "{err}"
    );
    let out = py(Backend::Native)
        .env("QRM_CLIENT_BACKEND", "fast")
        .args(["-c", "import qrm_client"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("QRM_CLIENT_BACKEND='fast' is not allowed"),
        "{err}"
    );
}

#[test]
fn the_native_module_refuses_bad_arguments_by_name() {
    if !have_python("the_native_module_refuses_bad_arguments_by_name") {
        return;
    }
    let inst = instance("py-bad-args");
    // Stopped by a signal once the client reads on to the plant's last sample.
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--mode",
        "realtime",
    ]);
    let script = "import sys, qrm_client as q\n\
                  def refused(f, *words):\n\
                  \x20   try:\n\
                  \x20       f()\n\
                  \x20   except (ValueError, RuntimeError) as e:\n\
                  \x20       assert all(w in str(e) for w in words), str(e)\n\
                  \x20       return\n\
                  \x20   raise AssertionError(f'{words} accepted')\n\
                  refused(lambda: q.PlantClient(sys.argv[1], wait='fast'), 'wait', 'poll, event, hybrid')\n\
                  refused(lambda: q.PlantClient(sys.argv[1], connect_timeout_s=float('nan')), 'connect_timeout_s')\n\
                  try:\n\
                  \x20   q.PlantClient('nobody-' + sys.argv[1], connect_timeout_s=0.2)\n\
                  \x20   raise AssertionError('no NoPlant')\n\
                  except q.NoPlant as e:\n\
                  \x20   assert 'nobody-' in str(e)\n\
                  c = q.PlantClient(sys.argv[1], damper=False, wait='event')\n\
                  refused(lambda: c.send(torque_nm=1.0), 'no sample to answer yet')\n\
                  refused(lambda: c.next_sample(timeout_s=-1), 'timeout_s = -1', '> 0')\n\
                  refused(lambda: c.samples(batch=-3), 'batch = -3', '>= 1')\n\
                  s = c.next_sample()\n\
                  refused(lambda: c.reaction_ns(1.5), 'q = 1.5')\n\
                  b = bytes(s)\n\
                  assert len(b) == 208 and int.from_bytes(b[8:16], 'little') == s.step\n\
                  print('reading to the end', file=sys.stderr, flush=True)\n\
                  for s in c.samples():\n\
                  \x20   pass\n\
                  assert s.flags & q.FINAL\n\
                  try:\n\
                  \x20   c.next_sample(timeout_s=0.3)\n\
                  \x20   raise AssertionError('no Timeout')\n\
                  except q.Timeout as e:\n\
                  \x20   assert 'no new sample' in str(e)\n\
                  print('ok')\n";
    let mut cmd = py(Backend::Native);
    cmd.args(["-c", script, &inst]);
    let mut client = Proc::start("client", &mut cmd);
    client.wait_stderr("reading to the end", common::START_LIMIT);
    common::signal(plant.pid(), 15);
    let out = client.finish(Duration::from_secs(60));
    assert!(check(&out, "native arguments").contains("ok"));
    check(&plant.finish(Duration::from_secs(60)), "plant");
}

/// The state letter of process `pid` (`R`, `S`, ...), from /proc.
fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command's closing parenthesis: " S ..."
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

#[test]
fn a_waiting_native_client_obeys_ctrl_c() {
    if !have_python("a_waiting_native_client_obeys_ctrl_c") {
        return;
    }
    // A lockstep plant waiting for an answer that never comes: the client
    // waits for the next sample in Rust, with the GIL released, asleep on
    // the plant's event, for up to an hour: only the signal ends it.
    let inst = instance("py-sigint");
    // The plant stays while the test needs it, whatever the machine's speed.
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--lockstep-timeout-ms",
        "3600000",
        "--connect-timeout-s",
        "3600",
    ]);
    let script = "import sys, time, qrm_client as q\n\
                  c = q.PlantClient(sys.argv[1], wait='event')\n\
                  c.next_sample()\n\
                  t0 = time.monotonic()\n\
                  try:\n\
                  \x20   print('waiting', file=sys.stderr, flush=True)\n\
                  \x20   while True:\n\
                  \x20       c.next_sample(timeout_s=3600)\n\
                  except KeyboardInterrupt:\n\
                  \x20   print(f'interrupted after {time.monotonic() - t0:.3f} s', flush=True)\n";
    let mut cmd = py(Backend::Native);
    cmd.args(["-c", script, &inst]);
    // Python leaves SIGINT ignored when it starts with it ignored, as
    // everything started in the background of a non-interactive shell does
    // (a CI runner, `nohup`, `cmd &`): the client gets the default a
    // terminal gives it, so the test sees the client, not how it was started.
    // SAFETY: signal() is async-signal-safe; nothing else runs in the child.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    let mut client = Proc::start("client", &mut cmd);
    client.wait_stderr("waiting", common::START_LIMIT);
    // Asleep: in the wait, not on its way to it.
    let pid = client.pid();
    common::wait_for(
        "the client asleep in next_sample",
        common::START_LIMIT,
        || (process_state(pid) == Some('S')).then_some(()),
    );
    common::signal(pid, libc::SIGINT);
    // A signal check every 50 ms ends the wait; the hang guard is far
    // short of the hour the wait would last without it.
    let out = client.finish(Duration::from_secs(60));
    let said = check(&out, "client");
    assert!(said.contains("interrupted after"), "{said}");
    common::signal(plant.pid(), 15);
    let _ = plant.finish(Duration::from_secs(60));
}

#[test]
fn bench_throughput_measures_the_rust_and_python_controllers() {
    if !have_python("bench_throughput_measures_the_rust_and_python_controllers") {
        return;
    }
    let out = Command::new(QRM)
        .args([
            "bench",
            "throughput",
            // The output's shape is judged, not its figures: one round does.
            "--rounds",
            "1",
            "--duration-s",
            "2",
            "--json",
            "--python-realtime-hz",
            "1000",
            "--python-realtime-s",
            "1",
            "--python",
        ])
        .arg(python().expect("checked by have_python"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&check(&out, "bench throughput")).unwrap();
    assert!(v["rust_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["python_native_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["python_pure_steps_per_s"].as_f64().unwrap() > 0.0);
    let rt = &v["python_realtime"];
    assert_eq!(rt["steps"], 1000, "{rt}");
    // How many answers came in time is the bench's figure, not a verdict;
    // the steps it counts at age 1 and those it blames on the plant are apart.
    let age_one = rt["age_one_steps"].as_u64().unwrap();
    let missed_late = rt["missed_with_the_plant_late"].as_u64().unwrap();
    assert!(age_one + missed_late <= 1000, "{rt}");
    assert!(rt["round_trip_p99_ns"].as_f64().unwrap() >= rt["round_trip_p50_ns"].as_f64().unwrap());
    let (p50, p99) = (
        rt["step_cost_p50_ns"].as_u64().unwrap(),
        rt["step_cost_p99_ns"].as_u64().unwrap(),
    );
    assert!(p50 > 0 && p99 >= p50, "{rt}");
    let floor = rt["lone_spinner_stalled_period_share"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&floor), "{rt}");
}

#[test]
fn a_python_controller_tunes_a_lockstep_plant_as_a_schedule_would() {
    if !have_python("a_python_controller_tunes_a_lockstep_plant_as_a_schedule_would") {
        return;
    }
    let dir = scratch("py-tune");
    // The demo with the same change scheduled at step 1000, run offline.
    let demo = std::fs::read_to_string(repo().join("config/scenarios/demo.toml")).unwrap();
    let scheduled = dir.join("tuned.toml");
    std::fs::write(
        &scheduled,
        format!("{demo}\n[[tune]]\nat_s = 1.0\nd_s_nm_s_rad = 1100.0\n"),
    )
    .unwrap();
    let offline = dir.join("offline.csv");
    check(
        &common::qrm(&[
            "simulate",
            "--scenario",
            scheduled.to_str().unwrap(),
            "--out",
            offline.to_str().unwrap(),
        ]),
        "simulate",
    );
    let inst = instance("pytune");
    let record = dir.join("run");
    let plant = common::lockstep_damper_plant("config/scenarios/demo.toml", &inst, &record);
    let out = py(Backend::Native)
        .args(["tuned_skyhook.py", &inst, "1000", "d_s", "1100"])
        .output()
        .unwrap();
    let said = check(&out, "tuned_skyhook.py");
    assert!(
        said.contains("d_s_nm_s_rad = 1100 N m s/rad from step 1000"),
        "{said}"
    );
    check(&plant.finish(Duration::from_secs(60)), "plant");
    assert!(
        std::fs::read(offline).unwrap() == std::fs::read(record.join("trajectory.csv")).unwrap()
    );
    // A refusal is an exception with the plant's reason.
    let script = "import qrm_client as q\n\
                  try:\n    q.Tuner('no-plant-here', timeout_s=0.2)\nexcept q.NoPlant as e:\n    print('no plant:', e)\n";
    let text = check(
        &py(Backend::Native).args(["-c", script]).output().unwrap(),
        "python",
    );
    assert!(text.contains("no plant: TuneError::NoPlant"), "{text}");
}

#[test]
fn both_python_backends_tune_a_running_plant_and_raise_refusals() {
    if !have_python("both_python_backends_tune_a_running_plant_and_raise_refusals") {
        return;
    }
    let dir = scratch("py-tuner");
    let inst = instance("pytuner");
    // A lockstep plant answered by `qrm control passive`, asleep on the
    // plant's event, until signalled: it serves a request after the step it
    // came in, whatever the load (a realtime plant behind its deadlines
    // serves none until it has caught up).
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--duration-s",
        "600",
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
    let control = Proc::spawn(
        "control",
        &["control", "passive", "--instance", &inst, "--wait", "event"],
    );
    common::wait_owner(&inst, common::Owned::Damper, control.pid());
    let script = "import sys, qrm_client as q\n\
                  t = q.Tuner(sys.argv[1], timeout_s=10.0)\n\
                  print(q.BACKEND, 'before', t.get('c_s')['value'])\n\
                  r = t.set(sys.argv[2], float(sys.argv[3]))\n\
                  print(q.BACKEND, 'set', r['name'], r['value'], r['previous'], r['step'] > 0)\n\
                  print(q.BACKEND, 'listed', len(t.list()))\n\
                  try:\n    t.set('m_c_kg', 100.0)\nexcept q.Refused as e:\n    print(q.BACKEND, 'refused', e)\n";
    for (backend, name, value) in [
        (Backend::Native, "c_s", "12000"),
        (Backend::PureFromSource, "c_s_nm_rad", "13000"),
    ] {
        let out = py(backend)
            .args(["-c", script, &inst, name, value])
            .output()
            .unwrap();
        let text = check(&out, "python tuner");
        let b = if matches!(backend, Backend::Native) {
            "native"
        } else {
            "pure"
        };
        assert!(
            text.contains(&format!("{b} set c_s_nm_rad {value}.0")),
            "{text}"
        );
        assert!(text.contains(&format!("{b} listed 20")), "{text}");
        assert!(
            text.contains(&format!("{b} refused Refusal::NotTunable")),
            "{text}"
        );
    }
    common::signal(plant.pid(), 15);
    check(&plant.finish(Duration::from_secs(60)), "plant");
    check(&control.finish(Duration::from_secs(60)), "control");
    let tuning = std::fs::read_to_string(dir.join("run/tuning.csv")).unwrap();
    assert!(
        tuning.contains(",c_s_nm_rad,12000.0,10000.0,request"),
        "{tuning}"
    );
    assert!(
        tuning.contains(",c_s_nm_rad,13000.0,12000.0,request"),
        "{tuning}"
    );
}
