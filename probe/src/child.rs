//! A `qrm plant` in a child process, as every bench that needs a plant
//! starts one: the built-in demo scenario, an external damper, its summary
//! as JSON on its standard output, a run folder of its own, no plots.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use crate::scenario::{BuiltInScenario, ScenarioError};

/// How the plant paces its steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Paced by the clock (`--rate-hz`, `--wait`).
    Realtime,
    /// Each step waits for the controller's answer.
    Lockstep,
}

/// How a realtime plant waits for its deadlines (`qrm plant --wait`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantWait {
    /// clock_nanosleep to the deadline.
    Sleep,
    /// Busy until the deadline.
    Spin,
    /// Sleep to the deadline minus a margin, then spin.
    Hybrid,
}

impl PlantWait {
    /// The value of `qrm plant --wait`.
    pub fn flag(self) -> &'static str {
        match self {
            PlantWait::Sleep => "sleep",
            PlantWait::Spin => "spin",
            PlantWait::Hybrid => "hybrid",
        }
    }
}

/// Why a child plant could not be started.
#[derive(Debug, thiserror::Error)]
pub enum ChildPlantError {
    /// The built-in scenario could not be written for it.
    #[error("{0}")]
    Scenario(#[from] ScenarioError),
    /// The process could not be started.
    #[error("cannot start the plant: {0}")]
    Spawn(#[source] std::io::Error),
}

/// A `qrm plant` to start: `ChildPlant::new(qrm_exe).instance(..)
/// .mode(..).rate_hz(..).wait(..).spawn()`.
#[derive(Debug)]
pub struct ChildPlant {
    command: Command,
    instance: Option<String>,
    record: Option<PathBuf>,
    duration_s: Option<f64>,
    mode: Mode,
    rate_hz: Option<f64>,
    wait: Option<PlantWait>,
    stderr_piped: bool,
}

impl ChildPlant {
    /// A plant of `qrm_exe`: realtime, and everything not set the plant's
    /// own default (its instance, rate, wait, run folder, duration).
    pub fn new(qrm_exe: &Path) -> ChildPlant {
        ChildPlant::with_command(Command::new(qrm_exe))
    }

    /// As [`ChildPlant::new`], on `command`: `qrm`, maybe with global
    /// flags (`--iox-config`) and settings (a CPU) of its own already.
    pub fn with_command(command: Command) -> ChildPlant {
        ChildPlant {
            command,
            instance: None,
            record: None,
            duration_s: None,
            mode: Mode::Realtime,
            rate_hz: None,
            wait: None,
            stderr_piped: false,
        }
    }

    /// The instance its services are named by.
    pub fn instance(mut self, instance: &str) -> ChildPlant {
        self.instance = Some(instance.to_string());
        self
    }

    /// The run folder it records into.
    pub fn record(mut self, dir: &Path) -> ChildPlant {
        self.record = Some(dir.to_path_buf());
        self
    }

    /// Sim time to run \[s\] (the scenario's without).
    pub fn duration_s(mut self, seconds: f64) -> ChildPlant {
        self.duration_s = Some(seconds);
        self
    }

    /// Realtime or lockstep; in lockstep, the rate and the wait are not given.
    pub fn mode(mut self, mode: Mode) -> ChildPlant {
        self.mode = mode;
        self
    }

    /// Realtime step rate \[Hz\] (the plant's default without).
    pub fn rate_hz(mut self, rate_hz: f64) -> ChildPlant {
        self.rate_hz = Some(rate_hz);
        self
    }

    /// How a realtime plant waits (the plant's default without).
    pub fn wait(mut self, wait: PlantWait) -> ChildPlant {
        self.wait = Some(wait);
        self
    }

    /// Its standard error piped to this process (inherited without).
    pub fn stderr_piped(mut self) -> ChildPlant {
        self.stderr_piped = true;
        self
    }

    /// Writes the built-in scenario and starts the plant, its standard
    /// output piped.
    pub fn spawn(mut self) -> Result<RunningPlant, ChildPlantError> {
        let scenario = BuiltInScenario::write()?;
        let args = self.args(&scenario.path());
        let c = self.command.args(args).stdout(Stdio::piped());
        if self.stderr_piped {
            c.stderr(Stdio::piped());
        }
        let child = c.spawn().map_err(ChildPlantError::Spawn)?;
        Ok(RunningPlant {
            child,
            _scenario: scenario,
        })
    }

    /// `plant` and its flags, on the scenario file `scenario`.
    fn args(&self, scenario: &Path) -> Vec<OsString> {
        let mut args: Vec<OsString> = vec!["plant".into(), "--scenario".into(), scenario.into()];
        let mut flag = |name: &str, value: OsString| args.extend([name.into(), value]);
        if let Some(i) = &self.instance {
            flag("--instance", i.into());
        }
        flag("--damper", "external".into());
        if let Some(d) = self.duration_s {
            flag("--duration-s", d.to_string().into());
        }
        if let Some(dir) = &self.record {
            flag("--record", dir.into());
        }
        match self.mode {
            Mode::Lockstep => flag("--mode", "lockstep".into()),
            Mode::Realtime => {
                if let Some(r) = self.rate_hz {
                    flag("--rate-hz", r.to_string().into());
                }
                if let Some(w) = self.wait {
                    flag("--wait", w.flag().into());
                }
            }
        }
        args.extend(["--json".into(), "--no-plots".into()]);
        args
    }
}

/// A started plant; its scenario file is kept until it ends.
#[derive(Debug)]
pub struct RunningPlant {
    child: Child,
    _scenario: BuiltInScenario,
}

impl RunningPlant {
    /// Waits for the plant to end: its status and what it printed.
    pub fn finish(self) -> std::io::Result<Output> {
        self.child.wait_with_output()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(p: ChildPlant) -> Vec<String> {
        let args = p.args(Path::new("/s.toml"));
        args.iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect()
    }

    #[test]
    fn a_realtime_plant_gets_its_rate_and_wait_and_a_lockstep_one_neither() {
        let p = || {
            ChildPlant::new(Path::new("qrm"))
                .instance("i")
                .duration_s(0.5)
                .record(Path::new("/r"))
                .rate_hz(500.0)
                .wait(PlantWait::Spin)
        };
        let common =
            "plant --scenario /s.toml --instance i --damper external --duration-s 0.5 --record /r";
        assert_eq!(
            args(p()).join(" "),
            format!("{common} --rate-hz 500 --wait spin --json --no-plots")
        );
        assert_eq!(
            args(p().mode(Mode::Lockstep)).join(" "),
            format!("{common} --mode lockstep --json --no-plots")
        );
    }

    #[test]
    fn what_is_not_set_is_left_to_the_plant() {
        assert_eq!(
            args(ChildPlant::new(Path::new("qrm"))).join(" "),
            "plant --scenario /s.toml --damper external --json --no-plots"
        );
    }
}
