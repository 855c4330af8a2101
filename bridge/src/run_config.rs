//! What a run of the step loop is asked to do: its mode, length, sources,
//! pacing, limits, watchdog and injected delays. Below the step loop and the
//! tuning table, which both read it.

use qrm_plant::DelaySteps;

use crate::pacing::{PacerConfig, WaitStrategy};
use crate::safety::{Limits, Watchdog};
use crate::words::{Mode, Source};

/// What the loop needs to know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunConfig {
    /// Pacing mode.
    pub mode: Mode,
    /// Steps to run.
    pub steps: u64,
    /// Road source.
    pub road: Source,
    /// Damper source.
    pub damper: Source,
    /// Realtime pacing (period = the plant's dt).
    pub pacer: PacerConfig,
    /// Lockstep: longest wait for a source's answer \[ns\].
    pub lockstep_timeout_ns: u64,
    /// Interval of `stats` snapshots \[ns of wall time\].
    pub stats_interval_ns: u64,
    /// Realtime: the first deadline is this far after the start \[ns\].
    pub start_delay_ns: u64,
    /// Command limits and timeouts per source.
    pub limits: Limits,
    /// State limits that trip the e-stop.
    pub watchdog: Watchdog,
    /// Injected command delays \[steps\] (lockstep and offline only; the
    /// scenario's own road is never delayed).
    pub delay: DelaySteps,
}

impl RunConfig {
    /// An offline run of `steps` steps of `dt_ns`: no IPC, no limits, no timing.
    pub fn offline(steps: u64, dt_ns: u64) -> RunConfig {
        RunConfig {
            mode: Mode::Offline,
            steps,
            road: Source::Internal,
            damper: Source::Internal,
            pacer: PacerConfig {
                period_ns: dt_ns,
                wait: WaitStrategy::Spin,
                policy: Default::default(),
                grace_steps: 0,
            },
            lockstep_timeout_ns: u64::MAX,
            stats_interval_ns: u64::MAX,
            start_delay_ns: 0,
            limits: Limits::none(),
            watchdog: Watchdog::none(),
            delay: DelaySteps::NONE,
        }
    }
}
