//! `qrm monitor --foxglove [ADDR]`: the plant's samples and stats served
//! over the Foxglove WebSocket protocol (the Foxglove SDK's server), for
//! Foxglove, Lichtblick or any client of `@foxglove/ws-protocol`.
//!
//! A separate process, like the text monitor: it subscribes to `sensors`
//! (buffer 1: the newest sample) and `stats`, and reads the newest sample
//! `state_hz` times a second (decimation: the plant publishes every step,
//! the viewer gets what it can plot). The plant never waits for it, nor for
//! a viewer: the SDK drops a slow client's backlog.

mod listeners;
mod said;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::{
    Context as FoxContext, FoxgloveError, PartialMetadata, RawChannel, Schema, WebSocketServer,
};
use qrm_protocol::ports::{ClientPorts, ServiceError, StatsPort};
use qrm_protocol::wire::{sensor_flags, LatencySnapshot, SensorSample};

use crate::channels::{
    latency_message, latency_schema, messages, schema, Row, LATENCY_TOPIC, STEP_TOPICS,
};
pub use listeners::state_hz_allowed;
use listeners::{log_sdk_warnings, StateRate, Viewers};

/// What the live view serves, and where.
#[derive(Debug, Clone)]
pub struct LiveView<'a> {
    /// The plant's instance.
    pub instance: &'a str,
    /// The address the WebSocket server listens on.
    pub addr: SocketAddr,
    /// Samples per second sent to the viewers at the start \[Hz\] (a viewer
    /// may change it).
    pub state_hz: f64,
    /// Longest wait for the plant to appear, and for a new sample.
    pub timeout: Duration,
}

/// Why the live view did not serve.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The state rate is outside what the view serves ([`state_hz_allowed`]).
    #[error("a state rate of {0} Hz is not allowed: must be in [0.01, 10000] Hz")]
    StateRate(f64),
    /// The plant's services could not be opened.
    #[error("cannot watch the plant: {0}")]
    Watch(#[source] ServiceError),
    /// A channel could not be made.
    #[error("{0}")]
    Channel(#[source] FoxgloveError),
    /// The server could not listen on its address.
    #[error("cannot serve on {addr}: {reason}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// What the SDK said.
        reason: FoxgloveError,
    },
}

fn now_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Nice 19 for this thread and every thread made after it (the SDK's
/// runtime): on a machine whose cores the plant and its controller need, a
/// viewer's plot may lag, the loop may not.
pub(crate) fn lowest_priority() {
    // SAFETY: setpriority on the calling thread (who = 0); no memory involved.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) } != 0 {
        eprintln!(
            "qrm monitor: could not lower its priority: {}",
            std::io::Error::last_os_error()
        );
    }
}

/// The live view's channels.
struct Channels {
    steps: Vec<Arc<RawChannel>>,
    latency: Arc<RawChannel>,
}

impl Channels {
    fn new(ctx: &Arc<FoxContext>) -> Result<Channels, FoxgloveError> {
        let channel = |topic: &str, name: &str, data: Vec<u8>| {
            ctx.channel_builder(topic)
                .message_encoding("json")
                .schema(Schema::new(name, "jsonschema", data))
                .build_raw()
        };
        Ok(Channels {
            steps: STEP_TOPICS
                .iter()
                .map(|t| channel(t.topic, t.schema_name, schema(t)))
                .collect::<Result<_, _>>()?,
            latency: channel(LATENCY_TOPIC, "qrm.Latency", latency_schema())?,
        })
    }

    /// A sample on the per-step channels someone subscribed to.
    fn sample(&self, s: &SensorSample) {
        let meta = PartialMetadata {
            log_time: Some(now_unix_ns()),
        };
        for (ch, data) in self.steps.iter().zip(messages(&Row::of_sample(s))) {
            if ch.has_sinks() {
                ch.log_with_meta(&data, meta);
            }
        }
    }

    /// A stats snapshot on the latency channel, if someone subscribed.
    fn stats(&self, snap: &LatencySnapshot) {
        if !self.latency.has_sinks() {
            return;
        }
        let data = latency_message(
            snap.step,
            snap.sim_time_ns,
            &[
                ("rate_hz", snap.rate_hz),
                ("overruns", snap.overruns as f64),
                ("skipped", snap.skipped as f64),
                ("faults", snap.faults as f64),
            ],
            &snap.histograms,
        );
        let meta = PartialMetadata {
            log_time: Some(now_unix_ns()),
        };
        self.latency.log_with_meta(&data, meta);
    }
}

/// Says on standard error that an address off this machine is served.
fn warn_if_exposed(addr: &SocketAddr) {
    if addr.ip().is_loopback() {
        return;
    }
    eprintln!(
        "qrm monitor: warning: serving on {}{}: any host that reaches this machine can watch \
         the plant (the Foxglove protocol has no authentication); 127.0.0.1 keeps it to this \
         machine",
        addr.ip(),
        if addr.ip().is_unspecified() {
            " (every interface)"
        } else {
            ""
        }
    );
}

/// Serves instance `v.instance` on `v.addr` until the plant's last sample,
/// `v.timeout` without a new one, or `stop`.
pub fn serve(v: &LiveView<'_>, stop: &AtomicBool) -> Result<(), ServeError> {
    if !state_hz_allowed(v.state_hz) {
        return Err(ServeError::StateRate(v.state_hz));
    }
    warn_if_exposed(&v.addr);
    log_sdk_warnings();
    lowest_priority();
    let node = format!("qrm-foxglove-{}", std::process::id());
    let (ports, stats) = qrm_protocol::ports::open_waiting(v.timeout, || {
        ClientPorts::open(v.instance, &node, false)
            .and_then(|p| StatsPort::open(v.instance, &format!("{node}-stats")).map(|s| (p, s)))
    })
    .map_err(ServeError::Watch)?;
    let ctx = FoxContext::new();
    let channels = Channels::new(&ctx).map_err(ServeError::Channel)?;
    let rate = Arc::new(AtomicU64::new(v.state_hz.to_bits()));
    let server = WebSocketServer::new()
        .name(format!("qrm-hil {}", v.instance))
        .bind(v.addr.ip().to_string(), v.addr.port())
        .context(&ctx)
        .listener(Arc::new(Viewers))
        .capabilities([foxglove::websocket::Capability::Parameters])
        .parameter_handler(Arc::new(StateRate(rate.clone())))
        .start_blocking()
        .map_err(|reason| ServeError::Bind {
            addr: v.addr,
            reason,
        })?;
    eprintln!(
        "qrm monitor: serving instance `{}` over the Foxglove WebSocket protocol on ws://{}:{} (state {} Hz)",
        v.instance,
        v.addr.ip(),
        server.port(),
        v.state_hz
    );
    forward(&ports, &stats, &channels, &rate, v.timeout, stop);
    // Viewers get the last messages before the server closes.
    std::thread::sleep(Duration::from_millis(200));
    let _ = server.stop();
    Ok(())
}

/// Sends the newest sample at the viewers' rate and every new stats
/// snapshot, until the plant's last sample, `timeout` without a new one,
/// or `stop`.
fn forward(
    ports: &ClientPorts,
    stats: &StatsPort,
    channels: &Channels,
    rate: &AtomicU64,
    timeout: Duration,
    stop: &AtomicBool,
) {
    let period = || Duration::from_secs_f64(1.0 / f64::from_bits(rate.load(Ordering::Relaxed)));
    let (mut last_step, mut last_stats) = (None, 0u64);
    let mut sent = 0u64;
    let mut idle_since = Instant::now();
    loop {
        let mut newest = None;
        while let Ok(Some(s)) = ports.sensors.receive() {
            newest = Some(*s.payload());
        }
        if let Some(s) =
            newest.filter(|s| Some(s.step) != last_step || s.flags & sensor_flags::FINAL != 0)
        {
            idle_since = Instant::now();
            last_step = Some(s.step);
            channels.sample(&s);
            sent += 1;
            if s.flags & sensor_flags::FINAL != 0 {
                eprintln!(
                    "qrm monitor: the plant's last sample (step {}); {sent} samples served",
                    s.step
                );
                return;
            }
        }
        while let Ok(Some(snap)) = stats.stats.receive() {
            let snap = *snap.payload();
            if snap.publish_time_ns != last_stats {
                last_stats = snap.publish_time_ns;
                channels.stats(&snap);
            }
        }
        if stop.load(Ordering::Relaxed) {
            return;
        }
        if idle_since.elapsed() > timeout {
            eprintln!(
                "qrm monitor: no new sample for {:?}: the plant is gone",
                timeout
            );
            return;
        }
        std::thread::sleep(period());
    }
}
