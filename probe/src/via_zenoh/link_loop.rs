//! The loop across the link: the plant and `qrm link --listen` in iceoryx2
//! domain A, `qrm link --connect` and the passive controller in domain B.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::Duration;

use serde_json::{json, Value};

use super::hosts::Hosts;
use crate::child::{ChildPlant, ChildPlantError, Mode};
use crate::full_loop::LoopRun;
use crate::summary::plant_percentiles;

/// Why a run of the loop across the link failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkLoopError {
    /// The plant could not be started.
    #[error("{0}")]
    Plant(#[from] ChildPlantError),
    /// A folder or a file of the run could not be made, or a process
    /// started or waited for.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The plant ended with a failure: its status and the controller's
    /// standard error.
    #[error("the plant across the link failed: {status}; controller: {controller}")]
    PlantFailed {
        /// How the plant ended.
        status: std::process::ExitStatus,
        /// What the controller printed on its standard error.
        controller: String,
    },
    /// The plant's summary was not JSON.
    #[error("the plant's summary: {0}")]
    Summary(#[from] serde_json::Error),
}

/// A free TCP port on loopback (bound and released: a race with another
/// process taking it is possible but unlikely).
pub fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Two iceoryx2 domains in `dir`: their configuration files, which share no
/// root folder and no prefix.
pub fn two_domains(dir: &Path) -> std::io::Result<(PathBuf, PathBuf)> {
    let mut files = Vec::new();
    for side in ["a", "b"] {
        let root = dir.join(format!("iox-{side}"));
        std::fs::create_dir_all(&root)?;
        let file = dir.join(format!("iox-{side}.toml"));
        std::fs::write(
            &file,
            format!(
                "[global]\nroot-path = \"{}/\"\nprefix = \"qrm{side}_\"\n",
                root.display()
            ),
        )?;
        files.push(file);
    }
    let b = files.pop().expect("two");
    Ok((files.pop().expect("two"), b))
}

/// Kills a child when dropped (the links run until stopped).
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        // SIGTERM first: the link closes its Zenoh session and its ports.
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
        for _ in 0..50 {
            if matches!(self.0.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A `qrm link` on `host` in the domain of `iox`, with `flag` (`--listen`
/// or `--connect`) `endpoint`.
fn link(
    run: &LoopRun,
    hosts: Hosts,
    (iox, instance): (&Path, &str),
    flag: &str,
    endpoint: &str,
) -> std::io::Result<Running> {
    Ok(Running(
        hosts
            .command(&run.qrm_exe, usize::from(flag == "--connect"))
            .arg("--iox-config")
            .arg(iox)
            .args(["link", "--instance", instance, flag, endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?,
    ))
}

/// Runs `run` across the link, its two hosts `hosts` (the plant waits as
/// it does by default): the plant's round trips in the shape of
/// `summary::percentiles`, its steps, wall time and rate, the commands'
/// age and the share of them at most 2 steps old, its counts.
pub fn full_loop(run: &LoopRun, hosts: Hosts) -> Result<Value, LinkLoopError> {
    let instance = format!("bench-link-{}", std::process::id());
    let dir = std::env::temp_dir().join(&instance);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (iox_a, iox_b) = two_domains(&dir)?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let _link_a = link(run, hosts, (&iox_a, &instance), "--listen", &endpoint)?;
    let _link_b = link(run, hosts, (&iox_b, &instance), "--connect", &endpoint)?;
    let record = dir.join("run");
    // The controller first: a realtime plant starts once a command publisher
    // shows (across the link, the relay's), and the controller's first
    // commands then find the link's bridges open.
    let ctl = hosts
        .command(&run.qrm_exe, 1)
        .arg("--iox-config")
        .arg(&iox_b)
        .args(["control", "passive", "--instance", &instance])
        .args(["--wait", run.wait.flag(), "--connect-timeout-s", "30"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let mut on_a = hosts.command(&run.qrm_exe, 0);
    on_a.arg("--iox-config").arg(&iox_a);
    let mode = if run.lockstep {
        Mode::Lockstep
    } else {
        Mode::Realtime
    };
    let plant = ChildPlant::with_command(on_a)
        .instance(&instance)
        .duration_s(run.duration_s)
        .record(&record)
        .mode(mode)
        .rate_hz(run.rate_hz)
        .spawn()?;
    let out = plant.finish()?;
    let ctl_out = ctl.wait_with_output()?;
    let age_within_2 = share_at_most(&record.join("command_age_damper_steps.hgrm"), 2.0);
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        return Err(LinkLoopError::PlantFailed {
            status: out.status,
            controller: String::from_utf8_lossy(&ctl_out.stderr).into_owned(),
        });
    }
    let v: Value = serde_json::from_slice(&out.stdout)?;
    Ok(summary(&v, age_within_2))
}

/// The run's figures from the plant's summary `v`.
fn summary(v: &Value, age_within_2: Value) -> Value {
    let mut r = plant_percentiles(&v["histograms"]["round_trip_damper_ns"]);
    let more = json!({"steps": v["steps"], "wall_s": v["wall_s"], "achieved_rate_hz": v["achieved_rate_hz"],
          "command_age_steps": v["histograms"]["command_age_damper_steps"],
          "share_age_at_most_2": age_within_2, "counts": v["counts"]});
    if let (Value::Object(r), Value::Object(more)) = (&mut r, more) {
        r.extend(more);
    }
    r
}

/// The share of values at most `limit` in a run's `.hgrm` percentile
/// distribution (HdrHistogram's text output: value, percentile, count, ...).
fn share_at_most(file: &Path, limit: f64) -> Value {
    let Ok(text) = std::fs::read_to_string(file) else {
        return Value::Null;
    };
    let mut share = None;
    for line in text.lines() {
        let mut cols = line.split_whitespace();
        let (Some(v), Some(p)) = (cols.next(), cols.next()) else {
            continue;
        };
        if let (Ok(v), Ok(p)) = (v.parse::<f64>(), p.parse::<f64>()) {
            if v <= limit {
                share = Some(p);
            }
        }
    }
    share.map_or(Value::Null, |p| json!(p))
}

#[cfg(test)]
mod tests {
    use super::share_at_most;

    #[test]
    fn the_share_at_most_a_limit_is_the_last_percentile_within_it() {
        let dir = std::env::temp_dir().join(format!("qrm-probe-hgrm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("age.hgrm");
        std::fs::write(
            &file,
            "       Value     Percentile TotalCount 1/(1-Percentile)\n\n\
                    1.000 0.500000000000 50 2.00\n\
                    2.000 0.990000000000 99 100.00\n\
                    3.000 1.000000000000 100\n",
        )
        .unwrap();
        assert_eq!(share_at_most(&file, 2.0), serde_json::json!(0.99));
        assert_eq!(
            share_at_most(&dir.join("none.hgrm"), 2.0),
            serde_json::Value::Null
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
