//! Opening an FMU: the archive unpacked into a private folder, its
//! description read, its co-simulation library loaded and the functions a
//! master calls resolved. Everything that can be refused is refused here,
//! before the FMU runs.

use std::path::{Path, PathBuf};

use libloading::Library;
use tempfile::TempDir;

use crate::description::{DescriptionError, FmiVersion, ModelDescription};
use crate::{fmi2, fmi3};

/// Why an FMU could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The file or the temporary folder could not be read or written.
    #[error("OpenError::Io: {what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The system's reason.
        source: std::io::Error,
    },
    /// The file is not a zip archive, or a member could not be unpacked.
    #[error("OpenError::Archive: {path} is not a readable FMU archive: {source}")]
    Archive {
        /// The FMU file.
        path: PathBuf,
        /// The zip reader's reason.
        source: zip::result::ZipError,
    },
    /// The archive has no `modelDescription.xml` at its root.
    #[error("OpenError::NoDescription: the archive has no modelDescription.xml at its root")]
    NoDescription,
    /// `modelDescription.xml` is unreadable.
    #[error("OpenError::Description: {0}")]
    Description(#[from] DescriptionError),
    /// A model-exchange-only FMU: this host co-simulates.
    #[error("OpenError::NoCoSimulation: {model} declares no <CoSimulation> interface (model exchange only); this host needs a co-simulation FMU")]
    NoCoSimulation {
        /// `modelName`.
        model: String,
    },
    /// The archive unpacks to more than the 4 GiB this host unpacks (a zip bomb).
    #[error("OpenError::TooLarge: {path} unpacks to {bytes} bytes or more, over the {MAX_UNPACKED_BYTES} this host unpacks")]
    TooLarge {
        /// The FMU file.
        path: PathBuf,
        /// The bytes declared or written when refused.
        bytes: u64,
    },
    /// A `modelIdentifier` that is no C identifier (it names the library's file).
    #[error("OpenError::BadIdentifier: modelIdentifier {identifier:?} is no C identifier (letters, digits and _, not starting with a digit)")]
    BadIdentifier {
        /// The identifier given.
        identifier: String,
    },
    /// No library for this platform.
    #[error("OpenError::NoBinary: no {expected} in the FMU; its binaries: {found}")]
    NoBinary {
        /// The path the standard puts it at.
        expected: String,
        /// What `binaries/` holds.
        found: String,
    },
    /// The library would not load.
    #[error("OpenError::Load: cannot load {library}: {reason}")]
    Load {
        /// The library's path in the FMU.
        library: String,
        /// The dynamic loader's reason.
        reason: String,
    },
    /// A function a co-simulation master calls is not exported.
    #[error("OpenError::MissingSymbol: the FMU's library exports no {0}")]
    MissingSymbol(String),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> OpenError {
    let what = what.into();
    move |source| OpenError::Io { what, source }
}

/// The functions of one FMI version.
pub(crate) enum Api {
    V2(fmi2::Api),
    V3(fmi3::Api),
}

/// An opened FMU, not yet instantiated.
pub struct Fmu {
    pub(crate) description: ModelDescription,
    pub(crate) api: Api,
    /// Dropped after the instance is freed, before the folder goes.
    pub(crate) _library: Library,
    pub(crate) dir: TempDir,
}

impl std::fmt::Debug for Fmu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fmu")
            .field("model", &self.description.model_name)
            .field("version", &self.description.version)
            .field("dir", &self.dir.path())
            .finish()
    }
}

impl Fmu {
    /// Unpacks `path` into a private temporary folder (removed when the FMU
    /// is dropped), reads its description and loads its co-simulation
    /// library for this platform.
    pub fn open(path: &Path) -> Result<Fmu, OpenError> {
        use std::os::unix::fs::PermissionsExt;
        // Only this user may read what an FMU holds (often a vendor's model).
        let dir = tempfile::Builder::new()
            .prefix("qrm-fmu-")
            .permissions(std::fs::Permissions::from_mode(0o700))
            .tempdir()
            .map_err(io("cannot make a temporary folder"))?;
        crate::watch::unpacked_in(dir.path());
        unpack(path, dir.path())?;
        let xml_path = dir.path().join("modelDescription.xml");
        if !xml_path.is_file() {
            return Err(OpenError::NoDescription);
        }
        let xml =
            std::fs::read_to_string(&xml_path).map_err(io("cannot read modelDescription.xml"))?;
        let description = ModelDescription::parse(&xml)?;
        let Some(cs) = &description.co_simulation else {
            return Err(OpenError::NoCoSimulation {
                model: description.model_name.clone(),
            });
        };
        // The identifier names a file of the FMU, never a path out of it.
        let id = &cs.model_identifier;
        let plain = !id.is_empty()
            && !id.starts_with(|c: char| c.is_ascii_digit())
            && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !plain {
            return Err(OpenError::BadIdentifier {
                identifier: id.clone(),
            });
        }
        let relative = format!(
            "binaries/{}/{}.so",
            description.version.platform_folder(),
            cs.model_identifier
        );
        let library_path = dir.path().join(&relative);
        if !library_path.is_file() {
            return Err(OpenError::NoBinary {
                expected: relative,
                found: binaries(dir.path()),
            });
        }
        // SAFETY: loading runs the library's initializers: trusting the FMU
        // is what running it means.
        let library = unsafe { Library::new(&library_path) }.map_err(|e| OpenError::Load {
            library: relative.clone(),
            reason: e.to_string(),
        })?;
        let api = match description.version {
            FmiVersion::V2 => Api::V2(fmi2::Api::resolve(&library)?),
            FmiVersion::V3 => Api::V3(fmi3::Api::resolve(&library)?),
        };
        Ok(Fmu {
            description,
            api,
            _library: library,
            dir,
        })
    }

    /// Its `modelDescription.xml`.
    pub fn description(&self) -> &ModelDescription {
        &self.description
    }

    /// What the library's `fmi2GetVersion` / `fmi3GetVersion` says.
    pub fn library_version(&self) -> String {
        match &self.api {
            Api::V2(a) => a.version(),
            Api::V3(a) => a.version(),
        }
    }

    /// The folder it is unpacked in.
    pub fn unpacked_at(&self) -> &Path {
        self.dir.path()
    }
}

/// The most an FMU may unpack to \[bytes\]: far above a large vendor FMU,
/// short of filling a disk from a small archive (a zip bomb).
pub const MAX_UNPACKED_BYTES: u64 = 4 << 30;

fn unpack(path: &Path, into: &Path) -> Result<(), OpenError> {
    use std::os::unix::fs::PermissionsExt;
    let archive = |source| OpenError::Archive {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io(format!("cannot open {}", path.display())))?;
    let mut zip = zip::ZipArchive::new(file).map_err(archive)?;
    let declared: u64 = (0..zip.len())
        .filter_map(|i| zip.by_index_raw(i).ok().map(|e| e.size()))
        .sum();
    if declared > MAX_UNPACKED_BYTES {
        return Err(OpenError::TooLarge {
            path: path.to_path_buf(),
            bytes: declared,
        });
    }
    let mut written = 0u64;
    for i in 0..zip.len() {
        let mut entry = zip.by_index(i).map_err(archive)?;
        // A member whose name leaves the folder, or a link (which could
        // point out of it), is refused, not skipped.
        let (Some(name), false) = (entry.enclosed_name(), entry.is_symlink()) else {
            return Err(archive(zip::result::ZipError::InvalidArchive(
                "a member's path leaves the FMU's folder, or is a link".into(),
            )));
        };
        let to = into.join(name);
        if entry.is_dir() {
            std::fs::create_dir_all(&to).map_err(io(format!("cannot make {}", to.display())))?;
            continue;
        }
        if let Some(dir) = to.parent() {
            std::fs::create_dir_all(dir).map_err(io(format!("cannot make {}", dir.display())))?;
        }
        let mut out =
            std::fs::File::create(&to).map_err(io(format!("cannot write {}", to.display())))?;
        // Read no more than the archive may hold, whatever a member declares.
        let room = MAX_UNPACKED_BYTES - written;
        let n = std::io::copy(&mut std::io::Read::take(&mut entry, room + 1), &mut out)
            .map_err(io(format!("cannot unpack {}", to.display())))?;
        written += n;
        if written > MAX_UNPACKED_BYTES {
            return Err(OpenError::TooLarge {
                path: path.to_path_buf(),
                bytes: written,
            });
        }
        // The archive's modes without setuid, setgid or write for others:
        // at most rwxr-xr-x, inside a folder only this user can enter.
        let mode = entry.unix_mode().unwrap_or(0o644) & 0o755 | 0o600;
        std::fs::set_permissions(&to, std::fs::Permissions::from_mode(mode))
            .map_err(io(format!("cannot set the mode of {}", to.display())))?;
    }
    Ok(())
}

/// The files under `binaries/`, relative to the FMU's root, for a message.
fn binaries(root: &Path) -> String {
    let mut found = Vec::new();
    if let Ok(platforms) = std::fs::read_dir(root.join("binaries")) {
        for p in platforms.flatten() {
            if let Ok(files) = std::fs::read_dir(p.path()) {
                for f in files.flatten() {
                    found.push(format!(
                        "binaries/{}/{}",
                        p.file_name().to_string_lossy(),
                        f.file_name().to_string_lossy()
                    ));
                }
            }
        }
    }
    found.sort();
    if found.is_empty() {
        "none".to_string()
    } else {
        found.join(", ")
    }
}
