//! Across hosts (`qrm link`, built with `--features zenoh`): two iceoryx2
//! domains on this machine that share nothing (their own root folder and
//! prefix), each with its own `qrm link`, Zenoh between them over loopback.
//! The plant runs in domain A; the rig and the controller in domain B.
#![cfg(feature = "zenoh")]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::common;

use common::{check, instance, scratch, Proc};
use qrm_bridge::flight_log::{record_bits, FlightLogReader};

/// The tests of this file one at a time: each runs a plant, two links and
/// clients, two Zenoh sessions among them, on what may be a 2-core machine.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Held for a test: the file's lock, and the shared memory of both domains,
/// removed when it ends (fields drop in order: the lock goes last).
struct Serial {
    _domains: [common::ShmPrefix; 2],
    _lock: std::sync::MutexGuard<'static, ()>,
}

fn serial() -> Serial {
    let lock = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let prefix = |side: &str| common::ShmPrefix(format!("t{}{side}_", std::process::id()));
    Serial {
        _domains: [prefix("a"), prefix("b")],
        _lock: lock,
    }
}

/// The hang guard of anything that crosses the link: a round trip takes
/// a fraction of a millisecond; this is for a machine loaded many times over.
const ACROSS_LIMIT: Duration = Duration::from_secs(120);
/// The same, as the plant's and the clients' flags take it.
const ACROSS_LIMIT_S: &str = "120";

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

/// Stops a `qrm link` with SIGTERM, checks it exits 0, and returns what it
/// said on stderr.
fn stop_link(p: Proc) -> String {
    common::signal(p.pid(), 15);
    let out = p.finish(Duration::from_secs(60));
    let said = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "qrm link on SIGTERM: {} {said}",
        out.status
    );
    said
}

fn summary(out: &str) -> serde_json::Value {
    serde_json::from_str(out).expect("summary.json on stdout")
}

/// The newest stats snapshot of the plant on `inst` in domain `iox`, as
/// `qrm monitor --json` prints it (it waits for the plant to appear).
fn stats_in(iox: &Path, inst: &str) -> serde_json::Value {
    let out = Command::new(common::QRM)
        .arg("--iox-config")
        .arg(iox)
        .args(["monitor", "--instance", inst, "--json", "--count", "1"])
        .args(["--interval-ms", "10", "--timeout-s", ACROSS_LIMIT_S])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let text = check(&out, "monitor");
    serde_json::from_str(text.lines().next().expect("a snapshot")).unwrap()
}

/// Polls [`stats_in`] until a snapshot satisfies `ready`; returns it.
fn wait_stats_in(
    iox: &Path,
    inst: &str,
    what: &str,
    ready: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    common::wait_for(what, ACROSS_LIMIT, || {
        let v = stats_in(iox, inst);
        ready(&v).then_some(v)
    })
}

/// Damper commands the plant applied so far, by its snapshot.
fn applied(stats: &serde_json::Value) -> u64 {
    stats["histograms"]["command_age_damper_steps"]["count"]
        .as_u64()
        .unwrap()
}

fn in_fallback(stats: &serde_json::Value) -> bool {
    stats["flags"].as_str().unwrap().contains("fallback")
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
    // Every wait across the link is a hang guard only: the links' discovery
    // and each round trip may take long on a loaded machine, and lockstep
    // waits for them.
    let waits = [
        "--connect-timeout-s",
        ACROSS_LIMIT_S,
        "--timeout-s",
        ACROSS_LIMIT_S,
    ];
    let mut rig_args = vec![
        "rig",
        "--instance",
        &inst,
        "--scenario",
        scenario,
        "--wait",
        "poll",
    ];
    rig_args.extend_from_slice(&waits);
    let rig = spawn_in("rig", &b, &rig_args);
    let mut ctl_args = law.to_vec();
    ctl_args.insert(0, "control");
    // The controller waits on `tick` (the rig polls): the tick the link
    // rings must follow the sample it brought in, or the controller waits
    // for a sample that is there already (until the plant republishes it).
    ctl_args.extend_from_slice(&["--instance", &inst, "--wait", "event"]);
    ctl_args.extend_from_slice(&waits);
    let ctl = spawn_in("control", &b, &ctl_args);
    let record = dir.join("remote");
    let limit_ms = (ACROSS_LIMIT.as_millis()).to_string();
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
            "--connect-timeout-s",
            ACROSS_LIMIT_S,
            "--lockstep-timeout-ms",
            &limit_ms,
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let v = summary(&check(&plant.finish(Duration::from_secs(600)), "plant"));
    check(&rig.finish(ACROSS_LIMIT), "rig");
    let ctl_out = check(&ctl.finish(ACROSS_LIMIT), "control");
    stop_link(link_a);
    stop_link(link_b);
    assert_eq!(v["end"]["reason"], "completed", "{v}");
    assert_eq!(v["trajectory_rows"], v["steps_planned"]);
    let remote = std::fs::read(record.join("trajectory.csv")).unwrap();
    assert_eq!(String::from_utf8_lossy(&remote).lines().count(), 5_001);
    assert!(
        remote == local,
        "the run across the link differs from the local one"
    );
    // The controller on B saw itself as the owner through the relay.
    assert!(ctl_out.contains("samples answered"), "{ctl_out}");
    assert_eq!(v["counts"]["damper"]["foreign_publisher"], 0, "{v}");
    eprintln!(
        "round trips across the link [ns]: {}",
        v["histograms"]["round_trip_damper_ns"]
    );
}

/// A realtime plant in A and the skyhook in B, until `mid_run` (given
/// domain A, link B, domain B, the instance and the endpoint, returning
/// link B or a new one) has seen what it needs; then the plant is stopped.
/// Checks that the summary's counts agree with each other and with the
/// flight log; returns the summary.
fn realtime_across(
    test: &str,
    mid_run: impl FnOnce(&Path, Proc, &Path, &str, &str) -> Proc,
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
            "--wait",
            "event",
            "--connect-timeout-s",
            ACROSS_LIMIT_S,
            "--timeout-s",
            ACROSS_LIMIT_S,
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
            ACROSS_LIMIT_S,
            "--record",
            record.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let link_b = mid_run(&a, link_b, &b, &inst, &endpoint);
    common::signal(plant.pid(), 15);
    let v = summary(&check(&plant.finish(Duration::from_secs(60)), "plant"));
    let ctl_out = check(&ctl.finish(ACROSS_LIMIT + ACROSS_LIMIT), "control");
    stop_link(link_a);
    stop_link(link_b);
    assert_eq!(v["end"]["reason"], "stopped", "{v}");
    assert!(ctl_out.contains("samples answered"), "{ctl_out}");
    // What the counts say is what the log says.
    let log = FlightLogReader::open(&record.join("steps.qlog")).unwrap();
    let rows = std::fs::read_to_string(record.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(serde_json::json!(rows), v["steps"], "rows == steps");
    assert_eq!(v["steps"], log.len(), "records == steps");
    let d = &v["counts"]["damper"];
    let (mut fallback, mut entered, mut left, mut fresh) = (0u64, 0u64, 0u64, 0u64);
    let mut was = false;
    for r in log.records() {
        let now = r.bits & record_bits::DAMPER_FALLBACK != 0;
        fallback += u64::from(now);
        entered += u64::from(now && !was);
        left += u64::from(was && !now);
        fresh += u64::from(r.bits & record_bits::DAMPER_FRESH != 0);
        was = now;
    }
    assert_eq!(d["fallback_steps"], fallback, "{d}");
    assert_eq!(d["timeouts"], entered, "{d}");
    assert_eq!(d["recoveries"], left, "{d}");
    assert_eq!(
        v["histograms"]["command_age_damper_steps"]["count"], fresh,
        "{v}"
    );
    assert!(d["accepted"].as_u64().unwrap() >= fresh, "{d}");
    assert!(d["received"].as_u64().unwrap() >= d["accepted"].as_u64().unwrap());
    // How late the commands came is a timing: printed, not judged (it is
    // `qrm bench loop --via zenoh`'s).
    eprintln!(
        "command age across the link [steps]: {}; {} timeouts, {} steps in fallback",
        v["histograms"]["command_age_damper_steps"], d["timeouts"], d["fallback_steps"]
    );
    v
}

#[test]
fn realtime_across_the_link_applies_the_remote_controllers_commands() {
    let _serial = serial();
    let v = realtime_across("lkrt", |a, link_b, _, inst, _| {
        wait_stats_in(a, inst, "500 commands applied from across the link", |s| {
            applied(s) >= 500
        });
        link_b
    });
    let d = &v["counts"]["damper"];
    assert!(
        v["histograms"]["command_age_damper_steps"]["count"]
            .as_u64()
            .unwrap()
            >= 500,
        "{v}"
    );
    // One relay publishes for the remote controller: nothing is foreign.
    assert_eq!(d["foreign_publisher"], 0, "{d}");
}

#[test]
fn killing_and_restarting_the_remote_link_sends_the_plant_to_fallback_and_back() {
    let _serial = serial();
    let v = realtime_across("lkkill", |a, link_b, b, inst, endpoint| {
        wait_stats_in(a, inst, "commands applied from across the link", |s| {
            applied(s) >= 100
        });
        let mut link_b = link_b;
        let mut child = link_b.0.take().unwrap();
        child.kill().unwrap();
        child.wait().unwrap();
        wait_stats_in(
            a,
            inst,
            "the damper in fallback without its link",
            in_fallback,
        );
        let link_b = link(b, inst, "--connect", endpoint);
        wait_stats_in(
            a,
            inst,
            "the damper back from fallback with a new link",
            |s| !in_fallback(s),
        );
        link_b
    });
    let d = &v["counts"]["damper"];
    // Seen above: in fallback, then out of it.
    assert!(d["timeouts"].as_u64().unwrap() >= 1, "{v}");
    assert!(d["recoveries"].as_u64().unwrap() >= 1, "{v}");
    assert!(d["fallback_steps"].as_u64().unwrap() >= 1, "{v}");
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
    // Checked before Zenoh sees it: the form, and no source file of Zenoh's.
    assert!(
        err.contains("the form is tcp/HOST:PORT") && !err.contains(".rs:"),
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
    let mut first = link(&a, "lkflags", "--listen", &endpoint);
    // Said once its Zenoh session is open, listening.
    first.wait_stderr("qrm link: instance lkflags on Zenoh", ACROSS_LIMIT);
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

#[test]
fn a_link_says_when_no_peer_came_and_when_one_connects() {
    let _serial = serial();
    let dir = scratch("link-peers");
    let (a, b) = (domain(&dir, "a"), domain(&dir, "b"));
    let inst = instance("lkpeers");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // The clients' side first, with nothing to connect to until it says so.
    let mut link_b = link(&b, &inst, "--connect", &endpoint);
    let no_peer = format!(
        "no Zenoh peer after 3s (connecting to {endpoint}); is the other host's `qrm link` running"
    );
    link_b.wait_stderr(&no_peer, ACROSS_LIMIT);
    let link_a = link(&a, &inst, "--listen", &endpoint);
    let says = |text: &str, end: &str| {
        text.lines()
            .any(|l| l.starts_with("qrm link: Zenoh peer ") && l.ends_with(end))
    };
    let connected = |p: &Proc| {
        common::wait_for("a link saying its peer connected", ACROSS_LIMIT, || {
            says(&p.stderr_now(), " connected").then_some(())
        })
    };
    connected(&link_a);
    connected(&link_b);
    let said_a = stop_link(link_a);
    common::wait_for("link B saying its peer is gone", ACROSS_LIMIT, || {
        says(
            &link_b.stderr_now(),
            " gone; nothing crosses until a peer is back",
        )
        .then_some(())
    });
    let said_b = stop_link(link_b);
    // Each says it has no peer (if it waited that long) only before it has
    // one: the listening side, started once the other was trying, too.
    for said in [&said_a, &said_b] {
        let connected = said
            .lines()
            .position(|l| l.starts_with("qrm link: Zenoh peer ") && l.ends_with(" connected"));
        let alone = said.lines().position(|l| l.contains("no Zenoh peer"));
        assert!(connected.is_some(), "{said}");
        assert!(alone.is_none_or(|l| l < connected.unwrap()), "{said}");
    }
    assert!(said_b.contains(&no_peer), "{said_b}");
}
