//! Round trips and wake-ups recorded in a histogram, and told as the
//! percentiles every bench reports.

use hdrhistogram::Histogram;
use serde_json::{json, Value};

/// A histogram of nanoseconds from 1 ns to one hour, 3 significant digits.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("static bounds")
}

/// `{"count", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns"}`
/// of `h`, the shape every bench's JSON gives a set of round trips.
pub fn percentiles(h: &Histogram<u64>) -> Value {
    json!({"count": h.len(), "p50_ns": h.value_at_quantile(0.5), "p90_ns": h.value_at_quantile(0.9),
           "p99_ns": h.value_at_quantile(0.99), "p999_ns": h.value_at_quantile(0.999),
           "p9999_ns": h.value_at_quantile(0.9999), "max_ns": h.max()})
}

/// The plant summary's histogram `h` (`p50`, `p99_9`, ...) in the shape of
/// [`percentiles`].
pub fn plant_percentiles(h: &Value) -> Value {
    json!({"count": h["count"], "p50_ns": h["p50"], "p90_ns": h["p90"], "p99_ns": h["p99"],
           "p999_ns": h["p99_9"], "p9999_ns": h["p99_99"], "max_ns": h["max"]})
}

/// The figure `key` of a JSON object as a float (NaN when missing).
pub fn figure(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or(f64::NAN)
}

/// The median of `v` (the upper one of an even count); `v` is not empty.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|x, y| x.total_cmp(y));
    v[v.len() / 2]
}
