//! The skyhook damper as a controller FMU (docs/model.md §11): the torque
//! `qrm_plant::Controller::Skyhook` computes, from the same expression, so
//! a plant driven by this FMU matches the internal skyhook bit for bit. With
//! faults on, the same controller fails on purpose at a chosen step (to test
//! a host's handling of a failing FMU).

use qrm_plant::{Controller, Params, State};

use crate::model::{CoSimModel, ModelError, Restorer, Saver};
use crate::variable::{Causality, Kind, Variability, Variable};

/// Value references.
pub mod vr {
    /// Simulation time.
    pub const TIME: u32 = 0;
    /// Skyhook damping.
    pub const C_SKY_N_S_M: u32 = 1;
    /// Torque limit (0: none).
    pub const MAX_TORQUE_NM: u32 = 2;
    /// Joint B to wheel centre.
    pub const A_M: u32 = 3;
    /// Which fault to inject.
    pub const FAULT: u32 = 4;
    /// The doStep call (from 0) the fault happens at.
    pub const FAULT_AT_STEP: u32 = 5;
    /// Chassis velocity.
    pub const Z_DOT_M_S: u32 = 10;
    /// Trailing-arm angle.
    pub const BETA_RAD: u32 = 11;
    /// The torque.
    pub const T_A_NM: u32 = 20;
}

/// A fault the fault-injection controller can be told to make.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// None: a plain skyhook.
    None,
    /// doStep returns Error.
    Error,
    /// doStep returns Discard.
    Discard,
    /// doStep never returns.
    Hang,
    /// doStep aborts the process.
    Abort,
}

impl Fault {
    /// The faults by their code in the `fault` parameter.
    pub const ALL: [Fault; 5] = [
        Fault::None,
        Fault::Error,
        Fault::Discard,
        Fault::Hang,
        Fault::Abort,
    ];
}

/// The start values of a skyhook FMU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkyhookSpec {
    /// Skyhook damping \[N s/m\].
    pub c_sky_n_s_m: f64,
    /// Torque limit \[N m\]; 0: none.
    pub max_torque_nm: f64,
    /// Joint B to wheel centre \[m\] (the rover's `a_m`).
    pub a_m: f64,
    /// With the fault parameters (the fault-injection controller).
    pub faults: bool,
}

fn integer(name: &'static str, vr: u32, max: i32, doc: &str) -> Variable {
    Variable {
        name,
        vr,
        causality: Causality::Parameter,
        variability: Variability::Fixed,
        kind: Kind::Integer {
            start: Some(0),
            min: Some(0),
            max: Some(max),
        },
        description: doc.into(),
        feedthrough: Vec::new(),
    }
}

/// The gains' parameters, and the fault parameters when asked for.
fn parameters(spec: &SkyhookSpec) -> Vec<Variable> {
    let mut v = vec![
        Variable::real(
            "c_sky_n_s_m",
            vr::C_SKY_N_S_M,
            Causality::Parameter,
            Some("N.s/m"),
            "skyhook damping",
        )
        .start(spec.c_sky_n_s_m)
        .range(0.0, qrm_plant::control::MAX_C_SKY_N_S_M),
        Variable::real(
            "max_torque_nm",
            vr::MAX_TORQUE_NM,
            Causality::Parameter,
            Some("N.m"),
            "torque limit; 0: none",
        )
        .start(spec.max_torque_nm)
        .range(0.0, qrm_plant::control::MAX_TORQUE_NM),
        Variable::real(
            "a_m",
            vr::A_M,
            Causality::Parameter,
            Some("m"),
            "joint B to wheel centre (the rover's a_m)",
        )
        .start(spec.a_m)
        .range(1e-3, 10.0),
    ];
    if spec.faults {
        v.push(integer(
            "fault",
            vr::FAULT,
            4,
            "the fault at fault_at_step: 0 none, 1 Error, 2 Discard, 3 hang, 4 abort",
        ));
        v.push(integer(
            "fault_at_step",
            vr::FAULT_AT_STEP,
            i32::MAX,
            "the fault happens in the doStep after this many successful ones (a retry meets it again)",
        ));
    }
    v
}

/// The skyhook FMU's variables, in the XML's order.
pub fn variables(spec: &SkyhookSpec) -> Vec<Variable> {
    let mut v = vec![Variable::real(
        "time",
        vr::TIME,
        Causality::Independent,
        Some("s"),
        "simulation time",
    )];
    v.extend(parameters(spec));
    v.push(
        Variable::real(
            "z_dot_m_s",
            vr::Z_DOT_M_S,
            Causality::Input,
            Some("m/s"),
            "chassis velocity",
        )
        .start(0.0),
    );
    v.push(
        Variable::real(
            "beta_rad",
            vr::BETA_RAD,
            Causality::Input,
            Some("rad"),
            "trailing-arm angle",
        )
        .start(0.0),
    );
    v.push(
        Variable::real(
            "t_a_nm",
            vr::T_A_NM,
            Causality::Output,
            Some("N.m"),
            "active torque on the arm: c_sky z_dot a cos(beta), limited",
        )
        .feeds_through(&[vr::Z_DOT_M_S, vr::BETA_RAD]),
    );
    v
}

/// The skyhook (or fault-injection) controller FMU.
#[derive(Debug, Clone)]
pub struct SkyhookFmu {
    variables: Vec<Variable>,
    /// c_sky, max_torque, a, z_dot, beta.
    values: [f64; 5],
    fault: i32,
    fault_at_step: i32,
    steps: u64,
    time_s: f64,
    start_time_s: f64,
    initialized: bool,
}

const STATE_TAG: u64 = 0x716d_5f73_6b79_686b;

impl SkyhookFmu {
    /// An instance at its start values.
    pub fn new(spec: &SkyhookSpec) -> SkyhookFmu {
        SkyhookFmu {
            variables: variables(spec),
            values: [spec.c_sky_n_s_m, spec.max_torque_nm, spec.a_m, 0.0, 0.0],
            fault: 0,
            fault_at_step: 0,
            steps: 0,
            time_s: 0.0,
            start_time_s: 0.0,
            initialized: false,
        }
    }

    fn slot(vr: u32) -> Option<usize> {
        Some(match vr {
            vr::C_SKY_N_S_M => 0,
            vr::MAX_TORQUE_NM => 1,
            vr::A_M => 2,
            vr::Z_DOT_M_S => 3,
            vr::BETA_RAD => 4,
            _ => return None,
        })
    }

    /// The torque, by `Controller::Skyhook` itself.
    fn torque_nm(&self) -> f64 {
        let [c_sky_n_s_m, max, a_m, z_dot_m_s, beta_rad] = self.values;
        let law = Controller::Skyhook {
            c_sky_n_s_m,
            max_torque_nm: (max > 0.0).then_some(max),
        };
        let params = Params {
            a: a_m,
            ..Params::TABLE1
        };
        let x = State {
            z_dot_m_s,
            beta_rad,
            ..State::default()
        };
        law.torque_nm(&params, &x)
    }

    fn inject(&self) -> Result<(), ModelError> {
        if self.steps != self.fault_at_step as u64 {
            return Ok(());
        }
        let at = self.steps;
        match Fault::ALL
            .get(self.fault as usize)
            .copied()
            .unwrap_or(Fault::None)
        {
            Fault::None => Ok(()),
            Fault::Error => Err(ModelError::Injected(format!(
                "fault = 1: Error injected in doStep call {at}"
            ))),
            Fault::Discard => Err(ModelError::Discard(format!(
                "fault = 2: Discard injected in doStep call {at}"
            ))),
            Fault::Hang => loop {
                std::thread::sleep(std::time::Duration::from_secs(3600));
            },
            Fault::Abort => std::process::abort(),
        }
    }
}

impl CoSimModel for SkyhookFmu {
    fn variables(&self) -> &[Variable] {
        &self.variables
    }

    fn set_real(&mut self, vr: u32, value: f64) {
        if let Some(i) = Self::slot(vr) {
            self.values[i] = value;
        }
    }

    fn get_real(&mut self, vr: u32) -> f64 {
        match vr {
            vr::TIME => self.time_s,
            vr::T_A_NM => self.torque_nm(),
            _ => Self::slot(vr).map_or(f64::NAN, |i| self.values[i]),
        }
    }

    fn set_integer(&mut self, vr: u32, value: i32) {
        match vr {
            vr::FAULT => self.fault = value,
            vr::FAULT_AT_STEP => self.fault_at_step = value,
            _ => {}
        }
    }

    fn get_integer(&mut self, vr: u32) -> i32 {
        match vr {
            vr::FAULT => self.fault,
            vr::FAULT_AT_STEP => self.fault_at_step,
            _ => 0,
        }
    }

    fn initialize(&mut self, start_time_s: f64) -> Result<(), ModelError> {
        self.start_time_s = start_time_s;
        self.time_s = start_time_s;
        self.steps = 0;
        self.initialized = true;
        Ok(())
    }

    fn do_step(&mut self, h_s: f64) -> Result<(), ModelError> {
        if !(h_s.is_finite() && h_s > 0.0) {
            return Err(ModelError::Step(format!(
                "communicationStepSize = {h_s} s: it must be finite and > 0"
            )));
        }
        self.inject()?;
        self.steps += 1;
        self.time_s += h_s;
        Ok(())
    }

    fn time_s(&self) -> f64 {
        self.time_s
    }

    fn initialized(&self) -> bool {
        self.initialized
    }

    fn before_step(&self) -> Option<String> {
        let fault = Fault::ALL.get(self.fault as usize).copied()?;
        let what = match fault {
            Fault::Hang => "hanging (this doStep never returns)",
            Fault::Abort => "aborting the process",
            _ => return None,
        };
        (self.steps == self.fault_at_step as u64).then(|| {
            format!(
                "fault = {}: {what} in doStep call {}",
                self.fault, self.steps
            )
        })
    }

    fn reset(&mut self) {
        self.steps = 0;
        self.time_s = 0.0;
        self.start_time_s = 0.0;
        self.initialized = false;
    }

    fn save(&self) -> Vec<u8> {
        let mut w = Saver::default();
        w.u64(STATE_TAG);
        for v in self.values {
            w.f64(v);
        }
        w.u64(self.fault as u64)
            .u64(self.fault_at_step as u64)
            .u64(self.steps)
            .f64(self.time_s)
            .f64(self.start_time_s)
            .u64(self.initialized as u64);
        w.0
    }

    fn restore(&mut self, saved: &[u8]) -> Result<(), ModelError> {
        let mut r = Restorer::new(saved, STATE_TAG)?;
        let mut values = [0.0; 5];
        for v in &mut values {
            *v = r.f64()?;
        }
        let (fault, at, steps) = (r.u64()? as i32, r.u64()? as i32, r.u64()?);
        let (time_s, start_time_s, initialized) = (r.f64()?, r.f64()?, r.u64()? == 1);
        r.done()?;
        let bad = |what: &str| {
            Err(ModelError::State(format!(
                "the saved state's {what} is out of range"
            )))
        };
        for (v, var) in values.iter().zip(["c_sky_n_s_m", "max_torque_nm", "a_m"]) {
            let checked = self
                .variables
                .iter()
                .find(|x| x.name == var)
                .map(|x| x.check_real(*v));
            if let Some(Err(e)) = checked {
                return Err(ModelError::State(e));
            }
        }
        if !values[3..].iter().all(|v| v.is_finite()) {
            return bad("inputs");
        }
        if !(0..=4).contains(&fault) || at < 0 {
            return bad("fault");
        }
        if !(time_s.is_finite() && start_time_s.is_finite()) || steps > 1 << 53 {
            return bad("time");
        }
        *self = SkyhookFmu {
            variables: std::mem::take(&mut self.variables),
            values,
            fault,
            fault_at_step: at,
            steps,
            time_s,
            start_time_s,
            initialized,
        };
        Ok(())
    }
}
