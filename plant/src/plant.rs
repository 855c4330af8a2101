//! [`Plant`], the integrating core every mode shares: it takes one step's
//! [`StageInputs`] and advances, without failing or allocating. Where the
//! inputs come from is the caller's business.

use crate::error::FieldError;
use crate::integrator::{Integrator, IntegratorKind};
use crate::model::Model;
use crate::model::Outputs;
use crate::params::Params;
use crate::state::{Inputs, StageInputs, State};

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

    /// A plant at step `step` in `state`: one taken up again where it was
    /// (an FMU's saved state set back).
    pub fn resume(
        model: Model,
        integrator: IntegratorKind,
        dt_ns: u64,
        step: u64,
        state: State,
    ) -> Plant {
        Plant {
            step,
            ..Plant::new(model, integrator, dt_ns, state)
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// New rover parameters from the next step on (live tuning); the
    /// state stays. Refused, with nothing changed, when one is out of range.
    pub fn set_params(&mut self, p: Params) -> Result<(), FieldError> {
        self.model = Model::new(p)?;
        Ok(())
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
