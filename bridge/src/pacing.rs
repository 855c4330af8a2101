//! Hard-rate pacing (`docs/design.md`, `docs/protocol.md`): absolute integer-ns deadlines `t0 + k dt`,
//! three ways to wait, and what to do when a step starts late.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use qrm_protocol::clock::Clock;

/// How the loop waits for its next deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitStrategy {
    /// `clock_nanosleep(TIMER_ABSTIME)` to the deadline: no CPU, the OS's wake-up jitter.
    Sleep,
    /// Busy until the deadline: the lowest jitter, one core taken (yields when starved).
    Spin,
    /// Sleep to `deadline - margin`, then spin. The pacer widens the margin
    /// to the sleeps' recent worst overshoot (a decaying maximum) plus
    /// 20 us, so a noisy OS costs CPU, not latency.
    Hybrid {
        /// The least margin before the deadline \[ns\].
        margin_ns: u64,
    },
}

impl WaitStrategy {
    /// The default hybrid margin \[ns\].
    pub const DEFAULT_MARGIN_NS: u64 = 100_000;

    /// Name as in files and flags.
    pub fn name(self) -> &'static str {
        match self {
            WaitStrategy::Sleep => "sleep",
            WaitStrategy::Spin => "spin",
            WaitStrategy::Hybrid { .. } => "hybrid",
        }
    }
}

impl fmt::Display for WaitStrategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WaitStrategy::Hybrid { margin_ns } => {
                write!(f, "hybrid (margin {} us)", margin_ns / 1000)
            }
            other => f.write_str(other.name()),
        }
    }
}

impl FromStr for WaitStrategy {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sleep" => Ok(WaitStrategy::Sleep),
            "spin" => Ok(WaitStrategy::Spin),
            "hybrid" => Ok(WaitStrategy::Hybrid {
                margin_ns: WaitStrategy::DEFAULT_MARGIN_NS,
            }),
            _ => Err(format!(
                "`{s}` is not a wait strategy: one of sleep, spin, hybrid"
            )),
        }
    }
}

/// What to do with a step that starts after the next deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum OverrunPolicy {
    /// Run the missed steps at once, back to back, up to `max_burst` of them;
    /// ticks beyond that are skipped. Sim time stays locked to wall time.
    CatchUp {
        /// Most missed steps run back to back after one stall.
        max_burst: u64,
    },
    /// Drop the missed ticks and go on from the current one: sim time slips
    /// behind wall time by the ticks skipped.
    Skip {},
    /// Like `catch_up` without a bound, but stop the run after `consecutive`
    /// overrun steps in a row.
    Halt {
        /// Overrun steps in a row that stop the run.
        consecutive: u64,
    },
}

impl Default for OverrunPolicy {
    fn default() -> Self {
        OverrunPolicy::CatchUp { max_burst: 10 }
    }
}

/// Pacing settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacerConfig {
    /// The step \[ns\].
    pub period_ns: u64,
    /// How to wait.
    pub wait: WaitStrategy,
    /// What to do when late.
    pub policy: OverrunPolicy,
    /// Steps at the start whose overruns count apart and never halt (caches,
    /// page faults and first connections make the first steps slow).
    pub grace_steps: u64,
}

/// One wake-up of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// Wall tick index: the deadline is `t0 + tick * period`.
    pub tick: u64,
    /// The deadline waited for \[ns\].
    pub deadline_ns: u64,
    /// When the wait ended \[ns\].
    pub woke_ns: u64,
    /// `woke - deadline` \[ns\].
    pub latency_ns: u64,
    /// The step starts after the next deadline (latency >= one period).
    pub overrun: bool,
    /// Within the grace period.
    pub in_grace: bool,
    /// Ticks skipped after this wake-up by the policy.
    pub skipped_ticks: u64,
}

/// The pacer's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// Run the step.
    Run(Wake),
    /// The halt policy's limit was reached: stop the run.
    Halt {
        /// The wake-up that reached it.
        wake: Wake,
        /// Overrun steps in a row.
        consecutive: u64,
    },
}

/// Counters the pacer keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct PaceCounts {
    /// Wake-ups so far (steps run).
    pub wakeups: u64,
    /// Overrun steps after the grace period.
    pub overruns: u64,
    /// Overrun steps within the grace period.
    pub overruns_in_grace: u64,
    /// Ticks skipped by the policy.
    pub skipped_ticks: u64,
    /// Longest run of overrun steps in a row.
    pub max_consecutive: u64,
}

/// Absolute-deadline pacer.
#[derive(Debug, Clone)]
pub struct Pacer {
    cfg: PacerConfig,
    t0_ns: u64,
    next_tick: u64,
    consecutive: u64,
    counts: PaceCounts,
    /// Decaying maximum of how late sleeps return \[ns\].
    oversleep_ns: u64,
}

/// Margin added to the worst recent oversleep in hybrid waits \[ns\].
const HYBRID_GUARD_NS: u64 = 20_000;

/// A gap between two clock readings in a busy wait that means the waiter
/// was not running: time to yield so whoever starved it can finish.
const STARVED_NS: u64 = 50_000;

impl Pacer {
    /// A pacer whose tick 0 is at `t0_ns`.
    pub fn new(cfg: PacerConfig, t0_ns: u64) -> Pacer {
        Pacer {
            cfg,
            t0_ns,
            next_tick: 0,
            consecutive: 0,
            counts: PaceCounts::default(),
            oversleep_ns: 0,
        }
    }

    /// The hybrid margin in use now \[ns\] (the configured one for other strategies).
    ///
    /// It widens to the recent worst oversleep, but never past a quarter
    /// period (unless configured wider): a margin of a whole period would
    /// spin the core away, and under SCHED_FIFO that buys the kernel's RT
    /// throttling, a 50 ms stop every second.
    pub fn margin_ns(&self) -> u64 {
        match self.cfg.wait {
            WaitStrategy::Hybrid { margin_ns } => {
                let adaptive = (self.oversleep_ns + HYBRID_GUARD_NS).min(self.cfg.period_ns / 4);
                margin_ns.max(adaptive).min(self.cfg.period_ns)
            }
            _ => 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &PacerConfig {
        &self.cfg
    }

    /// The counters.
    pub fn counts(&self) -> PaceCounts {
        self.counts
    }

    /// The deadline the next wait waits for \[ns\].
    pub fn next_deadline_ns(&self) -> u64 {
        self.deadline_ns(self.next_tick)
    }

    /// The deadline of wall tick `tick` \[ns\].
    pub fn deadline_ns(&self, tick: u64) -> u64 {
        self.t0_ns + tick * self.cfg.period_ns
    }

    /// Waits for the next deadline. `poll(now, busy)` is called while
    /// busy-waiting (`busy` true) and once on waking from a sleep (`busy`
    /// false: whatever it finds arrived at some time during the sleep).
    pub fn wait<C: Clock>(&mut self, clock: &C, poll: &mut dyn FnMut(u64, bool)) -> Pace {
        let tick = self.next_tick;
        let deadline = self.deadline_ns(tick);
        let strategy = match self.cfg.wait {
            WaitStrategy::Hybrid { .. } => WaitStrategy::Hybrid {
                margin_ns: self.margin_ns(),
            },
            other => other,
        };
        if let Some(late) = wait_until(clock, deadline, strategy, poll) {
            // A sleep a period or more late was a preemption (or the VM was
            // away), not the OS's wake-up latency: no margin absorbs it.
            if late < self.cfg.period_ns {
                self.oversleep_ns = late.max(self.oversleep_ns - self.oversleep_ns / 1024);
            }
        }
        let woke = clock.now_ns();
        let latency = woke.saturating_sub(deadline);
        let period = self.cfg.period_ns;
        let behind = latency / period;
        let overrun = behind >= 1;
        let in_grace = self.counts.wakeups < self.cfg.grace_steps;
        self.counts.wakeups += 1;
        if overrun && !in_grace {
            self.counts.overruns += 1;
            self.consecutive += 1;
            self.counts.max_consecutive = self.counts.max_consecutive.max(self.consecutive);
        } else {
            if overrun {
                self.counts.overruns_in_grace += 1;
            }
            self.consecutive = 0;
        }
        let skipped = match self.cfg.policy {
            OverrunPolicy::CatchUp { max_burst } => behind.saturating_sub(max_burst),
            OverrunPolicy::Skip {} => behind,
            OverrunPolicy::Halt { .. } => 0,
        };
        self.counts.skipped_ticks += skipped;
        self.next_tick = tick + 1 + skipped;
        let wake = Wake {
            tick,
            deadline_ns: deadline,
            woke_ns: woke,
            latency_ns: latency,
            overrun,
            in_grace,
            skipped_ticks: skipped,
        };
        match self.cfg.policy {
            OverrunPolicy::Halt { consecutive } if self.consecutive >= consecutive.max(1) => {
                Pace::Halt {
                    wake,
                    consecutive: self.consecutive,
                }
            }
            _ => Pace::Run(wake),
        }
    }
}

/// Waits until `deadline_ns` with `strategy`, calling `poll` while spinning.
/// Returns how late the sleep returned, if it slept.
pub fn wait_until<C: Clock>(
    clock: &C,
    deadline_ns: u64,
    strategy: WaitStrategy,
    poll: &mut dyn FnMut(u64, bool),
) -> Option<u64> {
    let spin_from = match strategy {
        WaitStrategy::Sleep => deadline_ns,
        WaitStrategy::Spin => 0,
        WaitStrategy::Hybrid { margin_ns } => deadline_ns.saturating_sub(margin_ns),
    };
    let slept = clock.now_ns() < spin_from;
    if slept {
        clock.sleep_until_ns(spin_from);
    }
    let mut last = clock.now_ns();
    let oversleep = slept.then(|| last.saturating_sub(spin_from));
    poll(last, !slept);
    while last < deadline_ns {
        clock.spin_once();
        let now = clock.now_ns();
        if now - last > STARVED_NS {
            clock.yield_now();
        }
        poll(now, true);
        last = now;
    }
    oversleep
}

#[cfg(test)]
mod tests {
    use super::*;
    use qrm_protocol::clock::FakeClock;

    const P: u64 = 1_000_000;

    fn pacer(policy: OverrunPolicy, wait: WaitStrategy, grace: u64) -> Pacer {
        Pacer::new(
            PacerConfig {
                period_ns: P,
                wait,
                policy,
                grace_steps: grace,
            },
            10 * P,
        )
    }

    /// Runs `n` steps; step `stall_at` takes `stall_ns` (others take 200 us).
    fn run(p: &mut Pacer, clock: &FakeClock, n: u64, stall_at: u64, stall_ns: u64) -> Vec<Pace> {
        let mut out = Vec::new();
        for step in 0..n {
            let pace = p.wait(clock, &mut |_, _| {});
            out.push(pace);
            if matches!(pace, Pace::Halt { .. }) {
                break;
            }
            clock.advance(if step == stall_at { stall_ns } else { 200_000 });
        }
        out
    }

    fn wake(p: &Pace) -> Wake {
        match p {
            Pace::Run(w) | Pace::Halt { wake: w, .. } => *w,
        }
    }

    #[test]
    fn steady_steps_wake_on_their_absolute_deadlines() {
        for wait in [
            WaitStrategy::Sleep,
            WaitStrategy::Spin,
            WaitStrategy::Hybrid { margin_ns: 100_000 },
        ] {
            let clock = FakeClock::new(0);
            let mut p = pacer(OverrunPolicy::default(), wait, 0);
            let paces = run(&mut p, &clock, 100, u64::MAX, 0);
            for (k, pace) in paces.iter().enumerate() {
                let w = wake(pace);
                assert_eq!(w.tick, k as u64);
                assert_eq!(w.deadline_ns, 10 * P + k as u64 * P, "{wait}");
                // A spin turn costs 50 ns on the fake clock; sleeping is exact.
                assert!(w.latency_ns < 100, "{wait} latency {}", w.latency_ns);
                assert!(!w.overrun);
            }
            assert_eq!(p.counts().overruns, 0);
        }
        // Only the hybrid and sleep strategies sleep.
        let clock = FakeClock::new(0);
        let mut p = pacer(OverrunPolicy::default(), WaitStrategy::Spin, 0);
        run(&mut p, &clock, 10, u64::MAX, 0);
        assert_eq!(clock.sleeps(), 0);
    }

    #[test]
    fn a_late_wake_within_the_period_is_not_an_overrun() {
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::Halt { consecutive: 1 },
            WaitStrategy::Sleep,
            0,
        );
        let paces = run(&mut p, &clock, 20, 5, P + P / 2);
        assert_eq!(paces.len(), 20);
        let w = wake(&paces[6]);
        assert_eq!(w.latency_ns, P / 2);
        assert!(!w.overrun);
    }

    #[test]
    fn stall_under_catch_up_runs_the_missed_steps_back_to_back() {
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::CatchUp { max_burst: 10 },
            WaitStrategy::Sleep,
            0,
        );
        // Step 10 takes 3.5 periods: step 11 starts 2.5 periods late.
        let paces = run(&mut p, &clock, 20, 10, 3 * P + P / 2);
        let ticks: Vec<u64> = paces.iter().map(|p| wake(p).tick).collect();
        assert_eq!(ticks, (0..20).collect::<Vec<_>>(), "no tick skipped");
        assert!(wake(&paces[11]).overrun && wake(&paces[12]).overrun);
        assert!(!wake(&paces[13]).overrun);
        assert_eq!(wake(&paces[11]).latency_ns, 2 * P + P / 2);
        // Each catch-up step takes 0.2 periods: step 14 is 0.1 late, 15 on time.
        assert_eq!(wake(&paces[14]).latency_ns, P / 10);
        assert_eq!(wake(&paces[15]).latency_ns, 0);
        assert_eq!(p.counts().overruns, 2);
        assert_eq!(p.counts().skipped_ticks, 0);
    }

    #[test]
    fn catch_up_is_bounded() {
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::CatchUp { max_burst: 2 },
            WaitStrategy::Sleep,
            0,
        );
        let paces = run(&mut p, &clock, 20, 10, 6 * P);
        // 5 periods behind at step 11: 2 caught up, 3 skipped.
        let w = wake(&paces[11]);
        assert_eq!(w.skipped_ticks, 3);
        assert_eq!(wake(&paces[12]).tick, 15);
        assert_eq!(p.counts().skipped_ticks, 3);
    }

    #[test]
    fn stall_under_skip_drops_the_missed_ticks() {
        let clock = FakeClock::new(0);
        let mut p = pacer(OverrunPolicy::Skip {}, WaitStrategy::Sleep, 0);
        let paces = run(&mut p, &clock, 20, 10, 3 * P + P / 2);
        let w = wake(&paces[11]);
        assert!(w.overrun);
        assert_eq!(w.skipped_ticks, 2);
        // The next step waits for tick 14, on time.
        let next = wake(&paces[12]);
        assert_eq!(next.tick, 14);
        assert_eq!(next.latency_ns, 0);
        assert_eq!(p.counts().overruns, 1);
        assert_eq!(p.counts().skipped_ticks, 2);
    }

    #[test]
    fn stall_under_halt_stops_after_consecutive_overruns() {
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::Halt { consecutive: 2 },
            WaitStrategy::Sleep,
            0,
        );
        let paces = run(&mut p, &clock, 20, 10, 3 * P + P / 2);
        assert_eq!(paces.len(), 13);
        assert!(matches!(paces[12], Pace::Halt { consecutive: 2, .. }));
        // One overrun in a row is tolerated with consecutive = 3.
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::Halt { consecutive: 3 },
            WaitStrategy::Sleep,
            0,
        );
        assert_eq!(run(&mut p, &clock, 20, 10, 3 * P + P / 2).len(), 20);
    }

    #[test]
    fn grace_period_overruns_never_halt() {
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::Halt { consecutive: 1 },
            WaitStrategy::Sleep,
            50,
        );
        let paces = run(&mut p, &clock, 30, 3, 10 * P);
        assert_eq!(paces.len(), 30);
        assert_eq!(p.counts().overruns, 0);
        assert!(p.counts().overruns_in_grace > 0);
    }

    #[test]
    fn hybrid_margin_grows_to_the_oversleep() {
        let clock = FakeClock::new(0);
        clock.set_oversleep(150_000);
        let mut p = pacer(
            OverrunPolicy::default(),
            WaitStrategy::Hybrid { margin_ns: 50_000 },
            0,
        );
        let first = run(&mut p, &clock, 1, u64::MAX, 0);
        // The first sleep returns 150 us late: 100 us past the deadline.
        assert_eq!(wake(&first[0]).latency_ns, 100_000);
        assert_eq!(p.margin_ns(), 170_000);
        let rest = run(&mut p, &clock, 50, u64::MAX, 0);
        assert!(
            rest.iter().all(|r| wake(r).latency_ns < 1_000),
            "the widened margin absorbs the oversleep"
        );
    }

    #[test]
    fn hybrid_margin_never_spins_most_of_a_period() {
        let clock = FakeClock::new(0);
        let mut p = pacer(
            OverrunPolicy::default(),
            WaitStrategy::Hybrid { margin_ns: 50_000 },
            0,
        );
        let period = p.config().period_ns;
        // One sleep returns 50 periods late (a preemption): no widening.
        clock.set_oversleep(50 * period);
        let _ = run(&mut p, &clock, 1, u64::MAX, 0);
        assert_eq!(p.margin_ns(), 50_000);
        // Oversleeps just under a period widen it to a quarter period at most.
        clock.set_oversleep(period * 9 / 10);
        let _ = run(&mut p, &clock, 100, u64::MAX, 0);
        assert_eq!(p.margin_ns(), period / 4);
    }

    #[test]
    fn busy_waits_poll_until_the_deadline() {
        let clock = FakeClock::new(0);
        let mut polls = 0;
        let _ = wait_until(&clock, 1_000, WaitStrategy::Spin, &mut |_, _| polls += 1);
        assert!(polls >= 20, "{polls}");
        assert!(clock.now_ns() >= 1_000);
        let mut polls = 0;
        wait_until(
            &clock,
            1_000_000,
            WaitStrategy::Hybrid { margin_ns: 10_000 },
            &mut |_, _| polls += 1,
        );
        assert_eq!(clock.sleeps(), 1);
        assert!(polls >= 10_000 / 50);
    }
}
