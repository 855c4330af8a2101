//! qrm-plant: the quarter rover model with trailing-arm suspension on a
//! hydro-pulse rig (`docs/model.md`), pure and deterministic: no IPC, no
//! clocks, no threads, and no allocation in a step.
//!
//! - [`Params`] (Table 1) and [`Model`] (the equations of motion);
//! - [`Integrator`]s: [`Rk4`], [`Heun`], [`SemiImplicitEuler`], chosen by [`IntegratorKind`];
//! - [`road`]: flat, bumps, ISO 8608 random road, drive files, sine sweeps;
//! - [`equilibrium()`] and [`linearize()`];
//! - [`Simulation`]: an offline run of a [`Scenario`]; [`Plant`], the core every mode shares;
//! - [`metrics`]: ride metrics including ISO 2631-1 W_k;
//! - [`study`]: the paper's parametric studies.

pub mod columns;
pub mod control;
pub mod delay;
pub mod delay_margin;
pub mod equilibrium;
pub mod error;
pub mod input_file;
pub mod integrator;
pub mod linearize;
pub mod metrics;
pub mod model;
pub mod params;
pub mod plant;
pub mod road;
pub mod sampling;
pub mod scenario;
pub mod sim;
pub mod stability;
pub mod state;
pub mod study;
pub mod toml_span;
pub mod trajectory;
pub mod tune;

pub use control::Controller;
pub use delay::{DelayLine, DelaySteps, MAX_DELAY_STEPS};
pub use equilibrium::{equilibrium, equilibrium_with_torque, Equilibrium, EquilibriumError};
pub use error::FieldError;
pub use integrator::{Heun, Integrator, IntegratorKind, Rk4, SemiImplicitEuler};
pub use linearize::{linearize, Linearization, Mode};
pub use metrics::{RideMetrics, RideSummary};
pub use model::{Energy, Model, Outputs};
pub use params::{LoadParamsError, Params, ParamsError};
pub use plant::{Plant, Sample};
pub use road::{RoadProfile, RoadSample, RoadSampler};
pub use sampling::{hold_stages, InputSampling, InternalInputs};
pub use scenario::{LoadScenarioError, Scenario, ScenarioError};
pub use sim::{initial_state, Setup, Simulation, SimulationError};
pub use stability::{check_step_stability, unstable_at, StabilityError};
pub use state::{Derivatives, Inputs, StageInputs, State};
pub use tune::TuneEntry;
