//! `qrm link`: one instance's services across hosts, over Zenoh, through
//! iceoryx2's own link tunnel (`iceoryx2-link`, `iceoryx2-link-tunnel`,
//! `iceoryx2-integrations-zenoh-link-carrier`).
//!
//! The tunnel relays the publish-subscribe services byte for byte and
//! discovers them on both sides; this module only drives it, so that a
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
//!   long (a wake-up on this VM costs tens of µs, a round trip ~100 µs);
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
mod endpoint;
#[cfg(feature = "zenoh")]
mod pace;
#[cfg(feature = "zenoh")]
mod status;
#[cfg(feature = "zenoh")]
mod ticks;
#[cfg(feature = "zenoh")]
mod watch;

use super::args::LinkArgs;

/// Zenoh's runtime for one peer and small messages: one receive worker, and
/// the acceptor and network tasks handed over to it.
///
/// Zenoh's default (two receive workers, an acceptor and a network runtime
/// of their own) passes each message through more threads, each a wake-up:
/// measured on a 2-core VM, the raw Zenoh round trip of `qrm bench loop
/// --via zenoh` is 69-79 µs with it and 20 µs with this one, and the loop
/// across the link 107-119 µs against 85.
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

#[cfg(not(feature = "zenoh"))]
pub fn run(_: &LinkArgs) -> anyhow::Result<i32> {
    anyhow::bail!(
        "qrm link: this qrm was built without the `zenoh` feature; build it with \
         `cargo build --release --features zenoh` (README, \"Across hosts\")"
    )
}

#[cfg(feature = "zenoh")]
pub use with_zenoh::{run, zenoh_config, zenoh_reason};

#[cfg(feature = "zenoh")]
mod with_zenoh {
    use std::sync::atomic::Ordering;
    use std::time::{Duration, Instant};

    use anyhow::{anyhow, Result};
    use iceoryx2::port::event_id::EventId;
    use iceoryx2::port::listener::ListenerWaitError;
    use iceoryx2::prelude::*;
    use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
    use iceoryx2_link::Link;
    use iceoryx2_link_tunnel::Tunnel;
    use qrm_bridge::note;
    use qrm_bridge::ports::{
        self, InstanceServices, ServiceNames, LINK_NODE_PREFIX, LINK_TICK_EVENT,
    };
    use zenoh::Wait;

    use super::pace::{DiscoveryPace, SETTLING_INTERVAL};
    use super::status::Status;
    use super::watch::{Look, Watch};
    use super::LinkArgs;

    /// How often the link looks for a late lockstep answer.
    const LATE_ANSWER_POLL: Duration = Duration::from_millis(1);

    /// A Zenoh configuration: `file` or Zenoh's default, with the endpoints
    /// of `--connect` and `--listen`. Named endpoints turn multicast
    /// scouting off, so only the named peers are linked. Without a file: a
    /// peer not there yet (or gone) is tried again after 100 ms, doubling to
    /// 1 s, not Zenoh's 1 s doubling to 4 s (a lockstep plant waits for it),
    /// and the transport is Zenoh's low-latency one.
    pub fn zenoh_config(
        file: Option<&std::path::Path>,
        connect: &[String],
        listen: &[String],
    ) -> Result<zenoh::Config> {
        let mut c = match file {
            Some(p) => zenoh::Config::from_file(p)
                .map_err(|e| anyhow!("--zenoh-config {}: {}", p.display(), zenoh_reason(&e)))?,
            None => {
                let mut c = zenoh::Config::default();
                // Zenoh's low-latency transport: the sender writes to the
                // socket itself, no batching thread between (a round trip
                // ~25 % shorter, measured); it needs QoS off, on both peers.
                for (key, value) in [
                    (
                        "connect/retry",
                        "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }",
                    ),
                    ("transport/unicast/lowlatency", "true"),
                    ("transport/unicast/qos/enabled", "false"),
                ] {
                    c.insert_json5(key, value)
                        .map_err(|e| anyhow!("zenoh config {key}: {e}"))?;
                }
                c
            }
        };
        for (flag, key, endpoints) in [
            ("--connect", "connect/endpoints", connect),
            ("--listen", "listen/endpoints", listen),
        ] {
            if endpoints.is_empty() {
                continue;
            }
            for e in endpoints {
                super::endpoint::check(e, flag == "--listen")
                    .map_err(|why| anyhow!("{flag} {e}: {why}"))?;
            }
            c.insert_json5(key, &serde_json::to_string(endpoints)?)
                .map_err(|e| {
                    anyhow!(
                        "{flag} {}: not a Zenoh endpoint (e.g. tcp/192.168.1.10:7447): {}",
                        endpoints.join(" "),
                        zenoh_reason(&e)
                    )
                })?;
        }
        if !connect.is_empty() || !listen.is_empty() {
            c.insert_json5("scouting/multicast/enabled", "false")
                .map_err(|e| anyhow!("zenoh config: {e}"))?;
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
                file.ends_with(".rs")
                    && !line.is_empty()
                    && line.chars().all(|c| c.is_ascii_digit())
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

    /// `qrm link`.
    pub fn run(a: &LinkArgs) -> Result<i32> {
        anyhow::ensure!(
            a.answer_window_us <= 1_000_000,
            "--answer-window-us = {} is not allowed: must be in [0, 1000000] us",
            a.answer_window_us
        );
        let names = ServiceNames::new(&a.instance)?;
        let stop = qrm_bridge::signals::install();
        let config = zenoh_config(a.zenoh_config.as_deref(), &a.connect, &a.listen)?;
        note!("qrm link: {}", super::endpoint::reach(&config));
        let session = zenoh::open(config).wait().map_err(|e| {
            anyhow!(
                "qrm link: the Zenoh session did not open (an endpoint in use or unreachable?): {}",
                zenoh_reason(&e)
            )
        })?;
        let zid = session.zid();
        let carrier = ZenohCarrier::open(session.clone())
            .map_err(|e| anyhow!("qrm link: Zenoh: {}", zenoh_reason(&e)))?;
        let iox = ports::iox_config();
        let node = ports::node(&format!("{LINK_NODE_PREFIX}{}", a.instance))?;
        let services = InstanceServices::open_or_create(&node, &names)?;
        // `tick` is not bridged but rung here, after each sample brought in:
        // the tunnel relays each service on its own, and a tick that crossed
        // ahead of its sample would leave a client waiting on events with no
        // sample to read and no tick to come.
        let tick = services
            .tick
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("qrm link: a notifier on {}: {e:?}", names.tick))?;
        let mirror_config = InstanceServices::mirror_config(iox);
        let bridged: Vec<ServiceName> = [&names.sensors, &names.road, &names.damper, &names.stats]
            .iter()
            .map(|n| ServiceName::new(n).map_err(|e| anyhow!("service name {n}: {e:?}")))
            .collect::<Result<_>>()?;
        let admitted = bridged.clone();
        let mut link = Link::new(node, Tunnel::new(carrier, &mirror_config))
            .with_filter(move |name| admitted.contains(name));
        let listener = link
            .listener()
            .map_err(|e| anyhow!("qrm link: its wake event: {e}"))?;
        let ticks = {
            let wake_service = format!("link/wake/{}", link.node().id());
            let (instance, tick) = (a.instance.clone(), names.tick.clone());
            std::thread::Builder::new()
                .name("qrm-link-tick".into())
                .spawn(move || super::ticks::relay(&instance, &tick, &wake_service, stop))?
        };
        note!(
            "qrm link: instance {} on Zenoh {zid}, iceoryx2 config {}; bridging sensors, cmd/road, \
             cmd/damper and stats, ringing tick after each sample brought in (params, \
             request-response, stays local to the plant's host)",
            a.instance,
            ports::iox_config_source()
        );

        let endpoints = match (a.connect.is_empty(), a.listen.is_empty()) {
            (false, _) => format!("connecting to {}", a.connect.join(" ")),
            (true, false) => format!("listening on {}", a.listen.join(" ")),
            (true, true) => match &a.zenoh_config {
                Some(f) => format!("the endpoints of {}", f.display()),
                None => "multicast scouting on the local network".to_string(),
            },
        };
        let mut watch = Watch::new(&names);
        let mut status = Status::default();
        let window = Duration::from_micros(a.answer_window_us);
        let mut pace = DiscoveryPace::new(Instant::now());
        while !stop.load(Ordering::Relaxed) {
            if pace.due(Instant::now(), &services) {
                let discovered = link.discover().map_err(|e| status.discovery_failed(e));
                watch.open_missing(link.node());
                let all_bridged = status.show(&link, &bridged, iox, a.verbose);
                let peers = session
                    .info()
                    .peers_zid()
                    .wait()
                    .map(|z| z.to_string())
                    .collect();
                status.show_peers(peers, &endpoints);
                if a.verbose {
                    status.every_second();
                }
                // A failed cycle is tried again at the settling pace.
                pace.discovered(Instant::now(), discovered.is_ok() && all_bridged);
            }
            if let Err(e) = link.propagate() {
                status.propagation_failed(e);
            }
            let look = watch.look(link.node().id(), window);
            if watch.sample_came_in() {
                let _ = tick.notify_with_custom_event_id(EventId::new(LINK_TICK_EVENT));
            }
            match look {
                // Yield at once: what answers here (the plant, a controller)
                // may share our core, and a spin would keep it from running;
                // with a core to itself a yield costs a system call, nothing
                // beside a network round trip.
                Look::Waiting(_) => {
                    std::thread::yield_now();
                    continue;
                }
                // What answers goes out now, not at the next wake.
                Look::Came => {
                    status.counts.came += 1;
                    continue;
                }
                Look::Expired => status.counts.expired += 1,
                Look::Idle => {}
            }
            // Lockstep, an answer due from the other host: poll the wake.
            if watch.arrival_due() {
                match listener.try_wait(|_| {}) {
                    Ok(0) => {
                        std::thread::yield_now();
                        continue;
                    }
                    Ok(_) => {
                        watch.arrived();
                        status.counts.wakes += 1;
                        continue;
                    }
                    Err(_) => {}
                }
            }
            // At most a settling interval asleep: the census of the ports is
            // looked at when the loop turns.
            let mut left = pace.until_next(Instant::now()).min(SETTLING_INTERVAL);
            if watch.late_answer_due() {
                left = left.min(LATE_ANSWER_POLL);
            }
            match listener.timed_wait(|_| {}, ports::listener_timeout(left)) {
                Ok(0) => {}
                Ok(_) => status.counts.wakes += 1,
                // A signal: the loop looks at the stop flag.
                Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(anyhow!("qrm link: waiting on its wake event: {e:?}")),
            }
        }
        drop(link);
        let _ = ticks.join();
        let _ = session.close().wait();
        note!(
            "qrm link: stopped by {} after {} discovery and {} propagation failures",
            qrm_bridge::signals::received().unwrap_or("request"),
            status.discovery_failures,
            status.propagation_failures
        );
        Ok(0)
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
            let io = "No such file or directory (os error 2) at /root/.cargo/zenoh-config/src/lib.rs:1507.";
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
}
