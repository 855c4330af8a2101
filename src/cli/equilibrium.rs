//! `qrm equilibrium`: static equilibrium and linear modes.

use anyhow::{Context, Result};
use qrm_plant::error::show_number;
use qrm_plant::{equilibrium_with_torque, linearize, Inputs, Model};
use serde_json::json;

use super::args::EquilibriumArgs;
use super::shared::load_rover;

pub fn run(a: &EquilibriumArgs) -> Result<()> {
    let (p, source) = load_rover(&a.rover)?;
    // The plate within a metre, the torque within what a controller may
    // ask for: beyond them no rover stands still.
    let max_t = qrm_plant::control::MAX_TORQUE_NM;
    for (name, v, max) in [
        ("--plate-m", a.plate_m, 1.0),
        ("--torque-nm", a.torque_nm, max_t),
    ] {
        anyhow::ensure!(
            v.is_finite() && v.abs() <= max,
            "{name} = {} is not allowed: must be finite and in [{}, {}]",
            show_number(v),
            show_number(-max),
            show_number(max)
        );
    }
    let eq =
        equilibrium_with_torque(&p, a.plate_m, a.torque_nm).context("no static equilibrium")?;
    let model = Model::new(p)?;
    let inputs = Inputs {
        u_m: a.plate_m,
        u_dot_m_s: 0.0,
        t_a_nm: a.torque_nm,
    };
    let lin = linearize(&model, &eq.state(), &inputs);
    if a.json {
        let out = json!({
            "rover": source,
            "plate_m": eq.u_m,
            "t_a_nm": eq.t_a_nm,
            "beta_st_rad": eq.beta_st_rad,
            "beta_st_deg": eq.beta_st_rad.to_degrees(),
            "z_st_m": eq.z_st_m,
            "fz_st_n": eq.fz_st_n,
            "rs_st_m": eq.rs_st_m,
            "tire_deflection_m": eq.tire_deflection_m,
            "ts_st_nm": eq.ts_st_nm,
            "wheel_centre_behind_b_m": eq.wheel_centre_behind_b_m,
            "newton_iterations": eq.iterations,
            "modes": lin.modes,
            "eigenvalues": lin.eigenvalues,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{}", qrm_view::equilibrium::equilibrium_table(&source, &eq));
        print!("{}", qrm_view::equilibrium::modes_table(&lin));
    }
    Ok(())
}
