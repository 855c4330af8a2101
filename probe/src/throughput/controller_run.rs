//! A child plant of the demo scenario with an external damper, against a
//! controller process given the instance as its last argument: what the
//! plant's summary and its flight log say of the run.

use std::path::Path;
use std::process::{Command, Stdio};

use qrm_bridge::flight_log::{record_bits, FlightLogError, FlightLogReader, FILE_NAME};
use qrm_protocol::clock::monotonic_ns;
use serde_json::Value;

use crate::child::{ChildPlant, ChildPlantError, Mode};

/// Why a run of a plant against a controller failed.
#[derive(Debug, thiserror::Error)]
pub enum ControllerRunError {
    /// The plant could not be started.
    #[error("{0}")]
    Plant(#[from] ChildPlantError),
    /// The controller could not be started, or a process waited for.
    #[error("{0}")]
    Process(#[from] std::io::Error),
    /// The plant ended with a failure: its status and its standard error.
    #[error("the plant failed: {status}: {stderr}")]
    PlantFailed {
        /// How it ended.
        status: std::process::ExitStatus,
        /// What it printed on its standard error.
        stderr: String,
    },
    /// The plant's summary was not JSON.
    #[error("{0}")]
    Summary(#[from] serde_json::Error),
    /// The plant's summary lacks a figure the bench reads.
    #[error("no {0} in the summary")]
    Missing(String),
    /// The run's flight log could not be read.
    #[error("{0}")]
    Log(#[from] FlightLogError),
}

/// Where a lockstep step's time went, at the plant (medians \[ns\]).
#[derive(Debug, Clone, Copy)]
pub struct PlantSplit {
    /// Sample published to the answer seen: the round trip, or the work
    /// the plant does while the answer is in flight if that is longer.
    pub answer_seen_ns: f64,
    /// Sample published to the step's end (answer taken, integrated).
    pub compute_ns: f64,
}

/// What a realtime run with an external damper controller achieved.
#[derive(Debug, Clone, Copy)]
pub struct RealtimeControl {
    /// Steps the plant made.
    pub steps: u64,
    /// Steps whose torque was a fresh command answering the sample before (age 1).
    pub age_one: u64,
    /// Steps without such a command, where the plant itself woke more than
    /// half a period late in that step or the one before (the machine took
    /// the time, not the controller).
    pub missed_plant_late: u64,
    /// Round trip (publish to its answer at the plant) p50 \[ns\].
    pub round_trip_p50_ns: f64,
    /// Round trip p99 \[ns\].
    pub round_trip_p99_ns: f64,
    /// The controller's own cost per step (sample taken to command sent),
    /// p50 and p99 \[ns\], as it reports it (`step cost p50 N ns p99 N ns`), if it does.
    pub step_cost_ns: Option<(u64, u64)>,
}

/// Runs `plant` (shaped from a child plant on a fresh instance, recording
/// into a scratch folder) against `controller`; `read` takes the plant's
/// summary, the run folder (removed afterwards) and the controller's
/// standard output.
fn with_controller<R>(
    qrm_exe: &Path,
    plant: impl FnOnce(ChildPlant) -> ChildPlant,
    controller: &mut Command,
    read: impl FnOnce(&Value, &Path, &str) -> Result<R, ControllerRunError>,
) -> Result<R, ControllerRunError> {
    let instance = format!(
        "bench-tp-{}-{}",
        std::process::id(),
        monotonic_ns() % 1_000_000
    );
    let dir = std::env::temp_dir().join(&instance);
    let running = plant(ChildPlant::new(qrm_exe))
        .instance(&instance)
        .record(&dir)
        .stderr_piped()
        .spawn()?;
    let ctl = controller
        .arg(&instance)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let out = running.finish()?;
    let ctl_out = ctl.wait_with_output()?;
    let result = (|| {
        if !out.status.success() {
            return Err(ControllerRunError::PlantFailed {
                status: out.status,
                stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            });
        }
        let v: Value = serde_json::from_slice(&out.stdout)?;
        read(&v, &dir, &String::from_utf8_lossy(&ctl_out.stdout))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// A lockstep run of `duration_s`: its steps per second and the plant's
/// split of a step.
pub fn lockstep_run(
    qrm_exe: &Path,
    controller: &mut Command,
    duration_s: f64,
) -> Result<(f64, PlantSplit), ControllerRunError> {
    let plant = |p: ChildPlant| p.mode(Mode::Lockstep).duration_s(duration_s);
    with_controller(qrm_exe, plant, controller, |v, _, _| {
        let h = &v["histograms"];
        let p50 = |name: &str| {
            h[name]["p50"]
                .as_f64()
                .ok_or_else(|| ControllerRunError::Missing(format!("{name} p50")))
        };
        Ok((
            v["achieved_rate_hz"]
                .as_f64()
                .ok_or_else(|| ControllerRunError::Missing("achieved_rate_hz".into()))?,
            PlantSplit {
                answer_seen_ns: p50("round_trip_damper_ns")?,
                compute_ns: p50("compute_ns")?,
            },
        ))
    })
}

/// A realtime run at `rate_hz` for `duration_s`, judged from its flight log.
pub fn realtime_control(
    qrm_exe: &Path,
    controller: &mut Command,
    rate_hz: f64,
    duration_s: f64,
) -> Result<RealtimeControl, ControllerRunError> {
    let half_period_ns = (0.5e9 / rate_hz) as u64;
    let plant = |p: ChildPlant| p.rate_hz(rate_hz).duration_s(duration_s);
    with_controller(qrm_exe, plant, controller, |v, dir, ctl_out| {
        let log = FlightLogReader::open(&dir.join(FILE_NAME))?;
        let (mut age_one, mut missed_plant_late, mut late_before) = (0, 0, false);
        for r in log.records() {
            let late = r.wakeup_latency_ns > half_period_ns;
            if r.bits & record_bits::DAMPER_FRESH != 0 && r.step == r.damper_answers_step + 1 {
                age_one += 1;
            } else if r.step > 0 && (late || late_before) {
                missed_plant_late += 1;
            }
            late_before = late;
        }
        let rt = &v["histograms"]["round_trip_damper_ns"];
        Ok(RealtimeControl {
            steps: log.len(),
            age_one,
            missed_plant_late,
            round_trip_p50_ns: rt["p50"].as_f64().unwrap_or(f64::NAN),
            round_trip_p99_ns: rt["p99"].as_f64().unwrap_or(f64::NAN),
            step_cost_ns: step_cost(ctl_out),
        })
    })
}

/// `step cost p50 N ns p99 N ns` in a controller's output.
fn step_cost(out: &str) -> Option<(u64, u64)> {
    let line = out.lines().find(|l| l.contains("step cost p50"))?;
    let mut nums = line
        .split_whitespace()
        .filter_map(|w| w.parse::<u64>().ok());
    Some((nums.next()?, nums.next()?))
}

#[cfg(test)]
mod tests {
    use super::step_cost;

    #[test]
    fn the_controllers_step_cost_is_read_from_its_line() {
        let out = "connected\nstep cost p50 1200 ns p99 4800 ns over 999 steps\n";
        assert_eq!(step_cost(out), Some((1200, 4800)));
        assert_eq!(step_cost("connected\n"), None);
    }
}
