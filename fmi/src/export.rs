//! `qrm fmu export`: an FMU file from a manifest, the shared library and
//! (for a plant with its road baked in) a scenario. Everything the FMU will
//! read is written to a staging folder first and read back by the same code
//! the library runs at instantiation, so an export that succeeds makes an
//! FMU that instantiates.

use std::path::{Path, PathBuf};

use qrm_plant::scenario::RoadSpec;
use qrm_plant::{Controller, InputSampling, Scenario};

use crate::description::{FmiVersion, ModelDescription};
use crate::manifest::{Manifest, ResourcesError, DESCRIPTION_COPY, MANIFEST, SCENARIO};
use crate::model::ModelError;
use crate::package::{write_file, zip, Entry};
use crate::Loaded;

/// What to export.
#[derive(Debug, Clone)]
pub struct ExportRequest {
    /// FMI 2.0 or 3.0.
    pub version: FmiVersion,
    /// The model and its start values.
    pub manifest: Manifest,
    /// A scenario whose road the plant FMU plays (no plate inputs then).
    pub scenario: Option<PathBuf>,
    /// The baked road's sampling instead of the scenario's own.
    pub inputs: Option<InputSampling>,
    /// The shared library (`libqrm_fmu.so`).
    pub library: PathBuf,
    /// The FMU file to write.
    pub out: PathBuf,
    /// Replace `out` if it exists.
    pub overwrite: bool,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct Exported {
    /// The FMU's description.
    pub description: ModelDescription,
    /// The FMU file's size \[bytes\].
    pub bytes: usize,
    /// What of the scenario the FMU does not carry.
    pub notes: Vec<String>,
}

/// Why an export failed; nothing was written then.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The FMU file exists.
    #[error("ExportError::Exists: {} exists", .0.display())]
    Exists(PathBuf),
    /// The shared library is missing or no ELF shared object.
    #[error("ExportError::Library: {}: {reason}", path.display())]
    Library {
        /// The library's path.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The scenario cannot be baked in.
    #[error("ExportError::Scenario: {0}")]
    Scenario(String),
    /// The resources do not describe a model (a start value out of range, ...).
    #[error("ExportError::Resources: {0}")]
    Resources(#[source] ResourcesError),
    /// The model cannot start with these start values.
    #[error("ExportError::Setup: the FMU would not initialize with its start values: {0}")]
    Setup(#[source] ModelError),
    /// Writing a file failed.
    #[error("ExportError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

/// A staging folder, removed when dropped.
struct Staging(PathBuf);

impl Drop for Staging {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    std::fs::write(path, bytes).map_err(io(path))
}

/// Copies a file the scenario names into `resources/road/` and returns its
/// new path, relative to the scenario file there.
fn bake_file(from: &Path, resources: &Path) -> Result<PathBuf, ExportError> {
    let name = from
        .file_name()
        .ok_or_else(|| ExportError::Scenario(format!("{} names no file", from.display())))?;
    let to = resources.join("road").join(name);
    let bytes = std::fs::read(from).map_err(io(from))?;
    write(&to, &bytes)?;
    Ok(Path::new("road").join(name))
}

/// What a baked scenario holds that the FMU does not play.
fn scenario_notes(s: &Scenario) -> Vec<String> {
    let mut notes = Vec::new();
    if !matches!(s.controller, Controller::Passive {}) {
        notes.push(format!(
            "the scenario's controller ({}) is not baked in: the torque is the FMU's input t_a_nm",
            toml::to_string(&s.controller)
                .unwrap_or_default()
                .lines()
                .next()
                .unwrap_or("")
        ));
    }
    if !s.tune.is_empty() {
        notes.push(format!(
            "the scenario's {} [[tune]] changes are not baked in: an FMU's parameters are fixed once initialized",
            s.tune.len()
        ));
    }
    if s.delay_steps.any() {
        notes.push(
            "the scenario's delay_steps are not baked in: the importing tool owns the loop".into(),
        );
    }
    notes
}

/// Writes the baked scenario and its road's files into `resources`.
fn bake_scenario(
    path: &Path,
    inputs: Option<InputSampling>,
    resources: &Path,
) -> Result<Vec<String>, ExportError> {
    let scenario = Scenario::load(path).map_err(|e| ExportError::Scenario(e.to_string()))?;
    let notes = scenario_notes(&scenario);
    let mut file = scenario.file.clone();
    match &mut file.road {
        RoadSpec::DriveFile { path } => *path = bake_file(path, resources)?,
        RoadSpec::Iso8608 {
            phases_file: Some(p),
            ..
        } => *p = bake_file(p, resources)?,
        _ => {}
    }
    if let Some(i) = inputs {
        file.inputs = Some(i);
    }
    let text = toml::to_string(&file).map_err(|e| ExportError::Scenario(e.to_string()))?;
    write(&resources.join(SCENARIO), text.as_bytes())?;
    Ok(notes)
}

fn read_library(path: &Path) -> Result<Vec<u8>, ExportError> {
    let bytes = std::fs::read(path).map_err(|e| ExportError::Library {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    // An ELF shared object: the magic, then e_type ET_DYN (3).
    if bytes.len() < 18 || &bytes[..4] != b"\x7fELF" || bytes[16] != 3 {
        return Err(ExportError::Library {
            path: path.to_path_buf(),
            reason: "not an ELF shared library".into(),
        });
    }
    Ok(bytes)
}

/// Writes the FMU `request` asks for.
pub fn export(request: &ExportRequest) -> Result<Exported, ExportError> {
    if request.out.exists() && !request.overwrite {
        return Err(ExportError::Exists(request.out.clone()));
    }
    let library = read_library(&request.library)?;
    let staging = Staging(std::env::temp_dir().join(format!(
        "qrm-fmu-export-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos())
    )));
    let resources = staging.0.join("resources");
    std::fs::create_dir_all(&resources).map_err(io(&resources))?;
    let mut manifest = request.manifest.clone();
    let notes = match &request.scenario {
        Some(path) => {
            manifest.scenario = Some(SCENARIO.into());
            bake_scenario(path, request.inputs, &resources)?
        }
        None => Vec::new(),
    };
    write(&resources.join(MANIFEST), manifest.to_toml().as_bytes())?;
    let loaded = Loaded::open(&resources).map_err(ExportError::Resources)?;
    loaded
        .instantiate()
        .initialize(0.0)
        .map_err(ExportError::Setup)?;
    let xml = loaded.description.to_xml(request.version);
    write(&resources.join(DESCRIPTION_COPY), xml.as_bytes())?;
    let mut entries = vec![
        Entry {
            name: "modelDescription.xml".into(),
            bytes: xml.into_bytes(),
        },
        Entry {
            name: format!(
                "binaries/{}/{}.so",
                request.version.platform_folder(),
                loaded.description.identifier
            ),
            bytes: library,
        },
    ];
    for (name, path) in crate::manifest::files_under(&resources).map_err(ExportError::Resources)? {
        entries.push(Entry {
            name: format!("resources/{name}"),
            bytes: std::fs::read(&path).map_err(io(&path))?,
        });
    }
    let bytes = zip(&entries).map_err(io(&request.out))?;
    write_file(&request.out, &bytes).map_err(io(&request.out))?;
    Ok(Exported {
        description: loaded.description,
        bytes: bytes.len(),
        notes,
    })
}
