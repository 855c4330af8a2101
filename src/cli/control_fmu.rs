//! `qrm control fmu FILE.fmu`: an FMU as the damper controller, answering
//! every sample as `qrm control skyhook` does.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use qrm_clients::loops::{run_law, LawLoopError};
use qrm_fmi_host::control::{Binding, FmuController, MapFile};
use qrm_fmi_host::Fmu;

use super::args::ControlArgs;
use super::clients::{connect, finish};
use super::shared::check_wait_s;

const WHO: &str = "qrm control";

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

pub fn run(a: &ControlArgs) -> Result<i32> {
    let path = a
        .fmu
        .as_deref()
        .context("qrm control fmu needs the FMU's path")?;
    check_wait_s("--timeout-s", a.client.timeout_s, false)?;
    let timeout = Duration::from_secs_f64(a.client.timeout_s);
    let (fmu, binding) = bind(path, a.map.as_deref())?;
    qrm_fmi_host::set_verbose(a.fmu_logging);
    // A hang or a crash inside the FMU is named before the process ends;
    // the plant falls back as for any controller gone silent.
    qrm_fmi_host::install_crash_report(WHO);
    qrm_fmi_host::spawn_watchdog(timeout, WHO, "(--timeout-s)");
    let name = format!("qrm-control-{}", std::process::id());
    let mut law = FmuController::start(fmu, binding, &name, a.fmu_logging)
        .with_context(|| format!("the FMU {} did not start", path.display()))?;
    let stop = qrm_bridge::signals::install();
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
            if let Err(e) = law.finish() {
                eprintln!("{WHO}: the FMU failed at its end: {e}");
                return Ok(1);
            }
            finish("control", &a.client, Ok(report))
        }
    }
}
