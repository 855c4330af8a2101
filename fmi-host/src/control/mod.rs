//! An FMU as the plant's damper controller (`qrm control fmu`): which FMU
//! variable each sample field feeds ([`Binding`], from a [`MapFile`] or by
//! name), and the instance that turns each sample into a torque
//! ([`FmuController`]).

mod binding;
mod controller;
mod fields;
mod map;

pub use binding::{Binding, Feed, MapError};
pub use controller::{ControlError, FmuController, StartError};
pub use fields::{field, SampleField, FIELDS};
pub use map::{InputMap, MapFile, MapFileError, OutputMap, DEFAULT_OUTPUT};
