//! Rover parameters (docs/model.md §1, the paper's Table 1) and their validation.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::FieldError;

/// Physical parameters of the quarter rover, SI units.
///
/// The TOML keys carry the unit (`c_s_nm_rad`); the Rust fields keep the
/// model's symbols so the equations read like docs/model.md.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Gravity \[m/s²\].
    #[serde(rename = "g_m_s2")]
    pub g: f64,
    /// Joint B to the knuckle/trailing-arm centre of mass \[m\].
    #[serde(rename = "s_m")]
    pub s: f64,
    /// Joint B to the wheel centre \[m\].
    #[serde(rename = "a_m")]
    pub a: f64,
    /// Chassis centre C to joint B (B lies b below C) \[m\].
    #[serde(rename = "b_m")]
    pub b: f64,
    /// Height of C above the plate zero level at z = 0 \[m\].
    #[serde(rename = "h_m")]
    pub h: f64,
    /// Unloaded tire radius \[m\].
    #[serde(rename = "r0_m")]
    pub r0: f64,
    /// Chassis (quarter) mass \[kg\].
    #[serde(rename = "m_c_kg")]
    pub m_c: f64,
    /// Knuckle + trailing-arm mass \[kg\].
    #[serde(rename = "m_k_kg")]
    pub m_k: f64,
    /// Wheel mass \[kg\].
    #[serde(rename = "m_w_kg")]
    pub m_w: f64,
    /// Knuckle inertia about its centre of mass \[kg m²\].
    #[serde(rename = "theta_k_kg_m2")]
    pub theta_k: f64,
    /// Wheel inertia about its axle \[kg m²\].
    #[serde(rename = "theta_w_kg_m2")]
    pub theta_w: f64,
    /// Torsion-spring preload \[N m\].
    #[serde(rename = "t_s0_nm")]
    pub t_s0: f64,
    /// Torsion-spring rate \[N m/rad\].
    #[serde(rename = "c_s_nm_rad")]
    pub c_s: f64,
    /// Torsional damping coefficient \[N m s/rad\].
    #[serde(rename = "d_s_nm_s_rad")]
    pub d_s: f64,
    /// Longitudinal tire (bristle) stiffness \[N/m\].
    #[serde(rename = "c_x_n_m")]
    pub c_x: f64,
    /// Longitudinal tire (bristle) damping \[N s/m\].
    #[serde(rename = "d_x_n_s_m")]
    pub d_x: f64,
    /// Vertical tire stiffness \[N/m\].
    #[serde(rename = "c_z_n_m")]
    pub c_z: f64,
    /// Friction coefficient bounding |F_x| <= mu F_z \[-\].
    pub mu: f64,
}

/// The allowed range of a parameter, checked by [`Params::validate`].
#[derive(Debug, Clone, Copy)]
enum Range {
    /// Finite, in `[lo, hi]`: a physically meaningful span for a rover on a
    /// rig (far beyond Table 1 both ways, short of values no integrator can
    /// step, like an inertia of 1e-300 kg m²).
    Between(f64, f64),
}

impl Range {
    fn holds(self, v: f64) -> bool {
        let Range::Between(lo, hi) = self;
        v.is_finite() && v >= lo && v <= hi
    }

    fn text(self) -> String {
        let Range::Between(lo, hi) = self;
        let f = |v: f64| {
            if v == 0.0 || (1e-2..1e4).contains(&v.abs()) {
                format!("{v}")
            } else {
                format!("{v:e}")
            }
        };
        format!("finite and in [{}, {}]", f(lo), f(hi))
    }
}

impl Params {
    /// The paper's Table 1 (docs/model.md §1).
    pub const TABLE1: Params = Params {
        g: 9.81,
        s: 0.25,
        a: 0.4,
        b: 0.31,
        h: 0.6,
        r0: 0.305,
        m_c: 200.0,
        m_k: 35.0,
        m_w: 15.0,
        theta_k: 0.6,
        theta_w: 0.8,
        t_s0: 1200.0,
        c_s: 10000.0,
        d_s: 800.0,
        c_x: 180000.0,
        d_x: 150.0,
        c_z: 220000.0,
        mu: 1.0,
    };

    /// The rover file's keys, in the file's order.
    pub fn keys() -> [&'static str; 18] {
        Params::TABLE1.checks().map(|(key, _, _)| key)
    }

    fn checks(&self) -> [(&'static str, f64, Range); 18] {
        use Range::Between;
        const LENGTH: Range = Between(1e-3, 10.0);
        const MASS: Range = Between(1e-2, 1e5);
        const INERTIA: Range = Between(1e-5, 1e5);
        [
            ("g_m_s2", self.g, Between(0.1, 100.0)),
            ("s_m", self.s, LENGTH),
            ("a_m", self.a, LENGTH),
            ("b_m", self.b, Between(-10.0, 10.0)),
            ("h_m", self.h, LENGTH),
            ("r0_m", self.r0, LENGTH),
            ("m_c_kg", self.m_c, MASS),
            ("m_k_kg", self.m_k, MASS),
            ("m_w_kg", self.m_w, MASS),
            ("theta_k_kg_m2", self.theta_k, INERTIA),
            ("theta_w_kg_m2", self.theta_w, INERTIA),
            ("t_s0_nm", self.t_s0, Between(-1e7, 1e7)),
            ("c_s_nm_rad", self.c_s, Between(1e-3, 1e9)),
            ("d_s_nm_s_rad", self.d_s, Between(0.0, 1e8)),
            ("c_x_n_m", self.c_x, Between(1.0, 1e10)),
            // d_x = 0 is allowed for conservative checks; see `Model` for slip.
            ("d_x_n_s_m", self.d_x, Between(0.0, 1e8)),
            ("c_z_n_m", self.c_z, Between(1.0, 1e10)),
            ("mu", self.mu, Between(0.0, 10.0)),
        ]
    }

    /// Checks every field; the first one out of range is named in the error.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (field, value, range) in self.checks() {
            if !range.holds(value) {
                return Err(FieldError::new(field, value, range.text()));
            }
        }
        Ok(())
    }

    /// The allowed range `[lo, hi]` of the parameter behind a TOML key.
    pub fn range_of(key: &str) -> Option<(f64, f64)> {
        Params::TABLE1
            .checks()
            .into_iter()
            .find(|(k, _, _)| *k == key)
            .map(|(_, _, Range::Between(lo, hi))| (lo, hi))
    }

    /// The value behind a TOML key.
    pub fn get(&self, key: &str) -> Option<f64> {
        self.checks()
            .into_iter()
            .find(|(k, _, _)| *k == key)
            .map(|(_, v, _)| v)
    }

    /// The field behind a TOML key.
    fn slot_mut(&mut self, key: &str) -> Option<&mut f64> {
        Some(match key {
            "g_m_s2" => &mut self.g,
            "s_m" => &mut self.s,
            "a_m" => &mut self.a,
            "b_m" => &mut self.b,
            "h_m" => &mut self.h,
            "r0_m" => &mut self.r0,
            "m_c_kg" => &mut self.m_c,
            "m_k_kg" => &mut self.m_k,
            "m_w_kg" => &mut self.m_w,
            "theta_k_kg_m2" => &mut self.theta_k,
            "theta_w_kg_m2" => &mut self.theta_w,
            "t_s0_nm" => &mut self.t_s0,
            "c_s_nm_rad" => &mut self.c_s,
            "d_s_nm_s_rad" => &mut self.d_s,
            "c_x_n_m" => &mut self.c_x,
            "d_x_n_s_m" => &mut self.d_x,
            "c_z_n_m" => &mut self.c_z,
            "mu" => &mut self.mu,
            _ => return None,
        })
    }

    /// Sets one parameter by its TOML key (used by the studies and `--set`).
    ///
    /// A rejected value leaves the parameters as they were.
    pub fn set(&mut self, key: &str, value: f64) -> Result<(), FieldError> {
        let Some(slot) = self.slot_mut(key) else {
            return Err(FieldError::new(
                key,
                value,
                "one of the rover.toml keys (g_m_s2, s_m, a_m, ..., mu)",
            ));
        };
        let old = std::mem::replace(slot, value);
        let checked = self.validate();
        if checked.is_err() {
            if let Some(slot) = self.slot_mut(key) {
                *slot = old;
            }
        }
        checked
    }

    /// Parses and validates rover parameters from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Params, ParamsError> {
        let p: Params = toml::from_str(text).map_err(|e| ParamsError::Parse(Box::new(e)))?;
        p.validate().map_err(ParamsError::Invalid)?;
        Ok(p)
    }

    /// Loads and validates `rover.toml`.
    pub fn load(path: &Path) -> Result<Params, LoadParamsError> {
        let text = crate::input_file::read_text(path, crate::input_file::MAX_TEXT_BYTES).map_err(
            |source| LoadParamsError {
                path: path.to_path_buf(),
                kind: ParamsError::Io(source),
            },
        )?;
        Params::from_toml_str(&text).map_err(|kind| LoadParamsError {
            path: path.to_path_buf(),
            kind,
        })
    }

    /// Total mass m_t = m_C + m_K + m_W \[kg\].
    pub fn total_mass(&self) -> f64 {
        self.m_c + self.m_k + self.m_w
    }

    /// Static vertical tire load G = m_t g \[N\].
    pub fn static_tire_load(&self) -> f64 {
        self.total_mass() * self.g
    }
}

impl Default for Params {
    fn default() -> Self {
        Params::TABLE1
    }
}

/// Why rover parameters could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// The file could not be read.
    #[error("ParamsError::Io: {0}")]
    Io(#[source] std::io::Error),
    /// The TOML is malformed, has an unknown key or lacks one.
    #[error("ParamsError::Parse: {0}")]
    Parse(#[source] Box<toml::de::Error>),
    /// A value is out of its allowed range.
    #[error("ParamsError::Invalid: {0}")]
    Invalid(#[source] FieldError),
}

/// [`ParamsError`] with the file it came from.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", path.display())]
pub struct LoadParamsError {
    /// The rover file.
    pub path: PathBuf,
    /// What went wrong.
    #[source]
    pub kind: ParamsError,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_is_valid() {
        Params::TABLE1.validate().unwrap();
    }

    #[test]
    fn shipped_rover_toml_equals_table1() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/rover.toml");
        assert_eq!(Params::load(&path).unwrap(), Params::TABLE1);
    }

    #[test]
    fn bad_values_name_the_field() {
        let text = toml::to_string(&Params::TABLE1).unwrap();
        for (key, bad) in [
            ("c_s_nm_rad", "-1.0"),
            ("m_c_kg", "0.0"),
            ("d_s_nm_s_rad", "nan"),
            ("c_z_n_m", "inf"),
            ("theta_w_kg_m2", "-0.8"),
        ] {
            let patched: String = text
                .lines()
                .map(|l| {
                    if l.starts_with(&format!("{key} =")) {
                        format!("{key} = {bad}")
                    } else {
                        l.to_string()
                    }
                })
                .collect::<Vec<_>>()
                .join("\n");
            let err = Params::from_toml_str(&patched).unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
            assert!(err.contains("finite"), "{err}");
        }
    }

    #[test]
    fn unknown_and_missing_keys_are_errors() {
        let text = toml::to_string(&Params::TABLE1).unwrap();
        let err = Params::from_toml_str(&format!("{text}\nc_q = 1.0\n"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("c_q"), "{err}");
        let missing: String = text
            .lines()
            .filter(|l| !l.starts_with("mu ="))
            .collect::<Vec<_>>()
            .join("\n");
        let err = Params::from_toml_str(&missing).unwrap_err().to_string();
        assert!(err.contains("mu"), "{err}");
    }

    #[test]
    fn set_validates() {
        let mut p = Params::TABLE1;
        p.set("c_s_nm_rad", 4700.0).unwrap();
        assert_eq!(p.c_s, 4700.0);
        assert!(p.set("c_s_nm_rad", -1.0).is_err());
        assert_eq!(p.c_s, 4700.0, "a rejected value must not stick");
        assert!(p.set("nope", 1.0).unwrap_err().to_string().contains("nope"));
    }
}
