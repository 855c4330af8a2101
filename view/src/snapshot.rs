//! A plant's stats snapshot as `qrm monitor` shows it: a table, or JSON.

use qrm_protocol::wire::{sensor_flags, LatencySnapshot, HISTOGRAM_NAMES};
use serde_json::json;

use crate::table::{percentile_header, table};

/// The flags set in `f`, by name (`-`: none).
pub fn flags(f: u32) -> String {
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

/// A snapshot as `qrm monitor --json` streams it.
pub fn as_json(s: &LatencySnapshot) -> serde_json::Value {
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

/// A snapshot as `qrm monitor`'s live table, headed by instance `instance`.
pub fn as_table(instance: &str, s: &LatencySnapshot) -> String {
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
    let mut rows = vec![percentile_header("histogram")];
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
