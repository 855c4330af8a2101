//! `qrm monitor`: a live view of `qrm/<instance>/stats`. A monitor only
//! subscribes (buffer 1, latest value): the plant never waits for it.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use qrm_bridge::ports::{ServiceError, StatsPort};
use qrm_bridge::wire::{sensor_flags, LatencySnapshot, HISTOGRAM_NAMES};
use serde_json::json;

use super::args::MonitorArgs;
use super::output::table;

fn flags(f: u32) -> String {
    let names = [
        (sensor_flags::CONTACT, "contact"),
        (sensor_flags::SLIP, "slip"),
        (sensor_flags::OVERRUN, "overrun"),
        (sensor_flags::FALLBACK, "fallback"),
        (sensor_flags::LIMIT, "limit"),
        (sensor_flags::ESTOP, "ESTOP"),
        (sensor_flags::LOCKSTEP, "lockstep"),
        (sensor_flags::FINAL, "final"),
    ];
    let v: Vec<&str> = names
        .iter()
        .filter(|(b, _)| f & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        "-".into()
    } else {
        v.join(" ")
    }
}

fn as_json(s: &LatencySnapshot) -> serde_json::Value {
    let hist: serde_json::Map<String, serde_json::Value> = HISTOGRAM_NAMES
        .iter()
        .zip(&s.histograms)
        .map(|(n, h)| {
            (
                n.to_string(),
                json!({"count": h.count, "p50": h.p50, "p90": h.p90, "p99": h.p99, "p999": h.p999,
                       "p9999": h.p9999, "max": h.max, "mean": h.mean}),
            )
        })
        .collect();
    json!({
        "step": s.step, "sim_time_s": s.sim_time_ns as f64 / 1e9, "publish_time_ns": s.publish_time_ns,
        "rate_hz": s.rate_hz, "overruns": s.overruns, "skipped": s.skipped, "faults": s.faults,
        "flags": flags(s.flags), "histograms": hist,
    })
}

fn as_table(instance: &str, s: &LatencySnapshot) -> String {
    let mut out = format!(
        "qrm monitor: instance {instance}  step {}  sim {:.3} s  rate {:.1} Hz  overruns {}  skipped {}  faults {}  flags {}\n\n",
        s.step,
        s.sim_time_ns as f64 / 1e9,
        s.rate_hz,
        s.overruns,
        s.skipped,
        s.faults,
        flags(s.flags)
    );
    let mut rows = vec![super::output::percentile_header("histogram")];
    for (n, h) in HISTOGRAM_NAMES.iter().zip(&s.histograms) {
        let steps = n.ends_with("_steps");
        let f = |v: u64| {
            if steps {
                v.to_string()
            } else {
                format!("{:.2}", v as f64 / 1e3)
            }
        };
        let name = if steps {
            n.to_string()
        } else {
            format!("{} [us]", n.trim_end_matches("_ns"))
        };
        rows.push(vec![
            name,
            h.count.to_string(),
            f(h.p50),
            f(h.p90),
            f(h.p99),
            f(h.p999),
            f(h.p9999),
            f(h.max),
        ]);
    }
    out.push_str(&table(&rows));
    out
}

pub fn run(a: &MonitorArgs) -> Result<()> {
    super::check_wait_s("--timeout-s", a.timeout_s, false)?;
    anyhow::ensure!(
        (1..=60_000).contains(&a.interval_ms),
        "--interval-ms = {} is not allowed: must be in 1..=60000",
        a.interval_ms
    );
    if let Some(addr) = &a.foxglove {
        return super::foxglove::serve(a, addr);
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
