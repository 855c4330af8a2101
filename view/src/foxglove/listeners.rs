//! What the live view hears from its viewers and from the SDK: connections
//! and subscriptions said on standard error, the state rate set from
//! Foxglove's Parameters panel, the SDK's own warnings.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use foxglove::remote_common::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder,
};
use foxglove::websocket::{ChannelView, Client, ServerListener};

use super::said::Said;

static CONNECTIONS: Said = Said::new("viewer connection");
static SUBSCRIPTIONS: Said = Said::new("subscription");
static PARAMETERS: Said = Said::new("state_hz");
static SDK: Said = Said::new("foxglove server");

/// Says on standard error what the viewers do.
pub(super) struct Viewers;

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
pub fn state_hz_allowed(v: f64) -> bool {
    v.is_finite() && (0.01..=10_000.0).contains(&v)
}

/// The viewer sets the state rate (Foxglove's Parameters panel:
/// `state_hz`, in \[0.01, 10000\] Hz); a refused value leaves it as it was.
pub(super) struct StateRate(pub(super) Arc<AtomicU64>);

impl StateRate {
    fn now(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
    fn param(&self) -> Parameter {
        Parameter::float64("state_hz", self.now())
    }
}

impl ParameterHandler for StateRate {
    fn get(
        &self,
        _client: AnyClient,
        _names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        responder.respond(vec![self.param()]);
    }
    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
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

/// The SDK's warnings go to standard error (once per process).
pub(super) fn log_sdk_warnings() {
    let _ = log::set_logger(&LOGGER).map(|_| log::set_max_level(log::LevelFilter::Warn));
}
