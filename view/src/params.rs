//! A running plant's tunable parameters as `qrm get` and `qrm set` show
//! them: a table, a line per change, or JSON.

use qrm_bridge::tuning::with_unit;
use qrm_plant::error::show_number;
use qrm_protocol::params::{param_status, ParamResponse};
use serde_json::json;

/// A value as the table shows it: `-` for none, `> 0`, `off`, or the number.
pub fn show(v: f64) -> String {
    if v.is_nan() {
        "-".into()
    } else if v == f64::MIN_POSITIVE {
        // The least of a value that must be above 0.
        "> 0".into()
    } else if v.is_infinite() {
        "off".into()
    } else {
        show_number(v)
    }
}

/// An answer as one JSON object.
pub fn as_json(r: &ParamResponse) -> serde_json::Value {
    let num = |v: f64| if v.is_finite() { json!(v) } else { json!(null) };
    json!({
        "name": r.name(),
        "status": param_status::name(r.status),
        "value": num(r.value),
        "previous": num(r.previous),
        "unit": r.unit(),
        "min": num(r.min),
        "max": num(r.max),
        "step": r.step,
        "tighter_only": r.tighter_only == 1,
        "changes": r.changes,
        "reason": r.reason(),
    })
}

/// The header line of [`parameter_row`]s.
pub fn parameter_header() -> String {
    format!(
        "{:<32} {:>14} {:<10} {:>12} {:>12}  note",
        "name", "value", "unit", "min", "max"
    )
}

/// One parameter of `qrm get` (named `name`), or why it was refused.
pub fn parameter_row(name: &str, r: &ParamResponse) -> String {
    if !r.ok() {
        return format!("{name:<32} {:>14}  {}", "-", r.reason());
    }
    let note = if r.value.is_nan() {
        r.reason()
    } else if r.tighter_only == 1 {
        "safety limit: tighter only (--allow-looser)"
    } else {
        ""
    };
    format!(
        "{name:<32} {:>14} {:<10} {:>12} {:>12}  {note}",
        show(r.value),
        r.unit(),
        show(r.min),
        show(r.max)
    )
}

/// An accepted change: the value, what it was, the step it acts from.
pub fn accepted(r: &ParamResponse) -> String {
    format!(
        "{} = {}{} (was {}) from step {}",
        r.name(),
        show(r.value),
        with_unit(r.unit()),
        show(r.previous),
        r.step
    )
}
