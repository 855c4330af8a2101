//! The validation error shared by every configuration type of the plant.

use std::fmt;

/// A configuration value outside its allowed range.
///
/// Every check in the plant reports through this type, so a user always sees
/// the field, the value given and what would have been accepted.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// The field's name as written in the file or flag (e.g. `c_s_nm_rad`).
    pub field: String,
    /// The offending value, as text.
    pub value: String,
    /// The allowed range, in words.
    pub allowed: String,
}

impl FieldError {
    /// A numeric field out of range.
    pub fn new(field: impl Into<String>, value: f64, allowed: impl Into<String>) -> Self {
        FieldError {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// A field whose value is text (a name, a class letter).
    pub fn text(
        field: impl Into<String>,
        value: impl Into<String>,
        allowed: impl Into<String>,
    ) -> Self {
        FieldError {
            field: field.into(),
            value: value.into(),
            allowed: allowed.into(),
        }
    }

    /// The same error with its field placed under a parent (`road.speed_m_s`).
    pub fn within(mut self, parent: &str) -> Self {
        self.field = format!("{parent}.{}", self.field);
        self
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "field `{}` = {} is not allowed: must be {}",
            self.field, self.value, self.allowed
        )
    }
}

impl std::error::Error for FieldError {}

/// Checks that `v` is finite and > 0.
pub fn positive(field: &str, v: f64) -> Result<f64, FieldError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(FieldError::new(field, v, "finite and > 0"))
    }
}

/// Checks that `v` is finite and >= 0.
pub fn non_negative(field: &str, v: f64) -> Result<f64, FieldError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(FieldError::new(field, v, "finite and >= 0"))
    }
}

/// Checks that `v` is finite.
pub fn finite(field: &str, v: f64) -> Result<f64, FieldError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(FieldError::new(field, v, "finite"))
    }
}

/// Checks that `v` is finite and inside `\[lo, hi\]`.
pub fn in_range(field: &str, v: f64, lo: f64, hi: f64) -> Result<f64, FieldError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(FieldError::new(
            field,
            v,
            format!("finite and in [{lo}, {hi}]"),
        ))
    }
}
