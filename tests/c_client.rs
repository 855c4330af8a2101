//! The C ABI: the header's layout equals the Rust payloads, and a C skyhook
//! controller compiled with `cc` drives a lockstep plant to the same bits as
//! the scenario's internal skyhook.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{scratch, QRM};

/// target/<profile>, where cargo put the qrm binary and the C library.
fn target_dir() -> PathBuf {
    Path::new(QRM).parent().unwrap().to_path_buf()
}

fn build_c_library() -> PathBuf {
    let release = target_dir().ends_with("release");
    let mut args = vec!["build", "-p", "qrm-client-c"];
    if release {
        args.push("--release");
    }
    let out = Command::new(env!("CARGO"))
        .args(&args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lib = target_dir().join("libqrm_client_c.so");
    assert!(lib.exists(), "{}", lib.display());
    target_dir()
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
    use qrm_bridge::wire::SensorSample;
    use std::mem::offset_of;
    let dir = scratch("c-layout");
    let libdir = build_c_library();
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
    let dir = scratch("c-skyhook");
    let libdir = build_c_library();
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

#[test]
fn the_c_tuning_example_changes_a_running_plant_and_reports_refusals() {
    let dir = scratch("c-tune");
    let libdir = build_c_library();
    let exe = dir.join("tune");
    cc(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/c/examples/tune.c"),
        &exe,
        &libdir,
    );
    let inst = common::instance("ctune");
    // Long enough for a loaded machine; stopped once the tuner is done.
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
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
    common::check(&plant.finish(std::time::Duration::from_secs(30)), "plant");
    let tuning = std::fs::read_to_string(dir.join("run/tuning.csv")).unwrap();
    assert_eq!(tuning.lines().count(), 2, "{tuning}");
    assert!(
        tuning.contains(",c_s_nm_rad,12000.0,10000.0,request"),
        "{tuning}"
    );
}
