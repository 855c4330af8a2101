//! The wire protocol, version 2 (`docs/protocol.md`).
//!
//! Every payload is `#[repr(C)]`, fixed size, made of `u32`/`u64`/`f64` only
//! with explicit padding, starts with `version` and `flags`, and carries an
//! iceoryx2 type name with the protocol version in it (`qrm::SensorSampleV2`),
//! which the Python and C twins declare too. iceoryx2 checks name, size and
//! alignment, not layout: the tests pin every offset.

use iceoryx2::prelude::ZeroCopySend;

/// The protocol version in every payload's `version` field.
pub const PROTOCOL_VERSION: u32 = 2;

/// Samples a client waits, after its first command on a source, for the
/// plant to show it as the source's owner; past them, its commands are
/// not being applied and the client fails naming the owner.
pub const OWNERSHIP_GRACE_SAMPLES: u64 = 200;

/// Bits of [`SensorSample::flags`].
pub mod sensor_flags {
    /// The tire touches the plate.
    pub const CONTACT: u32 = 1 << 0;
    /// The bristle slides (or the tire is airborne).
    pub const SLIP: u32 = 1 << 1;
    /// At least one overrun since the previous sample.
    pub const OVERRUN: u32 = 1 << 2;
    /// A command source is in fallback (no fresh command within its timeout).
    pub const FALLBACK: u32 = 1 << 3;
    /// A command was clamped or rejected by a limit since the previous sample.
    pub const LIMIT: u32 = 1 << 4;
    /// The plant has tripped its e-stop and stopped stepping.
    pub const ESTOP: u32 = 1 << 5;
    /// The plant runs in lockstep (commands answering sample k act over step k);
    /// clear in realtime (they act over step k + 1).
    pub const LOCKSTEP: u32 = 1 << 6;
    /// The last sample of the run: the plant stops after it.
    pub const FINAL: u32 = 1 << 7;
    /// A live-tuning change acts from this sample's step on (the first
    /// sample computed with the new value).
    pub const TUNED: u32 = 1 << 8;
    /// The road owner is a relay (`qrm link`): its commands come from a
    /// client on another host, whose own publisher id the sample cannot
    /// name. That client knows its commands are the ones applied by
    /// `road_seq` (see docs/protocol.md, "Across hosts").
    pub const ROAD_OWNER_RELAYED: u32 = 1 << 9;
    /// The damper owner is a relay (as [`ROAD_OWNER_RELAYED`]).
    pub const DAMPER_OWNER_RELAYED: u32 = 1 << 10;
    /// Bits 16-23: the damper's injected delay in steps (lockstep
    /// `--delay-steps`, see [`delay_steps`]).
    pub const DELAY_DAMPER_SHIFT: u32 = 16;
    /// Bits 24-31: the road's injected delay in steps.
    pub const DELAY_ROAD_SHIFT: u32 = 24;
    /// The largest injected delay the flags carry \[steps\].
    pub const MAX_DELAY_STEPS: u32 = 0xff;

    /// The injected delays in force, `(road, damper)` \[steps\]: in lockstep
    /// a command answering sample k acts over step k + delay (0: today's
    /// lockstep, k itself).
    #[inline]
    pub const fn delay_steps(flags: u32) -> (u32, u32) {
        (
            (flags >> DELAY_ROAD_SHIFT) & MAX_DELAY_STEPS,
            (flags >> DELAY_DAMPER_SHIFT) & MAX_DELAY_STEPS,
        )
    }

    /// The flag bits that carry `(road, damper)` delays (each at most
    /// [`MAX_DELAY_STEPS`]).
    #[inline]
    pub const fn delay_bits(road: u32, damper: u32) -> u32 {
        ((road & MAX_DELAY_STEPS) << DELAY_ROAD_SHIFT)
            | ((damper & MAX_DELAY_STEPS) << DELAY_DAMPER_SHIFT)
    }
}

/// Bits of the command payloads' `flags`.
pub mod command_flags {
    /// Ask the plant to trip its e-stop.
    pub const ESTOP_REQUEST: u32 = 1 << 0;
    /// Take the source over from its live owner (`--take-over`): the plant
    /// applies this publisher's commands from now on, and the samples name it.
    pub const TAKE_OVER: u32 = 1 << 1;
}

/// One sensor sample: the plant at the start of step `step` (time `sim_time_ns`).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("qrm::SensorSampleV2")]
#[repr(C)]
pub struct SensorSample {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`sensor_flags`].
    pub flags: u32,
    /// Sample index k; a command answering it carries `answers_step = k`.
    pub step: u64,
    /// Sim time k dt \[ns\].
    pub sim_time_ns: u64,
    /// CLOCK_MONOTONIC when the plant published it \[ns\].
    pub publish_time_ns: u64,
    /// The plant's step dt \[ns\].
    pub dt_ns: u64,
    /// Chassis displacement z \[m\].
    pub z_m: f64,
    /// Trailing-arm angle beta \[rad\].
    pub beta_rad: f64,
    /// Wheel angle phi \[rad\].
    pub phi_rad: f64,
    /// Chassis velocity \[m/s\].
    pub z_dot_m_s: f64,
    /// Arm angular velocity \[rad/s\].
    pub beta_dot_rad_s: f64,
    /// Wheel angular velocity \[rad/s\].
    pub phi_dot_rad_s: f64,
    /// Bristle deflection \[m\].
    pub delta_m: f64,
    /// Chassis acceleration \[m/s²\].
    pub z_ddot_m_s2: f64,
    /// Vertical tire force \[N\].
    pub fz_n: f64,
    /// Longitudinal tire force \[N\].
    pub fx_n: f64,
    /// Plate displacement at this instant \[m\].
    pub u_m: f64,
    /// Plate velocity \[m/s\].
    pub u_dot_m_s: f64,
    /// Active torque applied over the step that ended here \[N m\].
    pub t_a_nm: f64,
    /// `seq` of the road command applied over that step (0: internal road).
    pub road_seq: u64,
    /// `seq` of the damper command applied over that step (0: internal controller).
    pub damper_seq: u64,
    /// Overruns counted so far.
    pub overruns: u64,
    /// The road source's owner: the `UniquePublisherId` (iceoryx2) of the
    /// publisher whose commands the plant applies, low 64 bits (0 and 0: no owner).
    pub road_owner_lo: u64,
    /// High 64 bits of the road owner's id.
    pub road_owner_hi: u64,
    /// The damper source's owner, low 64 bits (as `road_owner_lo`).
    pub damper_owner_lo: u64,
    /// High 64 bits of the damper owner's id.
    pub damper_owner_hi: u64,
    /// Process id of the road owner (0: no owner or not known).
    pub road_owner_pid: u32,
    /// Process id of the damper owner (0: no owner or not known).
    pub damper_owner_pid: u32,
}

/// A road (rig plate) command from the emulated hydro-pulse rig.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("qrm::RoadCommandV2")]
#[repr(C)]
pub struct RoadCommand {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`command_flags`].
    pub flags: u32,
    /// Sender's sequence number, from 1, increasing by 1 per command.
    pub seq: u64,
    /// The sample this command answers.
    pub answers_step: u64,
    /// Sim time `u_m` refers to \[ns\]; the plant applies
    /// `u_m + u_dot_m_s (t_k - sim_time_ns)` at the step it uses it.
    pub sim_time_ns: u64,
    /// CLOCK_MONOTONIC when sent \[ns\].
    pub sent_time_ns: u64,
    /// Plate displacement \[m\].
    pub u_m: f64,
    /// Plate velocity \[m/s\].
    pub u_dot_m_s: f64,
}

/// An active damping torque command from a controller.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("qrm::DamperCommandV2")]
#[repr(C)]
pub struct DamperCommand {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`command_flags`].
    pub flags: u32,
    /// Sender's sequence number, from 1, increasing by 1 per command.
    pub seq: u64,
    /// The sample this command answers.
    pub answers_step: u64,
    /// CLOCK_MONOTONIC when sent \[ns\].
    pub sent_time_ns: u64,
    /// Active torque on the arm, +beta sense \[N m\].
    pub t_a_nm: f64,
}

/// Fixed percentiles of one histogram.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("qrm::HistogramSummaryV2")]
#[repr(C)]
pub struct HistogramSummary {
    /// Values recorded.
    pub count: u64,
    /// Median \[ns or steps\].
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// 99.99th percentile.
    pub p9999: u64,
    /// Largest value.
    pub max: u64,
    /// Mean.
    pub mean: f64,
}

/// Number of histograms in a [`LatencySnapshot`], in [`HISTOGRAM_NAMES`] order.
pub const HISTOGRAMS: usize = 7;

/// The histograms' names in [`LatencySnapshot::histograms`] order.
pub const HISTOGRAM_NAMES: [&str; HISTOGRAMS] = [
    "wakeup_latency_ns",
    "wakeup_latency_corrected_ns",
    "compute_ns",
    "round_trip_road_ns",
    "round_trip_damper_ns",
    "command_age_road_steps",
    "command_age_damper_steps",
];

/// The plant's live statistics, about 10 per second on `stats`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("qrm::LatencySnapshotV2")]
#[repr(C)]
pub struct LatencySnapshot {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`sensor_flags`] of the latest sample.
    pub flags: u32,
    /// Steps taken.
    pub step: u64,
    /// Sim time \[ns\].
    pub sim_time_ns: u64,
    /// CLOCK_MONOTONIC when published \[ns\].
    pub publish_time_ns: u64,
    /// Steps per wall-clock second since the previous snapshot.
    pub rate_hz: f64,
    /// Overruns so far.
    pub overruns: u64,
    /// Deadlines skipped by the overrun policy so far.
    pub skipped: u64,
    /// Command faults so far (timeouts, rejected commands).
    pub faults: u64,
    /// Summaries in [`HISTOGRAM_NAMES`] order.
    pub histograms: [HistogramSummary; HISTOGRAMS],
}

impl SensorSample {
    /// A sample with the version set.
    pub fn new() -> Self {
        SensorSample {
            version: PROTOCOL_VERSION,
            ..Default::default()
        }
    }

    /// The owner of the road source (0: none).
    pub fn road_owner(&self) -> u128 {
        join_id(self.road_owner_lo, self.road_owner_hi)
    }

    /// The owner of the damper source (0: none).
    pub fn damper_owner(&self) -> u128 {
        join_id(self.damper_owner_lo, self.damper_owner_hi)
    }
}

/// A publisher id as the two halves a sample carries (low, high).
pub fn split_id(id: u128) -> (u64, u64) {
    (id as u64, (id >> 64) as u64)
}

/// The publisher id of two halves (low, high).
pub fn join_id(lo: u64, hi: u64) -> u128 {
    (hi as u128) << 64 | lo as u128
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    // The layout is the protocol: these numbers are in docs/protocol.md and
    // in the Python and C twins.
    #[test]
    fn sensor_sample_layout() {
        assert_eq!(size_of::<SensorSample>(), 208);
        assert_eq!(align_of::<SensorSample>(), 8);
        assert_eq!(offset_of!(SensorSample, version), 0);
        assert_eq!(offset_of!(SensorSample, flags), 4);
        assert_eq!(offset_of!(SensorSample, step), 8);
        assert_eq!(offset_of!(SensorSample, sim_time_ns), 16);
        assert_eq!(offset_of!(SensorSample, publish_time_ns), 24);
        assert_eq!(offset_of!(SensorSample, dt_ns), 32);
        assert_eq!(offset_of!(SensorSample, z_m), 40);
        assert_eq!(offset_of!(SensorSample, delta_m), 88);
        assert_eq!(offset_of!(SensorSample, z_ddot_m_s2), 96);
        assert_eq!(offset_of!(SensorSample, u_m), 120);
        assert_eq!(offset_of!(SensorSample, t_a_nm), 136);
        assert_eq!(offset_of!(SensorSample, road_seq), 144);
        assert_eq!(offset_of!(SensorSample, damper_seq), 152);
        assert_eq!(offset_of!(SensorSample, overruns), 160);
        assert_eq!(offset_of!(SensorSample, road_owner_lo), 168);
        assert_eq!(offset_of!(SensorSample, road_owner_hi), 176);
        assert_eq!(offset_of!(SensorSample, damper_owner_lo), 184);
        assert_eq!(offset_of!(SensorSample, damper_owner_hi), 192);
        assert_eq!(offset_of!(SensorSample, road_owner_pid), 200);
        assert_eq!(offset_of!(SensorSample, damper_owner_pid), 204);
    }

    #[test]
    fn command_layouts() {
        assert_eq!(size_of::<RoadCommand>(), 56);
        assert_eq!(offset_of!(RoadCommand, seq), 8);
        assert_eq!(offset_of!(RoadCommand, answers_step), 16);
        assert_eq!(offset_of!(RoadCommand, sim_time_ns), 24);
        assert_eq!(offset_of!(RoadCommand, sent_time_ns), 32);
        assert_eq!(offset_of!(RoadCommand, u_m), 40);
        assert_eq!(offset_of!(RoadCommand, u_dot_m_s), 48);
        assert_eq!(size_of::<DamperCommand>(), 40);
        assert_eq!(offset_of!(DamperCommand, seq), 8);
        assert_eq!(offset_of!(DamperCommand, answers_step), 16);
        assert_eq!(offset_of!(DamperCommand, sent_time_ns), 24);
        assert_eq!(offset_of!(DamperCommand, t_a_nm), 32);
    }

    #[test]
    fn snapshot_layout() {
        assert_eq!(size_of::<HistogramSummary>(), 64);
        assert_eq!(offset_of!(LatencySnapshot, histograms), 64);
        assert_eq!(size_of::<LatencySnapshot>(), 64 + 64 * HISTOGRAMS);
    }

    #[test]
    fn owner_ids_split_and_join() {
        let id = 0x0123_4567_89ab_cdef_fedc_ba98_7654_3210_u128;
        let (lo, hi) = split_id(id);
        assert_eq!((lo, hi), (0xfedc_ba98_7654_3210, 0x0123_4567_89ab_cdef));
        assert_eq!(join_id(lo, hi), id);
    }

    #[test]
    fn type_names_carry_the_version() {
        use iceoryx2::prelude::ZeroCopySend as _;
        unsafe {
            assert_eq!(SensorSample::type_name(), "qrm::SensorSampleV2");
            assert_eq!(RoadCommand::type_name(), "qrm::RoadCommandV2");
            assert_eq!(DamperCommand::type_name(), "qrm::DamperCommandV2");
            assert_eq!(LatencySnapshot::type_name(), "qrm::LatencySnapshotV2");
        }
    }
}
