//! The `stats` snapshot: when the next is due, what it says, and how much
//! room before a deadline the slack work (the snapshot, the owners'
//! liveness, live tuning) needs, learnt from what it cost.

use qrm_protocol::wire::{LatencySnapshot, PROTOCOL_VERSION};

use crate::pacing::PaceCounts;
use crate::records::LatencyRecords;

/// Least room before the next deadline that slack work needs \[ns\].
const MIN_BUDGET_NS: u64 = 20_000;

/// When the next `stats` snapshot is due, and what slack work costs.
pub struct Telemetry {
    interval_ns: u64,
    last_ns: u64,
    last_step: u64,
    /// Decaying maximum of the slack work's duration \[ns\].
    worst_ns: u64,
}

/// What a snapshot reports besides the histograms.
pub struct SnapshotAt {
    /// Steps done.
    pub step: u64,
    /// The flags of the sample last published.
    pub flags: u32,
    /// Steps per second over the interval.
    pub rate_hz: f64,
    /// Now \[ns\].
    pub now_ns: u64,
    /// The plant's step \[ns\].
    pub dt_ns: u64,
}

impl Telemetry {
    /// Snapshots every `interval_ns` from `start_ns` (`u64::MAX`: never).
    pub fn new(interval_ns: u64, start_ns: u64) -> Telemetry {
        Telemetry {
            interval_ns,
            last_ns: start_ns,
            last_step: 0,
            worst_ns: 0,
        }
    }

    /// A snapshot is due.
    #[inline]
    pub fn due(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_ns) >= self.interval_ns
    }

    /// The rate since the last snapshot, `steps` done by `now_ns`; the
    /// next interval starts now.
    pub fn next_interval(&mut self, steps: u64, now_ns: u64) -> f64 {
        let rate = (steps - self.last_step) as f64 * 1e9
            / now_ns.saturating_sub(self.last_ns).max(1) as f64;
        self.last_ns = now_ns;
        self.last_step = steps;
        rate
    }

    /// Room before a deadline that slack work needs now \[ns\]: twice
    /// its recent worst, but never more than half a period, so that one
    /// slow call (an iceoryx2 connection set up inside a send, a
    /// preemption) cannot postpone the work for ever.
    pub fn budget_ns(&self, period_ns: u64) -> u64 {
        (2 * self.worst_ns).min(period_ns / 2).max(MIN_BUDGET_NS)
    }

    /// The work was postponed: its recent worst fades all the same.
    pub fn postponed(&mut self) {
        self.worst_ns -= self.worst_ns / 16;
    }

    /// The slack work took `cost_ns`.
    pub fn worked(&mut self, cost_ns: u64) {
        self.worst_ns = cost_ns.max(self.worst_ns - self.worst_ns / 64);
    }
}

/// The `stats` snapshot of a run so far.
pub fn snapshot(
    at: &SnapshotAt,
    pace: PaceCounts,
    faults: u64,
    records: &LatencyRecords,
) -> LatencySnapshot {
    LatencySnapshot {
        version: PROTOCOL_VERSION,
        flags: at.flags,
        step: at.step,
        sim_time_ns: at.step * at.dt_ns,
        publish_time_ns: at.now_ns,
        rate_hz: at.rate_hz,
        overruns: pace.overruns,
        skipped: pace.skipped_ticks,
        faults,
        histograms: records.summaries(),
    }
}
