//! The static equilibrium and the linear modes as tables (`qrm equilibrium`).

use qrm_plant::{Equilibrium, Linearization};

use crate::table::table;

/// The equilibrium as a table, under a line naming the rover and inputs.
pub fn equilibrium_table(source: &str, eq: &Equilibrium) -> String {
    let mut out = format!(
        "Static equilibrium: rover {source}, plate at {} m, T_a = {} N m\n",
        eq.u_m, eq.t_a_nm
    );
    let r = |n: &str, v: String, u: &str| vec![format!("  {n}"), v, u.to_string()];
    out.push_str(&table(&[
        r(
            "beta_st",
            format!(
                "{} ({:.7} deg)",
                eq.beta_st_rad,
                eq.beta_st_rad.to_degrees()
            ),
            "rad",
        ),
        r("z_st", eq.z_st_m.to_string(), "m"),
        r("F_z,st", eq.fz_st_n.to_string(), "N"),
        r(
            "tire deflection r0 - r_s,st",
            eq.tire_deflection_m.to_string(),
            "m",
        ),
        r("r_s,st", eq.rs_st_m.to_string(), "m"),
        r("T_s,st", eq.ts_st_nm.to_string(), "N m"),
        r(
            "wheel centre behind B",
            eq.wheel_centre_behind_b_m.to_string(),
            "m",
        ),
        r("Newton iterations", eq.iterations.to_string(), ""),
    ]));
    out
}

/// The linear modes as a table, under a line saying which they are.
pub fn modes_table(lin: &Linearization) -> String {
    let mut out =
        "\nLinear modes (contact, stick; phi is cyclic, its lambda = 0 left out)\n".to_string();
    let mut rows = vec![vec![
        "  mode".to_string(),
        "f_n [Hz]".into(),
        "f_damped [Hz]".into(),
        "zeta".into(),
        "eigenvalues [1/s]".into(),
    ]];
    for m in &lin.modes {
        let eig: Vec<String> = m
            .eigenvalues
            .iter()
            .map(|e| {
                if e[1] == 0.0 {
                    format!("{:.4}", e[0])
                } else {
                    format!("{:.4}{:+.4}i", e[0], e[1])
                }
            })
            .collect();
        rows.push(vec![
            format!("  {}", m.label),
            format!("{:.4}", m.f_n_hz),
            format!("{:.4}", m.f_damped_hz),
            if m.unstable {
                "unstable".into()
            } else {
                format!("{:.4}", m.zeta)
            },
            eig.join(", "),
        ]);
    }
    out.push_str(&table(&rows));
    out
}
