//! The plant FMU's cost per doStep (one communication step = one 1 ms
//! internal step, the ISO 8608 class C road as plate inputs from `qrm
//! simulate --inputs sampled`), beside the same steps of the bare
//! `qrm_plant::Simulation` (what `qrm simulate` steps), in one run:
//! - a Rust host calling the FMU's C functions directly (dlopen): set the
//!   three inputs, doStep, get the seven states — the FMU's own overhead per
//!   doStep is this less the bare step;
//! - FMPy's Python loop (FMU2Slave: setReal, doStep, getReal per step).
//!
//! Needs `cargo build --release` first (the FMUs' library beside the
//! release qrm) and a python with FMPy (QRM_PYTHON or target/qrm-py-venv).
//! `cargo bench --bench fmu_step` (QRM_BENCH_STEPS, default 100 000).

#[path = "common.rs"]
mod common;

use std::ffi::{c_char, c_void, CString};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use qrm_plant::{InputSampling, Params, Scenario, Simulation};

const SCENARIO: &str = "config/scenarios/iso8608_class_c.toml";

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn python() -> PathBuf {
    std::env::var_os("QRM_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/qrm-py-venv/bin/python"))
}

fn steps() -> usize {
    std::env::var("QRM_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000)
}

/// The scenario at the bench's length, sampled, and its plate per step.
fn road(steps: usize) -> (Scenario, Vec<[f64; 3]>) {
    let mut s = Scenario::load(&root().join(SCENARIO)).expect("the class C scenario");
    s.inputs = InputSampling::Sampled;
    s.steps = steps as u64;
    let plate = Simulation::new(Params::TABLE1, &s)
        .expect("a simulation")
        .map(|x| [x.inputs.u_m, x.inputs.u_dot_m_s, x.inputs.t_a_nm])
        .collect();
    (s, plate)
}

fn bare(s: &Scenario) -> hdrhistogram::Histogram<u64> {
    let mut sim = Simulation::new(Params::TABLE1, s).expect("a simulation");
    let mut h = common::histogram();
    loop {
        let t0 = Instant::now();
        let Some(x) = sim.step() else { break };
        let dt = t0.elapsed().as_nanos() as u64;
        std::hint::black_box(x);
        h.saturating_record(dt.max(1));
    }
    h
}

type Instantiate = unsafe extern "C" fn(
    *const c_char,
    i32,
    *const c_char,
    *const c_char,
    *const c_void,
    i32,
    i32,
) -> *mut c_void;
type Simple = unsafe extern "C" fn(*mut c_void) -> i32;
type Setup = unsafe extern "C" fn(*mut c_void, i32, f64, f64, i32, f64) -> i32;
type Reals = unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut f64) -> i32;
type DoStep = unsafe extern "C" fn(*mut c_void, f64, f64, i32) -> i32;

/// The Rust host: the FMU's functions called directly.
fn rust_host(unzipped: &Path, guid: &str, plate: &[[f64; 3]]) -> hdrhistogram::Histogram<u64> {
    let lib_path = unzipped.join("binaries/linux64/qrm_plant.so");
    // SAFETY: the FMU's library, its functions with FMI 2's signatures.
    unsafe {
        let lib = libloading::Library::new(&lib_path).expect("the FMU's library");
        let instantiate: libloading::Symbol<Instantiate> = lib.get(b"fmi2Instantiate").unwrap();
        let setup: libloading::Symbol<Setup> = lib.get(b"fmi2SetupExperiment").unwrap();
        let enter: libloading::Symbol<Simple> = lib.get(b"fmi2EnterInitializationMode").unwrap();
        let exit: libloading::Symbol<Simple> = lib.get(b"fmi2ExitInitializationMode").unwrap();
        let set: libloading::Symbol<Reals> = lib.get(b"fmi2SetReal").unwrap();
        let get: libloading::Symbol<Reals> = lib.get(b"fmi2GetReal").unwrap();
        let step: libloading::Symbol<DoStep> = lib.get(b"fmi2DoStep").unwrap();
        let free: libloading::Symbol<unsafe extern "C" fn(*mut c_void)> =
            lib.get(b"fmi2FreeInstance").unwrap();
        let uri = CString::new(format!("file://{}", unzipped.join("resources").display())).unwrap();
        let guid = CString::new(guid).unwrap();
        let c = instantiate(
            c"bench".as_ptr(),
            1,
            guid.as_ptr(),
            uri.as_ptr(),
            std::ptr::null(),
            0,
            0,
        );
        assert!(!c.is_null(), "fmi2Instantiate refused");
        assert_eq!(setup(c, 0, 0.0, 0.0, 0, 0.0), 0);
        assert_eq!(enter(c), 0);
        assert_eq!(exit(c), 0);
        let inputs = [50u32, 51, 52];
        let states = [100u32, 101, 102, 103, 104, 105, 106];
        let mut out = [0.0; 7];
        let mut h = common::histogram();
        for (k, p) in plate.iter().enumerate() {
            let t0 = Instant::now();
            set(c, inputs.as_ptr(), 3, p.as_ptr() as *mut f64);
            let s = step(c, k as f64 * 0.001, 0.001, 1);
            get(c, states.as_ptr(), 7, out.as_mut_ptr());
            let dt = t0.elapsed().as_nanos() as u64;
            assert_eq!(s, 0, "doStep {k}");
            std::hint::black_box(out);
            h.saturating_record(dt.max(1));
        }
        free(c);
        h
    }
}

const FMPY_LOOP: &str = r#"
import sys, time, json
import numpy as np
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
path, plate = sys.argv[1], np.load(sys.argv[2])
md = read_model_description(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier="qrm_plant", instanceName="bench")
fmu.instantiate(); fmu.setupExperiment(startTime=0.0); fmu.enterInitializationMode(); fmu.exitInitializationMode()
inputs, states = [50, 51, 52], [100, 101, 102, 103, 104, 105, 106]
ns = np.empty(len(plate), dtype=np.int64)
for k in range(len(plate)):
    t0 = time.perf_counter_ns()
    fmu.setReal(inputs, list(plate[k]))
    fmu.doStep(currentCommunicationPoint=k * 0.001, communicationStepSize=0.001)
    fmu.getReal(states)
    ns[k] = time.perf_counter_ns() - t0
print(json.dumps([int(v) for v in ns]))
"#;

fn fmpy_loop(fmu: &Path, plate: &[[f64; 3]], dir: &Path) -> hdrhistogram::Histogram<u64> {
    let npy = dir.join("plate.npy");
    let py = python();
    let list: Vec<String> = plate
        .iter()
        .map(|p| format!("[{:?},{:?},{:?}]", p[0], p[1], p[2]))
        .collect();
    let json = dir.join("plate.json");
    std::fs::write(&json, format!("[{}]", list.join(","))).unwrap();
    let made = Command::new(&py)
        .args(["-c", "import sys, json, numpy as np; np.save(sys.argv[2], np.array(json.load(open(sys.argv[1]))))"])
        .arg(&json)
        .arg(&npy)
        .status()
        .expect("python");
    assert!(
        made.success(),
        "{} could not write the plate (numpy?)",
        py.display()
    );
    let out = Command::new(&py)
        .args(["-c", FMPY_LOOP])
        .arg(fmu)
        .arg(&npy)
        .output()
        .expect("python with FMPy");
    assert!(
        out.status.success(),
        "the FMPy loop: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ns: Vec<u64> = serde_json::from_slice(&out.stdout).expect("the loop's JSON");
    let mut h = common::histogram();
    for v in ns {
        h.saturating_record(v.max(1));
    }
    h
}

fn main() {
    let n = steps();
    let dir = std::env::temp_dir().join(format!("qrm-bench-fmu-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let qrm = env!("CARGO_BIN_EXE_qrm");
    let library = Path::new(qrm).with_file_name("libqrm_fmu.so");
    assert!(
        library.exists(),
        "{} is missing: run `cargo build --release` first",
        library.display()
    );
    let (s, plate) = road(n);
    let fmu = dir.join("plant.fmu");
    let exported = Command::new(qrm)
        .args(["fmu", "export", "--out"])
        .arg(&fmu)
        .arg("--library")
        .arg(&library)
        .arg("--start-as")
        .arg(root().join(SCENARIO))
        .output()
        .unwrap();
    assert!(
        exported.status.success(),
        "{}",
        String::from_utf8_lossy(&exported.stderr)
    );
    let unzipped = dir.join("unzipped");
    let ok = Command::new(python())
        .args(["-m", "zipfile", "-e"])
        .arg(&fmu)
        .arg(&unzipped)
        .status()
        .unwrap();
    assert!(ok.success());
    let xml = std::fs::read_to_string(unzipped.join("modelDescription.xml")).unwrap();
    let guid = xml
        .split("guid=\"")
        .nth(1)
        .and_then(|r| r.split('"').next())
        .unwrap()
        .to_string();
    println!(
        "qrm-hil fmu_step: {n} steps of the class C road, 1 ms, plate inputs; {}",
        common::machine()
    );
    println!("{}", common::header());
    let bare_before = bare(&s);
    let host = rust_host(&unzipped, &guid, &plate);
    let bare_after = bare(&s);
    let fmpy = fmpy_loop(&fmu, &plate, &dir);
    println!(
        "{}",
        common::row("qrm_plant::Simulation step (bare)", &bare_before)
    );
    println!(
        "{}",
        common::row("FMU doStep, Rust host (set+step+get)", &host)
    );
    println!("{}", common::row("bare again", &bare_after));
    println!("{}", common::row("FMU doStep, FMPy Python loop", &fmpy));
    let p50 = |h: &hdrhistogram::Histogram<u64>| h.value_at_quantile(0.5) as f64;
    let bare50 = (p50(&bare_before) + p50(&bare_after)) / 2.0;
    println!(
        "p50: the FMU's own overhead per doStep {:.0} ns ({:.2}x the bare step); FMPy's loop {:.1}x the Rust host",
        p50(&host) - bare50,
        p50(&host) / bare50,
        p50(&fmpy) / p50(&host)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
