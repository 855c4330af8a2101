//! `qrm bench viewer`: a Foxglove viewer as plain as can be: connects,
//! subscribes to every channel advertised, and reads every message until
//! the server closes.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use tungstenite::client::IntoClientRequest;
use tungstenite::Message;

/// Why the viewer stopped short.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// The URL is not a WebSocket request.
    #[error("{0}")]
    Url(#[source] tungstenite::Error),
    /// No server answered at the URL within 10 s.
    #[error("cannot connect to {url}: {source}")]
    Connect {
        /// The live view's URL.
        url: String,
        /// The last attempt's error.
        source: tungstenite::Error,
    },
    /// The subscription could not be sent.
    #[error("{0}")]
    Send(#[source] tungstenite::Error),
}

/// Watches the live view at `url` (ws://HOST:PORT) until it closes: the
/// messages received per topic.
pub fn watch(url: &str) -> Result<BTreeMap<String, u64>, ViewerError> {
    // A viewer on the plant's machine should be as polite as the monitor.
    crate::foxglove::lowest_priority();
    let mut req = url.into_client_request().map_err(ViewerError::Url)?;
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1"),
    );
    let t0 = Instant::now();
    let (mut ws, _) = loop {
        match tungstenite::connect(req.clone()) {
            Ok(c) => break c,
            Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(50))
            }
            Err(source) => {
                return Err(ViewerError::Connect {
                    url: url.to_string(),
                    source,
                })
            }
        }
    };
    let mut topics = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    while let Ok(msg) = ws.read() {
        match msg {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap_or_default();
                if v["op"] == "advertise" {
                    let s = subscribe(&v, &mut topics);
                    ws.send(Message::Text(s.to_string().into()))
                        .map_err(ViewerError::Send)?;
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
    Ok(counts)
}

/// The subscription to every channel of an `advertise` message, each
/// subscription's topic noted in `topics`.
fn subscribe(
    advertise: &serde_json::Value,
    topics: &mut BTreeMap<u64, String>,
) -> serde_json::Value {
    let mut subs = Vec::new();
    for c in advertise["channels"].as_array().into_iter().flatten() {
        let id = c["id"].as_u64().unwrap_or(0);
        let sub = topics.len() as u64 + 1;
        topics.insert(sub, c["topic"].as_str().unwrap_or("").to_string());
        subs.push(serde_json::json!({"id": sub, "channelId": id}));
    }
    serde_json::json!({"op": "subscribe", "subscriptions": subs})
}
