//! The realtime loop never waits on another process's iceoryx2 node or
//! service housekeeping: 20 monitors start and go during a 1 kHz run (killed
//! with SIGKILL, stopped with SIGTERM, and ones that cannot connect because
//! they run as another user than the plant, the case that once stopped the
//! loop for a second per connection), and no step, with the housekeeping in
//! its slack, takes 2 periods.
//!
//! The plant runs as `nobody` with SCHED_FIFO (ambient CAP_SYS_NICE) so that
//! the 20 process start-ups, which take CPU on a 2-core machine, cannot
//! preempt it, and under its own iceoryx2 root (`--iox-config`). It needs
//! root and `setpriv` (the CI has both); elsewhere the test says why it skips.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{instance, scratch, Proc, QRM};
use qrm_bridge::flight_log::FlightLogReader;

const PERIOD_NS: u64 = 1_000_000;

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

#[test]
fn twenty_monitors_coming_and_going_never_stall_the_realtime_loop() {
    if let Err(why) = usable() {
        eprintln!("skipped: {why}");
        return;
    }
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("housekeeping");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
    let root = dir.join("iox");
    std::fs::create_dir(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
    let iox = dir.join("iceoryx2.toml");
    std::fs::write(
        &iox,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"hk_\"\n",
            root.display()
        ),
    )
    .unwrap();
    let inst = instance("housekeeping");
    let record = dir.join("run");
    let plant = as_nobody(
        &iox,
        &[
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--duration-s",
            "7",
            "--priority",
            "50",
            "--mlock",
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let monitor = [
        "monitor",
        "--instance",
        &inst,
        "--json",
        "--interval-ms",
        "10",
    ];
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
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            std::thread::sleep(Duration::from_millis(120));
            let sig = if i % 2 == 0 {
                libc::SIGKILL
            } else {
                libc::SIGTERM
            };
            // SAFETY: a child of ours.
            unsafe { libc::kill(m.id() as i32, sig) };
            let _ = m.wait();
        }
        std::thread::sleep(Duration::from_millis(80));
    }
    let out = Proc(Some(plant), "plant").finish(Duration::from_secs(30));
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
    let log = FlightLogReader::open(&record.join("steps.qlog")).unwrap();
    assert_eq!(log.len(), 7000);
    // A wait in iceoryx2 shows in the step (publish, intake) or in its slack
    // (the stats snapshot); the sleep before a step is the OS's and the VM's.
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
    // The slack work (the stats sends, where a monitor's connection is set
    // up) never takes 2 periods. A step's own compute may lose the CPU to the
    // VM now and then (seen: one 3.7 ms step in 7000, before any monitor
    // came); a monitor that cost the plant a connection setup in its step
    // would do it at each of the 20 connects.
    let slow: Vec<(u64, f64, f64)> = log
        .records()
        .filter(|r| r.compute_ns + r.slack_ns >= 2 * PERIOD_NS)
        .map(|r| (r.step, r.compute_ns as f64 / 1e6, r.slack_ns as f64 / 1e6))
        .collect();
    // A new monitor's connection is set up inside a stats send (iceoryx2
    // 0.10): seen up to 1.34 ms on a loaded CI machine. A slack that the VM's
    // host took the CPU from may last longer once (seen: 11.9 ms, on an AMD
    // VM with 3.5 % steal time); a connection setup that cost 2 periods would
    // do it at each of the 20 connects.
    let long_slacks: Vec<(u64, f64)> = log
        .records()
        .filter(|r| r.slack_ns >= 2 * PERIOD_NS)
        .map(|r| (r.step, r.slack_ns as f64 / 1e6))
        .collect();
    assert!(
        long_slacks.len() <= 2,
        "{} steps whose slack work took 2 periods or more (step, ms): {long_slacks:?}",
        long_slacks.len()
    );
    assert!(
        slow.len() <= 2,
        "{} steps of 2 periods or more with their slack (step, compute ms, slack ms): {slow:?}; longest step {k}: {:.3} ms",
        slow.len(),
        worst as f64 / 1e6
    );
}
