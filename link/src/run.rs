//! The link's loop: discover, propagate, look for what answers, wait.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::event_id::EventId;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_backend::WakeService;
use iceoryx2_link_tunnel::Tunnel;
use qrm_bridge::note;
use qrm_protocol::ports::{
    self, InstanceServices, ServiceError, ServiceNames, LINK_NODE_PREFIX, LINK_TICK_EVENT,
};
use zenoh::Wait;

use crate::config::{zenoh_config, zenoh_reason, ZenohConfigError};
use crate::pace::{DiscoveryPace, SETTLING_INTERVAL};
use crate::status::Status;
use crate::watch::{Look, Watch};

/// How often the link looks for a late lockstep answer.
const LATE_ANSWER_POLL: Duration = Duration::from_millis(1);

/// What a link bridges, and how it reaches the other host.
#[derive(Debug, Clone, Copy)]
pub struct LinkOptions<'a> {
    /// The instance whose services are bridged.
    pub instance: &'a str,
    /// A Zenoh configuration file, taken as it is.
    pub zenoh_config: Option<&'a Path>,
    /// Zenoh endpoints to connect to.
    pub connect: &'a [String],
    /// Zenoh endpoints to listen on.
    pub listen: &'a [String],
    /// How long the link polls for what answers before it sleeps again.
    pub answer_window: Duration,
    /// Say what is bridged whenever it changes, and the counters every second.
    pub verbose: bool,
}

/// How a link that was stopped fared.
#[derive(Debug, Clone, Copy, Default)]
pub struct LinkReport {
    /// Discovery cycles that failed.
    pub discovery_failures: u64,
    /// Propagations that failed.
    pub propagation_failures: u64,
}

/// Why the link did not run, or stopped.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The instance's services or the link's node could not be made.
    #[error("{0}")]
    Service(#[from] ServiceError),
    /// The Zenoh configuration was refused.
    #[error("{0}")]
    Config(#[from] ZenohConfigError),
    /// The Zenoh session did not open.
    #[error("qrm link: the Zenoh session did not open (an endpoint in use or unreachable?): {0}")]
    Session(String),
    /// The Zenoh carrier of the tunnel did not open.
    #[error("qrm link: Zenoh: {0}")]
    Carrier(String),
    /// An iceoryx2 port or name of the link's own could not be made.
    #[error("qrm link: {what}: {reason}")]
    Port {
        /// The port.
        what: String,
        /// What iceoryx2 said.
        reason: String,
    },
    /// The tick relay's thread could not be started.
    #[error("{0}")]
    Thread(#[from] std::io::Error),
    /// Waiting on the link's wake event failed.
    #[error("qrm link: waiting on its wake event: {0}")]
    Wait(String),
}

fn port_error(what: impl Into<String>) -> impl FnOnce(String) -> LinkError {
    let what = what.into();
    move |reason| LinkError::Port { what, reason }
}

/// Where the link looks for its peers, as said when none came.
fn endpoints(o: &LinkOptions<'_>) -> String {
    match (o.connect.is_empty(), o.listen.is_empty()) {
        (false, _) => format!("connecting to {}", o.connect.join(" ")),
        (true, false) => format!("listening on {}", o.listen.join(" ")),
        (true, true) => match o.zenoh_config {
            Some(f) => format!("the endpoints of {}", f.display()),
            None => "multicast scouting on the local network".to_string(),
        },
    }
}

/// What the loop turns over.
struct Parts {
    session: zenoh::Session,
    link: Link<ipc::Service, Tunnel<ZenohCarrier>>,
    listener: Listener<WakeService>,
    services: InstanceServices,
    tick: Notifier<ipc::Service>,
    bridged: Vec<ServiceName>,
    watch: Watch,
}

/// Runs the link for `o.instance` until `stop`.
pub fn run(o: &LinkOptions<'_>, stop: &'static AtomicBool) -> Result<LinkReport, LinkError> {
    let names = ServiceNames::new(o.instance)?;
    let config = zenoh_config(o.zenoh_config, o.connect, o.listen)?;
    note!("qrm link: {}", crate::endpoint::reach(&config));
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| LinkError::Session(zenoh_reason(&e)))?;
    let zid = session.zid();
    let parts = open(session, o, &names)?;
    let ticks = {
        let wake_service = format!("link/wake/{}", parts.link.node().id());
        let (instance, tick) = (o.instance.to_string(), names.tick.clone());
        std::thread::Builder::new()
            .name("qrm-link-tick".into())
            .spawn(move || crate::ticks::relay(&instance, &tick, &wake_service, stop))?
    };
    note!(
        "qrm link: instance {} on Zenoh {zid}, iceoryx2 config {}; bridging sensors, cmd/road, \
         cmd/damper and stats, ringing tick after each sample brought in (params, \
         request-response, stays local to the plant's host)",
        o.instance,
        ports::iox_config_source()
    );
    let mut parts = parts;
    let status = turn(&mut parts, o, stop)?;
    let Parts { session, link, .. } = parts;
    drop(link);
    let _ = ticks.join();
    let _ = session.close().wait();
    Ok(LinkReport {
        discovery_failures: status.discovery_failures,
        propagation_failures: status.propagation_failures,
    })
}

/// The services, the tunnel and the ports of the link.
fn open(
    session: zenoh::Session,
    o: &LinkOptions<'_>,
    names: &ServiceNames,
) -> Result<Parts, LinkError> {
    let carrier =
        ZenohCarrier::open(session.clone()).map_err(|e| LinkError::Carrier(zenoh_reason(&e)))?;
    let iox = ports::iox_config();
    let node = ports::node(&format!("{LINK_NODE_PREFIX}{}", o.instance))?;
    let services = InstanceServices::open_or_create(&node, names)?;
    // `tick` is not bridged but rung here, after each sample brought in:
    // the tunnel relays each service on its own, and a tick that crossed
    // ahead of its sample would leave a client waiting on events with no
    // sample to read and no tick to come.
    let tick = services
        .tick
        .notifier_builder()
        .create()
        .map_err(|e| format!("{e:?}"))
        .map_err(port_error(format!("a notifier on {}", names.tick)))?;
    let mirror_config = InstanceServices::mirror_config(iox);
    let bridged: Vec<ServiceName> = [&names.sensors, &names.road, &names.damper, &names.stats]
        .iter()
        .map(|n| {
            ServiceName::new(n)
                .map_err(|e| format!("{e:?}"))
                .map_err(port_error(format!("service name {n}")))
        })
        .collect::<Result<_, _>>()?;
    let admitted = bridged.clone();
    let mut link = Link::new(node, Tunnel::new(carrier, &mirror_config))
        .with_filter(move |name| admitted.contains(name));
    let listener = link
        .listener()
        .map_err(|e| e.to_string())
        .map_err(port_error("its wake event"))?;
    Ok(Parts {
        session,
        link,
        listener,
        services,
        tick,
        bridged,
        watch: Watch::new(names),
    })
}

/// Turns the loop until `stop`; what the link said about itself.
fn turn(p: &mut Parts, o: &LinkOptions<'_>, stop: &AtomicBool) -> Result<Status, LinkError> {
    let iox = ports::iox_config();
    let endpoints = endpoints(o);
    let mut status = Status::default();
    let mut pace = DiscoveryPace::new(Instant::now());
    while !stop.load(Ordering::Relaxed) {
        if pace.due(Instant::now(), &p.services) {
            let discovered = p.link.discover().map_err(|e| status.discovery_failed(e));
            p.watch.open_missing(p.link.node());
            let all_bridged = status.show(&p.link, &p.bridged, iox, o.verbose);
            let peers = p
                .session
                .info()
                .peers_zid()
                .wait()
                .map(|z| z.to_string())
                .collect();
            status.show_peers(peers, &endpoints);
            if o.verbose {
                status.every_second();
            }
            // A failed cycle is tried again at the settling pace.
            pace.discovered(Instant::now(), discovered.is_ok() && all_bridged);
        }
        if let Err(e) = p.link.propagate() {
            status.propagation_failed(e);
        }
        if look(p, &mut status, o.answer_window) {
            continue;
        }
        // At most a settling interval asleep: the census of the ports is
        // looked at when the loop turns.
        let mut left = pace.until_next(Instant::now()).min(SETTLING_INTERVAL);
        if p.watch.late_answer_due() {
            left = left.min(LATE_ANSWER_POLL);
        }
        match p.listener.timed_wait(|_| {}, ports::listener_timeout(left)) {
            Ok(0) => {}
            Ok(_) => status.counts.wakes += 1,
            // A signal: the loop looks at the stop flag.
            Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(LinkError::Wait(format!("{e:?}"))),
        }
    }
    Ok(status)
}

/// Looks for what answers here and, in lockstep, for what answers from the
/// other host; whether the loop turns again at once (rather than sleep).
fn look(p: &mut Parts, status: &mut Status, window: Duration) -> bool {
    let look = p.watch.look(p.link.node().id(), window);
    if p.watch.sample_came_in() {
        let _ = p
            .tick
            .notify_with_custom_event_id(EventId::new(LINK_TICK_EVENT));
    }
    match look {
        // Yield at once: what answers here (the plant, a controller)
        // may share our core, and a spin would keep it from running;
        // with a core to itself a yield costs a system call, nothing
        // beside a network round trip.
        Look::Waiting(_) => {
            std::thread::yield_now();
            return true;
        }
        // What answers goes out now, not at the next wake.
        Look::Came => {
            status.counts.came += 1;
            return true;
        }
        Look::Expired => status.counts.expired += 1,
        Look::Idle => {}
    }
    // Lockstep, an answer due from the other host: poll the wake.
    if p.watch.arrival_due() {
        match p.listener.try_wait(|_| {}) {
            Ok(0) => {
                std::thread::yield_now();
                return true;
            }
            Ok(_) => {
                p.watch.arrived();
                status.counts.wakes += 1;
                return true;
            }
            Err(_) => {}
        }
    }
    false
}
