//! The rig's interlocks: command limits per source with a
//! `clamp` or `reject` policy each, command timeouts with a fallback, and
//! the state watchdog. Configured under `[limits.road]`, `[limits.damper]`
//! and `[watchdog]` of `plant.toml`. The built-in defaults are the safe
//! ones (the same as the shipped file); turning one off takes the word
//! `"off"` in the file, or `--no-limits` for all of them.

use serde::{Deserialize, Serialize};

use qrm_plant::FieldError;

use crate::words::TripCause;

/// What a limit does to a command beyond it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitPolicy {
    /// Bring the value back to the limit and apply it.
    Clamp,
    /// Drop the command; the last valid one holds.
    Reject,
}

/// One limit: `|value| <= limit`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limit {
    /// The bound (> 0).
    pub limit: f64,
    /// `clamp` or `reject`.
    pub policy: LimitPolicy,
}

/// What the plate does when the rig falls silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlateFallback {
    /// The plate stays where it is.
    #[default]
    Hold,
    /// The plate ramps to 0 at the velocity limit (1 m/s when none is set).
    Ramp,
}

/// A setting that is either a value or the word `"off"` in a file: leaving
/// it out keeps the safe built-in default, turning it off takes the word.
mod off_or {
    use serde::de::{self, Deserializer};
    use serde::{Deserialize, Serialize, Serializer};

    /// `"off"` -> None, a value -> Some (its own errors kept).
    pub fn deserialize<'de, D: Deserializer<'de>, T: serde::de::DeserializeOwned>(
        d: D,
    ) -> Result<Option<T>, D::Error> {
        match toml::Value::deserialize(d)? {
            toml::Value::String(w) if w == "off" => Ok(None),
            toml::Value::String(w) => Err(de::Error::custom(format!(
                "`{w}`: a value, or \"off\" to turn this interlock off"
            ))),
            v => T::deserialize(v).map(Some).map_err(de::Error::custom),
        }
    }

    /// None -> `"off"`.
    pub fn serialize<S: Serializer, T: Serialize>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => v.serialize(s),
            None => s.serialize_str("off"),
        }
    }
}

/// `[limits.road]`. Left-out keys keep the safe defaults; `"off"` removes one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoadLimits {
    /// Plate stroke |u| \[m\].
    #[serde(with = "off_or")]
    pub stroke_m: Option<Limit>,
    /// Plate velocity |u_dot| \[m/s\].
    #[serde(with = "off_or")]
    pub velocity_m_s: Option<Limit>,
    /// Plate acceleration |u_dot_k - u_dot_k-1| / dt between applied commands \[m/s²\].
    #[serde(with = "off_or")]
    pub acceleration_m_s2: Option<Limit>,
    /// Realtime: no fresh command for this long puts the plate in fallback \[ms\].
    #[serde(with = "off_or")]
    pub timeout_ms: Option<f64>,
    /// `hold` or `ramp`.
    pub fallback: PlateFallback,
}

/// `[limits.damper]`. Left-out keys keep the safe defaults; `"off"` removes one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DamperLimits {
    /// Torque |T_a| \[N m\].
    #[serde(with = "off_or")]
    pub torque_nm: Option<Limit>,
    /// Torque rate |T_k - T_k-1| / dt \[N m/s\].
    #[serde(with = "off_or")]
    pub torque_rate_nm_s: Option<Limit>,
    /// Realtime: no fresh command for this long sets T_a = 0 (fallback) \[ms\].
    #[serde(with = "off_or")]
    pub timeout_ms: Option<f64>,
}

/// `[limits]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// The road source.
    pub road: RoadLimits,
    /// The damper source.
    pub damper: DamperLimits,
}

/// `[watchdog]`: state limits that trip the e-stop (non-finite state always does).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Watchdog {
    /// |beta| beyond this trips the e-stop \[rad\].
    #[serde(with = "off_or")]
    pub max_abs_beta_rad: Option<f64>,
    /// |z| beyond this trips the e-stop \[m\].
    #[serde(with = "off_or")]
    pub max_abs_z_m: Option<f64>,
}

const fn clamp(limit: f64) -> Option<Limit> {
    Some(Limit {
        limit,
        policy: LimitPolicy::Clamp,
    })
}

/// The built-in interlocks: the same as the shipped `config/plant.toml`,
/// in force whether or not a file is found.
impl Default for RoadLimits {
    fn default() -> Self {
        RoadLimits {
            stroke_m: clamp(0.5),
            velocity_m_s: clamp(10.0),
            acceleration_m_s2: clamp(20_000.0),
            timeout_ms: Some(100.0),
            fallback: PlateFallback::Hold,
        }
    }
}

impl Default for DamperLimits {
    fn default() -> Self {
        DamperLimits {
            torque_nm: clamp(1000.0),
            torque_rate_nm_s: clamp(1e6),
            timeout_ms: Some(100.0),
        }
    }
}

impl Default for Watchdog {
    fn default() -> Self {
        Watchdog {
            max_abs_beta_rad: Some(1.0),
            max_abs_z_m: Some(0.5),
        }
    }
}

impl Limits {
    /// No limit and no timeout at all (offline runs, `--no-limits`).
    pub const fn none() -> Limits {
        Limits {
            road: RoadLimits {
                stroke_m: None,
                velocity_m_s: None,
                acceleration_m_s2: None,
                timeout_ms: None,
                fallback: PlateFallback::Hold,
            },
            damper: DamperLimits {
                torque_nm: None,
                torque_rate_nm_s: None,
                timeout_ms: None,
            },
        }
    }

    /// One line naming every interlock in force.
    pub fn describe(&self, watchdog: &Watchdog) -> String {
        fn opt(name: &str, unit: &str, v: Option<f64>) -> String {
            v.map_or(format!("{name} OFF"), |v| format!("{name} {v} {unit}"))
        }
        let (r, d) = (&self.road, &self.damper);
        format!(
            "road: {}, {}, {}, {} ({} fallback); damper: {}, {}, {}; watchdog: {}, {}",
            lim("stroke", "m", &r.stroke_m),
            lim("velocity", "m/s", &r.velocity_m_s),
            lim("acceleration", "m/s2", &r.acceleration_m_s2),
            opt("timeout", "ms", r.timeout_ms),
            match r.fallback {
                PlateFallback::Hold => "hold",
                PlateFallback::Ramp => "ramp",
            },
            lim("torque", "N m", &d.torque_nm),
            lim("torque rate", "N m/s", &d.torque_rate_nm_s),
            opt("timeout", "ms", d.timeout_ms),
            opt("|beta|", "rad", watchdog.max_abs_beta_rad),
            opt("|z|", "m", watchdog.max_abs_z_m),
        )
    }

    /// The value limits alone (what an offline run's internal sources
    /// pass: no timeout, no fallback there).
    pub fn describe_commands(&self) -> String {
        let (r, d) = (&self.road, &self.damper);
        format!(
            "road: {}, {}, {}; damper: {}, {}",
            lim("stroke", "m", &r.stroke_m),
            lim("velocity", "m/s", &r.velocity_m_s),
            lim("acceleration", "m/s2", &r.acceleration_m_s2),
            lim("torque", "N m", &d.torque_nm),
            lim("torque rate", "N m/s", &d.torque_rate_nm_s),
        )
    }
}

/// `stroke 0.5 m clamp`, or `stroke OFF`.
fn lim(name: &str, unit: &str, l: &Option<Limit>) -> String {
    match l {
        Some(l) => format!(
            "{name} {} {unit} {}",
            l.limit,
            match l.policy {
                LimitPolicy::Clamp => "clamp",
                LimitPolicy::Reject => "reject",
            }
        ),
        None => format!("{name} OFF"),
    }
}

impl Watchdog {
    /// Only a non-finite state trips the e-stop.
    pub const fn none() -> Watchdog {
        Watchdog {
            max_abs_beta_rad: None,
            max_abs_z_m: None,
        }
    }
}

fn check_limit(field: &str, l: &Option<Limit>) -> Result<(), FieldError> {
    if let Some(l) = l {
        qrm_plant::error::positive(&format!("{field}.limit"), l.limit)?;
    }
    Ok(())
}

fn check_timeout(field: &str, t: Option<f64>) -> Result<(), FieldError> {
    if let Some(t) = t {
        qrm_plant::error::in_range(field, t, 0.001, 3.6e6)?;
    }
    Ok(())
}

impl Limits {
    /// Checks every bound.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_limit("limits.road.stroke_m", &self.road.stroke_m)?;
        check_limit("limits.road.velocity_m_s", &self.road.velocity_m_s)?;
        check_limit(
            "limits.road.acceleration_m_s2",
            &self.road.acceleration_m_s2,
        )?;
        check_timeout("limits.road.timeout_ms", self.road.timeout_ms)?;
        check_limit("limits.damper.torque_nm", &self.damper.torque_nm)?;
        check_limit(
            "limits.damper.torque_rate_nm_s",
            &self.damper.torque_rate_nm_s,
        )?;
        check_timeout("limits.damper.timeout_ms", self.damper.timeout_ms)
    }
}

impl Watchdog {
    /// Checks the bounds.
    pub fn validate(&self) -> Result<(), FieldError> {
        if let Some(b) = self.max_abs_beta_rad {
            qrm_plant::error::positive("watchdog.max_abs_beta_rad", b)?;
        }
        if let Some(z) = self.max_abs_z_m {
            qrm_plant::error::positive("watchdog.max_abs_z_m", z)?;
        }
        Ok(())
    }

    /// The cause and offending value if the state trips the e-stop.
    #[inline]
    pub fn trips(&self, s: &qrm_plant::State) -> Option<(TripCause, f64)> {
        if !s.is_finite() {
            let bad = s
                .to_array()
                .into_iter()
                .find(|v| !v.is_finite())
                .unwrap_or(f64::NAN);
            return Some((TripCause::NonFiniteState, bad));
        }
        if let Some(b) = self.max_abs_beta_rad {
            if s.beta_rad.abs() > b {
                return Some((TripCause::BetaLimit, s.beta_rad));
            }
        }
        if let Some(z) = self.max_abs_z_m {
            if s.z_m.abs() > z {
                return Some((TripCause::ZLimit, s.z_m));
            }
        }
        None
    }
}

/// Counters of one command source (`summary.json` `counts.road` / `counts.damper`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct SourceCounts {
    /// Commands received (every payload taken from the service).
    pub received: u64,
    /// Commands accepted as the source's newest.
    pub accepted: u64,
    /// Dropped: wrong `version`.
    pub wrong_version: u64,
    /// Dropped: same `seq` as the previous one.
    pub duplicate: u64,
    /// Dropped: `answers_step` older than the previous one's.
    pub out_of_order: u64,
    /// Dropped: answering a sample not published yet.
    pub from_the_future: u64,
    /// Dropped: from a second publisher while the first one is alive.
    pub foreign_publisher: u64,
    /// Dropped, not a fault: from a new publisher of the owner's own process
    /// while its old one still owned the source (a `qrm link` reopening its
    /// bridge); the new one is taken once the old one is gone.
    pub reopened_publisher: u64,
    /// Rejected: NaN or infinite values.
    pub non_finite: u64,
    /// First limit (stroke / torque) clamped.
    pub amplitude_clamped: u64,
    /// First limit rejected.
    pub amplitude_rejected: u64,
    /// Second limit (velocity / torque rate) clamped.
    pub rate_clamped: u64,
    /// Second limit rejected.
    pub rate_rejected: u64,
    /// Third limit (plate acceleration) clamped.
    pub acceleration_clamped: u64,
    /// Third limit rejected.
    pub acceleration_rejected: u64,
    /// Times the source fell silent past its timeout and went to fallback.
    pub timeouts: u64,
    /// Times fresh commands brought it back.
    pub recoveries: u64,
    /// Steps run in fallback.
    pub fallback_steps: u64,
    /// E-stop requests received (from any publisher).
    pub estop_requests: u64,
    /// Commands on the service of a source the plant ran internally (ignored).
    pub to_internal_source: u64,
    /// Times a publisher took the source over from its live owner (`TAKE_OVER`).
    pub taken_over: u64,
}

impl SourceCounts {
    /// Commands dropped or rejected for any reason.
    pub fn faults(&self) -> u64 {
        self.wrong_version
            + self.duplicate
            + self.out_of_order
            + self.from_the_future
            + self.foreign_publisher
            + self.non_finite
            + self.amplitude_rejected
            + self.rate_rejected
            + self.acceleration_rejected
    }
}

/// The outcome of checking one value against a limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Checked {
    /// Within the limit (bit for bit the value given).
    Ok(f64),
    /// Clamped to this value.
    Clamped(f64),
    /// Rejected.
    Rejected,
}

/// `|value| <= limit`, or what the policy makes of it.
#[inline]
pub fn check_abs(value: f64, limit: &Option<Limit>) -> Checked {
    match limit {
        Some(l) if value.abs() > l.limit => match l.policy {
            LimitPolicy::Clamp => Checked::Clamped(l.limit.copysign(value)),
            LimitPolicy::Reject => Checked::Rejected,
        },
        _ => Checked::Ok(value),
    }
}

/// `|value - previous| / dt <= limit`, or what the policy makes of it.
#[inline]
pub fn check_rate(value: f64, previous: f64, dt_s: f64, limit: &Option<Limit>) -> Checked {
    match limit {
        Some(l) if (value - previous).abs() > l.limit * dt_s => match l.policy {
            LimitPolicy::Clamp => {
                Checked::Clamped(previous + (l.limit * dt_s).copysign(value - previous))
            }
            LimitPolicy::Reject => Checked::Rejected,
        },
        _ => Checked::Ok(value),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_clamp_or_reject() {
        let clamp = Some(Limit {
            limit: 2.0,
            policy: LimitPolicy::Clamp,
        });
        let reject = Some(Limit {
            limit: 2.0,
            policy: LimitPolicy::Reject,
        });
        assert_eq!(check_abs(1.5, &clamp), Checked::Ok(1.5));
        assert_eq!(check_abs(-3.0, &clamp), Checked::Clamped(-2.0));
        assert_eq!(check_abs(3.0, &reject), Checked::Rejected);
        assert_eq!(check_abs(1e300, &None), Checked::Ok(1e300));
        // Rate: 2 per second over 0.5 s allows a change of 1.
        assert_eq!(check_rate(1.9, 1.0, 0.5, &clamp), Checked::Ok(1.9));
        assert_eq!(check_rate(5.0, 1.0, 0.5, &clamp), Checked::Clamped(2.0));
        assert_eq!(check_rate(-5.0, 1.0, 0.5, &reject), Checked::Rejected);
    }

    #[test]
    fn watchdog_names_the_cause() {
        let w = Watchdog {
            max_abs_beta_rad: Some(1.0),
            max_abs_z_m: Some(0.3),
        };
        let ok = qrm_plant::State::default();
        assert_eq!(w.trips(&ok), None);
        let s = qrm_plant::State {
            beta_rad: -1.2,
            ..ok
        };
        assert_eq!(w.trips(&s).unwrap().0, TripCause::BetaLimit);
        let s = qrm_plant::State {
            z_m: f64::NAN,
            ..ok
        };
        assert_eq!(w.trips(&s).unwrap().0, TripCause::NonFiniteState);
        assert_eq!(
            Watchdog::none().trips(&qrm_plant::State { z_m: 1e9, ..ok }),
            None
        );
    }

    #[test]
    fn bad_limits_are_named() {
        let mut l = Limits::none();
        l.damper.torque_nm = Some(Limit {
            limit: -1.0,
            policy: LimitPolicy::Clamp,
        });
        assert_eq!(
            l.validate().unwrap_err().field,
            "limits.damper.torque_nm.limit"
        );
        let mut l = Limits::none();
        l.road.timeout_ms = Some(f64::NAN);
        assert_eq!(l.validate().unwrap_err().field, "limits.road.timeout_ms");
    }
}
