//! The demo's scenario, built in: `qrm demo` and the benches run from any
//! folder, and an installed `qrm` has it too.

use std::path::PathBuf;

/// The demo scenario's TOML (`config/scenarios/demo.toml`).
pub const DEMO_SCENARIO: &str = include_str!("../../config/scenarios/demo.toml");

/// Why the built-in scenario could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The private folder for the file could not be made.
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
}

/// The built-in scenario as a file the plant and the rig read, in a folder
/// of this process's own, removed when it is dropped (the demo and the
/// benches run from any folder).
#[derive(Debug)]
pub struct BuiltInScenario(PathBuf);

impl BuiltInScenario {
    /// Writes the file.
    pub fn write() -> Result<BuiltInScenario, ScenarioError> {
        use std::os::unix::fs::DirBuilderExt;
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!("qrm-demo-{}-{nanos}", std::process::id()));
        // A new folder only this user may enter: nothing planted there is read.
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&dir)
            .map_err(|source| ScenarioError::CreateDir {
                path: dir.clone(),
                source,
            })?;
        let held = BuiltInScenario(dir);
        let file = held.path();
        std::fs::write(&file, DEMO_SCENARIO)
            .map_err(|source| ScenarioError::Write { path: file, source })?;
        Ok(held)
    }

    /// The file.
    pub fn path(&self) -> PathBuf {
        self.0.join("demo.toml")
    }
}

impl Drop for BuiltInScenario {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
