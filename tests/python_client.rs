//! The Python client (clients/python) on the PyPI iceoryx2 package, pinned
//! at 0.10.0 in a venv: its ctypes twins match the Rust layout, and its
//! skyhook controller drives the plant in lockstep (bit for bit against the
//! internal skyhook) and in realtime.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Duration;

use common::{check, instance, scratch, Proc, QRM};

/// The venv's python: $QRM_PYTHON, or target/qrm-py-venv made on first use
/// (`.ci/run` makes it before the tests).
fn python() -> &'static PathBuf {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        if let Ok(p) = std::env::var("QRM_PYTHON") {
            return PathBuf::from(p);
        }
        let venv = Path::new(QRM)
            .parent()
            .unwrap()
            .parent()
            .unwrap()
            .join("qrm-py-venv");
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
        let probe = Command::new(&py)
            .args(["-c", "import iceoryx2, numpy"])
            .status()
            .unwrap();
        if !probe.success() {
            let ok = Command::new(&py)
                .args(["-m", "pip", "install", "-q", "iceoryx2==0.10.0", "numpy"])
                .status()
                .unwrap()
                .success();
            assert!(ok, "pip install iceoryx2==0.10.0 numpy failed");
        }
        py
    })
}

fn client_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/python")
}

#[test]
fn the_ctypes_twins_have_the_rust_layout() {
    use qrm_bridge::wire::{DamperCommand, RoadCommand, SensorSample};
    use std::mem::{offset_of, size_of};
    let script = "import qrm_client as q\n\
                  for c in (q.SensorSampleV2, q.RoadCommandV2, q.DamperCommandV2):\n\
                  \x20   print(c.type_name(), __import__('ctypes').sizeof(c), ' '.join(f'{n}={getattr(c, n).offset}' for n, _ in c._fields_))\n";
    let out = Command::new(python())
        .args(["-c", script])
        .current_dir(client_dir())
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
    let out = Command::new(python())
        .arg("skyhook.py")
        .arg(&inst)
        .current_dir(client_dir())
        .output()
        .unwrap();
    check(&out, "skyhook.py");
    serde_json::from_str(&check(&plant.finish(Duration::from_secs(120)), "plant")).unwrap()
}

#[test]
fn the_python_skyhook_drives_a_lockstep_plant_bit_for_bit() {
    let mut py = Command::new(python());
    py.arg("skyhook.py").current_dir(client_dir());
    common::external_skyhook_matches_offline("pylock", &mut py);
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
fn the_python_recorder_yields_numpy_batches_of_every_sample() {
    let dir = scratch("py-recorder");
    let inst = instance("pyrec");
    let record = dir.join("run");
    let rec = record.to_str().unwrap();
    let plant = common::demo_plant(&["--instance", &inst, "--record", rec, "--duration-s", "2"]);
    let script = "import sys\n\
                  from qrm_client import PlantClient\n\
                  c = PlantClient(sys.argv[1], 'qrm-py-recorder')\n\
                  for a in c.samples(batch=250):\n\
                  \x20   assert a.dtype.itemsize == 208 and len(a) <= 250\n\
                  \x20   for r in a:\n\
                  \x20       print(int(r['step']), repr(float(r['z_m'])), repr(float(r['beta_rad'])), len(a))\n";
    let out = Command::new(python())
        .args(["-c", script, &inst])
        .current_dir(client_dir())
        .output()
        .unwrap();
    let text = check(&out, "recorder");
    check(&plant.finish(Duration::from_secs(20)), "plant");
    let rows: Vec<(u64, f64, f64, usize)> = text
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

#[test]
fn a_second_python_controller_is_told_the_owner() {
    let mut c = Command::new(python());
    c.arg(client_dir().join("skyhook.py"));
    let err = common::a_second_controller_is_told_the_owner("py-second", &mut c);
    assert!(err.contains("NotOwner"), "{err}");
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
    assert!(v["python_steps_per_s"].as_f64().unwrap() > 0.0);
    let rt = &v["python_realtime"];
    assert_eq!(rt["steps"], 1000, "{rt}");
    let age_one = rt["age_one_steps"].as_u64().unwrap();
    assert!(age_one > 0 && age_one <= 1000, "{rt}");
    assert!(rt["round_trip_p99_ns"].as_f64().unwrap() >= rt["round_trip_p50_ns"].as_f64().unwrap());
}
