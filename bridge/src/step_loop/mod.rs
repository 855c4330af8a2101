//! The step loop (docs/design.md): one pipeline of named stages for
//! realtime, lockstep, offline and replay runs.
//!
//! Step k: `wait_for_deadline` (realtime),
//! `publish_sample` k (then the staged record of step k - 1 is written and
//! the scenario's road of step k evaluated, while the answers are in flight),
//! `await_answers` (lockstep),
//! `obey_estop_requests`,
//! `take_inputs`, `integrate`,
//! `record` (the compute time; the record is staged),
//! `check_watchdog`, and in the slack before the
//! next deadline, `slack`: telemetry, owners, tuning. Every buffer is
//! allocated in [`StepLoop::new`]; a step neither allocates nor makes a
//! system call beyond the transport's (and the waits'), except that in
//! lockstep the flight log's page upkeep runs in small pieces while an
//! answer is in flight (elsewhere a thread of the log's own does it).

mod end;
mod gate;
mod overrun_watch;
mod owners;
mod preroll;
pub mod profile;
mod slack;
mod source;
mod transport;
mod tune;

use std::sync::atomic::{AtomicBool, Ordering};

use qrm_plant::{
    DelaySteps, Inputs, InternalInputs, Model, Outputs, Plant, RoadSample, Sample, StageInputs,
    State,
};
use serde::{Deserialize, Serialize};

pub use end::{EndReason, SourceKind, TripCause};
pub use gate::Gate;
pub use overrun_watch::WARN_SHARE as OVERRUN_WARN_SHARE;
pub use source::{
    Actuator, Applied, Damper, Input, Plate, PublishLog, Route, Script, ScriptRow, StepInputs,
    PUBLISH_RING,
};
pub use transport::{Offline, Transport};
pub use tune::TuneCounts;

use crate::clock::Clock;
use crate::flight_log::{record_bits, LogRecord, StepSink, NONE_NS};
use crate::pacing::{PaceCounts, Pacer, PacerConfig, WaitStrategy};
use crate::records::{Hist, LatencyRecords};
use crate::safety::{Limits, SourceCounts, Watchdog};
use crate::wire::{sensor_flags, SensorSample, PROTOCOL_VERSION};
use owners::Owners;
use slack::Telemetry;

/// How the plant is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Paced by the wall clock; a command answering sample k acts over step k + 1.
    Realtime,
    /// No wall clock: each step waits for every external source's answer to
    /// sample k, which then acts over step k.
    Lockstep,
    /// No wall clock and no IPC (`qrm simulate`, `qrm replay`): as fast as
    /// possible, no timing recorded; the same loop as lockstep.
    Offline,
}

/// Where an input comes from, as configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The scenario's road or controller, inside the plant.
    Internal,
    /// Commands on `cmd/road` or `cmd/damper`.
    External,
}

impl Source {
    fn route(self) -> Route {
        match self {
            Source::Internal => Route::Scenario,
            Source::External => Route::Commands,
        }
    }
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
    /// Injected command delays \[steps\] (lockstep and offline only; the
    /// scenario's own road is never delayed).
    pub delay: DelaySteps,
}

impl RunConfig {
    /// An offline run of `steps` steps of `dt_ns`: no IPC, no limits, no timing.
    pub fn offline(steps: u64, dt_ns: u64) -> RunConfig {
        RunConfig {
            mode: Mode::Offline,
            steps,
            road: Source::Internal,
            damper: Source::Internal,
            pacer: PacerConfig {
                period_ns: dt_ns,
                wait: WaitStrategy::Spin,
                policy: Default::default(),
                grace_steps: 0,
            },
            lockstep_timeout_ns: u64::MAX,
            stats_interval_ns: u64::MAX,
            start_delay_ns: 0,
            limits: Limits::none(),
            watchdog: Watchdog::none(),
            delay: DelaySteps::NONE,
        }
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
    /// Samples published again: in lockstep while their answer was late
    /// (every 20 ms), for a client that joined after the sample went out,
    /// e.g. across a link (`qrm link`); in realtime, sample 0 before the run
    /// while a relayed source had not answered it (the pre-roll).
    pub samples_republished: u64,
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
    /// Live tuning.
    pub tuning: TuneCounts,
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

const MAX_OVERRUN_LOG: usize = 100_000;

/// An empty vector with room for `n`, its pages faulted in now: a step that
/// pushes onto it never takes a page fault (an overrun every few steps
/// reached a new page every few seconds in a long run).
fn faulted_in(n: usize) -> Vec<u64> {
    let mut v = Vec::with_capacity(n);
    for slot in v.spare_capacity_mut() {
        // Volatile: the zeros are never read, and must not be optimized away.
        // SAFETY: a slot of the vector's own allocation.
        unsafe { std::ptr::write_volatile(slot.as_mut_ptr(), 0) };
    }
    v
}

/// What a step carries from stage to stage.
#[derive(Debug, Clone, Copy)]
struct StepState {
    woke_ns: u64,
    wakeup_latency_ns: u64,
    flags: u32,
    road: Applied,
    damper: Applied,
    /// \[ns\], [`NONE_NS`]: no fresh command with a known publish time.
    road_round_trip_ns: u64,
    damper_round_trip_ns: u64,
    /// A live-tuning change acts from this step.
    tuned: bool,
}

impl StepState {
    /// Before the wait of a step.
    const START: StepState = StepState {
        woke_ns: 0,
        wakeup_latency_ns: NONE_NS,
        flags: 0,
        road: Applied::NONE,
        damper: Applied::NONE,
        road_round_trip_ns: NONE_NS,
        damper_round_trip_ns: NONE_NS,
        tuned: false,
    };
}

/// A step done but not yet in the log.
#[derive(Debug, Clone, Copy)]
struct Staged {
    row: Sample,
    st: StepState,
    compute_ns: u64,
    overruns: u64,
}

/// The step loop with every buffer it uses.
pub struct StepLoop<'a, T: Transport, C: Clock, S: StepSink> {
    plant: Plant,
    feed: InternalInputs,
    script: Option<&'a mut dyn Script>,
    road: Input<Plate>,
    damper: Input<Damper>,
    gate: Gate,
    ports: &'a T,
    clock: &'a C,
    sink: S,
    records: LatencyRecords,
    publishes: PublishLog,
    telemetry: Telemetry,
    counts: RunCounts,
    overrun_steps: Vec<u64>,
    overrun_watch: overrun_watch::OverrunWatch,
    to_publish: Sample,
    /// The sample last published, as sent (lockstep sends it again while
    /// its answer is late).
    last_wire: SensorSample,
    road_ready: Option<(u64, [RoadSample; 3])>,
    staged: Option<Staged>,
    pending_flags: u32,
    /// The injected delays, as every sample carries them in its flags.
    delay_flags: u32,
    steps: u64,
    watchdog: Watchdog,
    start_ns: u64,
    /// Realtime: longest pre-roll for relayed sources \[ns\] (the lockstep
    /// timeout, at most 10 s).
    preroll_ns: u64,
    owners: Owners,
    /// The slack work after the last step \[ns\] (0: none).
    slack_ns: u64,
    tuning: tune::Tuning,
}

impl<S: StepSink> StepLoop<'static, Offline, crate::clock::MonotonicClock, S> {
    /// An offline loop (`qrm simulate`, the studies, the benches): the
    /// scenario's `setup` stepped as `cfg` says ([`RunConfig::offline`],
    /// perhaps with delays or a watchdog), no IPC, no clock read.
    pub fn offline(setup: qrm_plant::Setup, cfg: &RunConfig, sink: S) -> Self {
        StepLoop::new(
            setup.plant,
            setup.inputs,
            cfg,
            &Offline,
            &crate::clock::MonotonicClock,
            sink,
        )
    }
}

impl<'a, T: Transport, C: Clock, S: StepSink> StepLoop<'a, T, C, S> {
    /// A loop over `plant` fed by the scenario's `feed` as `cfg` says,
    /// recording into `sink`.
    pub fn new(
        plant: Plant,
        mut feed: InternalInputs,
        cfg: &RunConfig,
        ports: &'a T,
        clock: &'a C,
        sink: S,
    ) -> Self {
        // The plate before any road command: the scenario's road at t = 0.
        let start = feed.road_stages(0);
        let to_publish = plant.sample(&StageInputs::from_road(start, 0.0).start);
        let start_ns = if cfg.mode == Mode::Offline {
            0
        } else {
            clock.now_ns()
        };
        let gate = match cfg.mode {
            Mode::Realtime => Gate::Realtime(Pacer::new(cfg.pacer, start_ns + cfg.start_delay_ns)),
            Mode::Lockstep => Gate::Lockstep {
                timeout_ns: cfg.lockstep_timeout_ns,
                spin_ns: crate::clock::SPIN_BEFORE_YIELD_NS,
            },
            Mode::Offline => Gate::Offline,
        };
        StepLoop {
            road: Input::new(
                cfg.road.route(),
                Plate::new(cfg.limits.road, &start),
                cfg.limits.road.timeout_ms,
                cfg.delay.road,
            ),
            damper: Input::new(
                cfg.damper.route(),
                Damper::new(cfg.limits.damper),
                cfg.limits.damper.timeout_ms,
                cfg.delay.damper,
            ),
            delay_flags: sensor_flags::delay_bits(cfg.delay.road, cfg.delay.damper),
            plant,
            feed,
            script: None,
            gate,
            ports,
            clock,
            sink,
            records: LatencyRecords::new(),
            publishes: PublishLog::default(),
            telemetry: Telemetry::new(cfg.stats_interval_ns, start_ns),
            counts: RunCounts::default(),
            overrun_steps: faulted_in(MAX_OVERRUN_LOG.min(cfg.steps as usize + 1)),
            overrun_watch: overrun_watch::OverrunWatch::new(cfg.pacer.period_ns),
            to_publish,
            last_wire: SensorSample::default(),
            road_ready: None,
            staged: None,
            pending_flags: 0,
            steps: cfg.steps,
            watchdog: cfg.watchdog,
            start_ns,
            preroll_ns: cfg.lockstep_timeout_ns.min(10_000_000_000),
            owners: Owners::default(),
            slack_ns: 0,
            tuning: Default::default(),
        }
    }

    /// Applies `schedule`'s changes at their steps (a scenario's `[[tune]]`,
    /// or the changes of a recorded run).
    pub fn with_schedule(mut self, schedule: crate::tuning::Schedule) -> Self {
        self.tuning.schedule = schedule;
        self
    }

    /// Takes the damper (and, with `road_too`, the road) from recorded rows.
    pub fn replaying(mut self, script: &'a mut dyn Script, road_too: bool) -> Self {
        self.script = Some(script);
        self.damper.route = Route::Script;
        if road_too {
            self.road.route = Route::Script;
        }
        self
    }

    /// Lockstep: the external sources' commands act as they did in a
    /// recorded realtime run (`--delay-profile`), chosen from the live
    /// controllers' answers; the samples say "one step late", as realtime's
    /// commands nominally are, so a rig aims its plate where it did then.
    pub fn with_delay_profile(mut self, profile: &profile::DelayProfile) -> Self {
        if self.road.external() {
            self.road.replay_profile(&profile.road);
        }
        if self.damper.external() {
            self.damper.replay_profile(&profile.damper);
        }
        self.delay_flags = sensor_flags::delay_bits(
            u32::from(self.road.external()),
            u32::from(self.damper.external()),
        );
        self
    }

    /// Runs until every step ran, `stop` is set, or a fault. Returns the
    /// outcome and the sink.
    pub fn run(mut self, stop: &AtomicBool) -> (RunOutcome, S) {
        let end = self
            .relay_preroll(stop)
            .and_then(|()| (0..self.steps).try_for_each(|k| self.step(k, stop)))
            .err()
            .unwrap_or(EndReason::Completed);
        self.finish(end)
    }

    /// Step k, stage by stage.
    #[inline]
    fn step(&mut self, k: u64, stop: &AtomicBool) -> Result<(), EndReason> {
        if stop.load(Ordering::Relaxed) {
            return Err(EndReason::Stopped);
        }
        // Filled in place stage by stage: a state returned by value through
        // a `Result` costs a store-forwarding stall per step.
        let mut st = StepState::START;
        self.wait_for_deadline(k, &mut st)?;
        self.apply_changes(k, &mut st);
        self.publish_sample(k, &mut st);
        // Off the round trip: work that needs no answer, while it is in flight.
        self.write_staged();
        self.prepare_scenario_road(k);
        self.drain_internal_sources();
        self.sink.upkeep_in_flight();
        self.ports.prepare_next_sample();
        self.await_answers(k, &mut st, stop)?;
        self.note_owners();
        self.obey_estop_requests(k)?;
        let stage = self.take_inputs(k, &mut st)?;
        let row = self.integrate(&stage, &st);
        let done = self.record(row, &st);
        self.check_watchdog(k)?;
        self.slack(k, st.flags, done);
        Ok(())
    }

    /// Publishes sample k (the state x_k) and rings `tick`.
    #[inline]
    fn publish_sample(&mut self, k: u64, st: &mut StepState) {
        let fallback = if self.road.in_fallback || self.damper.in_fallback {
            sensor_flags::FALLBACK
        } else {
            0
        };
        st.flags = self.gate.flags()
            | contact_flags(&self.to_publish)
            | self.pending_flags
            | fallback
            | self.delay_flags;
        self.pending_flags = 0;
        let now = self.publish(st.flags);
        if !self.gate.is_realtime() {
            st.woke_ns = now;
        }
        self.publishes.published(k, now);
    }

    fn publish(&mut self, flags: u32) -> u64 {
        if self.gate.is_offline() {
            // Nobody listens offline: count the sample, build nothing.
            self.counts.samples_published += 1;
            return 0;
        }
        let now = self.clock.now_ns();
        let s = &self.to_publish;
        let overruns = self.gate.pace_counts().overruns;
        let mut wire = to_wire(
            s,
            self.plant.dt_ns(),
            flags,
            (self.road.applied.seq, self.damper.applied.seq),
            overruns,
            now,
        );
        self.owners.stamp(&mut wire);
        self.last_wire = wire;
        if self.ports.publish_sample(&wire) {
            self.counts.samples_published += 1;
        } else {
            self.counts.publish_errors += 1;
        }
        now
    }

    /// The scenario's road of step k depends on no answer: evaluated while
    /// the answers to sample k are in flight (lockstep), off the round trip.
    #[inline]
    fn prepare_scenario_road(&mut self, k: u64) {
        // Offline nothing is in flight: the road is evaluated where it is
        // used, without the copy (and its store-forwarding stall).
        if self.road.route == Route::Scenario && !self.gate.is_offline() {
            self.road_ready = Some((k, self.feed.road_stages(k)));
        }
    }

    /// An e-stop request from any publisher on either command service ends
    /// the run before the step.
    #[inline]
    fn obey_estop_requests(&self, k: u64) -> Result<(), EndReason> {
        // Two plain tests: the common case (no request) reads two bytes.
        let (source, r, external) = if let Some(r) = self.road.intake.estop_request {
            (SourceKind::Road, r, self.road.external())
        } else if let Some(r) = self.damper.intake.estop_request {
            (SourceKind::Damper, r, self.damper.external())
        } else {
            return Ok(());
        };
        Err(EndReason::EStop {
            step: k,
            cause: TripCause::Requested {
                source,
                pid: self.ports.publisher_pid(r.origin).unwrap_or(0),
                from_owner: r.from_owner && external,
            },
            value: r.seq as f64,
        })
    }

    /// Road and damper over step k.
    #[inline]
    fn take_inputs(&mut self, k: u64, st: &mut StepState) -> Result<StageInputs, EndReason> {
        let script = match self.script.as_mut() {
            Some(s) => s.row(k).ok_or(EndReason::ScriptEnded { step: k })?,
            None => ScriptRow::default(),
        };
        // Only realtime has timeouts to watch.
        let now_ns = if self.gate.is_realtime() {
            self.clock.now_ns()
        } else {
            0
        };
        let params = self.plant.model().params();
        let mut i = StepInputs {
            k,
            t_k_ns: k * self.plant.dt_ns(),
            dt_s: self.plant.dt_s(),
            now_ns,
            realtime: self.gate.is_realtime(),
            start_ns: self.start_ns,
            feed: &mut self.feed,
            params,
            state: self.plant.state(),
            script,
            // By reference: no copy of the 72-byte Option (its payload unset
            // offline) into the struct at every step.
            road_ready: &mut self.road_ready,
            flags: &mut self.pending_flags,
            records: &mut self.records,
            publishes: &self.publishes,
            unmatched: &mut self.counts.round_trips_unmatched,
        };
        let plate = self.road.take(&mut i);
        let torque = self.damper.take(&mut i);
        if plate.no_command || torque.no_command {
            self.counts.steps_without_command += 1;
        }
        st.road = self.road.applied;
        st.damper = self.damper.applied;
        st.road_round_trip_ns = plate.round_trip_ns;
        st.damper_round_trip_ns = torque.round_trip_ns;
        Ok(StageInputs::from_road(plate.value, torque.value))
    }

    /// Integrates step k. Offline its record is written at once, straight
    /// from x_k (no row is kept); otherwise the row (x_k and the inputs at
    /// t_k) is returned, its outputs left for [`Self::write_staged`] to
    /// compute after the next sample is out: a model evaluation off the
    /// round trip.
    #[inline]
    fn integrate(&mut self, stage: &StageInputs, st: &StepState) -> Option<Sample> {
        let row = if self.gate.is_offline() {
            let (step, dt_ns) = (self.plant.step_index(), self.plant.dt_ns());
            write_record(
                &mut self.sink,
                self.plant.model(),
                RowRef {
                    step,
                    t_ns: step * dt_ns,
                    state: self.plant.state(),
                    inputs: &stage.start,
                },
                st,
                (NONE_NS, 0, self.slack_ns),
            );
            None
        } else {
            Some(Sample {
                step: self.plant.step_index(),
                t_ns: self.plant.step_index() * self.plant.dt_ns(),
                state: *self.plant.state(),
                inputs: stage.start,
                outputs: Outputs::default(),
            })
        };
        self.plant.advance(stage);
        self.counts.steps += 1;
        // Offline nobody reads the sample published next: skip its outputs.
        if !self.gate.is_offline() {
            self.to_publish = self.plant.sample(&stage.end);
        }
        row
    }

    /// Ends step k's timing: its compute time spans wake-up (realtime) or
    /// the sample's publication (lockstep) to here. The record itself is
    /// written by [`Self::write_staged`] once the next sample is out, off the
    /// path to it. Returns the time (0 offline, where the record is written).
    #[inline]
    fn record(&mut self, row: Option<Sample>, st: &StepState) -> u64 {
        let Some(row) = row else {
            return 0;
        };
        let done = self.clock.now_ns();
        let compute = done.saturating_sub(st.woke_ns);
        self.records.record(Hist::Compute, compute);
        self.staged = Some(Staged {
            row,
            st: *st,
            compute_ns: compute,
            overruns: self.gate.pace_counts().overruns,
        });
        done
    }

    /// Writes the staged step's record into the flight log, with the row's
    /// outputs computed now (by the same model: anything that changes the
    /// model between steps must come after this).
    #[inline(always)]
    fn write_staged(&mut self) {
        // Offline nothing is ever staged: the test stays in the step, the
        // write (a model evaluation and the record) out of it.
        if self.staged.is_some() {
            self.write_staged_now();
        }
    }

    #[inline(never)]
    fn write_staged_now(&mut self) {
        if let Some(Staged {
            row,
            st,
            compute_ns,
            overruns,
        }) = self.staged.take()
        {
            let r = RowRef {
                step: row.step,
                t_ns: row.t_ns,
                state: &row.state,
                inputs: &row.inputs,
            };
            write_record(
                &mut self.sink,
                self.plant.model(),
                r,
                &st,
                (compute_ns, overruns, self.slack_ns),
            );
        }
    }

    /// A non-finite state or one beyond the watchdog's limits trips the e-stop.
    #[inline]
    fn check_watchdog(&self, k: u64) -> Result<(), EndReason> {
        match self.watchdog.trips(self.plant.state()) {
            Some((cause, value)) => Err(EndReason::EStop {
                step: k,
                cause,
                value,
            }),
            None => Ok(()),
        }
    }

    fn run_counts(&self) -> RunCounts {
        RunCounts {
            road_commands: self.road.commands,
            damper_commands: self.damper.commands,
            road: self.road.intake.counts,
            damper: self.damper.intake.counts,
            tuning: self.tuning.counts,
            ..self.counts
        }
    }

    /// After the last step: the final sample (at its own deadline in
    /// realtime), flagged FINAL, and the last stats snapshot.
    fn finish(mut self, end: EndReason) -> (RunOutcome, S) {
        self.write_staged();
        if end == EndReason::Completed {
            self.wait_for_final_deadline();
        }
        let estop = if matches!(end, EndReason::EStop { .. }) {
            sensor_flags::ESTOP
        } else {
            0
        };
        let flags = self.gate.flags()
            | contact_flags(&self.to_publish)
            | sensor_flags::FINAL
            | self.pending_flags
            | estop;
        self.publish(flags);
        let now = self.now_ns();
        let wall_ns = now.saturating_sub(self.start_ns);
        let steps = self.counts.steps;
        let rate = if wall_ns > 0 {
            steps as f64 * 1e9 / wall_ns as f64
        } else {
            0.0
        };
        self.publish_stats(steps, flags, rate, now);
        let outcome = RunOutcome {
            end,
            counts: self.run_counts(),
            pace: self.gate.pace_counts(),
            overrun_steps: std::mem::take(&mut self.overrun_steps),
            records: self.records,
            wall_ns,
        };
        (outcome, self.sink)
    }

    fn now_ns(&self) -> u64 {
        if self.gate.is_offline() {
            0
        } else {
            self.clock.now_ns()
        }
    }
}

/// The trajectory part of one step's record, by reference.
struct RowRef<'r> {
    step: u64,
    t_ns: u64,
    state: &'r State,
    inputs: &'r Inputs,
}

/// Writes one step's record with its outputs evaluated now, built in place
/// in the sink. `timing`: compute time \[ns\], overruns so far, and the
/// slack work after the previous step \[ns\].
#[inline]
fn write_record<S: StepSink>(
    sink: &mut S,
    model: &Model,
    row: RowRef<'_>,
    st: &StepState,
    (compute_ns, overruns, slack_ns): (u64, u64, u64),
) {
    let outputs = model.outputs(row.state, row.inputs);
    sink.push_with(|| {
        let mut rec = LogRecord::from_parts(row.step, row.t_ns, row.state, row.inputs, &outputs);
        rec.road_seq = st.road.seq;
        rec.road_answers_step = st.road.answers_step;
        rec.damper_seq = st.damper.seq;
        rec.damper_answers_step = st.damper.answers_step;
        rec.flags = st.flags;
        rec.slack_ns = slack_ns;
        rec.bits |= (st.road.fresh as u32 * record_bits::ROAD_FRESH)
            | (st.damper.fresh as u32 * record_bits::DAMPER_FRESH)
            | (st.road.fallback as u32 * record_bits::ROAD_FALLBACK)
            | (st.damper.fallback as u32 * record_bits::DAMPER_FALLBACK)
            | (st.tuned as u32 * record_bits::TUNED);
        rec.woke_ns = st.woke_ns;
        rec.wakeup_latency_ns = st.wakeup_latency_ns;
        rec.road_round_trip_ns = st.road_round_trip_ns;
        rec.damper_round_trip_ns = st.damper_round_trip_ns;
        rec.overruns = overruns;
        rec.compute_ns = compute_ns;
        rec
    });
}

/// Fills a wire sample from the plant's sample.
#[inline]
fn to_wire(
    s: &Sample,
    dt_ns: u64,
    flags: u32,
    (road_seq, damper_seq): (u64, u64),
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
        ..Default::default()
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

/// Waits until every external source has a publisher, or `timeout_ns`.
/// Returns the sources still missing.
pub fn wait_for_sources<C: Clock>(
    ports: &impl Transport,
    cfg: &RunConfig,
    clock: &C,
    timeout_ns: u64,
    stop: &AtomicBool,
) -> Vec<SourceKind> {
    let t0 = clock.now_ns();
    loop {
        let mut missing = Vec::new();
        if cfg.road == Source::External && ports.road_publishers() == 0 {
            missing.push(SourceKind::Road);
        }
        if cfg.damper == Source::External && ports.damper_publishers() == 0 {
            missing.push(SourceKind::Damper);
        }
        if missing.is_empty() || clock.now_ns() - t0 > timeout_ns || stop.load(Ordering::Relaxed) {
            return missing;
        }
        crate::pacing::wait_until(
            clock,
            clock.now_ns() + 1_000_000,
            WaitStrategy::Sleep,
            &mut |_, _| {},
        );
    }
}

#[cfg(test)]
mod tests;
