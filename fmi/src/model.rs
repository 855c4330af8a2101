//! What every qrm-hil FMU model does, whatever the FMI version: the ABI
//! (crate `qrm-fmu`) keeps the FMI state machine, checks each value against
//! the variable table, and calls these methods with values already checked.

use crate::variable::Variable;

/// Why a model refused a call; the ABI logs it and returns `Error`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The parameters or the start inputs do not make a plant that can run
    /// (no equilibrium, a step the integrator cannot take).
    #[error("ModelError::Setup: {0}")]
    Setup(String),
    /// A communication step that is no whole number of internal steps, or
    /// one from another time than the FMU's.
    #[error("ModelError::Step: {0}")]
    Step(String),
    /// The run went where the model is no longer valid (a non-finite state).
    #[error("ModelError::Diverged: {0}")]
    Diverged(String),
    /// A step the model declines, the instance staying usable (FMI `Discard`).
    #[error("ModelError::Discard: {0}")]
    Discard(String),
    /// A fault the model was asked to inject (the fault-injection controller).
    #[error("ModelError::Injected: {0}")]
    Injected(String),
    /// A saved state that is not this model's.
    #[error("ModelError::State: {0}")]
    State(String),
}

/// A co-simulation model behind the FMI functions.
pub trait CoSimModel: Send {
    /// The variables, the same table the XML was written from.
    fn variables(&self) -> &[Variable];

    /// Sets a real variable (a parameter before initialization ends, an input any time).
    fn set_real(&mut self, vr: u32, value: f64);

    /// A real variable's value now.
    fn get_real(&mut self, vr: u32) -> f64;

    /// Sets an integer variable.
    fn set_integer(&mut self, _vr: u32, _value: i32) {}

    /// An integer variable's value now.
    fn get_integer(&mut self, _vr: u32) -> i32 {
        0
    }

    /// A boolean variable's value now.
    fn get_boolean(&mut self, _vr: u32) -> bool {
        false
    }

    /// Whether the outputs can be read before initialization ends, and why
    /// not (parameters without a start state).
    fn outputs_ready(&mut self) -> Result<(), ModelError> {
        Ok(())
    }

    /// Initialized: stepping (after a saved state is set back too).
    fn initialized(&self) -> bool;

    /// Ends initialization: builds the running model from the parameters and
    /// the inputs as set, at `start_time_s`.
    fn initialize(&mut self, start_time_s: f64) -> Result<(), ModelError>;

    /// What the model wants said before its next doStep (the fault FMU
    /// announces a hang or an abort, which leave no time to log after).
    fn before_step(&self) -> Option<String> {
        None
    }

    /// Advances from the model's time by `h_s`.
    fn do_step(&mut self, h_s: f64) -> Result<(), ModelError>;

    /// The model's time \[s\].
    fn time_s(&self) -> f64;

    /// Back to the state right after instantiation (every start value again).
    fn reset(&mut self);

    /// The whole state (parameters, inputs, integration state, time), to be
    /// set back with [`CoSimModel::restore`]; also the serialized FMU state.
    fn save(&self) -> Vec<u8>;

    /// Sets the model back to a state [`CoSimModel::save`] made.
    fn restore(&mut self, saved: &[u8]) -> Result<(), ModelError>;
}

/// A little-endian byte writer for [`CoSimModel::save`].
#[derive(Debug, Default)]
pub struct Saver(pub Vec<u8>);

impl Saver {
    /// Appends a float.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// Appends an integer.
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
}

/// The reader of what a [`Saver`] wrote.
#[derive(Debug)]
pub struct Restorer<'a> {
    bytes: &'a [u8],
}

impl<'a> Restorer<'a> {
    /// Reads `bytes`, which must start with `tag` (the model's own mark).
    pub fn new(bytes: &'a [u8], tag: u64) -> Result<Self, ModelError> {
        let mut r = Restorer { bytes };
        match r.u64() {
            Ok(t) if t == tag => Ok(r),
            _ => Err(ModelError::State(
                "the saved state is not one of this model's".into(),
            )),
        }
    }

    /// The next integer.
    pub fn u64(&mut self) -> Result<u64, ModelError> {
        let Some((head, rest)) = self.bytes.split_first_chunk::<8>() else {
            return Err(ModelError::State("the saved state is cut short".into()));
        };
        self.bytes = rest;
        Ok(u64::from_le_bytes(*head))
    }

    /// The next float.
    pub fn f64(&mut self) -> Result<f64, ModelError> {
        self.u64().map(f64::from_bits)
    }

    /// Every byte read, none left over.
    pub fn done(&self) -> Result<(), ModelError> {
        if self.bytes.is_empty() {
            Ok(())
        } else {
            Err(ModelError::State(
                "the saved state is longer than this model's".into(),
            ))
        }
    }
}
