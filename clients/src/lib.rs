//! qrm-clients: the controller side of qrm-hil. [`PlantClient`] connects to a
//! plant instance, waits for samples (busy-poll, `tick` event, or sleep-then-poll)
//! and sends commands answering them; [`Tuner`] changes a running plant's
//! parameters; [`loops`] are the shipped controller and rig processes.

pub mod client;
pub mod loops;
pub mod tuner;
#[cfg(test)]
mod twins;

pub use client::{is_final, is_lockstep, state_of, ClientError, PlantClient, SampleWait};
pub use tuner::{TuneError, Tuner};
