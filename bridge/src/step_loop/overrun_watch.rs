//! Said during a realtime run when the machine does not keep its rate: a
//! run of a million overruns would otherwise end in silence as
//! "completed". Consulted only on an overrun, the cold path.

/// Share of the steps of one window that overran, past which it is said.
pub const WARN_SHARE: f64 = 0.10;

/// The window the share is taken over \[ns of steps\].
const WINDOW_NS: u64 = 1_000_000_000;

/// At most one warning in this long \[ns of wall time\].
const QUIET_NS: u64 = 10_000_000_000;

/// The overrun share of recent windows, and when it was last said.
#[derive(Debug, Clone)]
pub struct OverrunWatch {
    window_steps: u64,
    window_start_step: u64,
    overruns_at_start: u64,
    last_warned_ns: Option<u64>,
}

impl OverrunWatch {
    /// A watch for a loop of period `period_ns`.
    pub fn new(period_ns: u64) -> OverrunWatch {
        OverrunWatch {
            window_steps: (WINDOW_NS / period_ns.max(1)).max(1),
            window_start_step: 0,
            overruns_at_start: 0,
            last_warned_ns: None,
        }
    }

    /// Step `k` overran, the `overruns`th so far, at `now_ns`: the warning
    /// to print, if the window it closes had more than [`WARN_SHARE`]
    /// overrun steps and none was said in the last ten seconds.
    pub fn overran(&mut self, k: u64, overruns: u64, now_ns: u64) -> Option<(u64, u64)> {
        let steps = k + 1 - self.window_start_step.min(k + 1);
        if steps < self.window_steps {
            return None;
        }
        let over = overruns - self.overruns_at_start.min(overruns);
        self.window_start_step = k + 1;
        self.overruns_at_start = overruns;
        let quiet = self
            .last_warned_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < QUIET_NS);
        if (over as f64) <= WARN_SHARE * steps as f64 || quiet {
            return None;
        }
        self.last_warned_ns = Some(now_ns);
        Some((over, steps))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_window_with_more_than_a_tenth_overrun_is_said_once_in_ten_seconds() {
        // 1 kHz: windows of 1000 steps.
        let mut w = OverrunWatch::new(MS);
        // 100 overruns in the first 1000 steps: exactly a tenth, not said.
        for i in 0..100 {
            assert_eq!(w.overran(i * 10, i + 1, i * 10 * MS), None);
        }
        assert_eq!(
            w.overran(999, 100, 999 * MS),
            None,
            "the window's share is 0.1"
        );
        // Every step of the next window overruns: said when it closes.
        let mut said = Vec::new();
        for k in 1000..30_000 {
            if let Some(s) = w.overran(k, k - 899, k * MS) {
                said.push((k, s));
            }
        }
        assert_eq!(said[0], (1999, (1000, 1000)));
        // Then at most once in ten seconds of wall time.
        assert!(
            said.windows(2).all(|p| (p[1].0 - p[0].0) * MS >= QUIET_NS),
            "{said:?}"
        );
        assert_eq!(said.len(), 3, "{said:?}");
    }

    #[test]
    fn a_rate_far_beyond_the_machine_is_said_at_the_first_window() {
        // 1 MHz, every step late.
        let mut w = OverrunWatch::new(1_000);
        let said: Vec<_> = (0..2_000_000u64)
            .filter_map(|k| w.overran(k, k + 1, k * 5_000))
            .collect();
        assert_eq!(said[0], (1_000_000, 1_000_000));
    }
}
