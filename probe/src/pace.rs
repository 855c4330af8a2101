//! When a ping is sent and how its answer is waited for: at the loop's
//! rate in realtime, back to back in lockstep; a busy poll that gives the
//! CPU up once an answer is long in coming.

use std::time::Duration;

use qrm_protocol::clock::monotonic_ns;

/// Turns of a busy poll spent spinning before each further turn yields.
const SPINS_BEFORE_YIELD: u32 = 64;

/// One turn of a wait for an answer: with `poll`, a spin for the first
/// turns after the last answer (`spins`, reset by the caller when one
/// comes), a yield of the CPU after; without, nothing (the caller's
/// receive blocks).
#[inline]
pub fn poll_wait(poll: bool, spins: &mut u32) {
    if poll {
        *spins += 1;
        if *spins > SPINS_BEFORE_YIELD {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Paces the pings at the loop's rate in realtime; back to back in lockstep.
#[derive(Debug)]
pub struct Pace {
    period_ns: u64,
    next: u64,
}

impl Pace {
    /// Every `period_ns` (0: back to back).
    pub fn new(period_ns: u64) -> Pace {
        Pace { period_ns, next: 0 }
    }

    /// Sleeps until the next ping is due (the first is due one period
    /// after the first call), in sleeps of at most 50 µs.
    #[inline]
    pub fn wait(&mut self) {
        if self.period_ns == 0 {
            return;
        }
        if self.next == 0 {
            self.next = monotonic_ns() + self.period_ns;
        }
        while monotonic_ns() < self.next {
            std::thread::sleep(Duration::from_nanos(
                (self.next - monotonic_ns()).min(50_000),
            ));
        }
        self.next += self.period_ns;
    }
}

/// The period of a loop at `rate_hz` \[ns\]; 0 (back to back) in lockstep.
pub fn period_ns(lockstep: bool, rate_hz: f64) -> u64 {
    if lockstep {
        0
    } else {
        (1e9 / rate_hz) as u64
    }
}
