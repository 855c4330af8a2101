//! The machine's own floor at a rate: how often a spinning thread loses
//! its CPU for over half a period (no controller or plant does better than
//! the CPU it is given).

use qrm_protocol::clock::monotonic_ns;

/// The share of periods at `rate_hz` in which one of `threads` threads,
/// all spinning on the clock at once for `seconds`, lost the CPU for over
/// half a period (the VM or the kernel took it). One thread alone leaves
/// the kernel a free core; two, as the plant and a controller, leave it
/// none on two cores.
pub fn stalled_period_share(rate_hz: f64, seconds: f64, threads: usize) -> f64 {
    let period = (1e9 / rate_hz) as u64;
    let periods = ((seconds * rate_hz) as usize).max(1);
    let t0 = monotonic_ns();
    let spin = || spin_marking_stalls(t0, period, periods);
    let all: Vec<Vec<bool>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.max(1)).map(|_| s.spawn(spin)).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect()
    });
    let lost = (0..periods)
        .filter(|&i| all.iter().any(|t| t.get(i).copied().unwrap_or(false)))
        .count();
    lost as f64 / periods as f64
}

/// Spins on the clock for `periods` of `period` ns from `t0`: which
/// periods a stall of over half a period touched.
fn spin_marking_stalls(t0: u64, period: u64, periods: usize) -> Vec<bool> {
    let mut stalled = vec![false; periods];
    let end = t0 + periods as u64 * period;
    let mut last = monotonic_ns();
    while last < end {
        let now = monotonic_ns();
        if now - last > period / 2 {
            // Every period the stall touched lost half of itself or more.
            let from = (last.saturating_sub(t0) / period) as usize;
            let to = (((now - t0) / period) as usize).min(periods - 1);
            stalled[from.min(to)..=to]
                .iter_mut()
                .for_each(|p| *p = true);
        }
        last = now;
    }
    stalled
}
