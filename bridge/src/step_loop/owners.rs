//! Who owns each external source, as every sample says: the publisher whose
//! commands the plant applies, and its process. Resolved only when the owner
//! changes; an owner whose process died is released in the slack, so a restarted client is
//! taken at once rather than after the source's timeout.

use super::{StepLoop, Transport};
use crate::clock::Clock;
use crate::flight_log::StepSink;
use crate::wire::{sensor_flags, split_id, SensorSample};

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
}

impl<T: Transport, C: Clock, S: StepSink> StepLoop<'_, T, C, S> {
    /// After the answers are in: a changed owner is looked up (rare: a
    /// client starts, takes over or goes).
    #[inline]
    pub(super) fn note_owners(&mut self) {
        if self.road.intake.take_owner_change() {
            self.owners.road = self.resolve(self.road.intake.owner());
        }
        if self.damper.intake.take_owner_change() {
            self.owners.damper = self.resolve(self.damper.intake.owner());
        }
    }

    #[cold]
    fn resolve(&self, id: Option<u128>) -> Owner {
        match id {
            Some(id) => Owner {
                id,
                pid: self.ports.publisher_pid(id).unwrap_or(0),
                relayed: self.ports.publisher_relayed(id),
            },
            None => Owner::default(),
        }
    }

    /// Slack: an owner whose process is gone is released.
    pub(super) fn owners_check_due(&self, now_ns: u64) -> bool {
        now_ns >= self.owners.next_check_ns
            && (self.owners.road.id != 0 || self.owners.damper.id != 0)
    }

    /// Releases owners that are gone.
    pub(super) fn check_owners_alive(&mut self, now_ns: u64) {
        self.owners.next_check_ns = now_ns + LIVENESS_INTERVAL_NS;
        let gone = |o: &Owner| {
            o.id != 0
                && (self.ports.publisher_pid(o.id).is_none()
                    || (o.relayed && !self.ports.publisher_connected(o.id)))
        };
        if gone(&self.owners.road) {
            self.road.intake.release();
        }
        if gone(&self.owners.damper) {
            self.damper.intake.release();
        }
        self.note_owners();
    }
}
