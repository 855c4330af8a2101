//! Recorded plate traces: CSV `t_s,u_m\[,u_dot_m_s\]`, linearly interpolated.
//!
//! A header line is allowed (its first field must not parse as a number);
//! `#` starts a comment line; blank lines are skipped. Time must strictly
//! increase. Before the first row the plate holds the first value, after the
//! last row the last value, both with `u_dot = 0`. Without a `u_dot` column
//! the velocity is the slope of the segment.

use std::path::{Path, PathBuf};

use super::sample::RoadSample;
use crate::columns::{INPUTS, TIME};
use crate::error::show_number as show;

/// Largest |u_m| a drive file may hold \[m\].
pub const MAX_ABS_U_M: f64 = 1.0;
/// Largest |u_dot_m_s| a drive file may hold \[m/s\].
pub const MAX_ABS_U_DOT_M_S: f64 = 100.0;

#[derive(Debug, Clone, PartialEq)]
pub struct DriveTrace {
    t_s: Vec<f64>,
    u_m: Vec<f64>,
    u_dot_m_s: Option<Vec<f64>>,
}

/// Why a drive file was refused. Line numbers count from 1.
#[derive(Debug, thiserror::Error)]
pub enum DriveFileError {
    /// The file could not be read.
    #[error("DriveFileError::Io: {}: {source}", path.display())]
    Io {
        /// The drive file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A field is not a number.
    #[error("DriveFileError::NotANumber: line {line}, column {column} (`{name}`): `{text}` is not a number")]
    NotANumber {
        /// Line number.
        line: usize,
        /// Column number (1-based).
        column: usize,
        /// Column name.
        name: &'static str,
        /// The text found.
        text: String,
    },
    /// A value is NaN or infinite.
    #[error(
        "DriveFileError::NonFinite: line {line}, column {column} (`{name}`): {value} is not finite"
    )]
    NonFinite {
        /// Line number.
        line: usize,
        /// Column number (1-based).
        column: usize,
        /// Column name.
        name: &'static str,
        /// The value.
        value: f64,
    },
    /// A value is outside what a rig plate can do.
    #[error("DriveFileError::OutOfRange: line {line}, column {column} (`{name}`): {} is not allowed: must be in [-{limit}, {limit}]", show(*.value))]
    OutOfRange {
        /// Line number.
        line: usize,
        /// Column number (1-based).
        column: usize,
        /// Column name.
        name: &'static str,
        /// The value.
        value: f64,
        /// The bound on |value|.
        limit: f64,
    },
    /// Time does not strictly increase.
    #[error("DriveFileError::NonMonotonicTime: line {line}: t_s = {t_s} does not exceed the previous row's {previous_t_s}")]
    NonMonotonicTime {
        /// Line number.
        line: usize,
        /// This row's time.
        t_s: f64,
        /// The previous row's time.
        previous_t_s: f64,
    },
    /// A row has the wrong number of fields, or differs from the first row.
    #[error("DriveFileError::Columns: line {line}: {found} fields, expected {expected}")]
    Columns {
        /// Line number.
        line: usize,
        /// Fields found.
        found: usize,
        /// `2 or 3` for the first row; the first row's count after.
        expected: String,
    },
    /// Fewer than two rows of data.
    #[error("DriveFileError::TooShort: {rows} data rows; at least 2 are needed")]
    TooShort {
        /// Data rows found.
        rows: usize,
    },
}

/// The columns' names: the time and the plate's, as the trajectory names them.
const NAMES: [&str; 3] = [TIME.name, INPUTS[0].name, INPUTS[1].name];

impl DriveTrace {
    /// Reads a drive file.
    pub fn load(path: &Path) -> Result<DriveTrace, DriveFileError> {
        let text = crate::input_file::read_text(path, crate::input_file::MAX_DRIVE_FILE_BYTES)
            .map_err(|source| DriveFileError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        DriveTrace::parse(&text)
    }

    /// Parses drive-file text.
    pub fn parse(text: &str) -> Result<DriveTrace, DriveFileError> {
        let mut rows: Vec<[f64; 3]> = Vec::new();
        let mut width = None;
        for (idx, raw) in text.lines().enumerate() {
            let line = idx + 1;
            let trimmed = raw.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = trimmed.split(',').map(str::trim).collect();
            if rows.is_empty() && width.is_none() && is_header(fields[0]) {
                width = Some(fields.len());
                if !(2..=3).contains(&fields.len()) {
                    return Err(DriveFileError::Columns {
                        line,
                        found: fields.len(),
                        expected: "2 or 3 (t_s,u_m[,u_dot_m_s])".into(),
                    });
                }
                continue;
            }
            let expected = width.unwrap_or(fields.len());
            if fields.len() != expected || !(2..=3).contains(&fields.len()) {
                return Err(DriveFileError::Columns {
                    line,
                    found: fields.len(),
                    expected: if width.is_some() {
                        expected.to_string()
                    } else {
                        "2 or 3 (t_s,u_m[,u_dot_m_s])".into()
                    },
                });
            }
            width = Some(expected);
            let row = parse_row(line, &fields)?;
            if let Some(prev) = rows.last() {
                if row[0] <= prev[0] {
                    return Err(DriveFileError::NonMonotonicTime {
                        line,
                        t_s: row[0],
                        previous_t_s: prev[0],
                    });
                }
            }
            rows.push(row);
        }
        if rows.len() < 2 {
            return Err(DriveFileError::TooShort { rows: rows.len() });
        }
        let has_velocity = width == Some(3);
        Ok(DriveTrace {
            t_s: rows.iter().map(|r| r[0]).collect(),
            u_m: rows.iter().map(|r| r[1]).collect(),
            u_dot_m_s: has_velocity.then(|| rows.iter().map(|r| r[2]).collect()),
        })
    }

    /// Time of the last row \[s\].
    pub fn end_s(&self) -> f64 {
        self.t_s[self.t_s.len() - 1]
    }

    /// Time of the first row \[s\].
    pub fn start_s(&self) -> f64 {
        self.t_s[0]
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Always false: a trace has at least two rows.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// `u`, `u_dot` at time t.
    pub fn sample(&self, t_s: f64) -> RoadSample {
        let n = self.t_s.len();
        if t_s <= self.t_s[0] || t_s >= self.t_s[n - 1] {
            let i = if t_s <= self.t_s[0] { 0 } else { n - 1 };
            return RoadSample {
                u_m: self.u_m[i],
                u_dot_m_s: 0.0,
            };
        }
        // First row with t > t_s; 1 <= hi <= n-1 here.
        let hi = self.t_s.partition_point(|&t| t <= t_s);
        let lo = hi - 1;
        let span = self.t_s[hi] - self.t_s[lo];
        let w = (t_s - self.t_s[lo]) / span;
        let u = self.u_m[lo] + w * (self.u_m[hi] - self.u_m[lo]);
        let u_dot = match &self.u_dot_m_s {
            Some(v) => v[lo] + w * (v[hi] - v[lo]),
            None => (self.u_m[hi] - self.u_m[lo]) / span,
        };
        RoadSample {
            u_m: u,
            u_dot_m_s: u_dot,
        }
    }
}

/// A first field that is a name, not a number: the header line's.
fn is_header(first: &str) -> bool {
    first.parse::<f64>().is_err()
        && first.chars().any(|c| c.is_ascii_alphabetic())
        && !first.eq_ignore_ascii_case("nan")
        && !first.to_ascii_lowercase().contains("inf")
}

/// One data row's 2 or 3 fields as numbers, each finite and in range
/// (a missing `u_dot` is 0).
fn parse_row(line: usize, fields: &[&str]) -> Result<[f64; 3], DriveFileError> {
    let mut row = [0.0; 3];
    for (c, f) in fields.iter().enumerate() {
        let v: f64 = f.parse().map_err(|_| DriveFileError::NotANumber {
            line,
            column: c + 1,
            name: NAMES[c],
            text: f.to_string(),
        })?;
        if !v.is_finite() {
            return Err(DriveFileError::NonFinite {
                line,
                column: c + 1,
                name: NAMES[c],
                value: v,
            });
        }
        // Time is bounded by the run; a plate by physics: metres of
        // stroke and 100 m/s are far beyond any hydro-pulse rig.
        let limit = [f64::MAX, MAX_ABS_U_M, MAX_ABS_U_DOT_M_S][c];
        if v.abs() > limit {
            return Err(DriveFileError::OutOfRange {
                line,
                column: c + 1,
                name: NAMES[c],
                value: v,
                limit,
            });
        }
        row[c] = v;
    }
    Ok(row)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_and_holds_the_ends() {
        let d = DriveTrace::parse("t_s,u_m\n0,0\n1,0.1\n2,0.1\n").unwrap();
        let s = d.sample(0.5);
        assert!((s.u_m - 0.05).abs() < 1e-15);
        assert!((s.u_dot_m_s - 0.1).abs() < 1e-15);
        assert_eq!(d.sample(-1.0).u_m, 0.0);
        assert_eq!(
            d.sample(5.0),
            RoadSample {
                u_m: 0.1,
                u_dot_m_s: 0.0
            }
        );
        assert_eq!(d.sample(1.5).u_dot_m_s, 0.0);
    }

    #[test]
    fn velocity_column_is_interpolated() {
        let d = DriveTrace::parse("# rig trace\n0,0,0\n1,0.1,0.2\n").unwrap();
        assert!((d.sample(0.25).u_dot_m_s - 0.05).abs() < 1e-15);
    }

    #[test]
    fn errors_name_the_line() {
        let cases = [
            ("t_s,u_m\n0,0\n1,x\n", "line 3, column 2"),
            ("0,0\n1,NaN\n", "line 2"),
            ("0,0\n1,inf\n", "not finite"),
            (
                "0,0\n1,1e300\n",
                "line 2, column 2 (`u_m`): 1e300 is not allowed: must be in [-1, 1]",
            ),
            (
                "0,0,0\n1,0,-150\n",
                "(`u_dot_m_s`): -150 is not allowed: must be in [-100, 100]",
            ),
            ("0,0\n1,0.1\n1,0.2\n", "line 3: t_s = 1"),
            ("0,0\n0.5,0,0\n", "line 2: 3 fields, expected 2"),
            ("0\n", "line 1: 1 fields"),
            ("t_s,u_m\n0,0\n", "TooShort"),
            ("", "TooShort"),
        ];
        for (text, needle) in cases {
            let e = DriveTrace::parse(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text:?}: {e}");
        }
    }
}
