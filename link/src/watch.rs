//! What the link expects next on this host, read off subscribers of its own
//! on the instance's services (the link's relay ports forward; these only
//! watch). A sample the link has just brought in is answered by the clients
//! here; a command it has just brought in is followed, in lockstep, by the
//! local plant's next sample. Neither raises an event, so the link polls
//! until it comes, or until its window ends.

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::*;
use qrm_protocol::ports::{ServiceNames, Sub, MAX_BUFFER};
use qrm_protocol::wire::{sensor_flags, DamperCommand, RoadCommand, SensorSample};

/// A publisher here that has not sent for this long is not waited for; a
/// lockstep sample brought in is looked after for as long.
const ACTIVE_FOR: Duration = Duration::from_secs(1);

/// What one look at a service found.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    /// Published by the link (it came from the other host).
    relayed: bool,
    /// Published by a process on this host.
    local: bool,
}

/// A subscriber on one service of the instance.
struct Probe<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> {
    name: String,
    sub: Option<Sub<T>>,
    /// When a process on this host last published on it.
    last_local: Option<Instant>,
    /// The newest payload published here.
    newest_local: Option<T>,
    /// The newest payload, from here or relayed.
    newest: Option<T>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Probe<T> {
    fn new(name: &str) -> Self {
        Probe {
            name: name.to_string(),
            sub: None,
            last_local: None,
            newest_local: None,
            newest: None,
        }
    }

    fn open_missing(&mut self, node: &Node<ipc::Service>) {
        if self.sub.is_some() {
            return;
        }
        let Ok(name) = ServiceName::new(&self.name) else {
            return;
        };
        // Open only: the link made the services at its start.
        self.sub = node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .open()
            .ok()
            .and_then(|s| s.subscriber_builder().buffer_size(MAX_BUFFER).create().ok());
    }

    /// Drains the queue.
    fn take(&mut self, link: &UniqueNodeId, now: Instant) -> Seen {
        let mut seen = Seen::default();
        let Some(sub) = &self.sub else {
            return seen;
        };
        while let Ok(Some(sample)) = sub.receive() {
            if sample.header().node_id() == *link {
                seen.relayed = true;
            } else {
                seen.local = true;
                self.newest_local = Some(*sample.payload());
            }
            self.newest = Some(*sample.payload());
        }
        if seen.local {
            self.last_local = Some(now);
        }
        seen
    }

    fn active(&self, now: Instant) -> bool {
        self.last_local.is_some_and(|t| now - t < ACTIVE_FOR)
    }
}

/// What the link waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Expect {
    Nothing,
    /// The answers of the clients here to a sample just brought in.
    Answers {
        road: bool,
        damper: bool,
    },
    /// A lockstep plant here: its next sample, after a command brought in.
    Sample,
}

/// The watch over the instance's services on this host.
pub(crate) struct Watch {
    sensors: Probe<SensorSample>,
    road: Probe<RoadCommand>,
    damper: Probe<DamperCommand>,
    expect: Expect,
    since: Instant,
    until: Instant,
    /// Lockstep: something went out to the other host; its answer comes back
    /// within a round trip, so the link polls for it rather than sleep
    /// (a wake-up costs more than the poll), until then.
    arrival_until: Option<Instant>,
    /// The last look found a sample brought in from the plant's host.
    sample_came_in: bool,
    /// A lockstep sample was brought in: its answers may come after the
    /// window (a client starting, or descheduled), and the plant repeats it
    /// only every 20 ms, so the link keeps looking, slowly, until then.
    late_answer_until: Option<Instant>,
}

/// The outcome of one look.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Look {
    /// Nothing awaited: the link may sleep.
    Idle,
    /// Still waiting, since this long.
    Waiting(Duration),
    /// What was awaited came (and must be forwarded now).
    Came,
    /// The window ran out.
    Expired,
}

impl Watch {
    pub(crate) fn new(names: &ServiceNames) -> Self {
        let now = Instant::now();
        Watch {
            sensors: Probe::new(&names.sensors),
            road: Probe::new(&names.road),
            damper: Probe::new(&names.damper),
            expect: Expect::Nothing,
            since: now,
            until: now,
            arrival_until: None,
            sample_came_in: false,
            late_answer_until: None,
        }
    }

    pub(crate) fn open_missing(&mut self, node: &Node<ipc::Service>) {
        self.sensors.open_missing(node);
        self.road.open_missing(node);
        self.damper.open_missing(node);
    }

    /// Looks at every service, after the link has propagated: what it brought
    /// in may start a wait of `window`.
    pub(crate) fn look(&mut self, link: &UniqueNodeId, window: Duration) -> Look {
        let now = Instant::now();
        let sensors = self.sensors.take(link, now);
        let road = self.road.take(link, now);
        let damper = self.damper.take(link, now);
        let lockstep = self
            .sensors
            .newest
            .is_some_and(|s| s.flags & sensor_flags::LOCKSTEP != 0);
        self.sample_came_in = sensors.relayed;
        // A sample came from the plant's host: the clients here answer it.
        if sensors.relayed {
            if lockstep {
                self.late_answer_until = Some(now + ACTIVE_FOR);
            }
            let (r, d) = (self.road.active(now), self.damper.active(now));
            if r || d {
                self.start(Expect::Answers { road: r, damper: d }, now, window);
            }
        }
        // A command came from the clients' host: a lockstep plant here
        // answers with its next sample at once (a realtime one at its deadline,
        // which its `tick` announces).
        let lockstep_here = self
            .sensors
            .newest_local
            .is_some_and(|s| s.flags & sensor_flags::LOCKSTEP != 0);
        if (road.relayed || damper.relayed) && lockstep_here && self.sensors.active(now) {
            self.start(Expect::Sample, now, window);
        }
        let local = sensors.local || road.local || damper.local;
        if local && lockstep {
            self.arrival_until = Some(now + window);
        }
        match self.expect {
            // Whatever was published here goes out at once.
            Expect::Nothing if local => Look::Came,
            Expect::Nothing => Look::Idle,
            Expect::Answers { road: r, damper: d } => {
                let r = r && !road.local;
                let d = d && !damper.local;
                if !r && !d {
                    self.expect = Expect::Nothing;
                    Look::Came
                } else {
                    self.expect = Expect::Answers { road: r, damper: d };
                    self.waiting(now)
                }
            }
            Expect::Sample => {
                if sensors.local {
                    self.expect = Expect::Nothing;
                    Look::Came
                } else {
                    self.waiting(now)
                }
            }
        }
    }

    /// The last look found a sample brought in from the plant's host (now
    /// readable here: time to ring `tick`).
    pub(crate) fn sample_came_in(&self) -> bool {
        self.sample_came_in
    }

    /// Lockstep: a sample brought in lately may still be waiting for its
    /// answers here (look every millisecond).
    pub(crate) fn late_answer_due(&mut self) -> bool {
        still_due(&mut self.late_answer_until)
    }

    /// Lockstep: an answer from the other host is due (poll for it).
    pub(crate) fn arrival_due(&mut self) -> bool {
        still_due(&mut self.arrival_until)
    }

    /// What was due from the other host came.
    pub(crate) fn arrived(&mut self) {
        self.arrival_until = None;
    }

    fn start(&mut self, what: Expect, now: Instant, window: Duration) {
        self.expect = what;
        self.since = now;
        self.until = now + window;
    }

    fn waiting(&mut self, now: Instant) -> Look {
        if now >= self.until {
            self.expect = Expect::Nothing;
            Look::Expired
        } else {
            Look::Waiting(now - self.since)
        }
    }
}

/// A deadline not reached yet; one that passed is cleared.
fn still_due(until: &mut Option<Instant>) -> bool {
    match *until {
        Some(t) if Instant::now() < t => true,
        Some(_) => {
            *until = None;
            false
        }
        None => false,
    }
}
