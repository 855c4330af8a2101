//! The link's Zenoh configuration, and Zenoh's errors as a user reads them.

use std::path::{Path, PathBuf};

/// The part of a configuration an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigPart {
    /// The configuration file.
    File,
    /// The endpoints to connect to.
    Connect,
    /// The endpoints to listen on.
    Listen,
    /// A setting of the link's own.
    Setting,
}

/// Why no Zenoh configuration was made.
#[derive(Debug, thiserror::Error)]
pub enum ZenohConfigError {
    /// The configuration file could not be read or parsed.
    #[error("{}: {reason}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What Zenoh said ([`zenoh_reason`]).
        reason: String,
    },
    /// An endpoint is not `tcp/HOST:PORT`.
    #[error("{endpoint}: {why}")]
    Endpoint {
        /// Connect or listen.
        part: ConfigPart,
        /// The endpoint.
        endpoint: String,
        /// What is wrong with it.
        why: String,
    },
    /// Zenoh refused the endpoints.
    #[error("{endpoints}: not a Zenoh endpoint (e.g. tcp/192.168.1.10:7447): {reason}")]
    NotEndpoints {
        /// Connect or listen.
        part: ConfigPart,
        /// The endpoints, space separated.
        endpoints: String,
        /// What Zenoh said ([`zenoh_reason`]).
        reason: String,
    },
    /// Zenoh refused a setting of the link's own.
    #[error("zenoh config {key}: {reason}")]
    Setting {
        /// The setting's key.
        key: &'static str,
        /// What Zenoh said.
        reason: String,
    },
}

impl ZenohConfigError {
    /// The part of the configuration it is about.
    pub fn part(&self) -> ConfigPart {
        match self {
            Self::File { .. } => ConfigPart::File,
            Self::Endpoint { part, .. } | Self::NotEndpoints { part, .. } => *part,
            Self::Setting { .. } => ConfigPart::Setting,
        }
    }
}

/// A Zenoh configuration: `file` or Zenoh's default, with the endpoints
/// `connect` and `listen`. Named endpoints turn multicast scouting off, so
/// only the named peers are linked. Without a file: a peer not there yet (or
/// gone) is tried again after 100 ms, doubling to 1 s, not Zenoh's 1 s
/// doubling to 4 s (a lockstep plant waits for it), and the transport is
/// Zenoh's low-latency one.
pub fn zenoh_config(
    file: Option<&Path>,
    connect: &[String],
    listen: &[String],
) -> Result<zenoh::Config, ZenohConfigError> {
    let setting = |key: &'static str| {
        move |e: Box<dyn std::error::Error + Send + Sync>| ZenohConfigError::Setting {
            key,
            reason: e.to_string(),
        }
    };
    let mut c = match file {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| ZenohConfigError::File {
            path: p.to_path_buf(),
            reason: zenoh_reason(&e),
        })?,
        None => {
            let mut c = zenoh::Config::default();
            // Zenoh's low-latency transport: the sender writes to the
            // socket itself, no batching thread between (a shorter round
            // trip); it needs QoS off, on both peers.
            for (key, value) in [
                (
                    "connect/retry",
                    "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }",
                ),
                ("transport/unicast/lowlatency", "true"),
                ("transport/unicast/qos/enabled", "false"),
            ] {
                c.insert_json5(key, value).map_err(setting(key))?;
            }
            c
        }
    };
    for (part, key, endpoints) in [
        (ConfigPart::Connect, "connect/endpoints", connect),
        (ConfigPart::Listen, "listen/endpoints", listen),
    ] {
        if endpoints.is_empty() {
            continue;
        }
        for e in endpoints {
            crate::endpoint::check(e, part == ConfigPart::Listen).map_err(|why| {
                ZenohConfigError::Endpoint {
                    part,
                    endpoint: e.clone(),
                    why,
                }
            })?;
        }
        let list = serde_json::Value::from(endpoints.to_vec()).to_string();
        c.insert_json5(key, &list)
            .map_err(|e| ZenohConfigError::NotEndpoints {
                part,
                endpoints: endpoints.join(" "),
                reason: zenoh_reason(&e),
            })?;
    }
    if !connect.is_empty() || !listen.is_empty() {
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(setting("scouting/multicast/enabled"))?;
    }
    Ok(c)
}

/// A Zenoh error as a user reads it: its message, where in the file if
/// it says, without the JSON5 wrapping and the place in Zenoh's own
/// source (`at /path/file.rs:123.`) it ends with.
pub fn zenoh_reason(e: &dyn std::fmt::Display) -> String {
    let text = e.to_string();
    let Some(i) = text.find("msg: \"") else {
        return without_source_location(&text);
    };
    let rest = &text[i + 6..];
    let msg = &rest[..rest.find('"').unwrap_or(rest.len())];
    let number_after = |key: &str| -> Option<u64> {
        let at = rest.find(key)? + key.len();
        let digits: String = rest[at..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        digits.parse().ok()
    };
    let msg = without_source_location(msg);
    match (number_after("line: "), number_after("column: ")) {
        (Some(l), Some(c)) => format!("{msg} (line {l}, column {c})"),
        _ => msg.to_string(),
    }
}

/// `text` without the " at /path/to/file.rs:123." places in Zenoh's own
/// source that its errors carry (at the end, or before a closing bracket).
fn without_source_location(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find(" at /") {
        let after = &rest[i + 4..];
        let end = after
            .find(|c: char| c.is_whitespace() || c == ']' || c == ')')
            .unwrap_or(after.len());
        let place = after[..end].trim_end_matches('.');
        let is_source = place.rsplit_once(':').is_some_and(|(file, line)| {
            file.ends_with(".rs") && !line.is_empty() && line.chars().all(|c| c.is_ascii_digit())
        });
        out.push_str(&rest[..i]);
        if !is_source {
            out.push_str(&rest[i..i + 4 + end]);
        }
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::zenoh_reason;

    #[test]
    fn zenoh_errors_read_without_zenohs_source_places() {
        let json = "JSON error: Message { msg: \"invalid type: integer `5`, expected list of \
                    endpoints\", location: Some(Location { line: 1, column: 39 }) } at \
                    /root/.cargo/registry/src/zenoh-config-1.10.2/src/lib.rs:1484.";
        assert_eq!(
            zenoh_reason(&json),
            "invalid type: integer `5`, expected list of endpoints (line 1, column 39)"
        );
        let io =
            "No such file or directory (os error 2) at /root/.cargo/zenoh-config/src/lib.rs:1507.";
        assert_eq!(zenoh_reason(&io), "No such file or directory (os error 2)");
        let listen = "Can not create a new TCP listener bound to tcp/127.0.0.1:7447: Address \
                      already in use (os error 98) at /home/z/zenoh-link-tcp/src/unicast.rs:354.";
        assert_eq!(
            zenoh_reason(&listen),
            "Can not create a new TCP listener bound to tcp/127.0.0.1:7447: Address already in use (os error 98)"
        );
        // Nothing that only looks like a place is cut.
        let plain = "the peer at /dev/ttyS0:3 went away";
        assert_eq!(zenoh_reason(&plain), plain);
        let bracketed =
            "bound to tcp/127.0.0.1:1: [127.0.0.1:1: Address already in use (os error 98) \
                         at /root/.cargo/zenoh-link-commons-1.10.2/src/tcp.rs:61.]";
        assert_eq!(
            zenoh_reason(&bracketed),
            "bound to tcp/127.0.0.1:1: [127.0.0.1:1: Address already in use (os error 98)]"
        );
    }
}
