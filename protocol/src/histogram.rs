//! Histogram bounds and the fixed percentiles every side reports.

use hdrhistogram::Histogram;
use serde::Serialize;

use crate::wire::HistogramSummary;

/// Highest value a histogram holds: one hour in ns; larger values saturate.
pub const HIGHEST_NS: u64 = 3_600_000_000_000;

/// Fixed percentiles of a histogram (all 0 when empty).
pub fn summarize(h: &Histogram<u64>) -> HistogramSummary {
    if h.is_empty() {
        return HistogramSummary::default();
    }
    HistogramSummary {
        count: h.len(),
        p50: h.value_at_quantile(0.5),
        p90: h.value_at_quantile(0.9),
        p99: h.value_at_quantile(0.99),
        p999: h.value_at_quantile(0.999),
        p9999: h.value_at_quantile(0.9999),
        max: h.max(),
        mean: h.mean(),
    }
}

/// The summary as written to `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SummaryJson {
    /// Values recorded.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p99_9: u64,
    /// 99.99th percentile.
    pub p99_99: u64,
    /// Largest value.
    pub max: u64,
    /// Mean.
    pub mean: f64,
}

impl From<HistogramSummary> for SummaryJson {
    fn from(s: HistogramSummary) -> Self {
        SummaryJson {
            count: s.count,
            p50: s.p50,
            p90: s.p90,
            p99: s.p99,
            p99_9: s.p999,
            p99_99: s.p9999,
            max: s.max,
            mean: s.mean,
        }
    }
}
