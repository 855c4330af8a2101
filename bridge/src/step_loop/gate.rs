//! The one place the modes differ: what a step waits for before it runs.
//!
//! Realtime waits for the deadline of step k (polling the command services
//! while it spins); lockstep waits, after publishing sample k, for every
//! external source's answer to it; offline waits for nothing.

use std::sync::atomic::{AtomicBool, Ordering};

use super::source::{Damper, Input, Plate};
use super::{EndReason, SourceKind, StepLoop, StepState, Transport, MAX_OVERRUN_LOG};
use crate::clock::{spin_after_wait_ns, Clock};
use crate::flight_log::StepSink;
use crate::pacing::{wait_until, Pace, PaceCounts, Pacer};
use crate::wire::sensor_flags;

/// Lockstep: while the answer to sample k is late, sample k goes out again
/// this often \[ns\]: a client that subscribed after it was published (one
/// starting late, or on another host behind `qrm link`, whose relay counts as
/// a publisher from the start) gets it; clients that have it drop the copy
/// (same step).
pub const LOCKSTEP_REPUBLISH_NS: u64 = 20_000_000;

/// What a step waits for.
pub enum Gate {
    /// The deadline `t0 + k dt` of an absolute-deadline pacer.
    Realtime(Pacer),
    /// Every external source's answer to the sample just published.
    Lockstep {
        /// Longest wait for one answer \[ns\].
        timeout_ns: u64,
        /// How long the next wait spins before it yields \[ns\].
        spin_ns: u64,
    },
    /// Nothing.
    Offline,
}

impl Gate {
    /// Realtime.
    #[inline]
    pub fn is_realtime(&self) -> bool {
        matches!(self, Gate::Realtime(_))
    }

    /// Offline: no clock is read at all.
    #[inline]
    pub fn is_offline(&self) -> bool {
        matches!(self, Gate::Offline)
    }

    /// The mode's bits of every sample's flags.
    #[inline]
    pub fn flags(&self) -> u32 {
        match self {
            Gate::Lockstep { .. } => sensor_flags::LOCKSTEP,
            _ => 0,
        }
    }

    /// The pacer's counters (zero outside realtime).
    #[inline]
    pub fn pace_counts(&self) -> PaceCounts {
        match self {
            Gate::Realtime(p) => p.counts(),
            _ => PaceCounts::default(),
        }
    }

    /// The realtime period \[ns\] (0 otherwise).
    pub fn period_ns(&self) -> u64 {
        match self {
            Gate::Realtime(p) => p.config().period_ns,
            _ => 0,
        }
    }

    /// The deadline of the next step (realtime).
    pub fn next_deadline_ns(&self) -> Option<u64> {
        match self {
            Gate::Realtime(p) => Some(p.next_deadline_ns()),
            _ => None,
        }
    }
}

/// Drains the external sources' command queues.
#[inline]
fn poll<T: Transport>(
    ports: &T,
    road: &mut Input<Plate>,
    damper: &mut Input<Damper>,
    now: u64,
    busy: bool,
    published_up_to: u64,
    until_answered: bool,
) {
    // Lockstep stops reading a source once it answered the newest sample:
    // the receive that would only say "nothing more" is on the round trip,
    // and whatever else is queued is read in the next step.
    let done = |answered: bool| until_answered && answered;
    if road.external() {
        while let Some((c, origin)) = ports.take_road() {
            road.intake.offer(c, origin, now, busy, published_up_to);
            if done(road.intake.has_answered(published_up_to)) {
                break;
            }
        }
    }
    if damper.external() {
        while let Some((c, origin)) = ports.take_damper() {
            damper.intake.offer(c, origin, now, busy, published_up_to);
            if done(damper.intake.has_answered(published_up_to)) {
                break;
            }
        }
    }
}

/// Drains the services of the sources the plant runs itself, once a step
/// (not in the polling loops, where it would slow the sight of an answer):
/// an e-stop request there is obeyed like any other.
#[inline]
fn drain_internal<T: Transport>(ports: &T, road: &mut Input<Plate>, damper: &mut Input<Damper>) {
    if !road.external() {
        while let Some((c, origin)) = ports.take_road() {
            road.intake.offer_to_internal(c, origin);
        }
    }
    if !damper.external() {
        while let Some((c, origin)) = ports.take_damper() {
            damper.intake.offer_to_internal(c, origin);
        }
    }
}

impl<T: Transport, C: Clock, S: StepSink> StepLoop<'_, T, C, S> {
    /// Drains the services of internal sources (for e-stop requests).
    #[inline]
    pub(super) fn drain_internal_sources(&mut self) {
        drain_internal(self.ports, &mut self.road, &mut self.damper);
    }

    /// Drains the external sources' command services.
    #[inline]
    pub(super) fn poll_sources(&mut self, now: u64, busy: bool, published_up_to: u64) {
        let until_answered = matches!(self.gate, Gate::Lockstep { .. });
        poll(
            self.ports,
            &mut self.road,
            &mut self.damper,
            now,
            busy,
            published_up_to,
            until_answered,
        );
    }

    /// Realtime: waits for the deadline of step k, then takes what arrived
    /// up to it (answers to sample k - 1 at the latest, so every command
    /// acts one step after its sample, however fast the controller).
    #[inline]
    pub(super) fn wait_for_deadline(
        &mut self,
        k: u64,
        st: &mut StepState,
    ) -> Result<(), EndReason> {
        let Gate::Realtime(pacer) = &mut self.gate else {
            return Ok(());
        };
        let before = k.saturating_sub(1);
        let (ports, road, damper) = (self.ports, &mut self.road, &mut self.damper);
        let pace = pacer.wait(self.clock, &mut |now, busy| {
            poll(ports, road, damper, now, busy, before, false)
        });
        let (wake, halt) = match pace {
            Pace::Run(w) => (w, None),
            Pace::Halt { wake, consecutive } => (wake, Some(consecutive)),
        };
        self.records
            .record_wakeup(wake.latency_ns, pacer.config().period_ns);
        if wake.overrun {
            self.pending_flags |= sensor_flags::OVERRUN;
            if self.overrun_steps.len() < MAX_OVERRUN_LOG {
                self.overrun_steps.push(k);
            }
            let overruns = pacer.counts().overruns;
            if let Some((over, steps)) = self.overrun_watch.overran(k, overruns, wake.woke_ns) {
                crate::note!(
                    "qrm plant: warning: {over} of the last {steps} steps overran their period \
                     ({:.0} Hz asked): this machine does not keep the rate (step {k}; \
                     --overrun halt stops such a run)",
                    1e9 / pacer.config().period_ns as f64
                );
            }
        }
        if let Some(consecutive) = halt {
            return Err(EndReason::Halted {
                step: k,
                consecutive,
            });
        }
        st.woke_ns = wake.woke_ns;
        st.wakeup_latency_ns = wake.latency_ns;
        let now = self.clock.now_ns();
        self.poll_sources(now, true, before);
        Ok(())
    }

    /// The first external source that has not answered sample `k`.
    #[inline]
    pub(super) fn missing_answer(&self, k: u64) -> Option<SourceKind> {
        if self.road.external() && !self.road.intake.has_answered(k) {
            return Some(SourceKind::Road);
        }
        if self.damper.external() && !self.damper.intake.has_answered(k) {
            return Some(SourceKind::Damper);
        }
        None
    }

    /// Lockstep: waits for every external source's answer to sample k; a
    /// source silent for the timeout ends the run.
    #[inline]
    pub(super) fn await_answers(
        &mut self,
        k: u64,
        st: &mut StepState,
        stop: &AtomicBool,
    ) -> Result<(), EndReason> {
        let Gate::Lockstep {
            timeout_ns,
            spin_ns,
        } = self.gate
        else {
            return Ok(());
        };
        let mut republish_at = st.woke_ns + LOCKSTEP_REPUBLISH_NS;
        loop {
            let now = self.clock.now_ns();
            self.poll_sources(now, true, k);
            let Some(source) = self.missing_answer(k) else {
                if let Gate::Lockstep { spin_ns, .. } = &mut self.gate {
                    *spin_ns = spin_after_wait_ns(now - st.woke_ns);
                }
                return Ok(());
            };
            if now >= republish_at {
                republish_at = now + LOCKSTEP_REPUBLISH_NS;
                // A relay that remade its publisher (a `qrm link` reopening
                // a bridge) sends the answer from a new one, refused while
                // the old one is the owner: released here, not after the step.
                if self.owners_check_due(now) {
                    self.check_owners_alive(now);
                }
                self.republish();
            }
            if stop.load(Ordering::Relaxed) {
                return Err(EndReason::Stopped);
            }
            if now - st.woke_ns > timeout_ns {
                return Err(EndReason::LockstepTimeout { source, step: k });
            }
            // A round trip is a few µs: spin; waiting longer than that means
            // the answerer shares our core (three processes on two cores), so yield.
            if now - st.woke_ns >= spin_ns {
                self.clock.yield_now();
            } else {
                self.clock.spin_once();
            }
        }
    }

    #[cold]
    fn republish(&mut self) {
        if self.ports.publish_sample(&self.last_wire) {
            self.counts.samples_republished += 1;
        }
    }

    /// Realtime: the last state goes out at its own deadline.
    pub(super) fn wait_for_final_deadline(&mut self) {
        if let Gate::Realtime(pacer) = &self.gate {
            let deadline = pacer.next_deadline_ns();
            let _ = wait_until(self.clock, deadline, pacer.config().wait, &mut |_, _| {});
        }
    }
}
