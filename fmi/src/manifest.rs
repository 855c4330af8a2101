//! What an FMU's `resources/` folder says it is: `qrm_fmu.toml`, the
//! manifest (which model, its start values), and the files it names (a baked
//! scenario and its road). The shared library is the same in every FMU; the
//! manifest makes it this one. The instantiation token is a hash of the
//! whole folder, so an FMU whose resources were changed after export is
//! refused at instantiation instead of running another model than its XML says.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use qrm_plant::{IntegratorKind, Params, Scenario};
use serde::{Deserialize, Serialize};

/// The manifest's file name in `resources/`.
pub const MANIFEST: &str = "qrm_fmu.toml";

/// The copy of modelDescription.xml in `resources/`: the library writes
/// the description again at instantiation and refuses an FMU whose copy
/// differs (an FMU exported by another build of qrm-hil than its library).
/// Not part of the token, which the description contains.
pub const DESCRIPTION_COPY: &str = "qrm_fmu_description.xml";

/// The baked scenario's file name in `resources/`.
pub const SCENARIO: &str = "scenario.toml";

/// Which model an FMU holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The quarter rover on the rig.
    Plant,
    /// The skyhook damper controller.
    Skyhook,
    /// The skyhook controller with faults to inject (for testing a host).
    Fault,
}

impl ModelKind {
    /// The name in flags and files.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Plant => "plant",
            ModelKind::Skyhook => "skyhook",
            ModelKind::Fault => "fault",
        }
    }
}

/// The skyhook's start values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkyhookStarts {
    /// Skyhook damping \[N s/m\].
    pub c_sky_n_s_m: f64,
    /// Torque limit \[N m\]; 0: none.
    pub max_torque_nm: f64,
    /// The rover's a_m \[m\].
    pub a_m: f64,
}

/// `qrm_fmu.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The model.
    pub model: ModelKind,
    /// The default experiment's step \[s\] (the plant's internal step).
    pub dt_s: f64,
    /// The default experiment's length \[s\].
    pub duration_s: f64,
    /// The plant's integrator.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub integrator: Option<IntegratorKind>,
    /// The baked scenario's file in `resources/` (plant only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<String>,
    /// The rover (plant, and the skyhook's `a_m`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rover: Option<Params>,
    /// The skyhook's start values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skyhook: Option<SkyhookStarts>,
    /// Start values set at export (`--start name=value`), by variable name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub starts: BTreeMap<String, f64>,
}

/// Why an FMU's resources could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ResourcesError {
    /// A file of the folder could not be read.
    #[error("ResourcesError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The manifest is not one this library reads.
    #[error("ResourcesError::Manifest: {MANIFEST}: {0}")]
    Manifest(String),
    /// The baked scenario is bad.
    #[error("ResourcesError::Scenario: {0}")]
    Scenario(String),
    /// A start value names no variable, or is out of its range.
    #[error("ResourcesError::Start: {0}")]
    Start(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ResourcesError + '_ {
    move |source| ResourcesError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Every file under `dir`, by its `/`-separated path, sorted.
pub fn files_under(dir: &Path) -> Result<Vec<(String, PathBuf)>, ResourcesError> {
    let mut out = Vec::new();
    let mut todo = vec![(String::new(), dir.to_path_buf())];
    while let Some((prefix, at)) = todo.pop() {
        for entry in std::fs::read_dir(&at).map_err(io(&at))? {
            let entry = entry.map_err(io(&at))?;
            let name = format!("{prefix}{}", entry.file_name().to_string_lossy());
            let kind = entry.file_type().map_err(io(&entry.path()))?;
            if kind.is_dir() {
                todo.push((format!("{name}/"), entry.path()));
            } else {
                out.push((name, entry.path()));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// FNV-1a, 64 bits, from `seed`.
fn fnv1a(seed: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(seed, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The instantiation token of a resources folder: two FNV-1a hashes of
/// every file's name and bytes, written as a GUID.
pub fn token(dir: &Path) -> Result<String, ResourcesError> {
    let (mut a, mut b) = (0xcbf2_9ce4_8422_2325u64, 0x8422_2325_cbf2_9ce4u64);
    for (name, path) in files_under(dir)? {
        if name == DESCRIPTION_COPY {
            continue;
        }
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        for part in [name.as_bytes(), &[0], &bytes, &[0]] {
            a = fnv1a(a, part);
            b = fnv1a(b, part);
        }
    }
    Ok(format!(
        "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xffff,
        b >> 48,
        b & 0xffff_ffff_ffff
    ))
}

impl Manifest {
    /// Reads `resources/qrm_fmu.toml`.
    pub fn load(dir: &Path) -> Result<Manifest, ResourcesError> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        toml::from_str(&text).map_err(|e| ResourcesError::Manifest(e.to_string()))
    }

    /// The manifest as its file holds it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The baked scenario, read from `dir` (its road's files beside it).
    pub fn load_scenario(&self, dir: &Path) -> Result<Option<Scenario>, ResourcesError> {
        let Some(name) = &self.scenario else {
            return Ok(None);
        };
        Scenario::load(&dir.join(name))
            .map(Some)
            .map_err(|e| ResourcesError::Scenario(e.to_string()))
    }
}
