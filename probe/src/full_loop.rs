//! The full control loop on one machine: a child plant, a passive
//! controller process answering it, and the company a run may have
//! (monitors watching, a Foxglove view with a viewer, a client flooding
//! `params`); its round trips as the plant measured them.

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

use serde_json::{json, Value};

use crate::child::{ChildPlant, ChildPlantError, Mode, PlantWait};
use crate::summary::plant_percentiles;

/// How a controller waits for samples (`qrm control --wait`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClientWait {
    /// Busy-polls.
    Poll,
    /// Blocks on iceoryx2's event.
    Event,
    /// Sleeps until shortly before the next sample is due, then polls.
    Hybrid,
}

impl ClientWait {
    /// The value of `qrm control --wait`.
    pub fn flag(self) -> &'static str {
        match self {
            ClientWait::Poll => "poll",
            ClientWait::Event => "event",
            ClientWait::Hybrid => "hybrid",
        }
    }

    /// Whether the raw baselines beside it poll (all but `event`: hybrid is
    /// the controller's own).
    pub fn baselines_poll(self) -> bool {
        self != ClientWait::Event
    }
}

/// Why a run of the loop failed.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// The plant could not be started.
    #[error("{0}")]
    Plant(#[from] ChildPlantError),
    /// Another process of the run could not be started or waited for.
    #[error("{0}")]
    Process(#[from] std::io::Error),
    /// The plant ended with a failure.
    #[error("the plant failed: {0}")]
    PlantFailed(std::process::ExitStatus),
    /// The plant's summary was not JSON.
    #[error("{0}")]
    Summary(#[from] serde_json::Error),
}

/// A run of the loop: the plant and its controller.
#[derive(Debug, Clone)]
pub struct LoopRun {
    /// The `qrm` binary every process of the run is.
    pub qrm_exe: PathBuf,
    /// Sim time \[s\].
    pub duration_s: f64,
    /// Lockstep instead of realtime.
    pub lockstep: bool,
    /// Realtime step rate \[Hz\].
    pub rate_hz: f64,
    /// How the realtime plant waits.
    pub plant_wait: PlantWait,
    /// How the controller waits.
    pub wait: ClientWait,
}

/// What else runs beside the loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct Company {
    /// `qrm monitor` processes watching.
    pub monitors: u32,
    /// A `qrm bench flood` client at this rate \[Hz\] (0: none).
    pub flood_hz: f64,
    /// The flood client paced alike but sending nothing.
    pub dry: bool,
    /// `qrm monitor --foxglove` serving a `qrm bench viewer`.
    pub foxglove: bool,
}

/// The processes of the run besides the plant, in the order they end.
struct Others {
    controller: Child,
    watchers: Vec<Child>,
    live: Option<(Child, Child)>,
    flooder: Option<Child>,
}

impl LoopRun {
    fn qrm(&self) -> Command {
        Command::new(&self.qrm_exe)
    }

    /// Runs the loop once with `company`: the plant's round trips in the
    /// shape of `summary::percentiles`, its steps, rate and compute p99,
    /// the tuning requests it answered, the flood client's and the
    /// viewer's reports (null without).
    pub fn run(&self, company: Company) -> Result<Value, LoopError> {
        let instance = format!("bench-loop-{}", std::process::id());
        let dir = std::env::temp_dir().join(&instance);
        let mode = if self.lockstep {
            Mode::Lockstep
        } else {
            Mode::Realtime
        };
        let plant = ChildPlant::new(&self.qrm_exe)
            .instance(&instance)
            .duration_s(self.duration_s)
            .record(&dir)
            .mode(mode)
            .rate_hz(self.rate_hz)
            .wait(self.plant_wait)
            .spawn()?;
        let others = self.spawn_others(&instance, company)?;
        let out = plant.finish()?;
        let (flood, viewed) = others.finish()?;
        let _ = std::fs::remove_dir_all(&dir);
        if !out.status.success() {
            return Err(LoopError::PlantFailed(out.status));
        }
        let v: Value = serde_json::from_slice(&out.stdout)?;
        let mut r = plant_percentiles(&v["histograms"]["round_trip_damper_ns"]);
        let more = json!({"steps": v["steps"], "achieved_rate_hz": v["achieved_rate_hz"],
              "compute_p99_ns": v["histograms"]["compute_ns"]["p99"],
              "tuning_requests_answered": v["counts"]["tuning"]["requests"], "flood": flood,
              "viewer_messages": viewed});
        if let (Value::Object(r), Value::Object(more)) = (&mut r, more) {
            r.extend(more);
        }
        Ok(r)
    }

    /// The controller, then the company, on `instance`.
    fn spawn_others(&self, instance: &str, company: Company) -> std::io::Result<Others> {
        let controller = self
            .qrm()
            .args(["control", "passive", "--instance", instance])
            .args(["--wait", self.wait.flag()])
            .stdout(Stdio::null())
            .spawn()?;
        let watchers = (0..company.monitors)
            .map(|_| {
                self.qrm()
                    .args(["monitor", "--instance", instance, "--json"])
                    .args(["--interval-ms", "100"])
                    .stdout(Stdio::null())
                    .spawn()
            })
            .collect::<std::io::Result<_>>()?;
        let live = if company.foxglove {
            Some(self.spawn_live_view(instance)?)
        } else {
            None
        };
        let flooder = if company.flood_hz > 0.0 {
            Some(self.spawn_flooder(instance, company.flood_hz, company.dry)?)
        } else {
            None
        };
        Ok(Others {
            controller,
            watchers,
            live,
            flooder,
        })
    }

    /// `qrm monitor --foxglove` on a free port and a viewer subscribed to it.
    fn spawn_live_view(&self, instance: &str) -> std::io::Result<(Child, Child)> {
        let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let addr = format!("127.0.0.1:{port}");
        let server = self
            .qrm()
            .args(["monitor", "--instance", instance, "--foxglove", &addr])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        let viewer = self
            .qrm()
            .args(["bench", "viewer", "--url", &format!("ws://{addr}")])
            .stdout(Stdio::piped())
            .spawn()?;
        Ok((server, viewer))
    }

    /// `qrm bench flood` on `instance` at `rate_hz` for the run's length.
    fn spawn_flooder(&self, instance: &str, rate_hz: f64, dry: bool) -> std::io::Result<Child> {
        let mut c = self.qrm();
        c.args(["bench", "flood", "--instance", instance])
            .args(["--rate-hz", &rate_hz.to_string()])
            .args(["--duration-s", &self.duration_s.to_string()]);
        if dry {
            c.arg("--dry");
        }
        c.stdout(Stdio::piped()).spawn()
    }
}

impl Others {
    /// Waits for each to end: the flood client's report and the viewer's
    /// (null when absent or not JSON).
    fn finish(self) -> std::io::Result<(Value, Value)> {
        let _ = self.controller.wait_with_output();
        for w in self.watchers {
            let _ = w.wait_with_output();
        }
        let viewed = match self.live {
            Some((server, viewer)) => {
                let _ = server.wait_with_output();
                json_or_null(&viewer.wait_with_output()?.stdout)
            }
            None => Value::Null,
        };
        let flood = match self.flooder {
            Some(f) => json_or_null(&f.wait_with_output()?.stdout),
            None => Value::Null,
        };
        Ok((flood, viewed))
    }
}

fn json_or_null(bytes: &[u8]) -> Value {
    serde_json::from_slice(bytes).unwrap_or(Value::Null)
}
