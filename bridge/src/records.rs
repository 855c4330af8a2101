//! Latency records: one histogram per measured quantity, their
//! fixed percentiles, and HdrHistogram's percentile-distribution text.

use std::fmt::Write as _;

use hdrhistogram::Histogram;

pub use qrm_protocol::histogram::{summarize, SummaryJson, HIGHEST_NS};

use crate::flight_log::{record_bits, LogRecord, NONE_NS};
use qrm_protocol::wire::{HistogramSummary, HISTOGRAMS, HISTOGRAM_NAMES};

/// Index of each histogram in [`LatencyRecords`] (and on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Hist {
    /// Wake-up latency, one entry per step \[ns\].
    Wakeup = 0,
    /// Wake-up latency corrected for coordinated omission: skipped deadlines
    /// get the latencies they would have seen \[ns\].
    WakeupCorrected = 1,
    /// Compute time: wake-up to sample published \[ns\].
    Compute = 2,
    /// Publish of sample k to the plant seeing the road command answering k \[ns\].
    RoundTripRoad = 3,
    /// The same for the damper command \[ns\].
    RoundTripDamper = 4,
    /// Age of the road command applied, in steps (k - answers_step).
    AgeRoad = 5,
    /// Age of the damper command applied, in steps.
    AgeDamper = 6,
}

/// The plant's histograms. Recording never allocates.
#[derive(Debug, Clone)]
pub struct LatencyRecords {
    h: Vec<Histogram<u64>>,
}

impl Default for LatencyRecords {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyRecords {
    /// Empty histograms, 1 ns to 1 h at 3 significant figures.
    pub fn new() -> Self {
        let h = (0..HISTOGRAMS)
            .map(|_| {
                let mut h =
                    Histogram::new_with_bounds(1, HIGHEST_NS, 3).expect("static bounds are valid");
                // Touch every counter page now, so the resident size does not
                // creep up through a long run as new latencies find new buckets.
                h.reset();
                h
            })
            .collect();
        LatencyRecords { h }
    }

    /// Records one value.
    #[inline]
    pub fn record(&mut self, which: Hist, value: u64) {
        self.h[which as usize].saturating_record(value);
    }

    /// Records a wake-up latency: plainly, and with coordinated-omission
    /// correction for a loop of period `interval_ns`.
    #[inline]
    pub fn record_wakeup(&mut self, latency_ns: u64, interval_ns: u64) {
        let v = latency_ns.min(HIGHEST_NS);
        self.h[Hist::Wakeup as usize].saturating_record(v);
        // Within the bounds by construction, so this cannot fail.
        let _ = self.h[Hist::WakeupCorrected as usize].record_correct(v, interval_ns);
    }

    /// One histogram.
    pub fn get(&self, which: Hist) -> &Histogram<u64> {
        &self.h[which as usize]
    }

    /// Fixed percentiles of one histogram.
    pub fn summary(&self, which: Hist) -> HistogramSummary {
        summarize(&self.h[which as usize])
    }

    /// Every histogram's summary, in wire order.
    pub fn summaries(&self) -> [HistogramSummary; HISTOGRAMS] {
        let mut out = [HistogramSummary::default(); HISTOGRAMS];
        for (o, h) in out.iter_mut().zip(&self.h) {
            *o = summarize(h);
        }
        out
    }

    /// Empties every histogram (keeping its memory).
    pub fn reset(&mut self) {
        for h in &mut self.h {
            h.reset();
        }
    }

    /// `(name, histogram)` pairs in wire order.
    pub fn named(&self) -> impl Iterator<Item = (&'static str, &Histogram<u64>)> {
        HISTOGRAM_NAMES.iter().copied().zip(self.h.iter())
    }
}

/// HdrHistogram's percentile-distribution text (`.hgrm`), as Java's
/// `outputPercentileDistribution(out, 5, scale)` writes it; values are
/// divided by `unit_scale` (1.0: ns).
pub fn percentile_distribution(h: &Histogram<u64>, unit_scale: f64) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    if !h.is_empty() {
        for v in h.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            let value = v.value_iterated_to() as f64 / unit_scale;
            if q < 1.0 {
                let _ = writeln!(
                    out,
                    "{value:12.3} {q:2.12} {total:10} {:14.2}",
                    1.0 / (1.0 - q)
                );
            } else {
                let _ = writeln!(out, "{value:12.3} {q:2.12} {total:10}");
            }
        }
    }
    let (mean, sd, max) = if h.is_empty() {
        (0.0, 0.0, 0.0)
    } else {
        (
            h.mean() / unit_scale,
            h.stdev() / unit_scale,
            h.max() as f64 / unit_scale,
        )
    };
    let _ = writeln!(out, "#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]");
    let _ = writeln!(
        out,
        "#[Max     = {max:12.3}, Total count    = {:12}]",
        h.len()
    );
    let _ = writeln!(
        out,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        h.distinct_values()
    );
    out
}

/// Adds one step's timing to the histograms, as the step loop recorded it.
pub fn record_step(h: &mut LatencyRecords, r: &LogRecord, dt_ns: u64) {
    if r.wakeup_latency_ns != NONE_NS {
        h.record_wakeup(r.wakeup_latency_ns, dt_ns);
    }
    if r.compute_ns != NONE_NS {
        h.record(Hist::Compute, r.compute_ns);
    }
    if r.bits & record_bits::ROAD_FRESH != 0 {
        h.record(Hist::AgeRoad, r.step.saturating_sub(r.road_answers_step));
    }
    if r.bits & record_bits::DAMPER_FRESH != 0 {
        h.record(
            Hist::AgeDamper,
            r.step.saturating_sub(r.damper_answers_step),
        );
    }
    if r.road_round_trip_ns != NONE_NS {
        h.record(Hist::RoundTripRoad, r.road_round_trip_ns);
    }
    if r.damper_round_trip_ns != NONE_NS {
        h.record(Hist::RoundTripDamper, r.damper_round_trip_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summaries_follow_the_recorded_values() {
        let mut r = LatencyRecords::new();
        for v in 1..=1000u64 {
            r.record(Hist::Compute, v * 1000);
        }
        let s = r.summary(Hist::Compute);
        assert_eq!(s.count, 1000);
        assert!((s.p50 as f64 / 500_000.0 - 1.0).abs() < 2e-3);
        assert!((s.p99 as f64 / 990_000.0 - 1.0).abs() < 2e-3);
        assert!((s.max as f64 / 1_000_000.0 - 1.0).abs() < 1e-3);
        assert_eq!(r.summary(Hist::AgeRoad).count, 0);
    }

    #[test]
    fn coordinated_omission_fills_skipped_deadlines() {
        let mut r = LatencyRecords::new();
        // One 5 ms stall in a 1 ms loop: the corrected histogram adds the
        // 4, 3, 2 and 1 ms latencies the skipped deadlines would have seen.
        r.record_wakeup(5_000_000, 1_000_000);
        assert_eq!(r.get(Hist::Wakeup).len(), 1);
        assert_eq!(r.get(Hist::WakeupCorrected).len(), 5);
    }

    #[test]
    fn hgrm_text_has_the_standard_shape() {
        let mut h = Histogram::<u64>::new_with_bounds(1, HIGHEST_NS, 3).unwrap();
        for v in [100u64, 200, 300, 400, 1000] {
            h.record(v).unwrap();
        }
        let text = percentile_distribution(&h, 1.0);
        let mut lines = text.lines();
        assert!(lines.next().unwrap().contains("Value"));
        assert!(
            text.contains("#[Max     =     1000.000, Total count    =            5]"),
            "{text}"
        );
        let last_data = text
            .lines()
            .rfind(|l| !l.starts_with('#') && !l.trim().is_empty())
            .unwrap();
        assert!(last_data.contains("1.000000000000"), "{last_data}");
    }
}
