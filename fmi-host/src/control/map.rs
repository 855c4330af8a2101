//! `MAP.toml`: how an FMU whose names differ from the sample's is wired,
//! and the values of its parameters.
//!
//! ```toml
//! [parameters]            # FMU parameter = value, set before initialization
//! c_sky_n_s_m = 2500.0
//!
//! [inputs.v_body]         # FMU input = sign * scale * sample field
//! field = "z_dot_m_s"
//! scale = 1.0
//! sign = 1
//!
//! [output]                # torque [N m] = sign * scale * FMU output
//! name = "torque"
//! sign = -1
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The FMU output that is the torque when the map names none.
pub const DEFAULT_OUTPUT: &str = "t_a_nm";

/// One FMU input fed from a sample field.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputMap {
    /// The sample field (`z_dot_m_s`, `beta_rad`, ..., `t_s`).
    pub field: String,
    /// Unit scale: the FMU's unit per the field's SI unit.
    #[serde(default = "one")]
    pub scale: f64,
    /// +1 or -1.
    #[serde(default = "plus")]
    pub sign: i8,
}

/// The FMU output that is the torque.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputMap {
    /// Its name in the FMU.
    pub name: String,
    /// Unit scale: N m per the output's unit.
    #[serde(default = "one")]
    pub scale: f64,
    /// +1 or -1.
    #[serde(default = "plus")]
    pub sign: i8,
}

fn one() -> f64 {
    1.0
}

fn plus() -> i8 {
    1
}

/// A map file; every part optional (none: inputs by name, output `t_a_nm`).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapFile {
    /// FMU parameters to set before initialization, by name.
    #[serde(default)]
    pub parameters: BTreeMap<String, f64>,
    /// FMU inputs fed from other fields than their own name, or scaled.
    #[serde(default)]
    pub inputs: BTreeMap<String, InputMap>,
    /// The torque output when it is not `t_a_nm` or needs a scale.
    pub output: Option<OutputMap>,
}

/// Why a map file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MapFileError {
    /// The file could not be read.
    #[error("MapFileError::Read: cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The system's reason.
        source: std::io::Error,
    },
    /// Not TOML of this shape (unknown keys included).
    #[error("MapFileError::Toml: {path}: {source}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// The parser's reason, with the line and the keys it knows.
        source: toml::de::Error,
    },
}

impl MapFile {
    /// Reads a map file.
    pub fn load(path: &Path) -> Result<MapFile, MapFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| MapFileError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| MapFileError::Toml {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_example_reads() {
        let doc = include_str!("map.rs");
        let example: String = doc
            .lines()
            .skip_while(|l| !l.starts_with("//! ```toml"))
            .skip(1)
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| l.trim_start_matches("//!").trim_start().to_string() + "\n")
            .collect();
        let m: MapFile = toml::from_str(&example).unwrap();
        assert_eq!(m.parameters["c_sky_n_s_m"], 2500.0);
        assert_eq!(m.inputs["v_body"].field, "z_dot_m_s");
        assert_eq!(m.output.unwrap().sign, -1);
    }

    #[test]
    fn defaults_and_unknown_keys() {
        let m: MapFile = toml::from_str("[inputs.v]\nfield = \"z_m\"\n").unwrap();
        assert_eq!((m.inputs["v"].scale, m.inputs["v"].sign), (1.0, 1));
        assert_eq!(m.output, None);
        for bad in [
            "[paramters]\nx = 1.0\n",
            "[inputs.v]\nfield = \"z_m\"\ngain = 2.0\n",
            "[output]\nname = \"t\"\nunit = \"N m\"\n",
        ] {
            assert!(toml::from_str::<MapFile>(bad).is_err(), "{bad}");
        }
    }
}
