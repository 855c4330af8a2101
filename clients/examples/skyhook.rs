//! A skyhook damper controller for a qrm-hil plant, written from the public
//! client API alone (`qrm_clients`), as an outside controller would be.
//!
//! `cargo run --release -p qrm-clients --example skyhook -- INSTANCE`
//! against `qrm plant --damper external --instance INSTANCE ...`.

use std::time::Duration;

use qrm_clients::{is_final, PlantClient, SampleWait};

/// Skyhook damping on the chassis [N s/m].
const C_SKY_N_S_M: f64 = 2000.0;
/// Joint B to wheel centre, the actuator's lever [m] (Table 1).
const ARM_M: f64 = 0.4;
/// Torque limit of the actuator [N m].
const MAX_TORQUE_NM: f64 = 400.0;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let instance = std::env::args().nth(1).unwrap_or_else(|| "default".into());
    let wait = SampleWait::Hybrid { margin_ns: 150_000 };
    let mut plant =
        PlantClient::connect(&instance, "skyhook-example", wait, Duration::from_secs(10))?;
    plant.enable_damper()?;
    let mut answered = 0u64;
    loop {
        let s = plant.next_sample(Duration::from_secs(5))?;
        // Push the chassis with F = -c z_dot: T_a = -F a cos(beta) (docs/model.md §5).
        let t_a = C_SKY_N_S_M * s.z_dot_m_s * ARM_M * s.beta_rad.cos();
        plant.send_damper(&s, t_a.clamp(-MAX_TORQUE_NM, MAX_TORQUE_NM), 0)?;
        answered += 1;
        if is_final(&s) {
            break;
        }
    }
    println!("skyhook example: answered {answered} samples");
    Ok(())
}
