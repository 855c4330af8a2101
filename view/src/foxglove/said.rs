//! Lines on standard error, rate-limited per kind: a viewer that
//! subscribes to a channel 10 000 times, or 300 that connect and vanish,
//! cannot flood the monitor's log.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Lines of one kind said on standard error in one window; the rest are
/// counted and said as one line when the window is over.
const LINES_PER_WINDOW: u32 = 20;

/// The window of [`LINES_PER_WINDOW`].
const LINE_WINDOW: Duration = Duration::from_secs(10);

/// A rate-limited kind of line on standard error.
pub(super) struct Said {
    kind: &'static str,
    window: Mutex<Window>,
}

/// One window of a [`Said`]: when it began, lines shown and not shown.
struct Window {
    start: Option<Instant>,
    shown: u32,
    hidden: u64,
}

impl Said {
    pub(super) const fn new(kind: &'static str) -> Said {
        Said {
            kind,
            window: Mutex::new(Window {
                start: None,
                shown: 0,
                hidden: 0,
            }),
        }
    }

    pub(super) fn say(&self, line: impl FnOnce() -> String) {
        let mut w = self.window.lock().unwrap_or_else(|e| e.into_inner());
        let (hidden_before, show) = w.admit(Instant::now());
        if let Some(n) = hidden_before {
            eprintln!(
                "qrm monitor: {n} more {} lines in the last {} s, not shown",
                self.kind,
                LINE_WINDOW.as_secs()
            );
        }
        if show {
            eprintln!("qrm monitor: {}", line());
        }
    }
}

impl Window {
    /// One more line at `now`: the lines the window that ended hid (to say
    /// once), and whether this one is shown.
    fn admit(&mut self, now: Instant) -> (Option<u64>, bool) {
        let mut hidden_before = None;
        if self
            .start
            .is_none_or(|t| now.duration_since(t) >= LINE_WINDOW)
        {
            hidden_before = (self.hidden > 0).then_some(self.hidden);
            *self = Window {
                start: Some(now),
                shown: 0,
                hidden: 0,
            };
        }
        if self.shown < LINES_PER_WINDOW {
            self.shown += 1;
            (hidden_before, true)
        } else {
            self.hidden += 1;
            (hidden_before, false)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_of_lines_is_cut_to_a_few_and_a_count() {
        let mut w = Window {
            start: None,
            shown: 0,
            hidden: 0,
        };
        let t0 = Instant::now();
        let shown = (0..10_000).filter(|_| w.admit(t0).1).count();
        assert_eq!(shown, LINES_PER_WINDOW as usize);
        // The next window says what the last one hid, once, and shows again.
        let later = t0 + LINE_WINDOW;
        assert_eq!(
            w.admit(later),
            (Some(10_000 - LINES_PER_WINDOW as u64), true)
        );
        assert_eq!(w.admit(later), (None, true));
    }
}
