//! Raw ping-pongs between two processes, the loop's baselines: a ping of a
//! sensor sample's size, answered by a pong of a damper command's, over
//! iceoryx2 (`iox`), UDP loopback or a Unix datagram socket (`socket`).
//! The echo side is another `qrm` process (`qrm bench serve`, `echo`).

pub mod echo;
pub mod error;
pub mod iox;
pub mod socket;

pub use error::{PingError, ServeError};

/// Ping: a sensor sample's size, as in the loop.
pub const PING: usize = std::mem::size_of::<qrm_protocol::wire::SensorSample>();
/// Pong: a damper command's size, as in the loop.
pub const PONG: usize = std::mem::size_of::<qrm_protocol::wire::DamperCommand>();
