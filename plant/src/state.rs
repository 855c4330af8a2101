//! State, inputs and derivatives of the quarter rover (docs/model.md §2).

use serde::{Deserialize, Serialize};

/// The 7 states `\[z, beta, phi, z_dot, beta_dot, phi_dot, delta\]` (docs/model.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct State {
    /// Chassis centre displacement, positive up \[m\].
    #[serde(default)]
    pub z_m: f64,
    /// Trailing-arm angle, positive with the wheel above B \[rad\].
    #[serde(default)]
    pub beta_rad: f64,
    /// Absolute wheel rotation, positive rolling forward \[rad\].
    #[serde(default)]
    pub phi_rad: f64,
    /// Chassis vertical velocity \[m/s\].
    #[serde(default)]
    pub z_dot_m_s: f64,
    /// Trailing-arm angular velocity \[rad/s\].
    #[serde(default)]
    pub beta_dot_rad_s: f64,
    /// Wheel angular velocity \[rad/s\].
    #[serde(default)]
    pub phi_dot_rad_s: f64,
    /// Longitudinal tire (bristle) deflection \[m\].
    #[serde(default)]
    pub delta_m: f64,
}

/// Names of the state components in order, with units, as the CSV columns use them
/// (from [`columns::STATE`](crate::columns::STATE)).
pub const STATE_COLUMNS: [&str; 7] = crate::columns::names(&crate::columns::STATE);

impl State {
    /// The components in the normative order.
    #[inline]
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.z_m,
            self.beta_rad,
            self.phi_rad,
            self.z_dot_m_s,
            self.beta_dot_rad_s,
            self.phi_dot_rad_s,
            self.delta_m,
        ]
    }

    /// The state from components in the normative order.
    #[inline]
    pub fn from_array(x: [f64; 7]) -> State {
        State {
            z_m: x[0],
            beta_rad: x[1],
            phi_rad: x[2],
            z_dot_m_s: x[3],
            beta_dot_rad_s: x[4],
            phi_dot_rad_s: x[5],
            delta_m: x[6],
        }
    }

    /// `self + h * d`, the update every explicit stage makes.
    #[inline(always)]
    pub fn advanced(&self, d: &Derivatives, h: f64) -> State {
        State {
            z_m: self.z_m + h * d.z_dot,
            beta_rad: self.beta_rad + h * d.beta_dot,
            phi_rad: self.phi_rad + h * d.phi_dot,
            z_dot_m_s: self.z_dot_m_s + h * d.z_ddot,
            beta_dot_rad_s: self.beta_dot_rad_s + h * d.beta_ddot,
            phi_dot_rad_s: self.phi_dot_rad_s + h * d.phi_ddot,
            delta_m: self.delta_m + h * d.delta_dot,
        }
    }

    /// True when every component is finite (the caller's e-stop check).
    #[inline]
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// Time derivative of [`State`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Derivatives {
    /// dz/dt \[m/s\].
    pub z_dot: f64,
    /// dbeta/dt \[rad/s\].
    pub beta_dot: f64,
    /// dphi/dt \[rad/s\].
    pub phi_dot: f64,
    /// d²z/dt² \[m/s²\].
    pub z_ddot: f64,
    /// d²beta/dt² \[rad/s²\].
    pub beta_ddot: f64,
    /// d²phi/dt² \[rad/s²\].
    pub phi_ddot: f64,
    /// d delta/dt \[m/s\].
    pub delta_dot: f64,
}

impl Derivatives {
    /// The components in the state order.
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.z_dot,
            self.beta_dot,
            self.phi_dot,
            self.z_ddot,
            self.beta_ddot,
            self.phi_ddot,
            self.delta_dot,
        ]
    }
}

/// The plant's inputs at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Rig plate (road) displacement u \[m\].
    pub u_m: f64,
    /// Rig plate velocity u_dot \[m/s\] (enters no force; see docs/model.md §6).
    pub u_dot_m_s: f64,
    /// Active torque on the trailing arm, +beta sense \[N m\].
    pub t_a_nm: f64,
}

/// Inputs at the stage times t, t + dt/2 and t + dt of one step.
///
/// RK4 uses all three, Heun `start` and `end`, semi-implicit Euler `start`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StageInputs {
    /// At the step's start t_k.
    pub start: Inputs,
    /// At t_k + dt/2.
    pub mid: Inputs,
    /// At t_k + dt.
    pub end: Inputs,
}

impl StageInputs {
    /// The `sampled` input law: inputs delivered once per step, as an external
    /// source delivers them. The torque is held (zero-order hold); the plate
    /// follows `u(t) = u_k + u_dot_k (t - t_k)` (first-order hold).
    #[inline]
    pub fn hold(u_m: f64, u_dot_m_s: f64, t_a_nm: f64, dt_s: f64) -> StageInputs {
        let at = |tau: f64| Inputs {
            u_m: u_m + u_dot_m_s * tau,
            u_dot_m_s,
            t_a_nm,
        };
        StageInputs {
            start: at(0.0),
            mid: at(0.5 * dt_s),
            end: at(dt_s),
        }
    }

    /// The road at the three stage times with a torque held over the step.
    #[inline]
    pub fn from_road(road: [crate::road::RoadSample; 3], t_a_nm: f64) -> StageInputs {
        let at = |r: crate::road::RoadSample| Inputs {
            u_m: r.u_m,
            u_dot_m_s: r.u_dot_m_s,
            t_a_nm,
        };
        StageInputs {
            start: at(road[0]),
            mid: at(road[1]),
            end: at(road[2]),
        }
    }

    /// Constant inputs over the step (a fixed plate).
    pub fn constant(inputs: Inputs) -> StageInputs {
        StageInputs {
            start: inputs,
            mid: inputs,
            end: inputs,
        }
    }
}
