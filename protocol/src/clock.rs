//! The clock, injectable so pacing and overruns are tested without sleeping.

use std::cell::Cell;

/// How long a busy wait for the other side (a lockstep plant's for its
/// answers, a client's for the next sample) spins before it yields each
/// turn \[ns\]: a round trip on one host is a few µs, so a healthy loop
/// never yields.
pub const SPIN_BEFORE_YIELD_NS: u64 = 5_000;

/// A wait longer than this \[ns\] (the other side across a link, or paced)
/// makes the next one yield from the start: spinning then only keeps the
/// processes that carry the answer (a `qrm link` sharing the core) from
/// running.
pub const LONG_WAIT_NS: u64 = 20_000;

/// The spin of the wait after one that lasted `waited_ns`.
#[inline]
pub fn spin_after_wait_ns(waited_ns: u64) -> u64 {
    if waited_ns > LONG_WAIT_NS {
        0
    } else {
        SPIN_BEFORE_YIELD_NS
    }
}

/// A monotonic clock that can sleep until an absolute time.
pub trait Clock {
    /// Now \[ns\] (CLOCK_MONOTONIC for the real clock).
    fn now_ns(&self) -> u64;
    /// Sleeps until `deadline_ns` (absolute); may return a little late, never early.
    fn sleep_until_ns(&self, deadline_ns: u64);
    /// One turn of a busy wait.
    fn spin_once(&self) {
        std::hint::spin_loop();
    }
    /// Gives the core away once (a busy wait that finds itself starved).
    fn yield_now(&self) {}
}

/// CLOCK_MONOTONIC with `clock_nanosleep(TIMER_ABSTIME)`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

/// CLOCK_MONOTONIC now \[ns\]; the time base of every timestamp on the wire.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Clock for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            // Interrupted by a signal: sleep on to the same absolute deadline.
            if rc != libc::EINTR {
                break;
            }
        }
    }

    fn yield_now(&self) {
        std::thread::yield_now();
    }
}

/// A clock that only moves when told: sleeping jumps to the deadline, a spin
/// turn costs `spin_cost_ns`, and tests inject stalls with [`FakeClock::advance`].
#[derive(Debug)]
pub struct FakeClock {
    now: Cell<u64>,
    spin_cost_ns: u64,
    sleeps: Cell<u64>,
    oversleep_ns: Cell<u64>,
}

impl FakeClock {
    /// A clock at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        FakeClock {
            now: Cell::new(start_ns),
            spin_cost_ns: 50,
            sleeps: Cell::new(0),
            oversleep_ns: Cell::new(0),
        }
    }

    /// Every sleep from now on returns this late, as a real OS's do.
    pub fn set_oversleep(&self, ns: u64) {
        self.oversleep_ns.set(ns);
    }

    /// Moves time forward, as a slow step or a preemption would.
    pub fn advance(&self, ns: u64) {
        self.now.set(self.now.get() + ns);
    }

    /// Number of sleeps so far.
    pub fn sleeps(&self) -> u64 {
        self.sleeps.get()
    }
}

impl Clock for FakeClock {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        self.sleeps.set(self.sleeps.get() + 1);
        if deadline_ns > self.now.get() {
            self.now.set(deadline_ns + self.oversleep_ns.get());
        }
    }

    fn spin_once(&self) {
        self.advance(self.spin_cost_ns);
    }
    /// A yield takes as long as a spin: a busy wait still sees time pass.
    fn yield_now(&self) {
        self.advance(self.spin_cost_ns);
    }
}
