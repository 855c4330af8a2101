//! A skyhook damper controller that also tunes the plant it drives: before
//! it answers sample `AT - 1` it asks for `NAME = VALUE`; a lockstep plant
//! takes the request once that answer is in, and the change acts from step
//! `AT` (in realtime the answer says the step). The live-tuning API
//! (`qrm_clients::Tuner`) in a few lines.
//!
//! `cargo run --release -p qrm-clients --example tuned_skyhook -- INSTANCE 1000 c_s_nm_rad 12000`
//! against `qrm plant --damper external --mode lockstep --instance INSTANCE ...`.

use std::time::Duration;

use qrm_clients::{is_final, PlantClient, SampleWait, Tuner};
use qrm_protocol::params::ParamRequest;

/// Skyhook damping on the chassis [N s/m].
const C_SKY_N_S_M: f64 = 2000.0;
/// Joint B to wheel centre, the actuator's lever [m] (Table 1).
const ARM_M: f64 = 0.4;
/// Torque limit of the actuator [N m].
const MAX_TORQUE_NM: f64 = 400.0;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [instance, at, name, value] = &args[..] else {
        return Err("usage: tuned_skyhook INSTANCE AT_STEP NAME VALUE".into());
    };
    let (at, value): (u64, f64) = (at.parse()?, value.parse()?);
    let wait = SampleWait::Hybrid { margin_ns: 150_000 };
    let mut plant = PlantClient::connect(instance, "tuned-skyhook", wait, Duration::from_secs(10))?;
    let mut tuner = Tuner::connect(instance, Duration::from_secs(10))?;
    plant.enable_damper()?;
    let mut asked = None;
    loop {
        let s = plant.next_sample(Duration::from_secs(5))?;
        if s.step + 1 == at {
            asked = Some(tuner.submit(ParamRequest::set(name, value, 0, 0))?);
        }
        // Push the chassis with F = -c z_dot: T_a = -F a cos(beta) (docs/model.md §5).
        let t_a = C_SKY_N_S_M * s.z_dot_m_s * ARM_M * s.beta_rad.cos();
        plant.send_damper(&s, t_a.clamp(-MAX_TORQUE_NM, MAX_TORQUE_NM), 0)?;
        if is_final(&s) {
            break;
        }
    }
    let r = asked
        .ok_or("the run ended before the step")?
        .wait(Duration::from_secs(1))?;
    if !r.ok() {
        return Err(r.reason().into());
    }
    println!(
        "{} = {} {} from step {}",
        r.name(),
        r.value,
        r.unit(),
        r.step
    );
    Ok(())
}
