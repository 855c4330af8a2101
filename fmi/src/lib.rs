//! qrm-fmi: the plant and the shipped controllers as FMI 2.0 and 3.0
//! co-simulation FMUs.
//!
//! - [`variable`]: the one variable table per model, from which the XML,
//!   docs/fmi.md's tables and the ABI's checks are made;
//! - [`description`]: modelDescription.xml for either version;
//! - [`model`]: the [`CoSimModel`] trait the C ABI (crate `qrm-fmu`) drives;
//! - [`plant`], [`skyhook`]: the models;
//! - [`manifest`]: what an FMU's resources say it is, and its token;
//! - [`package`]: the FMU zip;
//! - [`export`]: `qrm fmu export`, an FMU file from all of these.

pub mod description;
pub mod export;
pub mod manifest;
pub mod model;
pub mod package;
pub mod plant;
pub mod skyhook;
pub mod variable;

use std::path::Path;

pub use description::{FmiVersion, ModelDescription};
pub use manifest::{Manifest, ModelKind, ResourcesError};
pub use model::{CoSimModel, ModelError};
pub use variable::Variable;

use plant::{PlantFmu, PlantSpec};
use skyhook::{SkyhookFmu, SkyhookSpec};
use variable::{Causality, Kind};

/// The model an FMU's resources describe, ready to be described or instantiated.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The manifest.
    pub manifest: Manifest,
    /// The description (the XML's content), its token that of the folder.
    pub description: ModelDescription,
    spec: Spec,
}

#[derive(Debug, Clone)]
enum Spec {
    Plant(Box<PlantSpec>),
    Skyhook(SkyhookSpec),
}

/// The model identifier (the library's file name) of each model.
pub fn identifier(kind: ModelKind) -> &'static str {
    match kind {
        ModelKind::Plant => "qrm_plant",
        ModelKind::Skyhook => "qrm_skyhook",
        ModelKind::Fault => "qrm_fault",
    }
}

fn spec_of(m: &Manifest, dir: &Path) -> Result<Spec, ResourcesError> {
    let rover = m.rover.unwrap_or_default();
    Ok(match m.model {
        ModelKind::Plant => Spec::Plant(Box::new(PlantSpec {
            rover,
            dt_s: m.dt_s,
            integrator: m.integrator.unwrap_or_default(),
            scenario: m.load_scenario(dir)?,
            duration_s: m.duration_s,
        })),
        ModelKind::Skyhook | ModelKind::Fault => {
            let s = m.skyhook.ok_or_else(|| {
                ResourcesError::Manifest("a skyhook model needs its [skyhook] table".into())
            })?;
            Spec::Skyhook(SkyhookSpec {
                c_sky_n_s_m: s.c_sky_n_s_m,
                max_torque_nm: s.max_torque_nm,
                a_m: s.a_m,
                faults: m.model == ModelKind::Fault,
            })
        }
    })
}

/// Sets the start values the manifest gives, each on a parameter or an
/// input (the ranges are [`check_starts`]'s, for every start alike).
fn apply_starts(
    variables: &mut [Variable],
    starts: &std::collections::BTreeMap<String, f64>,
) -> Result<(), ResourcesError> {
    let settable = |variables: &[Variable]| {
        variables
            .iter()
            .filter(|v| matches!(v.causality, Causality::Parameter | Causality::Input))
            .map(|v| v.name)
            .collect::<Vec<_>>()
            .join(", ")
    };
    for (name, value) in starts {
        let Some(i) = variables.iter().position(|v| v.name == name) else {
            return Err(ResourcesError::Start(format!(
                "{name} is no variable of this model; the parameters and inputs are: {}",
                settable(variables)
            )));
        };
        let v = &variables[i];
        if !matches!(v.causality, Causality::Parameter | Causality::Input) {
            return Err(ResourcesError::Start(format!(
                "{name} is an output; a start value is for one of: {}",
                settable(variables)
            )));
        }
        let whole_i32 =
            value.fract() == 0.0 && *value >= f64::from(i32::MIN) && *value <= f64::from(i32::MAX);
        match v.kind {
            Kind::Real { .. } => {}
            Kind::Integer { .. } if whole_i32 => {}
            _ => {
                return Err(ResourcesError::Start(format!(
                    "{name} = {value} refused: it must be a whole number in [{}, {}]",
                    i32::MIN,
                    i32::MAX
                )))
            }
        }
        variables[i] = v.clone().start(*value);
    }
    Ok(())
}

/// A real variable's start value.
fn start_of(variables: &[Variable], vr: u32) -> Option<f64> {
    variables
        .iter()
        .find(|v| v.vr == vr)
        .and_then(|v| match v.kind {
            Kind::Real { start, .. } => start,
            _ => None,
        })
}

/// Every start value within its variable's range, whichever way it came
/// (the rover file, a flag, `--start`).
fn check_starts(variables: &[Variable]) -> Result<(), ResourcesError> {
    for v in variables {
        let checked = match v.kind {
            Kind::Real { start: Some(s), .. } => v.check_real(s),
            Kind::Integer { start: Some(s), .. } => v.check_integer(s),
            _ => Ok(()),
        };
        checked.map_err(ResourcesError::Start)?;
    }
    Ok(())
}

/// The default experiment: a length of a whole number (>= 1) of steps.
fn check_experiment(duration_s: f64, step_s: f64) -> Result<(), ResourcesError> {
    let steps = duration_s / step_s;
    let whole = steps.round();
    if duration_s.is_finite() && whole >= 1.0 && (steps - whole).abs() <= 1e-6 * whole {
        return Ok(());
    }
    Err(ResourcesError::Start(format!(
        "duration_s = {duration_s} refused: the default experiment must be a whole number (>= 1) of its step, {step_s} s"
    )))
}

impl Loaded {
    /// Reads an FMU's resources folder.
    pub fn open(dir: &Path) -> Result<Loaded, ResourcesError> {
        let manifest = Manifest::load(dir)?;
        let spec = spec_of(&manifest, dir)?;
        let mut variables = match &spec {
            Spec::Plant(p) => plant::variables(p),
            Spec::Skyhook(s) => skyhook::variables(s),
        };
        apply_starts(&mut variables, &manifest.starts)?;
        check_starts(&variables)?;
        let step_s = match manifest.model {
            // The plant's communication steps are whole numbers of its dt_s.
            ModelKind::Plant => start_of(&variables, plant::vr::DT_S).unwrap_or(manifest.dt_s),
            _ => manifest.dt_s,
        };
        check_experiment(manifest.duration_s, step_s)?;
        let (model_name, description) = match (&spec, manifest.model) {
            (Spec::Plant(p), _) => (
                "qrm_plant",
                match &p.scenario {
                    Some(_) => "the quarter rover model with trailing-arm suspension on a hydro-pulse rig playing a baked-in road (qrm-hil)".to_string(),
                    None => "the quarter rover model with trailing-arm suspension on a hydro-pulse rig (qrm-hil)".to_string(),
                },
            ),
            (_, ModelKind::Fault) => (
                "qrm_fault",
                "the skyhook damper controller with faults to inject, for testing an FMU host (qrm-hil)".to_string(),
            ),
            _ => ("qrm_skyhook", "the skyhook damper controller (qrm-hil)".to_string()),
        };
        let description = ModelDescription {
            model_name: model_name.into(),
            identifier: identifier(manifest.model).into(),
            token: manifest::token(dir)?,
            description,
            variables,
            default_experiment: Some((0.0, manifest.duration_s, step_s)),
        };
        Ok(Loaded {
            manifest,
            description,
            spec,
        })
    }

    /// A new instance of the model at its start values.
    pub fn instantiate(&self) -> Box<dyn CoSimModel> {
        let mut model: Box<dyn CoSimModel> = match &self.spec {
            Spec::Plant(p) => Box::new(PlantFmu::new(p)),
            Spec::Skyhook(s) => Box::new(SkyhookFmu::new(s)),
        };
        apply_start_values(model.as_mut(), &self.description.variables);
        model
    }
}

/// Sets every parameter and input to the start value of its variable (at
/// instantiation and after a reset).
pub fn apply_start_values(model: &mut dyn CoSimModel, variables: &[Variable]) {
    for v in variables {
        if !matches!(v.causality, Causality::Parameter | Causality::Input) {
            continue;
        }
        match v.kind {
            Kind::Real { start: Some(s), .. } => model.set_real(v.vr, s),
            Kind::Integer { start: Some(s), .. } => model.set_integer(v.vr, s),
            _ => {}
        }
    }
}
