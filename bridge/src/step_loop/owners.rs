//! Who owns each external source, as every sample says: the publisher whose
//! commands the plant applies, and its process. Resolved only when the owner
//! changes; an owner whose process died is released in the slack, so a
//! restarted client is taken at once rather than after the source's timeout.

use qrm_protocol::wire::{sensor_flags, split_id, SensorSample};

use super::sources::Sources;
use super::transport::Transport;

/// How often the slack checks that each owner is still alive \[ns\].
const LIVENESS_INTERVAL_NS: u64 = 10_000_000;

/// One source's owner as published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Owner {
    /// Its `UniquePublisherId` (0: none).
    pub id: u128,
    /// Its process (0: none or not known).
    pub pid: u32,
    /// It is a relay (`qrm link`) publishing for a client on another host.
    pub relayed: bool,
}

/// Both sources' owners.
#[derive(Debug, Clone, Copy, Default)]
pub struct Owners {
    /// `cmd/road`.
    pub road: Owner,
    /// `cmd/damper`.
    pub damper: Owner,
    next_check_ns: u64,
}

impl Owners {
    /// Writes the owners into a sample.
    #[inline]
    pub fn stamp(&self, s: &mut SensorSample) {
        (s.road_owner_lo, s.road_owner_hi) = split_id(self.road.id);
        (s.damper_owner_lo, s.damper_owner_hi) = split_id(self.damper.id);
        s.road_owner_pid = self.road.pid;
        s.damper_owner_pid = self.damper.pid;
        if self.road.relayed {
            s.flags |= sensor_flags::ROAD_OWNER_RELAYED;
        }
        if self.damper.relayed {
            s.flags |= sensor_flags::DAMPER_OWNER_RELAYED;
        }
    }

    /// After the answers are in: a changed owner is looked up (rare: a
    /// client starts, takes over or goes).
    #[inline]
    pub fn note_changes<T: Transport>(&mut self, ports: &T, sources: &mut Sources) {
        if sources.road.intake.take_owner_change() {
            self.road = resolve(ports, sources.road.intake.owner());
        }
        if sources.damper.intake.take_owner_change() {
            self.damper = resolve(ports, sources.damper.intake.owner());
        }
    }

    /// An owner is due for its liveness check.
    #[inline]
    pub fn check_due(&self, now_ns: u64) -> bool {
        now_ns >= self.next_check_ns && (self.road.id != 0 || self.damper.id != 0)
    }

    /// Releases the owners that are gone.
    pub fn check_alive<T: Transport>(&mut self, now_ns: u64, ports: &T, sources: &mut Sources) {
        self.next_check_ns = now_ns + LIVENESS_INTERVAL_NS;
        let gone = |o: &Owner| {
            o.id != 0
                && (ports.publisher_pid(o.id).is_none()
                    || (o.relayed && !ports.publisher_connected(o.id)))
        };
        if gone(&self.road) {
            sources.road.intake.release();
        }
        if gone(&self.damper) {
            sources.damper.intake.release();
        }
        self.note_changes(ports, sources);
    }
}

#[cold]
fn resolve<T: Transport>(ports: &T, id: Option<u128>) -> Owner {
    match id {
        Some(id) => Owner {
            id,
            pid: ports.publisher_pid(id).unwrap_or(0),
            relayed: ports.publisher_relayed(id),
        },
        None => Owner::default(),
    }
}
