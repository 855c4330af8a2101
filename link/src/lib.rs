//! `qrm link`: one instance's services across hosts, over Zenoh, through
//! iceoryx2's own link tunnel (`iceoryx2-link`, `iceoryx2-link-tunnel`,
//! `iceoryx2-integrations-zenoh-link-carrier`).
//!
//! The tunnel relays the publish-subscribe services byte for byte and
//! discovers them on both sides; this crate only drives it, so that a
//! sample or a command crosses as soon as it exists rather than at the
//! tunnel's 100 ms poll:
//! - Zenoh arrivals wake the link (the carrier rings the link's own wake
//!   event: the tunnel's reactive mode);
//! - on the plant's host, the plant's `tick`, rung after every sample, wakes
//!   it too (module `ticks`);
//! - a client's commands, and a lockstep plant's next sample, raise no event:
//!   after the link brings in what they answer, it polls for them (yielding
//!   each turn: what answers may share its core) until they come or `--answer-window-us`
//!   (module `watch`); in lockstep, after it sends anything to the other
//!   host, it polls its wake for the answer rather than sleep on it, for as
//!   long (a wake-up costs more than the poll, within a round trip);
//! - a lockstep sample brought in whose answer is late (a client slow to
//!   start or descheduled past the window): the link looks again every
//!   millisecond rather than wait for the plant's repeat 20 ms later;
//! - `tick` is not relayed but rung on a client's host after each sample the
//!   link brings in (a relayed tick could overtake its sample);
//! - Zenoh's own threads: one receive worker, to which the acceptor and the
//!   network tasks are handed over, unless `ZENOH_RUNTIME` says otherwise
//!   ([`lean_zenoh_runtime`]): each thread a message crosses is a wake-up.
//!
//! Before anything is mirrored the link makes the instance's services here
//! with the plant's own settings: the tunnel would make its mirrors with
//! iceoryx2's defaults. Discovery (which services exist on either side)
//! runs every 50 ms while they settle, every second once they are bridged,
//! and at once when a port on them comes or goes here (module `pace`): a
//! discovery takes milliseconds, during which nothing crosses.

#[cfg(feature = "zenoh")]
mod config;
#[cfg(feature = "zenoh")]
mod endpoint;
#[cfg(feature = "zenoh")]
mod pace;
#[cfg(feature = "zenoh")]
mod run;
#[cfg(feature = "zenoh")]
mod status;
#[cfg(feature = "zenoh")]
mod ticks;
#[cfg(feature = "zenoh")]
mod watch;

#[cfg(feature = "zenoh")]
pub use config::{zenoh_config, zenoh_reason, ConfigPart, ZenohConfigError};
#[cfg(feature = "zenoh")]
pub use run::{run, LinkError, LinkOptions, LinkReport};

/// Zenoh's runtime for one peer and small messages: one receive worker, and
/// the acceptor and network tasks handed over to it.
///
/// Zenoh's default (two receive workers, an acceptor and a network runtime
/// of their own) passes each message through more threads, each a wake-up:
/// the raw Zenoh round trip of `qrm bench loop --via zenoh`, and the loop
/// across the link, are the longer for it.
pub const LEAN_ZENOH_RUNTIME: &str =
    "(rx: (worker_threads: 1), acc: (handover: rx), net: (handover: rx))";

/// Sets `ZENOH_RUNTIME` to [`LEAN_ZENOH_RUNTIME`] unless the user set it.
/// Zenoh reads it once, when its first runtime starts: call this before any
/// thread exists (the processes this one starts inherit it).
pub fn lean_zenoh_runtime() {
    if cfg!(feature = "zenoh") && std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", LEAN_ZENOH_RUNTIME);
    }
}
