//! `qrm bench loop --via zenoh`: the control loop with the plant on one
//! "host" and the controller on another (two iceoryx2 domains that share
//! nothing, each with its own `qrm link`, Zenoh over loopback), beside a raw
//! Zenoh publish-subscribe ping-pong of the same payload sizes over the same
//! loopback, publishers declared as the link's carrier declares its own
//! (reliable, remote destinations only).

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use hdrhistogram::Histogram;
use qrm_bridge::clock::monotonic_ns;
use qrm_bridge::rt::{allowed_cpus, set_affinity};
use qrm_bridge::wire::{DamperCommand, SensorSample};
use serde_json::{json, Value};
use zenoh::qos::Reliability;
use zenoh::sample::Locality;
use zenoh::Wait;

use super::args::{BenchLoopArgs, BenchServeArgs};
use super::bench::{histogram, poll_wait, Pace};

const PING: usize = std::mem::size_of::<SensorSample>();
const PONG: usize = std::mem::size_of::<DamperCommand>();

/// A free TCP port on loopback (bound and released: a race with another
/// process taking it is possible but unlikely).
pub fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Two iceoryx2 domains in `dir`: their configuration files, which share no
/// root folder and no prefix.
pub fn two_domains(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let mut files = Vec::new();
    for side in ["a", "b"] {
        let root = dir.join(format!("iox-{side}"));
        std::fs::create_dir_all(&root)?;
        let file = dir.join(format!("iox-{side}.toml"));
        std::fs::write(
            &file,
            format!(
                "[global]\nroot-path = \"{}/\"\nprefix = \"qrm{side}_\"\n",
                root.display()
            ),
        )?;
        files.push(file);
    }
    let b = files.pop().expect("two");
    Ok((files.pop().expect("two"), b))
}

fn session(connect: Option<&str>, listen: Option<&str>) -> Result<zenoh::Session> {
    let connect: Vec<String> = connect.map(String::from).into_iter().collect();
    let listen: Vec<String> = listen.map(String::from).into_iter().collect();
    let config = qrm_link::zenoh_config(None, &connect, &listen)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("zenoh session: {}", qrm_link::zenoh_reason(&e)))
}

/// `qrm bench serve zenoh`: the echo side, connecting to `endpoint`.
pub fn serve(a: &BenchServeArgs, endpoint: &str) -> Result<()> {
    let poll = a.wait == "poll";
    let s = session(Some(endpoint), None)?;
    let ping = format!("qrm-bench/{}/ping", a.name);
    let pong = format!("qrm-bench/{}/pong", a.name);
    let sub = s
        .declare_subscriber(ping)
        .allowed_origin(Locality::Remote)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let publ = s
        .declare_publisher(pong)
        .allowed_destination(Locality::Remote)
        .reliability(Reliability::Reliable)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    println!("ready");
    let mut last = u64::MAX;
    let mut spins = 0;
    let mut out = [0u8; PONG];
    loop {
        let sample = if poll {
            match sub.try_recv().map_err(|e| anyhow!("{e}"))? {
                Some(s) => s,
                None => {
                    poll_wait(true, &mut spins);
                    continue;
                }
            }
        } else {
            sub.recv().map_err(|e| anyhow!("{e}"))?
        };
        spins = 0;
        let bytes = sample.payload().to_bytes();
        if bytes.len() < 16 {
            continue;
        }
        let step = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
        if step == last {
            continue;
        }
        last = step;
        out[..16].copy_from_slice(&bytes[..16]);
        publ.put(out.to_vec()).wait().map_err(|e| anyhow!("{e}"))?;
        if bytes[4] != 0 {
            // Let the last pong leave before the session closes.
            std::thread::sleep(Duration::from_millis(100));
            return Ok(());
        }
    }
}

/// The raw Zenoh ping-pong: `n` round trips, paced at `period_ns` (0: back to back).
pub fn ping(
    name: &str,
    n: u64,
    poll: bool,
    period_ns: u64,
    hosts: Hosts,
) -> Result<Histogram<u64>> {
    let _on_a = hosts.run_here_on(0);
    let port = free_port()?;
    let listen = format!("tcp/127.0.0.1:{port}");
    let s = session(None, Some(&listen))?;
    let publ = s
        .declare_publisher(format!("qrm-bench/{name}/ping"))
        .allowed_destination(Locality::Remote)
        .reliability(Reliability::Reliable)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let sub = s
        .declare_subscriber(format!("qrm-bench/{name}/pong"))
        .allowed_origin(Locality::Remote)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let mut server = hosts
        .command(&std::env::current_exe()?, 1)
        .args([
            "bench",
            "serve",
            "zenoh",
            "--name",
            name,
            "--wait",
            if poll { "poll" } else { "event" },
            "--endpoint",
            &listen,
        ])
        .stdout(Stdio::piped())
        .spawn()?;
    super::bench::first_line(&mut server)?;
    let mut h = histogram();
    let mut pace = Pace::new(period_ns);
    let mut buf = [0u8; PING];
    for i in 0..=n {
        pace.wait();
        buf[4] = u8::from(i == n);
        buf[8..16].copy_from_slice(&i.to_le_bytes());
        let t0 = monotonic_ns();
        // Resend until the echo side's subscriber is matched and answers.
        let mut sent_at = 0;
        let mut spins = 0;
        loop {
            if monotonic_ns() - sent_at > 50_000_000 {
                publ.put(buf.to_vec()).wait().map_err(|e| anyhow!("{e}"))?;
                sent_at = monotonic_ns();
            }
            let got = if poll {
                sub.try_recv().map_err(|e| anyhow!("{e}"))?
            } else {
                sub.recv_timeout(Duration::from_millis(50))
                    .map_err(|e| anyhow!("{e}"))?
            };
            match got {
                Some(r) => {
                    let b = r.payload().to_bytes();
                    if b.len() >= 16 && b[8..16] == i.to_le_bytes() {
                        break;
                    }
                }
                None => poll_wait(poll, &mut spins),
            }
        }
        if i > 0 && i < n {
            h.saturating_record(monotonic_ns() - t0);
        }
    }
    server.wait()?;
    Ok(h)
}

/// The two emulated hosts of the bench, each on a core of its own (or
/// both unpinned).
#[derive(Debug, Clone, Copy)]
pub struct Hosts {
    cpus: Option<[usize; 2]>,
}

impl Hosts {
    /// Host A on the first CPU this process may use, host B on the second;
    /// unpinned with `pin` false or fewer than two CPUs.
    pub fn new(pin: bool) -> Hosts {
        let cpus = if pin {
            let allowed = allowed_cpus();
            (allowed.len() >= 2).then(|| [allowed[0], allowed[1]])
        } else {
            None
        };
        Hosts { cpus }
    }

    /// What the bench prints about it.
    pub fn describe(&self) -> String {
        match self.cpus {
            Some([a, b]) => format!("host A on CPU {a}, host B on CPU {b}"),
            None => "the hosts unpinned".into(),
        }
    }

    /// A command that runs on `host` (0: A, 1: B).
    pub fn command(&self, exe: &Path, host: usize) -> Command {
        let mut c = Command::new(exe);
        if let Some(cpus) = self.cpus {
            let cpu = cpus[host];
            // SAFETY: the closure runs in the child between fork and exec,
            // makes one async-signal-safe system call and allocates nothing.
            unsafe {
                c.pre_exec(move || set_affinity(&[cpu]));
            }
        }
        c
    }

    /// Moves the calling thread to `host` until the guard goes.
    pub fn run_here_on(&self, host: usize) -> Option<PinnedHere> {
        let cpus = self.cpus?;
        let before = allowed_cpus();
        set_affinity(&[cpus[host]]).ok()?;
        Some(PinnedHere(before))
    }
}

/// Gives the calling thread back the CPUs it had.
pub struct PinnedHere(Vec<usize>);

impl Drop for PinnedHere {
    fn drop(&mut self) {
        let _ = set_affinity(&self.0);
    }
}

/// Kills a child when dropped (the links run until stopped).
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        // SIGTERM first: the link closes its Zenoh session and its ports.
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
        for _ in 0..50 {
            if matches!(self.0.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The loop across the link: plant and `qrm link --listen` in domain A,
/// `qrm link --connect` and the passive controller in domain B.
pub fn full_loop(a: &BenchLoopArgs, hosts: Hosts) -> Result<Value> {
    let exe = std::env::current_exe()?;
    let instance = format!("bench-link-{}", std::process::id());
    let dir = std::env::temp_dir().join(&instance);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (iox_a, iox_b) = two_domains(&dir)?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let link = |iox: &Path, flag: &str| -> Result<Running> {
        Ok(Running(
            hosts
                .command(&exe, usize::from(flag == "--connect"))
                .arg("--iox-config")
                .arg(iox)
                .args(["link", "--instance", &instance, flag, &endpoint])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()?,
        ))
    };
    let _link_a = link(&iox_a, "--listen")?;
    let _link_b = link(&iox_b, "--connect")?;
    let dur = a.duration_s.to_string();
    let rate = a.rate_hz.to_string();
    let record = dir.join("run");
    let scenario = super::demo::BuiltInScenario::write()?;
    let scenario_path = scenario.path().display().to_string();
    let mut args: Vec<String> = [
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
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.push("--record".into());
    args.push(record.display().to_string());
    if a.lockstep {
        args.extend(["--mode".into(), "lockstep".into()]);
    } else {
        args.extend(["--rate-hz".into(), rate]);
    }
    // The controller first: a realtime plant starts once a command publisher
    // shows (across the link, the relay's), and the controller's first
    // commands then find the link's bridges open.
    let ctl = hosts
        .command(&exe, 1)
        .arg("--iox-config")
        .arg(&iox_b)
        .args([
            "control",
            "passive",
            "--instance",
            &instance,
            "--wait",
            &a.wait,
            "--connect-timeout-s",
            "30",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let plant = hosts
        .command(&exe, 0)
        .arg("--iox-config")
        .arg(&iox_a)
        .args(&args)
        .stdout(Stdio::piped())
        .spawn()?;
    let out = plant.wait_with_output()?;
    let ctl_out = ctl.wait_with_output()?;
    let age_within_2 = share_at_most(&record.join("command_age_damper_steps.hgrm"), 2.0);
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        bail!(
            "the plant across the link failed: {}; controller: {}",
            out.status,
            String::from_utf8_lossy(&ctl_out.stderr)
        );
    }
    let v: Value = serde_json::from_slice(&out.stdout).context("the plant's summary")?;
    let h = &v["histograms"]["round_trip_damper_ns"];
    let age = &v["histograms"]["command_age_damper_steps"];
    Ok(
        json!({"count": h["count"], "p50_ns": h["p50"], "p90_ns": h["p90"], "p99_ns": h["p99"],
              "p999_ns": h["p99_9"], "p9999_ns": h["p99_99"], "max_ns": h["max"],
              "steps": v["steps"], "wall_s": v["wall_s"], "achieved_rate_hz": v["achieved_rate_hz"],
              "command_age_steps": age, "share_age_at_most_2": age_within_2,
              "counts": v["counts"]}),
    )
}

/// The share of values at most `limit` in a run's `.hgrm` percentile
/// distribution (HdrHistogram's text output: value, percentile, count, ...).
fn share_at_most(file: &Path, limit: f64) -> Value {
    let Ok(text) = std::fs::read_to_string(file) else {
        return Value::Null;
    };
    let mut share = None;
    for line in text.lines() {
        let mut cols = line.split_whitespace();
        let (Some(v), Some(p)) = (cols.next(), cols.next()) else {
            continue;
        };
        if let (Ok(v), Ok(p)) = (v.parse::<f64>(), p.parse::<f64>()) {
            if v <= limit {
                share = Some(p);
            }
        }
    }
    share.map_or(Value::Null, |p| json!(p))
}
