//! The plant's two command sources, road and damper, as the loop reads
//! them: their queues drained, who has answered which sample, an e-stop
//! request. The gate polls them while it waits; the loop takes their inputs.

use std::sync::atomic::{AtomicBool, Ordering};

use qrm_protocol::clock::Clock;

use super::source::{Damper, Input, Plate};
use super::transport::Transport;
use crate::intake::EstopRequest;
use crate::pacing::WaitStrategy;
use crate::run_config::RunConfig;
use crate::words::{Source, SourceKind};

/// Both sources.
pub struct Sources {
    /// `cmd/road`, or the scenario's road.
    pub road: Input<Plate>,
    /// `cmd/damper`, or the scenario's controller.
    pub damper: Input<Damper>,
}

impl Sources {
    /// Drains the external sources' command queues. Lockstep stops reading
    /// a source once it answered the newest sample (`until_answered`): the
    /// receive that would only say "nothing more" is on the round trip, and
    /// whatever else is queued is read in the next step.
    #[inline]
    pub fn poll<T: Transport>(
        &mut self,
        ports: &T,
        now: u64,
        busy: bool,
        published_up_to: u64,
        until_answered: bool,
    ) {
        let done = |answered: bool| until_answered && answered;
        if self.road.external() {
            while let Some((c, origin)) = ports.take_road() {
                self.road
                    .intake
                    .offer(c, origin, now, busy, published_up_to);
                if done(self.road.intake.has_answered(published_up_to)) {
                    break;
                }
            }
        }
        if self.damper.external() {
            while let Some((c, origin)) = ports.take_damper() {
                self.damper
                    .intake
                    .offer(c, origin, now, busy, published_up_to);
                if done(self.damper.intake.has_answered(published_up_to)) {
                    break;
                }
            }
        }
    }

    /// Drains the services of the sources the plant runs itself, once a
    /// step (not in the polling loops, where it would slow the sight of an
    /// answer): an e-stop request there is obeyed like any other.
    #[inline]
    pub fn drain_internal<T: Transport>(&mut self, ports: &T) {
        if !self.road.external() {
            while let Some((c, origin)) = ports.take_road() {
                self.road.intake.offer_to_internal(c, origin);
            }
        }
        if !self.damper.external() {
            while let Some((c, origin)) = ports.take_damper() {
                self.damper.intake.offer_to_internal(c, origin);
            }
        }
    }

    /// The first external source that has not answered sample `k`.
    #[inline]
    pub fn missing_answer(&self, k: u64) -> Option<SourceKind> {
        if self.road.external() && !self.road.intake.has_answered(k) {
            return Some(SourceKind::Road);
        }
        if self.damper.external() && !self.damper.intake.has_answered(k) {
            return Some(SourceKind::Damper);
        }
        None
    }

    /// An e-stop request from any publisher on either service: the source,
    /// the request, and whether the source is external.
    #[inline]
    pub fn estop_request(&self) -> Option<(SourceKind, EstopRequest, bool)> {
        // Two plain tests: the common case (no request) reads two bytes.
        if let Some(r) = self.road.intake.estop_request {
            Some((SourceKind::Road, r, self.road.external()))
        } else {
            self.damper
                .intake
                .estop_request
                .map(|r| (SourceKind::Damper, r, self.damper.external()))
        }
    }

    /// Either source is in its fallback.
    #[inline]
    pub fn in_fallback(&self) -> bool {
        self.road.in_fallback || self.damper.in_fallback
    }

    /// The sequence numbers of the commands applied last (road, damper).
    #[inline]
    pub fn applied_seqs(&self) -> (u64, u64) {
        (self.road.applied.seq, self.damper.applied.seq)
    }

    /// Forgets the answers taken before the run's clock started (the
    /// realtime pre-roll's).
    pub fn forget_pending(&mut self) {
        self.road.intake.pending = None;
        self.damper.intake.pending = None;
    }
}

/// Waits until every external source has a publisher, or `timeout_ns`.
/// Returns the sources still missing.
pub fn wait_for_sources<C: Clock>(
    ports: &impl Transport,
    cfg: &RunConfig,
    clock: &C,
    timeout_ns: u64,
    stop: &AtomicBool,
) -> Vec<SourceKind> {
    let t0 = clock.now_ns();
    loop {
        let mut missing = Vec::new();
        if cfg.road == Source::External && ports.road_publishers() == 0 {
            missing.push(SourceKind::Road);
        }
        if cfg.damper == Source::External && ports.damper_publishers() == 0 {
            missing.push(SourceKind::Damper);
        }
        if missing.is_empty() || clock.now_ns() - t0 > timeout_ns || stop.load(Ordering::Relaxed) {
            return missing;
        }
        crate::pacing::wait_until(
            clock,
            clock.now_ns() + 1_000_000,
            WaitStrategy::Sleep,
            &mut |_, _| {},
        );
    }
}
