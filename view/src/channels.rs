//! The channels of the Foxglove live view and of the MCAP export: one
//! topic per group of fields, JSON messages with a JSON schema each, so a
//! panel plots any field by name. Numbers are written in their shortest
//! round-trip form (ryu, as `trajectory.csv`): parsed back they are the
//! plant's bits.

use qrm_bridge::flight_log::{record_bits, LogRecord};
use qrm_protocol::wire::{sensor_flags, HistogramSummary, SensorSample, HISTOGRAM_NAMES};
use serde_json::{json, Map, Value};

/// One step's values, from a live sample or a recorded one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub step: u64,
    pub t_ns: u64,
    /// z, beta, phi, z_dot, beta_dot, phi_dot, delta.
    pub state: [f64; 7],
    pub z_ddot_m_s2: f64,
    pub fz_n: f64,
    pub fx_n: f64,
    pub u_m: f64,
    pub u_dot_m_s: f64,
    pub t_a_nm: f64,
    pub flags: u32,
}

impl Row {
    /// A sample as published.
    pub fn of_sample(s: &SensorSample) -> Row {
        Row {
            step: s.step,
            t_ns: s.sim_time_ns,
            state: [
                s.z_m,
                s.beta_rad,
                s.phi_rad,
                s.z_dot_m_s,
                s.beta_dot_rad_s,
                s.phi_dot_rad_s,
                s.delta_m,
            ],
            z_ddot_m_s2: s.z_ddot_m_s2,
            fz_n: s.fz_n,
            fx_n: s.fx_n,
            u_m: s.u_m,
            u_dot_m_s: s.u_dot_m_s,
            t_a_nm: s.t_a_nm,
            flags: s.flags,
        }
    }

    /// A step of the flight log (the row of `trajectory.csv`).
    pub fn of_record(r: &LogRecord) -> Row {
        let [u_m, u_dot_m_s, t_a_nm] = r.inputs;
        Row {
            step: r.step,
            t_ns: r.t_ns,
            state: r.state,
            z_ddot_m_s2: r.outputs[2],
            fz_n: r.outputs[0],
            fx_n: r.outputs[1],
            u_m,
            u_dot_m_s,
            t_a_nm,
            // The record's own contact and slip bits, the sample's other flags.
            flags: (r.flags & !(sensor_flags::CONTACT | sensor_flags::SLIP))
                | (u32::from(r.bits & record_bits::CONTACT != 0) * sensor_flags::CONTACT)
                | (u32::from(r.bits & record_bits::SLIP != 0) * sensor_flags::SLIP),
        }
    }
}

/// A topic, its schema's name and the fields its messages carry.
pub struct Topic {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub fields: &'static [(&'static str, &'static str, &'static str)],
}

const COMMON: [(&str, &str, &str); 2] = [
    ("step", "integer", "step index k (>= 0)"),
    ("t_s", "number", "sim time k dt [s]"),
];

/// The per-step topics, in the order they are advertised.
pub const STEP_TOPICS: [Topic; 4] = [
    Topic {
        topic: "/qrm/state",
        schema_name: "qrm.State",
        fields: &[
            ("z_m", "number", "chassis displacement [m]"),
            ("beta_rad", "number", "trailing-arm angle [rad]"),
            ("phi_rad", "number", "wheel angle [rad]"),
            ("z_dot_m_s", "number", "chassis velocity [m/s]"),
            ("beta_dot_rad_s", "number", "arm angular velocity [rad/s]"),
            ("phi_dot_rad_s", "number", "wheel angular velocity [rad/s]"),
            ("delta_m", "number", "bristle deflection [m]"),
            ("z_ddot_m_s2", "number", "chassis acceleration [m/s2]"),
        ],
    },
    Topic {
        topic: "/qrm/inputs",
        schema_name: "qrm.Inputs",
        fields: &[
            ("u_m", "number", "plate displacement [m]"),
            ("u_dot_m_s", "number", "plate velocity [m/s]"),
            ("t_a_nm", "number", "active torque on the arm [N m]"),
        ],
    },
    Topic {
        topic: "/qrm/tire",
        schema_name: "qrm.Tire",
        fields: &[
            ("fz_n", "number", "vertical tire force [N]"),
            ("fx_n", "number", "longitudinal tire force [N]"),
        ],
    },
    Topic {
        topic: "/qrm/flags",
        schema_name: "qrm.Flags",
        fields: &[
            ("contact", "boolean", "the tire touches the plate"),
            (
                "slip",
                "boolean",
                "the bristle slides, or the tire is airborne",
            ),
            ("fallback", "boolean", "a command source is in fallback"),
            ("limit", "boolean", "a command was clamped or rejected"),
            ("overrun", "boolean", "an overrun since the previous sample"),
            ("estop", "boolean", "the e-stop tripped"),
            ("lockstep", "boolean", "the plant runs in lockstep"),
            (
                "tuned",
                "boolean",
                "a live-tuning change acts from this step",
            ),
            ("final", "boolean", "the last sample of the run"),
        ],
    },
];

/// The latency topic: the plant's `stats` snapshots (live), or the same
/// percentiles rebuilt from the records (export).
pub const LATENCY_TOPIC: &str = "/qrm/latency";

/// The JSON schema of a per-step topic.
pub fn schema(t: &Topic) -> Vec<u8> {
    let mut props = Map::new();
    for (name, ty, about) in COMMON.iter().chain(t.fields.iter()) {
        let mut field = json!({"type": ty, "description": about});
        if *ty == "integer" {
            // Every integer here is a count: the viewers then type it unsigned.
            field["minimum"] = json!(0);
        }
        props.insert(name.to_string(), field);
    }
    serde_json::to_vec(&json!({
        "title": t.schema_name,
        "type": "object",
        "properties": props,
    }))
    .unwrap_or_default()
}

/// The JSON schema of the latency topic.
pub fn latency_schema() -> Vec<u8> {
    let percentiles = json!({
        "count": {"type": "integer", "minimum": 0},
        "p50": {"type": "number"}, "p90": {"type": "number"}, "p99": {"type": "number"},
        "p99_9": {"type": "number"}, "max": {"type": "number"}
    });
    let mut props = Map::new();
    for (k, about) in [
        ("step", "steps taken"),
        ("t_s", "sim time [s]"),
        ("rate_hz", "steps per wall second"),
        ("overruns", "overruns so far"),
        ("skipped", "deadlines skipped so far"),
        ("faults", "command faults so far"),
    ] {
        props.insert(k.into(), json!({"type": "number", "description": about}));
    }
    for name in HISTOGRAM_NAMES {
        // Spelled out per histogram: Foxglove's and Lichtblick's schema
        // parsers take a nested object only with its own `type` and
        // `properties` (no `allOf` or `$ref`).
        props.insert(
            name.to_string(),
            json!({
                "type": "object",
                "description": format!("{name}: percentiles in the histogram's unit (ns or steps)"),
                "properties": percentiles,
            }),
        );
    }
    serde_json::to_vec(&json!({"title": "qrm.Latency", "type": "object", "properties": props}))
        .unwrap_or_default()
}

fn base(r: &Row) -> Map<String, Value> {
    let mut m = Map::new();
    m.insert("step".into(), json!(r.step));
    m.insert("t_s".into(), json!(r.t_ns as f64 / 1e9));
    m
}

/// The messages of one row, in [`STEP_TOPICS`] order, as JSON bytes.
pub fn messages(r: &Row) -> [Vec<u8>; 4] {
    let mut state = base(r);
    for (n, v) in qrm_plant::state::STATE_COLUMNS.iter().zip(r.state) {
        state.insert(n.to_string(), json!(v));
    }
    state.insert("z_ddot_m_s2".into(), json!(r.z_ddot_m_s2));
    let mut inputs = base(r);
    inputs.insert("u_m".into(), json!(r.u_m));
    inputs.insert("u_dot_m_s".into(), json!(r.u_dot_m_s));
    inputs.insert("t_a_nm".into(), json!(r.t_a_nm));
    let mut tire = base(r);
    tire.insert("fz_n".into(), json!(r.fz_n));
    tire.insert("fx_n".into(), json!(r.fx_n));
    let mut flags = base(r);
    for (n, bit) in [
        ("contact", sensor_flags::CONTACT),
        ("slip", sensor_flags::SLIP),
        ("fallback", sensor_flags::FALLBACK),
        ("limit", sensor_flags::LIMIT),
        ("overrun", sensor_flags::OVERRUN),
        ("estop", sensor_flags::ESTOP),
        ("lockstep", sensor_flags::LOCKSTEP),
        ("tuned", sensor_flags::TUNED),
        ("final", sensor_flags::FINAL),
    ] {
        flags.insert(n.into(), json!(r.flags & bit != 0));
    }
    [state, inputs, tire, flags].map(|m| serde_json::to_vec(&Value::Object(m)).unwrap_or_default())
}

/// A latency message: the counters and, per histogram (in
/// [`HISTOGRAM_NAMES`] order), its percentiles.
pub fn latency_message(
    step: u64,
    t_ns: u64,
    counters: &[(&str, f64)],
    histograms: &[HistogramSummary],
) -> Vec<u8> {
    let mut m = Map::new();
    m.insert("step".into(), json!(step));
    m.insert("t_s".into(), json!(t_ns as f64 / 1e9));
    for (k, v) in counters {
        m.insert(k.to_string(), json!(v));
    }
    for (name, h) in HISTOGRAM_NAMES.iter().zip(histograms) {
        m.insert(
            name.to_string(),
            json!({"count": h.count, "p50": h.p50, "p90": h.p90, "p99": h.p99, "p99_9": h.p999, "max": h.max}),
        );
    }
    serde_json::to_vec(&Value::Object(m)).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rules of Foxglove's and Lichtblick's JSON-schema parser
    /// (`parseJsonSchema`): an object has `"type": "object"`, and every
    /// property a type it knows; a nested object follows the same rules.
    fn check_viewer_schema(schema: &Value, path: &str) {
        assert_eq!(schema["type"], "object", "{path}: not an object schema");
        let props = schema["properties"].as_object().expect("properties");
        assert!(!props.is_empty(), "{path}: no properties");
        for (name, field) in props {
            let at = format!("{path}.{name}");
            match field["type"].as_str() {
                Some("object") => check_viewer_schema(field, &at),
                Some("integer") => assert!(
                    field["minimum"].as_f64().is_some_and(|m| m >= 0.0),
                    "{at}: an integer without minimum 0 is int32 in the viewer"
                ),
                Some("number" | "boolean" | "string") => {}
                other => panic!("{at}: type {other:?} is not one the viewers parse"),
            }
        }
    }

    #[test]
    fn every_schema_is_one_the_viewers_parse() {
        for t in &STEP_TOPICS {
            let s: Value = serde_json::from_slice(&schema(t)).unwrap();
            check_viewer_schema(&s, t.topic);
        }
        let s: Value = serde_json::from_slice(&latency_schema()).unwrap();
        check_viewer_schema(&s, LATENCY_TOPIC);
        for name in HISTOGRAM_NAMES {
            assert_eq!(s["properties"][name]["properties"]["p99"]["type"], "number");
        }
    }
}
