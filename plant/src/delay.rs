//! Injected command delays: a command answering sample k acts over step
//! k + N (lockstep and offline runs), the deterministic stand-in for a
//! loop's latency.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::FieldError;

/// The largest delay a run takes \[steps\] (the samples' flags carry it in 8 bits).
pub const MAX_DELAY_STEPS: u32 = 255;

/// Delays per source \[steps\]. A single number (`--delay-steps 3`,
/// `delay_steps = 3`) delays the damper, internal controller included, and
/// an external road; the scenario's own road answers no sample and is never
/// delayed. Per source: `damper=2,road=1` or `[delay_steps] damper = 2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DelaySteps {
    /// Road commands \[steps\].
    pub road: u32,
    /// Damper commands and the internal controller \[steps\].
    pub damper: u32,
    /// Given as one number for every source (not per source).
    pub uniform: bool,
}

impl DelaySteps {
    /// No delay: commands answering sample k act over step k (lockstep).
    pub const NONE: DelaySteps = DelaySteps {
        road: 0,
        damper: 0,
        uniform: true,
    };

    /// The same delay for every source.
    pub fn uniform(n: u32) -> Result<DelaySteps, FieldError> {
        check("delay_steps", n)?;
        Ok(DelaySteps {
            road: n,
            damper: n,
            uniform: true,
        })
    }

    /// Any delay at all.
    pub fn any(&self) -> bool {
        self.road > 0 || self.damper > 0
    }

    /// The delays in force with the scenario's own road (`road_internal`):
    /// a uniform delay leaves it alone, a road delay given for it is refused.
    pub fn resolve(self, road_internal: bool) -> Result<DelaySteps, FieldError> {
        if road_internal && self.road > 0 {
            if self.uniform {
                return Ok(DelaySteps { road: 0, ..self });
            }
            return Err(FieldError::text(
                "delay_steps.road",
                self.road.to_string(),
                "0 with the scenario's own road (it answers no sample); an external road (--road external) can be delayed",
            ));
        }
        Ok(self)
    }
}

fn check(field: &str, n: u32) -> Result<u32, FieldError> {
    if n > MAX_DELAY_STEPS {
        return Err(FieldError::text(
            field,
            n.to_string(),
            format!("a whole number of steps in [0, {MAX_DELAY_STEPS}]"),
        ));
    }
    Ok(n)
}

fn steps(field: &str, text: &str) -> Result<u32, FieldError> {
    let allowed = format!("a whole number of steps in [0, {MAX_DELAY_STEPS}]");
    let n: u32 = text
        .trim()
        .parse()
        .map_err(|_| FieldError::text(field, text, allowed.clone()))?;
    check(field, n)
}

impl FromStr for DelaySteps {
    type Err = FieldError;

    /// `N`, or `damper=N,road=M` (either may be left out: 0).
    fn from_str(s: &str) -> Result<DelaySteps, FieldError> {
        if !s.contains('=') {
            return DelaySteps::uniform(steps("delay_steps", s)?);
        }
        let mut d = DelaySteps::default();
        for part in s.split(',') {
            let (name, value) = part.split_once('=').unwrap_or((part, ""));
            match name.trim() {
                "road" => d.road = steps("delay_steps.road", value)?,
                "damper" => d.damper = steps("delay_steps.damper", value)?,
                other => {
                    return Err(FieldError::text(
                        "delay_steps",
                        other,
                        "N, or per source damper=N,road=M",
                    ))
                }
            }
        }
        Ok(d)
    }
}

impl fmt::Display for DelaySteps {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.uniform || self.road == self.damper {
            write!(f, "{}", self.damper)
        } else {
            write!(f, "damper={},road={}", self.damper, self.road)
        }
    }
}

/// Written back as it was given: one number, or a table per source.
impl Serialize for DelaySteps {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        if self.uniform {
            return s.serialize_u32(self.damper);
        }
        let mut t = s.serialize_struct("DelaySteps", 2)?;
        t.serialize_field("road", &self.road)?;
        t.serialize_field("damper", &self.damper)?;
        t.end()
    }
}

/// `delay_steps = N` or `[delay_steps] damper = N, road = M` in a file.
impl<'de> Deserialize<'de> for DelaySteps {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<DelaySteps, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Form {
            One(u32),
            PerSource {
                #[serde(default)]
                road: u32,
                #[serde(default)]
                damper: u32,
            },
        }
        let err = |e: FieldError| serde::de::Error::custom(e.to_string());
        match Form::deserialize(d)? {
            Form::One(n) => DelaySteps::uniform(n).map_err(err),
            Form::PerSource { road, damper } => Ok(DelaySteps {
                road: check("delay_steps.road", road).map_err(err)?,
                damper: check("delay_steps.damper", damper).map_err(err)?,
                uniform: false,
            }),
        }
    }
}

/// What step k's producer put in acts over step k + n: a ring of n + 1
/// slots, allocated once, so passing through it allocates nothing.
#[derive(Debug, Clone)]
pub struct DelayLine<T> {
    slots: Vec<Option<T>>,
    n: u64,
}

impl<T: Copy> DelayLine<T> {
    /// A line of `n` steps (0: everything passes at once).
    pub fn new(n: u32) -> DelayLine<T> {
        DelayLine {
            slots: vec![None; n as usize + 1],
            n: n as u64,
        }
    }

    /// The delay \[steps\].
    pub fn steps(&self) -> u32 {
        self.n as u32
    }

    /// Puts in what step k produced and takes out what acts over step k
    /// (produced at step k - n; `None` before the first or when nothing was).
    #[inline]
    pub fn pass(&mut self, k: u64, produced: Option<T>) -> Option<T> {
        if self.n == 0 {
            return produced;
        }
        let len = self.n + 1;
        let out = self.slots[(k % len) as usize].take();
        self.slots[((k + self.n) % len) as usize] = produced;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_of_n_gives_back_what_went_in_n_steps_before() {
        for n in [0u32, 1, 3, 40] {
            let mut line = DelayLine::new(n);
            for k in 0..200u64 {
                let out = line.pass(k, Some(k));
                let want = k.checked_sub(n as u64);
                assert_eq!(out, want, "n {n} step {k}");
            }
        }
        let mut line = DelayLine::new(2);
        assert_eq!(line.pass(0, Some(1.0)), None);
        assert_eq!(line.pass(1, None), None);
        assert_eq!(line.pass(2, Some(3.0)), Some(1.0));
        assert_eq!(line.pass(3, None), None, "nothing was produced at step 1");
        assert_eq!(line.pass(4, None), Some(3.0));
    }

    #[test]
    fn delays_parse_and_refuse_by_name() {
        assert_eq!(
            "3".parse::<DelaySteps>().unwrap(),
            DelaySteps::uniform(3).unwrap()
        );
        let d: DelaySteps = "damper=2,road=1".parse().unwrap();
        assert_eq!((d.road, d.damper, d.uniform), (1, 2, false));
        let d: DelaySteps = "damper=4".parse().unwrap();
        assert_eq!((d.road, d.damper), (0, 4));
        for (bad, field) in [
            ("256", "delay_steps"),
            ("-1", "delay_steps"),
            ("x", "delay_steps"),
            ("damper=300", "delay_steps.damper"),
            ("road=1.5", "delay_steps.road"),
            ("brake=1", "delay_steps"),
        ] {
            let e = bad.parse::<DelaySteps>().unwrap_err();
            assert_eq!(e.field, field, "{bad}");
        }
        // The scenario's own road is never delayed; naming it is refused.
        let u = DelaySteps::uniform(5).unwrap().resolve(true).unwrap();
        assert_eq!((u.road, u.damper), (0, 5));
        let e = "road=2"
            .parse::<DelaySteps>()
            .unwrap()
            .resolve(true)
            .unwrap_err();
        assert_eq!(e.field, "delay_steps.road");
        #[derive(Deserialize)]
        struct F {
            delay_steps: DelaySteps,
        }
        let f: F = toml::from_str("delay_steps = 7").unwrap();
        assert_eq!(f.delay_steps, DelaySteps::uniform(7).unwrap());
        let f: F = toml::from_str("[delay_steps]\ndamper = 2\nroad = 1\n").unwrap();
        assert_eq!((f.delay_steps.road, f.delay_steps.damper), (1, 2));
        assert!(toml::from_str::<F>("delay_steps = 999").is_err());
        // Written back as given, so a run folder's scenario reads the same.
        for d in [
            DelaySteps::uniform(3).unwrap(),
            "damper=2,road=1".parse().unwrap(),
        ] {
            let json = serde_json::to_string(&d).unwrap();
            let back: DelaySteps = serde_json::from_str(&json).unwrap();
            assert_eq!(back, d, "{json}");
        }
    }
}
