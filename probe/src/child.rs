//! A `qrm plant` in a child process, as every bench that needs a plant
//! starts one: the built-in demo scenario, an external damper, its summary
//! as JSON on its standard output, a run folder of its own, no plots.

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
    instance: String,
    record: PathBuf,
    duration_s: Option<f64>,
    mode: Mode,
    rate_hz: Option<f64>,
    wait: Option<PlantWait>,
    stderr_piped: bool,
}

impl ChildPlant {
    /// A realtime plant of `qrm_exe` at its default rate, on instance
    /// `plant`, recording into the temporary folder's `plant`.
    pub fn new(qrm_exe: &Path) -> ChildPlant {
        ChildPlant::with_command(Command::new(qrm_exe))
    }

    /// As [`ChildPlant::new`], on `command`: `qrm`, maybe with global
    /// flags (`--iox-config`) and settings (a CPU) of its own already.
    pub fn with_command(command: Command) -> ChildPlant {
        ChildPlant {
            command,
            instance: "plant".into(),
            record: std::env::temp_dir().join("plant"),
            duration_s: None,
            mode: Mode::Realtime,
            rate_hz: None,
            wait: None,
            stderr_piped: false,
        }
    }

    /// The instance its services are named by.
    pub fn instance(mut self, instance: &str) -> ChildPlant {
        self.instance = instance.to_string();
        self
    }

    /// The run folder it records into.
    pub fn record(mut self, dir: &Path) -> ChildPlant {
        self.record = dir.to_path_buf();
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
        let c = &mut self.command;
        c.args(["plant", "--scenario"]).arg(scenario.path());
        c.args(["--instance", &self.instance, "--damper", "external"]);
        if let Some(d) = self.duration_s {
            c.args(["--duration-s", &d.to_string()]);
        }
        c.args(["--json", "--no-plots", "--record"])
            .arg(&self.record);
        match self.mode {
            Mode::Lockstep => {
                c.args(["--mode", "lockstep"]);
            }
            Mode::Realtime => {
                if let Some(r) = self.rate_hz {
                    c.args(["--rate-hz", &r.to_string()]);
                }
                if let Some(w) = self.wait {
                    c.args(["--wait", w.flag()]);
                }
            }
        }
        if self.stderr_piped {
            c.stderr(Stdio::piped());
        }
        let child = c
            .stdout(Stdio::piped())
            .spawn()
            .map_err(ChildPlantError::Spawn)?;
        Ok(RunningPlant {
            child,
            _scenario: scenario,
        })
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
