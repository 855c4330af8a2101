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
            value: show_number(value),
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

/// A number as a user reads it in an error: `1e-300` or `2.5e12` rather than
/// hundreds of digits, plain decimals (`0.8`, `-5000`) in between.
pub fn show_number(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && a.is_finite() && !(1e-4..1e6).contains(&a) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extreme_numbers_are_shown_in_scientific_notation() {
        assert_eq!(show_number(1e-300), "1e-300");
        assert_eq!(show_number(-2.5e12), "-2.5e12");
        assert_eq!(show_number(0.8), "0.8");
        assert_eq!(show_number(-5000.0), "-5000");
        assert_eq!(show_number(0.0), "0");
        assert_eq!(show_number(f64::NAN), "NaN");
        assert_eq!(show_number(f64::INFINITY), "inf");
        let e = FieldError::new("theta_w_kg_m2", 1e-300, "finite and in [1e-5, 1e5]");
        assert_eq!(
            e.to_string(),
            "field `theta_w_kg_m2` = 1e-300 is not allowed: must be finite and in [1e-5, 1e5]"
        );
    }
}
