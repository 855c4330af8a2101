//! The two command sources, road and damper, behind one abstraction: where
//! the input comes from ([`Route`]), the intake of external commands, the
//! limits, the timeout with its fallback, and what was applied.

use qrm_plant::{hold_stages, DelayLine, InternalInputs, Params, RoadSample, State};

use super::profile::{ProfileReplay, ProfileStep, SourceProfile};
use crate::flight_log::NONE_NS;
use crate::intake::{Command, Observed, SourceIntake};
use crate::records::{Hist, LatencyRecords};
use crate::safety::{
    check_abs, check_rate, Checked, DamperLimits, PlateFallback, RoadLimits, SourceCounts,
};
use crate::words::{Source, SourceKind};
use qrm_protocol::wire::{sensor_flags, DamperCommand, RoadCommand};

/// Where an input comes from in this run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// The scenario's road or controller, inside the plant.
    Scenario,
    /// Commands over IPC, through intake, limits and fallback.
    Commands,
    /// The values a recorded run applied (replay).
    Script,
}

impl Route {
    /// The route of a configured source (a replay re-routes it to `Script`).
    pub fn of(source: Source) -> Route {
        match source {
            Source::Internal => Route::Scenario,
            Source::External => Route::Commands,
        }
    }
}

/// What a recorded run applied at one step (a row of `commands.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScriptRow {
    /// Plate \[m\].
    pub u_m: f64,
    /// Plate velocity \[m/s\].
    pub u_dot_m_s: f64,
    /// Torque \[N m\].
    pub t_a_nm: f64,
}

/// Recorded inputs, one row per step (replay).
pub trait Script {
    /// The row of step `k`; `None` when the recording has no more.
    fn row(&mut self, k: u64) -> Option<ScriptRow>;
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
    /// The source was in its fallback over the step.
    pub fallback: bool,
}

impl Applied {
    /// No command.
    pub const NONE: Applied = Applied {
        seq: 0,
        answers_step: 0,
        fresh: false,
        fallback: false,
    };
}

/// What the loop hands a source for one step.
pub struct StepInputs<'c> {
    /// Step index k.
    pub k: u64,
    /// k dt \[ns\].
    pub t_k_ns: u64,
    /// dt \[s\].
    pub dt_s: f64,
    /// Wall clock after the wait \[ns\].
    pub now_ns: u64,
    /// Realtime (timeouts apply).
    pub realtime: bool,
    /// Loop start \[ns\]: a source silent from the start times out from here.
    pub start_ns: u64,
    /// The scenario's road and controller.
    pub feed: &'c mut InternalInputs,
    /// The rover.
    pub params: &'c Params,
    /// x_k.
    pub state: &'c State,
    /// The recorded row of this step (replay).
    pub script: ScriptRow,
    /// The scenario's road, if already evaluated, with the step it is of.
    pub road_ready: &'c mut Option<(u64, [RoadSample; 3])>,
    /// Flags of the next sample (limits set [`sensor_flags::LIMIT`]).
    pub flags: &'c mut u32,
    /// The histograms (age, round trip).
    pub records: &'c mut LatencyRecords,
    /// When each recent sample went out.
    pub publishes: &'c PublishLog,
    /// Round trips that found no publish time.
    pub unmatched: &'c mut u64,
}

/// What one source puts on the plant over a step.
pub struct Taken<V> {
    /// The input.
    pub value: V,
    /// An external source with no command yet.
    pub no_command: bool,
    /// Round trip of the command applied fresh here \[ns\]; [`NONE_NS`]: none.
    pub round_trip_ns: u64,
}

/// One kind of actuator: its payload, its limits and its fallback.
pub trait Actuator {
    /// The command payload.
    type Cmd: Command;
    /// What it puts on the plant over a step.
    type Value: Copy;
    /// Which source.
    const KIND: SourceKind;
    /// The scenario's value at step k.
    fn from_scenario(i: &mut StepInputs<'_>) -> Self::Value;
    /// A recorded value.
    fn from_script(row: &ScriptRow, dt_s: f64) -> Self::Value;
    /// Checks a fresh command against the limits (counting and flagging
    /// what they do); false: rejected, the last valid one holds.
    fn accept(
        &mut self,
        cmd: &Self::Cmd,
        i: &mut StepInputs<'_>,
        counts: &mut SourceCounts,
    ) -> bool;
    /// An internal source's value through the same limits (counted and
    /// flagged as a command's are): a limit protects the rig whoever
    /// commands it. Within every limit, `v` bit for bit.
    fn limit(
        &mut self,
        v: Self::Value,
        i: &mut StepInputs<'_>,
        counts: &mut SourceCounts,
    ) -> Self::Value;
    /// The source just timed out.
    fn on_timeout(&mut self) {}
    /// The value in fallback.
    fn fallback(&self, dt_s: f64) -> Self::Value;
    /// The value from the last accepted command; `None` before the first.
    fn held(&self, t_k_ns: u64, dt_s: f64) -> Option<Self::Value>;
    /// The value before any command.
    fn idle(&self, dt_s: f64) -> Self::Value;
    /// Remembers what went on the plant (rate limits start from it).
    fn applied(&mut self, v: &Self::Value);
}

/// One input of the plant with its route and state.
pub struct Input<A: Actuator> {
    /// Where it comes from.
    pub route: Route,
    /// Intake of external commands.
    pub intake: SourceIntake<A::Cmd>,
    /// Limits and held state.
    pub actuator: A,
    /// No fresh command within the timeout.
    pub in_fallback: bool,
    /// The command applied over the last step.
    pub applied: Applied,
    /// Fresh commands applied.
    pub commands: u64,
    timeout_ms: Option<f64>,
    /// Injected delay of the commands (lockstep `--delay-steps`).
    commands_line: DelayLine<Observed<A::Cmd>>,
    /// Injected delay of the scenario's own value (the internal controller).
    scenario_line: DelayLine<A::Value>,
    /// A recorded realtime run's profile, replayed (`--delay-profile`).
    profile: Option<ProfileReplay<Observed<A::Cmd>>>,
}

impl<A: Actuator> Input<A> {
    /// An input on `route` whose commands (or internal values) act
    /// `delay_steps` after the sample they answer (lockstep and offline).
    pub fn new(route: Route, actuator: A, timeout_ms: Option<f64>, delay_steps: u32) -> Self {
        Input {
            route,
            intake: SourceIntake::new(A::KIND),
            actuator,
            in_fallback: false,
            applied: Applied::default(),
            commands: 0,
            timeout_ms,
            commands_line: DelayLine::new(delay_steps),
            scenario_line: DelayLine::new(delay_steps),
            profile: None,
        }
    }

    /// Commands act as they did in a recorded realtime run (`profile`),
    /// chosen from the live controller's answers to every sample.
    pub fn replay_profile(&mut self, profile: &SourceProfile) {
        self.profile = Some(ProfileReplay::new(profile));
    }

    /// The command acting over step k under the profile: the live answer
    /// to the sample the recorded run's command answered, or nothing; a
    /// recorded timeout puts the source into its fallback here.
    fn acting_by_profile(
        &mut self,
        k: u64,
        arrived: Option<Observed<A::Cmd>>,
    ) -> Option<Observed<A::Cmd>> {
        let replay = self.profile.as_mut()?;
        if let Some(o) = arrived {
            replay.keep(o.cmd.answers_step(), o);
        }
        let (step, acting) = replay.at(k, |o| o.cmd.answers_step());
        if step == ProfileStep::EnterFallback && !self.in_fallback {
            self.enter_fallback();
        }
        acting
    }

    /// A new timeout (live tuning), from the next step on.
    pub fn set_timeout_ms(&mut self, timeout_ms: Option<f64>) {
        self.timeout_ms = timeout_ms;
    }

    /// Commands arrive over IPC.
    pub fn external(&self) -> bool {
        self.route == Route::Commands
    }

    /// The input over step k.
    #[inline]
    pub fn take(&mut self, i: &mut StepInputs<'_>) -> Taken<A::Value> {
        let taken = match self.route {
            Route::Scenario => {
                // Computed from x_k, acting over step k + delay; before the
                // first one acts, the source's start value holds.
                let now = A::from_scenario(i);
                let value = match self.scenario_line.pass(i.k, Some(now)) {
                    Some(v) => self.actuator.limit(v, i, &mut self.intake.counts),
                    None => self.actuator.idle(i.dt_s),
                };
                Taken {
                    value,
                    no_command: false,
                    round_trip_ns: NONE_NS,
                }
            }
            Route::Script => Taken {
                value: A::from_script(&i.script, i.dt_s),
                no_command: false,
                round_trip_ns: NONE_NS,
            },
            Route::Commands => self.take_command(i),
        };
        self.actuator.applied(&taken.value);
        taken
    }

    fn take_command(&mut self, i: &mut StepInputs<'_>) -> Taken<A::Value> {
        let mut round_trip_ns = NONE_NS;
        self.applied.fresh = false;
        // A command answering sample k acts over step k + delay (0: at once),
        // or when the recorded run's did (a delay profile).
        let arrived = self.intake.pending.take();
        let acting = if self.profile.is_some() {
            self.acting_by_profile(i.k, arrived)
        } else {
            self.commands_line.pass(i.k, arrived)
        };
        if let Some(o) = acting {
            if self.actuator.accept(&o.cmd, i, &mut self.intake.counts) {
                self.commands += 1;
                round_trip_ns = note_command::<A>(i, &o);
                self.applied = Applied {
                    seq: o.cmd.seq(),
                    answers_step: o.cmd.answers_step(),
                    fresh: true,
                    fallback: false,
                };
                if self.in_fallback {
                    self.in_fallback = false;
                    self.intake.counts.recoveries += 1;
                }
            }
        }
        if i.realtime {
            self.watch_timeout(i.start_ns, i.now_ns);
        }
        let dt_s = i.dt_s;
        let (value, no_command) = if self.in_fallback {
            self.intake.counts.fallback_steps += 1;
            (self.actuator.fallback(dt_s), false)
        } else {
            match self.actuator.held(i.t_k_ns, dt_s) {
                Some(v) => (v, false),
                None => (self.actuator.idle(dt_s), true),
            }
        };
        self.applied.fallback = self.in_fallback;
        Taken {
            value,
            no_command,
            round_trip_ns,
        }
    }

    /// Puts a source silent past its timeout into fallback and releases its
    /// publisher (so a restarted one is taken).
    fn watch_timeout(&mut self, start_ns: u64, now_ns: u64) {
        let Some(t) = self.timeout_ms else {
            return;
        };
        let since = self.intake.last_fresh_ns.unwrap_or(start_ns).max(start_ns);
        if self.in_fallback || (now_ns.saturating_sub(since) as f64) <= t * 1e6 {
            return;
        }
        self.enter_fallback();
        self.intake.release();
    }

    /// The source timed out (live, or where a replayed run's did): its
    /// fallback from this step on, until a fresh command is accepted.
    fn enter_fallback(&mut self) {
        self.in_fallback = true;
        self.intake.counts.timeouts += 1;
        self.actuator.on_timeout();
    }
}

/// Records the age and round trip of a command applied for the first time.
#[inline]
fn note_command<A: Actuator>(i: &mut StepInputs<'_>, o: &Observed<A::Cmd>) -> u64 {
    let (age, round_trip) = match A::KIND {
        SourceKind::Road => (Hist::AgeRoad, Hist::RoundTripRoad),
        SourceKind::Damper => (Hist::AgeDamper, Hist::RoundTripDamper),
    };
    let answers = o.cmd.answers_step();
    i.records.record(age, i.k.saturating_sub(answers));
    match i.publishes.published_at(answers) {
        Some(t) => {
            let rt = o.seen_ns.saturating_sub(t);
            i.records.record(round_trip, rt);
            rt
        }
        None => {
            *i.unmatched += 1;
            NONE_NS
        }
    }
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

/// Publish times of the recent samples, to match commands to what they answer.
pub struct PublishLog {
    at_ns: Box<[u64; PUBLISH_RING]>,
    /// The newest sample published.
    pub up_to: u64,
}

/// Samples whose publish time is kept.
pub const PUBLISH_RING: usize = 4096;

impl Default for PublishLog {
    fn default() -> Self {
        PublishLog {
            at_ns: Box::new([0; PUBLISH_RING]),
            up_to: 0,
        }
    }
}

impl PublishLog {
    /// Sample k went out at `at_ns`.
    #[inline]
    pub fn published(&mut self, k: u64, at_ns: u64) {
        self.at_ns[(k as usize) % PUBLISH_RING] = at_ns;
        self.up_to = k;
    }

    /// When sample k went out, if still kept.
    #[inline]
    pub fn published_at(&self, k: u64) -> Option<u64> {
        (self.up_to.saturating_sub(k) < PUBLISH_RING as u64)
            .then(|| self.at_ns[(k as usize) % PUBLISH_RING])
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

/// The rig plate: stroke, velocity and acceleration limits; hold or ramp.
pub struct Plate {
    pub(super) limits: RoadLimits,
    /// The last road command accepted, values as applied after the limits.
    cmd: Option<RoadCommand>,
    /// Plate velocity over the previous step.
    last_u_dot_m_s: f64,
    /// Where the plate ended the previous step.
    here_m: f64,
}

impl Plate {
    /// A plate starting where the scenario's road starts.
    pub fn new(limits: RoadLimits, start: &[RoadSample; 3]) -> Plate {
        Plate {
            limits,
            cmd: None,
            last_u_dot_m_s: start[0].u_dot_m_s,
            here_m: start[2].u_m,
        }
    }
}

impl Actuator for Plate {
    type Cmd = RoadCommand;
    type Value = [RoadSample; 3];
    const KIND: SourceKind = SourceKind::Road;

    #[inline]
    fn from_scenario(i: &mut StepInputs<'_>) -> Self::Value {
        match i.road_ready.take() {
            Some((at, r)) if at == i.k => r,
            _ => i.feed.road_stages(i.k),
        }
    }

    fn from_script(row: &ScriptRow, dt_s: f64) -> Self::Value {
        hold_stages(row.u_m, row.u_dot_m_s, dt_s)
    }

    fn accept(&mut self, cmd: &RoadCommand, i: &mut StepInputs<'_>, c: &mut SourceCounts) -> bool {
        let lim = &self.limits;
        let flags = &mut *i.flags;
        let u = plate_at(cmd, i.t_k_ns);
        let checked = apply_check(
            check_abs(u, &lim.stroke_m),
            &mut c.amplitude_clamped,
            &mut c.amplitude_rejected,
            flags,
        )
        .zip(apply_check(
            check_abs(cmd.u_dot_m_s, &lim.velocity_m_s),
            &mut c.rate_clamped,
            &mut c.rate_rejected,
            flags,
        ))
        .and_then(|(u, v)| {
            apply_check(
                check_rate(v, self.last_u_dot_m_s, i.dt_s, &lim.acceleration_m_s2),
                &mut c.acceleration_clamped,
                &mut c.acceleration_rejected,
                flags,
            )
            .map(|v| (u, v))
        });
        let Some((u, v)) = checked else {
            return false;
        };
        self.cmd = Some(RoadCommand {
            u_m: u,
            u_dot_m_s: v,
            sim_time_ns: i.t_k_ns,
            ..*cmd
        });
        true
    }

    fn limit(
        &mut self,
        v: [RoadSample; 3],
        i: &mut StepInputs<'_>,
        c: &mut SourceCounts,
    ) -> [RoadSample; 3] {
        // A road command carrying the values at t_k, through the command
        // path itself: where a limit bites, the plate over the step is that
        // command's first-order hold; a rejected one keeps the last (as for
        // any rig). Where none bites, the road's own stages, bit for bit.
        let at_t_k = RoadCommand {
            u_m: v[0].u_m,
            u_dot_m_s: v[0].u_dot_m_s,
            sim_time_ns: i.t_k_ns,
            ..RoadCommand::default()
        };
        let accepted = self.accept(&at_t_k, i, c);
        match self.cmd {
            Some(cmd) if accepted && cmd.u_m == at_t_k.u_m && cmd.u_dot_m_s == at_t_k.u_dot_m_s => {
                v
            }
            _ => self
                .held(i.t_k_ns, i.dt_s)
                .unwrap_or_else(|| self.idle(i.dt_s)),
        }
    }

    fn fallback(&self, dt_s: f64) -> Self::Value {
        let here = self.here_m;
        match self.limits.fallback {
            PlateFallback::Hold => hold_stages(here, 0.0, dt_s),
            PlateFallback::Ramp => {
                let v = self.limits.velocity_m_s.map_or(1.0, |l| l.limit);
                let u_dot = if here.abs() > v * dt_s {
                    -v.copysign(here)
                } else {
                    -here / dt_s
                };
                hold_stages(here, u_dot, dt_s)
            }
        }
    }

    fn held(&self, t_k_ns: u64, dt_s: f64) -> Option<Self::Value> {
        self.cmd.as_ref().map(|cmd| {
            let mut u = plate_at(cmd, t_k_ns);
            // A held command drifting by its own velocity stays within the stroke.
            if let Checked::Clamped(c) = check_abs(u, &self.limits.stroke_m) {
                u = c;
            }
            hold_stages(u, cmd.u_dot_m_s, dt_s)
        })
    }

    fn idle(&self, dt_s: f64) -> Self::Value {
        // No rig yet: the plate stays where the road starts.
        hold_stages(self.here_m, 0.0, dt_s)
    }

    #[inline]
    fn applied(&mut self, v: &Self::Value) {
        self.last_u_dot_m_s = v[0].u_dot_m_s;
        self.here_m = v[2].u_m;
    }
}

/// The active damper: torque and torque-rate limits; fallback T_a = 0.
pub struct Damper {
    pub(super) limits: DamperLimits,
    /// The torque the newest valid command asks for, after the amplitude limit.
    target_nm: Option<f64>,
    /// The torque applied over the previous step.
    last_nm: f64,
}

impl Damper {
    /// A damper at rest.
    pub fn new(limits: DamperLimits) -> Damper {
        Damper {
            limits,
            target_nm: None,
            last_nm: 0.0,
        }
    }
}

impl Actuator for Damper {
    type Cmd = DamperCommand;
    type Value = f64;
    const KIND: SourceKind = SourceKind::Damper;

    #[inline]
    fn from_scenario(i: &mut StepInputs<'_>) -> f64 {
        i.feed.controller().torque_nm(i.params, i.state)
    }

    fn from_script(row: &ScriptRow, _dt_s: f64) -> f64 {
        row.t_a_nm
    }

    fn accept(
        &mut self,
        cmd: &DamperCommand,
        i: &mut StepInputs<'_>,
        c: &mut SourceCounts,
    ) -> bool {
        let lim = &self.limits;
        let Some(t) = apply_check(
            check_abs(cmd.t_a_nm, &lim.torque_nm),
            &mut c.amplitude_clamped,
            &mut c.amplitude_rejected,
            i.flags,
        ) else {
            return false;
        };
        let rate_ok = match check_rate(t, self.last_nm, i.dt_s, &lim.torque_rate_nm_s) {
            Checked::Ok(_) => true,
            Checked::Clamped(_) => {
                c.rate_clamped += 1;
                *i.flags |= sensor_flags::LIMIT;
                true
            }
            Checked::Rejected => {
                c.rate_rejected += 1;
                *i.flags |= sensor_flags::LIMIT;
                false
            }
        };
        if rate_ok {
            self.target_nm = Some(t);
        }
        rate_ok
    }

    fn limit(&mut self, t: f64, i: &mut StepInputs<'_>, c: &mut SourceCounts) -> f64 {
        // A command asking for `t`, through the command path itself: a
        // rejected one keeps the last; within every limit, `t` bit for bit.
        let ask = DamperCommand {
            t_a_nm: t,
            ..DamperCommand::default()
        };
        self.accept(&ask, i, c);
        self.held(i.t_k_ns, i.dt_s).unwrap_or(self.last_nm)
    }

    fn on_timeout(&mut self) {
        self.target_nm = None;
    }

    fn fallback(&self, _dt_s: f64) -> f64 {
        0.0
    }

    fn held(&self, _t_k_ns: u64, dt_s: f64) -> Option<f64> {
        // A rate-limited torque slews toward its target, one step at a time.
        self.target_nm.map(|t| {
            match check_rate(t, self.last_nm, dt_s, &self.limits.torque_rate_nm_s) {
                Checked::Clamped(v) => v,
                _ => t,
            }
        })
    }

    fn idle(&self, _dt_s: f64) -> f64 {
        0.0
    }

    #[inline]
    fn applied(&mut self, v: &f64) {
        self.last_nm = *v;
    }
}
