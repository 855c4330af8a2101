//! Where a step's inputs come from inside the plant: the scenario's road and
//! controller, evaluated at the stage times (`exact`) or held from one value
//! per step (`sampled`, the law every external source follows too).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::control::Controller;
use crate::error::FieldError;
use crate::params::Params;
use crate::road::{RoadProfile, RoadSample, RoadSampler};
use crate::state::{StageInputs, State};

/// How the inputs are sampled within a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputSampling {
    /// The road is evaluated at the RK stage times t, t + dt/2, t + dt
    /// (accuracy studies; the error figures of docs/model.md §12 assume this).
    #[default]
    Exact,
    /// The road is taken once per step as `u_k`, `u_dot_k` and held to first
    /// order, `u(t) = u_k + u_dot_k (t - t_k)`, as an external rig delivers it.
    Sampled,
}

impl InputSampling {
    /// The name used in files and flags.
    pub fn name(self) -> &'static str {
        match self {
            InputSampling::Exact => "exact",
            InputSampling::Sampled => "sampled",
        }
    }
}

impl fmt::Display for InputSampling {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for InputSampling {
    type Err = FieldError;

    fn from_str(s: &str) -> Result<Self, FieldError> {
        match s {
            "exact" => Ok(InputSampling::Exact),
            "sampled" => Ok(InputSampling::Sampled),
            _ => Err(FieldError::text("inputs", s, "one of exact, sampled")),
        }
    }
}

/// The scenario's own road and controller as the input source.
#[derive(Debug, Clone)]
pub struct InternalInputs {
    road: RoadSampler,
    controller: Controller,
    sampling: InputSampling,
    dt_s: f64,
    /// Live tuning: the road's amplitude (and with it its velocity) scale.
    road_scale: f64,
}

impl InternalInputs {
    /// Inputs from `road` and `controller` with the given sampling.
    pub fn new(
        road: &RoadProfile,
        controller: Controller,
        sampling: InputSampling,
        dt_ns: u64,
    ) -> Self {
        let dt_s = dt_ns as f64 / 1e9;
        let grid_s = match sampling {
            InputSampling::Exact => 0.5 * dt_s,
            InputSampling::Sampled => dt_s,
        };
        InternalInputs {
            road: road.sampler(grid_s),
            controller,
            sampling,
            dt_s,
            road_scale: 1.0,
        }
    }

    /// The road's amplitude scale (1: as the scenario says).
    pub fn road_scale(&self) -> f64 {
        self.road_scale
    }

    /// Scales the road's amplitude (and velocity) from the next evaluation on.
    pub fn set_road_scale(&mut self, scale: f64) {
        self.road_scale = scale;
    }

    /// Replaces the internal controller (live tuning of its gains).
    pub fn set_controller(&mut self, controller: Controller) {
        self.controller = controller;
    }

    /// The road at the stage times of step `k`: evaluated there (`exact`) or
    /// held to first order from `u_k`, `u_dot_k` (`sampled`).
    #[inline]
    pub fn road_stages(&mut self, k: u64) -> [RoadSample; 3] {
        let stages = self.road_stages_unscaled(k);
        if self.road_scale == 1.0 {
            return stages;
        }
        stages.map(|r| RoadSample {
            u_m: r.u_m * self.road_scale,
            u_dot_m_s: r.u_dot_m_s * self.road_scale,
        })
    }

    #[inline]
    fn road_stages_unscaled(&mut self, k: u64) -> [RoadSample; 3] {
        match self.sampling {
            InputSampling::Sampled => {
                let r = self.road.sample(k);
                hold_stages(r.u_m, r.u_dot_m_s, self.dt_s)
            }
            InputSampling::Exact => [
                self.road.sample(2 * k),
                self.road.sample(2 * k + 1),
                self.road.sample(2 * k + 2),
            ],
        }
    }

    /// The internal controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The stage inputs of step `k` given the sample x_k.
    #[inline]
    pub fn stage_inputs(&mut self, k: u64, params: &Params, x: &State) -> StageInputs {
        let t_a_nm = self.controller.torque_nm(params, x);
        StageInputs::from_road(self.road_stages(k), t_a_nm)
    }
}

/// The plate at the stage times t_k, t_k + dt/2, t_k + dt under the
/// first-order hold `u(t) = u_k + u_dot_k (t - t_k)`. Every `sampled` source,
/// internal or external, goes through this one function, which is what makes
/// offline and lockstep runs bit-identical.
#[inline]
pub fn hold_stages(u_m: f64, u_dot_m_s: f64, dt_s: f64) -> [RoadSample; 3] {
    let at = |tau: f64| RoadSample {
        u_m: u_m + u_dot_m_s * tau,
        u_dot_m_s,
    };
    [at(0.0), at(0.5 * dt_s), at(dt_s)]
}
