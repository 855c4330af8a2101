//! The iceoryx2 services of one plant instance and their settings (`docs/protocol.md`).
//!
//! | service | pattern | payload | settings |
//! |---|---|---|---|
//! | `qrm/<i>/sensors` | pub-sub | [`SensorSample`] | history 0, max buffer 1024 (a recorder's), safe overflow, 2 publishers (the plant, a `qrm link`), 16 subscribers |
//! | `qrm/<i>/cmd/road` | pub-sub | [`RoadCommand`] | history 0, max buffer 16, safe overflow, 4 publishers, 4 subscribers |
//! | `qrm/<i>/cmd/damper` | pub-sub | [`DamperCommand`] | as `cmd/road` |
//! | `qrm/<i>/stats` | pub-sub | [`LatencySnapshot`] | history 1, max buffer 4, safe overflow, 2 publishers, 16 subscribers |
//! | `qrm/<i>/tick` | event | - | 4 notifiers, 16 listeners |
//! | `qrm/<i>/params` | request-response | [`ParamRequest`] / [`ParamResponse`] | 1 server, 8 clients, 2 active requests per client, response buffer 2 |
//!
//! The plant creates every service; clients open them and must not ask for
//! more than these. Samples and commands have latest-value semantics: a
//! subscriber with buffer 1 and safe overflow always holds the newest, and
//! no publisher ever blocks. A recorder that needs every sample opens its
//! own subscriber with a buffer up to [`RECORDER_BUFFER`]. The plant's own command
//! subscribers have buffer 16 and are drained at every look: it acts on the
//! newest command and counts every one.

use std::fmt;

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::client::ClientCreateError;

use crate::params::{ParamRequest, ParamResponse};
use crate::wire::{DamperCommand, LatencySnapshot, RoadCommand, SensorSample};

mod error;
mod iox_setup;

pub use error::ServiceError;
pub use iox_setup::{
    check_root_owner, iox_config, iox_config_source, iox_root, permission_problem, suspect_files,
    use_iox_config, SETUP_LIMIT,
};
use iox_setup::{guarded, iox};

/// Publishers allowed on each command service (a rig, a controller, spares
/// so a second one is seen and refused by the plant rather than by iceoryx2).
pub const MAX_COMMAND_PUBLISHERS: usize = 4;
/// Subscribers allowed on `sensors` and `stats`.
pub const MAX_SUBSCRIBERS: usize = 16;
/// Largest subscriber buffer on the command services.
pub const MAX_BUFFER: usize = 16;
/// Largest subscriber buffer on `sensors`, a recorder's: 1.02 s of samples
/// at 1 kHz, so a recorder descheduled for a while (a loaded machine, a
/// garbage collection) still misses none.
pub const RECORDER_BUFFER: usize = 1024;
/// Nodes that may use one service.
pub const MAX_NODES: usize = 40;
/// Publishers allowed on `sensors` and `stats`: the plant, and a link
/// (`qrm link`), which holds a publisher on every service it bridges.
pub const MAX_PLANT_PUBLISHERS: usize = 2;
/// Notifiers allowed on `tick`.
pub const MAX_TICK_NOTIFIERS: usize = 4;
/// The node name of every `qrm link` starts so: the plant flags an owner
/// publishing under such a node as relayed.
pub const LINK_NODE_PREFIX: &str = "qrm-link-";
/// The event id a `qrm link` rings `tick` with on a client's host, after
/// each sample it brings in (the plant's own ticks have id 0): the link's
/// tick relay tells its own from a plant's by it.
pub const LINK_TICK_EVENT: usize = 1;
/// The name of the plant's publisher on `sensors` starts so.
const PLANT_PUBLISHER_PREFIX: &str = "qrm-plant pid ";
/// Clients allowed on `params`.
pub const MAX_PARAM_CLIENTS: usize = 8;
/// Requests one `params` client may have unanswered at once: a client
/// flooding the plant finds its own sends refused, not the plant slowed.
pub const MAX_ACTIVE_PARAM_REQUESTS: usize = 2;

/// The plant's server on `params`.
pub type ParamServer =
    iceoryx2::port::server::Server<ipc::Service, ParamRequest, (), ParamResponse, ()>;
/// A client on `params`.
pub type ParamClient =
    iceoryx2::port::client::Client<ipc::Service, ParamRequest, (), ParamResponse, ()>;
/// A request on `params` waiting for its answer.
pub type ParamPending =
    iceoryx2::pending_response::PendingResponse<ipc::Service, ParamRequest, (), ParamResponse, ()>;

/// A publisher of `T` on an `ipc` service.
pub type Pub<T> = Publisher<ipc::Service, T, ()>;
/// A subscriber of `T` on an `ipc` service.
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// The names of one instance's services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// The instance.
    pub instance: String,
    /// `qrm/<i>/sensors`.
    pub sensors: String,
    /// `qrm/<i>/cmd/road`.
    pub road: String,
    /// `qrm/<i>/cmd/damper`.
    pub damper: String,
    /// `qrm/<i>/stats`.
    pub stats: String,
    /// `qrm/<i>/tick`.
    pub tick: String,
    /// `qrm/<i>/params`.
    pub params: String,
}

impl ServiceNames {
    /// Names for `instance` (1-64 of `A-Za-z0-9_-`).
    pub fn new(instance: &str) -> Result<ServiceNames, ServiceError> {
        let ok = (1..=64).contains(&instance.len())
            && instance
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !ok {
            return Err(ServiceError::InvalidInstance(instance.to_string()));
        }
        let n = |s: &str| format!("qrm/{instance}/{s}");
        Ok(ServiceNames {
            instance: instance.to_string(),
            sensors: n("sensors"),
            road: n("cmd/road"),
            damper: n("cmd/damper"),
            stats: n("stats"),
            tick: n("tick"),
            params: n("params"),
        })
    }
}

fn service_name(s: &str) -> Result<ServiceName, ServiceError> {
    s.try_into().map_err(iox(format!("service name {s}")))
}

/// Quiets iceoryx2's own logging (its "no config file" warning) unless
/// `IOX2_LOG_LEVEL` asks for more.
pub fn quiet_iceoryx_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// A node for this process; signals are left to the caller.
pub fn node(name: &str) -> Result<Node<ipc::Service>, ServiceError> {
    quiet_iceoryx_logs();
    check_root_owner(iox_config())?;
    let node_name: NodeName = name.try_into().map_err(iox(format!("node name {name}")))?;
    guarded(&format!("creating the iceoryx2 node {name}"), || {
        NodeBuilder::new()
            .name(&node_name)
            .config(iox_config())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
    })
    .map_err(|e| {
        let suspects = suspect_files(iox_config());
        let mut err = iox("create node")(e);
        if let ServiceError::Iceoryx { detail, .. } = &mut err {
            if !suspects.is_empty() {
                detail.push_str(&format!(
                    "; iceoryx2 files that may be broken: {}",
                    suspects.join(", ")
                ));
            }
        }
        err
    })
}

/// The plant's side of an instance: it creates every service.
pub struct PlantPorts {
    /// The next sample's chunk, loaned ahead ([`PlantPorts::loan_next_sample`]);
    /// declared first, so it goes back before its publisher drops.
    next_sample: std::cell::RefCell<Option<SampleLoan>>,
    /// Publishes [`SensorSample`]s.
    pub sensors: Pub<SensorSample>,
    /// Receives [`RoadCommand`]s (latest value).
    pub road: Sub<RoadCommand>,
    /// Receives [`DamperCommand`]s (latest value).
    pub damper: Sub<DamperCommand>,
    /// Publishes [`LatencySnapshot`]s.
    pub stats: Pub<LatencySnapshot>,
    /// Rings after every sample.
    pub tick: Notifier<ipc::Service>,
    /// Answers live-tuning requests.
    pub params: ParamServer,
    /// The service names.
    pub names: ServiceNames,
    road_svc: CommandService<RoadCommand>,
    damper_svc: CommandService<DamperCommand>,
    params_svc: ParamService,
    // Declared last: ports drop before their node.
    _node: Node<ipc::Service>,
}

type CommandService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

type ParamService = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    ParamRequest,
    (),
    ParamResponse,
    (),
>;

/// A loaned chunk of a `T` publisher, not written yet: loaned ahead, it
/// takes the loan's work (the take-back of chunks that subscribers returned,
/// a cache line another core wrote, and the allocation) off the moment of
/// sending.
pub type Loan<T> =
    iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, std::mem::MaybeUninit<T>, ()>;

type SampleLoan = Loan<SensorSample>;

/// Sends `value` in the chunk loaned ahead in `next` (or a new one), then
/// loans the next one: for a client, whose publisher idles while the plant
/// works on the command.
#[inline]
pub fn send_and_loan_next<T: fmt::Debug + Copy + ZeroCopySend>(
    publisher: &Pub<T>,
    next: &mut Option<Loan<T>>,
    value: T,
) -> Result<(), String> {
    send_in(publisher, next.take(), value)?;
    *next = publisher.loan_uninit().ok();
    Ok(())
}

/// Sends `value` in `loan`, or in a new chunk when there is none; iceoryx2's
/// refusal as text.
#[inline]
pub fn send_in<T: fmt::Debug + Copy + ZeroCopySend>(
    publisher: &Pub<T>,
    loan: Option<Loan<T>>,
    value: T,
) -> Result<(), String> {
    let chunk = match loan {
        Some(c) => c,
        None => publisher.loan_uninit().map_err(|e| format!("{e:?}"))?,
    };
    chunk
        .write_payload(value)
        .send()
        .map(|_| ())
        .map_err(|e| format!("{e:?}"))
}

impl PlantPorts {
    /// Loans the chunk of the next sample now, while an answer is in flight:
    /// the loan takes back the chunks subscribers returned (a cache line
    /// another core wrote) and allocates, work that would otherwise sit
    /// between an answer and the next sample.
    #[inline]
    pub fn loan_next_sample(&self) {
        let mut next = self.next_sample.borrow_mut();
        if next.is_none() {
            *next = self.sensors.loan_uninit().ok();
        }
    }

    /// Sends `s` in the chunk loaned ahead, or in a new one; false if
    /// iceoryx2 refused it.
    #[inline]
    pub fn send_sample(&self, s: &SensorSample) -> bool {
        let loan = self.next_sample.borrow_mut().take();
        send_in(&self.sensors, loan, *s).is_ok()
    }

    /// A live-tuning request is waiting. Asked after every step: with no
    /// tuning client on `params` (one counter in shared memory) the server's
    /// look at every connection is skipped.
    #[inline]
    pub fn param_request_waiting(&self) -> bool {
        self.params_svc.dynamic_config().number_of_clients() > 0
            && self.params.has_requests().unwrap_or(false)
    }

    /// Publishers connected to `cmd/road`.
    pub fn road_publishers(&self) -> usize {
        self.road_svc.dynamic_config().number_of_publishers()
    }

    /// Publishers connected to `cmd/damper`.
    pub fn damper_publishers(&self) -> usize {
        self.damper_svc.dynamic_config().number_of_publishers()
    }

    /// The node of command publisher `origin`, if it is connected to
    /// `cmd/road` or `cmd/damper`. (iceoryx2 copies the publisher list:
    /// allocates.)
    fn command_publisher_node(&self, origin: u128) -> Option<UniqueNodeId> {
        let mut node = None;
        for svc in [
            &self.road_svc.dynamic_config(),
            &self.damper_svc.dynamic_config(),
        ] {
            svc.list_publishers(|d| {
                if d.publisher_id.value() == origin {
                    node = Some(d.node_id);
                    return CallbackProgression::Stop;
                }
                CallbackProgression::Continue
            });
        }
        node
    }

    /// Command publisher `origin` is connected. A relay (`qrm link`) drops
    /// and remakes its publisher when it re-opens a bridge, in a process that
    /// lives on: its process alone would not tell.
    pub fn command_publisher_connected(&self, origin: u128) -> bool {
        self.command_publisher_node(origin).is_some()
    }

    /// Command publisher `origin` belongs to a `qrm link` node: a relay for
    /// a client on another host. A directory scan of the nodes: only when
    /// the owner changes.
    pub fn publisher_relayed(&self, origin: u128) -> bool {
        self.command_publisher_node(origin)
            .is_some_and(|id| node_is_link(&id))
    }

    /// `cmd/road` (`road`) or `cmd/damper` has publishers, and all of them
    /// are relays (`qrm link`).
    pub fn relays_only(&self, road: bool) -> bool {
        let mut nodes = Vec::new();
        let config = if road {
            self.road_svc.dynamic_config()
        } else {
            self.damper_svc.dynamic_config()
        };
        config.list_publishers(|d| {
            nodes.push(d.node_id);
            CallbackProgression::Continue
        });
        !nodes.is_empty() && nodes.iter().all(node_is_link)
    }
}

/// `timeout` as a listener's `timed_wait` must get it: at least 1 µs.
/// iceoryx2 turns it into a socket's `SO_RCVTIMEO` in whole µs, where 0
/// means no timeout at all: a wait of less than 1 µs would never end (a
/// `qrm link` was seen hung so, with its discovery due).
pub fn listener_timeout(timeout: std::time::Duration) -> std::time::Duration {
    timeout.max(std::time::Duration::from_micros(1))
}

/// Node `id` is a `qrm link`'s (its name starts with [`LINK_NODE_PREFIX`]).
fn node_is_link(id: &UniqueNodeId) -> bool {
    use iceoryx2::node::NodeView;
    let mut link = false;
    let _ = Node::<ipc::Service>::list(iox_config(), |state| {
        if let NodeState::Alive(view) = &state {
            if view.id() == id {
                link = view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str().starts_with(LINK_NODE_PREFIX));
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    link
}

/// The process of publisher `id`, if it is alive. Read from the id itself
/// (an ipc publisher id is iceoryx2's `UniqueSystemId`, which holds the
/// creator's pid): no lookup, no allocation, one `kill(pid, 0)`.
pub fn live_publisher_pid(id: u128) -> Option<u32> {
    Some(publisher_pid(id)).filter(|&p| p != 0 && process_alive(p))
}

/// The process that created the ipc publisher (or node, subscriber) `id`.
pub fn publisher_pid(id: u128) -> u32 {
    iceoryx2_bb_posix::unique_system_id::UniqueSystemId::from(id)
        .pid()
        .value() as u32
}

/// The process `pid` exists (a process of another user counts).
pub fn process_alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    let r = unsafe { libc::kill(pid as libc::pid_t, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

impl PlantPorts {
    /// Creates (or takes over) the services of `instance`. A crashed plant's
    /// node and ports are cleaned on the way (iceoryx2's dead-node cleanup on
    /// node creation); a live plant on the same instance is refused.
    pub fn create(instance: &str) -> Result<PlantPorts, ServiceError> {
        let names = ServiceNames::new(instance)?;
        let node = node(&format!("qrm-plant-{instance}"))?;
        guarded(
            &format!("creating the services of instance {instance}"),
            || Self::create_on(node, names, instance),
        )
    }

    fn create_on(
        node: Node<ipc::Service>,
        names: ServiceNames,
        instance: &str,
    ) -> Result<PlantPorts, ServiceError> {
        // Open or create: the services of a killed plant live on while a
        // client still has them open, and the new plant takes them over, so
        // waiting clients resume without reconnecting. A live plant is
        // detected by its named publisher on `sensors`.
        let InstanceServices {
            sensors: sensors_svc,
            road: road_svc,
            damper: damper_svc,
            stats: stats_svc,
            tick: tick_svc,
        } = InstanceServices::open_or_create(&node, &names)?;
        let sensors = sensors_publisher(&sensors_svc, instance)?;
        let params_svc = params_service(&node, &names.params, true)?;
        let params = params_svc
            .server_builder()
            .create()
            .map_err(iox("params server"))?;
        Ok(PlantPorts {
            sensors,
            next_sample: std::cell::RefCell::new(None),
            // The plant drains its command queues completely at every look, so
            // it still acts on the newest command, and every command is counted.
            road: road_svc
                .subscriber_builder()
                .buffer_size(MAX_BUFFER)
                .create()
                .map_err(iox("road subscriber"))?,
            damper: damper_svc
                .subscriber_builder()
                .buffer_size(MAX_BUFFER)
                .create()
                .map_err(iox("damper subscriber"))?,
            stats: stats_svc
                .publisher_builder()
                .create()
                .map_err(iox("stats publisher"))?,
            tick: tick_svc
                .notifier_builder()
                .create()
                .map_err(iox("tick notifier"))?,
            params,
            names,
            road_svc,
            damper_svc,
            params_svc,
            _node: node,
        })
    }
}

type PubSubService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// The publish-subscribe and event services of an instance, with the
/// settings of the table above: made by the plant, and by a `qrm link` on a
/// client's host, so that the services mirrored there are the plant's to
/// the last setting (a recorder's buffer, 16 subscribers).
pub struct InstanceServices {
    /// `sensors`.
    pub sensors: PubSubService<SensorSample>,
    /// `cmd/road`.
    pub road: PubSubService<RoadCommand>,
    /// `cmd/damper`.
    pub damper: PubSubService<DamperCommand>,
    /// `stats`.
    pub stats: PubSubService<LatencySnapshot>,
    /// `tick`.
    pub tick: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl InstanceServices {
    /// Opens the services of `names`, creating those that do not exist.
    pub fn open_or_create(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
    ) -> Result<InstanceServices, ServiceError> {
        let sensors = node
            .service_builder(&service_name(&names.sensors)?)
            .publish_subscribe::<SensorSample>()
            .history_size(0)
            .subscriber_max_buffer_size(RECORDER_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .max_publishers(MAX_PLANT_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(iox(format!("create {}", names.sensors)))?;
        let road = command_service::<RoadCommand>(node, &names.road)?;
        let damper = command_service::<DamperCommand>(node, &names.damper)?;
        let stats = node
            .service_builder(&service_name(&names.stats)?)
            .publish_subscribe::<LatencySnapshot>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .max_publishers(MAX_PLANT_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(iox(format!("create {}", names.stats)))?;
        let tick = node
            .service_builder(&service_name(&names.tick)?)
            .event()
            .max_notifiers(MAX_TICK_NOTIFIERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(iox(format!("create {}", names.tick)))?;
        Ok(InstanceServices {
            sensors,
            road,
            damper,
            stats,
            tick,
        })
    }

    /// `config` with defaults no larger than any setting of
    /// [`InstanceServices`]: iceoryx2's link opens the services it mirrors
    /// with its configuration's defaults, and an existing service opens only
    /// for settings it meets.
    pub fn mirror_config(config: &Config) -> Config {
        let mut c = config.clone();
        let ps = &mut c.defaults.publish_subscribe;
        ps.max_publishers = MAX_PLANT_PUBLISHERS;
        ps.max_subscribers = 4;
        ps.max_nodes = MAX_NODES;
        ps.subscriber_max_buffer_size = 4;
        ps.subscriber_max_borrowed_samples = 2;
        ps.publisher_history_size = 0;
        ps.enable_safe_overflow = true;
        let ev = &mut c.defaults.event;
        ev.max_notifiers = MAX_TICK_NOTIFIERS;
        ev.max_listeners = MAX_SUBSCRIBERS;
        ev.max_nodes = MAX_NODES;
        c
    }
}

/// The one publisher on `sensors`, named after this process, so a second
/// plant can say who holds it.
fn sensors_publisher(
    svc: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        SensorSample,
        (),
    >,
    instance: &str,
) -> Result<Pub<SensorSample>, ServiceError> {
    let me =
        iceoryx2::port::port_name::PortName::new(&format!("qrm-plant pid {}", std::process::id()))
            .map_err(iox("publisher name"))?;
    // Another plant: a live publisher named as ours. (A second slot is left
    // for a link, which relays a remote plant's samples; a slot held by a
    // crashed process is freed by iceoryx2's dead-node cleanup.)
    let other_plant = |mine: Option<u128>| {
        let mut holder = None;
        svc.dynamic_config().list_publishers(|d| {
            let name = d.publisher_name.to_string();
            if Some(d.publisher_id.value()) != mine && name.starts_with(PLANT_PUBLISHER_PREFIX) {
                holder = Some(name);
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        holder
    };
    let running = |holder: String| ServiceError::PlantRunning {
        instance: instance.to_string(),
        holder,
    };
    let publisher = svc
        .publisher_builder()
        .name(&me)
        .create()
        .map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => running(
                other_plant(None)
                    .unwrap_or_else(|| "a link (`qrm link`) and another publisher".into()),
            ),
            other => iox("sensors publisher")(other),
        })?;
    match other_plant(Some(publisher.id().value())) {
        Some(holder) => Err(running(holder)),
        None => Ok(publisher),
    }
}

fn command_service<T: ZeroCopySend + fmt::Debug + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<CommandService<T>, ServiceError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(MAX_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(MAX_COMMAND_PUBLISHERS)
        .max_subscribers(4)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(iox(format!("create {name}")))
}

/// `qrm/<i>/params`: created by the plant (`create`), opened by tuning
/// clients with the same settings.
pub fn params_service(
    node: &Node<ipc::Service>,
    name: &str,
    create: bool,
) -> Result<
    iceoryx2::service::port_factory::request_response::PortFactory<
        ipc::Service,
        ParamRequest,
        (),
        ParamResponse,
        (),
    >,
    ServiceError,
> {
    let b = node
        .service_builder(&service_name(name)?)
        .request_response::<ParamRequest, ParamResponse>()
        .max_servers(1)
        .max_clients(MAX_PARAM_CLIENTS)
        .max_active_requests_per_client(MAX_ACTIVE_PARAM_REQUESTS)
        .max_response_buffer_size(MAX_ACTIVE_PARAM_REQUESTS)
        .max_nodes(MAX_NODES);
    if create {
        b.open_or_create().map_err(iox(format!("create {name}")))
    } else {
        // The plant creates its services one after another: `params` missing
        // while `sensors` is there means "not yet", which the caller retries.
        b.open().map_err(|e| match e {
            iceoryx2::service::builder::request_response::RequestResponseOpenError::DoesNotExist => {
                ServiceError::NoPlant(instance_of(name))
            }
            other => iox(format!("open {name}"))(other),
        })
    }
}

/// Refuses a client of another user than the plant's (see
/// [`ServiceError::OtherUser`]).
fn refuse_other_user(
    svc: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        SensorSample,
        (),
    >,
    instance: &str,
) -> Result<(), ServiceError> {
    use std::os::unix::fs::MetadataExt;
    let mut plant_pid = None;
    svc.dynamic_config().list_publishers(|d| {
        plant_pid = d
            .node_id
            .pid::<ipc::Service>()
            .ok()
            .map(|p| p.value() as u32);
        CallbackProgression::Stop
    });
    let Some(pid) = plant_pid else {
        return Ok(());
    };
    let Ok(meta) = std::fs::metadata(format!("/proc/{pid}")) else {
        return Ok(()); // gone: a stale service, as good as none
    };
    // SAFETY: geteuid cannot fail.
    let me = unsafe { libc::geteuid() };
    if meta.uid() != me {
        return Err(ServiceError::OtherUser {
            instance: instance.to_string(),
            plant_pid: pid,
            plant_uid: meta.uid(),
            my_uid: me,
        });
    }
    Ok(())
}

/// An instance's services opened, no port of ours on them yet.
struct Opened {
    names: ServiceNames,
    node: Node<ipc::Service>,
    tick_svc: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    sensors_svc: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        SensorSample,
        (),
    >,
}

impl Opened {
    fn services(instance: &str, node_name: &str) -> Result<Opened, ServiceError> {
        let names = ServiceNames::new(instance)?;
        let node = node(node_name)?;
        guarded(
            &format!("opening the services of instance {instance}"),
            || Self::services_on(node, names, instance),
        )
    }

    fn services_on(
        node: Node<ipc::Service>,
        names: ServiceNames,
        instance: &str,
    ) -> Result<Opened, ServiceError> {
        // The plant creates its services one after another: any of them
        // missing means "no plant (yet)", which the caller may retry.
        let no_plant = || ServiceError::NoPlant(instance.to_string());
        let tick_svc = node
            .service_builder(&service_name(&names.tick)?)
            .event()
            .open()
            .map_err(|e| match e {
                EventOpenError::DoesNotExist => no_plant(),
                other => iox(format!("open {}", names.tick))(other),
            })?;
        let sensors_svc = node
            .service_builder(&service_name(&names.sensors)?)
            .publish_subscribe::<SensorSample>()
            .open()
            .map_err(|e| match e {
                PublishSubscribeOpenError::DoesNotExist => no_plant(),
                other => iox(format!("open {}", names.sensors))(other),
            })?;
        // Before any port of ours exists, which the plant would try to open.
        refuse_other_user(&sensors_svc, instance)?;
        Ok(Opened {
            names,
            node,
            tick_svc,
            sensors_svc,
        })
    }
}

/// The instance of a service name `qrm/<instance>/...`.
fn instance_of(service: &str) -> String {
    service.split('/').nth(1).unwrap_or(service).to_string()
}

/// Calls `open` until it stops saying [`ServiceError::NoPlant`] or
/// `timeout` has passed (a client started before its plant waits for it);
/// past the timeout the last `NoPlant` is returned.
pub fn open_waiting<T>(
    timeout: std::time::Duration,
    mut open: impl FnMut() -> Result<T, ServiceError>,
) -> Result<T, ServiceError> {
    let t0 = std::time::Instant::now();
    loop {
        match open() {
            Err(ServiceError::NoPlant(_)) if t0.elapsed() < timeout => {
                std::thread::sleep(std::time::Duration::from_millis(5))
            }
            other => return other,
        }
    }
}

/// Whether a plant runs on `instance` (its services exist, of this user),
/// without a port the plant would have to connect to.
pub fn probe_plant(instance: &str, node_name: &str) -> Result<(), ServiceError> {
    Opened::services(instance, node_name).map(|_| ())
}

/// A tuning client's side of an instance: a client on `params` only.
pub struct ParamPort {
    /// Sends requests, receives the answers.
    pub client: ParamClient,
    // Declared last: the port drops before its node.
    _node: Node<ipc::Service>,
}

impl ParamPort {
    /// Opens `params` of `instance` under a node named `node_name`.
    pub fn open(instance: &str, node_name: &str) -> Result<ParamPort, ServiceError> {
        let o = Opened::services(instance, node_name)?;
        let svc = params_service(&o.node, &o.names.params, false)?;
        // A request goes to the servers there when it is sent: one sent
        // between the plant's creating `params` and its server would wait
        // for an answer that never comes. No server yet is "not yet".
        if svc.dynamic_config().number_of_servers() == 0 {
            return Err(ServiceError::NoPlant(instance.to_string()));
        }
        let client = svc.client_builder().create().map_err(|e| match e {
            ClientCreateError::ExceedsMaxSupportedClients => ServiceError::ParamsFull {
                instance: instance.to_string(),
                slots: MAX_PARAM_CLIENTS,
                holders: param_clients(&svc),
            },
            other => iox("params client")(other),
        })?;
        Ok(ParamPort {
            client,
            _node: o.node,
        })
    }
}

/// The processes holding `params` clients, as `process PID NAME` (the
/// name from /proc), each once, in the order iceoryx2 lists them.
fn param_clients(
    svc: &iceoryx2::service::port_factory::request_response::PortFactory<
        ipc::Service,
        ParamRequest,
        (),
        ParamResponse,
        (),
    >,
) -> String {
    let mut pids: Vec<u32> = Vec::new();
    svc.dynamic_config().list_clients(|d| {
        if let Ok(p) = d.node_id.pid::<ipc::Service>() {
            let p = p.value() as u32;
            if !pids.contains(&p) {
                pids.push(p);
            }
        }
        CallbackProgression::Continue
    });
    if pids.is_empty() {
        return "processes iceoryx2 does not name".into();
    }
    let named: Vec<String> = pids
        .iter()
        .map(|p| {
            let name = std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default();
            format!("process {p} {}", name.trim())
                .trim_end()
                .to_string()
        })
        .collect();
    named.join(", ")
}

/// A monitor's side of an instance: a subscriber on `stats` only. A
/// subscriber on `sensors` would cost the plant, in its step, the setting up
/// of one more connection (longer the more loaded the machine:
/// docs/benchmarks.md); `stats` is published in the plant's slack.
pub struct StatsPort {
    /// The newest snapshot (buffer 1).
    pub stats: Sub<LatencySnapshot>,
    // Declared last: the port drops before its node.
    _node: Node<ipc::Service>,
}

impl StatsPort {
    /// Opens `stats` of `instance` under a node named `node_name`.
    pub fn open(instance: &str, node_name: &str) -> Result<StatsPort, ServiceError> {
        let o = Opened::services(instance, node_name)?;
        let stats = o
            .node
            .service_builder(&service_name(&o.names.stats)?)
            .publish_subscribe::<LatencySnapshot>()
            .open()
            .map_err(iox(format!("open {}", o.names.stats)))?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(iox("stats subscriber"))?;
        Ok(StatsPort {
            stats,
            _node: o.node,
        })
    }
}

/// A client's side of an instance: it opens what the plant created.
pub struct ClientPorts {
    /// Receives [`SensorSample`]s (latest value).
    pub sensors: Sub<SensorSample>,
    /// Wakes on every sample; only for clients that wait on events (every
    /// listener costs the plant a notification syscall per sample).
    pub tick: Option<Listener<ipc::Service>>,
    /// The service names.
    pub names: ServiceNames,
    node: Node<ipc::Service>,
}

impl ClientPorts {
    /// Opens `sensors` (and a `tick` listener when `listen`) of `instance`
    /// under a node named `node_name`.
    pub fn open(
        instance: &str,
        node_name: &str,
        listen: bool,
    ) -> Result<ClientPorts, ServiceError> {
        let Opened {
            names,
            node,
            tick_svc,
            sensors_svc,
        } = Opened::services(instance, node_name)?;
        Ok(ClientPorts {
            sensors: sensors_svc
                .subscriber_builder()
                .buffer_size(1)
                .create()
                .map_err(iox("sensors subscriber"))?,
            tick: if listen {
                Some(
                    tick_svc
                        .listener_builder()
                        .create()
                        .map_err(iox("tick listener"))?,
                )
            } else {
                None
            },
            names,
            node,
        })
    }

    /// A publisher on one of the command services.
    pub fn command_publisher<T: ZeroCopySend + fmt::Debug + Copy + 'static>(
        &self,
        service: &str,
    ) -> Result<Pub<T>, ServiceError> {
        self.node
            .service_builder(&service_name(service)?)
            .publish_subscribe::<T>()
            .open()
            .map_err(iox(format!("open {service}")))?
            .publisher_builder()
            .create()
            .map_err(iox(format!("publisher on {service}")))
    }

    /// A second subscriber on `sensors` with the largest buffer the service
    /// allows ([`RECORDER_BUFFER`]): a recorder that reads a batch at a time
    /// misses none of the samples as long as it keeps up on average.
    pub fn recorder_subscriber(&self) -> Result<Sub<SensorSample>, ServiceError> {
        self.node
            .service_builder(&service_name(&self.names.sensors)?)
            .publish_subscribe::<SensorSample>()
            .open()
            .map_err(iox(format!("open {}", self.names.sensors)))?
            .subscriber_builder()
            .buffer_size(RECORDER_BUFFER)
            .create()
            .map_err(iox("sensors recorder subscriber"))
    }

    /// A subscriber on `stats` (buffer 1: the newest snapshot).
    pub fn stats_subscriber(&self) -> Result<Sub<LatencySnapshot>, ServiceError> {
        self.node
            .service_builder(&service_name(&self.names.stats)?)
            .publish_subscribe::<LatencySnapshot>()
            .open()
            .map_err(iox(format!("open {}", self.names.stats)))?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(iox("stats subscriber"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Opens `name` as iceoryx2's link opens a service it mirrors: every
    /// setting from `config`'s defaults.
    fn open_as_mirror<T: ZeroCopySend + fmt::Debug + Copy + 'static>(
        node: &Node<ipc::Service>,
        name: &str,
        config: &Config,
    ) -> bool {
        let ps = &config.defaults.publish_subscribe;
        node.service_builder(&service_name(name).unwrap())
            .publish_subscribe::<T>()
            .max_publishers(ps.max_publishers)
            .max_subscribers(ps.max_subscribers)
            .max_nodes(ps.max_nodes)
            .history_size(ps.publisher_history_size)
            .subscriber_max_buffer_size(ps.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(ps.subscriber_max_borrowed_samples)
            .enable_safe_overflow(ps.enable_safe_overflow)
            .open_or_create()
            .is_ok()
    }

    #[test]
    fn a_link_opens_the_instance_services_with_its_mirror_defaults() {
        let names = ServiceNames::new(&format!("mirror-{}", std::process::id())).unwrap();
        let plant = node("test-plant").unwrap();
        let _services = InstanceServices::open_or_create(&plant, &names).unwrap();
        let opens = |config: &Config| {
            let link = NodeBuilder::new()
                .config(config)
                .create::<ipc::Service>()
                .unwrap();
            let ev = &config.defaults.event;
            let tick = link
                .service_builder(&service_name(&names.tick).unwrap())
                .event()
                .max_notifiers(ev.max_notifiers)
                .max_listeners(ev.max_listeners)
                .max_nodes(ev.max_nodes)
                .event_id_max_value(ev.event_id_max_value)
                .open_or_create()
                .is_ok();
            [
                open_as_mirror::<SensorSample>(&link, &names.sensors, config),
                open_as_mirror::<RoadCommand>(&link, &names.road, config),
                open_as_mirror::<DamperCommand>(&link, &names.damper, config),
                open_as_mirror::<LatencySnapshot>(&link, &names.stats, config),
                tick,
            ]
        };
        let mirror = InstanceServices::mirror_config(iox_config());
        assert_eq!(opens(&mirror), [true; 5]);
        // With iceoryx2's own defaults (8 subscribers, 16 notifiers) the
        // command services and tick would not open: what the mirror
        // configuration is for.
        let plain = opens(iox_config());
        assert!(!plain[1] && !plain[2] && !plain[4], "{plain:?}");
    }

    #[test]
    fn instance_names_are_checked() {
        assert!(ServiceNames::new("bench-1_a").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(65)] {
            assert!(
                matches!(
                    ServiceNames::new(bad),
                    Err(ServiceError::InvalidInstance(_))
                ),
                "{bad}"
            );
        }
        let n = ServiceNames::new("lab").unwrap();
        assert_eq!(n.damper, "qrm/lab/cmd/damper");
        assert_eq!(n.tick, "qrm/lab/tick");
    }
}
