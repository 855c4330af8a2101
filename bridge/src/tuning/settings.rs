//! Everything tunable as one copy, with the rules a change must pass.

use qrm_plant::{Controller, FieldError, Params};

use super::refusal::Refusal;
use super::table::{Knob, Tunable};
use crate::safety::{Limit, LimitPolicy, Limits, Watchdog};

/// The tunable part of a running plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// The rover.
    pub params: Params,
    /// The internal controller.
    pub controller: Controller,
    /// The internal road's amplitude scale.
    pub road_scale: f64,
    /// Command limits and timeouts.
    pub limits: Limits,
    /// State watchdog.
    pub watchdog: Watchdog,
    /// The road comes from the scenario (its scale acts).
    pub road_internal: bool,
    /// The torque comes from the internal controller (its gains act).
    pub damper_internal: bool,
    /// Steps between a sample and the internal controller's torque acting.
    pub damper_delay_steps: u32,
}

fn limit_value(l: &Option<Limit>) -> f64 {
    l.map_or(f64::INFINITY, |l| l.limit)
}

fn set_limit(l: &mut Option<Limit>, value: f64) {
    // A limit that was off comes on clamping, the safe default's policy.
    let policy = l.map_or(LimitPolicy::Clamp, |l| l.policy);
    *l = Some(Limit {
        limit: value,
        policy,
    });
}

/// `v` with -0 made 0: a change to -0 is said and recorded as 0.
pub fn no_negative_zero(v: f64) -> f64 {
    v + 0.0
}

/// The road scale's range: off (0) to ten times the scenario's amplitude.
const ROAD_SCALE: (f64, f64) = (0.0, 10.0);

impl Settings {
    /// The settings a run of `cfg` starts with.
    pub fn at_start(
        params: &Params,
        controller: &Controller,
        cfg: &crate::run_config::RunConfig,
    ) -> Settings {
        use crate::words::Source;
        Settings {
            params: *params,
            controller: *controller,
            road_scale: 1.0,
            limits: cfg.limits,
            watchdog: cfg.watchdog,
            road_internal: cfg.road == Source::Internal,
            damper_internal: cfg.damper == Source::Internal,
            damper_delay_steps: cfg.delay.damper,
        }
    }

    /// The value of `t` now (`inf`: a limit that is off, or a skyhook
    /// without saturation); refused when it does not act in this run.
    pub fn value(&self, t: &Tunable) -> Result<f64, Refusal> {
        let not_used = |why: String| Refusal::NotTunable {
            name: t.name.to_string(),
            why,
        };
        let controller = || -> Result<&Controller, Refusal> {
            if self.damper_internal {
                Ok(&self.controller)
            } else {
                Err(not_used(
                    "is a gain of the internal controller, not in use: the damper is external"
                        .into(),
                ))
            }
        };
        let wrong_kind = |kind: &str| {
            not_used(format!(
                "belongs to the {kind} controller; this run's is `{}`",
                self.controller.kind()
            ))
        };
        let (r, d) = (&self.limits.road, &self.limits.damper);
        Ok(match t.knob {
            Knob::Rover(key) => self.params.get(key).unwrap_or(f64::NAN),
            Knob::SkyhookGain => match *controller()? {
                Controller::Skyhook { c_sky_n_s_m, .. } => c_sky_n_s_m,
                _ => return Err(wrong_kind("skyhook")),
            },
            Knob::SkyhookMaxTorque => match *controller()? {
                Controller::Skyhook { max_torque_nm, .. } => max_torque_nm.unwrap_or(f64::INFINITY),
                _ => return Err(wrong_kind("skyhook")),
            },
            Knob::ConstantTorque => match *controller()? {
                Controller::Constant { torque_nm } => torque_nm,
                _ => return Err(wrong_kind("constant")),
            },
            Knob::RoadScale => {
                if !self.road_internal {
                    return Err(not_used(
                        "scales the scenario's road, not in use: the road is external".into(),
                    ));
                }
                self.road_scale
            }
            Knob::RoadStroke => limit_value(&r.stroke_m),
            Knob::RoadVelocity => limit_value(&r.velocity_m_s),
            Knob::RoadAcceleration => limit_value(&r.acceleration_m_s2),
            Knob::RoadTimeout => r.timeout_ms.unwrap_or(f64::INFINITY),
            Knob::DamperTorque => limit_value(&d.torque_nm),
            Knob::DamperTorqueRate => limit_value(&d.torque_rate_nm_s),
            Knob::DamperTimeout => d.timeout_ms.unwrap_or(f64::INFINITY),
            Knob::WatchdogBeta => self.watchdog.max_abs_beta_rad.unwrap_or(f64::INFINITY),
            Knob::WatchdogZ => self.watchdog.max_abs_z_m.unwrap_or(f64::INFINITY),
        })
    }

    /// The range `[min, max]` the config files allow for `t`; a value that
    /// must be above 0 has the smallest positive number as its `min`.
    pub fn range(t: &Tunable) -> (f64, f64) {
        match t.knob {
            Knob::Rover(key) => Params::range_of(key).unwrap_or((f64::NAN, f64::NAN)),
            Knob::SkyhookGain => (0.0, qrm_plant::control::MAX_C_SKY_N_S_M),
            Knob::SkyhookMaxTorque => (f64::MIN_POSITIVE, qrm_plant::control::MAX_TORQUE_NM),
            Knob::ConstantTorque => (
                -qrm_plant::control::MAX_TORQUE_NM,
                qrm_plant::control::MAX_TORQUE_NM,
            ),
            Knob::RoadScale => ROAD_SCALE,
            Knob::RoadTimeout | Knob::DamperTimeout => (0.001, 3.6e6),
            // Positive: above 0 (the refusal says so).
            _ => (f64::MIN_POSITIVE, f64::INFINITY),
        }
    }

    /// Sets `t` to `value` and checks the part it changed with the config
    /// files' own rules (a refused value may leave the copy half changed:
    /// use it on a copy, as [`Settings::with`] does).
    pub fn apply(&mut self, t: &Tunable, value: f64) -> Result<(), FieldError> {
        let (r, d) = (&mut self.limits.road, &mut self.limits.damper);
        match t.knob {
            Knob::Rover(key) => return self.params.set(key, value),
            Knob::SkyhookGain => {
                if let Controller::Skyhook { c_sky_n_s_m, .. } = &mut self.controller {
                    *c_sky_n_s_m = value;
                }
            }
            Knob::SkyhookMaxTorque => {
                if let Controller::Skyhook { max_torque_nm, .. } = &mut self.controller {
                    *max_torque_nm = Some(value);
                }
            }
            Knob::ConstantTorque => {
                if let Controller::Constant { torque_nm } = &mut self.controller {
                    *torque_nm = value;
                }
            }
            Knob::RoadScale => {
                qrm_plant::error::in_range(t.name, value, ROAD_SCALE.0, ROAD_SCALE.1)?;
                self.road_scale = value;
                return Ok(());
            }
            Knob::RoadStroke => set_limit(&mut r.stroke_m, value),
            Knob::RoadVelocity => set_limit(&mut r.velocity_m_s, value),
            Knob::RoadAcceleration => set_limit(&mut r.acceleration_m_s2, value),
            Knob::RoadTimeout => r.timeout_ms = Some(value),
            Knob::DamperTorque => set_limit(&mut d.torque_nm, value),
            Knob::DamperTorqueRate => set_limit(&mut d.torque_rate_nm_s, value),
            Knob::DamperTimeout => d.timeout_ms = Some(value),
            Knob::WatchdogBeta => self.watchdog.max_abs_beta_rad = Some(value),
            Knob::WatchdogZ => self.watchdog.max_abs_z_m = Some(value),
        }
        match t.knob {
            Knob::SkyhookGain | Knob::SkyhookMaxTorque | Knob::ConstantTorque => self
                .controller
                .validate()
                .map_err(|e| e.within("controller")),
            Knob::WatchdogBeta | Knob::WatchdogZ => self.watchdog.validate(),
            _ => self.limits.validate(),
        }
    }

    /// The settings with `t` changed to `value`, if the change passes
    /// every rule but the integrator's stability (the caller's, who has
    /// the model and the state): finite, in the config files' range, a
    /// limit only tighter unless `allow_looser`. Returns them and the value
    /// in force before.
    pub fn with(
        &self,
        t: &Tunable,
        value: f64,
        allow_looser: bool,
    ) -> Result<(Settings, f64), Refusal> {
        let current = self.value(t)?;
        if !value.is_finite() {
            return Err(Refusal::NotFinite {
                name: t.name.to_string(),
                value,
            });
        }
        let value = no_negative_zero(value);
        if t.knob.is_limit() && !allow_looser && value > current {
            return Err(Refusal::LooserLimit {
                name: t.name.to_string(),
                value,
                current,
                unit: t.unit,
            });
        }
        let mut next = *self;
        next.apply(t, value).map_err(|e| Refusal::OutOfRange {
            name: t.name.to_string(),
            value,
            unit: t.unit,
            allowed: e.allowed,
        })?;
        Ok((next, current))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tuning::lookup;
    use qrm_protocol::params::param_status;

    fn settings() -> Settings {
        Settings {
            params: Params::TABLE1,
            controller: Controller::Skyhook {
                c_sky_n_s_m: 2000.0,
                max_torque_nm: None,
            },
            road_scale: 1.0,
            limits: Limits::default(),
            watchdog: Watchdog::default(),
            road_internal: true,
            damper_internal: true,
            damper_delay_steps: 0,
        }
    }

    fn set(s: &Settings, name: &str, v: f64, looser: bool) -> Result<Settings, Refusal> {
        s.with(lookup(name)?, v, looser).map(|(n, _)| n)
    }

    #[test]
    fn accepted_changes_land_in_their_field_only() {
        let s = settings();
        let n = set(&s, "c_s", 12000.0, false).unwrap();
        assert_eq!(n.params.c_s, 12000.0);
        assert_eq!(
            Settings {
                params: s.params,
                ..n
            },
            s
        );
        let n = set(&s, "controller.c_sky_n_s_m", 500.0, false).unwrap();
        assert_eq!(
            n.controller,
            Controller::Skyhook {
                c_sky_n_s_m: 500.0,
                max_torque_nm: None
            }
        );
        let n = set(&s, "limits.damper.torque_nm", 200.0, false).unwrap();
        assert_eq!(n.limits.damper.torque_nm.unwrap().limit, 200.0);
        let n = set(&s, "road.scale", 0.5, false).unwrap();
        assert_eq!(n.road_scale, 0.5);
    }

    #[test]
    fn every_refusal_names_the_parameter_and_the_rule() {
        let s = settings();
        let e = set(&s, "c_s_nm_rad", -1.0, false).unwrap_err();
        assert_eq!(e.status(), param_status::OUT_OF_RANGE);
        assert!(
            e.to_string()
                .contains("c_s_nm_rad = -1 N m/rad: must be finite and in [1e-3, 1e9]"),
            "{e}"
        );
        let e = set(&s, "mu", f64::NAN, false).unwrap_err();
        assert_eq!(e.status(), param_status::NOT_FINITE);
        // Numbers as a reader takes them, and no unit for a pure number.
        let e = set(&s, "c_s_nm_rad", 1e-300, false).unwrap_err();
        assert!(
            e.to_string().contains("c_s_nm_rad = 1e-300 N m/rad: must"),
            "{e}"
        );
        let e = set(&s, "mu", -2.0, false).unwrap_err();
        assert!(e.to_string().contains("mu = -2: must"), "{e}");
        let e = set(&s, "m_c_kg", 100.0, false).unwrap_err();
        assert_eq!(e.status(), param_status::NOT_TUNABLE);
        assert!(e.to_string().contains("static equilibrium"));
        let e = set(&s, "c_q", 1.0, false).unwrap_err();
        assert_eq!(e.status(), param_status::UNKNOWN_NAME);
        let e = set(&s, "limits.damper.torque_nm", 2000.0, false).unwrap_err();
        assert_eq!(e.status(), param_status::LOOSER_LIMIT);
        assert!(
            e.to_string().contains("looser than the 1000 N m in force"),
            "{e}"
        );
        assert!(set(&s, "limits.damper.torque_nm", 2000.0, true).is_ok());
        let e = set(&s, "controller.torque_nm", 5.0, false).unwrap_err();
        assert!(e.to_string().contains("this run's is `skyhook`"), "{e}");
        let e = set(&s, "road.scale", 11.0, false).unwrap_err();
        assert_eq!(e.status(), param_status::OUT_OF_RANGE);
        let e = set(&s, "limits.road.timeout_ms", 0.0, true).unwrap_err();
        assert_eq!(e.status(), param_status::OUT_OF_RANGE);
    }

    #[test]
    fn an_external_source_has_no_internal_gains_to_tune() {
        let s = Settings {
            damper_internal: false,
            road_internal: false,
            ..settings()
        };
        for name in ["c_sky", "road.scale"] {
            let e = set(&s, name, 1.0, false).unwrap_err();
            assert_eq!(e.status(), param_status::NOT_TUNABLE, "{name}");
            assert!(e.to_string().contains("external"), "{e}");
        }
    }

    #[test]
    fn a_limit_that_is_off_can_come_on() {
        let mut s = settings();
        s.limits.damper.torque_nm = None;
        let n = set(&s, "limits.damper.torque_nm", 300.0, false).unwrap();
        assert_eq!(
            n.limits.damper.torque_nm,
            Some(Limit {
                limit: 300.0,
                policy: LimitPolicy::Clamp
            })
        );
    }
}
