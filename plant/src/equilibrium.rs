//! Static equilibrium (docs/model.md §7) by Newton's method.

use serde::Serialize;

use crate::params::Params;
use crate::state::State;

/// The rover at rest on a plate at height `u_m` with a constant active torque.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Equilibrium {
    /// Plate height the equilibrium is for \[m\].
    pub u_m: f64,
    /// Constant active torque \[N m\].
    pub t_a_nm: f64,
    /// Static trailing-arm angle \[rad\].
    pub beta_st_rad: f64,
    /// Static chassis displacement (includes `u_m`) \[m\].
    pub z_st_m: f64,
    /// Static vertical tire load m_t g \[N\].
    pub fz_st_n: f64,
    /// Static tire radius r_s,st \[m\].
    pub rs_st_m: f64,
    /// Static tire deflection r_0 - r_s,st \[m\].
    pub tire_deflection_m: f64,
    /// Suspension torque at rest \[N m\].
    pub ts_st_nm: f64,
    /// Horizontal distance of the wheel centre behind B \[m\].
    pub wheel_centre_behind_b_m: f64,
    /// Newton iterations taken.
    pub iterations: u32,
}

impl Equilibrium {
    /// The state at rest: `phi` is cyclic, so `phi = 0`, `delta = 0`.
    pub fn state(&self) -> State {
        State {
            z_m: self.z_st_m,
            beta_rad: self.beta_st_rad,
            ..State::default()
        }
    }
}

/// Why no equilibrium was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EquilibriumError {
    /// The tire's static deflection m_t g / c_z reaches its radius.
    #[error("EquilibriumError::TireBottomsOut: static tire deflection {deflection_m} m >= r0 {r0_m} m; raise c_z_n_m")]
    TireBottomsOut {
        /// m_t g / c_z \[m\].
        deflection_m: f64,
        /// r_0 \[m\].
        r0_m: f64,
    },
    /// Newton left |beta| < pi/2 or did not converge: the spring cannot hold the load.
    #[error("EquilibriumError::NoRoot: no static arm angle in |beta| < pi/2 (last beta {} rad); the preload/spring cannot carry the load", crate::error::show_number(*.beta_rad))]
    NoRoot {
        /// The last iterate \[rad\].
        beta_rad: f64,
    },
}

/// Static equilibrium with T_a = 0 on a plate at height `u_m`.
pub fn equilibrium(p: &Params, u_m: f64) -> Result<Equilibrium, EquilibriumError> {
    equilibrium_with_torque(p, u_m, 0.0)
}

/// Static equilibrium with a constant active torque `t_a_nm`.
///
/// Row 2 of q at rest: `(a (m_C + m_K) - s m_K) g cos(beta) = T_s0 + c_s beta - T_a`.
pub fn equilibrium_with_torque(
    p: &Params,
    u_m: f64,
    t_a_nm: f64,
) -> Result<Equilibrium, EquilibriumError> {
    let fz = p.static_tire_load();
    let deflection = fz / p.c_z;
    if deflection >= p.r0 {
        return Err(EquilibriumError::TireBottomsOut {
            deflection_m: deflection,
            r0_m: p.r0,
        });
    }
    let kg = (p.a * (p.m_c + p.m_k) - p.s * p.m_k) * p.g;
    let f = |b: f64| kg * b.cos() - p.t_s0 - p.c_s * b + t_a_nm;
    let df = |b: f64| -kg * b.sin() - p.c_s;
    let limit = std::f64::consts::FRAC_PI_2;
    let mut beta = 0.0_f64;
    let mut last_step = f64::INFINITY;
    let mut iterations = 0;
    // Newton from beta = 0; the residual is strictly decreasing on |beta| < pi/2,
    // so it converges quadratically to the unique root (about 4 steps for Table 1).
    while iterations < 60 {
        iterations += 1;
        last_step = f(beta) / df(beta);
        let next = beta - last_step;
        if !next.is_finite() || next.abs() >= limit {
            return Err(EquilibriumError::NoRoot { beta_rad: next });
        }
        beta = next;
        if last_step.abs() <= 2.0 * f64::EPSILON * beta.abs() {
            break;
        }
    }
    if last_step.is_nan() || last_step.abs() > 1e-12 {
        return Err(EquilibriumError::NoRoot { beta_rad: beta });
    }
    let (sb, cb) = beta.sin_cos();
    let rs = p.r0 - deflection;
    Ok(Equilibrium {
        u_m,
        t_a_nm,
        beta_st_rad: beta,
        z_st_m: rs - p.h + p.b - p.a * sb + u_m,
        fz_st_n: fz,
        rs_st_m: rs,
        tire_deflection_m: deflection,
        ts_st_nm: -(p.t_s0 + p.c_s * beta),
        wheel_centre_behind_b_m: p.a * cb,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Model;
    use crate::state::Inputs;

    #[test]
    fn rest_state_has_zero_derivatives() {
        let p = Params::TABLE1;
        let m = Model::new(p).unwrap();
        for (u, t_a) in [(0.0, 0.0), (0.03, 0.0), (0.0, 150.0), (-0.02, -80.0)] {
            let eq = equilibrium_with_torque(&p, u, t_a).unwrap();
            let d = m.derivatives(
                &eq.state(),
                &Inputs {
                    u_m: u,
                    u_dot_m_s: 0.0,
                    t_a_nm: t_a,
                },
            );
            for v in d.to_array() {
                assert!(v.abs() < 1e-10, "{d:?} at u={u} T_a={t_a}");
            }
        }
    }

    #[test]
    fn soft_spring_is_an_error_not_a_panic() {
        let mut p = Params::TABLE1;
        p.t_s0 = -1e6;
        assert!(matches!(
            equilibrium(&p, 0.0),
            Err(EquilibriumError::NoRoot { .. })
        ));
        let mut p = Params::TABLE1;
        p.c_z = 1000.0;
        assert!(matches!(
            equilibrium(&p, 0.0),
            Err(EquilibriumError::TireBottomsOut { .. })
        ));
    }
}
