//! What a run of the loop returns: why it ended, its counters, the pacer's
//! counts, the overrun steps and every histogram.

use serde::Serialize;

use super::tune::TuneCounts;
use crate::pacing::PaceCounts;
use crate::records::LatencyRecords;
use crate::safety::SourceCounts;
use crate::words::EndReason;

/// Counters of one run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RunCounts {
    /// Steps integrated.
    pub steps: u64,
    /// Samples published.
    pub samples_published: u64,
    /// Samples the transport refused (counted, never retried).
    pub publish_errors: u64,
    /// Samples published again: in lockstep while their answer was late
    /// (every 20 ms), for a client that joined after the sample went out,
    /// e.g. across a link (`qrm link`); in realtime, sample 0 before the run
    /// while a relayed source had not answered it (the pre-roll).
    pub samples_republished: u64,
    /// Road commands taken (fresh ones).
    pub road_commands: u64,
    /// Damper commands taken (fresh ones).
    pub damper_commands: u64,
    /// Steps without any command yet from an external source.
    pub steps_without_command: u64,
    /// Round trips not recorded because the sample answered was too old.
    pub round_trips_unmatched: u64,
    /// The road source's intake, limit and fallback counters.
    pub road: SourceCounts,
    /// The damper source's.
    pub damper: SourceCounts,
    /// Live tuning.
    pub tuning: TuneCounts,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Why it ended.
    pub end: EndReason,
    /// Counters.
    pub counts: RunCounts,
    /// Pacing counters (realtime).
    pub pace: PaceCounts,
    /// Step indices of overruns (the first 100 000).
    pub overrun_steps: Vec<u64>,
    /// Every histogram.
    pub records: LatencyRecords,
    /// Wall time of the loop \[ns\].
    pub wall_ns: u64,
}
