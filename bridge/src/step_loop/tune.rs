//! Live tuning in the loop: requests on `params` answered after a step,
//! one per step (realtime: in the slack; lockstep: once every answer to
//! the step's sample is in, so a request sent before that answer acts from
//! the next step, whatever the timing), and every change applied at a step
//! boundary, before the sample of that step is published.
//!
//! The step a change acts from is known when it is accepted and is in the
//! answer; the change is written to the flight log's change table and the
//! step's record, and flagged `TUNED` in the sample, so that a replay (or a
//! resimulation) applies it again at the same step: bit for bit.

use qrm_plant::{Inputs, IntegratorKind, State};
use qrm_protocol::params::{encode, param_flags, param_op, ParamRequest, ParamResponse};
use qrm_protocol::wire::PROTOCOL_VERSION;
use serde::Serialize;

use crate::flight_log::{ChangeRecord, StepSink};
use crate::tuning::{lookup, Change, ChangeSource, Refusal, Schedule, Settings, Tunable, TUNABLES};

/// Requests and changes of one run (`summary.json` `counts.tuning`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TuneCounts {
    /// Requests answered.
    pub requests: u64,
    /// SET requests accepted.
    pub accepted: u64,
    /// Requests refused (nothing changed).
    pub refused: u64,
    /// Changes applied (requests and schedule).
    pub applied: u64,
}

/// The loop's tuning state.
#[derive(Debug, Default)]
pub struct Tuning {
    /// Changes at known steps (scenario, recorded run).
    schedule: Schedule,
    /// An accepted request, acting from its step.
    pending: Option<Change>,
    /// Counters.
    counts: TuneCounts,
    /// Slacks a waiting request was put off for a late answer.
    put_off: u32,
}

/// Slacks a request is put off for an answer not yet in, at most: past
/// them it is served like the other slack work (which waits for the answer).
const PUT_OFF_STEPS: u32 = 8;

/// What a change is checked against besides the settings: the plant now.
pub struct ChangeContext<'c> {
    /// The run's integrator.
    pub integrator: IntegratorKind,
    /// Its step \[s\].
    pub dt_s: f64,
    /// The state now.
    pub state: &'c State,
    /// The inputs now.
    pub inputs: &'c Inputs,
    /// Steps of the run.
    pub steps: u64,
    /// The log's change table has room.
    pub change_room: bool,
}

impl Tuning {
    /// Tuning that also applies `schedule`'s changes at their steps.
    pub fn with_schedule(schedule: Schedule) -> Tuning {
        Tuning {
            schedule,
            ..Default::default()
        }
    }

    /// The counters.
    pub fn counts(&self) -> TuneCounts {
        self.counts
    }

    /// A change acts from step k.
    #[inline]
    pub fn due(&self, k: u64) -> bool {
        self.schedule.due(k) || self.pending.is_some_and(|c| c.step <= k)
    }

    fn take_due(&mut self, k: u64) -> Option<Change> {
        self.schedule
            .take_due(k)
            .or_else(|| self.pending.take_if(|c| c.step <= k))
    }
}

impl Tuning {
    /// Applies every change acting from step k to `s`, each noted in the
    /// log's change table; returns how many.
    #[cold]
    pub fn apply_due<S: StepSink>(&mut self, k: u64, s: &mut Settings, sink: &mut S) -> u64 {
        let mut applied = 0;
        while let Some(c) = self.take_due(k) {
            let previous = s.value(c.tunable).unwrap_or(c.previous);
            if s.apply(c.tunable, c.value).is_err() {
                // A recorded change this run's rules refuse cannot have
                // been applied by the run that recorded it.
                continue;
            }
            self.counts.applied += 1;
            applied += 1;
            sink.note_change(&ChangeRecord::new(
                k,
                c.tunable.name,
                c.value,
                previous,
                c.source.code(),
                self.counts.applied as u32,
            ));
        }
        applied
    }

    /// No accepted request waits for its step.
    #[inline]
    pub fn pending_is_free(&self) -> bool {
        self.pending.is_none()
    }

    /// Realtime: whether a waiting request may be served in this slack,
    /// `answers_in` saying whether every answer to the step's sample is in.
    /// It waits for such a step for a few steps at most: spinning for a
    /// late answer, as the other slack work does, would hold a core the
    /// controller may need, at every step of a flood of requests.
    pub fn may_serve(&mut self, answers_in: bool) -> bool {
        if answers_in || self.put_off >= PUT_OFF_STEPS {
            self.put_off = 0;
            return true;
        }
        self.put_off += 1;
        false
    }

    /// Answers one request against `settings`; a change it makes acts from
    /// `applies_at`.
    pub fn answer(
        &mut self,
        req: &ParamRequest,
        settings: &Settings,
        applies_at: u64,
        ctx: &ChangeContext<'_>,
    ) -> ParamResponse {
        let mut resp = ParamResponse {
            request_id: req.request_id,
            step: applies_at,
            count: TUNABLES.len() as u32,
            ..Default::default()
        };
        self.counts.requests += 1;
        let named = match self.decide(req, settings, applies_at, ctx) {
            Ok(t) => Some(t),
            Err((t, refusal)) => {
                self.counts.refused += 1;
                resp.status = refusal.status();
                resp.reason = encode(&refusal.to_string());
                t
            }
        };
        if let Some(t) = named {
            describe(
                &mut resp,
                t,
                settings,
                req.flags & param_flags::ALLOW_LOOSER != 0,
            );
        }
        if let Some(c) = self
            .pending
            .filter(|_| resp.ok() && req.op == param_op::SET)
        {
            resp.value = c.value;
            resp.previous = c.previous;
        }
        resp.changes = self.counts.applied as u32;
        resp
    }

    /// What a request gets: the tunable it named (for the response's
    /// description) or a refusal (with the tunable, when one was named).
    #[allow(clippy::type_complexity)]
    fn decide(
        &mut self,
        req: &ParamRequest,
        settings: &Settings,
        applies_at: u64,
        ctx: &ChangeContext<'_>,
    ) -> Result<&'static Tunable, (Option<&'static Tunable>, Refusal)> {
        if req.version != PROTOCOL_VERSION {
            return Err((None, Refusal::WrongVersion { got: req.version }));
        }
        let named = || -> Result<&'static Tunable, (Option<&'static Tunable>, Refusal)> {
            let name = req.name().ok_or_else(|| {
                (
                    None,
                    Refusal::BadRequest {
                        what: "the name is not UTF-8".into(),
                    },
                )
            })?;
            lookup(name).map_err(|r| (None, r))
        };
        match req.op {
            param_op::LIST => TUNABLES.get(req.index as usize).ok_or((
                None,
                Refusal::NoSuchIndex {
                    index: req.index,
                    count: TUNABLES.len() as u32,
                },
            )),
            param_op::GET => {
                let t = named()?;
                settings.value(t).map_err(|r| (Some(t), r))?;
                Ok(t)
            }
            param_op::SET => {
                let t = named()?;
                self.accept(t, req, settings, applies_at, ctx)
                    .map(|()| t)
                    .map_err(|r| (Some(t), r))
            }
            op => Err((
                None,
                Refusal::BadRequest {
                    what: format!("op {op} is none of GET (1), SET (2), LIST (3)"),
                },
            )),
        }
    }

    /// A SET of `t`: checked (range, stability, the run's end, the log's
    /// room) and, if it passes, pending from `applies_at`.
    fn accept(
        &mut self,
        t: &'static Tunable,
        req: &ParamRequest,
        settings: &Settings,
        applies_at: u64,
        ctx: &ChangeContext<'_>,
    ) -> Result<(), Refusal> {
        let looser = req.flags & param_flags::ALLOW_LOOSER != 0;
        let (next, previous) = settings.with(t, req.value, looser)?;
        let x = (ctx.state, ctx.inputs);
        crate::tuning::check_change(t, &next, ctx.integrator, ctx.dt_s, x).map_err(|detail| {
            Refusal::Unstable {
                name: t.name.to_string(),
                value: req.value,
                unit: t.unit,
                detail,
            }
        })?;
        if applies_at >= ctx.steps {
            return Err(Refusal::RunEnding {
                step: applies_at,
                steps: ctx.steps,
            });
        }
        if !ctx.change_room {
            return Err(Refusal::LogFull {
                capacity: crate::flight_log::CHANGE_CAPACITY as u64,
            });
        }
        self.pending = Some(Change {
            step: applies_at,
            tunable: t,
            value: crate::tuning::no_negative_zero(req.value),
            previous,
            source: ChangeSource::Request,
        });
        self.counts.accepted += 1;
        Ok(())
    }
}

/// Fills in the tunable: its name, unit, range and value now.
fn describe(resp: &mut ParamResponse, t: &'static Tunable, s: &Settings, looser: bool) {
    let now = match s.value(t) {
        Ok(v) => v,
        Err(why) => {
            // LIST names it all the same; the reason says why it does not act.
            if resp.reason[0] == 0 {
                resp.reason = encode(&why.to_string());
            }
            f64::NAN
        }
    };
    let (min, max) = Settings::range(t);
    resp.name = encode(t.name);
    resp.unit = encode(t.unit);
    resp.min = min;
    // While running, a limit's bound is where it is (unless looser is allowed).
    resp.max = if t.knob.is_limit() && !looser {
        now.min(max)
    } else {
        max
    };
    resp.tighter_only = u32::from(t.knob.is_limit());
    resp.index = TUNABLES
        .iter()
        .position(|x| std::ptr::eq(x, t))
        .unwrap_or(0) as u32;
    resp.value = now;
    resp.previous = now;
}
