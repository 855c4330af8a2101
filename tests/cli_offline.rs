//! End-to-end tests of the offline commands: `qrm equilibrium`, `qrm simulate`,
//! `qrm study`, run as a user runs them.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn qrm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_qrm"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("qrm runs")
}

fn ok(args: &[&str]) -> String {
    let out = qrm(args);
    assert!(
        out.status.success(),
        "qrm {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn fails(args: &[&str]) -> String {
    let out = qrm(args);
    assert!(!out.status.success(), "qrm {args:?} should fail");
    String::from_utf8(out.stderr).unwrap()
}

/// A scratch folder, removed when the test ends well (kept for a look
/// when it panics).
struct Scratch(PathBuf);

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

fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("qrm-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect();
    (header, rows)
}

#[test]
fn equilibrium_json_has_the_reference_values() {
    let out = ok(&["equilibrium", "--json", "--rover", "config/rover.toml"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let beta = v["beta_st_rad"].as_f64().unwrap();
    assert!((beta - -0.03642522404620756).abs() < 1e-12);
    assert!((v["z_st_m"].as_f64().unwrap() - 0.018419140634420912).abs() < 1e-12);
    assert_eq!(v["fz_st_n"].as_f64().unwrap(), 2452.5);
    let modes = v["modes"].as_array().unwrap();
    let names: Vec<&str> = modes.iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["body", "wheel_hop", "wheel_spin"]);
    for m in modes {
        assert!(m["f_n_hz"].as_f64().unwrap() > 0.0);
        assert!(m["zeta"].as_f64().unwrap() > 0.0);
    }
    // The table form prints the same numbers.
    let table = ok(&["equilibrium"]);
    assert!(table.contains("-0.0364252240462"), "{table}");
    assert!(table.contains("body (chassis bounce)"));
}

#[test]
fn simulate_writes_full_precision_rows_and_metrics() {
    let dir = scratch("bump");
    let csv = dir.join("bump.csv");
    let png = dir.join("bump.png");
    let out = ok(&[
        "simulate",
        "--scenario",
        "config/scenarios/cosine_bump_5ms.toml",
        "--out",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let peak = v["metrics"]["peak_abs_z_ddot_m_s2"].as_f64().unwrap();
    assert!((peak - 23.838).abs() < 0.03, "{peak}");
    let (header, rows) = read_csv(&csv);
    for col in [
        "t_s",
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
    ] {
        assert!(header.iter().any(|h| h == col), "missing {col}");
    }
    assert_eq!(rows.len(), 3000, "one row per step from t = 0");
    assert_eq!(rows[0][0], 0.0);
    assert_eq!(rows[2999][0], 2.999);
    // Row 0 is the equilibrium to the last digit.
    assert!((rows[0][2] - -0.03642522404620756).abs() < 1e-15);
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
    // No temporary file left behind.
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
}

#[test]
fn sampled_inputs_and_integrators_change_the_trajectory() {
    let dir = scratch("modes");
    let run = |extra: &[&str], name: &str| {
        let csv = dir.join(name);
        let mut args = vec![
            "simulate",
            "--scenario",
            "config/scenarios/cosine_bump_22ms.toml",
            "--out",
            csv.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        ok(&args);
        std::fs::read_to_string(csv).unwrap()
    };
    let exact = run(&[], "exact.csv");
    let sampled = run(&["--inputs", "sampled"], "sampled.csv");
    let heun = run(&["--integrator", "heun"], "heun.csv");
    let fine = run(&["--dt", "0.0001"], "fine.csv");
    assert!(exact != sampled);
    assert!(exact != heun);
    assert_eq!(fine.lines().count(), 30_001);
    assert!(exact == run(&[], "again.csv"), "same inputs, same bits");
}

#[test]
fn phases_file_replays_a_seeded_road_exactly() {
    let dir = scratch("phases");
    let phases = qrm_plant::road::seeded_phases(1, 200);
    let file = dir.join("phases.json");
    std::fs::write(&file, serde_json::to_string(&phases).unwrap()).unwrap();
    let seeded = dir.join("seeded.csv");
    let replayed = dir.join("replayed.csv");
    let scenario = "config/scenarios/iso8608_class_c.toml";
    ok(&[
        "simulate",
        "--scenario",
        scenario,
        "--out",
        seeded.to_str().unwrap(),
    ]);
    ok(&[
        "simulate",
        "--scenario",
        scenario,
        "--phases",
        file.to_str().unwrap(),
        "--out",
        replayed.to_str().unwrap(),
    ]);
    assert!(
        std::fs::read(&seeded).unwrap() == std::fs::read(&replayed).unwrap(),
        "replayed road differs"
    );
    // Other phases, another road.
    let shifted: Vec<f64> = phases.iter().map(|p| p + 0.5).collect();
    std::fs::write(&file, serde_json::to_string(&shifted).unwrap()).unwrap();
    ok(&[
        "simulate",
        "--scenario",
        scenario,
        "--phases",
        file.to_str().unwrap(),
        "--out",
        replayed.to_str().unwrap(),
    ]);
    assert!(std::fs::read(&seeded).unwrap() != std::fs::read(&replayed).unwrap());
}

#[test]
fn bad_input_is_named_and_nothing_panics() {
    let dir = scratch("bad");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let out = dir.join("o.csv");
    let out = out.to_str().unwrap();
    let bump = std::fs::read_to_string("config/scenarios/cosine_bump_5ms.toml").unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![write(
                "s1.toml",
                &bump.replace("speed_m_s = 5.0", "speed_m_s = -1.0"),
            )],
            "road.speed_m_s",
        ),
        (
            vec![write(
                "s2.toml",
                &bump.replace("dt_s = 0.001", "dt_s = 0.0"),
            )],
            "dt_s",
        ),
        (
            vec![write("s3.toml", &format!("{bump}\nbogus = 1\n"))],
            "bogus",
        ),
        (
            vec![write("s3b.toml", &format!("bogus_top = 1\n{bump}"))],
            "bogus_top",
        ),
        (
            vec![write(
                "s4.toml",
                "duration_s = 1.0\n[road]\nkind = \"drive_file\"\npath = \"d.csv\"\n",
            )],
            "d.csv",
        ),
        (
            vec![
                write(
                    "s5.toml",
                    "duration_s = 1.0\n[road]\nkind = \"drive_file\"\npath = \"d5.csv\"\n",
                ),
                write("d5.csv", "t_s,u_m\n0,0\n0.5,0.01\n0.4,0.02\n"),
            ],
            "line 4",
        ),
    ];
    for (files, needle) in cases {
        let err = fails(&["simulate", "--scenario", &files[0], "--out", out]);
        assert!(err.contains(needle), "{needle}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let bump_path = "config/scenarios/cosine_bump_5ms.toml";
    let err = fails(&[
        "simulate",
        "--scenario",
        bump_path,
        "--dt",
        "0.0007",
        "--out",
        out,
    ]);
    assert!(err.contains("whole number"), "{err}");
    let err = fails(&[
        "simulate",
        "--scenario",
        bump_path,
        "--integrator",
        "euler",
        "--out",
        out,
    ]);
    assert!(err.contains("rk4, heun, semi_implicit_euler"), "{err}");
    let phases = write("p.json", "[0.1, 0.2, 0.3]");
    let err = fails(&[
        "simulate",
        "--scenario",
        bump_path,
        "--phases",
        &phases,
        "--out",
        out,
    ]);
    assert!(err.contains("iso8608"), "{err}");
    let bad_phases = write("q.json", "[0.1, \"x\"]");
    let err = fails(&[
        "simulate",
        "--scenario",
        "config/scenarios/iso8608_class_a.toml",
        "--phases",
        &bad_phases,
        "--out",
        out,
    ]);
    assert!(err.contains("q.json") && err.contains("line 1"), "{err}");
    let rover = write(
        "r.toml",
        &std::fs::read_to_string("config/rover.toml")
            .unwrap()
            .replace("c_z_n_m = 220000.0", "c_z_n_m = -5"),
    );
    let err = fails(&["equilibrium", "--rover", &rover]);
    assert!(
        err.contains("c_z_n_m") && err.contains("in [1, 1e10]"),
        "{err}"
    );
    let err = fails(&["equilibrium", "--torque-nm", "NaN"]);
    assert!(err.contains("--torque-nm"), "{err}");
}

#[test]
fn study_writes_table_plot_and_findings() {
    let dir = scratch("study");
    let d = dir.to_str().unwrap();
    let out = ok(&["study", "ds", "--steps", "5", "--out", d]);
    assert!(out.contains("DOES NOT HOLD"), "{out}");
    let (header, rows) = read_csv(&dir.join("ds.csv"));
    assert_eq!(header[0], "d_s_nm_s_rad");
    assert_eq!(rows.len(), 5);
    assert_eq!(rows[0][0], 100.0);
    assert_eq!(rows[4][0], 2000.0);
    assert!(std::fs::metadata(dir.join("ds.png")).unwrap().len() > 10_000);
    assert!(std::fs::read_to_string(dir.join("ds_findings.txt"))
        .unwrap()
        .contains("d_s"));
    let out = ok(&[
        "study", "phi0", "--steps", "3", "--seeds", "1", "--out", d, "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["rows"].as_array().unwrap().len(), 3);
    let err = fails(&["study", "cs", "--from", "5000", "--to", "1000", "--out", d]);
    assert!(err.contains("`to`"), "{err}");
    let err = fails(&["study", "nope", "--out", d]);
    assert!(err.contains("cs, ds, phi0, waviness"), "{err}");
}

/// `qrm simulate` of the 5 ms bump with `--out path` fails, naming the
/// option, what it `found` there, and that nothing was written.
fn refused_as(path: &Path, found: &str) {
    let err = fails(&[
        "simulate",
        "--scenario",
        "config/scenarios/cosine_bump_5ms.toml",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(
        err.contains("--out") && err.contains(found) && err.contains("nothing was written"),
        "{err}"
    );
}

#[test]
fn an_output_path_that_is_not_a_regular_file_is_refused_untouched() {
    use std::os::unix::fs::FileTypeExt;
    let dir = scratch("outputs");
    // A FIFO, a symlink to a file, a folder.
    let fifo = dir.join("fifo");
    let c_path = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a NUL-terminated path that lives across the call.
    assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0, "mkfifo");
    let target = dir.join("target.csv");
    std::fs::write(&target, "keep me\n").unwrap();
    let link = dir.join("link.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let folder = dir.join("folder");
    std::fs::create_dir_all(&folder).unwrap();
    for (path, found) in [
        (&fifo, "a FIFO"),
        (&link, "a symbolic link"),
        (&folder, "a folder"),
    ] {
        refused_as(path, found);
    }
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep me\n");
    let err = fails(&[
        "study",
        "cs",
        "--steps",
        "3",
        "--out",
        target.to_str().unwrap(),
    ]);
    assert!(err.contains("a regular file"), "{err}");
    // No temporary file is left beside any of them.
    let left: Vec<String> = std::fs::read_dir(&*dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_character_device_as_output_is_refused_untouched() {
    use std::os::unix::fs::FileTypeExt;
    // Only root could replace /dev/null (a file renamed over it in /dev):
    // as a user nothing could harm it, and the test would prove nothing.
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        common::skip(
            "cli_offline::a_character_device_as_output_is_refused_untouched",
            "needs root: only root could replace /dev/null",
        );
        return;
    }
    refused_as(Path::new("/dev/null"), "a character device");
    assert!(std::fs::metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());
}

#[test]
fn simulate_out_dash_writes_the_csv_to_standard_output() {
    let dir = scratch("stdout");
    let sc = "config/scenarios/cosine_bump_5ms.toml";
    let file = dir.join("t.csv");
    ok(&[
        "simulate",
        "--scenario",
        sc,
        "--out",
        file.to_str().unwrap(),
    ]);
    let out = qrm(&["simulate", "--scenario", sc, "--out", "-"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.stdout == std::fs::read(&file).unwrap(),
        "the same bytes as the file"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("Ride metrics"));
}

#[test]
fn simulate_duration_s_runs_the_scenario_shorter_as_the_plant_does() {
    let dir = scratch("duration");
    let sc = "config/scenarios/demo.toml";
    let (full, short) = (dir.join("full.csv"), dir.join("short.csv"));
    let simulate = |out: &Path, extra: &[&'static str]| {
        let mut args = vec!["simulate", "--scenario", sc, "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        qrm(&args)
    };
    assert!(simulate(&full, &[]).status.success());
    let out = simulate(&short, &["--duration-s", "2", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The first 2 000 steps of the 5 s run, byte for byte (header + rows).
    let full = std::fs::read_to_string(&full).unwrap();
    let prefix: String = full.split_inclusive('\n').take(2001).collect();
    assert_eq!(std::fs::read_to_string(&short).unwrap(), prefix);
    // The ride window (1 .. 5 s in the scenario) cut to the run.
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["steps"], 2000, "{v}");
    assert_eq!(v["metrics"]["window_start_s"], 1.0, "{v}");
    assert_eq!(v["metrics"]["window_end_s"], 2.0, "{v}");
    let out = simulate(&short, &["--duration-s", "0.0005"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--duration-s") && err.contains("whole number (>= 1) of dt_s = 0.001 s"),
        "{err}"
    );
}

/// config/rover.toml with one key replaced.
fn rover_with(dir: &Path, key: &str, value: &str) -> PathBuf {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rover.toml"))
            .unwrap();
    let text: String = text
        .lines()
        .map(|l| {
            if l.starts_with(&format!("{key} ")) {
                format!("{key} = {value}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let path = dir.join(format!("{key}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_rover_the_integrator_cannot_step_is_refused_with_the_numbers() {
    let dir = scratch("unstable");
    let sc = "config/scenarios/cosine_bump_5ms.toml";
    let out = dir.join("t.csv");
    // A tire so stiff that RK4 at 1 ms blows up (it ran and printed beta 2.8 rad before).
    let stiff = rover_with(&dir, "c_z_n_m", "1e9");
    let err = fails(&[
        "simulate",
        "--scenario",
        sc,
        "--rover",
        stiff.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        err.contains("StabilityError::Unstable") && err.contains("rk4 at dt = 0.001 s"),
        "{err}"
    );
    assert!(
        err.contains("|lambda| = ") && err.contains("largest stable dt"),
        "{err}"
    );
    assert!(!out.exists(), "nothing written");
    // At a dt below the limit it runs.
    ok(&[
        "simulate",
        "--scenario",
        sc,
        "--rover",
        stiff.to_str().unwrap(),
        "--dt",
        "0.00001",
        "--out",
        out.to_str().unwrap(),
    ]);
    // Absurd values are refused by range, naming it.
    let tiny = rover_with(&dir, "theta_w_kg_m2", "1e-300");
    let err = fails(&[
        "simulate",
        "--scenario",
        sc,
        "--rover",
        tiny.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        err.contains("`theta_w_kg_m2` = 1e-300 is not allowed") && err.contains("[1e-5, 1e5]"),
        "{err}"
    );
}

#[test]
fn a_drive_file_no_rig_could_play_is_refused_before_the_run() {
    // Once this plate leap of 1e150 m ran and tripped the e-stop at step 50
    // (exit 1); a plate beyond any rig is now bad input, named with its line.
    let dir = scratch("offline-estop");
    std::fs::write(
        dir.join("d.csv"),
        "t_s,u_m\n0.0,0.0\n0.05,0.0\n0.06,1e150\n1.0,1e150\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("s.toml"),
        "duration_s = 0.5\n[road]\nkind = \"drive_file\"\npath = \"d.csv\"\n",
    )
    .unwrap();
    let out_csv = dir.join("o.csv");
    let out = qrm(&[
        "simulate",
        "--scenario",
        dir.join("s.toml").to_str().unwrap(),
        "--out",
        out_csv.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("line 4, column 2 (`u_m`): 1e150 is not allowed: must be in [-1, 1]"),
        "{err}"
    );
    assert!(!out_csv.exists(), "nothing written");
}
