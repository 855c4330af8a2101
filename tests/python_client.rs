//! The Python client (clients/python) on both of its backends: the native
//! module (the Rust client through PyO3, `pip install ./clients/python`) and
//! the pure-Python one on the PyPI iceoryx2 package, pinned at 0.10.0, used
//! from the source folder as a machine without a Rust toolchain would. Its
//! ctypes twins match the Rust layout, and its skyhook controller drives the
//! plant in lockstep (bit for bit against the internal skyhook) and in realtime.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Duration;

use common::{check, instance, scratch, Proc, QRM};

/// The venv's python: $QRM_PYTHON, or target/qrm-py-venv made on first use,
/// with iceoryx2==0.10.0, numpy and this repository's `qrm_client` package
/// (`.ci/run` makes it before the tests; here the package is built into a
/// target folder of its own, so as not to wait on this test run's cargo).
fn python() -> &'static PathBuf {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        if let Ok(p) = std::env::var("QRM_PYTHON") {
            return PathBuf::from(p);
        }
        let target = Path::new(QRM).parent().unwrap().parent().unwrap();
        let venv = target.join("qrm-py-venv");
        let py = venv.join("bin/python");
        if !py.exists() {
            let ok = Command::new("python3")
                .arg("-m")
                .arg("venv")
                .arg(&venv)
                .status()
                .unwrap()
                .success();
            assert!(ok, "python3 -m venv failed");
        }
        let has = |module: &str| {
            Command::new(&py)
                .args(["-c", &format!("import {module}")])
                .current_dir(target)
                .status()
                .unwrap()
                .success()
        };
        if !has("iceoryx2, numpy") {
            let ok = Command::new(&py)
                .args(["-m", "pip", "install", "-q", "iceoryx2==0.10.0", "numpy"])
                .status()
                .unwrap()
                .success();
            assert!(ok, "pip install iceoryx2==0.10.0 numpy failed");
        }
        if !has("qrm_client._native") {
            eprintln!("building the qrm_client package into {}", venv.display());
            let ok = Command::new(&py)
                .args(["-m", "pip", "install", "-q"])
                .arg(repo().join("clients/python"))
                .env("CARGO_TARGET_DIR", target.join("qrm-py-build"))
                .status()
                .unwrap()
                .success();
            assert!(ok, "pip install ./clients/python failed");
        }
        py
    })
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
    let mut c = Command::new(python());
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
    use qrm_bridge::wire::{DamperCommand, RoadCommand, SensorSample};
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

fn run_python_skyhook(mode: &[&str], test: &str, dir: &Path) -> serde_json::Value {
    let inst = instance(test);
    let record = dir.join("run");
    let mut args = vec![
        "plant",
        "--scenario",
        "config/scenarios/demo.toml",
        "--instance",
        &inst,
        "--damper",
        "external",
        "--record",
        record.to_str().unwrap(),
        "--no-plots",
        "--json",
    ];
    args.extend_from_slice(mode);
    let plant = Proc::spawn("plant", &args);
    let out = py(Backend::Native)
        .arg("skyhook.py")
        .arg(&inst)
        .output()
        .unwrap();
    let text = check(&out, "skyhook.py");
    assert!(text.contains("step cost p50"), "{text}");
    serde_json::from_str(&check(&plant.finish(Duration::from_secs(120)), "plant")).unwrap()
}

#[test]
fn the_native_python_skyhook_drives_a_lockstep_plant_bit_for_bit() {
    let mut c = py(Backend::Native);
    c.arg("skyhook.py");
    common::external_skyhook_matches_offline("pylock-native", &mut c);
}

#[test]
fn the_pure_python_skyhook_drives_a_lockstep_plant_bit_for_bit() {
    let mut c = py(Backend::PureFromSource);
    c.arg("skyhook.py");
    common::external_skyhook_matches_offline("pylock-pure", &mut c);
}

#[test]
fn the_python_skyhook_keeps_up_with_a_realtime_plant() {
    let dir = scratch("py-realtime");
    let v = run_python_skyhook(
        &[
            "--mode",
            "realtime",
            "--rate-hz",
            "1000",
            "--duration-s",
            "2",
        ],
        "pyrt",
        &dir,
    );
    assert_eq!(v["end"]["reason"], "completed");
    assert_eq!(v["steps"], 2000);
    let applied = v["counts"]["damper_commands"].as_u64().unwrap();
    assert!(applied > 1000, "{applied} commands applied");
    assert!(
        v["histograms"]["command_age_damper_steps"]["p50"]
            .as_u64()
            .unwrap()
            >= 1
    );
}

#[test]
fn the_native_python_recorder_yields_numpy_batches_of_every_sample() {
    recorder_yields_every_sample(Backend::Native, "pyrec-native");
}

#[test]
fn the_pure_python_recorder_yields_numpy_batches_of_every_sample() {
    recorder_yields_every_sample(Backend::PureFromSource, "pyrec-pure");
}

fn recorder_yields_every_sample(backend: Backend, test: &str) {
    let dir = scratch(test);
    let inst = instance(test);
    let record = dir.join("run");
    let rec = record.to_str().unwrap();
    let plant = common::demo_plant(&["--instance", &inst, "--record", rec, "--duration-s", "2"]);
    let script = "import sys\n\
                  from qrm_client import PlantClient\n\
                  c = PlantClient(sys.argv[1], 'qrm-py-recorder')\n\
                  for a in c.samples(batch=250):\n\
                  \x20   assert a.dtype.itemsize == 208 and len(a) <= 250\n\
                  \x20   for r in a:\n\
                  \x20       print(int(r['step']), repr(float(r['z_m'])), repr(float(r['beta_rad'])), len(a))\n\
                  print('missed', c.recorder_missed)\n";
    let out = py(backend).args(["-c", script, &inst]).output().unwrap();
    let text = check(&out, "recorder");
    check(&plant.finish(Duration::from_secs(20)), "plant");
    let (samples, missed) = text.trim_end().rsplit_once('\n').unwrap();
    assert_eq!(missed, "missed 0");
    let rows: Vec<(u64, f64, f64, usize)> = samples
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
        .collect();
    assert!(rows.len() > 1000, "{} samples", rows.len());
    let last_batch = rows.last().unwrap().3;
    assert!(
        rows[..rows.len() - last_batch].iter().all(|r| r.3 == 250),
        "every batch but the last is full"
    );
    // Every sample from the first one seen to the plant's last, none skipped.
    for w in rows.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "a gap after step {}", w[0].0);
    }
    assert_eq!(rows.last().unwrap().0, 2000);
    // And each is the recorded state at its step, bit for bit.
    let csv = std::fs::read_to_string(record.join("trajectory.csv")).unwrap();
    let traj: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    for (step, z, beta, _) in &rows[..rows.len() - 1] {
        let row = &traj[*step as usize];
        assert_eq!((row[1], row[2]), (*z, *beta), "step {step}");
    }
}

/// A recorder that stops reading for longer than its buffer holds loses
/// samples, and says how many: the gaps in `step` and `recorder_missed` agree.
#[test]
fn a_python_recorder_that_falls_behind_counts_what_it_missed() {
    for (backend, test) in [
        (Backend::Native, "pyrec-behind-native"),
        (Backend::PureFromSource, "pyrec-behind-pure"),
    ] {
        let inst = instance(test);
        let plant = common::demo_plant(&["--instance", &inst, "--duration-s", "2.5"]);
        // 1.3 s asleep at 1 kHz: more than the 1024 samples the buffer holds.
        let script = "import sys, time\n\
                      from qrm_client import PlantClient\n\
                      c = PlantClient(sys.argv[1], 'qrm-py-recorder')\n\
                      steps = []\n\
                      for i, a in enumerate(c.samples(batch=100)):\n\
                      \x20   steps += [int(s) for s in a['step']]\n\
                      \x20   if i == 0: time.sleep(1.3)\n\
                      gaps = sum(b - a - 1 for a, b in zip(steps, steps[1:]))\n\
                      print(gaps, c.recorder_missed, steps[-1])\n";
        let out = py(backend).args(["-c", script, &inst]).output().unwrap();
        let text = check(&out, "recorder");
        check(&plant.finish(Duration::from_secs(20)), "plant");
        let f: Vec<u64> = text
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        assert!(f[0] > 100, "{backend:?}: {} samples lost", f[0]);
        assert_eq!(f[0], f[1], "{backend:?}: gaps and recorder_missed");
        assert_eq!(f[2], 2500, "{backend:?}: the last sample");
    }
}

#[test]
fn a_second_python_controller_is_told_the_owner() {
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
    let inst = instance("py-bad-args");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "2",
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
                  c = q.PlantClient(sys.argv[1], damper=False)\n\
                  refused(lambda: c.send(torque_nm=1.0), 'no sample to answer yet')\n\
                  refused(lambda: c.next_sample(timeout_s=-1), 'timeout_s = -1', '> 0')\n\
                  refused(lambda: c.samples(batch=-3), 'batch = -3', '>= 1')\n\
                  s = c.next_sample()\n\
                  refused(lambda: c.reaction_ns(1.5), 'q = 1.5')\n\
                  b = bytes(s)\n\
                  assert len(b) == 208 and int.from_bytes(b[8:16], 'little') == s.step\n\
                  for s in c.samples():\n\
                  \x20   pass\n\
                  assert s.flags & q.FINAL\n\
                  try:\n\
                  \x20   c.next_sample(timeout_s=0.3)\n\
                  \x20   raise AssertionError('no Timeout')\n\
                  except q.Timeout as e:\n\
                  \x20   assert 'no new sample' in str(e)\n\
                  print('ok')\n";
    let out = py(Backend::Native)
        .args(["-c", script, &inst])
        .output()
        .unwrap();
    assert!(check(&out, "native arguments").contains("ok"));
    check(&plant.finish(Duration::from_secs(20)), "plant");
}

#[test]
fn a_waiting_native_client_obeys_ctrl_c() {
    // A lockstep plant waiting for an answer that never comes: the client
    // waits for the next sample in Rust, with the GIL released.
    let inst = instance("py-sigint");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
    ]);
    let script = "import sys, time, qrm_client as q\n\
                  c = q.PlantClient(sys.argv[1])\n\
                  c.next_sample()\n\
                  print('waiting', flush=True)\n\
                  t0 = time.monotonic()\n\
                  try:\n\
                  \x20   while True:\n\
                  \x20       c.next_sample(timeout_s=30)\n\
                  except KeyboardInterrupt:\n\
                  \x20   print(f'interrupted after {time.monotonic() - t0:.3f} s', flush=True)\n";
    let mut child = py(Backend::Native)
        .args(["-c", script, &inst])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut stdout, &mut line).unwrap();
    assert_eq!(line.trim(), "waiting");
    std::thread::sleep(Duration::from_millis(700));
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let t0 = std::time::Instant::now();
    let status = child.wait().unwrap();
    let waited = t0.elapsed();
    line.clear();
    std::io::Read::read_to_string(&mut stdout, &mut line).unwrap();
    assert!(status.success(), "{status}: {line}");
    assert!(line.contains("interrupted after"), "{line}");
    // Seen within a signal check (50 ms), far before the 30 s timeout.
    assert!(waited < Duration::from_secs(5), "{waited:?}");
    let _ = plant.finish(Duration::from_secs(20));
}

#[test]
fn bench_throughput_measures_the_rust_and_python_controllers() {
    let out = Command::new(QRM)
        .args([
            "bench",
            "throughput",
            "--duration-s",
            "2",
            "--json",
            "--python-realtime-hz",
            "1000",
            "--python-realtime-s",
            "1",
            "--python",
        ])
        .arg(python())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&check(&out, "bench throughput")).unwrap();
    assert!(v["rust_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["python_native_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["python_pure_steps_per_s"].as_f64().unwrap() > 0.0);
    let rt = &v["python_realtime"];
    assert_eq!(rt["steps"], 1000, "{rt}");
    let age_one = rt["age_one_steps"].as_u64().unwrap();
    assert!(age_one > 0 && age_one <= 1000, "{rt}");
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
    let dir = scratch("py-tuner");
    let inst = instance("pytuner");
    // Long enough for a loaded machine; stopped once both tuners are done.
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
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
    check(&plant.finish(Duration::from_secs(30)), "plant");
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
