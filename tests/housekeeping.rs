//! Monitors coming and going during a SCHED_FIFO 1 kHz run: 20 of them,
//! killed with SIGKILL, stopped with SIGTERM, and ones that cannot connect
//! because they run as another user than the plant (the case that once
//! stopped the loop for a second per connection), which are told why by
//! name. The run goes on and ends as it should; how long its steps took
//! beside the monitors is printed, not judged (a timing).
//!
//! The plant runs as `nobody` with SCHED_FIFO (ambient CAP_SYS_NICE) and
//! under its own iceoryx2 root (`--iox-config`). It needs root and
//! `setpriv` (the CI has both); elsewhere the test says why it skips.

use crate::common;

use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{instance, scratch, Proc, QRM, START_LIMIT};
use qrm_bridge::flight_log::FlightLogReader;

fn usable() -> Result<(), &'static str> {
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Err("needs root (to run the plant as another user with SCHED_FIFO)");
    }
    if Command::new("setpriv").arg("--version").output().is_err() {
        return Err("needs setpriv (util-linux)");
    }
    Ok(())
}

/// `qrm ARGS` as `nobody`, keeping the capabilities real-time scheduling needs.
fn as_nobody(iox: &Path, args: &[&str]) -> Command {
    let mut c = Command::new("setpriv");
    c.args([
        "--reuid=nobody",
        "--regid=nogroup",
        "--clear-groups",
        "--inh-caps=+sys_nice,+ipc_lock",
        "--ambient-caps=+sys_nice,+ipc_lock",
        QRM,
        "--iox-config",
    ])
    .arg(iox)
    .args(args)
    .current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// The first line `child` writes on stdout (a hang guard of [`START_LIMIT`]).
fn first_line(child: &mut std::process::Child) -> String {
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::BufReader::new(out).read_line(&mut line);
        let _ = tx.send(line);
    });
    rx.recv_timeout(START_LIMIT)
        .expect("a monitor's first snapshot (a hang guard)")
}

#[test]
fn twenty_monitors_coming_and_going_leave_the_realtime_run_to_its_end() {
    if let Err(why) = usable() {
        return common::skip(
            "housekeeping::twenty_monitors_coming_and_going_leave_the_realtime_run_to_its_end",
            why,
        );
    }
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("housekeeping");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
    let root = dir.join("iox");
    // The root folder and iceoryx2's own folders in it are root's, open to
    // all, as an administrator sets up a shared root: a folder of the
    // plant's user would be refused to root as a foreign root before root's
    // monitor could learn whose plant it is.
    for d in [root.clone(), root.join("nodes"), root.join("services")] {
        std::fs::create_dir(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
    }
    let iox = dir.join("iceoryx2.toml");
    let shm = common::ShmPrefix(format!("hk{}_", std::process::id()));
    std::fs::write(
        &iox,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"{}\"\n",
            root.display(),
            shm.0
        ),
    )
    .unwrap();
    let inst = instance("housekeeping");
    let record = dir.join("run");
    // A hang guard: the run ends by a signal once the monitors are done.
    let plant = Proc::start(
        "plant",
        &mut as_nobody(
            &iox,
            &[
                "plant",
                "--scenario",
                "config/scenarios/demo.toml",
                "--instance",
                &inst,
                "--duration-s",
                "120",
                "--priority",
                "50",
                "--mlock",
                "--record",
                record.to_str().unwrap(),
                "--no-plots",
                "--json",
            ],
        ),
    );
    let monitor = [
        "monitor",
        "--instance",
        &inst,
        "--json",
        "--interval-ms",
        "10",
        "--timeout-s",
        "60",
    ];
    // The plant is up once a monitor of its user sees a snapshot.
    let ready = as_nobody(&iox, &monitor)
        .args(["--count", "1"])
        .output()
        .unwrap();
    common::check(&ready, "the first monitor");
    let mut refused = Vec::new();
    for i in 0..20 {
        if i % 4 == 3 {
            // Root's monitor: the plant could never open its files.
            let out = Command::new(QRM)
                .arg("--iox-config")
                .arg(&iox)
                .args(monitor)
                .args(["--count", "1"])
                .output()
                .unwrap();
            refused.push((
                out.status.code(),
                String::from_utf8_lossy(&out.stderr).into_owned(),
            ));
        } else {
            let mut m = as_nobody(&iox, &monitor)
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            // Connected: it printed a snapshot.
            let line = first_line(&mut m);
            let snapshot: serde_json::Value = serde_json::from_str(&line)
                .unwrap_or_else(|e| panic!("monitor {i}: {e}: {line:?}"));
            assert!(snapshot["step"].is_u64(), "monitor {i}: {line:?}");
            let sig = if i % 2 == 0 {
                libc::SIGKILL
            } else {
                libc::SIGTERM
            };
            common::signal(m.id(), sig);
            let _ = m.wait();
        }
    }
    common::signal(plant.pid(), 15);
    let out = plant.finish(Duration::from_secs(60));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (code, err) in &refused {
        assert_eq!(*code, Some(2), "{err}");
        assert!(err.contains("ServiceError::OtherUser"), "{err}");
    }
    assert_eq!(refused.len(), 5);
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let setup = summary["realtime_setup"].to_string();
    assert!(setup.contains("SCHED_FIFO priority 50: granted"), "{setup}");
    assert_eq!(summary["iox_config"]["source"], iox.display().to_string());
    // Stopped by the signal, every step recorded.
    assert_eq!(summary["end"]["reason"], "stopped", "{summary}");
    let log = FlightLogReader::open(&record.join("steps.qlog")).unwrap();
    assert_eq!(summary["steps"], log.len(), "{summary}");
    assert_eq!(summary["trajectory_rows"], log.len(), "{summary}");
    // And a user who may not write iceoryx2's folder is told which folder
    // and whose, instead of iceoryx2's bare InternalError.
    let locked = dir.join("root-only");
    std::fs::create_dir(&locked).unwrap();
    std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o750)).unwrap();
    let locked_cfg = dir.join("root-only.toml");
    std::fs::write(
        &locked_cfg,
        format!("[global]\nroot-path = \"{}/\"\n", locked.display()),
    )
    .unwrap();
    let out = as_nobody(
        &locked_cfg,
        &["monitor", "--instance", &inst, "--count", "1"],
    )
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("ServiceError::Permission")
            && err.contains(&format!(
                "{}/ belongs to uid 0 (mode 750)",
                locked.display()
            )),
        "{err}"
    );
    // How long the steps took beside the monitors is the machine's: shown.
    let (k, worst, compute, slack) = log
        .records()
        .map(|r| (r.step, r.compute_ns + r.slack_ns, r.compute_ns, r.slack_ns))
        .max_by_key(|&(_, t, _, _)| t)
        .unwrap();
    eprintln!(
        "longest step with its slack: {:.1} us (step {k}: compute {:.1} us, slack {:.1} us)",
        worst as f64 / 1e3,
        compute as f64 / 1e3,
        slack as f64 / 1e3
    );
}
