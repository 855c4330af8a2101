//! A recorded realtime run's delay profile: which command acted at each
//! step, per external source (the one answering which sample, none, or the
//! fallback), replayed in lockstep with live controllers (`--delay-profile`).
//! With deterministic controllers the lockstep run is the realtime run again,
//! bit for bit, as often as wanted.

use std::path::Path;

use crate::flight_log::{record_bits, FlightLogError, FlightLogReader, FILE_NAME};

/// What acted over one step, for one source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProfileStep {
    /// No new command: the last one holds (or none yet).
    Hold,
    /// The command answering this sample acted for the first time.
    Fresh(u64),
    /// The source timed out at this step: its fallback from here.
    EnterFallback,
    /// Still in fallback.
    InFallback,
}

/// One source's steps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceProfile {
    /// Per step.
    pub steps: Vec<ProfileStep>,
    /// The oldest sample a command answered when it acted \[steps\].
    pub max_age: u64,
}

impl SourceProfile {
    fn from_bits<'a>(records: impl Iterator<Item = (u64, bool, u64, bool)> + 'a) -> SourceProfile {
        let (mut steps, mut max_age, mut was) = (Vec::new(), 0, false);
        for (k, fresh, answers, fallback) in records {
            steps.push(match (fresh, fallback) {
                (true, _) => {
                    max_age = max_age.max(k.saturating_sub(answers));
                    ProfileStep::Fresh(answers)
                }
                (false, true) if was => ProfileStep::InFallback,
                (false, true) => ProfileStep::EnterFallback,
                (false, false) => ProfileStep::Hold,
            });
            was = fallback;
        }
        SourceProfile { steps, max_age }
    }
}

/// Both sources' profiles of a recorded run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DelayProfile {
    /// The run folder it came from.
    pub run: String,
    /// Its step \[ns\].
    pub dt_ns: u64,
    /// Road.
    pub road: SourceProfile,
    /// Damper.
    pub damper: SourceProfile,
}

/// Why a run folder gives no delay profile.
#[derive(Debug, thiserror::Error)]
pub enum DelayProfileError {
    /// Its flight log could not be read.
    #[error("DelayProfileError::Log: {0}")]
    Log(#[from] FlightLogError),
    /// It is not a realtime run.
    #[error("DelayProfileError::NotRealtime: {run} is a {mode} run; a delay profile comes from a realtime run")]
    NotRealtime {
        /// The folder.
        run: String,
        /// Its mode.
        mode: String,
    },
    /// Its log has no record.
    #[error("DelayProfileError::Empty: {0} holds no step")]
    Empty(String),
}

impl DelayProfile {
    /// The profile of run folder `dir` (its `steps.qlog`).
    pub fn load(dir: &Path) -> Result<DelayProfile, DelayProfileError> {
        let log = FlightLogReader::open(&dir.join(FILE_NAME))?;
        let run = dir.display().to_string();
        let mode = log.header().run.mode;
        if mode != crate::words::Mode::Realtime {
            return Err(DelayProfileError::NotRealtime {
                run,
                mode: format!("{mode:?}").to_lowercase(),
            });
        }
        if log.is_empty() {
            return Err(DelayProfileError::Empty(run));
        }
        let road = SourceProfile::from_bits(log.records().map(|r| {
            (
                r.step,
                r.bits & record_bits::ROAD_FRESH != 0,
                r.road_answers_step,
                r.bits & record_bits::ROAD_FALLBACK != 0,
            )
        }));
        let damper = SourceProfile::from_bits(log.records().map(|r| {
            (
                r.step,
                r.bits & record_bits::DAMPER_FRESH != 0,
                r.damper_answers_step,
                r.bits & record_bits::DAMPER_FALLBACK != 0,
            )
        }));
        Ok(DelayProfile {
            run,
            dt_ns: log.header().dt_ns,
            road,
            damper,
        })
    }

    /// Steps it covers.
    pub fn len(&self) -> u64 {
        self.damper.steps.len() as u64
    }

    /// It covers no step.
    pub fn is_empty(&self) -> bool {
        self.damper.steps.is_empty()
    }
}

/// A source's replay of its profile: the commands of the live controller
/// kept by the sample they answer, until the profile says they act.
#[derive(Debug)]
pub struct ProfileReplay<C> {
    steps: Vec<ProfileStep>,
    kept: Vec<Option<C>>,
}

impl<C: Copy> ProfileReplay<C> {
    /// Replays `p`, keeping enough commands for its oldest one (allocated
    /// here, before the first step).
    pub fn new(p: &SourceProfile) -> Self {
        ProfileReplay {
            steps: p.steps.clone(),
            kept: vec![None; p.max_age as usize + 2],
        }
    }

    /// Keeps `cmd`, the live controller's answer to sample `answers`.
    #[inline]
    pub fn keep(&mut self, answers: u64, cmd: C) {
        let n = self.kept.len() as u64;
        self.kept[(answers % n) as usize] = Some(cmd);
    }

    /// What acted over step k in the recorded run: the kept command
    /// answering the sample it names (checked by `answers_of`), or nothing.
    #[inline]
    pub fn at(&self, k: u64, answers_of: impl Fn(&C) -> u64) -> (ProfileStep, Option<C>) {
        let step = self
            .steps
            .get(k as usize)
            .copied()
            .unwrap_or(ProfileStep::Hold);
        let cmd = match step {
            ProfileStep::Fresh(a) => {
                let n = self.kept.len() as u64;
                self.kept[(a % n) as usize].filter(|c| answers_of(c) == a)
            }
            _ => None,
        };
        (step, cmd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_profile_names_what_acted_and_a_replay_finds_it() {
        // Steps 0..7: nothing, age 1, age 1, held, age 3 (late), timeout, still out, age 1.
        let bits = [
            (0, false, 0, false),
            (1, true, 0, false),
            (2, true, 1, false),
            (3, false, 1, false),
            (4, true, 1, false),
            (5, false, 1, true),
            (6, false, 1, true),
            (7, true, 6, false),
        ];
        let p = SourceProfile::from_bits(bits.into_iter());
        use ProfileStep::*;
        assert_eq!(
            p.steps,
            vec![
                Hold,
                Fresh(0),
                Fresh(1),
                Hold,
                Fresh(1),
                EnterFallback,
                InFallback,
                Fresh(6)
            ]
        );
        assert_eq!(p.max_age, 3);
        let mut r = ProfileReplay::<(u64, f64)>::new(&p);
        for k in 0..8u64 {
            r.keep(k, (k, k as f64 * 10.0));
            let (step, cmd) = r.at(k, |c| c.0);
            match step {
                Fresh(a) => assert_eq!(cmd, Some((a, a as f64 * 10.0)), "step {k}"),
                _ => assert_eq!(cmd, None),
            }
        }
    }
}
