//! The step loop (DESIGN §4): one code path for `realtime` and `lockstep`.
//!
//! Step k: wait (realtime: the deadline `t0 + k dt`; lockstep: every external
//! source's answer to sample k), take the newest valid command of each
//! source with `answers_step <= k`, integrate, publish sample k+1 and ring
//! `tick`, record. Nothing in the loop allocates; files are written by a
//! recorder thread fed through a bounded channel.

use std::sync::atomic::{AtomicBool, Ordering};

use qrm_plant::sim::hold_stages;
use qrm_plant::{InternalInputs, Plant, Sample, StageInputs};
use serde::Serialize;

use crate::clock::Clock;
use crate::pacing::{wait_until, Pace, PaceCounts, Pacer, PacerConfig, WaitStrategy};
use crate::records::{Hist, LatencyRecords};
use crate::services::PlantPorts;

/// The IPC side of the loop: the plant's services, or nothing offline.
pub trait Transport {
    /// Publishes a sample and rings `tick`; false if the transport refused it.
    fn publish_sample(&self, s: &SensorSample) -> bool;
    /// The next queued road command and its publisher's id, if any.
    fn take_road(&self) -> Option<(RoadCommand, u128)>;
    /// The next queued damper command and its publisher's id, if any.
    fn take_damper(&self) -> Option<(DamperCommand, u128)>;
    /// Publishes a stats snapshot.
    fn publish_stats(&self, s: &LatencySnapshot);
    /// Publishers on `cmd/road`.
    fn road_publishers(&self) -> usize;
    /// Publishers on `cmd/damper`.
    fn damper_publishers(&self) -> usize;
}

impl Transport for PlantPorts {
    #[inline]
    fn publish_sample(&self, s: &SensorSample) -> bool {
        let ok = self.sensors.send_copy(*s).is_ok();
        let _ = self.tick.notify();
        ok
    }
    #[inline]
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        self.road
            .receive()
            .ok()
            .flatten()
            .map(|s| (*s.payload(), s.origin().value()))
    }
    #[inline]
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        self.damper
            .receive()
            .ok()
            .flatten()
            .map(|s| (*s.payload(), s.origin().value()))
    }
    fn publish_stats(&self, s: &LatencySnapshot) {
        let _ = self.stats.send_copy(*s);
    }
    fn road_publishers(&self) -> usize {
        PlantPorts::road_publishers(self)
    }
    fn damper_publishers(&self) -> usize {
        PlantPorts::damper_publishers(self)
    }
}

/// No IPC at all: the offline run (`qrm simulate`), internal sources only.
#[derive(Debug, Clone, Copy, Default)]
pub struct Offline;

impl Transport for Offline {
    fn publish_sample(&self, _: &SensorSample) -> bool {
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        None
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        0
    }
}
use crate::intake::{Observed, SourceIntake};
use crate::safety::{
    check_abs, check_rate, Checked, Limits, PlateFallback, SourceCounts, Watchdog,
};
use crate::wire::{
    sensor_flags, DamperCommand, LatencySnapshot, RoadCommand, SensorSample, PROTOCOL_VERSION,
};

/// How the plant is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Paced by the wall clock; a command answering sample k acts over step k + 1.
    Realtime,
    /// No wall clock: each step waits for every external source's answer to
    /// sample k, which then acts over step k.
    Lockstep,
    /// No wall clock and no IPC (`qrm simulate`): internal sources only, as
    /// fast as possible; the same loop as lockstep.
    Offline,
}

/// Where an input comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The scenario's road or controller, inside the plant.
    Internal,
    /// Commands on `cmd/road` or `cmd/damper`.
    External,
}

/// What the loop needs to know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunConfig {
    /// Pacing mode.
    pub mode: Mode,
    /// Steps to run.
    pub steps: u64,
    /// Road source.
    pub road: Source,
    /// Damper source.
    pub damper: Source,
    /// Realtime pacing (period = the plant's dt).
    pub pacer: PacerConfig,
    /// Lockstep: longest wait for a source's answer \[ns\].
    pub lockstep_timeout_ns: u64,
    /// Interval of `stats` snapshots \[ns of wall time\].
    pub stats_interval_ns: u64,
    /// Realtime: the first deadline is this far after the start \[ns\].
    pub start_delay_ns: u64,
    /// Command limits and timeouts per source.
    pub limits: Limits,
    /// State limits that trip the e-stop.
    pub watchdog: Watchdog,
}

/// The command applied over one step, per source.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Applied {
    /// `seq` of the command (0: internal source or none yet).
    pub seq: u64,
    /// The sample it answered.
    pub answers_step: u64,
    /// First step this command is applied (not a repeat of an older one).
    pub fresh: bool,
}

/// One row of the run's record: the trajectory row and what was applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    /// State, inputs and outputs at the start of the step.
    pub sample: Sample,
    /// The road command applied (if external).
    pub road: Applied,
    /// The damper command applied (if external).
    pub damper: Applied,
    /// [`sensor_flags`] of this step.
    pub flags: u32,
    /// Wall-clock wake-up of the step \[ns\] (lockstep: when its inputs were complete).
    pub woke_ns: u64,
}

/// Receives every step's record; must not block for long.
pub trait RecordSink {
    /// One step.
    fn record(&mut self, row: &StepRecord);
}

impl RecordSink for Vec<StepRecord> {
    fn record(&mut self, row: &StepRecord) {
        self.push(*row);
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum EndReason {
    /// Every step ran.
    Completed,
    /// SIGINT or SIGTERM.
    Stopped,
    /// The halt overrun policy stopped the run.
    Halted {
        /// The step.
        step: u64,
        /// Overruns in a row.
        consecutive: u64,
    },
    /// Lockstep: a source did not answer in time.
    LockstepTimeout {
        /// `road` or `damper`.
        source: &'static str,
        /// The sample it did not answer.
        step: u64,
    },
    /// The e-stop tripped: the state watchdog (non-finite state, |beta| or
    /// |z| beyond its limits) or a command's e-stop request.
    EStop {
        /// The step at which it tripped.
        step: u64,
        /// Why.
        cause: &'static str,
        /// The offending value (the request's `seq` for a request).
        value: f64,
    },
}

impl EndReason {
    /// True when the run stopped by itself for a fault.
    pub fn is_fault(&self) -> bool {
        !matches!(self, EndReason::Completed | EndReason::Stopped)
    }
}

/// Counters of one run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RunCounts {
    /// Steps integrated.
    pub steps: u64,
    /// Samples published.
    pub samples_published: u64,
    /// Samples the transport refused (counted, never retried).
    pub publish_errors: u64,
    /// Road commands taken (fresh ones).
    pub road_commands: u64,
    /// Damper commands taken (fresh ones).
    pub damper_commands: u64,
    /// Steps without any command yet from an external source.
    pub steps_without_command: u64,
    /// Round trips not recorded because the sample answered was too old.
    pub round_trips_unmatched: u64,
    /// The road source's intake, limit and fallback counters.
    pub road: SourceCounts,
    /// The damper source's.
    pub damper: SourceCounts,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Why it ended.
    pub end: EndReason,
    /// Counters.
    pub counts: RunCounts,
    /// Pacing counters (realtime).
    pub pace: PaceCounts,
    /// Step indices of overruns (the first 100 000).
    pub overrun_steps: Vec<u64>,
    /// Every histogram.
    pub records: LatencyRecords,
    /// Wall time of the loop \[ns\].
    pub wall_ns: u64,
}

const PUBLISH_RING: usize = 4096;
const MAX_OVERRUN_LOG: usize = 100_000;

/// Both sources' intake; one place so the pacer's poll closure can borrow it.
struct Intake {
    road: SourceIntake<RoadCommand>,
    damper: SourceIntake<DamperCommand>,
}

impl Intake {
    /// Drains both subscribers.
    #[inline]
    fn poll(
        &mut self,
        ports: &impl Transport,
        cfg: &RunConfig,
        now: u64,
        busy: bool,
        published_up_to: u64,
    ) {
        if cfg.road == Source::External {
            while let Some((c, origin)) = ports.take_road() {
                self.road.offer(c, origin, now, busy, published_up_to);
            }
        }
        if cfg.damper == Source::External {
            while let Some((c, origin)) = ports.take_damper() {
                self.damper.offer(c, origin, now, busy, published_up_to);
            }
        }
    }

    /// The first external source that has not answered sample `k`.
    fn missing(&self, cfg: &RunConfig, k: u64) -> Option<&'static str> {
        if cfg.road == Source::External && !self.road.has_answered(k) {
            return Some("road");
        }
        if cfg.damper == Source::External && !self.damper.has_answered(k) {
            return Some("damper");
        }
        None
    }
}

/// Fills a wire sample from the plant's sample.
#[inline]
fn to_wire(
    s: &Sample,
    dt_ns: u64,
    flags: u32,
    road_seq: u64,
    damper_seq: u64,
    overruns: u64,
    now: u64,
) -> SensorSample {
    let x = &s.state;
    SensorSample {
        version: PROTOCOL_VERSION,
        flags,
        step: s.step,
        sim_time_ns: s.t_ns,
        publish_time_ns: now,
        dt_ns,
        z_m: x.z_m,
        beta_rad: x.beta_rad,
        phi_rad: x.phi_rad,
        z_dot_m_s: x.z_dot_m_s,
        beta_dot_rad_s: x.beta_dot_rad_s,
        phi_dot_rad_s: x.phi_dot_rad_s,
        delta_m: x.delta_m,
        z_ddot_m_s2: s.outputs.z_ddot_m_s2,
        fz_n: s.outputs.fz_n,
        fx_n: s.outputs.fx_n,
        u_m: s.inputs.u_m,
        u_dot_m_s: s.inputs.u_dot_m_s,
        t_a_nm: s.inputs.t_a_nm,
        road_seq,
        damper_seq,
        overruns,
    }
}

/// The plate at t_k from a road command: its own first-order hold carried
/// from the time it refers to (exactly `u_m` when that is t_k).
#[inline]
fn plate_at(cmd: &RoadCommand, t_k_ns: u64) -> f64 {
    if cmd.sim_time_ns == t_k_ns {
        cmd.u_m
    } else {
        let lead_s = (t_k_ns as f64 - cmd.sim_time_ns as f64) / 1e9;
        cmd.u_m + cmd.u_dot_m_s * lead_s
    }
}

/// What the road source puts on the plate over one step.
struct RoadState {
    /// The last road command accepted after its limits (values as applied).
    cmd: Option<RoadCommand>,
    /// The plate velocity applied over the previous step.
    last_u_dot: f64,
    in_fallback: bool,
}

/// What the damper source applies.
struct DamperState {
    /// The torque the newest valid command asks for, after the amplitude limit.
    target: Option<f64>,
    /// The torque applied over the previous step.
    last: f64,
    in_fallback: bool,
}

/// Maps a limit check into the value to use, counting and flagging it.
#[inline]
fn apply_check(c: Checked, clamped: &mut u64, rejected: &mut u64, flags: &mut u32) -> Option<f64> {
    match c {
        Checked::Ok(v) => Some(v),
        Checked::Clamped(v) => {
            *clamped += 1;
            *flags |= sensor_flags::LIMIT;
            Some(v)
        }
        Checked::Rejected => {
            *rejected += 1;
            *flags |= sensor_flags::LIMIT;
            None
        }
    }
}

/// Puts a source silent past its timeout into fallback and releases its
/// publisher (so a restarted one is taken). True when it just entered.
#[inline]
fn watch_timeout<T: crate::intake::Command>(
    in_fallback: &mut bool,
    src: &mut SourceIntake<T>,
    start_ns: u64,
    now: u64,
    timeout_ms: Option<f64>,
) -> bool {
    let Some(t) = timeout_ms else { return false };
    let since = src.last_fresh_ns.unwrap_or(start_ns).max(start_ns);
    if *in_fallback || (now.saturating_sub(since) as f64) <= t * 1e6 {
        return false;
    }
    *in_fallback = true;
    src.counts.timeouts += 1;
    src.release();
    true
}

/// A fresh command ends a fallback.
#[inline]
fn recover(in_fallback: &mut bool, counts: &mut SourceCounts) {
    if *in_fallback {
        *in_fallback = false;
        counts.recoveries += 1;
    }
}

/// Runs the loop until every step ran, `stop` is set, or a fault.
#[allow(clippy::too_many_arguments)]
pub fn run<C: Clock>(
    mut plant: Plant,
    mut internal: InternalInputs,
    ports: &impl Transport,
    cfg: &RunConfig,
    clock: &C,
    stop: &AtomicBool,
    sink: &mut dyn RecordSink,
) -> RunOutcome {
    let dt_ns = plant.dt_ns();
    let dt_s = plant.dt_s();
    let lockstep_flag = if cfg.mode == Mode::Lockstep {
        sensor_flags::LOCKSTEP
    } else {
        0
    };
    let mut records = LatencyRecords::new();
    let mut overrun_steps = Vec::with_capacity(MAX_OVERRUN_LOG.min(cfg.steps as usize + 1));
    let mut publish_ns = [0u64; PUBLISH_RING];
    let mut intake = Intake {
        road: SourceIntake::new("road"),
        damper: SourceIntake::new("damper"),
    };
    let mut counts = RunCounts::default();
    let params = *plant.model().params();
    let limits = cfg.limits;
    // The plate before any road command: the scenario's road at t = 0.
    let mut last_plate = internal.road_stages(0);
    let mut road = RoadState {
        cmd: None,
        last_u_dot: last_plate[0].u_dot_m_s,
        in_fallback: false,
    };
    let mut damper = DamperState {
        target: None,
        last: 0.0,
        in_fallback: false,
    };
    let mut last_road = Applied::default();
    let mut last_damper = Applied::default();

    // Sample k is published at the start of step k (in realtime: at its
    // deadline, the instant it describes), so a command answering it can act
    // over step k + 1 at the earliest (lockstep: over step k, waited for).
    let start = clock.now_ns();
    let mut to_publish = plant.sample(&StageInputs::from_road(last_plate, 0.0).start);
    let mut published_up_to;
    let mut pacer = Pacer::new(cfg.pacer, start + cfg.start_delay_ns);
    let mut end = EndReason::Completed;
    let mut last_stats_ns = start;
    let mut last_stats_step = 0u64;
    let mut pending_flags = 0u32;

    let publish =
        |s: &Sample, flags: u32, road: u64, damper: u64, overruns: u64, counts: &mut RunCounts| {
            let now = clock.now_ns();
            if ports.publish_sample(&to_wire(s, dt_ns, flags, road, damper, overruns, now)) {
                counts.samples_published += 1;
            } else {
                counts.publish_errors += 1;
            }
            now
        };

    for k in 0..cfg.steps {
        if stop.load(Ordering::Relaxed) {
            end = EndReason::Stopped;
            break;
        }
        // 1. Realtime: wait for the deadline of step k.
        let mut woke_ns = 0;
        if cfg.mode == Mode::Realtime {
            let before = k.saturating_sub(1);
            let pace = pacer.wait(clock, &mut |now, busy| {
                intake.poll(ports, cfg, now, busy, before)
            });
            let (wake, halt) = match pace {
                Pace::Run(w) => (w, None),
                Pace::Halt { wake, consecutive } => (wake, Some(consecutive)),
            };
            records.record_wakeup(wake.latency_ns, dt_ns);
            if wake.overrun {
                pending_flags |= sensor_flags::OVERRUN;
                if overrun_steps.len() < MAX_OVERRUN_LOG {
                    overrun_steps.push(k);
                }
            }
            if let Some(consecutive) = halt {
                end = EndReason::Halted {
                    step: k,
                    consecutive,
                };
                break;
            }
            woke_ns = wake.woke_ns;
        }

        // Realtime takes what arrived up to its deadline: answers to sample
        // k - 1 at the latest, so every command acts one step after its
        // sample, however fast the controller.
        if cfg.mode == Mode::Realtime {
            intake.poll(ports, cfg, clock.now_ns(), true, k.saturating_sub(1));
        }

        // 2. Publish sample k.
        let fallback_flag = if road.in_fallback || damper.in_fallback {
            sensor_flags::FALLBACK
        } else {
            0
        };
        let flags = lockstep_flag | contact_flags(&to_publish) | pending_flags | fallback_flag;
        let now = publish(
            &to_publish,
            flags,
            last_road.seq,
            last_damper.seq,
            pacer.counts().overruns,
            &mut counts,
        );
        if cfg.mode != Mode::Realtime {
            woke_ns = now;
        }
        publish_ns[(k as usize) % PUBLISH_RING] = now;
        published_up_to = k;
        pending_flags = 0;

        // 3. Lockstep: wait for every external source's answer to sample k.
        if cfg.mode != Mode::Realtime {
            let mut spins = 0u32;
            loop {
                let now = clock.now_ns();
                intake.poll(ports, cfg, now, true, published_up_to);
                let Some(source) = intake.missing(cfg, k) else {
                    break;
                };
                if stop.load(Ordering::Relaxed) {
                    end = EndReason::Stopped;
                    break;
                }
                if now - woke_ns > cfg.lockstep_timeout_ns {
                    end = EndReason::LockstepTimeout { source, step: k };
                    break;
                }
                spins += 1;
                // The demo runs three processes on two cores: spin briefly, then yield.
                if spins > 64 {
                    clock.yield_now();
                } else {
                    clock.spin_once();
                }
            }
            if end != EndReason::Completed {
                break;
            }
        }
        let now = clock.now_ns();

        // 4. E-stop requests end the run before the step.
        if let Some(seq) = intake.road.estop_request.or(intake.damper.estop_request) {
            end = EndReason::EStop {
                step: k,
                cause: "e-stop requested by a command",
                value: seq as f64,
            };
        }
        if end != EndReason::Completed {
            break;
        }

        // 5. The road input of step k.
        let t_k_ns = k * dt_ns;
        let mut no_command = false;
        let plate = match cfg.road {
            Source::Internal => internal.road_stages(k),
            Source::External => {
                if let Some(o) = intake.road.pending.take() {
                    let c = &mut intake.road.counts;
                    let u = plate_at(&o.cmd, t_k_ns);
                    let lim = &limits.road;
                    let checked = apply_check(
                        check_abs(u, &lim.stroke_m),
                        &mut c.amplitude_clamped,
                        &mut c.amplitude_rejected,
                        &mut pending_flags,
                    )
                    .zip(apply_check(
                        check_abs(o.cmd.u_dot_m_s, &lim.velocity_m_s),
                        &mut c.rate_clamped,
                        &mut c.rate_rejected,
                        &mut pending_flags,
                    ))
                    .and_then(|(u, v)| {
                        apply_check(
                            check_rate(v, road.last_u_dot, dt_s, &lim.acceleration_m_s2),
                            &mut c.acceleration_clamped,
                            &mut c.acceleration_rejected,
                            &mut pending_flags,
                        )
                        .map(|v| (u, v))
                    });
                    if let Some((u, v)) = checked {
                        counts.road_commands += 1;
                        note_command(
                            &mut records,
                            &mut counts,
                            Hist::AgeRoad,
                            Hist::RoundTripRoad,
                            k,
                            &o,
                            &publish_ns,
                            published_up_to,
                        );
                        last_road = Applied {
                            seq: o.cmd.seq,
                            answers_step: o.cmd.answers_step,
                            fresh: true,
                        };
                        road.cmd = Some(RoadCommand {
                            u_m: u,
                            u_dot_m_s: v,
                            sim_time_ns: t_k_ns,
                            ..o.cmd
                        });
                        recover(&mut road.in_fallback, &mut intake.road.counts);
                    }
                } else {
                    last_road.fresh = false;
                }
                if cfg.mode == Mode::Realtime {
                    watch_timeout(
                        &mut road.in_fallback,
                        &mut intake.road,
                        start,
                        now,
                        limits.road.timeout_ms,
                    );
                }
                let here = last_plate[2].u_m;
                if road.in_fallback {
                    intake.road.counts.fallback_steps += 1;
                    match limits.road.fallback {
                        PlateFallback::Hold => hold_stages(here, 0.0, dt_s),
                        PlateFallback::Ramp => {
                            let v = limits.road.velocity_m_s.map_or(1.0, |l| l.limit);
                            let u_dot = if here.abs() > v * dt_s {
                                -v.copysign(here)
                            } else {
                                -here / dt_s
                            };
                            hold_stages(here, u_dot, dt_s)
                        }
                    }
                } else {
                    match &road.cmd {
                        Some(cmd) => {
                            let mut u = plate_at(cmd, t_k_ns);
                            // A held command drifting by its own velocity stays within the stroke.
                            if let Checked::Clamped(c) = check_abs(u, &limits.road.stroke_m) {
                                u = c;
                            }
                            hold_stages(u, cmd.u_dot_m_s, dt_s)
                        }
                        None => {
                            no_command = true;
                            // No rig yet: the plate stays where the road starts.
                            hold_stages(here, 0.0, dt_s)
                        }
                    }
                }
            }
        };
        last_plate = plate;
        road.last_u_dot = plate[0].u_dot_m_s;

        // 6. The damper torque of step k.
        let t_a = match cfg.damper {
            Source::Internal => internal.controller().torque_nm(&params, plant.state()),
            Source::External => {
                if let Some(o) = intake.damper.pending.take() {
                    let c = &mut intake.damper.counts;
                    let lim = &limits.damper;
                    if let Some(t) = apply_check(
                        check_abs(o.cmd.t_a_nm, &lim.torque_nm),
                        &mut c.amplitude_clamped,
                        &mut c.amplitude_rejected,
                        &mut pending_flags,
                    ) {
                        let rate_ok = match check_rate(t, damper.last, dt_s, &lim.torque_rate_nm_s)
                        {
                            Checked::Ok(_) => true,
                            Checked::Clamped(_) => {
                                c.rate_clamped += 1;
                                pending_flags |= sensor_flags::LIMIT;
                                true
                            }
                            Checked::Rejected => {
                                c.rate_rejected += 1;
                                pending_flags |= sensor_flags::LIMIT;
                                false
                            }
                        };
                        if rate_ok {
                            counts.damper_commands += 1;
                            note_command(
                                &mut records,
                                &mut counts,
                                Hist::AgeDamper,
                                Hist::RoundTripDamper,
                                k,
                                &o,
                                &publish_ns,
                                published_up_to,
                            );
                            last_damper = Applied {
                                seq: o.cmd.seq,
                                answers_step: o.cmd.answers_step,
                                fresh: true,
                            };
                            damper.target = Some(t);
                            recover(&mut damper.in_fallback, &mut intake.damper.counts);
                        }
                    }
                } else {
                    last_damper.fresh = false;
                }
                if cfg.mode == Mode::Realtime
                    && watch_timeout(
                        &mut damper.in_fallback,
                        &mut intake.damper,
                        start,
                        now,
                        limits.damper.timeout_ms,
                    )
                {
                    damper.target = None;
                }
                if damper.in_fallback {
                    intake.damper.counts.fallback_steps += 1;
                    0.0
                } else {
                    match damper.target {
                        // A rate-limited torque slews toward its target, one step at a time.
                        Some(t) => {
                            match check_rate(t, damper.last, dt_s, &limits.damper.torque_rate_nm_s)
                            {
                                Checked::Clamped(v) => v,
                                _ => t,
                            }
                        }
                        None => {
                            no_command = true;
                            0.0
                        }
                    }
                }
            }
        };
        damper.last = t_a;
        if no_command {
            counts.steps_without_command += 1;
        }
        let stage = StageInputs::from_road(plate, t_a);

        // 7. Integrate step k.
        let row = plant.sample(&stage.start);
        plant.advance(&stage);
        counts.steps += 1;
        to_publish = plant.sample(&stage.end);

        // 8. Record. Compute time spans wake-up (realtime) or the inputs being
        // complete (lockstep) to here: publish, intake, integration, records.
        sink.record(&StepRecord {
            sample: row,
            road: last_road,
            damper: last_damper,
            flags,
            woke_ns,
        });
        let done = clock.now_ns();
        records.record(Hist::Compute, done.saturating_sub(woke_ns));
        if let Some((cause, value)) = cfg.watchdog.trips(plant.state()) {
            end = EndReason::EStop {
                step: k,
                cause,
                value,
            };
            break;
        }
        if done - last_stats_ns >= cfg.stats_interval_ns {
            let rate = (k + 1 - last_stats_step) as f64 * 1e9 / (done - last_stats_ns) as f64;
            counts.road = intake.road.counts;
            counts.damper = intake.damper.counts;
            publish_stats(
                ports,
                &records,
                &counts,
                &pacer.counts(),
                k + 1,
                (k + 1) * dt_ns,
                flags,
                rate,
                done,
            );
            last_stats_ns = done;
            last_stats_step = k + 1;
        }
    }
    counts.road = intake.road.counts;
    counts.damper = intake.damper.counts;
    // The last state, at its own deadline in realtime, flagged final.
    if end == EndReason::Completed && cfg.mode == Mode::Realtime {
        let deadline = pacer.deadline_ns(cfg.steps + pacer.counts().skipped_ticks);
        let _ = wait_until(clock, deadline, cfg.pacer.wait, &mut |_, _| {});
    }
    let estop = if matches!(end, EndReason::EStop { .. }) {
        sensor_flags::ESTOP
    } else {
        0
    };
    let final_flags =
        lockstep_flag | contact_flags(&to_publish) | sensor_flags::FINAL | pending_flags | estop;
    publish(
        &to_publish,
        final_flags,
        last_road.seq,
        last_damper.seq,
        pacer.counts().overruns,
        &mut counts,
    );
    let wall_ns = clock.now_ns() - start;
    let steps = counts.steps;
    let rate = if wall_ns > 0 {
        steps as f64 * 1e9 / wall_ns as f64
    } else {
        0.0
    };
    publish_stats(
        ports,
        &records,
        &counts,
        &pacer.counts(),
        steps,
        steps * dt_ns,
        final_flags,
        rate,
        clock.now_ns(),
    );
    RunOutcome {
        end,
        counts,
        pace: pacer.counts(),
        overrun_steps,
        records,
        wall_ns,
    }
}

/// Records the age and round trip of a command applied for the first time.
#[allow(clippy::too_many_arguments)]
#[inline]
fn note_command<T: crate::intake::Command>(
    records: &mut LatencyRecords,
    counts: &mut RunCounts,
    age: Hist,
    round_trip: Hist,
    k: u64,
    o: &Observed<T>,
    publish_ns: &[u64; PUBLISH_RING],
    published_up_to: u64,
) {
    let answers = o.cmd.answers_step();
    records.record(age, k.saturating_sub(answers));
    if published_up_to.saturating_sub(answers) < PUBLISH_RING as u64 {
        records.record(
            round_trip,
            o.seen_ns
                .saturating_sub(publish_ns[(answers as usize) % PUBLISH_RING]),
        );
    } else {
        counts.round_trips_unmatched += 1;
    }
}

fn contact_flags(s: &Sample) -> u32 {
    let mut f = 0;
    if s.outputs.contact {
        f |= sensor_flags::CONTACT;
    }
    if s.outputs.slip {
        f |= sensor_flags::SLIP;
    }
    f
}

#[allow(clippy::too_many_arguments)]
fn publish_stats(
    ports: &impl Transport,
    records: &LatencyRecords,
    counts: &RunCounts,
    pace: &PaceCounts,
    step: u64,
    sim_time_ns: u64,
    flags: u32,
    rate_hz: f64,
    now: u64,
) {
    let snap = LatencySnapshot {
        version: PROTOCOL_VERSION,
        flags,
        step,
        sim_time_ns,
        publish_time_ns: now,
        rate_hz,
        overruns: pace.overruns,
        skipped: pace.skipped_ticks,
        faults: counts.road.faults() + counts.damper.faults(),
        histograms: records.summaries(),
    };
    ports.publish_stats(&snap);
}

/// Waits until every external source has a publisher, or `timeout_ns`.
/// Returns the sources still missing.
pub fn wait_for_sources<C: Clock>(
    ports: &impl Transport,
    cfg: &RunConfig,
    clock: &C,
    timeout_ns: u64,
    stop: &AtomicBool,
) -> Vec<&'static str> {
    let t0 = clock.now_ns();
    loop {
        let mut missing = Vec::new();
        if cfg.road == Source::External && ports.road_publishers() == 0 {
            missing.push("road");
        }
        if cfg.damper == Source::External && ports.damper_publishers() == 0 {
            missing.push("damper");
        }
        if missing.is_empty() || clock.now_ns() - t0 > timeout_ns || stop.load(Ordering::Relaxed) {
            return missing;
        }
        wait_until(
            clock,
            clock.now_ns() + 1_000_000,
            WaitStrategy::Sleep,
            &mut |_, _| {},
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::FakeClock;
    use crate::pacing::OverrunPolicy;
    use qrm_plant::{
        equilibrium, Controller, InputSampling, IntegratorKind, Model, Params, RoadProfile,
    };

    const DT: u64 = 1_000_000;

    /// Records rows and stalls the fake clock in one step, as a slow step would.
    struct StallingSink<'a> {
        clock: &'a FakeClock,
        stall_at: u64,
        stall_ns: u64,
        rows: Vec<StepRecord>,
    }

    impl RecordSink for StallingSink<'_> {
        fn record(&mut self, row: &StepRecord) {
            self.rows.push(*row);
            self.clock.advance(if row.sample.step == self.stall_at {
                self.stall_ns
            } else {
                100_000
            });
        }
    }

    /// The Table 1 rover at rest on a flat plate, passive, at 1 kHz.
    fn flat_plant() -> (Plant, InternalInputs) {
        let p = Params::TABLE1;
        let plant = Plant::new(
            Model::new(p).unwrap(),
            IntegratorKind::Rk4,
            DT,
            equilibrium(&p, 0.0).unwrap().state(),
        );
        let internal = InternalInputs::new(
            &RoadProfile::Flat { height_m: 0.0 },
            Controller::Passive {},
            InputSampling::Sampled,
            DT,
        );
        (plant, internal)
    }

    /// A run of `steps` at 1 kHz with sleep waits, first deadline 1 ms in.
    fn config(
        mode: Mode,
        steps: u64,
        road: Source,
        damper: Source,
        policy: OverrunPolicy,
    ) -> RunConfig {
        RunConfig {
            mode,
            steps,
            road,
            damper,
            pacer: PacerConfig {
                period_ns: DT,
                wait: WaitStrategy::Sleep,
                policy,
                grace_steps: 0,
            },
            lockstep_timeout_ns: 1_000_000_000,
            stats_interval_ns: 100_000_000,
            start_delay_ns: DT,
            limits: crate::safety::Limits::default(),
            watchdog: crate::safety::Watchdog::default(),
        }
    }

    fn run_with(policy: OverrunPolicy, mode: Mode, steps: u64) -> (RunOutcome, Vec<StepRecord>) {
        let (plant, internal) = flat_plant();
        let cfg = config(mode, steps, Source::Internal, Source::Internal, policy);
        let clock = FakeClock::new(1_000_000_000);
        let mut sink = StallingSink {
            clock: &clock,
            stall_at: 10,
            stall_ns: 3 * DT + DT / 2,
            rows: Vec::new(),
        };
        let out = run(
            plant,
            internal,
            &Offline,
            &cfg,
            &clock,
            &AtomicBool::new(false),
            &mut sink,
        );
        (out, sink.rows)
    }

    #[test]
    fn a_stalled_step_under_catch_up() {
        let (out, rows) = run_with(OverrunPolicy::CatchUp { max_burst: 10 }, Mode::Realtime, 40);
        assert_eq!(out.end, EndReason::Completed);
        assert_eq!(out.counts.steps, 40);
        assert_eq!(out.overrun_steps, vec![11, 12]);
        assert!(
            rows[11].flags & sensor_flags::OVERRUN != 0
                && rows[12].flags & sensor_flags::OVERRUN != 0
        );
        assert!(rows[13].flags & sensor_flags::OVERRUN == 0);
        assert_eq!(out.records.get(Hist::Wakeup).len(), 40);
        // Coordinated omission: the late wake-ups imply the ones hidden behind them.
        assert!(out.records.get(Hist::WakeupCorrected).len() > 40);
        assert_eq!(out.pace.skipped_ticks, 0);
    }

    #[test]
    fn a_stalled_step_under_skip() {
        let (out, rows) = run_with(OverrunPolicy::Skip {}, Mode::Realtime, 40);
        assert_eq!(out.end, EndReason::Completed);
        assert_eq!(out.counts.steps, 40, "skip drops ticks, not steps");
        assert_eq!(out.overrun_steps, vec![11]);
        assert_eq!(out.pace.skipped_ticks, 2);
        // Ticks 12 and 13 were dropped: step 12 woke at the deadline of tick 14
        // (t0 = start + start delay), and sim time now lags wall time by 2 dt.
        let t0 = 1_000_000_000 + DT;
        assert_eq!(rows[12].woke_ns, t0 + 14 * DT);
        assert_eq!(rows[12].sample.t_ns, 12 * DT);
    }

    #[test]
    fn a_stalled_step_under_halt() {
        let (out, rows) = run_with(OverrunPolicy::Halt { consecutive: 2 }, Mode::Realtime, 40);
        assert_eq!(
            out.end,
            EndReason::Halted {
                step: 12,
                consecutive: 2
            }
        );
        // Steps 0..=11 ran; the records hold exactly them.
        assert_eq!(out.counts.steps, 12);
        assert_eq!(rows.len(), 12);
    }

    #[test]
    fn offline_never_sleeps_and_matches_lockstep_without_sources() {
        let (off, a) = run_with(OverrunPolicy::default(), Mode::Offline, 30);
        let (lock, b) = run_with(OverrunPolicy::default(), Mode::Lockstep, 30);
        assert_eq!(off.counts.steps, 30);
        assert_eq!(lock.counts.steps, 30);
        assert_eq!(off.records.get(Hist::Wakeup).len(), 0);
        let states = |r: &[StepRecord]| r.iter().map(|x| x.sample.state).collect::<Vec<_>>();
        assert_eq!(states(&a), states(&b));
    }

    /// An in-process controller and rig: answers every published sample
    /// through `f`, as a client process would over shared memory.
    struct Responder<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)> {
        f: std::cell::RefCell<F>,
        road: std::cell::RefCell<std::collections::VecDeque<RoadCommand>>,
        damper: std::cell::RefCell<std::collections::VecDeque<DamperCommand>>,
        samples: std::cell::RefCell<Vec<SensorSample>>,
    }

    impl<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)> Responder<F> {
        fn new(f: F) -> Self {
            Responder {
                f: std::cell::RefCell::new(f),
                road: Default::default(),
                damper: Default::default(),
                samples: Default::default(),
            }
        }
    }

    impl<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)> Transport for Responder<F> {
        fn publish_sample(&self, s: &SensorSample) -> bool {
            self.samples.borrow_mut().push(*s);
            let (r, d) = (self.f.borrow_mut())(s);
            self.road.borrow_mut().extend(r);
            self.damper.borrow_mut().extend(d);
            true
        }
        fn take_road(&self) -> Option<(RoadCommand, u128)> {
            self.road.borrow_mut().pop_front().map(|c| (c, 1))
        }
        fn take_damper(&self) -> Option<(DamperCommand, u128)> {
            self.damper.borrow_mut().pop_front().map(|c| (c, 2))
        }
        fn publish_stats(&self, _: &LatencySnapshot) {}
        fn road_publishers(&self) -> usize {
            1
        }
        fn damper_publishers(&self) -> usize {
            1
        }
    }

    fn torque(s: &SensorSample, seq: u64, t: f64) -> DamperCommand {
        DamperCommand {
            version: PROTOCOL_VERSION,
            flags: 0,
            seq,
            answers_step: s.step,
            sent_time_ns: s.publish_time_ns,
            t_a_nm: t,
        }
    }

    fn run_ext<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)>(
        mode: Mode,
        road: Source,
        limits: Limits,
        watchdog: Watchdog,
        steps: u64,
        f: F,
    ) -> (RunOutcome, Vec<StepRecord>, Vec<SensorSample>) {
        let (plant, internal) = flat_plant();
        let cfg = RunConfig {
            limits,
            watchdog,
            ..config(
                mode,
                steps,
                road,
                Source::External,
                OverrunPolicy::default(),
            )
        };
        let clock = FakeClock::new(1_000_000_000);
        let t = Responder::new(f);
        let mut rows = Vec::new();
        let out = run(
            plant,
            internal,
            &t,
            &cfg,
            &clock,
            &AtomicBool::new(false),
            &mut rows,
        );
        let samples = t.samples.borrow().clone();
        (out, rows, samples)
    }

    use crate::safety::{Limit, LimitPolicy};

    #[test]
    fn torque_is_clamped_then_slews_at_its_rate_limit() {
        let mut limits = Limits::default();
        limits.damper.torque_nm = Some(Limit {
            limit: 500.0,
            policy: LimitPolicy::Clamp,
        });
        limits.damper.torque_rate_nm_s = Some(Limit {
            limit: 1e5,
            policy: LimitPolicy::Clamp,
        });
        let mut seq = 0;
        let (out, rows, _) = run_ext(
            Mode::Lockstep,
            Source::Internal,
            limits,
            Watchdog::default(),
            10,
            |s| {
                seq += 1;
                (vec![], vec![torque(s, seq, 1e4)])
            },
        );
        let t: Vec<f64> = rows.iter().map(|r| r.sample.inputs.t_a_nm).collect();
        assert_eq!(&t[..7], &[100.0, 200.0, 300.0, 400.0, 500.0, 500.0, 500.0]);
        assert_eq!(out.counts.damper.amplitude_clamped, 10);
        assert_eq!(
            out.counts.damper.rate_clamped, 4,
            "clamped while slewing: steps 0..=3"
        );
        assert!(
            rows[1].flags & sensor_flags::LIMIT != 0,
            "flagged in the next sample"
        );
    }

    #[test]
    fn rejected_and_non_finite_commands_hold_the_last_valid_one() {
        let mut limits = Limits::default();
        limits.damper.torque_nm = Some(Limit {
            limit: 500.0,
            policy: LimitPolicy::Reject,
        });
        let mut seq = 0;
        let values = [100.0, 900.0, f64::NAN, f64::INFINITY, -200.0, -1e300];
        let (out, rows, _) = run_ext(
            Mode::Lockstep,
            Source::Internal,
            limits,
            Watchdog::default(),
            6,
            |s| {
                seq += 1;
                (
                    vec![],
                    vec![torque(s, seq, values[(s.step as usize).min(5)])],
                )
            },
        );
        let t: Vec<f64> = rows.iter().map(|r| r.sample.inputs.t_a_nm).collect();
        assert_eq!(t, vec![100.0, 100.0, 100.0, 100.0, -200.0, -200.0]);
        let c = out.counts.damper;
        assert_eq!((c.accepted, c.non_finite, c.amplitude_rejected), (4, 2, 2));
        assert_eq!(
            out.end,
            EndReason::Completed,
            "rejected answers still answer: lockstep goes on"
        );
    }

    #[test]
    fn plate_stroke_velocity_and_acceleration_limits() {
        let mut limits = Limits::default();
        limits.road.stroke_m = Some(Limit {
            limit: 0.05,
            policy: LimitPolicy::Clamp,
        });
        limits.road.velocity_m_s = Some(Limit {
            limit: 1.0,
            policy: LimitPolicy::Reject,
        });
        limits.road.acceleration_m_s2 = Some(Limit {
            limit: 100.0,
            policy: LimitPolicy::Clamp,
        });
        let plate = [(0.01, 0.0), (0.2, 0.0), (0.02, 5.0), (0.03, 1.0)];
        let mut seq = 0;
        let (out, rows, _) = run_ext(
            Mode::Lockstep,
            Source::External,
            limits,
            Watchdog::default(),
            4,
            |s| {
                seq += 1;
                let (u, v) = plate[(s.step as usize).min(3)];
                let road = RoadCommand {
                    version: PROTOCOL_VERSION,
                    flags: 0,
                    seq,
                    answers_step: s.step,
                    sim_time_ns: s.sim_time_ns,
                    sent_time_ns: s.publish_time_ns,
                    u_m: u,
                    u_dot_m_s: v,
                };
                (vec![road], vec![torque(s, seq, 0.0)])
            },
        );
        let u: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.sample.inputs.u_m, r.sample.inputs.u_dot_m_s))
            .collect();
        assert_eq!(u[0], (0.01, 0.0));
        assert_eq!(u[1], (0.05, 0.0), "stroke clamped");
        // Step 2 is rejected for its velocity: the step-1 command holds.
        assert_eq!(u[2], (0.05, 0.0));
        // Step 3: 1 m/s in one 1 ms step is 1000 m/s^2; clamped to 100 m/s^2 -> 0.1 m/s.
        assert!((u[3].1 - 0.1).abs() < 1e-12 && u[3].0 == 0.03, "{:?}", u[3]);
        let c = out.counts.road;
        assert_eq!(
            (c.amplitude_clamped, c.rate_rejected, c.acceleration_clamped),
            (1, 1, 1)
        );
    }

    #[test]
    fn a_silent_controller_falls_back_and_recovers() {
        let mut limits = Limits::default();
        limits.damper.timeout_ms = Some(5.0);
        let mut seq = 0;
        // Silent from sample 10 to 59, as a killed controller and its replacement.
        let (out, rows, samples) = run_ext(
            Mode::Realtime,
            Source::Internal,
            limits,
            Watchdog::default(),
            100,
            |s| {
                if (10..60).contains(&s.step) {
                    return (vec![], vec![]);
                }
                seq += 1;
                (vec![], vec![torque(s, seq, 50.0)])
            },
        );
        assert_eq!(out.end, EndReason::Completed, "the plant never stops");
        let c = out.counts.damper;
        assert_eq!((c.timeouts, c.recoveries), (1, 1));
        let fallback: Vec<u64> = samples
            .iter()
            .filter(|s| s.flags & sensor_flags::FALLBACK != 0)
            .map(|s| s.step)
            .collect();
        // The last answer (to sample 9) is seen at step 10; more than 5 ms
        // later, at step 16, fallback: T_a = 0 over step 16, flagged in sample 17.
        assert_eq!(fallback.first(), Some(&17));
        assert_eq!(rows[15].sample.inputs.t_a_nm, 50.0);
        assert_eq!(rows[16].sample.inputs.t_a_nm, 0.0);
        assert_eq!(fallback.last(), Some(&61));
        assert!(rows[20].sample.inputs.t_a_nm == 0.0 && rows[70].sample.inputs.t_a_nm == 50.0);
        assert_eq!(c.fallback_steps, 45);
    }

    #[test]
    fn the_watchdog_trips_the_e_stop_and_the_last_sample_says_so() {
        let w = Watchdog {
            max_abs_beta_rad: Some(0.01),
            max_abs_z_m: None,
        };
        let (out, rows, samples) = run_ext(
            Mode::Lockstep,
            Source::Internal,
            Limits::default(),
            w,
            10,
            |s| (vec![], vec![torque(s, s.step + 1, 0.0)]),
        );
        assert!(
            matches!(
                out.end,
                EndReason::EStop {
                    step: 0,
                    cause: "|beta| beyond watchdog.max_abs_beta_rad",
                    ..
                }
            ),
            "{:?}",
            out.end
        );
        assert_eq!(rows.len(), 1);
        let last = samples.last().unwrap();
        assert!(last.flags & sensor_flags::ESTOP != 0 && last.flags & sensor_flags::FINAL != 0);
    }

    #[test]
    fn a_command_can_request_the_e_stop() {
        let (out, rows, _) = run_ext(
            Mode::Lockstep,
            Source::Internal,
            Limits::default(),
            Watchdog::default(),
            10,
            |s| {
                let mut c = torque(s, s.step + 1, 0.0);
                if s.step == 5 {
                    c.flags = crate::wire::command_flags::ESTOP_REQUEST;
                }
                (vec![], vec![c])
            },
        );
        assert_eq!(
            out.end,
            EndReason::EStop {
                step: 5,
                cause: "e-stop requested by a command",
                value: 6.0
            }
        );
        assert_eq!(rows.len(), 5);
    }
}
