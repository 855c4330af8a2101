//! `qrm bench flood`: a misbehaving client of a plant's `params` service,
//! sending requests at a fixed rate and never waiting for an answer: GETs,
//! SETs of unknown names and SETs the stability check must refuse (the
//! dearest to answer).

use std::collections::VecDeque;
use std::time::Duration;

use qrm_bridge::pacing::{wait_until, WaitStrategy};
use qrm_clients::tuner::{Submitted, TuneError, Tuner};
use qrm_protocol::clock::{Clock, MonotonicClock};
use qrm_protocol::params::ParamRequest;

/// How long the flood waits for the plant's `params` service to show.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// Why the flood could not start.
#[derive(Debug, thiserror::Error)]
pub enum FloodError {
    /// The plant's `params` service could not be opened.
    #[error("{0}")]
    Connect(#[from] TuneError),
}

/// What the flood sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FloodCount {
    /// Requests sent (0 when dry).
    pub sent: u64,
    /// Of them, those iceoryx2 refused (the client's queue was full).
    pub send_failed: u64,
}

/// Floods `instance`'s `params` at `rate_hz` for `duration_s`; `dry`:
/// paced and polling alike, sending nothing.
pub fn flood(
    instance: &str,
    rate_hz: f64,
    duration_s: f64,
    dry: bool,
) -> Result<FloodCount, FloodError> {
    let mut tuner = Tuner::connect(instance, CONNECT_TIMEOUT)?;
    let clock = MonotonicClock;
    let period = (1e9 / rate_hz) as u64;
    let t0 = clock.now_ns();
    let end = t0 + (duration_s * 1e9) as u64;
    let (mut sent, mut failed, mut next) = (0u64, 0u64, t0);
    let mut pending = VecDeque::new();
    while clock.now_ns() < end {
        let req = match sent % 3 {
            0 => ParamRequest::get("c_s_nm_rad", 0),
            1 => ParamRequest::set("no_such_parameter", 1.0, 0, 0),
            _ => ParamRequest::set("c_z_n_m", 1e10, 0, 0),
        };
        // Answers are taken as they come (freeing their slots), never waited for.
        pending.retain(|p: &Submitted| p.poll().is_none());
        if !dry {
            match tuner.submit(req) {
                Ok(p) => pending.push_back(p),
                Err(_) => failed += 1,
            }
            sent += 1;
        }
        next += period;
        wait_until(&clock, next, WaitStrategy::Sleep, &mut |_, _| {});
    }
    Ok(FloodCount {
        sent,
        send_failed: failed,
    })
}
