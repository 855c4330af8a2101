//! `qrm bench loop`: the full control loop (plant -> controller process ->
//! plant) beside raw ping-pongs of the same payload sizes between two
//! processes over iceoryx2, UDP loopback and a Unix datagram socket, in one
//! run, with the same wait strategy. The baselines are this repo's own.

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use qrm_bridge::clock::monotonic_ns;
use qrm_bridge::ports::{send_and_loan_next, send_in};
use qrm_bridge::wire::{DamperCommand, SensorSample, PROTOCOL_VERSION};
use qrm_plant::error::show_number;
use serde_json::{json, Value};

use super::args::{BenchJitterArgs, BenchLoopArgs, BenchServeArgs, BenchThroughputArgs};

/// Ping: a sensor sample's size; pong: a damper command's, as in the loop.
const PING: usize = std::mem::size_of::<SensorSample>();
const PONG: usize = std::mem::size_of::<DamperCommand>();

pub(super) fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("static bounds")
}

fn stats(h: &Histogram<u64>) -> Value {
    json!({"count": h.len(), "p50_ns": h.value_at_quantile(0.5), "p90_ns": h.value_at_quantile(0.9),
           "p99_ns": h.value_at_quantile(0.99), "p999_ns": h.value_at_quantile(0.999),
           "p9999_ns": h.value_at_quantile(0.9999), "max_ns": h.max()})
}

pub(super) fn poll_wait(poll: bool, spins: &mut u32) {
    if poll {
        *spins += 1;
        if *spins > 64 {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Paces the pings at the loop's rate in realtime; back to back in lockstep.
pub(super) struct Pace {
    period_ns: u64,
    next: u64,
}

impl Pace {
    /// Every `period_ns` (0: back to back).
    pub(super) fn new(period_ns: u64) -> Pace {
        Pace { period_ns, next: 0 }
    }

    pub(super) fn wait(&mut self) {
        if self.period_ns == 0 {
            return;
        }
        if self.next == 0 {
            self.next = monotonic_ns() + self.period_ns;
        }
        while monotonic_ns() < self.next {
            std::thread::sleep(Duration::from_nanos(
                (self.next - monotonic_ns()).min(50_000),
            ));
        }
        self.next += self.period_ns;
    }
}

fn spawn_server(kind: &str, name: &str, wait: &str) -> Result<std::process::Child> {
    Command::new(std::env::current_exe()?)
        .args(["bench", "serve", kind, "--name", name, "--wait", wait])
        .stdout(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start the {kind} echo server"))
}

pub(super) fn first_line(child: &mut std::process::Child) -> Result<String> {
    let out = child.stdout.take().context("server stdout")?;
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line)?;
    Ok(line.trim().to_string())
}

type Factory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// A latest-value service `qrm-bench/<name>/<leg>` of `T`.
fn latest_value<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    leg: &str,
) -> Result<Factory<T>> {
    node.service_builder(&format!("qrm-bench/{name}/{leg}").as_str().try_into()?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))
}

/// The ping (sample-sized) and pong (command-sized) services.
fn iox_services(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<(Factory<SensorSample>, Factory<DamperCommand>)> {
    Ok((
        latest_value(node, name, "ping")?,
        latest_value(node, name, "pong")?,
    ))
}

/// The echo side, in its own process.
pub fn serve(a: &BenchServeArgs) -> Result<()> {
    let poll = a.wait == "poll";
    match a.kind.as_str() {
        "iox" => {
            let node = qrm_bridge::ports::node(&format!("qrm-bench-echo-{}", std::process::id()))?;
            let (ping, pong) = iox_services(&node, &a.name)?;
            let sub = ping
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let publ = pong
                .publisher_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            println!("ready");
            let mut last = u64::MAX;
            let mut spins = 0;
            let mut next = None;
            loop {
                let Some(s) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? else {
                    poll_wait(true, &mut spins);
                    continue;
                };
                let p = *s.payload();
                if p.step == last {
                    continue;
                }
                spins = 0;
                last = p.step;
                let c = DamperCommand {
                    version: PROTOCOL_VERSION,
                    answers_step: p.step,
                    seq: p.step + 1,
                    ..Default::default()
                };
                send_and_loan_next(&publ, &mut next, c).map_err(|e| anyhow::anyhow!(e))?;
                if p.flags != 0 {
                    return Ok(());
                }
            }
        }
        "udp" => {
            let sock = UdpSocket::bind("127.0.0.1:0")?;
            sock.set_nonblocking(poll)?;
            println!("{}", sock.local_addr()?);
            let mut buf = [0u8; PING];
            let mut spins = 0;
            loop {
                match sock.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        spins = 0;
                        sock.send_to(&buf[..PONG.min(n)], from)?;
                        if buf[4] != 0 {
                            return Ok(());
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        poll_wait(true, &mut spins)
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
        "unix" => {
            let path = std::env::temp_dir().join(format!("qrm-bench-{}.sock", a.name));
            let _ = std::fs::remove_file(&path);
            let sock = UnixDatagram::bind(&path)?;
            sock.set_nonblocking(poll)?;
            println!("{}", path.display());
            let mut buf = [0u8; PING];
            let mut spins = 0;
            loop {
                match sock.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        spins = 0;
                        if let Some(p) = from.as_pathname() {
                            sock.send_to(&buf[..PONG.min(n)], p)?;
                        }
                        if buf[4] != 0 {
                            let _ = std::fs::remove_file(&path);
                            return Ok(());
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        poll_wait(true, &mut spins)
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
        #[cfg(feature = "zenoh")]
        "zenoh" => {
            let endpoint = a
                .endpoint
                .as_deref()
                .ok_or_else(|| anyhow::anyhow!("bench serve zenoh needs --endpoint"))?;
            super::bench_zenoh::serve(a, endpoint)
        }
        other => bail!("`{other}` is not a transport: one of iox, udp, unix, zenoh"),
    }
}

fn ping_iox(name: &str, n: u64, poll: bool, period_ns: u64) -> Result<Histogram<u64>> {
    let node = qrm_bridge::ports::node(&format!("qrm-bench-ping-{}", std::process::id()))?;
    let (ping, pong) = iox_services(&node, name)?;
    let publ = ping
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let sub = pong
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut server = spawn_server("iox", name, if poll { "poll" } else { "event" })?;
    first_line(&mut server)?;
    let mut h = histogram();
    let mut pace = Pace::new(period_ns);
    let mut next = None;
    for i in 0..=n {
        pace.wait();
        let mut s = SensorSample::new();
        s.step = i;
        s.flags = u32::from(i == n);
        let t0 = monotonic_ns();
        // Resend until the echo side's subscriber is connected and answers.
        let mut sent_at = 0;
        let mut spins = 0;
        loop {
            if monotonic_ns() - sent_at > 50_000_000 {
                send_in(&publ, next.take(), s).map_err(|e| anyhow::anyhow!(e))?;
                sent_at = monotonic_ns();
            }
            match sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                Some(r) if r.payload().answers_step == i => break,
                _ => poll_wait(true, &mut spins),
            }
        }
        if i > 0 && i < n {
            h.saturating_record(monotonic_ns() - t0);
        }
        // Raw at its best, as the plant publishes: the next chunk loaned
        // between round trips.
        next = publ.loan_uninit().ok();
    }
    server.wait()?;
    Ok(h)
}

type SendFn = Box<dyn Fn(&[u8]) -> std::io::Result<usize>>;
type RecvFn = Box<dyn Fn(&mut [u8]) -> std::io::Result<usize>>;

fn ping_socket(
    kind: &str,
    name: &str,
    n: u64,
    poll: bool,
    period_ns: u64,
) -> Result<Histogram<u64>> {
    let mut server = spawn_server(kind, name, if poll { "poll" } else { "event" })?;
    let addr = first_line(&mut server)?;
    let mut h = histogram();
    let mut pace = Pace::new(period_ns);
    let mut ping = [0u8; PING];
    let mut pong = [0u8; PING];
    let mine = std::env::temp_dir().join(format!("qrm-bench-{name}-client.sock"));
    let udp;
    let unix;
    let (send, recv): (SendFn, RecvFn) = if kind == "udp" {
        udp = std::rc::Rc::new(UdpSocket::bind("127.0.0.1:0")?);
        udp.connect(&addr)?;
        udp.set_nonblocking(poll)?;
        let (a, b) = (udp.clone(), udp.clone());
        (Box::new(move |d| a.send(d)), Box::new(move |d| b.recv(d)))
    } else {
        let _ = std::fs::remove_file(&mine);
        unix = std::rc::Rc::new(UnixDatagram::bind(&mine)?);
        unix.connect(&addr)?;
        unix.set_nonblocking(poll)?;
        let (a, b) = (unix.clone(), unix.clone());
        (Box::new(move |d| a.send(d)), Box::new(move |d| b.recv(d)))
    };
    for i in 0..=n {
        pace.wait();
        ping[4] = u8::from(i == n);
        ping[8..16].copy_from_slice(&i.to_le_bytes());
        let t0 = monotonic_ns();
        send(&ping)?;
        let mut spins = 0;
        loop {
            match recv(&mut pong) {
                Ok(_) => break,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => poll_wait(true, &mut spins),
                Err(e) => return Err(e.into()),
            }
        }
        if i > 0 && i < n {
            h.saturating_record(monotonic_ns() - t0);
        }
    }
    server.wait()?;
    let _ = std::fs::remove_file(&mine);
    Ok(h)
}

/// The full loop, with `monitors` watching, a `params` flooder at
/// `flood_hz` (`dry`: sending nothing), and with `foxglove` the live view
/// served to a subscribed viewer.
fn full_loop(
    a: &BenchLoopArgs,
    wait: &str,
    monitors: u32,
    (flood_hz, dry): (f64, bool),
    foxglove: bool,
) -> Result<Value> {
    let exe = std::env::current_exe()?;
    let instance = format!("bench-loop-{}", std::process::id());
    let dir = std::env::temp_dir().join(&instance);
    let dur = a.duration_s.to_string();
    let rate = a.rate_hz.to_string();
    let scenario = super::demo::BuiltInScenario::write()?;
    let scenario_path = scenario.path().display().to_string();
    let mut args = vec![
        "plant",
        "--scenario",
        &scenario_path,
        "--instance",
        &instance,
        "--damper",
        "external",
        "--duration-s",
        &dur,
        "--json",
        "--no-plots",
    ];
    let dir_s = dir.to_string_lossy().to_string();
    args.extend(["--record", &dir_s]);
    if a.lockstep {
        args.extend(["--mode", "lockstep"]);
    } else {
        let plant_wait = match a.plant_wait {
            super::args::WaitArg::Sleep => "sleep",
            super::args::WaitArg::Spin => "spin",
            super::args::WaitArg::Hybrid => "hybrid",
        };
        args.extend(["--rate-hz", &rate, "--wait", plant_wait]);
    }
    let plant = Command::new(&exe)
        .args(&args)
        .stdout(Stdio::piped())
        .spawn()?;
    let ctl = Command::new(&exe)
        .args([
            "control",
            "passive",
            "--instance",
            &instance,
            "--wait",
            wait,
        ])
        .stdout(Stdio::null())
        .spawn()?;
    let watchers: Vec<std::process::Child> = (0..monitors)
        .map(|_| {
            Command::new(&exe)
                .args([
                    "monitor",
                    "--instance",
                    &instance,
                    "--json",
                    "--interval-ms",
                    "100",
                ])
                .stdout(Stdio::null())
                .spawn()
        })
        .collect::<std::io::Result<_>>()?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let fox_addr = format!("127.0.0.1:{port}");
    let fox_url = format!("ws://{fox_addr}");
    let live = if foxglove {
        let server = Command::new(&exe)
            .args(["monitor", "--instance", &instance, "--foxglove", &fox_addr])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        let viewer = Command::new(&exe)
            .args(["bench", "viewer", "--url", &fox_url])
            .stdout(Stdio::piped())
            .spawn()?;
        Some((server, viewer))
    } else {
        None
    };
    let flood_rate = flood_hz.to_string();
    let flooder = if flood_hz > 0.0 {
        let mut c = Command::new(&exe);
        c.args([
            "bench",
            "flood",
            "--instance",
            &instance,
            "--rate-hz",
            &flood_rate,
            "--duration-s",
            &dur,
        ]);
        if dry {
            c.arg("--dry");
        }
        Some(c.stdout(Stdio::piped()).spawn()?)
    } else {
        None
    };
    let out = plant.wait_with_output()?;
    let _ = ctl.wait_with_output();
    for w in watchers {
        let _ = w.wait_with_output();
    }
    let viewed: Value = match live {
        Some((server, viewer)) => {
            let _ = server.wait_with_output();
            serde_json::from_slice(&viewer.wait_with_output()?.stdout).unwrap_or(Value::Null)
        }
        None => Value::Null,
    };
    let flood: Value = match flooder {
        Some(f) => serde_json::from_slice(&f.wait_with_output()?.stdout).unwrap_or(Value::Null),
        None => Value::Null,
    };
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        bail!("the plant failed: {}", out.status);
    }
    let v: Value = serde_json::from_slice(&out.stdout)?;
    let h = &v["histograms"]["round_trip_damper_ns"];
    Ok(
        json!({"count": h["count"], "p50_ns": h["p50"], "p90_ns": h["p90"], "p99_ns": h["p99"],
              "p999_ns": h["p99_9"], "p9999_ns": h["p99_99"], "max_ns": h["max"],
              "steps": v["steps"], "achieved_rate_hz": v["achieved_rate_hz"],
              "compute_p99_ns": v["histograms"]["compute_ns"]["p99"],
              "tuning_requests_answered": v["counts"]["tuning"]["requests"], "flood": flood,
              "viewer_messages": viewed}),
    )
}

/// This machine as the reports name it: its cores and its kernel release.
fn machine() -> (usize, String) {
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    (cores, kernel.trim().to_string())
}

/// One row per named result: count, then p50 to max in µs.
fn round_trip_table(named: &[(&str, &Value)]) -> String {
    let mut rows = vec![qrm_view::table::percentile_header("round trip [us]")];
    for (name, v) in named {
        let us = |k: &str| format!("{:.2}", v[k].as_f64().unwrap_or(f64::NAN) / 1e3);
        rows.push(vec![
            name.to_string(),
            v["count"].to_string(),
            us("p50_ns"),
            us("p90_ns"),
            us("p99_ns"),
            us("p999_ns"),
            us("p9999_ns"),
            us("max_ns"),
        ]);
    }
    qrm_view::table::table(&rows)
}

/// `qrm bench loop`.
pub fn run_loop(a: &BenchLoopArgs) -> Result<()> {
    anyhow::ensure!(
        a.duration_s.is_finite() && a.duration_s > 0.0 && a.duration_s <= 3600.0,
        "--duration-s must be in (0, 3600]"
    );
    // Hybrid is the controller's: its baselines poll.
    let poll = a.wait != "event";
    anyhow::ensure!(
        a.flood_hz.is_finite() && (0.0..=1e6).contains(&a.flood_hz),
        "--flood-hz = {} is not allowed: must be in [0, 1e6] Hz",
        show_number(a.flood_hz)
    );
    if a.via.is_some() {
        return via_zenoh(a);
    }
    let lp = full_loop(a, &a.wait, 0, (0.0, false), false)?;
    let watched = if a.monitors > 0 {
        Some(full_loop(a, &a.wait, a.monitors, (0.0, false), false)?)
    } else {
        None
    };
    let viewed = if a.foxglove {
        Some(full_loop(a, &a.wait, 0, (0.0, false), true)?)
    } else {
        None
    };
    let (idle, flooded) = if a.flood_hz > 0.0 {
        (
            Some(full_loop(a, &a.wait, 0, (a.flood_hz, true), false)?),
            Some(full_loop(a, &a.wait, 0, (a.flood_hz, false), false)?),
        )
    } else {
        (None, None)
    };
    let n = lp["count"].as_u64().unwrap_or(1000).max(1000);
    let period_ns = if a.lockstep {
        0
    } else {
        (1e9 / a.rate_hz) as u64
    };
    let name = format!("b{}", std::process::id());
    let raw = ping_iox(&name, n, poll, period_ns)?;
    let udp = ping_socket("udp", &format!("{name}u"), n, poll, period_ns)?;
    let unix = ping_socket("unix", &format!("{name}x"), n, poll, period_ns)?;
    let (cores, kernel) = machine();
    let r =
        |k: &str| lp[k].as_f64().unwrap_or(f64::NAN) / stats(&raw)[k].as_f64().unwrap_or(f64::NAN);
    let out = json!({
        "loop": lp, "raw_iceoryx2": stats(&raw), "udp": stats(&udp), "unix": stats(&unix),
        "machine": {"cores": cores, "kernel": &kernel},
        "wait": a.wait, "mode": if a.lockstep { "lockstep" } else { "realtime" }, "rate_hz": if a.lockstep { Value::Null } else { json!(a.rate_hz) },
        "ratio_loop_to_raw": {"p50": r("p50_ns"), "p99": r("p99_ns")},
        "loop_with_monitors": watched.clone().unwrap_or(Value::Null), "monitors": a.monitors,
        "loop_with_flood": flooded.clone().unwrap_or(Value::Null), "flood_hz": a.flood_hz,
        "loop_with_idle_client": idle.clone().unwrap_or(Value::Null),
        "loop_with_foxglove_viewer": viewed.clone().unwrap_or(Value::Null),
    });
    if a.json {
        println!("{out}");
        return Ok(());
    }
    println!(
        "machine: {cores} cores, Linux {}; wait {}; {}",
        kernel,
        a.wait,
        if a.lockstep {
            "lockstep".to_string()
        } else {
            format!("realtime {} Hz, plant wait {:?}", a.rate_hz, a.plant_wait)
        }
    );
    let with = format!("loop with {} monitors", a.monitors);
    let flooded_name = format!("loop, params flood {} Hz", a.flood_hz);
    let idle_name = format!("loop, idle client {} Hz", a.flood_hz);
    let mut named = vec![("loop (plant -> controller -> plant)", &out["loop"])];
    if watched.is_some() {
        named.push((with.as_str(), &out["loop_with_monitors"]));
    }
    if viewed.is_some() {
        named.push((
            "loop, Foxglove view + viewer",
            &out["loop_with_foxglove_viewer"],
        ));
    }
    if flooded.is_some() {
        named.push((idle_name.as_str(), &out["loop_with_idle_client"]));
        named.push((flooded_name.as_str(), &out["loop_with_flood"]));
    }
    named.extend([
        ("raw iceoryx2", &out["raw_iceoryx2"]),
        ("UDP loopback", &out["udp"]),
        ("Unix datagram", &out["unix"]),
    ]);
    print!("{}", round_trip_table(&named));
    println!(
        "loop / raw iceoryx2: p50 {:.2}x (goal 1.3x), p99 {:.2}x (goal 2x)",
        r("p50_ns"),
        r("p99_ns")
    );
    if let Some(v) = &viewed {
        let p = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "Foxglove live view: the viewer got {}; loop p99 {:.2} us with it, {:.2} us without: {:.2}x (goal <= 1.2x)",
            v["viewer_messages"],
            p(v, "p99_ns") / 1e3,
            p(&lp, "p99_ns") / 1e3,
            p(v, "p99_ns") / p(&lp, "p99_ns"),
        );
    }
    if let (Some(f), Some(i)) = (&flooded, &idle) {
        let p = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "params flood: {} requests sent ({} refused by iceoryx2: the client's queue was full), {} answered by the plant",
            f["flood"]["sent"], f["flood"]["send_failed"], f["tuning_requests_answered"],
        );
        println!(
            "  loop p99: {:.2} us alone, {:.2} us beside the idle client, {:.2} us under the flood: \
             flood / idle client {:.2}x (the plant's own cost), flood / alone {:.2}x",
            p(&lp, "p99_ns") / 1e3,
            p(i, "p99_ns") / 1e3,
            p(f, "p99_ns") / 1e3,
            p(f, "p99_ns") / p(i, "p99_ns"),
            p(f, "p99_ns") / p(&lp, "p99_ns"),
        );
        println!(
            "  plant compute p99: {:.2} / {:.2} / {:.2} us",
            p(&lp, "compute_p99_ns") / 1e3,
            p(i, "compute_p99_ns") / 1e3,
            p(f, "compute_p99_ns") / 1e3,
        );
    }
    Ok(())
}

#[cfg(not(feature = "zenoh"))]
fn via_zenoh(_: &BenchLoopArgs) -> Result<()> {
    bail!("--via zenoh: this qrm was built without the `zenoh` feature; build it with `cargo build --release --features zenoh`")
}

/// `qrm bench loop --via zenoh`.
#[cfg(feature = "zenoh")]
fn via_zenoh(a: &BenchLoopArgs) -> Result<()> {
    let period_ns = if a.lockstep {
        0
    } else {
        (1e9 / a.rate_hz) as u64
    };
    // Hybrid is the controller's: its baselines poll.
    let poll = a.wait != "event";
    // This machine's figures move by 2x from one second to the next: the
    // loop and its baseline alternate, and the round of the median ratio is
    // the one shown.
    let hosts = super::bench_zenoh::Hosts::new(a.pin_hosts);
    // The one-host reference first, before any Zenoh runtime thread of this
    // process exists.
    let steps = if a.lockstep {
        (a.duration_s * 1000.0) as u64
    } else {
        (a.duration_s * a.rate_hz) as u64
    };
    let iox = ping_iox(
        &format!("z{}i", std::process::id()),
        steps.clamp(1000, 100_000),
        poll,
        period_ns,
    )?;
    let mut rounds = Vec::new();
    for r in 0..a.rounds {
        let lp = super::bench_zenoh::full_loop(a, hosts)?;
        let n = lp["count"].as_u64().unwrap_or(1000).max(1000);
        let name = format!("z{}r{r}", std::process::id());
        let raw = super::bench_zenoh::ping(&name, n, poll, period_ns, hosts)?;
        let ratio = lp["p50_ns"].as_f64().unwrap_or(f64::NAN)
            / stats(&raw)["p50_ns"].as_f64().unwrap_or(f64::NAN);
        rounds.push((ratio, lp, raw));
    }
    let mut ratios: Vec<f64> = rounds.iter().map(|r| r.0).collect();
    let all_ratios = ratios.clone();
    let all_steps_per_s: Vec<f64> = rounds
        .iter()
        .map(|r| r.1["steps"].as_f64().unwrap_or(0.0) / r.1["wall_s"].as_f64().unwrap_or(f64::NAN))
        .collect();
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    let (_, lp, raw) = rounds
        .into_iter()
        .find(|r| r.0 == median || (r.0.is_nan() && median.is_nan()))
        .expect("the median is one of them");
    let (cores, kernel) = machine();
    let r =
        |k: &str| lp[k].as_f64().unwrap_or(f64::NAN) / stats(&raw)[k].as_f64().unwrap_or(f64::NAN);
    let age = &lp["command_age_steps"];
    let steps_per_s =
        lp["steps"].as_f64().unwrap_or(0.0) / lp["wall_s"].as_f64().unwrap_or(f64::NAN);
    let applied = &lp["counts"]["damper"];
    let out = json!({
        "loop_via_zenoh": lp, "raw_zenoh": stats(&raw), "raw_iceoryx2": stats(&iox),
        "machine": {"cores": cores, "kernel": &kernel}, "hosts": hosts.describe(),
        "wait": a.wait, "mode": if a.lockstep { "lockstep" } else { "realtime" },
        "rate_hz": if a.lockstep { Value::Null } else { json!(a.rate_hz) },
        "ratio_loop_to_raw_zenoh": {"p50": r("p50_ns"), "p99": r("p99_ns")},
        "rounds": {"ratio_p50": all_ratios, "steps_per_s": all_steps_per_s},
        "lockstep_steps_per_s": if a.lockstep { json!(steps_per_s) } else { Value::Null },
    });
    if a.json {
        println!("{out}");
        return Ok(());
    }
    println!(
        "machine: {cores} cores, Linux {}; wait {}; {}; two iceoryx2 domains, a `qrm link` each, Zenoh over tcp loopback; {}",
        kernel,
        a.wait,
        if a.lockstep { "lockstep".to_string() } else { format!("realtime {} Hz", a.rate_hz) },
        hosts.describe()
    );
    let named = [
        (
            "loop across the link (plant -> link -> link -> controller -> back)",
            &out["loop_via_zenoh"],
        ),
        ("raw Zenoh pub/sub ping-pong", &out["raw_zenoh"]),
        ("raw iceoryx2 (one host)", &out["raw_iceoryx2"]),
    ];
    print!("{}", round_trip_table(&named));
    println!(
        "loop across the link / raw Zenoh: p50 {:.2}x (goal <= 1.5x), p99 {:.2}x; the median of {} rounds, p50 ratios {:.2?}",
        r("p50_ns"),
        r("p99_ns"),
        all_ratios.len(),
        all_ratios
    );
    if a.lockstep {
        println!(
            "lockstep across the link: {steps_per_s:.0} steps/s in this round (every round: {:.0?}; goal >= 10000); \
             one raw Zenoh round trip alone allows {:.0}/s here",
            all_steps_per_s,
            1e9 / stats(&raw)["p50_ns"].as_f64().unwrap_or(f64::NAN)
        );
    } else {
        let total = age["count"].as_f64().unwrap_or(0.0);
        println!(
            "command age (steps): p50 {} p99 {} max {} over {} commands applied, {:.2} % with age <= 2 (goal >= 99 %); {} received, {} timeouts",
            age["p50"],
            age["p99"],
            age["max"],
            total,
            lp["share_age_at_most_2"].as_f64().unwrap_or(f64::NAN) * 100.0,
            applied["received"],
            applied["timeouts"]
        );
    }
    Ok(())
}

/// `qrm bench flood`: requests on `params` at a fixed rate, never waiting
/// for an answer (a misbehaving client): GETs, SETs of unknown names and
/// SETs that the stability check must refuse (the dearest to answer).
pub fn flood(a: &super::args::BenchFloodArgs) -> Result<()> {
    use qrm_bridge::params::ParamRequest;
    anyhow::ensure!(
        a.rate_hz.is_finite() && a.rate_hz > 0.0 && a.rate_hz <= 1e6,
        "--rate-hz must be in (0, 1e6]"
    );
    let mut tuner = qrm_clients::Tuner::connect(&a.instance, std::time::Duration::from_secs(10))?;
    let sleep = qrm_bridge::pacing::WaitStrategy::Sleep;
    let clock = qrm_bridge::clock::MonotonicClock;
    use qrm_bridge::clock::Clock;
    let period = (1e9 / a.rate_hz) as u64;
    let t0 = clock.now_ns();
    let end = t0 + (a.duration_s * 1e9) as u64;
    let (mut sent, mut failed, mut next) = (0u64, 0u64, t0);
    let mut pending = std::collections::VecDeque::new();
    while clock.now_ns() < end {
        let req = match sent % 3 {
            0 => ParamRequest::get("c_s_nm_rad", 0),
            1 => ParamRequest::set("no_such_parameter", 1.0, 0, 0),
            _ => ParamRequest::set("c_z_n_m", 1e10, 0, 0),
        };
        // Answers are taken as they come (freeing their slots), never waited for.
        pending.retain(|p: &qrm_clients::tuner::Submitted| p.poll().is_none());
        if !a.dry {
            match tuner.submit(req) {
                Ok(p) => pending.push_back(p),
                Err(_) => failed += 1,
            }
            sent += 1;
        }
        next += period;
        qrm_bridge::pacing::wait_until(&clock, next, sleep, &mut |_, _| {});
    }
    println!(
        "{}",
        json!({"sent": sent, "send_failed": failed, "rate_hz": a.rate_hz})
    );
    Ok(())
}

/// `qrm bench jitter`.
pub fn jitter(a: &BenchJitterArgs) -> Result<()> {
    anyhow::ensure!(
        (1..=600).contains(&a.rounds),
        "--rounds = {} is not allowed: must be in 1..=600",
        a.rounds
    );
    let mut all = serde_json::Map::new();
    for rate in [1000u64, 10_000] {
        let results = qrm_bridge::jitter::compare(rate, a.rounds);
        let plain_p99 = results[0].1.value_at_quantile(0.99).max(1) as f64;
        let mut obj = serde_json::Map::new();
        for (name, h) in &results {
            obj.insert(name.to_string(), stats(h));
        }
        let ratio = results[2].1.value_at_quantile(0.99) as f64 / plain_p99;
        obj.insert("hybrid_p99_over_clock_nanosleep_p99".into(), json!(ratio));
        if !a.json {
            println!(
                "wake-up latency at {rate} Hz, {} interleaved rounds of 1 s per strategy",
                a.rounds
            );
            let mut rows = vec![qrm_view::table::percentile_header("[us]")];
            for (name, h) in &results {
                let us = |q: f64| format!("{:.3}", h.value_at_quantile(q) as f64 / 1e3);
                rows.push(vec![
                    name.to_string(),
                    h.len().to_string(),
                    us(0.5),
                    us(0.9),
                    us(0.99),
                    us(0.999),
                    us(0.9999),
                    format!("{:.3}", h.max() as f64 / 1e3),
                ]);
            }
            print!("{}", qrm_view::table::table(&rows));
            println!("hybrid p99 / clock_nanosleep p99 = {ratio:.3} (goal <= 0.5)\n");
        }
        all.insert(format!("{rate}_hz"), Value::Object(obj));
    }
    if a.json {
        println!("{}", Value::Object(all));
    }
    Ok(())
}

/// Runs a plant of the demo scenario with an external damper and `extra`
/// flags, recording into a scratch folder, against `controller` (given the
/// instance as its last argument); `read` takes the plant's summary and the
/// run folder, which is removed afterwards.
fn plant_with_controller<R>(
    controller: &mut Command,
    extra: &[String],
    read: impl FnOnce(&Value, &std::path::Path, &str) -> Result<R>,
) -> Result<R> {
    let exe = std::env::current_exe()?;
    let instance = format!(
        "bench-tp-{}-{}",
        std::process::id(),
        monotonic_ns() % 1_000_000
    );
    let dir = std::env::temp_dir().join(&instance);
    let scenario = super::demo::BuiltInScenario::write()?;
    let plant = Command::new(&exe)
        .args(["plant", "--scenario"])
        .arg(scenario.path())
        .args([
            "--instance",
            &instance,
            "--damper",
            "external",
            "--json",
            "--no-plots",
        ])
        .args(extra)
        .arg("--record")
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let ctl = controller
        .arg(&instance)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let out = plant.wait_with_output()?;
    let ctl_out = ctl.wait_with_output()?;
    let result = (|| {
        anyhow::ensure!(
            out.status.success(),
            "the plant failed: {}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout)?;
        read(&v, &dir, &String::from_utf8_lossy(&ctl_out.stdout))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Where a lockstep step's time went, at the plant (medians \[ns\]).
#[derive(Debug, Clone, Copy)]
struct PlantSplit {
    /// Sample published to the answer seen: the round trip, or the work
    /// the plant does while the answer is in flight if that is longer.
    answer_seen_ns: f64,
    /// Sample published to the step's end (answer taken, integrated).
    compute_ns: f64,
}

fn lockstep_steps_per_s(controller: &mut Command, duration_s: f64) -> Result<f64> {
    Ok(lockstep_run(controller, duration_s)?.0)
}

/// A lockstep run: its steps per second and the plant's split of a step.
fn lockstep_run(controller: &mut Command, duration_s: f64) -> Result<(f64, PlantSplit)> {
    let extra = [
        "--mode".into(),
        "lockstep".into(),
        "--duration-s".into(),
        duration_s.to_string(),
    ];
    plant_with_controller(controller, &extra, |v, _, _| {
        let h = &v["histograms"];
        let p50 = |name: &str| {
            h[name]["p50"]
                .as_f64()
                .with_context(|| format!("no {name} p50 in the summary"))
        };
        Ok((
            v["achieved_rate_hz"]
                .as_f64()
                .context("no achieved_rate_hz")?,
            PlantSplit {
                answer_seen_ns: p50("round_trip_damper_ns")?,
                compute_ns: p50("compute_ns")?,
            },
        ))
    })
}

/// What a realtime run with an external damper controller achieved.
struct RealtimeControl {
    steps: u64,
    /// Steps whose torque was a fresh command answering the sample before (age 1).
    age_one: u64,
    /// Steps without such a command, where the plant itself woke more than
    /// half a period late in that step or the one before (the machine took
    /// the time, not the controller).
    missed_plant_late: u64,
    round_trip_p50_ns: f64,
    round_trip_p99_ns: f64,
    /// The controller's own cost per step (sample taken to command sent),
    /// as it reports it (`step cost p50 N ns p99 N ns`), if it does.
    step_cost_ns: Option<(u64, u64)>,
}

/// The machine's own floor at `rate_hz`: the share of periods in which
/// one of `threads` threads, all spinning on the clock at once for
/// `seconds`, lost the CPU for over half a period (the VM or the kernel
/// took it; no controller or plant does better than the CPU it is given).
/// One thread alone leaves the kernel a free core; two, as the plant and a
/// controller, leave it none on two cores.
fn stalled_period_share(rate_hz: f64, seconds: f64, threads: usize) -> f64 {
    let period = (1e9 / rate_hz) as u64;
    let periods = ((seconds * rate_hz) as usize).max(1);
    let t0 = monotonic_ns();
    let spin = || {
        let mut stalled = vec![false; periods];
        let end = t0 + periods as u64 * period;
        let mut last = monotonic_ns();
        while last < end {
            let now = monotonic_ns();
            if now - last > period / 2 {
                // Every period the stall touched lost half of itself or more.
                let from = (last.saturating_sub(t0) / period) as usize;
                let to = (((now - t0) / period) as usize).min(periods - 1);
                stalled[from.min(to)..=to]
                    .iter_mut()
                    .for_each(|p| *p = true);
            }
            last = now;
        }
        stalled
    };
    let all: Vec<Vec<bool>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.max(1)).map(|_| s.spawn(spin)).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect()
    });
    let lost = (0..periods)
        .filter(|&i| all.iter().any(|t| t.get(i).copied().unwrap_or(false)))
        .count();
    lost as f64 / periods as f64
}

/// `step cost p50 N ns p99 N ns` in a controller's output.
fn step_cost(out: &str) -> Option<(u64, u64)> {
    let line = out.lines().find(|l| l.contains("step cost p50"))?;
    let mut nums = line
        .split_whitespace()
        .filter_map(|w| w.parse::<u64>().ok());
    Some((nums.next()?, nums.next()?))
}

fn realtime_control(
    controller: &mut Command,
    rate_hz: f64,
    duration_s: f64,
) -> Result<RealtimeControl> {
    use qrm_bridge::flight_log::{record_bits, FlightLogReader, FILE_NAME};
    let extra = [
        "--rate-hz".into(),
        rate_hz.to_string(),
        "--duration-s".into(),
        duration_s.to_string(),
    ];
    let half_period_ns = (0.5e9 / rate_hz) as u64;
    plant_with_controller(controller, &extra, |v, dir, ctl_out| {
        let log = FlightLogReader::open(&dir.join(FILE_NAME))?;
        let (mut age_one, mut missed_plant_late, mut late_before) = (0, 0, false);
        for r in log.records() {
            let late = r.wakeup_latency_ns > half_period_ns;
            if r.bits & record_bits::DAMPER_FRESH != 0 && r.step == r.damper_answers_step + 1 {
                age_one += 1;
            } else if r.step > 0 && (late || late_before) {
                missed_plant_late += 1;
            }
            late_before = late;
        }
        let rt = &v["histograms"]["round_trip_damper_ns"];
        Ok(RealtimeControl {
            steps: log.len(),
            age_one,
            missed_plant_late,
            round_trip_p50_ns: rt["p50"].as_f64().unwrap_or(f64::NAN),
            round_trip_p99_ns: rt["p99"].as_f64().unwrap_or(f64::NAN),
            step_cost_ns: step_cost(ctl_out),
        })
    })
}

/// `qrm bench throughput`.
pub fn throughput(a: &BenchThroughputArgs) -> Result<()> {
    anyhow::ensure!(
        a.duration_s.is_finite() && a.duration_s > 0.0 && a.duration_s <= 3600.0,
        "--duration-s must be in (0, 3600]"
    );
    anyhow::ensure!(
        (1..=100).contains(&a.rounds),
        "--rounds must be in [1, 100]"
    );
    // Every flag before the first run: a bad one is told at once, not after
    // the rounds.
    anyhow::ensure!(
        a.python_realtime_hz == 0.0
            || (a.python_realtime_hz.is_finite()
                && (10.0..=100_000.0).contains(&a.python_realtime_hz)),
        "--python-realtime-hz = {} is not allowed: 0 (off) or in [10, 100000] Hz",
        show_number(a.python_realtime_hz)
    );
    anyhow::ensure!(
        a.python_realtime_s.is_finite()
            && a.python_realtime_s > 0.0
            && a.python_realtime_s <= 3600.0,
        "--python-realtime-s = {} is not allowed: must be in (0, 3600] s",
        show_number(a.python_realtime_s)
    );
    anyhow::ensure!(
        a.python.is_some() || a.python_realtime_hz == 0.0,
        "--python-realtime-hz needs --python PYTHON"
    );
    let exe = std::env::current_exe()?;
    let median = |mut v: Vec<f64>| {
        v.sort_by(|x, y| x.total_cmp(y));
        v[v.len() / 2]
    };
    let (mut rust, mut native, mut pure, mut raw) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut rust_split: Vec<PlantSplit> = Vec::new();
    let skyhook = |backend: &str| -> Result<Command> {
        let py = a.python.as_ref().context("no --python")?;
        let mut c = Command::new(std::path::absolute(py)?);
        c.arg("skyhook.py")
            .current_dir("clients/python")
            .env("QRM_CLIENT_BACKEND", backend);
        Ok(c)
    };
    // The same busy-poll ping-pong the loop bench uses, before every round
    // and after the last: each run is set against the raw round trips just
    // before and after it, since this machine's speed drifts (up to 2x
    // between rounds seen on a VM) and a run on a fast stretch divided by a
    // raw figure from a slow one says nothing.
    let raw_p50 = |tag: &str| -> Result<f64> {
        let h = ping_iox(&format!("tp{}{tag}", std::process::id()), 20_000, true, 0)?;
        Ok(h.value_at_quantile(0.5) as f64)
    };
    for round in 0..a.rounds {
        raw.push(raw_p50(&format!("r{round}"))?);
        let (rate, split) = lockstep_run(
            Command::new(&exe).args(["control", "passive", "--wait", "poll", "--instance"]),
            a.duration_s,
        )?;
        rust.push(rate);
        rust_split.push(split);
        if a.python.is_some() {
            native.push(lockstep_steps_per_s(&mut skyhook("native")?, a.duration_s)?);
            if !a.no_pure_python {
                pure.push(lockstep_steps_per_s(&mut skyhook("pure")?, a.duration_s)?);
            }
        }
    }
    // Right after the last round, before any realtime run.
    raw.push(raw_p50("end")?);
    let realtime = match (&a.python, a.python_realtime_hz > 0.0) {
        (Some(_), true) => Some((
            realtime_control(
                &mut skyhook("native")?,
                a.python_realtime_hz,
                a.python_realtime_s,
            )?,
            (
                stalled_period_share(a.python_realtime_hz, a.python_realtime_s.min(5.0), 1),
                stalled_period_share(a.python_realtime_hz, a.python_realtime_s.min(5.0), 2),
            ),
        )),
        _ => None,
    };
    // Steps per second times the round trip: the share of a round trip's
    // rate a run reached, each run against the mean of its neighbours.
    let rust_ratio = median(
        rust.iter()
            .enumerate()
            .map(|(i, r)| r * (raw[i] + raw[i + 1]) / 2.0 / 1e9)
            .collect(),
    );
    let raw_p50_ns = median(raw.clone());
    let goal = 0.7e9 / raw_p50_ns;
    let rust_med = median(rust.clone());
    let native_med = (!native.is_empty()).then(|| median(native.clone()));
    let pure_med = (!pure.is_empty()).then(|| median(pure.clone()));
    let runs = |v: &[f64]| {
        v.iter()
            .map(|v| format!("{v:.0}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if a.json {
        println!(
            "{}",
            json!({"rust_steps_per_s": rust_med, "rust_runs": rust,
                   "rust_answer_seen_p50_ns": rust_split.iter().map(|s| s.answer_seen_ns).collect::<Vec<_>>(),
                   "rust_compute_p50_ns": rust_split.iter().map(|s| s.compute_ns).collect::<Vec<_>>(),
                   "python_native_steps_per_s": native_med, "python_native_runs": native,
                   "python_pure_steps_per_s": pure_med, "python_pure_runs": pure,
                   "raw_iceoryx2_round_trip_p50_ns": raw_p50_ns,
                   "raw_iceoryx2_round_trip_p50_ns_rounds": raw,
                   "rust_steps_per_round_trip": rust_ratio,
                   "goal_steps_per_s": goal, "duration_s": a.duration_s, "rounds": a.rounds,
                   "python_realtime": realtime.as_ref().map(|(r, (lone, pair))| json!({"rate_hz": a.python_realtime_hz,
                       "lone_spinner_stalled_period_share": lone,
                       "spinner_pair_stalled_period_share": pair,
                       "duration_s": a.python_realtime_s, "steps": r.steps, "age_one_steps": r.age_one,
                       "missed_with_the_plant_late": r.missed_plant_late,
                       "round_trip_p50_ns": r.round_trip_p50_ns, "round_trip_p99_ns": r.round_trip_p99_ns,
                       "step_cost_p50_ns": r.step_cost_ns.map(|c| c.0),
                       "step_cost_p99_ns": r.step_cost_ns.map(|c| c.1)}))})
        );
    } else {
        println!(
            "lockstep throughput, {} s of sim time per run, {} rounds (plant + one controller process), medians:",
            a.duration_s, a.rounds
        );
        println!(
            "  raw iceoryx2 round trip p50 {:.2} us (before each round and after the last: {}): goal 0.7 / p50 = {goal:.0} steps/s",
            raw_p50_ns / 1e3,
            raw.iter()
                .map(|r| format!("{:.2}", r / 1e3))
                .collect::<Vec<_>>()
                .join(", ")
        );
        println!(
            "  Rust `qrm control passive --wait poll`: {rust_med:.0} steps/s (runs: {}); \
             {rust_ratio:.2} / p50, the median of each run against the raw p50 before and after it (goal 0.7)",
            runs(&rust)
        );
        let (seen, compute) = (
            median(rust_split.iter().map(|s| s.answer_seen_ns).collect()),
            median(rust_split.iter().map(|s| s.compute_ns).collect()),
        );
        println!(
            "    at the plant (medians of the runs' p50): answer seen {:.2} us after the sample's publication \
             (the round trip, or the work done meanwhile if longer), the step done {:.2} us after it; \
             a step every {:.2} us",
            seen / 1e3,
            compute / 1e3,
            1e6 / rust_med
        );
        if let Some(p) = native_med {
            println!(
                "  Python skyhook.py, native backend: {p:.0} steps/s (goal 100000; runs: {})",
                runs(&native)
            );
        }
        if let Some(p) = pure_med {
            println!(
                "  Python skyhook.py, pure-Python backend: {p:.0} steps/s (runs: {})",
                runs(&pure)
            );
        }
    }
    if let Some((r, (lone, pair))) = realtime.as_ref().filter(|_| !a.json) {
        // Step 0 answers nothing: the steps that can carry an age-1 torque.
        let answerable = r.steps.saturating_sub(1).max(1);
        let share = 100.0 * r.age_one as f64 / answerable as f64;
        let missed = answerable - r.age_one.min(answerable);
        let on_time = answerable - r.missed_plant_late.min(answerable);
        println!(
            "realtime {} Hz, {} s, Python skyhook (native): {share:.2} % of {answerable} steps with a fresh torque of age 1 \
             (goal 99.9 %); {missed} without, {} of them where the plant itself woke over half a period late \
             ({:.2} % of the steps the plant made on time had one)",
            a.python_realtime_hz,
            a.python_realtime_s,
            r.missed_plant_late,
            100.0 * r.age_one as f64 / on_time.max(1) as f64,
        );
        println!(
            "  round trip (publish to its answer at the plant) p50 {:.1} us p99 {:.1} us",
            r.round_trip_p50_ns / 1e3,
            r.round_trip_p99_ns / 1e3
        );
        println!(
            "  the machine: a thread spinning alone lost the CPU for over half a period in {:.3} % of periods; \
             of two spinning at once and never pausing, one did in {:.3} % (kernel work has no free core \
             then; the plant and a controller leave it a little, in yields and the plant's sleep)",
            100.0 * lone,
            100.0 * pair,
        );
        if let Some((p50, p99)) = r.step_cost_ns {
            println!(
                "  the controller's own cost per step (sample taken to torque sent) p50 {:.1} us p99 {:.1} us (goal p99 <= 20 us)",
                p50 as f64 / 1e3,
                p99 as f64 / 1e3
            );
        }
    }
    Ok(())
}
