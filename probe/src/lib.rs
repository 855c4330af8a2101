//! qrm-probe: the machinery of `qrm bench`. Raw ping-pongs between two
//! processes over iceoryx2, UDP loopback and a Unix datagram socket
//! (`raw`), paced as the loop is (`pace`), summarized as percentiles
//! (`summary`); the full control loop against a child `qrm plant`
//! (`child`, `full_loop`, `loop_bench`); wake-up jitter (`jitter`); a
//! client flooding a plant's `params` service (`flood`); lockstep
//! throughput against the Rust and Python controllers (`throughput`); and,
//! with the `zenoh` feature, the loop across two iceoryx2 domains linked by
//! Zenoh (`via_zenoh`). Each bench gives its figures as JSON and as a
//! text `report`.
//!
//! The benches start other `qrm` processes (the plant, controllers, the
//! echo side of a ping-pong): the caller passes the path of the `qrm`
//! binary to run.

pub mod child;
pub mod flood;
pub mod full_loop;
pub mod jitter;
pub mod loop_bench;
pub mod machine;
pub mod pace;
pub mod raw;
pub mod report;
pub mod scenario;
pub mod summary;
pub mod throughput;
#[cfg(feature = "zenoh")]
pub mod via_zenoh;
