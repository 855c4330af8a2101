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

use serde::Serialize;

use super::{Route, StepLoop, StepState, Transport};
use crate::clock::Clock;
use crate::flight_log::{ChangeRecord, StepSink};
use crate::params::{encode, param_flags, param_op, ParamRequest, ParamResponse};
use crate::safety::Limits;
use crate::tuning::{lookup, Change, ChangeSource, Refusal, Schedule, Settings, Tunable, TUNABLES};
use crate::wire::{sensor_flags, PROTOCOL_VERSION};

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
pub(super) struct Tuning {
    /// Changes at known steps (scenario, recorded run).
    pub(super) schedule: Schedule,
    /// An accepted request, acting from its step.
    pending: Option<Change>,
    /// Counters.
    pub(super) counts: TuneCounts,
    /// Slacks a waiting request was put off for a late answer.
    put_off: u32,
}

/// Slacks a request is put off for an answer not yet in, at most: past
/// them it is served like the other slack work (which waits for the answer).
const PUT_OFF_STEPS: u32 = 8;

impl Tuning {
    #[inline]
    fn due(&self, k: u64) -> bool {
        self.schedule.due(k) || self.pending.is_some_and(|c| c.step <= k)
    }

    fn take_due(&mut self, k: u64) -> Option<Change> {
        self.schedule
            .take_due(k)
            .or_else(|| self.pending.take_if(|c| c.step <= k))
    }
}

impl<T: Transport, C: Clock, S: StepSink> StepLoop<'_, T, C, S> {
    /// Applies the changes acting from step k, before sample k goes out.
    #[inline]
    pub(super) fn apply_changes(&mut self, k: u64, st: &mut StepState) {
        if self.tuning.due(k) {
            self.apply_due(k, st);
        }
    }

    #[cold]
    fn apply_due(&mut self, k: u64, st: &mut StepState) {
        // The row of step k - 1 is made with the model it ran with.
        self.write_staged();
        let mut s = self.settings();
        while let Some(c) = self.tuning.take_due(k) {
            let previous = s.value(c.tunable).unwrap_or(c.previous);
            if s.apply(c.tunable, c.value).is_err() {
                // A recorded change this run's rules refuse cannot have
                // been applied by the run that recorded it.
                continue;
            }
            self.tuning.counts.applied += 1;
            self.sink.note_change(&ChangeRecord::new(
                k,
                c.tunable.name,
                c.value,
                previous,
                c.source.code(),
                self.tuning.counts.applied as u32,
            ));
        }
        self.put_settings(&s);
        st.tuned = true;
        self.pending_flags |= sensor_flags::TUNED;
        if !self.gate.is_offline() {
            // Sample k is x_k with the outputs of the model it now runs.
            self.to_publish = self.plant.sample(&self.to_publish.inputs);
        }
    }

    /// Everything tunable, as it is now.
    pub(super) fn settings(&self) -> Settings {
        Settings {
            params: *self.plant.model().params(),
            controller: *self.feed.controller(),
            road_scale: self.feed.road_scale(),
            limits: Limits {
                road: self.road.actuator.limits,
                damper: self.damper.actuator.limits,
            },
            watchdog: self.watchdog,
            road_internal: self.road.route == Route::Scenario,
            damper_internal: self.damper.route == Route::Scenario,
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
        self.road.actuator.limits = s.limits.road;
        self.road.set_timeout_ms(s.limits.road.timeout_ms);
        self.damper.actuator.limits = s.limits.damper;
        self.damper.set_timeout_ms(s.limits.damper.timeout_ms);
        self.watchdog = s.watchdog;
    }

    /// After step k (realtime: in the slack; lockstep: at once, every
    /// answer to sample k being in): a request is waiting, none pending.
    #[inline]
    pub(super) fn params_due(&self) -> bool {
        !self.gate.is_offline() && self.pending_is_free() && self.ports.param_request_waiting()
    }

    /// Realtime: whether a waiting request may be served in this slack.
    /// It waits for a step whose answers are all in (looked at once, now),
    /// for a few steps at most: spinning for a late answer, as the other
    /// slack work does, would hold a core the controller may need, at every
    /// step of a flood of requests.
    pub(super) fn answers_in_for_params(&mut self, k: u64, now: u64) -> bool {
        if !self.gate.is_realtime() {
            return true;
        }
        if self.missing_answer(k).is_some() {
            // Not busy: the plant was not polling while the answer came, so
            // its round trip is taken from its send time, not from now.
            self.poll_sources(now, false, k);
        }
        if self.missing_answer(k).is_none() || self.tuning.put_off >= PUT_OFF_STEPS {
            self.tuning.put_off = 0;
            return true;
        }
        self.tuning.put_off += 1;
        false
    }

    fn pending_is_free(&self) -> bool {
        self.tuning.pending.is_none()
    }

    /// Answers one request; a change it makes acts from `applies_at`.
    #[cold]
    pub(super) fn serve_params(&mut self, applies_at: u64) {
        let ports = self.ports;
        ports.serve_param_request(&mut |req| self.answer(req, applies_at));
    }

    fn answer(&mut self, req: &ParamRequest, applies_at: u64) -> ParamResponse {
        let settings = self.settings();
        let mut resp = ParamResponse {
            request_id: req.request_id,
            step: applies_at,
            count: TUNABLES.len() as u32,
            ..Default::default()
        };
        self.tuning.counts.requests += 1;
        let named = match self.decide(req, &settings, applies_at) {
            Ok(t) => Some(t),
            Err((t, refusal)) => {
                self.tuning.counts.refused += 1;
                resp.status = refusal.status();
                resp.reason = encode(&refusal.to_string());
                t
            }
        };
        if let Some(t) = named {
            describe(
                &mut resp,
                t,
                &settings,
                req.flags & param_flags::ALLOW_LOOSER != 0,
            );
        }
        if let Some(c) = self
            .tuning
            .pending
            .filter(|_| resp.ok() && req.op == param_op::SET)
        {
            resp.value = c.value;
            resp.previous = c.previous;
        }
        resp.changes = self.tuning.counts.applied as u32;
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
                let looser = req.flags & param_flags::ALLOW_LOOSER != 0;
                let (next, previous) = settings
                    .with(t, req.value, looser)
                    .map_err(|r| (Some(t), r))?;
                crate::tuning::check_change(
                    t,
                    &next,
                    self.plant.integrator(),
                    self.plant.dt_s(),
                    (self.plant.state(), &self.to_publish.inputs),
                )
                .map_err(|detail| {
                    (
                        Some(t),
                        Refusal::Unstable {
                            name: t.name.to_string(),
                            value: req.value,
                            unit: t.unit,
                            detail,
                        },
                    )
                })?;
                if applies_at >= self.steps {
                    return Err((
                        Some(t),
                        Refusal::RunEnding {
                            step: applies_at,
                            steps: self.steps,
                        },
                    ));
                }
                if !self.sink.change_room() {
                    return Err((
                        Some(t),
                        Refusal::LogFull {
                            capacity: crate::flight_log::CHANGE_CAPACITY as u64,
                        },
                    ));
                }
                self.tuning.pending = Some(Change {
                    step: applies_at,
                    tunable: t,
                    value: crate::tuning::no_negative_zero(req.value),
                    previous,
                    source: ChangeSource::Request,
                });
                self.tuning.counts.accepted += 1;
                Ok(t)
            }
            op => Err((
                None,
                Refusal::BadRequest {
                    what: format!("op {op} is none of GET (1), SET (2), LIST (3)"),
                },
            )),
        }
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
