//! `qrm bench loop --via zenoh`: the control loop with the plant on one
//! "host" and the controller on another (two iceoryx2 domains that share
//! nothing, each with its own `qrm link`, Zenoh over loopback), beside a raw
//! Zenoh publish-subscribe ping-pong of the same payload sizes over the same
//! loopback, publishers declared as the link's carrier declares its own
//! (reliable, remote destinations only).

pub mod bench;
pub mod hosts;
pub mod link_loop;
pub mod raw;
pub mod session;
