//! The offline driver: a scenario's start state, the plant and its internal
//! inputs built once ([`Setup`]), and [`Simulation`], an iterator over steps.

use crate::control::Controller;
use crate::equilibrium::{equilibrium_with_torque, Equilibrium, EquilibriumError};
use crate::error::FieldError;
use crate::model::Model;
use crate::params::Params;
use crate::plant::{Plant, Sample};
use crate::sampling::InternalInputs;
use crate::scenario::{InitialKind, Scenario};
use crate::state::State;

/// Why a simulation could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimulationError {
    /// The rover parameters are invalid.
    #[error("SimulationError::Params: {0}")]
    Params(#[source] FieldError),
    /// No static equilibrium to start from.
    #[error("SimulationError::Equilibrium: {0}")]
    Equilibrium(#[source] EquilibriumError),
    /// The integrator would blow up at this dt.
    #[error("SimulationError::Unstable: {0}")]
    Unstable(#[source] crate::stability::StabilityError),
}

/// The start state of a scenario (docs/model.md §10 for `equilibrium`).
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

/// A scenario made ready to step: the one place the plant and its internal
/// inputs are built (offline runs, the plant service, replay, benches).
#[derive(Debug, Clone)]
pub struct Setup {
    /// The integrating core at step 0, in the scenario's start state.
    pub plant: Plant,
    /// The scenario's road and controller with its input sampling.
    pub inputs: InternalInputs,
    /// The equilibrium (plate at 0) deviations refer to.
    pub equilibrium: Equilibrium,
}

impl Setup {
    /// Builds `scenario` on the rover `params`, refusing a dt at which the
    /// scenario's integrator is unstable for this rover (in contact or airborne).
    pub fn new(params: Params, scenario: &Scenario) -> Result<Setup, SimulationError> {
        let model = Model::new(params).map_err(SimulationError::Params)?;
        let (x0, eq) = initial_state(&params, scenario).map_err(SimulationError::Equilibrium)?;
        let r0 = scenario.road.sample(0.0);
        let at_start = crate::state::Inputs {
            u_m: r0.u_m,
            u_dot_m_s: r0.u_dot_m_s,
            t_a_nm: 0.0,
        };
        crate::stability::check_step_stability(
            &model,
            scenario.integrator,
            &x0,
            &at_start,
            scenario.dt_s(),
        )
        .map_err(SimulationError::Unstable)?;
        Ok(Setup {
            plant: Plant::new(model, scenario.integrator, scenario.dt_ns, x0),
            inputs: InternalInputs::new(
                &scenario.road,
                scenario.controller,
                scenario.inputs,
                scenario.dt_ns,
            ),
            equilibrium: eq,
        })
    }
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
        let Setup {
            plant,
            inputs,
            equilibrium,
        } = Setup::new(params, scenario)?;
        Ok(Simulation {
            plant,
            inputs,
            steps: scenario.steps,
            equilibrium,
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
