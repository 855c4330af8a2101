//! `qrm monitor --foxglove [ADDR]`: the plant's samples and stats served
//! over the Foxglove WebSocket protocol (the Foxglove SDK's server), for
//! Foxglove, Lichtblick or any client of `@foxglove/ws-protocol`.
//!
//! A separate process, like the text monitor: it subscribes to `sensors`
//! (buffer 1: the newest sample) and `stats`, and reads the newest sample
//! `--state-hz` times a second (decimation: the plant publishes every step,
//! the viewer gets what it can plot). The plant never waits for it, nor for
//! a viewer: the SDK drops a slow client's backlog.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context as FoxContext, PartialMetadata, RawChannel, Schema, WebSocketServer};
use qrm_bridge::ports::{ClientPorts, StatsPort};
use qrm_bridge::wire::sensor_flags;
use qrm_plant::error::show_number;

use super::args::MonitorArgs;
use super::channels::{
    latency_message, latency_schema, messages, schema, Row, LATENCY_TOPIC, STEP_TOPICS,
};

/// Lines of one kind said on standard error in one window; the rest are
/// counted and said as one line when the window is over: a viewer that
/// subscribes to a channel 10 000 times, or 300 that connect and vanish,
/// cannot flood the monitor's log.
const LINES_PER_WINDOW: u32 = 20;

/// The window of [`LINES_PER_WINDOW`].
const LINE_WINDOW: Duration = Duration::from_secs(10);

/// A rate-limited kind of line on standard error.
struct Said {
    kind: &'static str,
    window: std::sync::Mutex<Window>,
}

/// One window of a [`Said`]: when it began, lines shown and not shown.
struct Window {
    start: Option<std::time::Instant>,
    shown: u32,
    hidden: u64,
}

impl Said {
    const fn new(kind: &'static str) -> Said {
        Said {
            kind,
            window: std::sync::Mutex::new(Window {
                start: None,
                shown: 0,
                hidden: 0,
            }),
        }
    }

    fn say(&self, line: impl FnOnce() -> String) {
        let mut w = self.window.lock().unwrap_or_else(|e| e.into_inner());
        let (hidden_before, show) = w.admit(std::time::Instant::now());
        if let Some(n) = hidden_before {
            eprintln!(
                "qrm monitor: {n} more {} lines in the last {} s, not shown",
                self.kind,
                LINE_WINDOW.as_secs()
            );
        }
        if show {
            eprintln!("qrm monitor: {}", line());
        }
    }
}

impl Window {
    /// One more line at `now`: the lines the window that ended hid (to say
    /// once), and whether this one is shown.
    fn admit(&mut self, now: std::time::Instant) -> (Option<u64>, bool) {
        let mut hidden_before = None;
        if self
            .start
            .is_none_or(|t| now.duration_since(t) >= LINE_WINDOW)
        {
            hidden_before = (self.hidden > 0).then_some(self.hidden);
            *self = Window {
                start: Some(now),
                shown: 0,
                hidden: 0,
            };
        }
        if self.shown < LINES_PER_WINDOW {
            self.shown += 1;
            (hidden_before, true)
        } else {
            self.hidden += 1;
            (hidden_before, false)
        }
    }
}

static CONNECTIONS: Said = Said::new("viewer connection");
static SUBSCRIPTIONS: Said = Said::new("subscription");
static PARAMETERS: Said = Said::new("state_hz");
static SDK: Said = Said::new("foxglove server");

/// Says on standard error what the viewers do.
struct Viewers;

impl ServerListener for Viewers {
    fn on_client_connect(&self) {
        CONNECTIONS.say(|| "a viewer connected".into());
    }
    fn on_client_disconnect(&self) {
        CONNECTIONS.say(|| "a viewer disconnected".into());
    }
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        SUBSCRIPTIONS.say(|| format!("viewer {} subscribed to {}", client.id(), channel.topic()));
    }
}

/// A state rate the monitor serves, from the flag or a viewer: at least one
/// sample per 100 s (slower ones would overflow the period's `Duration`; a
/// viewer's 1e-300 crashed the monitor), at most 10 kHz.
fn state_hz_allowed(v: f64) -> bool {
    v.is_finite() && (0.01..=10_000.0).contains(&v)
}

/// The viewer sets the state rate (Foxglove's Parameters panel:
/// `state_hz`, in \[0.01, 10000\] Hz); a refused value leaves it as it was.
struct StateRate(Arc<std::sync::atomic::AtomicU64>);

impl StateRate {
    fn now(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
    fn param(&self) -> foxglove::remote_common::Parameter {
        foxglove::remote_common::Parameter::float64("state_hz", self.now())
    }
}

impl foxglove::remote_common::ParameterHandler for StateRate {
    fn get(
        &self,
        _client: foxglove::remote_common::AnyClient,
        _names: Vec<String>,
        _request_id: Option<String>,
        responder: foxglove::remote_common::GetParametersResponder,
    ) {
        responder.respond(vec![self.param()]);
    }
    fn set(
        &self,
        client: foxglove::remote_common::AnyClient,
        parameters: Vec<foxglove::remote_common::Parameter>,
        _request_id: Option<String>,
        responder: foxglove::remote_common::SetParametersResponder,
    ) {
        use foxglove::remote_common::ParameterValue;
        for p in parameters.iter().filter(|p| p.name == "state_hz") {
            let v = match p.value {
                Some(ParameterValue::Float64(v)) => v,
                Some(ParameterValue::Integer(i)) => i as f64,
                _ => f64::NAN,
            };
            if state_hz_allowed(v) {
                self.0.store(v.to_bits(), Ordering::Relaxed);
                PARAMETERS.say(|| format!("a viewer set state_hz = {v}"));
            } else {
                let why = format!(
                    "state_hz = {:?} refused: must be in [0.01, 10000] Hz; it stays {}",
                    p.value,
                    self.now()
                );
                // The viewer is told too (a status message), not only the log.
                client.send_warning(format!("qrm monitor: {why}"));
                PARAMETERS.say(|| format!("a viewer asked for {why}"));
            }
        }
        responder.respond(vec![self.param()]);
    }
}

/// The SDK's own warnings (a client that sends garbage, one that cannot
/// keep up) on standard error, naming the monitor.
struct StderrLog;

impl log::Log for StderrLog {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::Level::Warn
    }
    fn log(&self, r: &log::Record) {
        if self.enabled(r.metadata()) {
            SDK.say(|| format!("foxglove server: {}", r.args()));
        }
    }
    fn flush(&self) {}
}

static LOGGER: StderrLog = StderrLog;

fn now_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Nice 19 for this thread and every thread made after it (the SDK's
/// runtime): on a machine whose cores the plant and its controller need, a
/// viewer's plot may lag, the loop may not.
fn lowest_priority() {
    // SAFETY: setpriority on the calling thread (who = 0); no memory involved.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) } != 0 {
        eprintln!(
            "qrm monitor: could not lower its priority: {}",
            std::io::Error::last_os_error()
        );
    }
}

/// Serves instance `a.instance` on `addr` until the plant's last sample.
pub fn serve(a: &MonitorArgs, addr: &str) -> Result<()> {
    let addr: SocketAddr = addr.parse().with_context(|| {
        format!("--foxglove `{addr}`: an address HOST:PORT, e.g. 127.0.0.1:8765")
    })?;
    if !state_hz_allowed(a.state_hz) {
        bail!(
            "--state-hz = {} is not allowed: must be in [0.01, 10000] Hz",
            show_number(a.state_hz)
        );
    }
    if !addr.ip().is_loopback() {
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
    let _ = log::set_logger(&LOGGER).map(|_| log::set_max_level(log::LevelFilter::Warn));
    lowest_priority();
    let node = format!("qrm-foxglove-{}", std::process::id());
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let (ports, stats) = qrm_bridge::ports::open_waiting(timeout, || {
        ClientPorts::open(&a.instance, &node, false)
            .and_then(|p| StatsPort::open(&a.instance, &format!("{node}-stats")).map(|s| (p, s)))
    })
    .context("cannot watch the plant")?;
    let ctx = FoxContext::new();
    let channel = |topic: &str, name: &str, data: Vec<u8>| -> Result<Arc<RawChannel>> {
        Ok(ctx
            .channel_builder(topic)
            .message_encoding("json")
            .schema(Schema::new(name, "jsonschema", data))
            .build_raw()?)
    };
    let step_channels: Vec<Arc<RawChannel>> = STEP_TOPICS
        .iter()
        .map(|t| channel(t.topic, t.schema_name, schema(t)))
        .collect::<Result<_>>()?;
    let latency = channel(LATENCY_TOPIC, "qrm.Latency", latency_schema())?;
    let rate = Arc::new(std::sync::atomic::AtomicU64::new(a.state_hz.to_bits()));
    let server = WebSocketServer::new()
        .name(format!("qrm-hil {}", a.instance))
        .bind(addr.ip().to_string(), addr.port())
        .context(&ctx)
        .listener(Arc::new(Viewers))
        .capabilities([foxglove::websocket::Capability::Parameters])
        .parameter_handler(Arc::new(StateRate(rate.clone())))
        .start_blocking()
        .map_err(|e| anyhow::anyhow!("cannot serve on {addr}: {e} (is another monitor or program using it? pick another with --foxglove HOST:PORT)"))?;
    eprintln!(
        "qrm monitor: serving instance `{}` over the Foxglove WebSocket protocol on ws://{}:{} (state {} Hz)",
        a.instance,
        addr.ip(),
        server.port(),
        a.state_hz
    );
    let stop = qrm_bridge::signals::install();
    let period = || Duration::from_secs_f64(1.0 / f64::from_bits(rate.load(Ordering::Relaxed)));
    let (mut last_step, mut last_stats) = (None, 0u64);
    let mut sent = 0u64;
    let mut idle_since = std::time::Instant::now();
    loop {
        let mut newest = None;
        while let Ok(Some(s)) = ports.sensors.receive() {
            newest = Some(*s.payload());
        }
        if let Some(s) =
            newest.filter(|s| Some(s.step) != last_step || s.flags & sensor_flags::FINAL != 0)
        {
            idle_since = std::time::Instant::now();
            last_step = Some(s.step);
            let meta = PartialMetadata {
                log_time: Some(now_unix_ns()),
            };
            for (ch, data) in step_channels.iter().zip(messages(&Row::of_sample(&s))) {
                if ch.has_sinks() {
                    ch.log_with_meta(&data, meta);
                }
            }
            sent += 1;
            if s.flags & sensor_flags::FINAL != 0 {
                eprintln!(
                    "qrm monitor: the plant's last sample (step {}); {sent} samples served",
                    s.step
                );
                break;
            }
        }
        while let Ok(Some(snap)) = stats.stats.receive() {
            let snap = *snap.payload();
            if snap.publish_time_ns == last_stats {
                continue;
            }
            last_stats = snap.publish_time_ns;
            if latency.has_sinks() {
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
                latency.log_with_meta(
                    &data,
                    PartialMetadata {
                        log_time: Some(now_unix_ns()),
                    },
                );
            }
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if idle_since.elapsed() > timeout {
            eprintln!(
                "qrm monitor: no new sample for {:?}: the plant is gone",
                timeout
            );
            break;
        }
        std::thread::sleep(period());
    }
    // Viewers get the last messages before the server closes.
    std::thread::sleep(Duration::from_millis(200));
    let _ = server.stop();
    Ok(())
}

/// `qrm bench viewer`: a Foxglove viewer as plain as can be: connects,
/// subscribes to every channel advertised, and reads every message until
/// the server closes; prints the messages per topic as JSON.
pub fn viewer(a: &super::args::BenchViewerArgs) -> Result<()> {
    use tungstenite::client::IntoClientRequest;
    // A viewer on the plant's machine should be as polite as the monitor.
    lowest_priority();
    use tungstenite::Message;
    let mut req = a.url.as_str().into_client_request()?;
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let t0 = std::time::Instant::now();
    let (mut ws, _) = loop {
        match tungstenite::connect(req.clone()) {
            Ok(c) => break c,
            Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(50))
            }
            Err(e) => bail!("cannot connect to {}: {e}", a.url),
        }
    };
    let mut topics = std::collections::BTreeMap::new();
    let mut counts: std::collections::BTreeMap<String, u64> = Default::default();
    loop {
        let msg = match ws.read() {
            Ok(m) => m,
            Err(_) => break,
        };
        match msg {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap_or_default();
                if v["op"] == "advertise" {
                    let mut subs = Vec::new();
                    for c in v["channels"].as_array().into_iter().flatten() {
                        let id = c["id"].as_u64().unwrap_or(0);
                        let sub = topics.len() as u64 + 1;
                        topics.insert(sub, c["topic"].as_str().unwrap_or("").to_string());
                        subs.push(serde_json::json!({"id": sub, "channelId": id}));
                    }
                    let s = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    ws.send(Message::Text(s.to_string().into()))?;
                }
            }
            Message::Binary(b) if b.len() >= 5 && b[0] == 1 => {
                let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]) as u64;
                let topic = topics.get(&sub).cloned().unwrap_or_default();
                *counts.entry(topic).or_default() += 1;
            }
            Message::Close(_) => break,
            _ => {}
        }
    }
    println!("{}", serde_json::to_string(&counts)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_of_lines_is_cut_to_a_few_and_a_count() {
        let mut w = Window {
            start: None,
            shown: 0,
            hidden: 0,
        };
        let t0 = std::time::Instant::now();
        let shown = (0..10_000).filter(|_| w.admit(t0).1).count();
        assert_eq!(shown, LINES_PER_WINDOW as usize);
        // The next window says what the last one hid, once, and shows again.
        let later = t0 + LINE_WINDOW;
        assert_eq!(
            w.admit(later),
            (Some(10_000 - LINES_PER_WINDOW as u64), true)
        );
        assert_eq!(w.admit(later), (None, true));
    }
}
