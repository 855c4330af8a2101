//! An FMU as the rig's road (`qrm rig fmu`): outputs `u_m` and `u_dot_m_s`,
//! the plate at the time each answer acts at; an input `t_s`, if it has
//! one, gets that time.

use crate::description::{Causality, ModelDescription};
use crate::open::Fmu;
use crate::slave::{CallError, Slave};

use super::binding::{real, MapError};
use super::controller::{ControlError, StartError};

/// The road FMU's outputs (and optional time input).
#[derive(Debug, Clone)]
pub struct RoadBinding {
    /// `u_m` and `u_dot_m_s`.
    pub outputs: [u32; 2],
    /// `t_s`, when the FMU has it as an input.
    pub time_input: Option<u32>,
    /// FMU inputs nothing feeds: they keep their start values.
    pub unfed: Vec<String>,
}

impl RoadBinding {
    /// Checks that the FMU has the plate's outputs.
    pub fn resolve(d: &ModelDescription) -> Result<RoadBinding, MapError> {
        let u = real(d, "u_m", Causality::Output)?.value_reference;
        let u_dot = real(d, "u_dot_m_s", Causality::Output)?.value_reference;
        let mut time_input = None;
        let mut unfed = Vec::new();
        for v in d
            .variables
            .iter()
            .filter(|v| v.causality == Causality::Input)
        {
            if v.name == "t_s" {
                time_input = Some(real(d, "t_s", Causality::Input)?.value_reference);
            } else {
                unfed.push(v.name.clone());
            }
        }
        Ok(RoadBinding {
            outputs: [u, u_dot],
            time_input,
            unfed,
        })
    }
}

/// An initialized road FMU.
#[derive(Debug)]
pub struct FmuRoad {
    slave: Slave,
    binding: RoadBinding,
    /// The FMU's time \[ns\].
    t_ns: u64,
}

impl FmuRoad {
    /// Instantiates the FMU as `instance` and initializes it at time 0.
    pub fn start(
        fmu: Fmu,
        binding: RoadBinding,
        instance: &str,
        logging: bool,
    ) -> Result<FmuRoad, StartError> {
        let mut slave = Slave::instantiate(fmu, instance, logging)?;
        slave
            .enter_initialization(0.0)
            .map_err(StartError::Initialize)?;
        slave
            .exit_initialization()
            .map_err(StartError::Initialize)?;
        Ok(FmuRoad {
            slave,
            binding,
            t_ns: 0,
        })
    }

    /// The plate (u \[m\], u_dot \[m/s\]) at `t_ns`: the FMU stepped there in
    /// one communication step from where it is (none when it is there).
    /// `step` names the sample in errors.
    pub fn plate_at(&mut self, step: u64, t_ns: u64) -> Result<(f64, f64), ControlError> {
        if t_ns < self.t_ns {
            return Err(ControlError::Backwards {
                step,
                t_ns,
                fmu_t_ns: self.t_ns,
            });
        }
        if let Some(r) = self.binding.time_input {
            self.slave
                .set_reals(&[r], &[t_ns as f64 / 1e9])
                .map_err(|source| ControlError::Inputs { step, source })?;
        }
        if t_ns > self.t_ns {
            let h_ns = t_ns - self.t_ns;
            self.slave
                .do_step(self.t_ns as f64 / 1e9, h_ns as f64 / 1e9)
                .map_err(|source| ControlError::Step { step, source })?;
            self.t_ns = t_ns;
        }
        let mut out = [0.0; 2];
        self.slave
            .get_reals(&self.binding.outputs, &mut out)
            .map_err(|source| ControlError::Output { step, source })?;
        for (what, value) in [("u_m", out[0]), ("u_dot_m_s", out[1])] {
            if !value.is_finite() {
                return Err(ControlError::NonFinite { step, what, value });
            }
        }
        Ok((out[0], out[1]))
    }

    /// Terminates the FMU (it is freed when dropped).
    pub fn finish(mut self) -> Result<(), CallError> {
        self.slave.terminate()
    }
}
