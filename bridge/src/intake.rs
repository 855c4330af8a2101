//! Command intake of one source: which payloads are taken as the source's
//! newest command, and which are dropped and counted, as `docs/protocol.md` describes.
//!
//! A payload is dropped when its `version` is not ours (one log line per
//! source, not one per step), when it comes from a second publisher while
//! the first one is alive, when its `seq` repeats the previous one, when its
//! `answers_step` goes back, or when it answers a sample not published yet.
//! A well-formed payload with NaN or infinite values still answers its
//! sample (lockstep goes on) but is rejected: the last valid command holds.
//! An e-stop request is obeyed from any publisher of the right version,
//! owner or not, and on the service of an internal source too. A second
//! publisher becomes the owner only with `TAKE_OVER`.

use crate::safety::SourceCounts;
use crate::words::SourceKind;
use qrm_protocol::ports::publisher_pid;
use qrm_protocol::wire::{command_flags, DamperCommand, RoadCommand, PROTOCOL_VERSION};

/// The fields every command payload shares.
pub trait Command: Copy {
    /// `version`.
    fn version(&self) -> u32;
    /// `flags`.
    fn flags(&self) -> u32;
    /// `seq`.
    fn seq(&self) -> u64;
    /// `answers_step`.
    fn answers_step(&self) -> u64;
    /// `sent_time_ns`.
    fn sent_time_ns(&self) -> u64;
    /// Every value finite.
    fn is_finite(&self) -> bool;
}

impl Command for RoadCommand {
    fn version(&self) -> u32 {
        self.version
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn answers_step(&self) -> u64 {
        self.answers_step
    }
    fn sent_time_ns(&self) -> u64 {
        self.sent_time_ns
    }
    fn is_finite(&self) -> bool {
        self.u_m.is_finite() && self.u_dot_m_s.is_finite()
    }
}

impl Command for DamperCommand {
    fn version(&self) -> u32 {
        self.version
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn answers_step(&self) -> u64 {
        self.answers_step
    }
    fn sent_time_ns(&self) -> u64 {
        self.sent_time_ns
    }
    fn is_finite(&self) -> bool {
        self.t_a_nm.is_finite()
    }
}

/// A command as the plant saw it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observed<T> {
    /// The payload.
    pub cmd: T,
    /// When it arrived, as well as the plant can tell \[ns\].
    pub seen_ns: u64,
}

/// An e-stop request as the plant took it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EstopRequest {
    /// The request's `seq`.
    pub seq: u64,
    /// Its publisher.
    pub origin: u128,
    /// It came from the source's owner (or the source had none).
    pub from_owner: bool,
}

/// The intake state of one source.
#[derive(Debug, Clone)]
pub struct SourceIntake<T> {
    /// Which source, for messages.
    pub kind: SourceKind,
    /// The newest accepted command not yet applied.
    pub pending: Option<Observed<T>>,
    /// The newest `answers_step` of any well-formed command (lockstep waits on it).
    pub answered: Option<u64>,
    /// The first e-stop request received.
    pub estop_request: Option<EstopRequest>,
    /// When the newest accepted command arrived \[ns\].
    pub last_fresh_ns: Option<u64>,
    /// Counters.
    pub counts: SourceCounts,
    owner: Option<u128>,
    owner_changed: bool,
    last_seq: Option<u64>,
    last_answers: Option<u64>,
    warned_version: bool,
    warned_foreign: bool,
    warned_reopened: bool,
    warned_internal: bool,
}

impl<T: Command> SourceIntake<T> {
    /// A source that has sent nothing yet.
    pub fn new(kind: SourceKind) -> Self {
        SourceIntake {
            kind,
            pending: None,
            answered: None,
            estop_request: None,
            last_fresh_ns: None,
            counts: SourceCounts::default(),
            owner: None,
            owner_changed: false,
            last_seq: None,
            last_answers: None,
            warned_version: false,
            warned_foreign: false,
            warned_reopened: false,
            warned_internal: false,
        }
    }

    /// Offers one payload from publisher `origin`, seen at `now`; `busy`:
    /// the plant was polling until `now` (else the send time bounds the arrival).
    #[inline]
    pub fn offer(&mut self, c: T, origin: u128, now: u64, busy: bool, published_up_to: u64) {
        if !self.admit(&c, origin) {
            return;
        }
        if let Some(owner) = self.owner {
            if owner != origin {
                if c.flags() & command_flags::TAKE_OVER == 0 {
                    self.foreign(origin, owner);
                    return;
                }
                self.take_over(origin, owner);
            }
        }
        if self.last_seq == Some(c.seq()) {
            self.counts.duplicate += 1;
            return;
        }
        if self.last_answers.is_some_and(|a| c.answers_step() < a) {
            self.counts.out_of_order += 1;
            return;
        }
        if c.answers_step() > published_up_to {
            self.counts.from_the_future += 1;
            return;
        }
        if self.owner != Some(origin) {
            self.owner = Some(origin);
            self.owner_changed = true;
        }
        self.last_seq = Some(c.seq());
        self.last_answers = Some(c.answers_step());
        self.answered = Some(
            self.answered
                .map_or(c.answers_step(), |a| a.max(c.answers_step())),
        );
        if !c.is_finite() {
            self.counts.non_finite += 1;
            return;
        }
        self.counts.accepted += 1;
        let seen_ns = if busy { now } else { c.sent_time_ns().min(now) };
        self.pending = Some(Observed { cmd: c, seen_ns });
        self.last_fresh_ns = Some(now);
    }

    /// A payload on the service of a source the plant runs itself (the
    /// scenario's road, the internal controller): only an e-stop request is
    /// acted on; everything else is counted as `to_internal_source`.
    pub fn offer_to_internal(&mut self, c: T, origin: u128) {
        if !self.admit(&c, origin) {
            return;
        }
        self.counts.to_internal_source += 1;
        if !self.warned_internal {
            self.warned_internal = true;
            crate::note!(
                "qrm plant: commands arrive on cmd/{} but this run's {} source is internal: they are \
                 ignored (counts.{}.to_internal_source); an e-stop request among them is obeyed",
                self.kind, self.kind, self.kind
            );
        }
    }

    /// Counts the payload, drops it if its version is not ours, and notes an
    /// e-stop request, which is obeyed from any publisher, owner or not.
    #[inline]
    fn admit(&mut self, c: &T, origin: u128) -> bool {
        self.counts.received += 1;
        if c.version() != PROTOCOL_VERSION {
            self.counts.wrong_version += 1;
            if !self.warned_version {
                self.warned_version = true;
                crate::note!(
                    "qrm plant: dropping {} commands of protocol version {} (this plant speaks {PROTOCOL_VERSION}); \
                     all of them are counted in summary.json counts.{}.wrong_version",
                    self.kind,
                    c.version(),
                    self.kind
                );
            }
            return false;
        }
        if c.flags() & command_flags::ESTOP_REQUEST != 0 {
            self.counts.estop_requests += 1;
            let from_owner = self.owner.is_none_or(|o| o == origin);
            self.estop_request.get_or_insert(EstopRequest {
                seq: c.seq(),
                origin,
                from_owner,
            });
        }
        true
    }

    #[cold]
    fn foreign(&mut self, origin: u128, owner: u128) {
        let pid = publisher_pid(origin);
        if pid != 0 && pid == publisher_pid(owner) {
            // One process, a second publisher: a relay (`qrm link`)
            // reopening its bridge, not a second client. Its old port goes
            // at once, and the owner check then releases the source.
            self.counts.reopened_publisher += 1;
            if !self.warned_reopened {
                self.warned_reopened = true;
                crate::note!(
                    "qrm plant: process {pid}, the {} source's owner, sends from a new publisher \
                     (a `qrm link` reopening its bridge?); taken once the old one is gone \
                     (counts.{}.reopened_publisher)",
                    self.kind,
                    self.kind
                );
            }
            return;
        }
        self.counts.foreign_publisher += 1;
        if !self.warned_foreign {
            self.warned_foreign = true;
            crate::note!(
                "qrm plant: a second {} publisher (process {}) is sending while the owner (process {}) is \
                 alive; its commands are dropped (counts.{}.foreign_publisher) and the samples name the \
                 owner, so its client stops; `--take-over` takes a source over",
                self.kind,
                publisher_pid(origin),
                publisher_pid(owner),
                self.kind
            );
        }
    }

    #[cold]
    fn take_over(&mut self, origin: u128, owner: u128) {
        self.counts.taken_over += 1;
        crate::note!(
            "qrm plant: process {} takes the {} source over from process {} (counts.{}.taken_over)",
            publisher_pid(origin),
            self.kind,
            publisher_pid(owner),
            self.kind
        );
        self.owner = Some(origin);
        self.owner_changed = true;
        self.last_seq = None;
        self.last_answers = None;
    }

    /// The publisher whose commands are applied, if any.
    pub fn owner(&self) -> Option<u128> {
        self.owner
    }

    /// The owner changed since the last call.
    #[inline]
    pub fn take_owner_change(&mut self) -> bool {
        std::mem::take(&mut self.owner_changed)
    }

    /// The source fell silent past its timeout: forget its publisher so a
    /// new one (a restarted controller) is taken.
    pub fn release(&mut self) {
        if self.owner.take().is_some() {
            self.owner_changed = true;
        }
        self.last_seq = None;
    }

    /// Lockstep: the source has answered sample `k`.
    pub fn has_answered(&self, k: u64) -> bool {
        self.answered.is_some_and(|a| a >= k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(seq: u64, answers: u64, t: f64) -> DamperCommand {
        DamperCommand {
            version: PROTOCOL_VERSION,
            flags: 0,
            seq,
            answers_step: answers,
            sent_time_ns: 5,
            t_a_nm: t,
        }
    }

    #[test]
    fn drops_and_counts_each_kind() {
        let mut s = SourceIntake::<DamperCommand>::new(SourceKind::Damper);
        s.offer(cmd(1, 0, 1.0), 7, 10, true, 3);
        assert_eq!(s.pending.unwrap().cmd.t_a_nm, 1.0);
        s.offer(cmd(1, 1, 2.0), 7, 11, true, 3); // same seq
        s.offer(cmd(2, 5, 2.0), 7, 11, true, 3); // from the future
        s.offer(
            DamperCommand {
                version: PROTOCOL_VERSION + 1,
                ..cmd(3, 1, 2.0)
            },
            7,
            11,
            true,
            3,
        );
        s.offer(cmd(4, 1, 2.0), 8, 11, true, 3); // second publisher
        s.offer(cmd(5, 2, f64::NAN), 7, 12, true, 3); // answers, but rejected
        assert_eq!(s.pending.unwrap().cmd.t_a_nm, 1.0);
        assert!(s.has_answered(2));
        s.offer(cmd(6, 1, 3.0), 7, 13, true, 3); // answers_step went back
        let c = s.counts;
        assert_eq!(
            (
                c.received,
                c.accepted,
                c.duplicate,
                c.from_the_future,
                c.wrong_version,
                c.foreign_publisher,
                c.non_finite,
                c.out_of_order
            ),
            (7, 1, 1, 1, 1, 1, 1, 1)
        );
        // After a timeout a new publisher is taken, its seq starting again.
        s.release();
        s.offer(cmd(1, 3, 4.0), 8, 20, false, 3);
        assert_eq!(s.pending.unwrap().cmd.t_a_nm, 4.0);
        assert_eq!(
            s.pending.unwrap().seen_ns,
            5,
            "seen after a sleep: the send time bounds the arrival"
        );
    }

    #[test]
    fn estop_requests_are_noted() {
        let mut s = SourceIntake::<DamperCommand>::new(SourceKind::Damper);
        s.offer(
            DamperCommand {
                flags: command_flags::ESTOP_REQUEST,
                ..cmd(9, 0, 0.0)
            },
            1,
            1,
            true,
            0,
        );
        assert_eq!(s.estop_request.map(|r| r.seq), Some(9));
        assert_eq!(s.counts.estop_requests, 1);
    }

    #[test]
    fn any_publisher_may_request_the_estop() {
        let mut s = SourceIntake::<DamperCommand>::new(SourceKind::Damper);
        s.offer(cmd(1, 0, 1.0), 7, 10, true, 3);
        s.offer(
            DamperCommand {
                flags: command_flags::ESTOP_REQUEST,
                ..cmd(1, 0, 0.0)
            },
            8,
            11,
            true,
            3,
        );
        let r = s.estop_request.expect("a foreign request is obeyed");
        assert_eq!((r.seq, r.origin, r.from_owner), (1, 8, false));
        assert_eq!(s.counts.foreign_publisher, 1, "its torque is still dropped");
        // On an internal source's service, too.
        let mut i = SourceIntake::<DamperCommand>::new(SourceKind::Damper);
        i.offer_to_internal(cmd(1, 0, 1.0), 9);
        assert!(i.estop_request.is_none());
        i.offer_to_internal(
            DamperCommand {
                flags: command_flags::ESTOP_REQUEST,
                ..cmd(2, 0, 0.0)
            },
            9,
        );
        assert_eq!(i.estop_request.map(|r| r.origin), Some(9));
        assert_eq!(i.counts.to_internal_source, 2);
        assert!(i.pending.is_none());
    }

    #[test]
    fn take_over_is_explicit() {
        let mut s = SourceIntake::<DamperCommand>::new(SourceKind::Damper);
        s.offer(cmd(1, 0, 1.0), 7, 10, true, 3);
        assert!(s.take_owner_change());
        assert_eq!(s.owner(), Some(7));
        s.offer(
            DamperCommand {
                flags: command_flags::TAKE_OVER,
                ..cmd(1, 1, 2.0)
            },
            8,
            11,
            true,
            3,
        );
        assert_eq!(s.owner(), Some(8));
        assert!(s.take_owner_change());
        assert_eq!(s.pending.unwrap().cmd.t_a_nm, 2.0);
        s.offer(cmd(2, 2, 3.0), 7, 12, true, 3);
        assert_eq!(
            s.pending.unwrap().cmd.t_a_nm,
            2.0,
            "the old owner is dropped"
        );
        assert_eq!((s.counts.taken_over, s.counts.foreign_publisher), (1, 1));
        s.release();
        assert!(s.take_owner_change() && s.owner().is_none());
    }
}
