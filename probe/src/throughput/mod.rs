//! `qrm bench throughput`: lockstep steps per second with the Rust
//! controller, given an FMU `qrm control fmu` beside `qrm control skyhook`,
//! and, given a Python, the Python skyhook on both its backends,
//! each round set against raw iceoryx2 round trips just before and after
//! it; and, asked for, the Python skyhook against a realtime plant.

pub mod controller_run;
pub mod stall;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{json, Value};

use crate::raw::{iox, PingError};
use crate::report::Report;
use crate::summary::median;
use controller_run::{
    lockstep_run, realtime_control, ControllerRunError, PlantSplit, RealtimeControl,
};
use stall::stalled_period_share;

/// Round trips of each raw iceoryx2 reference.
const RAW_ROUND_TRIPS: u64 = 20_000;
/// The longest the machine's floor is measured for \[s\].
const MAX_STALL_S: f64 = 5.0;

/// Why the throughput bench failed.
#[derive(Debug, thiserror::Error)]
pub enum ThroughputError {
    /// A run of the plant against a controller failed.
    #[error("{0}")]
    Run(#[from] ControllerRunError),
    /// A raw iceoryx2 reference failed.
    #[error("{0}")]
    Ping(#[from] PingError),
    /// The Python could not be found.
    #[error("{0}")]
    Python(#[from] std::io::Error),
}

/// The bench's settings.
#[derive(Debug, Clone)]
pub struct ThroughputBench {
    /// The `qrm` binary of the plant and the Rust controller.
    pub qrm_exe: PathBuf,
    /// Sim time per run \[s\].
    pub duration_s: f64,
    /// Runs of each, interleaved with raw round trips.
    pub rounds: u32,
    /// A python with the qrm_client package, to measure skyhook.py too.
    pub python: Option<PathBuf>,
    /// Also the pure-Python backend, besides the native one.
    pub pure_python: bool,
    /// The Python skyhook against a realtime plant at this rate \[Hz\] for
    /// this long \[s\] (with a Python).
    pub python_realtime: Option<(f64, f64)>,
    /// An FMU controller, run by `qrm control fmu` beside `qrm control
    /// skyhook` in every round.
    pub fmu: Option<PathBuf>,
}

/// The Python skyhook against a realtime plant, and the machine's floor.
#[derive(Debug, Clone, Copy)]
pub struct PythonRealtime {
    /// The rate \[Hz\].
    pub rate_hz: f64,
    /// The run's length \[s\].
    pub duration_s: f64,
    /// What the run achieved.
    pub control: RealtimeControl,
    /// The share of periods a thread spinning alone lost the CPU for over half a period.
    pub lone_stalled: f64,
    /// The same of one of two threads spinning at once.
    pub pair_stalled: f64,
}

/// Every run's figures.
#[derive(Debug, Clone)]
pub struct Throughput {
    /// Sim time per run \[s\].
    pub duration_s: f64,
    /// Rounds.
    pub rounds: u32,
    /// The Rust controller's steps per second, each round.
    pub rust: Vec<f64>,
    /// The plant's split of a step in the Rust controller's rounds.
    pub rust_split: Vec<PlantSplit>,
    /// skyhook.py's steps per second on the native backend, each round.
    pub native: Vec<f64>,
    /// skyhook.py's steps per second on the pure-Python backend, each round.
    pub pure: Vec<f64>,
    /// `qrm control skyhook`'s steps per second, each round (with an FMU).
    pub skyhook: Vec<f64>,
    /// `qrm control fmu`'s steps per second, each round.
    pub fmu: Vec<f64>,
    /// Raw iceoryx2 round trip p50 before each round and after the last \[ns\].
    pub raw: Vec<f64>,
    /// The realtime run, if asked for.
    pub realtime: Option<PythonRealtime>,
}

impl ThroughputBench {
    /// Every round, then the realtime run.
    pub fn run(&self) -> Result<Throughput, ThroughputError> {
        let mut t = Throughput {
            duration_s: self.duration_s,
            rounds: self.rounds,
            rust: Vec::new(),
            rust_split: Vec::new(),
            native: Vec::new(),
            pure: Vec::new(),
            skyhook: Vec::new(),
            fmu: Vec::new(),
            raw: Vec::new(),
            realtime: None,
        };
        for round in 0..self.rounds {
            self.round(round, &mut t)?;
        }
        // Right after the last round, before any realtime run.
        t.raw.push(self.raw_p50("end")?);
        t.realtime = self.realtime()?;
        Ok(t)
    }

    /// The same busy-poll ping-pong the loop bench uses, before every round
    /// and after the last: each run is set against the raw round trips just
    /// before and after it, since a machine's speed drifts between rounds
    /// and a run on a fast stretch divided by a raw figure from a slow one
    /// says nothing.
    fn raw_p50(&self, tag: &str) -> Result<f64, PingError> {
        let name = format!("tp{}{tag}", std::process::id());
        let h = iox::ping(&self.qrm_exe, &name, RAW_ROUND_TRIPS, true, 0)?;
        Ok(h.value_at_quantile(0.5) as f64)
    }

    fn round(&self, round: u32, t: &mut Throughput) -> Result<(), ThroughputError> {
        t.raw.push(self.raw_p50(&format!("r{round}"))?);
        let mut rust = Command::new(&self.qrm_exe);
        rust.args(["control", "passive", "--wait", "poll", "--instance"]);
        let (rate, split) = lockstep_run(&self.qrm_exe, &mut rust, self.duration_s)?;
        t.rust.push(rate);
        t.rust_split.push(split);
        if let Some(fmu) = &self.fmu {
            // The same law in Rust and in the FMU, one after the other.
            let mut skyhook = Command::new(&self.qrm_exe);
            skyhook.args(["control", "skyhook", "--wait", "poll", "--instance"]);
            t.skyhook
                .push(lockstep_run(&self.qrm_exe, &mut skyhook, self.duration_s)?.0);
            let mut host = Command::new(&self.qrm_exe);
            host.args(["control", "fmu"])
                .arg(std::path::absolute(fmu)?)
                .args(["--wait", "poll", "--instance"]);
            t.fmu
                .push(lockstep_run(&self.qrm_exe, &mut host, self.duration_s)?.0);
        }
        if let Some(py) = &self.python {
            let steps = |backend| -> Result<f64, ThroughputError> {
                let mut c = skyhook(py, backend)?;
                Ok(lockstep_run(&self.qrm_exe, &mut c, self.duration_s)?.0)
            };
            t.native.push(steps("native")?);
            if self.pure_python {
                t.pure.push(steps("pure")?);
            }
        }
        Ok(())
    }

    fn realtime(&self) -> Result<Option<PythonRealtime>, ThroughputError> {
        let (Some(py), Some((rate_hz, duration_s))) = (&self.python, self.python_realtime) else {
            return Ok(None);
        };
        let control = realtime_control(
            &self.qrm_exe,
            &mut skyhook(py, "native")?,
            rate_hz,
            duration_s,
        )?;
        let floor_s = duration_s.min(MAX_STALL_S);
        Ok(Some(PythonRealtime {
            rate_hz,
            duration_s,
            control,
            lone_stalled: stalled_period_share(rate_hz, floor_s, 1),
            pair_stalled: stalled_period_share(rate_hz, floor_s, 2),
        }))
    }
}

/// `clients/python/skyhook.py` run by `python` on `backend` (the instance
/// to be appended).
fn skyhook(python: &Path, backend: &str) -> std::io::Result<Command> {
    let mut c = Command::new(std::path::absolute(python)?);
    c.arg("skyhook.py")
        .current_dir("clients/python")
        .env("QRM_CLIENT_BACKEND", backend);
    Ok(c)
}

impl Throughput {
    /// The median of the Rust runs' steps per second times the raw round
    /// trip: the share of a round trip's rate a run reached, each run
    /// against the mean of its neighbours.
    pub fn rust_ratio(&self) -> f64 {
        median(
            self.rust
                .iter()
                .enumerate()
                .map(|(i, r)| r * (self.raw[i] + self.raw[i + 1]) / 2.0 / 1e9)
                .collect(),
        )
    }

    /// The median raw round trip p50 \[ns\].
    pub fn raw_p50_ns(&self) -> f64 {
        median(self.raw.clone())
    }

    /// The goal: 0.7 of the raw round trip's rate \[steps/s\].
    pub fn goal_steps_per_s(&self) -> f64 {
        0.7e9 / self.raw_p50_ns()
    }

    /// The median of the Rust runs \[steps/s\].
    pub fn rust_median(&self) -> f64 {
        median(self.rust.clone())
    }

    /// The median of the native Python runs, if any \[steps/s\].
    pub fn native_median(&self) -> Option<f64> {
        (!self.native.is_empty()).then(|| median(self.native.clone()))
    }

    /// The median of the pure-Python runs, if any \[steps/s\].
    pub fn pure_median(&self) -> Option<f64> {
        (!self.pure.is_empty()).then(|| median(self.pure.clone()))
    }

    /// The medians of `qrm control skyhook` and `qrm control fmu` and the
    /// median of their ratio per round, if the bench ran an FMU.
    pub fn fmu_medians(&self) -> Option<(f64, f64, f64)> {
        (!self.fmu.is_empty()).then(|| {
            let ratios = self.fmu.iter().zip(&self.skyhook).map(|(f, s)| f / s);
            (
                median(self.skyhook.clone()),
                median(self.fmu.clone()),
                median(ratios.collect()),
            )
        })
    }

    /// The medians of the Rust runs' answer-seen and compute p50s \[ns\].
    pub fn rust_split_median(&self) -> PlantSplit {
        PlantSplit {
            answer_seen_ns: median(self.rust_split.iter().map(|s| s.answer_seen_ns).collect()),
            compute_ns: median(self.rust_split.iter().map(|s| s.compute_ns).collect()),
        }
    }

    /// The bench's JSON.
    pub fn to_json(&self) -> Value {
        json!({"rust_steps_per_s": self.rust_median(), "rust_runs": self.rust,
               "rust_answer_seen_p50_ns": self.rust_split.iter().map(|s| s.answer_seen_ns).collect::<Vec<_>>(),
               "rust_compute_p50_ns": self.rust_split.iter().map(|s| s.compute_ns).collect::<Vec<_>>(),
               "python_native_steps_per_s": self.native_median(), "python_native_runs": self.native,
               "python_pure_steps_per_s": self.pure_median(), "python_pure_runs": self.pure,
               "skyhook_steps_per_s": self.fmu_medians().map(|m| m.0), "skyhook_runs": self.skyhook,
               "fmu_steps_per_s": self.fmu_medians().map(|m| m.1), "fmu_runs": self.fmu,
               "fmu_to_skyhook_ratio": self.fmu_medians().map(|m| m.2),
               "raw_iceoryx2_round_trip_p50_ns": self.raw_p50_ns(),
               "raw_iceoryx2_round_trip_p50_ns_rounds": self.raw,
               "rust_steps_per_round_trip": self.rust_ratio(),
               "goal_steps_per_s": self.goal_steps_per_s(), "duration_s": self.duration_s, "rounds": self.rounds,
               "python_realtime": self.realtime.as_ref().map(PythonRealtime::to_json)})
    }
}

impl PythonRealtime {
    /// Its part of the bench's JSON.
    pub fn to_json(&self) -> Value {
        let r = &self.control;
        json!({"rate_hz": self.rate_hz,
               "lone_spinner_stalled_period_share": self.lone_stalled,
               "spinner_pair_stalled_period_share": self.pair_stalled,
               "duration_s": self.duration_s, "steps": r.steps, "age_one_steps": r.age_one,
               "missed_with_the_plant_late": r.missed_plant_late,
               "round_trip_p50_ns": r.round_trip_p50_ns, "round_trip_p99_ns": r.round_trip_p99_ns,
               "step_cost_p50_ns": r.step_cost_ns.map(|c| c.0),
               "step_cost_p99_ns": r.step_cost_ns.map(|c| c.1)})
    }
}

impl Throughput {
    /// The report: the lockstep rounds, then the realtime run.
    pub fn text(&self) -> Report {
        let mut before = self.lockstep_lines();
        if let Some(rt) = &self.realtime {
            before.extend(rt.lines());
        }
        Report {
            before,
            ..Report::default()
        }
    }

    fn lockstep_lines(&self) -> Vec<String> {
        let runs = |v: &[f64]| v.iter().map(|v| format!("{v:.0}")).collect::<Vec<_>>();
        let (raw_p50_ns, rust_med) = (self.raw_p50_ns(), self.rust_median());
        let raw: Vec<_> = self.raw.iter().map(|r| format!("{:.2}", r / 1e3)).collect();
        let split = self.rust_split_median();
        let mut lines = vec![
            format!(
                "lockstep throughput, {} s of sim time per run, {} rounds (plant + one controller process), medians:",
                self.duration_s, self.rounds
            ),
            format!(
                "  raw iceoryx2 round trip p50 {:.2} us (before each round and after the last: {}): goal 0.7 / p50 = {:.0} steps/s",
                raw_p50_ns / 1e3,
                raw.join(", "),
                self.goal_steps_per_s()
            ),
            format!(
                "  Rust `qrm control passive --wait poll`: {rust_med:.0} steps/s (runs: {}); \
                 {:.2} / p50, the median of each run against the raw p50 before and after it (goal 0.7)",
                runs(&self.rust).join(", "),
                self.rust_ratio()
            ),
            format!(
                "    at the plant (medians of the runs' p50): answer seen {:.2} us after the sample's publication \
                 (the round trip, or the work done meanwhile if longer), the step done {:.2} us after it; \
                 a step every {:.2} us",
                split.answer_seen_ns / 1e3,
                split.compute_ns / 1e3,
                1e6 / rust_med
            ),
        ];
        if let Some((skyhook, fmu, ratio)) = self.fmu_medians() {
            lines.push(format!(
                "  Rust `qrm control skyhook --wait poll`: {skyhook:.0} steps/s (runs: {}); \
                 `qrm control fmu FMU --wait poll`: {fmu:.0} steps/s (runs: {}): {ratio:.3} of the skyhook's, \
                 the median of each round's ratio",
                runs(&self.skyhook).join(", "),
                runs(&self.fmu).join(", ")
            ));
        }
        if let Some(p) = self.native_median() {
            lines.push(format!(
                "  Python skyhook.py, native backend: {p:.0} steps/s (goal 100000; runs: {})",
                runs(&self.native).join(", ")
            ));
        }
        if let Some(p) = self.pure_median() {
            lines.push(format!(
                "  Python skyhook.py, pure-Python backend: {p:.0} steps/s (runs: {})",
                runs(&self.pure).join(", ")
            ));
        }
        lines
    }
}

impl PythonRealtime {
    fn lines(&self) -> Vec<String> {
        let r = &self.control;
        // Step 0 answers nothing: the steps that can carry an age-1 torque.
        let answerable = r.steps.saturating_sub(1).max(1);
        let share = 100.0 * r.age_one as f64 / answerable as f64;
        let missed = answerable - r.age_one.min(answerable);
        let on_time = answerable - r.missed_plant_late.min(answerable);
        let mut lines = vec![
            format!(
                "realtime {} Hz, {} s, Python skyhook (native): {share:.2} % of {answerable} steps with a fresh torque of age 1 \
                 (goal 99.9 %); {missed} without, {} of them where the plant itself woke over half a period late \
                 ({:.2} % of the steps the plant made on time had one)",
                self.rate_hz,
                self.duration_s,
                r.missed_plant_late,
                100.0 * r.age_one as f64 / on_time.max(1) as f64,
            ),
            format!(
                "  round trip (publish to its answer at the plant) p50 {:.1} us p99 {:.1} us",
                r.round_trip_p50_ns / 1e3,
                r.round_trip_p99_ns / 1e3
            ),
            format!(
                "  the machine: a thread spinning alone lost the CPU for over half a period in {:.3} % of periods; \
                 of two spinning at once and never pausing, one did in {:.3} % (kernel work has no free core \
                 then; the plant and a controller leave it a little, in yields and the plant's sleep)",
                100.0 * self.lone_stalled,
                100.0 * self.pair_stalled,
            ),
        ];
        if let Some((p50, p99)) = r.step_cost_ns {
            lines.push(format!(
                "  the controller's own cost per step (sample taken to torque sent) p50 {:.1} us p99 {:.1} us (goal p99 <= 20 us)",
                p50 as f64 / 1e3,
                p99 as f64 / 1e3
            ));
        }
        lines
    }
}
