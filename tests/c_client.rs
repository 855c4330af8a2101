//! The C ABI: the header's layout equals the Rust payloads, and a C skyhook
//! controller compiled with `cc` drives a lockstep plant to the same bits as
//! the scenario's internal skyhook.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{scratch, Proc, QRM};

/// The folder of the C library (`libqrm_client_c.so`) that the workspace's
/// test build made: `cargo test --workspace` compiles clients/c's library,
/// cdylib and all, into target/<profile>/deps beside the test binaries. A
/// build of its own here would compile part of the tree again with other
/// features, while the tests run.
fn c_library_dir() -> PathBuf {
    let deps = Path::new(QRM).parent().unwrap().join("deps");
    let lib = deps.join("libqrm_client_c.so");
    assert!(
        lib.is_file(),
        "{} is missing: the C library is built with the workspace \
         (`cargo test --profile test-release --workspace`, as CI runs it), not by `--test end_to_end` alone",
        lib.display()
    );
    deps
}

/// False (after saying so) where there is no C compiler to build `test`'s
/// programs with (`.ci/run` installs gcc).
fn have_cc(test: &str) -> bool {
    let there = Command::new("cc")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !there {
        common::skip(&format!("c_client::{test}"), "no C compiler (`cc`)");
    }
    there
}

fn cc(src: &Path, exe: &Path, libdir: &Path) {
    let include = Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/c/include");
    let out = Command::new("cc")
        .args(["-std=c11", "-O2", "-Wall", "-Werror"])
        .arg(src)
        .arg("-I")
        .arg(&include)
        .arg("-L")
        .arg(libdir)
        .arg(format!("-Wl,-rpath,{}", libdir.display()))
        .args(["-lqrm_client_c", "-lm", "-o"])
        .arg(exe)
        .output()
        .expect("cc runs");
    assert!(
        out.status.success(),
        "cc failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_header_layout_is_the_rust_layout() {
    if !have_cc("the_header_layout_is_the_rust_layout") {
        return;
    }
    use qrm_protocol::wire::SensorSample;
    use std::mem::offset_of;
    let dir = scratch("c-layout");
    let libdir = c_library_dir();
    let src = dir.join("layout.c");
    let fields = [
        "version",
        "flags",
        "step",
        "sim_time_ns",
        "publish_time_ns",
        "dt_ns",
        "z_m",
        "beta_rad",
        "phi_rad",
        "z_dot_m_s",
        "beta_dot_rad_s",
        "phi_dot_rad_s",
        "delta_m",
        "z_ddot_m_s2",
        "fz_n",
        "fx_n",
        "u_m",
        "u_dot_m_s",
        "t_a_nm",
        "road_seq",
        "damper_seq",
        "overruns",
        "road_owner_lo",
        "road_owner_hi",
        "damper_owner_lo",
        "damper_owner_hi",
        "road_owner_pid",
        "damper_owner_pid",
    ];
    let mut c = String::from("#include <stdio.h>\n#include \"qrm_client.h\"\nint main(void) {\n");
    c.push_str("  printf(\"size %zu\\n\", sizeof(qrm_sensor_sample_v2));\n");
    for f in fields {
        c.push_str(&format!(
            "  printf(\"{f} %zu\\n\", offsetof(qrm_sensor_sample_v2, {f}));\n"
        ));
    }
    c.push_str("  return 0;\n}\n");
    std::fs::write(&src, c).unwrap();
    let exe = dir.join("layout");
    cc(&src, &exe, &libdir);
    let out = String::from_utf8(Command::new(&exe).output().unwrap().stdout).unwrap();
    let rust = [
        ("size", std::mem::size_of::<SensorSample>()),
        ("version", offset_of!(SensorSample, version)),
        ("flags", offset_of!(SensorSample, flags)),
        ("step", offset_of!(SensorSample, step)),
        ("sim_time_ns", offset_of!(SensorSample, sim_time_ns)),
        ("publish_time_ns", offset_of!(SensorSample, publish_time_ns)),
        ("dt_ns", offset_of!(SensorSample, dt_ns)),
        ("z_m", offset_of!(SensorSample, z_m)),
        ("beta_rad", offset_of!(SensorSample, beta_rad)),
        ("phi_rad", offset_of!(SensorSample, phi_rad)),
        ("z_dot_m_s", offset_of!(SensorSample, z_dot_m_s)),
        ("beta_dot_rad_s", offset_of!(SensorSample, beta_dot_rad_s)),
        ("phi_dot_rad_s", offset_of!(SensorSample, phi_dot_rad_s)),
        ("delta_m", offset_of!(SensorSample, delta_m)),
        ("z_ddot_m_s2", offset_of!(SensorSample, z_ddot_m_s2)),
        ("fz_n", offset_of!(SensorSample, fz_n)),
        ("fx_n", offset_of!(SensorSample, fx_n)),
        ("u_m", offset_of!(SensorSample, u_m)),
        ("u_dot_m_s", offset_of!(SensorSample, u_dot_m_s)),
        ("t_a_nm", offset_of!(SensorSample, t_a_nm)),
        ("road_seq", offset_of!(SensorSample, road_seq)),
        ("damper_seq", offset_of!(SensorSample, damper_seq)),
        ("overruns", offset_of!(SensorSample, overruns)),
        ("road_owner_lo", offset_of!(SensorSample, road_owner_lo)),
        ("road_owner_hi", offset_of!(SensorSample, road_owner_hi)),
        ("damper_owner_lo", offset_of!(SensorSample, damper_owner_lo)),
        ("damper_owner_hi", offset_of!(SensorSample, damper_owner_hi)),
        ("road_owner_pid", offset_of!(SensorSample, road_owner_pid)),
        (
            "damper_owner_pid",
            offset_of!(SensorSample, damper_owner_pid),
        ),
    ];
    for (name, off) in rust {
        assert!(
            out.lines().any(|l| l == format!("{name} {off}")),
            "{name} at {off} in Rust; C says:\n{out}"
        );
    }
}

#[test]
fn a_c_skyhook_controller_drives_a_lockstep_plant_bit_for_bit() {
    if !have_cc("a_c_skyhook_controller_drives_a_lockstep_plant_bit_for_bit") {
        return;
    }
    let dir = scratch("c-skyhook");
    let libdir = c_library_dir();
    let exe = dir.join("skyhook");
    cc(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/c/examples/skyhook.c"),
        &exe,
        &libdir,
    );
    common::external_skyhook_matches_offline("cskyhook", &mut Command::new(&exe));
    // Errors come back as codes with a message.
    let out = Command::new(&exe)
        .arg("no-such-plant-here")
        .env("QRM_UNUSED", "1")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no plant"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A second controller on an owned source is told, and exits 1.
    let err = common::a_second_controller_is_told_the_owner("c-second", &mut Command::new(&exe));
    assert!(err.contains("ClientError::NotOwner"), "{err}");
}

/// A lockstep plant of the demo on `inst`, recorded into `record`, its
/// damper answered by `qrm control passive` asleep on the plant's event,
/// running until signalled; returned once the controller is the owner. A
/// lockstep plant serves a tuning request after the step it came in,
/// whatever the machine's load; a realtime one that is behind its deadlines
/// serves none until it has caught up.
fn plant_to_tune(inst: &str, record: &Path) -> (Proc, Proc) {
    let plant = common::demo_plant(&[
        "--instance",
        inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--duration-s",
        "600",
        "--record",
        record.to_str().unwrap(),
    ]);
    let control = Proc::spawn(
        "control",
        &["control", "passive", "--instance", inst, "--wait", "event"],
    );
    common::wait_owner(inst, common::Owned::Damper, control.pid());
    (plant, control)
}

#[test]
fn the_c_tuning_example_changes_a_running_plant_and_reports_refusals() {
    if !have_cc("the_c_tuning_example_changes_a_running_plant_and_reports_refusals") {
        return;
    }
    let dir = scratch("c-tune");
    let libdir = c_library_dir();
    let exe = dir.join("tune");
    cc(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/c/examples/tune.c"),
        &exe,
        &libdir,
    );
    let inst = common::instance("ctune");
    let (plant, control) = plant_to_tune(&inst, &dir.join("run"));
    let out = Command::new(&exe)
        .args([&inst, "c_s", "12000", "m_c_kg", "100"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("c_s_nm_rad = 12000 N m/rad (was 10000) from step"),
        "{text}"
    );
    assert!(
        text.contains("refused m_c_kg: Refusal::NotTunable"),
        "{text}"
    );
    common::signal(plant.pid(), 15);
    common::check(&plant.finish(Duration::from_secs(60)), "plant");
    common::check(&control.finish(Duration::from_secs(60)), "control");
    let tuning = std::fs::read_to_string(dir.join("run/tuning.csv")).unwrap();
    assert_eq!(tuning.lines().count(), 2, "{tuning}");
    assert!(
        tuning.contains(",c_s_nm_rad,12000.0,10000.0,request"),
        "{tuning}"
    );
}
