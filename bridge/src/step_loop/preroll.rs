//! Realtime across hosts: before step 0, sample 0 goes out every
//! [`LOCKSTEP_REPUBLISH_NS`](super::gate::LOCKSTEP_REPUBLISH_NS) until every
//! external source whose only publishers are relays (`qrm link`) has
//! answered it, for at most the lockstep timeout (10 s at most). A relay publishes from the
//! moment its link runs, before its remote client can see a sample (the
//! link still discovering the plant's services), so without this a remote
//! controller meets a plant already in fallback. The clock of the run (its
//! deadlines, its timeouts) starts after it; the answers to the pre-roll
//! sample are not applied (the clients answer sample 1 next, the copy of
//! sample 0 at the start being one they have).

use std::sync::atomic::{AtomicBool, Ordering};

use super::gate::LOCKSTEP_REPUBLISH_NS;
use super::{EndReason, Gate, SourceKind, StepLoop, StepState, Transport};
use crate::clock::Clock;
use crate::flight_log::StepSink;
use crate::pacing::Pacer;

impl<T: Transport, C: Clock, S: StepSink> StepLoop<'_, T, C, S> {
    /// The pre-roll, in realtime only and only for relayed sources.
    pub(super) fn relay_preroll(&mut self, stop: &AtomicBool) -> Result<(), EndReason> {
        let Gate::Realtime(pacer) = &self.gate else {
            return Ok(());
        };
        let config = *pacer.config();
        let road = self.road.external() && self.ports.relays_only(SourceKind::Road);
        let damper = self.damper.external() && self.ports.relays_only(SourceKind::Damper);
        if !road && !damper {
            return Ok(());
        }
        let t0 = self.clock.now_ns();
        let mut next = t0;
        loop {
            let now = self.clock.now_ns();
            if stop.load(Ordering::Relaxed) {
                return Err(EndReason::Stopped);
            }
            if now >= next {
                let mut st = StepState::START;
                self.publish_sample(0, &mut st);
                self.counts.samples_republished += 1;
                next = now + LOCKSTEP_REPUBLISH_NS;
            }
            self.poll_sources(now, true, 0);
            let answered = (!road || self.road.intake.has_answered(0))
                && (!damper || self.damper.intake.has_answered(0));
            if answered || now - t0 > self.preroll_ns {
                break;
            }
            self.clock.sleep_until_ns((now + 200_000).min(next));
        }
        // The run starts now: its deadlines, its timeouts, its sample 0.
        let now = self.clock.now_ns();
        self.gate = Gate::Realtime(Pacer::new(config, now + config.period_ns));
        self.start_ns = now;
        self.road.intake.pending = None;
        self.damper.intake.pending = None;
        Ok(())
    }
}
