//! A bench's report as text: lines, a percentile table, more lines. The
//! caller lays the table out and prints it all.

/// A report to print: `before`, the table, `after`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    /// The lines above the table.
    pub before: Vec<String>,
    /// The table: the first cell of its header (the others are count and
    /// p50 to max), and its rows, cell by cell; none without.
    pub table: Option<(&'static str, Vec<Vec<String>>)>,
    /// The lines below the table.
    pub after: Vec<String>,
}

/// The title of a table of round trips.
pub const ROUND_TRIP_TITLE: &str = "round trip [us]";

/// One row per named set of round trips (in the shape of
/// `summary::percentiles`): count, then p50 to max in µs.
pub fn round_trip_rows(named: &[(&str, &serde_json::Value)]) -> Vec<Vec<String>> {
    let keys = [
        "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns",
    ];
    named
        .iter()
        .map(|(name, v)| {
            let us = |k: &str| format!("{:.2}", crate::summary::figure(v, k) / 1e3);
            let mut row = vec![name.to_string(), v["count"].to_string()];
            row.extend(keys.map(us));
            row
        })
        .collect()
}

/// `machine: N cores, Linux RELEASE` of a report's JSON.
pub fn machine_line(out: &serde_json::Value) -> String {
    let m = &out["machine"];
    let kernel = m["kernel"].as_str().unwrap_or_default();
    format!("machine: {} cores, Linux {kernel}", m["cores"])
}
