//! The host against a real library: `fixture/skyhook.c`, a test FMU of FMI
//! 2.0 and 3.0 written apart from the repository's exporter, compiled by
//! the test (gcc) and zipped into an FMU of either version.

use std::io::Write;
use std::path::{Path, PathBuf};

use qrm_protocol::wire::SensorSample;

use crate::control::{Binding, ControlError, FmuController, MapFile};
use crate::{FmiVersion, Fmu, OpenError, Slave, Status, StepError};

const SOURCE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixture/skyhook.c");

fn description(v: FmiVersion) -> String {
    match v {
        FmiVersion::V2 => include_str!("../fixture/fmi2.xml"),
        FmiVersion::V3 => include_str!("../fixture/fmi3.xml"),
    }
    .to_string()
}

/// Writes `dir/fixture.fmu` of version `v` with `xml` as its description
/// (and the library unless `binary` is false).
fn fmu_with(dir: &Path, v: FmiVersion, xml: &str, binary: bool) -> PathBuf {
    let lib = dir.join("qrm_fixture.so");
    if binary && !lib.exists() {
        let out = std::process::Command::new("gcc")
            .args(["-shared", "-fPIC", "-O2", "-o"])
            .arg(&lib)
            .arg(SOURCE)
            .arg("-lm")
            .output()
            .expect("gcc runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let path = dir.join("fixture.fmu");
    let mut zip = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("modelDescription.xml", stored).unwrap();
    zip.write_all(xml.as_bytes()).unwrap();
    if binary {
        zip.start_file(
            format!("binaries/{}/qrm_fixture.so", v.platform_folder()),
            stored,
        )
        .unwrap();
        zip.write_all(&std::fs::read(&lib).unwrap()).unwrap();
    }
    zip.finish().unwrap();
    path
}

fn fmu(dir: &Path, v: FmiVersion) -> PathBuf {
    fmu_with(dir, v, &description(v), true)
}

fn sample(step: u64, z_dot: f64, beta: f64) -> SensorSample {
    SensorSample {
        step,
        sim_time_ns: step * 1_000_000,
        dt_ns: 1_000_000,
        z_dot_m_s: z_dot,
        beta_rad: beta,
        ..SensorSample::default()
    }
}

fn controller(path: &Path, map: &str) -> FmuController {
    let fmu = Fmu::open(path).unwrap();
    let map: MapFile = toml::from_str(map).unwrap();
    let binding = Binding::resolve(fmu.description(), &map).unwrap();
    FmuController::start(fmu, binding, "test", false).unwrap()
}

#[test]
fn both_versions_compute_the_skyhook_torque_bit_for_bit() {
    for v in [FmiVersion::V2, FmiVersion::V3] {
        let dir = tempfile::tempdir().unwrap();
        let path = fmu(dir.path(), v);
        let mut c = controller(&path, "[parameters]\nmax_torque_nm = 400.0\n");
        let want_version = match v {
            FmiVersion::V2 => "2.0",
            FmiVersion::V3 => "3.0",
        };
        assert_eq!(c.slave().fmu().library_version(), want_version);
        for (k, (z_dot, beta)) in [(0.1, 0.2), (-0.3, -0.05), (1.0, 0.0), (-5.0, 0.3)]
            .into_iter()
            .enumerate()
        {
            let want = (2000.0 * z_dot * 0.4 * f64::cos(beta)).clamp(-400.0, 400.0);
            let got = c.torque_nm(&sample(k as u64, z_dot, beta)).unwrap();
            assert_eq!(got.to_bits(), want.to_bits(), "{v} step {k}");
        }
        let unpacked = c.slave().fmu().unpacked_at().to_path_buf();
        assert!(unpacked.exists());
        c.finish().unwrap();
        assert!(!unpacked.exists(), "the temporary folder outlived the FMU");
    }
}

#[test]
fn a_failing_step_names_the_function_the_status_and_the_formatted_message() {
    let _alone = crate::log::LOGGING_TESTS
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    for (v, fault, status, message) in [
        (FmiVersion::V2, 1, Status::Error, "fault error at step 2"),
        (
            FmiVersion::V2,
            2,
            Status::Discard,
            "fault discard at step 2",
        ),
        (FmiVersion::V3, 1, Status::Error, "error"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let path = fmu(dir.path(), v);
        let map = format!("[parameters]\nfault = {fault}.0\nfault_at_step = 2.0\n");
        let mut c = controller(&path, &map);
        c.torque_nm(&sample(0, 0.1, 0.0)).unwrap();
        c.torque_nm(&sample(1, 0.1, 0.0)).unwrap();
        let e = c.torque_nm(&sample(2, 0.1, 0.0)).unwrap_err();
        let ControlError::Step {
            step: 2,
            source: StepError::Failed(f),
        } = &e
        else {
            panic!("{e}");
        };
        assert_eq!(f.function, format!("{}DoStep", v.prefix()));
        assert_eq!(f.status, status);
        assert_eq!(f.last_message.as_deref(), Some(message), "{e}");
        // The instance takes no further step.
        let again = c.torque_nm(&sample(3, 0.1, 0.0)).unwrap_err();
        assert!(again.to_string().contains("Unusable"), "{again}");
    }
}

#[test]
fn what_cannot_run_is_refused_at_open() {
    let dir = tempfile::tempdir().unwrap();
    let v2 = description(FmiVersion::V2);
    let cases = [
        (v2.replace("<CoSimulation", "<ModelExchange"), true, "NoCoSimulation"),
        (v2.clone(), false, "no binaries/linux64/qrm_fixture.so in the FMU; its binaries: none"),
        (v2.replace("qrm_fixture\"", "other\""), true, "no binaries/linux64/other.so in the FMU; its binaries: binaries/linux64/qrm_fixture.so"),
        // The identifier names a file of the FMU, never a path out of it.
        (v2.replace("qrm_fixture\"", "../../tmp/qrm_fixture\""), true, "OpenError::BadIdentifier"),
    ];
    for (xml, binary, words) in cases {
        let path = fmu_with(dir.path(), FmiVersion::V2, &xml, binary);
        let e = Fmu::open(&path).unwrap_err().to_string();
        assert!(e.contains(words), "{words}: {e}");
    }
    // An FMI 3 description over a library without the FMI 3 functions.
    let lib_only_2 = dir.path().join("only2");
    std::fs::create_dir_all(&lib_only_2).unwrap();
    let src = std::fs::read_to_string(SOURCE).unwrap();
    let cut = src.find("/* ---- FMI 3.0 ---- */").unwrap();
    let c2 = lib_only_2.join("only2.c");
    std::fs::write(&c2, &src[..cut]).unwrap();
    let so = lib_only_2.join("qrm_fixture.so");
    let out = std::process::Command::new("gcc")
        .args(["-shared", "-fPIC", "-o"])
        .arg(&so)
        .arg(&c2)
        .arg("-lm")
        .output()
        .unwrap();
    assert!(out.status.success());
    let path = fmu_with(
        &lib_only_2,
        FmiVersion::V3,
        &description(FmiVersion::V3),
        true,
    );
    let e = Fmu::open(&path).unwrap_err();
    assert!(
        matches!(&e, OpenError::MissingSymbol(s) if s == "fmi3GetVersion"),
        "{e}"
    );
    let e = Fmu::open(&dir.path().join("absent.fmu"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("OpenError::Io: cannot open"), "{e}");
    // A member that is a link, and one that leaves the folder, are refused.
    for (name, link) in [("resources/link", true), ("../outside", false)] {
        let path = dir.path().join("hostile.fmu");
        let mut zip = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
        let o = zip::write::SimpleFileOptions::default();
        zip.start_file("modelDescription.xml", o).unwrap();
        zip.write_all(v2.as_bytes()).unwrap();
        if link {
            zip.add_symlink(name, "/etc/passwd", o).unwrap();
        } else {
            zip.start_file(name, o).unwrap();
            zip.write_all(b"x").unwrap();
        }
        zip.finish().unwrap();
        let e = Fmu::open(&path).unwrap_err().to_string();
        assert!(
            e.contains("leaves the FMU's folder, or is a link"),
            "{name}: {e}"
        );
    }
    // The unpacked folder is this user's alone.
    {
        use std::os::unix::fs::PermissionsExt;
        let f = Fmu::open(&fmu(dir.path(), FmiVersion::V2)).unwrap();
        let mode = std::fs::metadata(f.unpacked_at())
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o700, "{mode:o}");
    }
    std::fs::write(dir.path().join("text.fmu"), "not a zip").unwrap();
    let e = Fmu::open(&dir.path().join("text.fmu"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("OpenError::Archive"), "{e}");
}

#[test]
fn a_refused_instantiation_says_so() {
    let dir = tempfile::tempdir().unwrap();
    // The fixture refuses a token that does not start with '{'.
    let xml = description(FmiVersion::V3).replace("{fixture}", "fixture");
    let path = fmu_with(dir.path(), FmiVersion::V3, &xml, true);
    let e = Slave::instantiate(Fmu::open(&path).unwrap(), "x", false).unwrap_err();
    assert!(
        e.to_string().starts_with(
            "InstantiateError::Refused: fmi3InstantiateCoSimulation returned no instance"
        ),
        "{e}"
    );
}
