//! Ownership of a command source, visible both ways: a second client is
//! refused and told who owns the source; `--take-over` is explicit and the
//! client taken over is told; an e-stop request from any publisher, on any
//! command service, is obeyed and named.

use crate::common;

use std::path::Path;

use common::{instance, scratch, signal, wait_owner, Owned, Proc, START_LIMIT};

/// A realtime plant of the demo scenario whose external sources keep their
/// owner however long it is starved on a loaded machine (the timeout that
/// would release a silent owner is a minute): who owns a source changes
/// here only by what the test does.
fn plant(inst: &str, dir: &Path, damper: &str, seconds: &str) -> Proc {
    let cfg = dir.join("plant.toml");
    std::fs::write(
        &cfg,
        "[limits.road]\ntimeout_ms = 60000.0\n[limits.damper]\ntimeout_ms = 60000.0\n",
    )
    .unwrap();
    common::demo_plant(&[
        "--config",
        cfg.to_str().unwrap(),
        "--instance",
        inst,
        "--record",
        dir.join("run").to_str().unwrap(),
        "--damper",
        damper,
        "--duration-s",
        seconds,
    ])
}

fn control(inst: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["control", "skyhook", "--instance", inst, "--wait", "event"];
    args.extend_from_slice(extra);
    Proc::spawn("control", &args)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn a_second_controller_is_refused_naming_the_owner_and_take_over_is_explicit() {
    let dir = scratch("ownership");
    let inst = instance("own");
    // Long enough for any machine; it is stopped once the test has seen it all.
    let p = plant(&inst, &dir, "external", "60");
    let first = control(&inst, &[]);
    let first_pid = first.pid();
    wait_owner(&inst, Owned::Damper, first_pid);
    // A second controller: its commands are dropped, the samples name the
    // first one, and it fails within the grace instead of "answering" for the
    // whole run.
    let second = control(&inst, &[]);
    let second_pid = second.pid();
    let second = second.finish(START_LIMIT);
    let err = text(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ClientError::NotOwner") && err.contains(&format!("process {first_pid} owns")),
        "{err}"
    );
    // Taking over is explicit: the third one takes the source, the first is told.
    let third = control(&inst, &["--take-over"]);
    let third_pid = third.pid();
    let first = first.finish(START_LIMIT);
    let err = text(&first.stderr);
    assert_eq!(first.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ClientError::TakenOver")
            && err.contains(&format!("process {third_pid} took cmd/damper over")),
        "{err}"
    );
    wait_owner(&inst, Owned::Damper, third_pid);
    signal(p.pid(), 15);
    let third = third.finish(START_LIMIT);
    assert!(third.status.success(), "{}", text(&third.stderr));
    assert!(text(&third.stdout).contains("ended: final sample"));
    let out = p.finish(START_LIMIT);
    let plant_err = text(&out.stderr);
    assert!(out.status.success(), "{plant_err}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["end"]["reason"], "stopped");
    let d = &summary["counts"]["damper"];
    assert_eq!(d["taken_over"], 1, "{d}");
    // The second one sent before it gave up (its grace counts samples after
    // its first command), and the plant said whose commands it dropped.
    assert!(d["foreign_publisher"].as_u64().unwrap() >= 1, "{d}");
    assert!(
        plant_err.contains(&format!(
            "a second damper publisher (process {second_pid}) is sending while the owner (process {first_pid}) is alive"
        )),
        "{plant_err}"
    );
    assert!(
        plant_err.contains(&format!(
            "process {third_pid} takes the damper source over from process {first_pid}"
        )),
        "{plant_err}"
    );
}

fn estop_against(damper: &str, service: &str, owner_named: bool) {
    let dir = scratch(&format!("estop-{damper}-{service}"));
    let inst = instance(&format!("estop-{damper}-{service}"));
    // The e-stop ends the run; its length is only a bound.
    let p = plant(&inst, &dir, damper, "60");
    let ctl = (damper == "external").then(|| control(&inst, &[]));
    match &ctl {
        // The e-stop comes from a publisher other than the source's owner.
        Some(c) => wait_owner(&inst, Owned::Damper, c.pid()),
        None => {
            common::wait_steps(&inst, 1);
        }
    }
    let estop = Proc::spawn(
        "estop",
        &["estop", "--instance", &inst, "--service", service],
    );
    let estop_pid = estop.pid();
    let e = estop.finish(START_LIMIT);
    assert!(e.status.success(), "{}", text(&e.stderr));
    let out = p.finish(START_LIMIT);
    assert_eq!(
        out.status.code(),
        Some(1),
        "an e-stop exits 1: {}",
        text(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cause = summary["end"]["cause"].as_str().unwrap();
    assert_eq!(summary["end"]["reason"], "e_stop");
    assert!(
        cause.contains(&format!("cmd/{service} by process {estop_pid}")),
        "{cause}"
    );
    assert_eq!(
        cause.contains("not the source's owner"),
        !owner_named,
        "{cause}"
    );
    assert_eq!(summary["counts"][service]["estop_requests"], 1);
    if let Some(c) = ctl {
        // The controller sees the final sample and ends cleanly.
        let c = c.finish(START_LIMIT);
        assert!(c.status.success(), "{}", text(&c.stderr));
    }
}

#[test]
fn an_estop_from_a_publisher_that_does_not_own_the_source_is_obeyed() {
    estop_against("external", "damper", false);
}

#[test]
fn an_estop_on_the_service_of_an_internal_source_is_obeyed() {
    estop_against("internal", "road", false);
}
