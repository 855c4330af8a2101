//! The shipped client processes' loops: a damper controller and the
//! hydro-pulse rig. Both answer every sample until the plant's last.

use std::convert::Infallible;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use qrm_plant::{Controller, Params, RoadProfile};
use qrm_protocol::histogram::{summarize, SummaryJson};
use serde::Serialize;

use qrm_protocol::wire::SensorSample;

use crate::client::{is_final, is_lockstep, state_of, ClientError, PlantClient};

/// What a client loop did.
#[derive(Debug, Clone, Serialize)]
pub struct LoopReport {
    /// Samples answered.
    pub samples: u64,
    /// The last sample's step.
    pub last_step: u64,
    /// Why the loop ended: `final sample` or `stopped`.
    pub ended: &'static str,
    /// Sample age at receipt \[ns\].
    pub sample_age_ns: SummaryJson,
    /// Receipt to command sent \[ns\].
    pub reaction_ns: SummaryJson,
}

fn report(client: &PlantClient, samples: u64, last_step: u64, ended: &'static str) -> LoopReport {
    LoopReport {
        samples,
        last_step,
        ended,
        sample_age_ns: summarize(client.sample_age()).into(),
        reaction_ns: summarize(client.reaction()).into(),
    }
}

/// The next sample; when the plant falls silent for `timeout` (killed or
/// restarted), waits up to `resume` for a plant on the instance again.
fn next(
    client: &mut PlantClient,
    timeout: Duration,
    resume: Duration,
    stop: &AtomicBool,
) -> Result<Option<SensorSample>, ClientError> {
    loop {
        match client.next_sample(timeout) {
            Ok(s) => return Ok(Some(s)),
            Err(ClientError::Timeout(_)) if !resume.is_zero() && !stop.load(Ordering::Relaxed) => {
                eprintln!("qrm client: no sample for {timeout:?}; waiting up to {resume:?} for a plant on the instance");
                client.reconnect(resume)?;
                // A plant is there; if it is a stale one, the next wait times out again.
                match client.next_sample(timeout) {
                    Ok(s) => return Ok(Some(s)),
                    Err(ClientError::Timeout(_)) => continue,
                    Err(e) => return Err(e),
                }
            }
            Err(ClientError::Timeout(_)) if stop.load(Ordering::Relaxed) => return Ok(None),
            Err(e) => return Err(e),
        }
    }
}

/// What ended a controller loop early: the plant's side or the law's.
#[derive(Debug, thiserror::Error)]
pub enum LawLoopError<E> {
    /// The link to the plant failed (or the source was taken over).
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The law could not answer a sample.
    #[error(transparent)]
    Law(E),
}

/// Answers every sample with `law`'s torque (the same law the plant runs
/// internally, so lockstep runs match offline ones bit for bit).
pub fn run_controller(
    client: &mut PlantClient,
    law: &Controller,
    params: &Params,
    stop: &AtomicBool,
    timeout: Duration,
    resume: Duration,
) -> Result<LoopReport, ClientError> {
    let torque = |s: &SensorSample| Ok::<_, Infallible>(law.torque_nm(params, &state_of(s)));
    run_law(client, torque, stop, timeout, resume).map_err(|e| match e {
        LawLoopError::Client(e) => e,
        LawLoopError::Law(never) => match never {},
    })
}

/// Answers every sample with the torque `law` computes from it \[N m\]; a
/// law's error ends the loop (the plant then falls back as for any silent
/// controller).
pub fn run_law<E>(
    client: &mut PlantClient,
    mut law: impl FnMut(&SensorSample) -> Result<f64, E>,
    stop: &AtomicBool,
    timeout: Duration,
    resume: Duration,
) -> Result<LoopReport, LawLoopError<E>> {
    client.enable_damper()?;
    let (mut n, mut last) = (0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        let Some(s) = next(client, timeout, resume, stop)? else {
            break;
        };
        let t_a = law(&s).map_err(LawLoopError::Law)?;
        client.send_damper(&s, t_a, 0)?;
        n += 1;
        last = s.step;
        if is_final(&s) {
            return Ok(report(client, n, last, "final sample"));
        }
    }
    Ok(report(client, n, last, "stopped"))
}

/// Plays `road` on the rig plate: answering sample k with the plate for the
/// step the answer will act over (k in lockstep, k + 1 in realtime, plus an
/// injected delay), on the plant's own time grid.
pub fn run_rig(
    client: &mut PlantClient,
    road: &RoadProfile,
    stop: &AtomicBool,
    timeout: Duration,
    resume: Duration,
) -> Result<LoopReport, ClientError> {
    let mut sampler: Option<qrm_plant::RoadSampler> = None;
    let plate = |s: &SensorSample, target: u64| {
        if s.step == 0 {
            // A (new) plant starts: its grid starts again.
            sampler = None;
        }
        let dt_ns = s.dt_ns;
        let sampler = sampler.get_or_insert_with(|| road.sampler(dt_ns as f64 / 1e9));
        let r = sampler.sample(target);
        Ok::<_, Infallible>((r.u_m, r.u_dot_m_s))
    };
    run_plate(client, plate, stop, timeout, resume).map_err(|e| match e {
        LawLoopError::Client(e) => e,
        LawLoopError::Law(never) => match never {},
    })
}

/// Answers every sample with the plate `plate` gives for the step the
/// answer acts over (its second argument: k in lockstep, k + 1 in
/// realtime, later by the delay the plant injects): (u \[m\], u_dot \[m/s\]).
pub fn run_plate<E>(
    client: &mut PlantClient,
    mut plate: impl FnMut(&SensorSample, u64) -> Result<(f64, f64), E>,
    stop: &AtomicBool,
    timeout: Duration,
    resume: Duration,
) -> Result<LoopReport, LawLoopError<E>> {
    client.enable_road()?;
    let (mut n, mut last) = (0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        let Some(s) = next(client, timeout, resume, stop)? else {
            break;
        };
        // The step this answer acts over: k in lockstep, k + 1 in realtime,
        // later by the delay the plant injects (the samples' flags say).
        let (road_delay, _) = qrm_protocol::wire::sensor_flags::delay_steps(s.flags);
        let target = if is_lockstep(&s) { s.step } else { s.step + 1 } + road_delay as u64;
        let (u_m, u_dot_m_s) = plate(&s, target).map_err(LawLoopError::Law)?;
        client.send_road(&s, target * s.dt_ns, u_m, u_dot_m_s)?;
        n += 1;
        last = s.step;
        if is_final(&s) {
            return Ok(report(client, n, last, "final sample"));
        }
    }
    Ok(report(client, n, last, "stopped"))
}
