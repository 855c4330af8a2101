//! The shipped client processes' loops: a damper controller and the
//! hydro-pulse rig. Both answer every sample until the plant's last.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use qrm_bridge::records::{summarize, SummaryJson};
use qrm_plant::{Controller, Params, RoadProfile};
use serde::Serialize;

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

/// Answers every sample with `law`'s torque (the same law the plant runs
/// internally, so lockstep runs match offline ones bit for bit).
pub fn run_controller(
    client: &mut PlantClient,
    law: &Controller,
    params: &Params,
    stop: &AtomicBool,
    timeout: Duration,
) -> Result<LoopReport, ClientError> {
    client.enable_damper()?;
    let (mut n, mut last) = (0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        let s = client.next_sample(timeout)?;
        let t_a = law.torque_nm(params, &state_of(&s));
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
/// step the answer will act over (k in lockstep, k + 1 in realtime), on the
/// plant's own time grid.
pub fn run_rig(
    client: &mut PlantClient,
    road: &RoadProfile,
    stop: &AtomicBool,
    timeout: Duration,
) -> Result<LoopReport, ClientError> {
    client.enable_road()?;
    let mut sampler = None;
    let (mut n, mut last) = (0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        let s = client.next_sample(timeout)?;
        let dt_ns = s.dt_ns;
        let sampler = sampler.get_or_insert_with(|| road.sampler(dt_ns as f64 / 1e9));
        let target = if is_lockstep(&s) { s.step } else { s.step + 1 };
        let r = sampler.sample(target);
        client.send_road(&s, target * dt_ns, r.u_m, r.u_dot_m_s)?;
        n += 1;
        last = s.step;
        if is_final(&s) {
            return Ok(report(client, n, last, "final sample"));
        }
    }
    Ok(report(client, n, last, "stopped"))
}
