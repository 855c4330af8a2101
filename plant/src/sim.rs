//! The fixed-step plant and its offline driver.
//!
//! [`Plant`] is the integrating core every mode shares: it takes one step's
//! [`StageInputs`] and advances, without failing or allocating. Where the
//! inputs come from is the caller's business: [`InternalInputs`] (the
//! scenario's road and controller) for offline runs, command sources over
//! IPC in the bridge.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::control::Controller;
use crate::equilibrium::{equilibrium_with_torque, Equilibrium, EquilibriumError};
use crate::error::FieldError;
use crate::integrator::{Integrator, IntegratorKind};
use crate::model::{Model, Outputs};
use crate::params::Params;
use crate::road::{RoadProfile, RoadSample, RoadSampler};
use crate::scenario::{InitialKind, Scenario};
use crate::state::{Inputs, StageInputs, State};

/// How the inputs are sampled within a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputSampling {
    /// The road is evaluated at the RK stage times t, t + dt/2, t + dt
    /// (accuracy studies; MODEL.md's error table assumes this).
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

/// One row of a trajectory: the state at the start of step k, the inputs
/// applied from there, and the outputs at that instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Step index k.
    pub step: u64,
    /// Sim time k dt \[ns\].
    pub t_ns: u64,
    /// State x_k.
    pub state: State,
    /// Inputs at t_k (the torque is held over step k).
    pub inputs: Inputs,
    /// Forces and accelerations at (x_k, inputs).
    pub outputs: Outputs,
}

impl Sample {
    /// Sim time \[s\].
    pub fn t_s(&self) -> f64 {
        self.t_ns as f64 / 1e9
    }
}

/// The integrating core: model, integrator, step and state.
#[derive(Debug, Clone)]
pub struct Plant {
    model: Model,
    integrator: IntegratorKind,
    dt_ns: u64,
    dt_s: f64,
    step: u64,
    state: State,
}

impl Plant {
    /// A plant at step 0 in `initial`.
    pub fn new(model: Model, integrator: IntegratorKind, dt_ns: u64, initial: State) -> Plant {
        Plant {
            model,
            integrator,
            dt_ns,
            dt_s: dt_ns as f64 / 1e9,
            step: 0,
            state: initial,
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The step \[ns\].
    pub fn dt_ns(&self) -> u64 {
        self.dt_ns
    }

    /// The step \[s\].
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The next step's index k (steps taken so far).
    pub fn step_index(&self) -> u64 {
        self.step
    }

    /// The current state x_k.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The integrator.
    pub fn integrator(&self) -> IntegratorKind {
        self.integrator
    }

    /// The sample at the current step with the inputs `at_start` \[t_k\].
    #[inline]
    pub fn sample(&self, at_start: &Inputs) -> Sample {
        Sample {
            step: self.step,
            t_ns: self.step * self.dt_ns,
            state: self.state,
            inputs: *at_start,
            outputs: self.model.outputs(&self.state, at_start),
        }
    }

    /// Integrates step k with its stage inputs. Infallible, allocation-free;
    /// a non-finite state is the caller's to detect.
    #[inline]
    pub fn advance(&mut self, inputs: &StageInputs) {
        self.integrator
            .step(&self.model, &mut self.state, inputs, self.dt_s);
        self.step += 1;
    }
}

/// The scenario's own road and controller as the input source.
#[derive(Debug, Clone)]
pub struct InternalInputs {
    road: RoadSampler,
    controller: Controller,
    sampling: InputSampling,
    dt_s: f64,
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
        }
    }

    /// The road at the stage times of step `k`: evaluated there (`exact`) or
    /// held to first order from `u_k`, `u_dot_k` (`sampled`).
    #[inline]
    pub fn road_stages(&mut self, k: u64) -> [RoadSample; 3] {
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

/// Why a simulation could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimulationError {
    /// The rover parameters are invalid.
    #[error("SimulationError::Params: {0}")]
    Params(#[source] FieldError),
    /// No static equilibrium to start from.
    #[error("SimulationError::Equilibrium: {0}")]
    Equilibrium(#[source] EquilibriumError),
}

/// The start state of a scenario (MODEL.md §8 for `equilibrium`).
pub fn initial_state(
    params: &Params,
    scenario: &Scenario,
) -> Result<(State, Equilibrium), EquilibriumError> {
    let t_a = match scenario.controller {
        Controller::Constant { torque_nm } => torque_nm,
        _ => 0.0,
    };
    let eq = equilibrium_with_torque(params, 0.0, t_a)?;
    let state = match scenario.initial {
        InitialKind::Equilibrium => {
            let r0 = scenario.road.sample(0.0);
            State {
                z_m: eq.z_st_m + r0.u_m,
                beta_rad: eq.beta_st_rad,
                z_dot_m_s: r0.u_dot_m_s,
                ..State::default()
            }
        }
        InitialKind::State => scenario.initial_state,
    };
    Ok((state, eq))
}

/// An offline run: the plant driven by the scenario's road and controller.
#[derive(Debug, Clone)]
pub struct Simulation {
    plant: Plant,
    inputs: InternalInputs,
    steps: u64,
    equilibrium: Equilibrium,
}

impl Simulation {
    /// Sets up a run of `scenario` with its integrator and input sampling.
    pub fn new(params: Params, scenario: &Scenario) -> Result<Simulation, SimulationError> {
        let model = Model::new(params).map_err(SimulationError::Params)?;
        let (x0, eq) = initial_state(&params, scenario).map_err(SimulationError::Equilibrium)?;
        Ok(Simulation {
            plant: Plant::new(model, scenario.integrator, scenario.dt_ns, x0),
            inputs: InternalInputs::new(
                &scenario.road,
                scenario.controller,
                scenario.inputs,
                scenario.dt_ns,
            ),
            steps: scenario.steps,
            equilibrium: eq,
        })
    }

    /// The equilibrium (plate at 0) the run refers its deviations to.
    pub fn equilibrium(&self) -> &Equilibrium {
        &self.equilibrium
    }

    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Number of steps in the run.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Runs step k: returns its sample (state x_k, applied inputs) and advances.
    /// `None` once every step has run.
    #[inline]
    pub fn step(&mut self) -> Option<Sample> {
        let k = self.plant.step_index();
        if k >= self.steps {
            return None;
        }
        let stage = self
            .inputs
            .stage_inputs(k, self.plant.model().params(), self.plant.state());
        let sample = self.plant.sample(&stage.start);
        self.plant.advance(&stage);
        Some(sample)
    }
}

impl Iterator for Simulation {
    type Item = Sample;

    fn next(&mut self) -> Option<Sample> {
        self.step()
    }
}
