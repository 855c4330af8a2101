//! Changes at known steps: a scenario's `[[tune]]` tables, checked before
//! the run, or the changes a recorded run applied (replay, resimulation).

use qrm_plant::{Inputs, IntegratorKind, Model, Params, State, TuneEntry};
use serde::Serialize;

use super::refusal::Refusal;
use super::settings::Settings;
use super::table::{lookup, Knob, Tunable, TUNABLES};

/// Where a change came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ChangeSource {
    /// The scenario's `[[tune]]` schedule.
    Schedule,
    /// A request on `params`.
    Request,
    /// A recorded run's change, applied again (replay, resimulation).
    Recorded,
}

impl ChangeSource {
    /// Its code in the flight log.
    pub fn code(self) -> u32 {
        match self {
            ChangeSource::Schedule => 0,
            ChangeSource::Request => 1,
            ChangeSource::Recorded => 2,
        }
    }

    /// Its name in `tuning.csv` and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            ChangeSource::Schedule => "schedule",
            ChangeSource::Request => "request",
            ChangeSource::Recorded => "recorded",
        }
    }

    /// The source of a log code.
    pub fn from_code(c: u32) -> Option<ChangeSource> {
        match c {
            0 => Some(ChangeSource::Schedule),
            1 => Some(ChangeSource::Request),
            2 => Some(ChangeSource::Recorded),
            _ => None,
        }
    }
}

/// One change, acting from `step` on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Change {
    /// The first step the value acts over.
    pub step: u64,
    /// The parameter.
    #[serde(serialize_with = "tunable_name")]
    pub tunable: &'static Tunable,
    /// The new value.
    pub value: f64,
    /// The value before.
    pub previous: f64,
    /// Who asked.
    pub source: ChangeSource,
}

fn tunable_name<S: serde::Serializer>(t: &&'static Tunable, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(t.name)
}

/// Why a schedule cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// A scenario's `[[tune]]` change breaks a rule.
    #[error("ScheduleError::Refused: tune[{table}] (at_s = {at_s}): {refusal}")]
    Refused {
        /// The `[[tune]]` table (0-based).
        table: usize,
        /// Its `at_s`.
        at_s: f64,
        /// Why.
        refusal: Refusal,
    },
    /// More changes than a run's log holds.
    #[error(
        "ScheduleError::TooMany: {changes} [[tune]] changes; a run's log holds at most {}",
        crate::flight_log::CHANGE_CAPACITY
    )]
    TooMany {
        /// Changes scheduled.
        changes: usize,
    },
    /// A recorded change names no tunable of this version.
    #[error("ScheduleError::Recorded: change {index} of the run's log names `{name}`, which this qrm cannot tune")]
    Recorded {
        /// Its index in the log.
        index: usize,
        /// The name.
        name: String,
    },
}

/// The integrator's stability at the run's step with `params`: about the
/// rover's static equilibrium (plate at 0) in contact and airborne, as a
/// run's start is checked, and about the state now, `x` with the plate at
/// `inputs` (a state the equilibrium does not stand for: the tire may be
/// off the plate right now). The message of a refusal otherwise.
pub fn check_stability(
    params: &Params,
    integrator: IntegratorKind,
    dt_s: f64,
    x: &State,
    inputs: &Inputs,
) -> Result<(), String> {
    let model = Model::new(*params).map_err(|e| e.to_string())?;
    let eq = qrm_plant::equilibrium(params, 0.0)
        .map_err(|e| format!("the rover has no static equilibrium with it: {e}"))?;
    let at_rest = Inputs::default();
    let found = qrm_plant::unstable_at(&model, integrator, &eq.state(), &at_rest, dt_s)
        .map(|(state, rho)| (state, "at rest", rho))
        .or_else(|| {
            qrm_plant::unstable_at(&model, integrator, x, inputs, dt_s)
                .map(|(state, rho)| (state, "now", rho))
        });
    match found {
        None => Ok(()),
        Some((state, when, rho)) => Err(format!(
            "{} at dt = {dt_s} s would be unstable {state} ({when}): one step amplifies the state by {rho:.3e}",
            integrator.name()
        )),
    }
}

/// The internal controller's loop at the run's step: the rover linearized
/// about its static equilibrium, discretized over one step and closed with
/// the controller's gain through the run's damper delay (docs/model.md
/// §14), must not grow. A saturated skyhook's torque is bounded whatever
/// its gain, so only an unsaturated one is checked; an external
/// controller's loop is not the plant's to judge.
pub fn check_closed_loop(s: &Settings, dt_s: f64) -> Result<(), String> {
    let unsaturated = matches!(
        s.controller,
        qrm_plant::Controller::Skyhook {
            max_torque_nm: None,
            ..
        }
    );
    if !s.damper_internal || !unsaturated {
        return Ok(());
    }
    let lp = qrm_plant::delay_margin::DelayedLoop::new(&s.params, &s.controller, dt_s, None)
        .map_err(|e| format!("the closed loop cannot be linearized: {e}"))?;
    let rho = lp.spectral_radius(s.damper_delay_steps);
    if rho < 1.0 {
        return Ok(());
    }
    Err(format!(
        "the internal skyhook's closed loop at dt = {dt_s} s, its torque acting {} steps after \
         its sample, would be unstable: one step amplifies it by {rho:.3e} (the linear loop's \
         spectral radius, docs/model.md §14); a smaller gain, or a max_torque_nm, bounds it",
        s.damper_delay_steps
    ))
}

/// The stability checks a change of `t` needs: the integrator's about the
/// rover's rest and the state now, and the internal controller's loop.
pub fn check_change(
    t: &Tunable,
    next: &Settings,
    integrator: IntegratorKind,
    dt_s: f64,
    (x, inputs): (&State, &Inputs),
) -> Result<(), String> {
    if matches!(t.knob, Knob::Rover(_)) {
        check_stability(&next.params, integrator, dt_s, x, inputs)?;
    }
    if matches!(
        t.knob,
        Knob::Rover(_) | Knob::SkyhookGain | Knob::SkyhookMaxTorque
    ) {
        check_closed_loop(next, dt_s)?;
    }
    Ok(())
}

/// Changes in step order, taken as the loop reaches their steps.
#[derive(Debug, Clone, Default)]
pub struct Schedule {
    changes: Vec<Change>,
    next: usize,
}

impl Schedule {
    /// No change.
    pub fn none() -> Schedule {
        Schedule::default()
    }

    /// A scenario's `[[tune]]` entries, each checked as a live request
    /// would be, one after the other from `start` (the stability about the
    /// start state `x0` with the plate at `inputs`).
    pub fn from_entries(
        entries: &[TuneEntry],
        start: &Settings,
        (integrator, dt_s): (IntegratorKind, f64),
        (x0, inputs): (&State, &Inputs),
    ) -> Result<Schedule, ScheduleError> {
        let mut now = *start;
        let mut changes = Vec::with_capacity(entries.len());
        for e in entries {
            let refused = |refusal| ScheduleError::Refused {
                table: e.table,
                at_s: e.at_s,
                refusal,
            };
            let t = lookup(&e.name).map_err(refused)?;
            let (next, previous) = now.with(t, e.value, e.allow_looser).map_err(refused)?;
            check_change(t, &next, integrator, dt_s, (x0, inputs)).map_err(|detail| {
                refused(Refusal::Unstable {
                    name: t.name.to_string(),
                    value: e.value,
                    unit: t.unit,
                    detail,
                })
            })?;
            now = next;
            changes.push(Change {
                step: e.at_step,
                tunable: t,
                value: super::settings::no_negative_zero(e.value),
                previous,
                source: ChangeSource::Schedule,
            });
        }
        Ok(Schedule { changes, next: 0 })
    }

    /// A scenario's `[[tune]]` changes for a run of `plant` (at its start
    /// state, the plate at 0) whose settings start at `start`.
    pub fn for_scenario(
        entries: &[TuneEntry],
        start: &Settings,
        plant: &qrm_plant::Plant,
    ) -> Result<Schedule, ScheduleError> {
        if entries.len() > crate::flight_log::CHANGE_CAPACITY {
            return Err(ScheduleError::TooMany {
                changes: entries.len(),
            });
        }
        Schedule::from_entries(
            entries,
            start,
            (plant.integrator(), plant.dt_s()),
            (plant.state(), &Inputs::default()),
        )
    }

    /// The changes of a recorded run's log, acting again as they did.
    pub fn from_log(log: &crate::flight_log::FlightLogReader) -> Result<Schedule, ScheduleError> {
        let changes = log.changes();
        Schedule::recorded(
            changes
                .iter()
                .map(|c| (c.step, c.name(), c.value, c.previous)),
        )
    }

    /// The changes a recorded run applied, `(step, name, value, previous)`
    /// in the order it applied them; they act again as they did.
    pub fn recorded<'a>(
        changes: impl IntoIterator<Item = (u64, &'a str, f64, f64)>,
    ) -> Result<Schedule, ScheduleError> {
        let changes = changes
            .into_iter()
            .enumerate()
            .map(|(index, (step, name, value, previous))| {
                let tunable = TUNABLES.iter().find(|t| t.name == name).ok_or_else(|| {
                    ScheduleError::Recorded {
                        index,
                        name: name.to_string(),
                    }
                })?;
                Ok(Change {
                    step,
                    tunable,
                    value,
                    previous,
                    source: ChangeSource::Recorded,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Schedule { changes, next: 0 })
    }

    /// Changes in the schedule.
    pub fn len(&self) -> usize {
        self.changes.len()
    }

    /// No change at all.
    pub fn is_empty(&self) -> bool {
        self.changes.is_empty()
    }

    /// A change acts from step `k` (or an earlier one not yet taken).
    #[inline]
    pub fn due(&self, k: u64) -> bool {
        self.changes.get(self.next).is_some_and(|c| c.step <= k)
    }

    /// The next change due at step `k`, taken.
    pub fn take_due(&mut self, k: u64) -> Option<Change> {
        let c = *self.changes.get(self.next).filter(|c| c.step <= k)?;
        self.next += 1;
        Some(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::{Limits, Watchdog};
    use qrm_plant::{Controller, Scenario};

    fn start() -> Settings {
        Settings {
            params: Params::TABLE1,
            controller: Controller::Passive {},
            road_scale: 1.0,
            limits: Limits::default(),
            watchdog: Watchdog::default(),
            road_internal: true,
            damper_internal: true,
            damper_delay_steps: 0,
        }
    }

    fn entries(tune: &str) -> Vec<TuneEntry> {
        let text = format!("duration_s = 5.0\ndt_s = 0.001\n[road]\nkind = \"flat\"\n{tune}");
        Scenario::from_toml_str(&text, std::path::Path::new("."))
            .unwrap()
            .tune
    }

    fn build(tune: &str) -> Result<Schedule, ScheduleError> {
        let x = State::default();
        let u = Inputs::default();
        Schedule::from_entries(
            &entries(tune),
            &start(),
            (IntegratorKind::Rk4, 1e-3),
            (&x, &u),
        )
    }

    #[test]
    fn a_schedule_hands_out_its_changes_at_their_steps() {
        let mut s = build(
            "[[tune]]\nat_s = 1.0\nc_s_nm_rad = 12000.0\n[[tune]]\nat_s = 2.0\nc_s_nm_rad = 9000.0\n",
        )
        .unwrap();
        assert!(!s.due(999));
        assert_eq!(s.take_due(999), None);
        let c = s.take_due(1000).unwrap();
        assert_eq!(
            (c.step, c.tunable.name, c.value, c.previous),
            (1000, "c_s_nm_rad", 12000.0, 10000.0)
        );
        assert_eq!(s.take_due(1000), None);
        let c = s.take_due(2000).unwrap();
        assert_eq!(c.previous, 12000.0);
    }

    #[test]
    fn a_stiff_tire_is_refused_even_while_the_wheel_is_off_the_plate() {
        let stiff = Params {
            c_z: 1e10,
            ..Params::TABLE1
        };
        // Airborne now: the plate far below, so the tire's stiffness does not act.
        let x = State {
            z_m: 0.3,
            ..State::default()
        };
        let plate_down = Inputs {
            u_m: -1.0,
            ..Inputs::default()
        };
        let e = check_stability(&stiff, IntegratorKind::Rk4, 1e-3, &x, &plate_down).unwrap_err();
        assert!(e.contains("in contact (at rest)"), "{e}");
        assert!(
            check_stability(&Params::TABLE1, IntegratorKind::Rk4, 1e-3, &x, &plate_down).is_ok()
        );
    }

    #[test]
    fn a_scheduled_change_is_checked_like_a_request() {
        let e = build("[[tune]]\nat_s = 1.0\nc_z_n_m = 1e10\n").unwrap_err();
        assert!(e.to_string().contains("Refusal::Unstable"), "{e}");
        assert!(e.to_string().contains("tune[0] (at_s = 1)"), "{e}");
        let e = build("[[tune]]\nat_s = 1.0\nlimits.damper.torque_nm = 5000.0\n").unwrap_err();
        assert!(e.to_string().contains("Refusal::LooserLimit"), "{e}");
        build("[[tune]]\nat_s = 1.0\nallow_looser = true\nlimits.damper.torque_nm = 5000.0\n")
            .unwrap();
        let e = build("[[tune]]\nat_s = 1.0\nm_c_kg = 100.0\n").unwrap_err();
        assert!(e.to_string().contains("Refusal::NotTunable"), "{e}");
    }

    fn skyhook(c_sky: f64, max: Option<f64>, delay: u32) -> Settings {
        Settings {
            controller: Controller::Skyhook {
                c_sky_n_s_m: c_sky,
                max_torque_nm: max,
            },
            damper_delay_steps: delay,
            ..start()
        }
    }

    #[test]
    fn a_gain_that_would_blow_the_closed_loop_up_is_refused() {
        let t = lookup("controller.c_sky_n_s_m").unwrap();
        let (x, u) = (State::default(), Inputs::default());
        let check = |s: &Settings| check_change(t, s, IntegratorKind::Rk4, 1e-3, (&x, &u));
        // The demo's gain holds, at once and late.
        assert_eq!(check(&skyhook(2000.0, None, 0)), Ok(()));
        assert_eq!(check(&skyhook(2000.0, None, 3)), Ok(()));
        // A gain the range allows but the loop does not.
        let e = check(&skyhook(1e6, None, 0)).unwrap_err();
        assert!(
            e.contains("closed loop") && e.contains("would be unstable"),
            "{e}"
        );
        // Saturated, the torque stays bounded whatever the gain.
        assert_eq!(check(&skyhook(1e6, Some(400.0), 0)), Ok(()));
        // A delay makes a gain that holds at once fail, as the delay margin says.
        let margin = (0..=40u32).find(|&n| check(&skyhook(2e4, None, n)).is_err());
        assert!(margin.is_some_and(|n| n > 0), "{margin:?}");
        // An external controller's loop is not the plant's.
        let external = Settings {
            damper_internal: false,
            ..skyhook(1e6, None, 0)
        };
        assert_eq!(check(&external), Ok(()));
    }

    #[test]
    fn every_controller_gain_has_a_finite_range() {
        let s = skyhook(2000.0, None, 0);
        for (name, v) in [
            ("controller.c_sky_n_s_m", 1e308),
            ("controller.max_torque_nm", 1e300),
        ] {
            let e = s.with(lookup(name).unwrap(), v, false).unwrap_err();
            assert!(
                e.to_string().contains("Refusal::OutOfRange") && e.to_string().contains("1000000"),
                "{name}: {e}"
            );
        }
        let (x, u) = (State::default(), Inputs::default());
        for tune in [
            "[[tune]]\nat_s = 1.0\ncontroller.c_sky_n_s_m = 1e308\n",
            "[[tune]]\nat_s = 1.0\ncontroller.c_sky_n_s_m = 1e6\n",
        ] {
            let e =
                Schedule::from_entries(&entries(tune), &s, (IntegratorKind::Rk4, 1e-3), (&x, &u))
                    .unwrap_err();
            let want = if tune.contains("1e308") {
                "OutOfRange"
            } else {
                "Unstable"
            };
            assert!(e.to_string().contains(want), "{e}");
        }
    }
}
