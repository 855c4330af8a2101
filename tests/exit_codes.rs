//! Exit codes as the README documents them: 0 done, 1 a fault or an e-stop
//! during a run, 2 bad input or refused. And what a user types or where a
//! user stands never costs a run: a reader that goes away (SIGPIPE), a stray
//! iceoryx2 config file in the working directory, a bad flag to `qrm demo`.

use crate::common;

use common::{instance, qrm, scratch, Proc, QRM, START_LIMIT};
use std::process::Command;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_input_exits_2_and_a_run_exits_0() {
    let o = qrm(&[
        "simulate",
        "--scenario",
        "config/scenarios/demo.toml",
        "--out",
        "-",
        "--dt-s",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = qrm(&[
        "plant",
        "--scenario",
        "config/scenarios/demo.toml",
        "--rate-hz=-5",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("rate_hz"), "{}", stderr(&o));
    let o = qrm(&[
        "plant",
        "--scenario",
        "config/scenarios/demo.toml",
        "--iox-config",
        "/nonexistent/iox.toml",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("ServiceError::IoxConfig: --iox-config /nonexistent/iox.toml"),
        "{}",
        stderr(&o)
    );
    // Waits and rates too large or too small for a Duration are refused by
    // name before anything starts (they used to panic, exit 101).
    for (args, said) in [
        (
            &["monitor", "--instance", "x", "--timeout-s", "1e300"][..],
            "--timeout-s = 1e300 is not allowed: must be in (0, 86400] s",
        ),
        (
            &[
                "control",
                "skyhook",
                "--instance",
                "x",
                "--connect-timeout-s",
                "1e300",
            ][..],
            "--connect-timeout-s = 1e300 is not allowed: must be in [0, 86400] s",
        ),
        (
            &[
                "rig",
                "--instance",
                "x",
                "--scenario",
                "config/scenarios/demo.toml",
                "--resume-s=-1",
            ][..],
            "--resume-s = -1 is not allowed: must be in [0, 86400] s",
        ),
        (
            &[
                "monitor",
                "--instance",
                "x",
                "--foxglove",
                "127.0.0.1:1",
                "--state-hz",
                "1e-300",
            ][..],
            "--state-hz = 1e-300 is not allowed: must be in [0.01, 10000] Hz",
        ),
    ] {
        let o = qrm(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(said), "{args:?}: {}", stderr(&o));
    }
    let o = qrm(&["equilibrium"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}

#[test]
fn a_bad_key_in_a_scenario_is_named_with_its_line() {
    let dir = scratch("bad-key");
    let sc = dir.join("sc.toml");
    std::fs::write(
        &sc,
        "duration_s = 1.0\n[road]\nkind = \"cosine_bump\"\nspeed_m_s = 5.0\nheight_m = \"x\"\nlength_m = 0.5\nstart_m = 1.0\n",
    )
    .unwrap();
    let o = qrm(&["simulate", "--scenario", sc.to_str().unwrap(), "--out", "-"]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains("line 5, `road.height_m`"), "{err}");
}

#[test]
fn a_reader_that_goes_away_costs_the_plant_its_output_not_its_run() {
    let dir = scratch("sigpipe");
    let rec = dir.join("run");
    let inst = instance("sigpipe");
    // The plant's stdout and stderr into `head -c 1`, which exits at once.
    let script = format!(
        "{QRM} plant --scenario config/scenarios/demo.toml --instance {inst} --duration-s 0.5 --record {} 2>&1 | head -c 1 >/dev/null; exit ${{PIPESTATUS[0]}}",
        rec.display()
    );
    let o = Command::new("bash")
        .args(["-c", &script])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["steps"], 500);
    // The ride metrics cover the run, not the scenario's longer length.
    assert_eq!(summary["ride"]["window_end_s"], 0.5, "{}", summary["ride"]);
    assert_eq!(
        summary["inputs"], "exact",
        "the internal road as the scenario says"
    );
    assert!(rec.join("trajectory.csv").exists());
}

#[test]
fn a_stray_iceoryx2_config_in_the_working_directory_is_not_used() {
    let dir = scratch("stray-iox");
    let stray_root = dir.join("stray-root");
    std::fs::create_dir_all(dir.join("config")).unwrap();
    std::fs::write(
        dir.join("config/iceoryx2.toml"),
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"stray_\"\n",
            stray_root.display()
        ),
    )
    .unwrap();
    let rec = dir.join("run");
    let scenario =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/demo.toml");
    let o = Command::new(QRM)
        .args([
            "plant",
            "--scenario",
            scenario.to_str().unwrap(),
            "--duration-s",
            "0.2",
            "--json",
            "--no-plots",
        ])
        .args([
            "--instance",
            &instance("stray"),
            "--record",
            rec.to_str().unwrap(),
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["iox_config"]["source"], "built-in", "{}", v["iox_config"]);
    assert_eq!(v["iox_config"]["prefix"], "iox2_");
    assert!(!stray_root.exists(), "the stray root was used");
}

#[test]
fn a_bad_flag_to_the_demo_is_said_once_at_once() {
    let dir = scratch("demo-bad-flag");
    let out = dir.join("never-written");
    // "At once": the demo sees its plant refuse and starts neither client.
    // Started, the rig and the controller would wait out their connect
    // timeout for a plant that never comes and say so on this stderr.
    let o = Proc::spawn(
        "demo",
        &["demo", "--rate-hz", "0", "--out", out.to_str().unwrap()],
    )
    .finish(START_LIMIT);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert_eq!(
        err.matches("`rate_hz` = 0 is not allowed").count(),
        1,
        "{err}"
    );
    assert!(err.contains("the plant did not start"), "{err}");
    assert!(!err.contains("NoPlant"), "a client was started: {err}");
    assert!(!out.exists(), "the refused run wrote {}", out.display());
}
