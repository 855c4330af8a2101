//! Across hosts (`qrm link`, built with `--features zenoh`): two iceoryx2
//! domains on this machine that share nothing (their own root folder and
//! prefix), each with its own `qrm link`, Zenoh between them over loopback.
//! The plant runs in domain A; the rig and the controller in domain B.
#![cfg(feature = "zenoh")]

use std::path::{Path, PathBuf};
use std::time::Duration;

mod common;

use common::{check, instance, scratch, Proc};
use qrm_bridge::flight_log::{FlightLogReader, NONE_NS};

/// The tests of this file one at a time: each runs a plant, two links and
/// clients, and two of them judge realtime figures on a 2-core machine.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A free TCP port on loopback.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The iceoryx2 configuration of one domain in `dir`.
fn domain(dir: &Path, side: &str) -> PathBuf {
    let root = dir.join(format!("iox-{side}"));
    std::fs::create_dir_all(&root).unwrap();
    let file = dir.join(format!("iox-{side}.toml"));
    std::fs::write(
        &file,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"t{}{side}_\"\n",
            root.display(),
            std::process::id()
        ),
    )
    .unwrap();
    file
}

/// `qrm --iox-config IOX ARGS...`.
fn spawn_in(role: &'static str, iox: &Path, args: &[&str]) -> Proc {
    let mut all = vec!["--iox-config", iox.to_str().unwrap()];
    all.extend_from_slice(args);
    Proc::spawn(role, &all)
}

fn link(iox: &Path, inst: &str, flag: &str, endpoint: &str) -> Proc {
    spawn_in("link", iox, &["link", "--instance", inst, flag, endpoint])
}

/// Two "hosts": iceoryx2 domains A and B in `dir`, a link on each, joined
/// over loopback, for instance `instance(test)`.
struct Hosts {
    a: PathBuf,
    b: PathBuf,
    inst: String,
    endpoint: String,
    link_a: Proc,
    link_b: Proc,
}

fn two_hosts(dir: &Path, test: &str) -> Hosts {
    let (a, b) = (domain(dir, "a"), domain(dir, "b"));
    let inst = instance(test);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let link_a = link(&a, &inst, "--listen", &endpoint);
    let link_b = link(&b, &inst, "--connect", &endpoint);
    Hosts {
        a,
        b,
        inst,
        endpoint,
        link_a,
        link_b,
    }
}

/// Stops a `qrm link` with SIGTERM and checks it exits 0.
fn stop_link(mut p: Proc) {
    common::signal(p.0.as_ref().unwrap().id(), 15);
    let out = p.0.take().unwrap().wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "qrm link on SIGTERM: {} {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

fn summary(out: &str) -> serde_json::Value {
    serde_json::from_str(out).expect("summary.json on stdout")
}

#[test]
fn lockstep_across_the_link_equals_the_local_lockstep_run_bit_for_bit() {
    let _serial = serial();
    let dir = scratch("link-lockstep");
    let scenario = "config/scenarios/demo.toml";
    let law = ["skyhook", "--c-sky-n-s-m", "2000", "--max-torque-nm", "400"];
    let (local, _) = common::lockstep_run("lkl", scenario, &law, &dir.join("local"));
    let local = std::fs::read(local.join("trajectory.csv")).unwrap();

    let Hosts {
        a,
        b,
        inst,
        link_a,
        link_b,
        ..
    } = two_hosts(&dir, "lk");
    let rig = spawn_in(
        "rig",
        &b,
        &[
            "rig",
            "--instance",
            &inst,
            "--scenario",
            scenario,
            "--wait",
            "poll",
            "--connect-timeout-s",
            "60",
        ],
    );
    let mut ctl_args = law.to_vec();
    ctl_args.insert(0, "control");
    // The controller waits on `tick` (the rig polls): the tick the link
    // rings must follow the sample it brought in.
    ctl_args.extend_from_slice(&[
        "--instance",
        &inst,
        "--wait",
        "event",
        "--connect-timeout-s",
        "60",
    ]);
    let ctl = spawn_in("control", &b, &ctl_args);
    let record = dir.join("remote");
    let plant = spawn_in(
        "plant",
        &a,
        &[
            "plant",
            "--scenario",
            scenario,
            "--instance",
            &inst,
            "--mode",
            "lockstep",
            "--road",
            "external",
            "--damper",
            "external",
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let v = summary(&check(&plant.finish(Duration::from_secs(240)), "plant"));
    check(&rig.finish(Duration::from_secs(20)), "rig");
    let ctl_out = check(&ctl.finish(Duration::from_secs(20)), "control");
    stop_link(link_a);
    stop_link(link_b);
    assert_eq!(v["end"]["reason"], "completed", "{v}");
    assert_eq!(v["trajectory_rows"], v["steps_planned"]);
    // No answer waited for the plant's repeat after the start (a tick that
    // overtook its sample stalled an event-waiting client until then).
    let log = FlightLogReader::open(&record.join("steps.qlog")).unwrap();
    let repeated: Vec<u64> = log
        .records()
        .skip(1)
        .filter(|r| {
            [r.road_round_trip_ns, r.damper_round_trip_ns]
                .iter()
                .any(|&ns| ns != NONE_NS && ns >= 20_000_000)
        })
        .map(|r| r.step)
        .collect();
    // A VM whose host takes its CPUs for milliseconds now and then (3.5 %
    // steal time seen) delays a few answers past the repeat, in a cluster
    // (seen: 7 of 5000); the overtaken tick stalled one step in every few.
    assert!(
        repeated.len() <= 10,
        "steps answered only after a repeat: {repeated:?}"
    );
    let remote = std::fs::read(record.join("trajectory.csv")).unwrap();
    assert_eq!(String::from_utf8_lossy(&remote).lines().count(), 5_001);
    assert!(
        remote == local,
        "the run across the link differs from the local one"
    );
    // The controller on B saw itself as the owner through the relay.
    assert!(ctl_out.contains("samples answered"), "{ctl_out}");
    assert_eq!(v["counts"]["damper"]["foreign_publisher"], 0, "{v}");
}

/// A realtime plant in A and the skyhook in B: `(summary, controller's stdout)`.
/// `mid_run` runs while the plant does, given link B, and returns it (or a
/// new one).
fn realtime_across(
    test: &str,
    seconds: &str,
    mid_run: impl FnOnce(Proc, &Path, &str, &str) -> Proc,
) -> serde_json::Value {
    let dir = scratch(test);
    let Hosts {
        a,
        b,
        inst,
        endpoint,
        link_a,
        link_b,
    } = two_hosts(&dir, test);
    let ctl = spawn_in(
        "control",
        &b,
        &[
            "control",
            "skyhook",
            "--instance",
            &inst,
            "--connect-timeout-s",
            "60",
            "--timeout-s",
            "20",
        ],
    );
    let record = dir.join("run");
    let plant = spawn_in(
        "plant",
        &a,
        &[
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--damper",
            "external",
            "--duration-s",
            seconds,
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let link_b = mid_run(link_b, &b, &inst, &endpoint);
    let v = summary(&check(&plant.finish(Duration::from_secs(120)), "plant"));
    check(&ctl.finish(Duration::from_secs(30)), "control");
    stop_link(link_a);
    stop_link(link_b);
    let rows = std::fs::read_to_string(record.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(v["end"]["reason"], "completed", "{v}");
    assert_eq!(serde_json::json!(rows), v["steps"], "rows == steps");
    assert_eq!(v["steps"], v["steps_planned"], "{v}");
    v
}

#[test]
fn realtime_across_the_link_never_enters_the_fallback() {
    let _serial = serial();
    let v = realtime_across("lkrt", "5", |link_b, _, _, _| link_b);
    let d = &v["counts"]["damper"];
    assert_eq!(d["timeouts"], 0, "{v}");
    assert_eq!(d["fallback_steps"], 0, "{v}");
    // Latest-value commands: a sample that comes bunched with the next is
    // answered once. On a 2-core VM whose wake-ups from sleep take 80-100 us
    // (p50) and whose host steals its CPUs now and then, 29-90 % of the
    // 5000 samples were answered; commands keep flowing all the same (no
    // timeout above). A relay that passed only now and then would not.
    assert!(d["accepted"].as_u64().unwrap() >= 500, "{d}");
    // Command age in steps is a timing: reported, not asserted (the goal,
    // >= 99 % with age <= 2, is `qrm bench loop --via zenoh`'s).
    eprintln!(
        "command age across the link [steps]: {}",
        v["histograms"]["command_age_damper_steps"]
    );
}

#[test]
fn killing_and_restarting_the_remote_link_sends_the_plant_to_fallback_and_back() {
    let _serial = serial();
    let v = realtime_across("lkkill", "8", |link_b, b, inst, endpoint| {
        std::thread::sleep(Duration::from_secs(3));
        let mut link_b = link_b;
        let mut child = link_b.0.take().unwrap();
        child.kill().unwrap();
        child.wait().unwrap();
        std::thread::sleep(Duration::from_millis(700));
        link(b, inst, "--connect", endpoint)
    });
    let d = &v["counts"]["damper"];
    assert!(d["timeouts"].as_u64().unwrap() >= 1, "{v}");
    assert!(d["recoveries"].as_u64().unwrap() >= 1, "{v}");
    // About 0.7 s without commands, at 1 kHz, in fallback; then applied again.
    let fallback = d["fallback_steps"].as_u64().unwrap();
    assert!(
        (300..4000).contains(&fallback),
        "{fallback} fallback steps: {v}"
    );
    // As in the run above: at least a tenth of the steps answered.
    assert!(d["accepted"].as_u64().unwrap() >= 800, "{d}");
}

#[test]
fn bad_link_flags_are_refused_naming_the_flag() {
    let _serial = serial();
    let dir = scratch("link-flags");
    let a = domain(&dir, "a");
    let o = std::process::Command::new(common::QRM)
        .args([
            "--iox-config",
            a.to_str().unwrap(),
            "link",
            "--instance",
            "x",
            "--connect",
            "nonsense",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--connect nonsense"), "{err}");
    // Zenoh's message, not its source file.
    assert!(
        err.contains("Endpoints must be of the form") && !err.contains(".rs:"),
        "{err}"
    );
    let o = std::process::Command::new(common::QRM)
        .args(["link", "--instance", "a/b"])
        .output()
        .unwrap();
    assert_ne!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("InvalidInstance"));
    // The same endpoint twice: the second link cannot listen on it.
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let first = link(&a, "lkflags", "--listen", &endpoint);
    std::thread::sleep(Duration::from_millis(500));
    let o = std::process::Command::new(common::QRM)
        .args([
            "--iox-config",
            a.to_str().unwrap(),
            "link",
            "--instance",
            "lkflags2",
            "--listen",
            &endpoint,
        ])
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("Zenoh session did not open") && !err.contains(".rs:"),
        "{err}"
    );
    stop_link(first);
}

/// Stops a `qrm link` with SIGTERM and returns what it said on stderr.
fn stop_link_saying(mut p: Proc) -> String {
    common::signal(p.0.as_ref().unwrap().id(), 15);
    let out = p.0.take().unwrap().wait_with_output().unwrap();
    assert!(out.status.success(), "qrm link on SIGTERM: {}", out.status);
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_link_says_when_no_peer_came_and_when_one_connects() {
    let _serial = serial();
    let dir = scratch("link-peers");
    let (a, b) = (domain(&dir, "a"), domain(&dir, "b"));
    let inst = instance("lkpeers");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // The clients' side first, with nothing to connect to for 4.5 s.
    let link_b = link(&b, &inst, "--connect", &endpoint);
    std::thread::sleep(Duration::from_millis(4500));
    let link_a = link(&a, &inst, "--listen", &endpoint);
    // Reconnects are tried every second at most; discovery runs at least as often.
    std::thread::sleep(Duration::from_millis(3000));
    let said_a = stop_link_saying(link_a);
    std::thread::sleep(Duration::from_millis(1500));
    let said_b = stop_link_saying(link_b);
    assert!(
        said_b.contains(&format!(
            "no Zenoh peer after 3s (connecting to {endpoint}); is the other host's `qrm link` running"
        )),
        "{said_b}"
    );
    let says = |text: &str, end: &str| {
        text.lines()
            .any(|l| l.starts_with("qrm link: Zenoh peer ") && l.ends_with(end))
    };
    assert!(says(&said_b, " connected"), "{said_b}");
    assert!(
        says(&said_b, " gone; nothing crosses until a peer is back"),
        "{said_b}"
    );
    // The listening side had its peer at once: it never said it had none.
    assert!(
        says(&said_a, " connected") && !said_a.contains("no Zenoh peer"),
        "{said_a}"
    );
}
