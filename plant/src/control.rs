//! The plant's internal controllers. The shipped external controllers use the
//! same laws, so offline and lockstep runs agree bit for bit.

use serde::{Deserialize, Serialize};

use crate::error::{in_range, positive, FieldError};
use crate::params::Params;
use crate::state::State;

/// The largest skyhook gain a controller takes \[N s/m\]: far above any
/// that the rover's actuator could follow, small enough that a sample's
/// torque stays a number.
pub const MAX_C_SKY_N_S_M: f64 = 1e6;

/// The largest torque (a saturation, a constant) a controller takes \[N m\].
pub const MAX_TORQUE_NM: f64 = 1e6;

/// An active-torque law T_a = f(sample).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Controller {
    /// T_a = 0. (A struct variant, so that stray keys beside `kind` are refused.)
    Passive {},
    /// Skyhook damper on the chassis: the actuator pushes the chassis with
    /// F_a = -c_sky z_dot, i.e. T_a = -F_a a cos(beta) = c_sky z_dot a cos(beta)
    /// (docs/model.md §5), saturated at +-max_torque_nm.
    Skyhook {
        /// Skyhook damping \[N s/m\].
        c_sky_n_s_m: f64,
        /// Torque saturation \[N m\]; no limit when absent.
        #[serde(default)]
        max_torque_nm: Option<f64>,
    },
    /// A constant torque \[N m\].
    Constant {
        /// The torque \[N m\].
        torque_nm: f64,
    },
}

impl Default for Controller {
    fn default() -> Self {
        Controller::Passive {}
    }
}

impl Controller {
    /// Checks the gains.
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            Controller::Passive {} => Ok(()),
            Controller::Skyhook {
                c_sky_n_s_m,
                max_torque_nm,
            } => {
                in_range("c_sky_n_s_m", c_sky_n_s_m, 0.0, MAX_C_SKY_N_S_M)?;
                if let Some(m) = max_torque_nm {
                    positive("max_torque_nm", m)?;
                    in_range("max_torque_nm", m, 0.0, MAX_TORQUE_NM)?;
                }
                Ok(())
            }
            Controller::Constant { torque_nm } => {
                in_range("torque_nm", torque_nm, -MAX_TORQUE_NM, MAX_TORQUE_NM).map(|_| ())
            }
        }
    }

    /// The torque answering a sample of state `x` \[N m\].
    #[inline]
    pub fn torque_nm(&self, p: &Params, x: &State) -> f64 {
        match *self {
            Controller::Passive {} => 0.0,
            Controller::Skyhook {
                c_sky_n_s_m,
                max_torque_nm,
            } => {
                let t = c_sky_n_s_m * x.z_dot_m_s * p.a * x.beta_rad.cos();
                match max_torque_nm {
                    Some(m) => t.clamp(-m, m),
                    None => t,
                }
            }
            Controller::Constant { torque_nm } => torque_nm,
        }
    }

    /// Short kind name.
    pub fn kind(&self) -> &'static str {
        match self {
            Controller::Passive {} => "passive",
            Controller::Skyhook { .. } => "skyhook",
            Controller::Constant { .. } => "constant",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skyhook_opposes_chassis_velocity() {
        let p = Params::TABLE1;
        let c = Controller::Skyhook {
            c_sky_n_s_m: 2000.0,
            max_torque_nm: Some(300.0),
        };
        let up = State {
            z_dot_m_s: 0.1,
            ..State::default()
        };
        // Chassis moving up: push it down, i.e. F_a < 0, T_a > 0.
        let t = c.torque_nm(&p, &up);
        assert!((t - 2000.0 * 0.1 * 0.4).abs() < 1e-12);
        let fast = State {
            z_dot_m_s: -10.0,
            ..State::default()
        };
        assert_eq!(c.torque_nm(&p, &fast), -300.0);
    }

    #[test]
    fn bad_gains_are_named() {
        let c = Controller::Skyhook {
            c_sky_n_s_m: f64::NAN,
            max_torque_nm: None,
        };
        assert_eq!(c.validate().unwrap_err().field, "c_sky_n_s_m");
        let c = Controller::Constant {
            torque_nm: f64::INFINITY,
        };
        assert_eq!(c.validate().unwrap_err().field, "torque_nm");
    }
}
