//! A scenario's schedule of live-tuning changes: `[[tune]]` tables, each
//! with `at_s` and one or more tunable names (the rover file's own keys,
//! `c_s_nm_rad = 12000.0`; dotted names for the rest,
//! `limits.damper.torque_nm = 500.0`). Which names are tunable, and their
//! ranges, is the plant service's business (it checks them before the run);
//! this module only reads the tables.

use crate::error::FieldError;

/// One scheduled change.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneEntry {
    /// The first step the new value acts over.
    pub at_step: u64,
    /// `at_s` as written \[s\].
    pub at_s: f64,
    /// The tunable's name as written.
    pub name: String,
    /// The new value.
    pub value: f64,
    /// Which `[[tune]]` table (0-based), for error messages.
    pub table: usize,
    /// The table says `allow_looser = true`: a safety limit may become looser.
    pub allow_looser: bool,
}

/// Reads `[[tune]]` tables of a run of `steps` steps of `dt_ns`: sorted by
/// step; within one step, tables in file order and each table's keys in
/// name order (one change per parameter, so the order does not matter).
pub fn parse_schedule(
    tables: &[toml::Table],
    dt_ns: u64,
    steps: u64,
) -> Result<Vec<TuneEntry>, FieldError> {
    let mut out = Vec::new();
    for (i, t) in tables.iter().enumerate() {
        let field = |k: &str| format!("tune[{i}].{k}");
        let at_s = match t.get("at_s") {
            Some(v) => number(v).ok_or_else(|| {
                FieldError::text(field("at_s"), v.to_string(), "a number of seconds")
            })?,
            None => {
                return Err(FieldError::text(
                    field("at_s"),
                    "(missing)",
                    "the time the change acts from [s]",
                ))
            }
        };
        let run_s = steps as f64 * dt_ns as f64 / 1e9;
        let exact = at_s * 1e9 / dt_ns as f64;
        let at_step = exact.round();
        if !(at_s.is_finite() && at_s >= 0.0 && at_step < steps as f64) {
            return Err(FieldError::new(
                field("at_s"),
                at_s,
                format!("in [0, {run_s}) s (the run's length)"),
            ));
        }
        if (at_step - exact).abs() > 1e-6 * exact.max(1.0) {
            return Err(FieldError::new(
                field("at_s"),
                at_s,
                format!("a whole number of dt_s = {} s steps", dt_ns as f64 / 1e9),
            ));
        }
        let allow_looser = match t.get("allow_looser") {
            None => false,
            Some(toml::Value::Boolean(b)) => *b,
            Some(v) => {
                return Err(FieldError::text(
                    field("allow_looser"),
                    v.to_string(),
                    "true or false",
                ))
            }
        };
        let before = out.len();
        flatten(t, "", &mut |name, v| {
            if name == "at_s" || name == "allow_looser" {
                return Ok(());
            }
            let value = number(v).ok_or_else(|| {
                FieldError::text(field(name), v.to_string(), "a number (the new value)")
            })?;
            out.push(TuneEntry {
                at_step: at_step as u64,
                at_s,
                name: name.to_string(),
                value,
                table: i,
                allow_looser,
            });
            Ok(())
        })?;
        if out.len() == before {
            return Err(FieldError::text(
                format!("tune[{i}]"),
                "(no change)",
                "at_s and at least one tunable, e.g. c_s_nm_rad = 12000.0",
            ));
        }
    }
    out.sort_by_key(|e| e.at_step);
    Ok(out)
}

fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// Calls `f` with every leaf of `t`, nested tables joined with dots.
fn flatten(
    t: &toml::Table,
    prefix: &str,
    f: &mut dyn FnMut(&str, &toml::Value) -> Result<(), FieldError>,
) -> Result<(), FieldError> {
    for (k, v) in t {
        let name = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(inner) => flatten(inner, &name, f)?,
            other => f(&name, other)?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tables(text: &str) -> Vec<toml::Table> {
        #[derive(serde::Deserialize)]
        struct F {
            tune: Vec<toml::Table>,
        }
        toml::from_str::<F>(text).unwrap().tune
    }

    #[test]
    fn entries_are_steps_in_time_order_with_dotted_names() {
        let t = tables(
            "[[tune]]\nat_s = 2.0\nc_s_nm_rad = 12000.0\nlimits.damper.torque_nm = 500\n\
             [[tune]]\nat_s = 1.0\nmu = 0.8\n",
        );
        let s = parse_schedule(&t, 1_000_000, 5000).unwrap();
        let got: Vec<(u64, &str, f64)> = s
            .iter()
            .map(|e| (e.at_step, e.name.as_str(), e.value))
            .collect();
        assert_eq!(
            got,
            [
                (1000, "mu", 0.8),
                (2000, "c_s_nm_rad", 12000.0),
                (2000, "limits.damper.torque_nm", 500.0)
            ]
        );
    }

    #[test]
    fn bad_tables_are_named() {
        let err = |text: &str| {
            parse_schedule(&tables(text), 1_000_000, 5000)
                .unwrap_err()
                .to_string()
        };
        assert!(err("[[tune]]\nc_s_nm_rad = 1.0\n").contains("tune[0].at_s"));
        assert!(err("[[tune]]\nat_s = 9.0\nmu = 1.0\n").contains("[0, 5) s"));
        assert!(err("[[tune]]\nat_s = 1.0005\nmu = 1.0\n").contains("whole number"));
        assert!(err("[[tune]]\nat_s = 1.0\n").contains("at least one tunable"));
        assert!(err("[[tune]]\nat_s = 1.0\nmu = \"x\"\n").contains("tune[0].mu"));
    }
}
