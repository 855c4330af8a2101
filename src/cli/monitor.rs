//! `qrm monitor`: a live view of `qrm/<instance>/stats`. A monitor only
//! subscribes (buffer 1, latest value): the plant never waits for it.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use qrm_plant::error::show_number;
use qrm_protocol::ports::{ServiceError, StatsPort};
use qrm_protocol::wire::sensor_flags;
use qrm_view::foxglove::{LiveView, ServeError};
use qrm_view::snapshot::{as_json, as_table};

use super::args::{BenchViewerArgs, MonitorArgs};
use super::shared::check_wait_s;

pub fn run(a: &MonitorArgs) -> Result<()> {
    check_wait_s("--timeout-s", a.timeout_s, false)?;
    anyhow::ensure!(
        (1..=60_000).contains(&a.interval_ms),
        "--interval-ms = {} is not allowed: must be in 1..=60000",
        a.interval_ms
    );
    if let Some(addr) = &a.foxglove {
        return foxglove(a, addr);
    }
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let node = format!("qrm-monitor-{}", std::process::id());
    let t0 = Instant::now();
    let port = loop {
        match StatsPort::open(&a.instance, &node) {
            Ok(p) => break p,
            Err(ServiceError::NoPlant(_)) if t0.elapsed() < timeout => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => return Err(e).context("cannot open the plant's services"),
        }
    };
    let stats = &port.stats;
    let stop = qrm_bridge::signals::install();
    let live = !a.json && std::io::stdout().is_terminal();
    let (mut shown, mut last_publish, mut last_new) = (0u64, 0u64, Instant::now());
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let mut newest = None;
        while let Ok(Some(s)) = stats.receive() {
            newest = Some(*s.payload());
        }
        match newest {
            Some(s) if s.publish_time_ns != last_publish => {
                last_publish = s.publish_time_ns;
                last_new = Instant::now();
                shown += 1;
                if a.json {
                    println!("{}", as_json(&s));
                } else if live {
                    print!("\x1b[2J\x1b[H{}", as_table(&a.instance, &s));
                } else {
                    println!("{}", as_table(&a.instance, &s));
                }
                if s.flags & sensor_flags::FINAL != 0 || (a.count > 0 && shown >= a.count) {
                    return Ok(());
                }
            }
            _ if last_new.elapsed() > timeout => bail!(
                "no new stats from instance `{}` for {timeout:?}",
                a.instance
            ),
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(a.interval_ms));
    }
    Ok(())
}

/// `qrm monitor --foxglove ADDR`: the live view of crate qrm-view.
fn foxglove(a: &MonitorArgs, addr: &str) -> Result<()> {
    let addr = addr.parse().with_context(|| {
        format!("--foxglove `{addr}`: an address HOST:PORT, e.g. 127.0.0.1:8765")
    })?;
    let view = LiveView {
        instance: &a.instance,
        addr,
        state_hz: a.state_hz,
        timeout: Duration::from_secs_f64(a.timeout_s),
    };
    let stop = qrm_bridge::signals::install();
    qrm_view::foxglove::serve(&view, stop).map_err(|e| match e {
        ServeError::StateRate(v) => anyhow::anyhow!(
            "--state-hz = {} is not allowed: must be in [0.01, 10000] Hz",
            show_number(v)
        ),
        ServeError::Bind { addr, reason } => anyhow::anyhow!(
            "cannot serve on {addr}: {reason} (is another monitor or program using it? pick \
             another with --foxglove HOST:PORT)"
        ),
        e => e.into(),
    })
}

/// `qrm bench viewer`: prints the messages per topic the viewer received,
/// as JSON.
pub fn viewer(a: &BenchViewerArgs) -> Result<()> {
    let counts = qrm_view::viewer::watch(&a.url)?;
    println!("{}", serde_json::to_string(&counts)?);
    Ok(())
}
