//! Wake-up latency measurements shared by `qrm bench jitter` and the pacing
//! benchmark: cyclictest's method (a plain clock_nanosleep(TIMER_ABSTIME)
//! loop, latency = wake - deadline) and the pacer's own strategies.

use hdrhistogram::Histogram;

use crate::pacing::{OverrunPolicy, Pace, Pacer, PacerConfig, WaitStrategy};
use qrm_protocol::clock::{monotonic_ns, Clock, MonotonicClock};

/// An empty histogram, 1 ns to 1 h, 3 significant figures.
pub fn histogram() -> Histogram<u64> {
    let mut h =
        Histogram::new_with_bounds(1, crate::records::HIGHEST_NS, 3).expect("static bounds");
    h.reset();
    h
}

/// `n` wake-ups of a plain absolute clock_nanosleep loop.
pub fn cyclictest(h: &mut Histogram<u64>, period_ns: u64, n: u64) {
    let clock = MonotonicClock;
    let mut deadline = clock.now_ns() + period_ns;
    for _ in 0..n {
        clock.sleep_until_ns(deadline);
        h.saturating_record(monotonic_ns().saturating_sub(deadline));
        deadline += period_ns;
    }
}

/// `n` wake-ups of the pacer with `wait`.
pub fn paced(h: &mut Histogram<u64>, wait: WaitStrategy, period_ns: u64, n: u64) {
    let clock = MonotonicClock;
    let cfg = PacerConfig {
        period_ns,
        wait,
        policy: OverrunPolicy::Skip {},
        grace_steps: 0,
    };
    let mut p = Pacer::new(cfg, clock.now_ns() + period_ns);
    for _ in 0..n {
        if let Pace::Run(w) = p.wait(&clock, &mut |_, _| {}) {
            h.saturating_record(w.latency_ns);
        }
    }
}

/// The four strategies at one rate, interleaved in rounds of one second
/// each so they share the machine's conditions: cyclictest, sleep, hybrid, spin.
pub fn compare(rate_hz: u64, rounds: u64) -> [(&'static str, Histogram<u64>); 4] {
    let period = 1_000_000_000 / rate_hz;
    let mut out = [
        ("cyclictest method (clock_nanosleep)", histogram()),
        ("qrm sleep", histogram()),
        ("qrm hybrid", histogram()),
        ("qrm spin", histogram()),
    ];
    for _ in 0..rounds {
        cyclictest(&mut out[0].1, period, rate_hz);
        paced(&mut out[1].1, WaitStrategy::Sleep, period, rate_hz);
        paced(
            &mut out[2].1,
            WaitStrategy::Hybrid {
                margin_ns: 100_000.min(period / 2),
            },
            period,
            rate_hz,
        );
        paced(&mut out[3].1, WaitStrategy::Spin, period, rate_hz);
    }
    out
}
