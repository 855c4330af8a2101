//! `qrm control fmu`: an FMU as the damper controller. With the skyhook
//! law in the FMU, a lockstep run equals the internal skyhook bit for bit
//! (FMI 2 and 3) and so does the latency study; an FMU that fails, hangs
//! or crashes makes the host exit non-zero naming the call, the status and
//! the FMU's message; a map that does not fit is refused with what the FMU
//! has.
//!
//! The FMUs: those `qrm fmu export` writes (`--model skyhook`, `--model
//! fault`), and the test FMUs of `fmi-host/fixture/` (C, compiled here,
//! written apart from the exporter: a second implementation of the
//! standard's calls, a variadic logger call with `%` arguments, a segfault).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::common;

use common::fmi::export;
use common::{check, instance, scratch, Proc, QRM};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fmi-host/fixture");
const DEMO: &str = "config/scenarios/demo.toml";

#[derive(Clone, Copy)]
enum Fmi {
    V2,
    V3,
}

/// Compiles `fixture/SOURCE.c` and zips it with `fixture/XML` as
/// `dir/NAME.fmu`, the library as `binaries/PLATFORM/ID.so`.
fn zip_fmu(dir: &Path, source: &str, xml: &str, platform: &str, id: &str, name: &str) -> PathBuf {
    let lib = dir.join(format!("{name}.so"));
    let out = Command::new("gcc")
        .args(["-shared", "-fPIC", "-O2", "-o"])
        .arg(&lib)
        .arg(format!("{FIXTURE}/{source}.c"))
        .arg("-lm")
        .output()
        .expect("gcc runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let path = dir.join(format!("{name}.fmu"));
    let mut zip = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("modelDescription.xml", stored).unwrap();
    zip.write_all(&std::fs::read(format!("{FIXTURE}/{xml}")).unwrap())
        .unwrap();
    zip.start_file(format!("binaries/{platform}/{id}.so"), stored)
        .unwrap();
    zip.write_all(&std::fs::read(&lib).unwrap()).unwrap();
    zip.finish().unwrap();
    path
}

/// The fixture skyhook FMU of version `v` at `dir/fixture-fmiN.fmu`.
fn fixture_fmu(dir: &Path, v: Fmi) -> PathBuf {
    let (n, platform) = match v {
        Fmi::V2 => (2, "linux64"),
        Fmi::V3 => (3, "x86_64-linux"),
    };
    zip_fmu(
        dir,
        "skyhook",
        &format!("fmi{n}.xml"),
        platform,
        "qrm_fixture",
        &format!("fixture-fmi{n}"),
    )
}

/// A map file at `dir/name` with `text`.
fn map(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The demo scenario's internal law is the skyhook at 2000 N s/m, 400 N m.
const DEMO_LAW: &str = "[parameters]\nc_sky_n_s_m = 2000.0\nmax_torque_nm = 400.0\n";

/// `qrm control fmu FMU --instance INST --wait poll` and `extra`.
fn control_fmu(fmu: &Path, inst: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(QRM);
    c.args(["control", "fmu"])
        .arg(fmu)
        .args(["--instance", inst, "--wait", "poll"])
        .args(extra)
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// A lockstep run of the demo scenario with `fmu` as the controller equals
/// `qrm simulate` of it (the internal skyhook), byte for byte.
fn lockstep_equals_internal(test: &str, fmu: impl Fn(&Path) -> PathBuf, map_text: Option<&str>) {
    let dir = scratch(test);
    let fmu = fmu(&dir);
    let mut extra = vec!["--json".to_string()];
    if let Some(text) = map_text {
        let law = map(&dir, "law.toml", text);
        extra.extend(["--map".to_string(), law.to_str().unwrap().to_string()]);
    }
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let offline = dir.join("offline.csv");
    check(
        &common::qrm(&[
            "simulate",
            "--scenario",
            DEMO,
            "--out",
            offline.to_str().unwrap(),
        ]),
        "simulate",
    );
    let inst = instance(test);
    let record = dir.join("run");
    let plant = common::lockstep_damper_plant(DEMO, &inst, &record);
    let out = check(
        &control_fmu(&fmu, &inst, &extra).output().unwrap(),
        "qrm control fmu",
    );
    let report: serde_json::Value = serde_json::from_str(&out).expect("the JSON report");
    assert_eq!(report["samples"], 5001, "{out}");
    assert_eq!(report["ended"], "final sample");
    assert!(
        report["reaction_ns"]["count"].as_u64().unwrap() > 0,
        "{out}"
    );
    check(&plant.finish(Duration::from_secs(60)), "plant");
    assert!(
        std::fs::read(offline).unwrap() == std::fs::read(record.join("trajectory.csv")).unwrap(),
        "the FMU's run differs from the internal skyhook's"
    );
}

/// `qrm fmu export --model MODEL --fmi N ARGS` into `dir`.
fn exported(dir: &Path, model: &str, v: Fmi, args: &[&str]) -> PathBuf {
    let n = match v {
        Fmi::V2 => "2",
        Fmi::V3 => "3",
    };
    let mut all = vec!["--model", model, "--fmi", n];
    all.extend_from_slice(args);
    export(dir, &format!("{model}-fmi{n}.fmu"), &all)
}

/// The demo scenario's law as an exported skyhook FMU (its defaults: 2000 N s/m, a = 0.4 m).
fn demo_skyhook(dir: &Path, v: Fmi) -> PathBuf {
    exported(dir, "skyhook", v, &["--max-torque-nm", "400"])
}

#[test]
fn an_fmi2_skyhook_fmu_equals_the_internal_skyhook_bit_for_bit() {
    lockstep_equals_internal("fmu-sky2", |d| demo_skyhook(d, Fmi::V2), None);
}

#[test]
fn an_fmi3_skyhook_fmu_equals_the_internal_skyhook_bit_for_bit() {
    lockstep_equals_internal("fmu-sky3", |d| demo_skyhook(d, Fmi::V3), None);
}

#[test]
fn the_fixture_fmus_equal_the_internal_skyhook_bit_for_bit_with_their_map() {
    // The law's parameters set by the map, FMI 2 and 3.
    lockstep_equals_internal("fmu-fix2", |d| fixture_fmu(d, Fmi::V2), Some(DEMO_LAW));
    lockstep_equals_internal("fmu-fix3", |d| fixture_fmu(d, Fmi::V3), Some(DEMO_LAW));
}

#[test]
fn the_latency_study_with_an_fmu_controller_equals_the_internal_one() {
    let dir = scratch("fmu-lat");
    let fmu = demo_skyhook(&dir, Fmi::V2);
    let study = |args: &[&str]| -> serde_json::Value {
        let mut a = vec!["study", "latency", "--scenario", DEMO, "--delays", "0,3"];
        a.extend_from_slice(args);
        a.push("--json");
        serde_json::from_str(&check(&common::qrm(&a), "study latency")).unwrap()
    };
    let internal = study(&["--out", dir.join("internal").to_str().unwrap()]);
    let cmd = format!(
        "{QRM} control fmu {} --instance {{instance}} --wait poll",
        fmu.display()
    );
    let external = study(&[
        "--controller-cmd",
        &cmd,
        "--out",
        dir.join("external").to_str().unwrap(),
    ]);
    assert_eq!(internal["study"]["points"], external["study"]["points"]);
}

/// `fmu` against a lockstep plant with `extra` flags: the host's exit
/// status and stderr.
/// The host's status and standard error, and how many unpacked FMU folders
/// it left in its own TMPDIR (a crash leaves one; the scratch removes it).
fn failing(test: &str, fmu: &Path, extra: &[&str]) -> (std::process::ExitStatus, String, usize) {
    let dir = scratch(test);
    let inst = instance(test);
    let tmp = dir.join("tmp");
    std::fs::create_dir_all(&tmp).unwrap();
    let _plant = common::lockstep_damper_plant(DEMO, &inst, &dir.join("run"));
    let ctl = Proc::start(
        "control",
        control_fmu(fmu, &inst, extra).env("TMPDIR", &tmp),
    );
    let out = ctl.finish(Duration::from_secs(60));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let left = std::fs::read_dir(&tmp).unwrap().count();
    (out.status, err, left)
}

/// The exported fault FMU with `fault` at doStep call 3.
fn fault_fmu(dir: &Path, v: Fmi, fault: u32) -> PathBuf {
    let fault = format!("fault={fault}");
    exported(
        dir,
        "fault",
        v,
        &["--start", &fault, "--start", "fault_at_step=3"],
    )
}

/// The fixture FMU `v` and a map that sets its `fault` at doStep 3.
fn fixture_fault(dir: &Path, v: Fmi, fault: u32) -> (PathBuf, PathBuf) {
    let m = map(
        dir,
        &format!("fault-{fault}.toml"),
        &format!("[parameters]\nfault = {fault}.0\nfault_at_step = 3.0\n"),
    );
    (fixture_fmu(dir, v), m)
}

#[test]
fn a_failing_fmu_ends_the_host_naming_its_call_status_and_message() {
    let dir = scratch("fmu-fail");
    for (v, fault, words) in [
        (Fmi::V2, 1, "qrm control: the FMU failed: ControlError::Step: at step 3: StepError::Failed: fmi2DoStep returned fmi2Error; the FMU's last message: fmi2DoStep: ModelError::Injected: fault = 1: Error injected in doStep call 3"),
        (Fmi::V3, 2, "fmi3DoStep returned fmi3Discard; the FMU's last message: fmi3DoStep: ModelError::Discard: fault = 2: Discard injected in doStep call 3"),
    ] {
        let fmu = fault_fmu(&dir, v, fault);
        let (status, err, left) = failing(&format!("fmu-fail-{fault}"), &fmu, &[]);
        assert_eq!(status.code(), Some(1), "{err}");
        assert_eq!(left, 0, "the unpacked FMU was left behind");
        assert!(err.contains(words), "{words}: {err}");
    }
    // The fixture's FMI 2 logger call formats `%s` and `%ld` arguments.
    let (fmu, m) = fixture_fault(&dir, Fmi::V2, 2);
    let (status, err, _) = failing("fmu-fail-fix", &fmu, &["--map", m.to_str().unwrap()]);
    assert_eq!(status.code(), Some(1), "{err}");
    let words = "fmi2DoStep returned fmi2Discard; the FMU's last message: fault discard at step 3";
    assert!(err.contains(words), "{err}");
    // A torque that is no number is never sent: the host ends naming it.
    let (fmu, m) = fixture_fault(&dir, Fmi::V3, 6);
    let (status, err, left) = failing("fmu-fail-nan", &fmu, &["--map", m.to_str().unwrap()]);
    assert_eq!(status.code(), Some(1), "{err}");
    assert_eq!(left, 0, "the unpacked FMU was left behind");
    let words =
        "qrm control: the FMU failed: ControlError::NonFinite: at step 3: the FMU's torque is NaN";
    assert!(err.contains(words), "{err}");
}

#[test]
fn a_hanging_fmu_is_named_by_the_watchdog() {
    let dir = scratch("fmu-hang");
    let fmu = fault_fmu(&dir, Fmi::V2, 3);
    let (status, err, left) = failing("fmu-hang-run", &fmu, &["--timeout-s", "0.5"]);
    assert_eq!(status.code(), Some(1), "{err}");
    assert_eq!(left, 0, "the watchdog left the unpacked FMU behind");
    let words = "qrm control: the FMU hangs: fmi2DoStep has not returned within 0.500 s (--timeout-s); its last logged message: fmi2DoStep: fault = 3: hanging (this doStep never returns) in doStep call 3";
    assert!(err.contains(words), "{err}");
    // An FMU that says something before it hangs: its message is named.
    let (fmu, m) = fixture_fault(&dir, Fmi::V3, 3);
    let (status, err, _) = failing(
        "fmu-hang-fix",
        &fmu,
        &["--map", m.to_str().unwrap(), "--timeout-s", "0.5"],
    );
    assert_eq!(status.code(), Some(1), "{err}");
    let words =
        "fmi3DoStep has not returned within 0.500 s (--timeout-s); its last logged message: hang";
    assert!(err.contains(words), "{err}");
}

#[test]
fn a_crashing_fmu_is_named_before_the_process_dies() {
    use std::os::unix::process::ExitStatusExt;
    let dir = scratch("fmu-crash");
    let fmu = fault_fmu(&dir, Fmi::V3, 4);
    let (status, err, _) = failing("fmu-crash-abort", &fmu, &[]);
    assert_eq!(status.signal(), Some(libc::SIGABRT), "{err}");
    assert!(
        err.contains("qrm control: the FMU crashed with SIGABRT inside fmi3DoStep; its last logged message: fmi3DoStep: fault = 4: aborting the process in doStep call 3"),
        "{err}"
    );
    let (fmu, m) = fixture_fault(&dir, Fmi::V2, 5);
    let (status, err, _) = failing("fmu-crash-segv", &fmu, &["--map", m.to_str().unwrap()]);
    assert_eq!(status.signal(), Some(libc::SIGSEGV), "{err}");
    let words = "the FMU crashed with SIGSEGV inside fmi2DoStep; its last logged message: fault segfault at step 3";
    assert!(err.contains(words), "{err}");
}

#[test]
fn maps_that_do_not_fit_the_fmu_are_refused_with_what_it_has() {
    let dir = scratch("fmu-maps");
    let fmu = fixture_fmu(&dir, Fmi::V3);
    for (text, words) in [
        ("[paramters]\nc = 1.0\n", "unknown field `paramters`"),
        (
            "[inputs.speed]\nfield = \"z_dot_m_s\"\n",
            "no input named speed; its inputs: z_dot_m_s (input Float64 [m/s], start 0), beta_rad",
        ),
        (
            "[inputs.beta_rad]\nfield = \"beta\"\n",
            "no sample field beta; the fields: t_s, z_m, beta_rad",
        ),
        (
            "[output]\nname = \"torque\"\n",
            "no output named torque; its outputs: t_a_nm (output Float64 [N.m])",
        ),
        (
            "[parameters]\nc_sky = 1.0\n",
            "no parameter named c_sky; its parameters: c_sky_n_s_m",
        ),
        (
            "[inputs.beta_rad]\nfield = \"beta_rad\"\nsign = 0\n",
            "inputs.beta_rad.sign = 0: 1 or -1",
        ),
    ] {
        let m = map(&dir, "bad.toml", text);
        let out = control_fmu(&fmu, "nowhere", &["--map", m.to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert!(
            err.contains("--map") && err.contains(words),
            "{words}: {err}"
        );
    }
    let out = control_fmu(&dir.join("absent.fmu"), "nowhere", &[])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("cannot use the FMU") && err.contains("absent.fmu"),
        "{err}"
    );
}

#[test]
fn qrm_rig_fmu_plays_the_fmus_plate_at_each_answers_time() {
    let dir = scratch("fmu-rig");
    let road = zip_fmu(
        &dir,
        "road",
        "road3.xml",
        "x86_64-linux",
        "qrm_road",
        "road",
    );
    let inst = instance("fmu-rig");
    let record = dir.join("run");
    let plant = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            DEMO,
            "--instance",
            &inst,
            "--mode",
            "lockstep",
            "--road",
            "external",
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
        ],
    );
    let rig = Command::new(QRM)
        .args(["rig", "fmu"])
        .arg(&road)
        .args(["--instance", &inst, "--wait", "poll", "--json"])
        .output()
        .unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&check(&rig, "qrm rig fmu")).expect("the JSON report");
    assert_eq!(report["ended"], "final sample");
    check(&plant.finish(Duration::from_secs(60)), "plant");
    let csv = std::fs::read_to_string(record.join("trajectory.csv")).unwrap();
    let mut rows = csv.lines();
    let header: Vec<&str> = rows.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, u, u_dot) = (col("t_s"), col("u_m"), col("u_dot_m_s"));
    let w = 2.0 * std::f64::consts::PI * 2.0;
    let mut n = 0;
    for row in rows {
        let v: Vec<f64> = row.split(',').map(|x| x.parse().unwrap()).collect();
        // The plate at t_k, as the host computes t_k from the step's nanoseconds.
        let k = (v[t] * 1e3).round() as u64;
        let t_s = (k * 1_000_000) as f64 / 1e9;
        assert_eq!(
            v[u].to_bits(),
            (0.01 * (w * t_s).sin()).to_bits(),
            "u_m at step {k}"
        );
        assert_eq!(
            v[u_dot].to_bits(),
            (w * 0.01 * (w * t_s).cos()).to_bits(),
            "u_dot_m_s at step {k}"
        );
        n += 1;
    }
    assert!(n >= 5000, "{n} rows");
}

#[test]
fn bench_throughput_sets_the_fmu_controller_beside_the_rust_skyhook() {
    let dir = scratch("fmu-bench");
    let fmu = demo_skyhook(&dir, Fmi::V3);
    let bench = |fmu: &Path| {
        Command::new(QRM)
            .args([
                "bench",
                "throughput",
                "--rounds",
                "1",
                "--duration-s",
                "1",
                "--json",
                "--fmu",
            ])
            .arg(fmu)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap()
    };
    // The output's shape is judged, not its figures.
    let v: serde_json::Value =
        serde_json::from_str(&check(&bench(&fmu), "bench throughput")).unwrap();
    for key in [
        "skyhook_steps_per_s",
        "fmu_steps_per_s",
        "fmu_to_skyhook_ratio",
    ] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key}: {v}");
    }
    assert_eq!(v["fmu_runs"].as_array().map(Vec::len), Some(1), "{v}");
    // An FMU that does not bind by name is refused before any run.
    let road = zip_fmu(
        &dir,
        "road",
        "road3.xml",
        "x86_64-linux",
        "qrm_road",
        "road",
    );
    let out = bench(&road);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--fmu") && err.contains("no output named t_a_nm"),
        "{err}"
    );
}
