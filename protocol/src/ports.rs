//! The iceoryx2 services of one plant instance and their settings (`docs/protocol.md`).
//!
//! | service | pattern | payload | settings |
//! |---|---|---|---|
//! | `qrm/<i>/sensors` | pub-sub | [`SensorSample`] | history 0, max buffer 16, safe overflow, 1 publisher, 16 subscribers |
//! | `qrm/<i>/cmd/road` | pub-sub | [`RoadCommand`] | history 0, max buffer 16, safe overflow, 4 publishers, 4 subscribers |
//! | `qrm/<i>/cmd/damper` | pub-sub | [`DamperCommand`] | as `cmd/road` |
//! | `qrm/<i>/stats` | pub-sub | [`LatencySnapshot`] | history 1, max buffer 4, safe overflow, 1 publisher, 16 subscribers |
//! | `qrm/<i>/tick` | event | - | 2 notifiers, 16 listeners |
//!
//! The plant creates every service; clients open them and must not ask for
//! more than these. Samples and commands have latest-value semantics: a
//! subscriber with buffer 1 and safe overflow always holds the newest, and
//! no publisher ever blocks. A recorder that needs every sample opens its
//! own subscriber with a buffer up to 16. The plant's own command
//! subscribers have buffer 16 and are drained at every look: it acts on the
//! newest command and counts every one.

use std::fmt;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;

use crate::wire::{DamperCommand, LatencySnapshot, RoadCommand, SensorSample};

/// Publishers allowed on each command service (a rig, a controller, spares
/// so a second one is seen and refused by the plant rather than by iceoryx2).
pub const MAX_COMMAND_PUBLISHERS: usize = 4;
/// Subscribers allowed on `sensors` and `stats`.
pub const MAX_SUBSCRIBERS: usize = 16;
/// Largest subscriber buffer a client may ask for.
pub const MAX_BUFFER: usize = 16;
/// Nodes that may use one service.
pub const MAX_NODES: usize = 40;

/// A publisher of `T` on an `ipc` service.
pub type Pub<T> = Publisher<ipc::Service, T, ()>;
/// A subscriber of `T` on an `ipc` service.
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// Why a service could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The instance name is not usable in a service name.
    #[error(
        "ServiceError::InvalidInstance: `{0}`: an instance name is 1 to 64 of A-Z a-z 0-9 _ -"
    )]
    InvalidInstance(String),
    /// Another plant is running on this instance.
    #[error("ServiceError::PlantRunning: another plant is already running on instance `{instance}`: `{holder}` holds the one publisher slot of qrm/{instance}/sensors; stop it or choose another --instance")]
    PlantRunning {
        /// The instance.
        instance: String,
        /// The running plant's publisher name (`qrm-plant pid N`).
        holder: String,
    },
    /// No plant is running on this instance.
    #[error("ServiceError::NoPlant: no plant is running on instance `{0}` (start `qrm plant --instance {0}` first)")]
    NoPlant(String),
    /// An iceoryx2 call failed.
    #[error("ServiceError::Iceoryx: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
}

fn iox<E: fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> ServiceError {
    let what = what.into();
    move |e| ServiceError::Iceoryx {
        what,
        detail: format!("{e:?}"),
    }
}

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
    let node_name: NodeName = name.try_into().map_err(iox(format!("node name {name}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(iox("create node"))
}

/// The plant's side of an instance: it creates every service.
pub struct PlantPorts {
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
    /// The service names.
    pub names: ServiceNames,
    road_svc: CommandService<RoadCommand>,
    damper_svc: CommandService<DamperCommand>,
    // Declared last: ports drop before their node.
    _node: Node<ipc::Service>,
}

type CommandService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

impl PlantPorts {
    /// Publishers connected to `cmd/road`.
    pub fn road_publishers(&self) -> usize {
        self.road_svc.dynamic_config().number_of_publishers()
    }

    /// Publishers connected to `cmd/damper`.
    pub fn damper_publishers(&self) -> usize {
        self.damper_svc.dynamic_config().number_of_publishers()
    }
}

impl PlantPorts {
    /// Creates (or takes over) the services of `instance`. A crashed plant's
    /// node and ports are cleaned on the way (iceoryx2's dead-node cleanup on
    /// node creation); a live plant on the same instance is refused.
    pub fn create(instance: &str) -> Result<PlantPorts, ServiceError> {
        let names = ServiceNames::new(instance)?;
        let node = node(&format!("qrm-plant-{instance}"))?;
        // Open or create: the services of a killed plant live on while a
        // client still has them open, and the new plant takes them over, so
        // waiting clients resume without reconnecting. A live plant is
        // detected by the single publisher slot on `sensors`.
        let sensors_svc = node
            .service_builder(&service_name(&names.sensors)?)
            .publish_subscribe::<SensorSample>()
            .history_size(0)
            .subscriber_max_buffer_size(MAX_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .max_publishers(1)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(iox(format!("create {}", names.sensors)))?;
        let sensors = sensors_publisher(&sensors_svc, instance)?;
        let road_svc = command_service::<RoadCommand>(&node, &names.road)?;
        let damper_svc = command_service::<DamperCommand>(&node, &names.damper)?;
        let stats_svc = node
            .service_builder(&service_name(&names.stats)?)
            .publish_subscribe::<LatencySnapshot>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .enable_safe_overflow(true)
            .max_publishers(1)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(iox(format!("create {}", names.stats)))?;
        let tick_svc = node
            .service_builder(&service_name(&names.tick)?)
            .event()
            .max_notifiers(2)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(iox(format!("create {}", names.tick)))?;
        Ok(PlantPorts {
            sensors,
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
            names,
            road_svc,
            damper_svc,
            _node: node,
        })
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
    svc.publisher_builder()
        .name(&me)
        .create()
        .map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => {
                let mut holder = String::from("an unnamed publisher");
                svc.dynamic_config().list_publishers(|d| {
                    holder = d.publisher_name.to_string();
                    CallbackProgression::Stop
                });
                ServiceError::PlantRunning {
                    instance: instance.to_string(),
                    holder,
                }
            }
            other => iox("sensors publisher")(other),
        })
}

fn command_service<T: ZeroCopySend + fmt::Debug + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<CommandService<T>, ServiceError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(MAX_BUFFER)
        .enable_safe_overflow(true)
        .max_publishers(MAX_COMMAND_PUBLISHERS)
        .max_subscribers(4)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(iox(format!("create {name}")))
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
        let names = ServiceNames::new(instance)?;
        let node = node(node_name)?;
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
