//! The step loop (DESIGN §4): one code path for `realtime` and `lockstep`.
//!
//! Step k: wait (realtime: the deadline `t0 + k dt`; lockstep: every external
//! source's answer to sample k), take the newest valid command of each
//! source with `answers_step <= k`, integrate, publish sample k+1 and ring
//! `tick`, record. Nothing in the loop allocates; files are written by a
//! recorder thread fed through a bounded channel.

use std::sync::atomic::{AtomicBool, Ordering};

use qrm_plant::road::RoadSample;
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
    /// The next queued road command, if any.
    fn take_road(&self) -> Option<RoadCommand>;
    /// The next queued damper command, if any.
    fn take_damper(&self) -> Option<DamperCommand>;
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
    fn take_road(&self) -> Option<RoadCommand> {
        self.road.receive().ok().flatten().map(|s| *s.payload())
    }
    #[inline]
    fn take_damper(&self) -> Option<DamperCommand> {
        self.damper.receive().ok().flatten().map(|s| *s.payload())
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
    fn take_road(&self) -> Option<RoadCommand> {
        None
    }
    fn take_damper(&self) -> Option<DamperCommand> {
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
}

/// A command as the plant saw it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observed<T> {
    /// The payload.
    pub cmd: T,
    /// When the plant first saw it \[ns\].
    pub seen_ns: u64,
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
    /// The state became NaN or infinite.
    NonFinite {
        /// The step whose integration produced it.
        step: u64,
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
    /// Commands with a wrong `version`, dropped.
    pub wrong_version: u64,
    /// Commands with non-finite values, dropped.
    pub non_finite: u64,
    /// Commands answering a sample not yet published, dropped.
    pub from_the_future: u64,
    /// Steps without any command yet from an external source.
    pub steps_without_command: u64,
    /// Round trips not recorded because the sample answered was too old.
    pub round_trips_unmatched: u64,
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

/// Everything the loop mutates; kept in one place so the poll closure
/// can borrow it.
struct Intake {
    road: Option<Observed<RoadCommand>>,
    damper: Option<Observed<DamperCommand>>,
    counts: RunCounts,
}

impl Intake {
    /// Drains both subscribers, keeping the newest valid command of each.
    /// `busy`: the plant was polling until `now`, so `now` is when a command
    /// arrived; otherwise (first look after a sleep) its send time is the
    /// best bound on its arrival that the plant has.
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
            while let Some(c) = ports.take_road() {
                if c.version != PROTOCOL_VERSION {
                    self.counts.wrong_version += 1;
                } else if !(c.u_m.is_finite() && c.u_dot_m_s.is_finite()) {
                    self.counts.non_finite += 1;
                } else if c.answers_step > published_up_to {
                    self.counts.from_the_future += 1;
                } else {
                    let seen_ns = if busy { now } else { c.sent_time_ns.min(now) };
                    self.road = Some(Observed { cmd: c, seen_ns });
                }
            }
        }
        if cfg.damper == Source::External {
            while let Some(c) = ports.take_damper() {
                if c.version != PROTOCOL_VERSION {
                    self.counts.wrong_version += 1;
                } else if !c.t_a_nm.is_finite() {
                    self.counts.non_finite += 1;
                } else if c.answers_step > published_up_to {
                    self.counts.from_the_future += 1;
                } else {
                    let seen_ns = if busy { now } else { c.sent_time_ns.min(now) };
                    self.damper = Some(Observed { cmd: c, seen_ns });
                }
            }
        }
    }

    fn answered(&self, cfg: &RunConfig, k: u64) -> Option<&'static str> {
        if cfg.road == Source::External && self.road.is_none_or(|r| r.cmd.answers_step < k) {
            return Some("road");
        }
        if cfg.damper == Source::External && self.damper.is_none_or(|d| d.cmd.answers_step < k) {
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

/// The plate for step k from an external command: its own first-order hold
/// carried from the time it refers to (exactly `u_m` when that is t_k).
#[inline]
fn plate_from(cmd: &RoadCommand, t_k_ns: u64, dt_s: f64) -> [RoadSample; 3] {
    let u = if cmd.sim_time_ns == t_k_ns {
        cmd.u_m
    } else {
        let lead_s = (t_k_ns as f64 - cmd.sim_time_ns as f64) / 1e9;
        cmd.u_m + cmd.u_dot_m_s * lead_s
    };
    hold_stages(u, cmd.u_dot_m_s, dt_s)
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
        road: None,
        damper: None,
        counts: RunCounts::default(),
    };
    let params = *plant.model().params();
    // The plate before any road command: the scenario's road at t = 0.
    let mut last_plate = internal.road_stages(0);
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

        // 2. Publish sample k.
        let flags = lockstep_flag | contact_flags(&to_publish) | pending_flags;
        let now = publish(
            &to_publish,
            flags,
            last_road.seq,
            last_damper.seq,
            pacer.counts().overruns,
            &mut intake.counts,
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
                let Some(source) = intake.answered(cfg, k) else {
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
        } else {
            intake.poll(ports, cfg, clock.now_ns(), true, published_up_to);
        }

        // 4. Take the newest command of each source.
        let t_k_ns = k * dt_ns;
        let mut no_command = false;
        let plate = match (cfg.road, intake.road) {
            (Source::Internal, _) => internal.road_stages(k),
            (Source::External, Some(o)) => {
                let fresh =
                    o.cmd.seq != last_road.seq || last_road.answers_step != o.cmd.answers_step;
                if fresh {
                    intake.counts.road_commands += 1;
                    note_command(
                        &mut records,
                        &mut intake.counts,
                        Hist::AgeRoad,
                        Hist::RoundTripRoad,
                        k,
                        o.cmd.answers_step,
                        o.seen_ns,
                        published_up_to,
                        &publish_ns,
                    );
                }
                last_road = Applied {
                    seq: o.cmd.seq,
                    answers_step: o.cmd.answers_step,
                    fresh,
                };
                plate_from(&o.cmd, t_k_ns, dt_s)
            }
            (Source::External, None) => {
                no_command = true;
                // No rig yet: the plate stays where it was.
                hold_stages(last_plate[2].u_m, 0.0, dt_s)
            }
        };
        last_plate = plate;
        let t_a = match (cfg.damper, intake.damper) {
            (Source::Internal, _) => internal.controller().torque_nm(&params, plant.state()),
            (Source::External, Some(o)) => {
                let fresh =
                    o.cmd.seq != last_damper.seq || last_damper.answers_step != o.cmd.answers_step;
                if fresh {
                    intake.counts.damper_commands += 1;
                    note_command(
                        &mut records,
                        &mut intake.counts,
                        Hist::AgeDamper,
                        Hist::RoundTripDamper,
                        k,
                        o.cmd.answers_step,
                        o.seen_ns,
                        published_up_to,
                        &publish_ns,
                    );
                }
                last_damper = Applied {
                    seq: o.cmd.seq,
                    answers_step: o.cmd.answers_step,
                    fresh,
                };
                o.cmd.t_a_nm
            }
            (Source::External, None) => {
                no_command = true;
                0.0
            }
        };
        if no_command {
            intake.counts.steps_without_command += 1;
        }
        let stage = StageInputs::from_road(plate, t_a);

        // 5. Integrate step k.
        let row = plant.sample(&stage.start);
        plant.advance(&stage);
        intake.counts.steps += 1;
        to_publish = plant.sample(&stage.end);

        // 6. Record. Compute time spans wake-up (realtime) or the inputs being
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
        if !plant.state().is_finite() {
            end = EndReason::NonFinite { step: k };
            break;
        }
        if done - last_stats_ns >= cfg.stats_interval_ns {
            let rate = (k + 1 - last_stats_step) as f64 * 1e9 / (done - last_stats_ns) as f64;
            publish_stats(
                ports,
                &records,
                &intake.counts,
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
    // The last state, at its own deadline in realtime, flagged final.
    if end == EndReason::Completed && cfg.mode == Mode::Realtime {
        let deadline = pacer.deadline_ns(cfg.steps + pacer.counts().skipped_ticks);
        let _ = wait_until(clock, deadline, cfg.pacer.wait, &mut |_, _| {});
    }
    let final_flags =
        lockstep_flag | contact_flags(&to_publish) | sensor_flags::FINAL | pending_flags;
    publish(
        &to_publish,
        final_flags,
        last_road.seq,
        last_damper.seq,
        pacer.counts().overruns,
        &mut intake.counts,
    );
    let wall_ns = clock.now_ns() - start;
    let steps = intake.counts.steps;
    let rate = if wall_ns > 0 {
        steps as f64 * 1e9 / wall_ns as f64
    } else {
        0.0
    };
    publish_stats(
        ports,
        &records,
        &intake.counts,
        &pacer.counts(),
        steps,
        steps * dt_ns,
        final_flags,
        rate,
        clock.now_ns(),
    );
    RunOutcome {
        end,
        counts: intake.counts,
        pace: pacer.counts(),
        overrun_steps,
        records,
        wall_ns,
    }
}

/// Records the age and round trip of a command applied for the first time.
#[allow(clippy::too_many_arguments)]
#[inline]
fn note_command(
    records: &mut LatencyRecords,
    counts: &mut RunCounts,
    age: Hist,
    round_trip: Hist,
    k: u64,
    answers: u64,
    seen_ns: u64,
    published_up_to: u64,
    publish_ns: &[u64; PUBLISH_RING],
) {
    records.record(age, k.saturating_sub(answers));
    if published_up_to.saturating_sub(answers) < PUBLISH_RING as u64 {
        records.record(
            round_trip,
            seen_ns.saturating_sub(publish_ns[(answers as usize) % PUBLISH_RING]),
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
        faults: counts.wrong_version + counts.non_finite + counts.from_the_future,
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

    fn run_with(policy: OverrunPolicy, mode: Mode, steps: u64) -> (RunOutcome, Vec<StepRecord>) {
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
        let cfg = RunConfig {
            mode,
            steps,
            road: Source::Internal,
            damper: Source::Internal,
            pacer: PacerConfig {
                period_ns: DT,
                wait: WaitStrategy::Sleep,
                policy,
                grace_steps: 0,
            },
            lockstep_timeout_ns: 1_000_000_000,
            stats_interval_ns: 100_000_000,
            start_delay_ns: DT,
        };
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
}
