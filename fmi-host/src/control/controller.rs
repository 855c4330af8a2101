//! The FMU instance that answers samples: inputs from the sample, one
//! communication step over the plant's step, the torque from the output.

use qrm_protocol::wire::SensorSample;

use crate::open::Fmu;
use crate::slave::{CallError, InstantiateError, Slave, StepError};

use super::binding::Binding;

/// Why the FMU could not be started.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// No instance.
    #[error("StartError::Instantiate: {0}")]
    Instantiate(#[from] InstantiateError),
    /// A parameter of the map was refused.
    #[error("StartError::Parameters: setting the map's parameters: {0}")]
    Parameters(CallError),
    /// Initialization failed.
    #[error("StartError::Initialize: {0}")]
    Initialize(CallError),
}

/// Why a sample got no answer.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Setting the inputs failed.
    #[error("ControlError::Inputs: at step {step}: {source}")]
    Inputs {
        /// The sample's step.
        step: u64,
        /// The call's error.
        source: CallError,
    },
    /// The communication step failed.
    #[error("ControlError::Step: at step {step}: {source}")]
    Step {
        /// The sample's step.
        step: u64,
        /// The call's error.
        source: StepError,
    },
    /// Reading the output failed.
    #[error("ControlError::Output: at step {step}: {source}")]
    Output {
        /// The sample's step.
        step: u64,
        /// The call's error.
        source: CallError,
    },
    /// The FMU's output is NaN or infinite: no command is sent with it.
    #[error("ControlError::NonFinite: at step {step}: the FMU's {what} is {value}, not a number a command can carry")]
    NonFinite {
        /// The sample's step.
        step: u64,
        /// Which output (`torque`, `u_m`, `u_dot_m_s`).
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// An answer for a time the FMU has passed (a restarted plant): an
    /// FMU's time only goes forward.
    #[error("ControlError::Backwards: at step {step}: the answer acts at {t_ns} ns, the FMU is at {fmu_t_ns} ns already")]
    Backwards {
        /// The sample's step.
        step: u64,
        /// The time asked for \[ns\].
        t_ns: u64,
        /// The FMU's time \[ns\].
        fmu_t_ns: u64,
    },
}

/// An initialized FMU bound to the samples.
#[derive(Debug)]
pub struct FmuController {
    slave: Slave,
    binding: Binding,
    refs: Vec<u32>,
    values: Vec<f64>,
    /// The FMU's own time: the plant steps it has taken \[ns\]. Its own
    /// count, not the sample's time: an FMU's time only goes forward, and
    /// a restarted plant starts at 0 again.
    t_ns: u64,
}

impl FmuController {
    /// Instantiates the FMU as `instance`, sets the binding's parameters
    /// and initializes it at time 0.
    pub fn start(
        fmu: Fmu,
        binding: Binding,
        instance: &str,
        logging: bool,
    ) -> Result<FmuController, StartError> {
        let mut slave = Slave::instantiate(fmu, instance, logging)?;
        let (refs, values): (Vec<u32>, Vec<f64>) = binding.parameters.iter().copied().unzip();
        if !refs.is_empty() {
            slave
                .set_reals(&refs, &values)
                .map_err(StartError::Parameters)?;
        }
        slave
            .enter_initialization(0.0)
            .map_err(StartError::Initialize)?;
        slave
            .exit_initialization()
            .map_err(StartError::Initialize)?;
        let refs = binding.feeds.iter().map(|f| f.value_reference).collect();
        let values = vec![0.0; binding.feeds.len()];
        Ok(FmuController {
            slave,
            binding,
            refs,
            values,
            t_ns: 0,
        })
    }

    /// The torque answering `s` \[N m\]: the inputs from `s`, one doStep
    /// over the sample's `dt_ns`, the output. Read after the step, the
    /// output answers this sample whether the FMU computes it from its
    /// inputs at once or in its doStep (as many exported FMUs do). The FMU
    /// follows the plant's time: after samples a realtime loop skipped it is
    /// first stepped over the gap, the inputs of its last answer held.
    pub fn torque_nm(&mut self, s: &SensorSample) -> Result<f64, ControlError> {
        let step = s.step;
        let t_ns = s.step.saturating_mul(s.dt_ns);
        if t_ns < self.t_ns {
            return Err(ControlError::Backwards {
                step,
                t_ns,
                fmu_t_ns: self.t_ns,
            });
        }
        if t_ns > self.t_ns {
            self.slave
                .do_step(self.t_ns as f64 / 1e9, (t_ns - self.t_ns) as f64 / 1e9)
                .map_err(|source| ControlError::Step { step, source })?;
            self.t_ns = t_ns;
        }
        for (v, f) in self.values.iter_mut().zip(&self.binding.feeds) {
            *v = f.gain * f.field.of(s);
        }
        if !self.refs.is_empty() {
            self.slave
                .set_reals(&self.refs, &self.values)
                .map_err(|source| ControlError::Inputs { step, source })?;
        }
        self.slave
            .do_step(self.t_ns as f64 / 1e9, s.dt_ns as f64 / 1e9)
            .map_err(|source| ControlError::Step { step, source })?;
        self.t_ns += s.dt_ns;
        let mut out = [0.0];
        self.slave
            .get_reals(&[self.binding.output_reference], &mut out)
            .map_err(|source| ControlError::Output { step, source })?;
        let torque = self.binding.output_gain * out[0];
        if !torque.is_finite() {
            return Err(ControlError::NonFinite {
                step,
                what: "torque",
                value: torque,
            });
        }
        Ok(torque)
    }

    /// Terminates the FMU (it is freed when dropped).
    pub fn finish(mut self) -> Result<(), CallError> {
        self.slave.terminate()
    }

    /// The instance.
    pub fn slave(&self) -> &Slave {
        &self.slave
    }
}
