//! The step loop (docs/design.md): one pipeline of named stages for
//! realtime, lockstep, offline and replay runs, over components that own
//! their state (rapier's pipeline over the buffers it owns):
//!
//! - [`Gate`] (`gate.rs`): what a step waits for, and every question whose
//!   answer depends on the mode: the one place the modes differ;
//! - `Sources` (`sources.rs`): the road and damper inputs with their intake;
//! - `Owners` (`owners.rs`): who owns each external source;
//! - `Telemetry` (`telemetry.rs`): the `stats` snapshot and the slack's budget;
//! - `Tuning` (`tune.rs`): live-tuning requests and scheduled changes;
//! - the flight log, through its [`StepSink`].
//!
//! Step k: `wait_for_deadline` (realtime), `publish_sample` k (then the
//! staged record of step k - 1 is written and the scenario's road of step k
//! evaluated, while the answers are in flight), `await_answers` (lockstep),
//! `obey_estop_requests`, `take_inputs`, `integrate`, `record` (the compute
//! time; the record is staged), `check_watchdog`, and in the slack before
//! the next deadline, `slack`: telemetry, owners, tuning. Every buffer is
//! allocated in [`StepLoop::new`]; a step neither allocates nor makes a
//! system call beyond the transport's (and the waits'), except that in
//! lockstep the flight log's page upkeep runs in small pieces while an
//! answer is in flight (elsewhere a thread of the log's own does it).
//!
//! This file is the only `impl StepLoop`: the components take narrow
//! arguments and never reach back into the loop.

mod gate;
mod outcome;
mod overrun_watch;
mod owners;
pub mod profile;
mod row;
mod source;
mod sources;
mod telemetry;
mod transport;
mod tune;

use std::sync::atomic::{AtomicBool, Ordering};

use qrm_plant::{InternalInputs, Outputs, Plant, RoadSample, Sample, StageInputs};
use qrm_protocol::clock::Clock;
use qrm_protocol::wire::{sensor_flags, SensorSample};

pub use crate::run_config::RunConfig;
pub use crate::words::{EndReason, Mode, Source, SourceKind, TripCause};
pub use gate::Gate;
pub use outcome::{RunCounts, RunOutcome};
pub use overrun_watch::WARN_SHARE as OVERRUN_WARN_SHARE;
pub use source::{
    Actuator, Applied, Damper, Input, Plate, PublishLog, Route, Script, ScriptRow, StepInputs,
    PUBLISH_RING,
};
pub use sources::wait_for_sources;
pub use transport::{Offline, Transport};
pub use tune::TuneCounts;

use crate::flight_log::{StepSink, NONE_NS};
use crate::records::{Hist, LatencyRecords};
use crate::safety::Watchdog;
use crate::tuning::Settings;
use gate::Awaited;
use owners::Owners;
use row::{contact_flags, to_wire, write_record, RowRef, Staged, StepState};
use sources::Sources;
use telemetry::{SnapshotAt, Telemetry};
use tune::{ChangeContext, Tuning};

/// Realtime: the longest pre-roll for relayed sources \[ns\].
const MAX_PREROLL_NS: u64 = 10_000_000_000;

/// The step loop with every buffer it uses.
pub struct StepLoop<'a, T: Transport, C: Clock, S: StepSink> {
    plant: Plant,
    feed: InternalInputs,
    script: Option<&'a mut dyn Script>,
    sources: Sources,
    gate: Gate,
    ports: &'a T,
    clock: &'a C,
    sink: S,
    records: LatencyRecords,
    publishes: PublishLog,
    telemetry: Telemetry,
    counts: RunCounts,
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
    /// timeout, at most [`MAX_PREROLL_NS`]).
    preroll_ns: u64,
    owners: Owners,
    /// The slack work after the last step \[ns\] (0: none).
    slack_ns: u64,
    tuning: Tuning,
}

impl<S: StepSink> StepLoop<'static, Offline, qrm_protocol::clock::MonotonicClock, S> {
    /// An offline loop (`qrm simulate`, the studies, the benches): the
    /// scenario's `setup` stepped as `cfg` says ([`RunConfig::offline`],
    /// perhaps with delays or a watchdog), no IPC, no clock read.
    pub fn offline(setup: qrm_plant::Setup, cfg: &RunConfig, sink: S) -> Self {
        StepLoop::new(
            setup.plant,
            setup.inputs,
            cfg,
            &Offline,
            &qrm_protocol::clock::MonotonicClock,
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
        let (gate, start_ns) = Gate::new(cfg, clock);
        StepLoop {
            sources: Sources {
                road: Input::new(
                    Route::of(cfg.road),
                    Plate::new(cfg.limits.road, &start),
                    cfg.limits.road.timeout_ms,
                    cfg.delay.road,
                ),
                damper: Input::new(
                    Route::of(cfg.damper),
                    Damper::new(cfg.limits.damper),
                    cfg.limits.damper.timeout_ms,
                    cfg.delay.damper,
                ),
            },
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
            to_publish,
            last_wire: SensorSample::default(),
            road_ready: None,
            staged: None,
            pending_flags: 0,
            steps: cfg.steps,
            watchdog: cfg.watchdog,
            start_ns,
            preroll_ns: cfg.lockstep_timeout_ns.min(MAX_PREROLL_NS),
            owners: Owners::default(),
            slack_ns: 0,
            tuning: Tuning::default(),
        }
    }

    /// Applies `schedule`'s changes at their steps (a scenario's `[[tune]]`,
    /// or the changes of a recorded run).
    pub fn with_schedule(mut self, schedule: crate::tuning::Schedule) -> Self {
        self.tuning = Tuning::with_schedule(schedule);
        self
    }

    /// Takes the damper (and, with `road_too`, the road) from recorded rows.
    pub fn replaying(mut self, script: &'a mut dyn Script, road_too: bool) -> Self {
        self.script = Some(script);
        self.sources.damper.route = Route::Script;
        if road_too {
            self.sources.road.route = Route::Script;
        }
        self
    }

    /// Lockstep: the external sources' commands act as they did in a
    /// recorded realtime run (`--delay-profile`), chosen from the live
    /// controllers' answers; the samples say "one step late", as realtime's
    /// commands nominally are, so a rig aims its plate where it did then.
    pub fn with_delay_profile(mut self, profile: &profile::DelayProfile) -> Self {
        let (road, damper) = (&mut self.sources.road, &mut self.sources.damper);
        if road.external() {
            road.replay_profile(&profile.road);
        }
        if damper.external() {
            damper.replay_profile(&profile.damper);
        }
        self.delay_flags =
            sensor_flags::delay_bits(u32::from(road.external()), u32::from(damper.external()));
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
        self.sources.drain_internal(self.ports);
        self.sink.upkeep_in_flight();
        self.ports.prepare_next_sample();
        self.await_answers(k, &mut st, stop)?;
        self.owners.note_changes(self.ports, &mut self.sources);
        self.obey_estop_requests(k)?;
        let stage = self.take_inputs(k, &mut st)?;
        let row = self.integrate(&stage, &st);
        let done = self.record(row, &st);
        self.check_watchdog(k)?;
        self.slack(k, st.flags, done);
        Ok(())
    }

    /// Realtime: waits for the deadline of step k (the gate polls the
    /// sources meanwhile).
    #[inline]
    fn wait_for_deadline(&mut self, k: u64, st: &mut StepState) -> Result<(), EndReason> {
        if !self.gate.has_deadlines() {
            return Ok(());
        }
        let woke = self.gate.wait_for_deadline(
            k,
            self.clock,
            self.ports,
            &mut self.sources,
            &mut self.records,
            &mut self.pending_flags,
        )?;
        if let Some(w) = woke {
            st.woke_ns = w.woke_ns;
            st.computing_from_ns = w.woke_ns;
            st.wakeup_latency_ns = w.latency_ns;
        }
        Ok(())
    }

    /// Publishes sample k (the state x_k) and rings `tick`.
    #[inline]
    fn publish_sample(&mut self, k: u64, st: &mut StepState) {
        let fallback = if self.sources.in_fallback() {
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
        if self.gate.starts_at_publish() {
            st.woke_ns = now;
        }
        self.publishes.published(k, now);
    }

    fn publish(&mut self, flags: u32) -> u64 {
        if !self.gate.publishes() {
            // Nobody listens: count the sample, build nothing.
            self.counts.samples_published += 1;
            return 0;
        }
        let now = self.clock.now_ns();
        let overruns = self.gate.pace_counts().overruns;
        let mut wire = to_wire(
            &self.to_publish,
            self.plant.dt_ns(),
            flags,
            self.sources.applied_seqs(),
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
        // Without an overlap the road is evaluated where it is used,
        // without the copy (and its store-forwarding stall).
        if self.sources.road.route == Route::Scenario && self.gate.overlaps() {
            self.road_ready = Some((k, self.feed.road_stages(k)));
        }
    }

    /// Lockstep: waits for every external source's answer to sample k; a
    /// source silent for the timeout ends the run. While an answer is late
    /// the sample goes out again.
    #[inline]
    fn await_answers(
        &mut self,
        k: u64,
        st: &mut StepState,
        stop: &AtomicBool,
    ) -> Result<(), EndReason> {
        if !self.gate.awaits_answers() {
            return Ok(());
        }
        let mut republish_at = st.woke_ns + gate::LOCKSTEP_REPUBLISH_NS;
        loop {
            let awaited = self.gate.await_answers(
                k,
                st.woke_ns,
                &mut republish_at,
                self.clock,
                self.ports,
                &mut self.sources,
                stop,
            )?;
            match awaited {
                Awaited::Answered(at) => {
                    st.computing_from_ns = at;
                    return Ok(());
                }
                Awaited::Late(now) => self.answer_late(now),
            }
        }
    }

    /// A lockstep answer is late: sample k goes out again. A relay that
    /// remade its publisher (a `qrm link` reopening a bridge) sends the
    /// answer from a new one, refused while the old one is the owner:
    /// released here, not after the step.
    #[cold]
    fn answer_late(&mut self, now: u64) {
        if self.owners.check_due(now) {
            self.owners.check_alive(now, self.ports, &mut self.sources);
        }
        if self.ports.publish_sample(&self.last_wire) {
            self.counts.samples_republished += 1;
        }
    }

    /// An e-stop request from any publisher on either command service ends
    /// the run before the step.
    #[inline]
    fn obey_estop_requests(&self, k: u64) -> Result<(), EndReason> {
        let Some((source, r, external)) = self.sources.estop_request() else {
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
        let realtime = self.gate.has_deadlines();
        // Only a gate with deadlines has timeouts to watch.
        let now_ns = if realtime { self.clock.now_ns() } else { 0 };
        let params = self.plant.model().params();
        let mut i = StepInputs {
            k,
            t_k_ns: k * self.plant.dt_ns(),
            dt_s: self.plant.dt_s(),
            now_ns,
            realtime,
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
        let plate = self.sources.road.take(&mut i);
        let torque = self.sources.damper.take(&mut i);
        if plate.no_command || torque.no_command {
            self.counts.steps_without_command += 1;
        }
        st.road = self.sources.road.applied;
        st.damper = self.sources.damper.applied;
        st.road_round_trip_ns = plate.round_trip_ns;
        st.damper_round_trip_ns = torque.round_trip_ns;
        Ok(StageInputs::from_road(plate.value, torque.value))
    }

    /// Integrates step k. Without an overlap its record is written at once,
    /// straight from x_k (no row is kept); otherwise the row (x_k and the
    /// inputs at t_k) is returned, its outputs left for
    /// [`Self::write_staged`] to compute after the next sample is out: a
    /// model evaluation off the round trip.
    #[inline]
    fn integrate(&mut self, stage: &StageInputs, st: &StepState) -> Option<Sample> {
        let (step, dt_ns) = (self.plant.step_index(), self.plant.dt_ns());
        let row = if self.gate.overlaps() {
            Some(Sample {
                step,
                t_ns: step * dt_ns,
                state: *self.plant.state(),
                inputs: stage.start,
                outputs: Outputs::default(),
            })
        } else {
            let row = RowRef {
                step,
                t_ns: step * dt_ns,
                state: self.plant.state(),
                inputs: &stage.start,
            };
            let timing = (NONE_NS, 0, self.slack_ns);
            write_record(&mut self.sink, self.plant.model(), row, st, timing);
            None
        };
        self.plant.advance(stage);
        self.counts.steps += 1;
        // Nobody reads the next sample where none is published: no outputs.
        if self.gate.publishes() {
            self.to_publish = self.plant.sample(&stage.end);
        }
        row
    }

    /// Ends step k's timing: its compute time spans wake-up (realtime) or
    /// the last answer's arrival (lockstep: the round trip before it is the
    /// controllers', in the round-trip histograms) to here. The record itself is
    /// written by [`Self::write_staged`] once the next sample is out, off the
    /// path to it. Returns the time (0 where the record is written at once).
    #[inline]
    fn record(&mut self, row: Option<Sample>, st: &StepState) -> u64 {
        let Some(row) = row else {
            return 0;
        };
        let done = self.clock.now_ns();
        let compute = done.saturating_sub(st.computing_from_ns);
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
        // Without an overlap nothing is ever staged: the test stays in the
        // step, the write (a model evaluation and the record) out of it.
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
            let timing = (compute_ns, overruns, self.slack_ns);
            write_record(&mut self.sink, self.plant.model(), r, &st, timing);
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

    /// After step k: telemetry, owners and tuning, if due and if there is room.
    #[inline]
    fn slack(&mut self, k: u64, flags: u32, now: u64) {
        self.slack_ns = 0;
        if !self.gate.times() {
            return;
        }
        let stats_due = self.telemetry.due(now);
        let owners_due = self.owners.check_due(now);
        let params_due = self.params_due() && self.answers_in_for_params(k, now);
        if !stats_due && !owners_due && !params_due {
            return;
        }
        self.slack_work(k, flags, now, (stats_due, owners_due, params_due));
    }

    #[inline(never)]
    fn slack_work(&mut self, k: u64, flags: u32, now: u64, due: (bool, bool, bool)) {
        let (stats_due, owners_due, params_due) = due;
        let now = match self.gate.next_deadline_ns() {
            Some(deadline) => match self.room_before(k, now, deadline) {
                Some(now) => now,
                None => {
                    self.telemetry.postponed();
                    return;
                }
            },
            None => now,
        };
        if stats_due {
            let rate = self.telemetry.next_interval(k + 1, now);
            self.publish_stats(k + 1, flags, rate, now);
        }
        if owners_due {
            self.owners.check_alive(now, self.ports, &mut self.sources);
        }
        if params_due {
            // Checked after step k: a change acts from step k + 1.
            self.serve_params(k + 1);
        }
        let cost = self.clock.now_ns().saturating_sub(now);
        self.slack_ns = cost.max(1);
        self.telemetry.worked(cost);
    }

    /// Realtime: waits (polling) until every external source answered
    /// sample k or a quarter period went by, then says whether the work
    /// fits before `deadline`. `None`: postpone it to a later step.
    fn room_before(&mut self, k: u64, mut now: u64, deadline: u64) -> Option<u64> {
        let give_up = now + self.gate.period_ns() / 4;
        while self.sources.missing_answer(k).is_some() && now < give_up {
            self.clock.spin_once();
            now = self.clock.now_ns();
            self.gate.poll(self.ports, &mut self.sources, now, true, k);
        }
        let budget = self.telemetry.budget_ns(self.gate.period_ns());
        (deadline.saturating_sub(now) > budget).then_some(now)
    }

    /// Publishes a `stats` snapshot.
    fn publish_stats(&mut self, step: u64, flags: u32, rate_hz: f64, now_ns: u64) {
        let counts = self.run_counts();
        let at = SnapshotAt {
            step,
            flags,
            rate_hz,
            now_ns,
            dt_ns: self.plant.dt_ns(),
        };
        let faults = counts.road.faults() + counts.damper.faults();
        let snap = telemetry::snapshot(&at, self.gate.pace_counts(), faults, &self.records);
        self.ports.publish_stats(&snap);
    }

    /// Applies the changes acting from step k, before sample k goes out.
    #[inline]
    fn apply_changes(&mut self, k: u64, st: &mut StepState) {
        if self.tuning.due(k) {
            self.apply_due(k, st);
        }
    }

    #[cold]
    fn apply_due(&mut self, k: u64, st: &mut StepState) {
        // The row of step k - 1 is made with the model it ran with.
        self.write_staged();
        let mut s = self.settings();
        self.tuning.apply_due(k, &mut s, &mut self.sink);
        self.put_settings(&s);
        st.tuned = true;
        self.pending_flags |= sensor_flags::TUNED;
        if self.gate.publishes() {
            // Sample k is x_k with the outputs of the model it now runs.
            self.to_publish = self.plant.sample(&self.to_publish.inputs);
        }
    }

    /// Everything tunable, as it is now.
    fn settings(&self) -> Settings {
        let (road, damper) = (&self.sources.road, &self.sources.damper);
        Settings {
            params: *self.plant.model().params(),
            controller: *self.feed.controller(),
            road_scale: self.feed.road_scale(),
            limits: crate::safety::Limits {
                road: road.actuator.limits,
                damper: damper.actuator.limits,
            },
            watchdog: self.watchdog,
            road_internal: road.route == Route::Scenario,
            damper_internal: damper.route == Route::Scenario,
            // The delays in force, as the samples carry them (a delay
            // profile's resimulation changes them run by run).
            damper_delay_steps: sensor_flags::delay_steps(self.delay_flags).1,
        }
    }

    fn put_settings(&mut self, s: &Settings) {
        if s.params != *self.plant.model().params() {
            // Checked when accepted: set_params cannot refuse them.
            let _ = self.plant.set_params(s.params);
        }
        self.feed.set_controller(s.controller);
        self.feed.set_road_scale(s.road_scale);
        let (road, damper) = (&mut self.sources.road, &mut self.sources.damper);
        road.actuator.limits = s.limits.road;
        road.set_timeout_ms(s.limits.road.timeout_ms);
        damper.actuator.limits = s.limits.damper;
        damper.set_timeout_ms(s.limits.damper.timeout_ms);
        self.watchdog = s.watchdog;
    }

    /// After step k (realtime: in the slack; lockstep: at once, every
    /// answer to sample k being in): a request is waiting, none pending.
    #[inline]
    fn params_due(&self) -> bool {
        self.tuning.pending_is_free() && self.ports.param_request_waiting()
    }

    /// Realtime: whether a waiting request may be served in this slack
    /// (a step whose answers are all in, looked at once, now).
    fn answers_in_for_params(&mut self, k: u64, now: u64) -> bool {
        if !self.gate.has_deadlines() {
            return true;
        }
        if self.sources.missing_answer(k).is_some() {
            // Not busy: the plant was not polling while the answer came, so
            // its round trip is taken from its send time, not from now.
            self.gate.poll(self.ports, &mut self.sources, now, false, k);
        }
        let answers_in = self.sources.missing_answer(k).is_none();
        self.tuning.may_serve(answers_in)
    }

    /// Answers one request; a change it makes acts from `applies_at`.
    #[cold]
    fn serve_params(&mut self, applies_at: u64) {
        let settings = self.settings();
        let ctx = ChangeContext {
            integrator: self.plant.integrator(),
            dt_s: self.plant.dt_s(),
            state: self.plant.state(),
            inputs: &self.to_publish.inputs,
            steps: self.steps,
            change_room: self.sink.change_room(),
        };
        let tuning = &mut self.tuning;
        self.ports
            .serve_param_request(&mut |req| tuning.answer(req, &settings, applies_at, &ctx));
    }

    /// Realtime across hosts: before step 0, sample 0 goes out every
    /// [`LOCKSTEP_REPUBLISH_NS`](gate::LOCKSTEP_REPUBLISH_NS) until every
    /// external source whose only publishers are relays (`qrm link`) has
    /// answered it, for at most the lockstep timeout (10 s at most). A
    /// relay publishes from the moment its link runs, before its remote
    /// client can see a sample (the link still discovering the plant's
    /// services), so without this a remote controller meets a plant already
    /// in fallback. The clock of the run (its deadlines, its timeouts)
    /// starts after it; the answers to the pre-roll sample are not applied
    /// (the clients answer sample 1 next, the copy of sample 0 at the start
    /// being one they have).
    fn relay_preroll(&mut self, stop: &AtomicBool) -> Result<(), EndReason> {
        if !self.gate.has_deadlines() {
            return Ok(());
        }
        let (road, damper) = (&self.sources.road, &self.sources.damper);
        let road = road.external() && self.ports.relays_only(SourceKind::Road);
        let damper = damper.external() && self.ports.relays_only(SourceKind::Damper);
        if !road && !damper {
            return Ok(());
        }
        let t0 = self.clock.now_ns();
        let mut next = t0;
        loop {
            let now = self.clock.now_ns();
            if stop.load(Ordering::Relaxed) {
                return Err(EndReason::Stopped);
            }
            if now >= next {
                let mut st = StepState::START;
                self.publish_sample(0, &mut st);
                self.counts.samples_republished += 1;
                next = now + gate::LOCKSTEP_REPUBLISH_NS;
            }
            self.gate.poll(self.ports, &mut self.sources, now, true, 0);
            let answered = (!road || self.sources.road.intake.has_answered(0))
                && (!damper || self.sources.damper.intake.has_answered(0));
            if answered || now - t0 > self.preroll_ns {
                break;
            }
            self.clock.sleep_until_ns((now + 200_000).min(next));
        }
        // The run starts now: its deadlines, its timeouts, its sample 0.
        let now = self.clock.now_ns();
        self.gate.restart(now);
        self.start_ns = now;
        self.sources.forget_pending();
        Ok(())
    }

    fn run_counts(&self) -> RunCounts {
        let (road, damper) = (&self.sources.road, &self.sources.damper);
        RunCounts {
            road_commands: road.commands,
            damper_commands: damper.commands,
            road: road.intake.counts,
            damper: damper.intake.counts,
            tuning: self.tuning.counts(),
            ..self.counts
        }
    }

    /// After the last step: the final sample (at its own deadline in
    /// realtime), flagged FINAL, and the last stats snapshot.
    fn finish(mut self, end: EndReason) -> (RunOutcome, S) {
        self.write_staged();
        if end == EndReason::Completed {
            self.gate.wait_for_final_deadline(self.clock);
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
            overrun_steps: self.gate.take_overrun_steps(),
            records: self.records,
            wall_ns,
        };
        (outcome, self.sink)
    }

    fn now_ns(&self) -> u64 {
        if self.gate.times() {
            self.clock.now_ns()
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests;
