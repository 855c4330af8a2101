//! `qrm bench jitter`: the wake-up latency of each of the plant's wait
//! strategies at 1 kHz and 10 kHz against clock_nanosleep (cyclictest's
//! method), in interleaved rounds.

use hdrhistogram::Histogram;
use serde_json::{json, Value};

use crate::report::Report;
use crate::summary::percentiles;

/// The rates compared \[Hz\].
pub const RATES_HZ: [u64; 2] = [1000, 10_000];

/// The wake-ups at one rate.
#[derive(Debug, Clone)]
pub struct RateJitter {
    /// The rate \[Hz\].
    pub rate_hz: u64,
    /// Each strategy's wake-up latencies \[ns\], clock_nanosleep's first.
    pub strategies: [(&'static str, Histogram<u64>); 4],
}

impl RateJitter {
    /// Hybrid's p99 over clock_nanosleep's (taken as at least 1 ns).
    pub fn hybrid_ratio(&self) -> f64 {
        let plain_p99 = self.strategies[0].1.value_at_quantile(0.99).max(1) as f64;
        self.strategies[2].1.value_at_quantile(0.99) as f64 / plain_p99
    }

    /// `{strategy: percentiles, ..., "hybrid_p99_over_clock_nanosleep_p99"}`.
    pub fn to_json(&self) -> Value {
        let mut obj = serde_json::Map::new();
        for (name, h) in &self.strategies {
            obj.insert(name.to_string(), percentiles(h));
        }
        obj.insert(
            "hybrid_p99_over_clock_nanosleep_p99".into(),
            json!(self.hybrid_ratio()),
        );
        Value::Object(obj)
    }
}

impl RateJitter {
    /// The report of `rounds` rounds: a table of each strategy's wake-ups
    /// in µs, and hybrid's p99 against clock_nanosleep's, then an empty line.
    pub fn text(&self, rounds: u64) -> Report {
        let rows = self
            .strategies
            .iter()
            .map(|(name, h)| {
                let us = |q: f64| format!("{:.3}", h.value_at_quantile(q) as f64 / 1e3);
                let mut row = vec![name.to_string(), h.len().to_string()];
                row.extend([0.5, 0.9, 0.99, 0.999, 0.9999].map(us));
                row.push(format!("{:.3}", h.max() as f64 / 1e3));
                row
            })
            .collect();
        Report {
            before: vec![format!(
                "wake-up latency at {} Hz, {rounds} interleaved rounds of 1 s per strategy",
                self.rate_hz
            )],
            table: Some(("[us]", rows)),
            after: vec![
                format!(
                    "hybrid p99 / clock_nanosleep p99 = {:.3} (goal <= 0.5)",
                    self.hybrid_ratio()
                ),
                String::new(),
            ],
        }
    }
}

/// `rounds` interleaved rounds of one second per strategy at `rate_hz`.
pub fn at_rate(rate_hz: u64, rounds: u64) -> RateJitter {
    RateJitter {
        rate_hz,
        strategies: qrm_bridge::jitter::compare(rate_hz, rounds),
    }
}

/// `{"<rate>_hz": RateJitter::to_json, ...}` of every rate.
pub fn to_json(rates: &[RateJitter]) -> Value {
    let mut all = serde_json::Map::new();
    for r in rates {
        all.insert(format!("{}_hz", r.rate_hz), r.to_json());
    }
    Value::Object(all)
}
