//! What can go wrong in a raw ping-pong, on either side.

use qrm_protocol::ports::ServiceError;

/// Why a raw ping-pong (the pinging side) failed.
#[derive(Debug, thiserror::Error)]
pub enum PingError {
    /// The iceoryx2 node could not be made.
    #[error("{0}")]
    Node(#[from] ServiceError),
    /// iceoryx2 refused a service, a port, a send or a receive (its words).
    #[error("{0}")]
    Port(String),
    /// A socket could not be bound, connected, sent on or read.
    #[error("{0}")]
    Socket(#[from] std::io::Error),
    /// The echo side could not be started or did not say it was ready.
    #[error("{0}")]
    Echo(#[from] super::echo::EchoError),
    /// The Zenoh session or one of its ports failed (its words).
    #[cfg(feature = "zenoh")]
    #[error("{0}")]
    Zenoh(String),
}

/// Why the echo side of a raw ping-pong failed.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The iceoryx2 node could not be made.
    #[error("{0}")]
    Node(#[from] ServiceError),
    /// iceoryx2 refused a service, a port, a send or a receive (its words).
    #[error("{0}")]
    Port(String),
    /// A socket could not be bound, sent on or read.
    #[error("{0}")]
    Socket(#[from] std::io::Error),
    /// The Zenoh session or one of its ports failed (its words).
    #[cfg(feature = "zenoh")]
    #[error("{0}")]
    Zenoh(String),
}
