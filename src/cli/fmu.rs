//! `qrm fmu export`: the flags made into an export request for crate qrm-fmi.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use qrm_fmi::export::{export as write_fmu, ExportError, ExportRequest};
use qrm_fmi::manifest::SkyhookStarts;
use qrm_fmi::variable::Causality;
use qrm_fmi::{FmiVersion, Manifest, ModelKind};
use qrm_plant::Scenario;

use super::args::{FmuExportArgs, FmuModel};
use super::shared::load_rover;

/// The library's file name, as cargo writes the cdylib of crate qrm-fmu.
const LIBRARY: &str = "libqrm_fmu.so";

/// `--library`, else the library beside this executable (a `cargo build`
/// puts both in `target/<profile>/`; a test build keeps it in `deps/`).
fn library(a: &FmuExportArgs) -> Result<PathBuf> {
    if let Some(l) = &a.library {
        return Ok(l.clone());
    }
    let exe = std::env::current_exe().context("cannot find the qrm executable's folder")?;
    let dir = exe.parent().unwrap_or(std::path::Path::new("."));
    [dir.join(LIBRARY), dir.join("deps").join(LIBRARY)]
        .into_iter()
        .find(|p| p.is_file())
        .ok_or_else(|| {
            anyhow!(
                "no {LIBRARY} beside {}: build it (`cargo build --release -p qrm-fmu`, or \
                 `cargo build --release --workspace`), or name it with --library",
                exe.display()
            )
        })
}

fn starts(a: &FmuExportArgs) -> Result<BTreeMap<String, f64>> {
    let mut out = BTreeMap::new();
    for s in &a.starts {
        let (name, value) = s.split_once('=').ok_or_else(|| {
            anyhow!("--start {s}: give NAME=VALUE, e.g. --start c_s_nm_rad=12000")
        })?;
        let v: f64 = value
            .trim()
            .parse()
            .map_err(|_| anyhow!("--start {s}: {value} is not a number"))?;
        if out.insert(name.trim().to_string(), v).is_some() {
            bail!("--start {name} is given twice");
        }
    }
    Ok(out)
}

fn manifest(a: &FmuExportArgs) -> Result<Manifest> {
    let (rover, _) = load_rover(&a.rover)?;
    let scenario = match (&a.scenario, a.model) {
        (Some(p), FmuModel::Plant) => {
            Some(Scenario::load(p).context("cannot bake the scenario in")?)
        }
        (Some(_), _) => bail!("--scenario is for --model plant: a controller FMU has no road"),
        (None, _) => None,
    };
    if a.inputs.is_some() && scenario.is_none() {
        bail!("--inputs is for a baked road (--scenario): with plate inputs the tool sets them");
    }
    let dt_s = a
        .dt_s
        .or(scenario.as_ref().map(|s| s.dt_s()))
        .unwrap_or(0.001);
    qrm_plant::scenario::dt_ns_from_s("--dt-s", dt_s)?;
    let duration_s = a
        .duration_s
        .or(scenario.as_ref().map(|s| s.duration_s))
        .unwrap_or(10.0);
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 1e6) {
        bail!("--duration-s {duration_s} refused: it must be in (0, 1e6] s");
    }
    let skyhook = SkyhookStarts {
        c_sky_n_s_m: a.c_sky_n_s_m,
        max_torque_nm: a.max_torque_nm.unwrap_or(0.0),
        a_m: rover.a,
    };
    let model = match a.model {
        FmuModel::Plant => ModelKind::Plant,
        FmuModel::Skyhook => ModelKind::Skyhook,
        FmuModel::Fault => ModelKind::Fault,
    };
    let plant = model == ModelKind::Plant;
    if !plant && (a.dt_s.is_some() || a.integrator.is_some()) {
        bail!("--dt-s and --integrator are the plant's: a controller FMU steps by any communication step");
    }
    Ok(Manifest {
        model,
        dt_s,
        duration_s,
        integrator: plant.then(|| {
            a.integrator
                .or(scenario.as_ref().map(|s| s.integrator))
                .unwrap_or_default()
        }),
        scenario: None,
        rover: Some(rover),
        skyhook: (!plant).then_some(skyhook),
        starts: with_start_as(a, starts(a)?)?,
    })
}

/// The start values `--start-as` gives, where `--start` gave none.
fn with_start_as(
    a: &FmuExportArgs,
    mut out: BTreeMap<String, f64>,
) -> Result<BTreeMap<String, f64>> {
    let Some(path) = &a.start_as else {
        return Ok(out);
    };
    if a.model != FmuModel::Plant {
        bail!("--start-as is for --model plant");
    }
    let s = Scenario::load(path).context("cannot use the --start-as scenario")?;
    if s.initial != qrm_plant::scenario::InitialKind::Equilibrium {
        bail!(
            "--start-as {}: the scenario starts from its [initial_state], which a plate-input FMU cannot take: bake it in with --scenario",
            path.display()
        );
    }
    let r0 = s.road.sample(0.0);
    let torque = match s.controller {
        qrm_plant::Controller::Constant { torque_nm } => torque_nm,
        _ => 0.0,
    };
    for (name, v) in [
        ("initial_u_m", r0.u_m),
        ("initial_u_dot_m_s", r0.u_dot_m_s),
        ("initial_torque_nm", torque),
    ] {
        out.entry(name.to_string()).or_insert(v);
    }
    Ok(out)
}

pub fn export(a: &FmuExportArgs) -> Result<()> {
    let version = if a.fmi == 3 {
        FmiVersion::Fmi3
    } else {
        FmiVersion::Fmi2
    };
    let request = ExportRequest {
        version,
        manifest: manifest(a)?,
        scenario: a.scenario.clone(),
        inputs: a.inputs,
        library: library(a)?,
        out: a.out.clone(),
        overwrite: a.overwrite,
    };
    let done = write_fmu(&request).map_err(|e| match e {
        ExportError::Exists(_) => anyhow!("{e}: choose another --out, or pass --overwrite"),
        ExportError::Resources(_) | ExportError::Setup(_) => {
            anyhow!("{e} (the values come from --rover, --start and the model's defaults)")
        }
        other => anyhow!(other),
    })?;
    for n in &done.notes {
        eprintln!("qrm fmu export: note: {n}");
    }
    let d = &done.description;
    let count = |c: Causality| d.variables.iter().filter(|v| v.causality == c).count();
    println!(
        "qrm fmu export: wrote {} ({} bytes): FMI {}.0 co-simulation, model {}, {} parameters, {} inputs, {} outputs; token {}",
        a.out.display(),
        done.bytes,
        version.number(),
        d.model_name,
        count(Causality::Parameter),
        count(Causality::Input),
        count(Causality::Output),
        d.token
    );
    Ok(())
}
