//! An FMU as one of the plant's clients. The damper controller (`qrm
//! control fmu`): which FMU variable each sample field feeds ([`Binding`],
//! from a [`MapFile`] or by name), and the instance that turns each sample
//! into a torque ([`FmuController`]). The rig's road (`qrm rig fmu`):
//! [`RoadBinding`], [`FmuRoad`].

mod binding;
mod controller;
mod fields;
mod map;
mod road;

pub use binding::{Binding, Feed, MapError};
pub use controller::{ControlError, FmuController, StartError};
pub use fields::{field, SampleField, FIELDS};
pub use map::{InputMap, MapFile, MapFileError, OutputMap, DEFAULT_OUTPUT};
pub use road::{FmuRoad, RoadBinding};
