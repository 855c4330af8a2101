//! The one place the modes differ: what a step waits for before it runs,
//! and what the loop does that only some modes need. The loop asks the
//! gate (`publishes`, `times`, `stages_road`, ...), never the mode.
//!
//! Realtime waits for the deadline of step k (polling the command services
//! while it spins); lockstep waits, after publishing sample k, for every
//! external source's answer to it; offline waits for nothing.

use std::sync::atomic::{AtomicBool, Ordering};

use qrm_protocol::clock::{spin_after_wait_ns, Clock, SPIN_BEFORE_YIELD_NS};
use qrm_protocol::wire::sensor_flags;

use super::overrun_watch::OverrunWatch;
use super::sources::Sources;
use super::transport::Transport;
use crate::pacing::{wait_until, Pace, PaceCounts, Pacer};
use crate::records::LatencyRecords;
use crate::run_config::RunConfig;
use crate::words::{EndReason, Mode};

/// Lockstep: while the answer to sample k is late, sample k goes out again
/// this often \[ns\]: a client that subscribed after it was published (one
/// starting late, or on another host behind `qrm link`, whose relay counts as
/// a publisher from the start) gets it; clients that have it drop the copy
/// (same step).
pub const LOCKSTEP_REPUBLISH_NS: u64 = 20_000_000;

/// Step indices of overruns kept for `summary.json`, at most.
const MAX_OVERRUN_LOG: usize = 100_000;

/// What a step waits for.
pub enum Gate {
    /// The deadline `t0 + k dt` of an absolute-deadline pacer.
    Realtime(Deadlines),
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

/// Realtime's pacer and what it keeps of the overruns.
pub struct Deadlines {
    pacer: Pacer,
    overrun_steps: Vec<u64>,
    watch: OverrunWatch,
}

/// How a wait for the answers to a sample ended, short of a fault.
pub enum Awaited {
    /// Every external source answered, the last at this time \[ns\] (in
    /// lockstep; otherwise the step's start): the plant's compute starts.
    Answered(u64),
    /// Still waiting, and the sample is due to go out again (`now` \[ns\]).
    Late(u64),
}

/// The realtime deadline a step woke at.
#[derive(Debug, Clone, Copy)]
pub struct Woke {
    /// When the wait ended \[ns\].
    pub woke_ns: u64,
    /// `woke - deadline` \[ns\].
    pub latency_ns: u64,
}

impl Gate {
    /// The gate of `cfg`'s mode and the run's start on `clock` (0 offline,
    /// where no clock is read); realtime's first deadline `start_delay_ns`
    /// after it.
    pub fn new<C: Clock>(cfg: &RunConfig, clock: &C) -> (Gate, u64) {
        let start_ns = match cfg.mode {
            Mode::Offline => 0,
            _ => clock.now_ns(),
        };
        let gate = match cfg.mode {
            Mode::Realtime => Gate::Realtime(Deadlines {
                pacer: Pacer::new(cfg.pacer, start_ns + cfg.start_delay_ns),
                overrun_steps: faulted_in(MAX_OVERRUN_LOG.min(cfg.steps as usize + 1)),
                watch: OverrunWatch::new(cfg.pacer.period_ns),
            }),
            Mode::Lockstep => Gate::Lockstep {
                timeout_ns: cfg.lockstep_timeout_ns,
                spin_ns: SPIN_BEFORE_YIELD_NS,
            },
            Mode::Offline => Gate::Offline,
        };
        (gate, start_ns)
    }

    /// Samples go out (nobody listens offline).
    #[inline]
    pub fn publishes(&self) -> bool {
        !matches!(self, Gate::Offline)
    }

    /// The clock is read: timestamps, compute times, telemetry (offline
    /// reads none at all).
    #[inline]
    pub fn times(&self) -> bool {
        !matches!(self, Gate::Offline)
    }

    /// The scenario's road of a step is evaluated while the answers are in
    /// flight, and a step's record is staged to be written then; offline
    /// nothing is in flight, and both happen where they are used.
    #[inline]
    pub fn overlaps(&self) -> bool {
        !matches!(self, Gate::Offline)
    }

    /// Commands have deadlines to watch (timeouts, the wall clock).
    #[inline]
    pub fn has_deadlines(&self) -> bool {
        matches!(self, Gate::Realtime(_))
    }

    /// A step waits for every external source's answer to its sample.
    #[inline]
    pub fn awaits_answers(&self) -> bool {
        matches!(self, Gate::Lockstep { .. })
    }

    /// A step's time starts when its sample goes out (not at a deadline).
    #[inline]
    pub fn starts_at_publish(&self) -> bool {
        !matches!(self, Gate::Realtime(_))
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
            Gate::Realtime(d) => d.pacer.counts(),
            _ => PaceCounts::default(),
        }
    }

    /// The realtime period \[ns\] (0 otherwise).
    pub fn period_ns(&self) -> u64 {
        match self {
            Gate::Realtime(d) => d.pacer.config().period_ns,
            _ => 0,
        }
    }

    /// The deadline of the next step (realtime).
    pub fn next_deadline_ns(&self) -> Option<u64> {
        match self {
            Gate::Realtime(d) => Some(d.pacer.next_deadline_ns()),
            _ => None,
        }
    }

    /// Realtime: the run's clock starts again at `now_ns` (after the
    /// pre-roll): the first deadline one period later.
    pub fn restart(&mut self, now_ns: u64) {
        if let Gate::Realtime(d) = self {
            let config = *d.pacer.config();
            d.pacer = Pacer::new(config, now_ns + config.period_ns);
        }
    }

    /// The step indices of the overruns (the first 100 000).
    pub fn take_overrun_steps(&mut self) -> Vec<u64> {
        match self {
            Gate::Realtime(d) => std::mem::take(&mut d.overrun_steps),
            _ => Vec::new(),
        }
    }

    /// Drains the external sources (lockstep reads each only until it
    /// answered `published_up_to`).
    #[inline]
    pub fn poll<T: Transport>(
        &self,
        ports: &T,
        sources: &mut Sources,
        now: u64,
        busy: bool,
        published_up_to: u64,
    ) {
        let until_answered = matches!(self, Gate::Lockstep { .. });
        sources.poll(ports, now, busy, published_up_to, until_answered);
    }

    /// Realtime: waits for the deadline of step k, then takes what arrived
    /// up to it (answers to sample k - 1 at the latest, so every command
    /// acts one step after its sample, however fast the controller). The
    /// wake-up goes into `records`; `None` outside realtime.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn wait_for_deadline<T: Transport, C: Clock>(
        &mut self,
        k: u64,
        clock: &C,
        ports: &T,
        sources: &mut Sources,
        records: &mut LatencyRecords,
        pending_flags: &mut u32,
    ) -> Result<Option<Woke>, EndReason> {
        let Gate::Realtime(d) = self else {
            return Ok(None);
        };
        let before = k.saturating_sub(1);
        let pace = d.pacer.wait(clock, &mut |now, busy| {
            sources.poll(ports, now, busy, before, false)
        });
        let (wake, halt) = match pace {
            Pace::Run(w) => (w, None),
            Pace::Halt { wake, consecutive } => (wake, Some(consecutive)),
        };
        records.record_wakeup(wake.latency_ns, d.pacer.config().period_ns);
        if wake.overrun {
            *pending_flags |= sensor_flags::OVERRUN;
            d.overran(k, wake.woke_ns);
        }
        if let Some(consecutive) = halt {
            return Err(EndReason::Halted {
                step: k,
                consecutive,
            });
        }
        let now = clock.now_ns();
        sources.poll(ports, now, true, before, false);
        Ok(Some(Woke {
            woke_ns: wake.woke_ns,
            latency_ns: wake.latency_ns,
        }))
    }

    /// Lockstep: waits for every external source's answer to sample k
    /// (published at `woke_ns`), until every one is in, the sample is due to
    /// go out again (`republish_at`, moved on), or a fault: a source silent
    /// for the timeout, a stop. `Answered(woke_ns)` at once in the other modes.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn await_answers<T: Transport, C: Clock>(
        &mut self,
        k: u64,
        woke_ns: u64,
        republish_at: &mut u64,
        clock: &C,
        ports: &T,
        sources: &mut Sources,
        stop: &AtomicBool,
    ) -> Result<Awaited, EndReason> {
        let Gate::Lockstep {
            timeout_ns,
            spin_ns,
        } = self
        else {
            return Ok(Awaited::Answered(woke_ns));
        };
        loop {
            let now = clock.now_ns();
            sources.poll(ports, now, true, k, true);
            let Some(source) = sources.missing_answer(k) else {
                *spin_ns = spin_after_wait_ns(now - woke_ns);
                return Ok(Awaited::Answered(now));
            };
            if now >= *republish_at {
                *republish_at = now + LOCKSTEP_REPUBLISH_NS;
                return Ok(Awaited::Late(now));
            }
            if stop.load(Ordering::Relaxed) {
                return Err(EndReason::Stopped);
            }
            if now - woke_ns > *timeout_ns {
                return Err(EndReason::LockstepTimeout { source, step: k });
            }
            // A round trip is a few µs: spin; waiting longer than that means
            // the answerer shares our core (three processes on two cores), so yield.
            if now - woke_ns >= *spin_ns {
                clock.yield_now();
            } else {
                clock.spin_once();
            }
        }
    }

    /// Realtime: the last state goes out at its own deadline.
    pub fn wait_for_final_deadline<C: Clock>(&self, clock: &C) {
        if let Gate::Realtime(d) = self {
            let deadline = d.pacer.next_deadline_ns();
            let _ = wait_until(clock, deadline, d.pacer.config().wait, &mut |_, _| {});
        }
    }
}

impl Deadlines {
    /// Step k overran its period (the cold path): kept, and said when the
    /// machine does not keep the rate.
    #[cold]
    fn overran(&mut self, k: u64, woke_ns: u64) {
        if self.overrun_steps.len() < MAX_OVERRUN_LOG {
            self.overrun_steps.push(k);
        }
        let overruns = self.pacer.counts().overruns;
        if let Some((over, steps)) = self.watch.overran(k, overruns, woke_ns) {
            crate::note!(
                "qrm plant: warning: {over} of the last {steps} steps overran their period \
                 ({:.0} Hz asked): this machine does not keep the rate (step {k}; \
                 --overrun halt stops such a run)",
                1e9 / self.pacer.config().period_ns as f64
            );
        }
    }
}

/// An empty vector with room for `n`, its pages faulted in now: a step that
/// pushes onto it never takes a page fault (an overrun every few steps
/// reached a new page every few seconds in a long run).
fn faulted_in(n: usize) -> Vec<u64> {
    let mut v = Vec::with_capacity(n);
    for slot in v.spare_capacity_mut() {
        // Volatile: the zeros are never read, and must not be optimized away.
        // SAFETY: a slot of the vector's own allocation.
        unsafe { std::ptr::write_volatile(slot.as_mut_ptr(), 0) };
    }
    v
}
