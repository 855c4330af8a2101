//! `qrm control fmu FILE.fmu`: an FMU as the damper controller, answering
//! every sample as `qrm control skyhook` does; `qrm rig fmu ROAD.fmu`: an
//! FMU as the road, answering as `qrm rig --scenario` does.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use qrm_clients::loops::{run_law, run_plate, LawLoopError};
use qrm_fmi_host::control::{Binding, FmuController, FmuRoad, MapFile, RoadBinding};
use qrm_fmi_host::Fmu;

use super::args::{ControlArgs, RigArgs};
use super::clients::{connect, finish};
use super::shared::check_wait_s;

const WHO: &str = "qrm control";
const WHO_RIG: &str = "qrm rig";

/// The FMU opened and wired, every name checked before anything runs.
fn bind(path: &Path, map: Option<&Path>) -> Result<(Fmu, Binding)> {
    let file = match map {
        Some(m) => MapFile::load(m).context("bad --map")?,
        None => MapFile::default(),
    };
    let fmu = Fmu::open(path).with_context(|| format!("cannot use the FMU {}", path.display()))?;
    let binding = Binding::resolve(fmu.description(), &file).with_context(|| match map {
        Some(m) => format!("the --map {} does not fit the FMU", m.display()),
        None => "the FMU's names are not the samples': give a --map".to_string(),
    })?;
    for name in &binding.unfed {
        eprintln!(
            "{WHO}: the FMU's input {name} is fed by no sample field and keeps its start value \
             (--map [inputs.{name}] feeds it)"
        );
    }
    Ok((fmu, binding))
}

/// The watchdog and the crash report over the FMU's calls: a hang or a
/// crash inside the FMU is named before the process ends; the plant falls
/// back as for any client gone silent.
fn guard(timeout_s: f64, fmu_logging: bool) -> Result<Duration> {
    check_wait_s("--timeout-s", timeout_s, false)?;
    let timeout = Duration::from_secs_f64(timeout_s);
    qrm_fmi_host::set_verbose(fmu_logging);
    qrm_fmi_host::install_crash_report(WHO);
    qrm_fmi_host::spawn_watchdog(timeout, WHO, "(--timeout-s)");
    Ok(timeout)
}

pub fn control(a: &ControlArgs) -> Result<i32> {
    let path = a
        .fmu
        .as_deref()
        .context("qrm control fmu needs the FMU's path")?;
    // Before the FMU is unpacked: a signal while it unpacks or starts ends
    // the run through the loop, which removes the unpacked folder.
    let stop = qrm_bridge::signals::install();
    let (fmu, binding) = bind(path, a.map.as_deref())?;
    let timeout = guard(a.client.timeout_s, a.fmu_logging)?;
    let name = format!("qrm-control-{}", std::process::id());
    // loggingOn always: the message an FMU logs before it hangs or aborts
    // is often of status OK, and it is what the exit line names.
    let mut law = FmuController::start(fmu, binding, &name, true)
        .with_context(|| format!("the FMU {} did not start", path.display()))?;
    let mut client = connect(&a.client, "control")?;
    let r = run_law(
        &mut client,
        |s| law.torque_nm(s),
        stop,
        timeout,
        Duration::from_secs_f64(a.client.resume_s),
    );
    match r {
        Err(LawLoopError::Law(e)) => {
            eprintln!("{WHO}: the FMU failed: {e}");
            Ok(1)
        }
        Err(LawLoopError::Client(e)) => finish("control", &a.client, Err(e)),
        Ok(report) => {
            // The run's report stands whatever the FMU does at its end.
            let ended = law.finish();
            let code = finish("control", &a.client, Ok(report))?;
            if let Err(e) = ended {
                eprintln!("{WHO}: the FMU failed at its end: {e}");
                return Ok(1);
            }
            Ok(code)
        }
    }
}

pub fn rig(a: &RigArgs) -> Result<i32> {
    let path = a
        .road_fmu
        .as_deref()
        .context("qrm rig fmu needs the FMU's path")?;
    let stop = qrm_bridge::signals::install();
    let fmu = Fmu::open(path).with_context(|| format!("cannot use the FMU {}", path.display()))?;
    let binding = RoadBinding::resolve(fmu.description())
        .with_context(|| format!("the FMU {} is no road", path.display()))?;
    for name in &binding.unfed {
        eprintln!("{WHO_RIG}: the FMU's input {name} is fed by nothing and keeps its start value");
    }
    let timeout = guard(a.client.timeout_s, a.fmu_logging)?;
    let name = format!("qrm-rig-{}", std::process::id());
    let mut road = FmuRoad::start(fmu, binding, &name, true)
        .with_context(|| format!("the FMU {} did not start", path.display()))?;
    let mut client = connect(&a.client, "rig")?;
    let r = run_plate(
        &mut client,
        |s, target| road.plate_at(s.step, target * s.dt_ns),
        stop,
        timeout,
        Duration::from_secs_f64(a.client.resume_s),
    );
    match r {
        Err(LawLoopError::Law(e)) => {
            eprintln!("{WHO_RIG}: the FMU failed: {e}");
            Ok(1)
        }
        Err(LawLoopError::Client(e)) => finish("rig", &a.client, Err(e)),
        Ok(report) => {
            // The run's report stands whatever the FMU does at its end.
            let ended = road.finish();
            let code = finish("rig", &a.client, Ok(report))?;
            if let Err(e) = ended {
                eprintln!("{WHO_RIG}: the FMU failed at its end: {e}");
                return Ok(1);
            }
            Ok(code)
        }
    }
}
