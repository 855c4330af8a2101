//! Ownership of a command source, visible both ways: a second client is
//! refused and told who owns the source; `--take-over` is explicit and the
//! client taken over is told; an e-stop request from any publisher, on any
//! command service, is obeyed and named.

mod common;

use std::time::Duration;

use common::{instance, scratch, Proc};

fn plant(inst: &str, record: &std::path::Path, damper: &str, seconds: &str) -> Proc {
    let rec = record.to_str().unwrap();
    common::demo_plant(&[
        "--instance",
        inst,
        "--record",
        rec,
        "--damper",
        damper,
        "--duration-s",
        seconds,
    ])
}

fn control(inst: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["control", "skyhook", "--instance", inst, "--wait", "poll"];
    args.extend_from_slice(extra);
    Proc::spawn("control", &args)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Waits until the plant's samples show an owner of cmd/damper.
fn settle() {
    std::thread::sleep(Duration::from_millis(400));
}

#[test]
fn a_second_controller_is_refused_naming_the_owner_and_take_over_is_explicit() {
    let dir = scratch("ownership");
    let inst = instance("own");
    let record = dir.join("run");
    let p = plant(&inst, &record, "external", "4");
    let first = control(&inst, &[]);
    let first_pid = first.pid();
    settle();
    // A second controller: its commands are dropped, the samples name the
    // first one, and it fails within the grace instead of "answering" for the
    // whole run.
    let second = control(&inst, &[]).finish(Duration::from_secs(10));
    let err = text(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ClientError::NotOwner") && err.contains(&format!("process {first_pid} owns")),
        "{err}"
    );
    // Taking over is explicit: the third one takes the source, the first is told.
    let third = control(&inst, &["--take-over"]);
    let third_pid = third.pid();
    let first = first.finish(Duration::from_secs(10));
    let err = text(&first.stderr);
    assert_eq!(first.status.code(), Some(1), "{err}");
    assert!(
        err.contains("ClientError::TakenOver")
            && err.contains(&format!("process {third_pid} took cmd/damper over")),
        "{err}"
    );
    let third = third.finish(Duration::from_secs(10));
    assert!(third.status.success(), "{}", text(&third.stderr));
    assert!(text(&third.stdout).contains("ended: final sample"));
    let out = p.finish(Duration::from_secs(20));
    assert!(out.status.success(), "{}", text(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = &summary["counts"]["damper"];
    assert_eq!(d["taken_over"], 1, "{d}");
    assert!(d["foreign_publisher"].as_u64().unwrap() > 100, "{d}");
}

fn estop_against(damper: &str, service: &str, owner_named: bool) {
    let dir = scratch(&format!("estop-{damper}-{service}"));
    let inst = instance(&format!("estop-{damper}-{service}"));
    let record = dir.join("run");
    let p = plant(&inst, &record, damper, "20");
    let ctl = (damper == "external").then(|| control(&inst, &[]));
    settle();
    let estop = Proc::spawn(
        "estop",
        &["estop", "--instance", &inst, "--service", service],
    );
    let estop_pid = estop.pid();
    let e = estop.finish(Duration::from_secs(10));
    assert!(e.status.success(), "{}", text(&e.stderr));
    let out = p.finish(Duration::from_secs(10));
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
        let c = c.finish(Duration::from_secs(10));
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
