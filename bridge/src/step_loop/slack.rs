//! Work that is not the step's: the `stats` snapshot, the owners'
//! liveness and live-tuning requests, run by the
//! step thread in the slack after a step, never in
//! front of a deadline and never while a controller's answer is in flight
//! (the plant would see it late and count its own work as round trip).

use super::{StepLoop, Transport};
use crate::clock::Clock;
use crate::flight_log::StepSink;
use crate::wire::{LatencySnapshot, PROTOCOL_VERSION};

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

    #[inline]
    fn due(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_ns) >= self.interval_ns
    }

    /// Room before a deadline that slack work needs now \[ns\]: twice
    /// its recent worst, but never more than half a period, so that one
    /// slow call (an iceoryx2 connection set up inside a send, a
    /// preemption) cannot postpone the work for ever.
    fn budget_ns(&self, period_ns: u64) -> u64 {
        (2 * self.worst_ns).min(period_ns / 2).max(MIN_BUDGET_NS)
    }

    /// The work was postponed: its recent worst fades all the same.
    fn postponed(&mut self) {
        self.worst_ns -= self.worst_ns / 16;
    }
}

impl<T: Transport, C: Clock, S: StepSink> StepLoop<'_, T, C, S> {
    /// After step k: telemetry, owners and tuning, if due and if there is room.
    #[inline]
    pub(super) fn slack(&mut self, k: u64, flags: u32, now: u64) {
        self.slack_ns = 0;
        if self.gate.is_offline() {
            return;
        }
        let stats_due = self.telemetry.due(now);
        let owners_due = self.owners_check_due(now);
        let params_due = self.params_due() && self.answers_in_for_params(k, now);
        if !stats_due && !owners_due && !params_due {
            return;
        }
        let now = match self.gate.next_deadline_ns() {
            Some(deadline) => match self.room_before(k, now, deadline) {
                Some(now) => now,
                None => {
                    self.telemetry.postponed();
                    return;
                }
            },
            None => now,
        };
        if stats_due {
            let t = &self.telemetry;
            let rate =
                (k + 1 - t.last_step) as f64 * 1e9 / now.saturating_sub(t.last_ns).max(1) as f64;
            self.publish_stats(k + 1, flags, rate, now);
            self.telemetry.last_ns = now;
            self.telemetry.last_step = k + 1;
        }
        if owners_due {
            self.check_owners_alive(now);
        }
        if params_due {
            // Checked after step k: a change acts from step k + 1.
            self.serve_params(k + 1);
        }
        let cost = self.clock.now_ns().saturating_sub(now);
        self.slack_ns = cost.max(1);
        let t = &mut self.telemetry;
        t.worst_ns = cost.max(t.worst_ns - t.worst_ns / 64);
    }

    /// Realtime: waits (polling) until every external source answered
    /// sample k or a quarter period went by, then says whether the work
    /// fits before `deadline`. `None`: postpone it to a later step.
    fn room_before(&mut self, k: u64, mut now: u64, deadline: u64) -> Option<u64> {
        let give_up = now + self.gate.period_ns() / 4;
        while self.missing_answer(k).is_some() && now < give_up {
            self.clock.spin_once();
            now = self.clock.now_ns();
            self.poll_sources(now, true, k);
        }
        let budget = self.telemetry.budget_ns(self.gate.period_ns());
        (deadline.saturating_sub(now) > budget).then_some(now)
    }

    /// Publishes a `stats` snapshot.
    pub(super) fn publish_stats(&mut self, step: u64, flags: u32, rate_hz: f64, now: u64) {
        let pace = self.gate.pace_counts();
        let counts = self.run_counts();
        let snap = LatencySnapshot {
            version: PROTOCOL_VERSION,
            flags,
            step,
            sim_time_ns: step * self.plant.dt_ns(),
            publish_time_ns: now,
            rate_hz,
            overruns: pace.overruns,
            skipped: pace.skipped_ticks,
            faults: counts.road.faults() + counts.damper.faults(),
            histograms: self.records.summaries(),
        };
        self.ports.publish_stats(&snap);
    }
}
