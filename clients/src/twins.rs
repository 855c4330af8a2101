//! The wire's payloads as their twins write them out, checked against the Rust
//! `#[repr(C)]` layout and against the plant's table of columns
//! (`qrm_plant::columns`): the contract (`docs/protocol.md`), the Python
//! ctypes twin (whose NumPy dtype is made from it), the Python native
//! module's getters and the C header. The clients crate is the lowest that
//! knows both the wire and the plant.

use std::mem::{offset_of, size_of};

use qrm_plant::columns::{Column, INPUTS, SAMPLE};
use qrm_protocol::wire::{DamperCommand, RoadCommand, SensorSample};

/// One field of the wire's sample: name, offset \[bytes\], type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Field {
    name: &'static str,
    offset: usize,
    ty: &'static str,
}

macro_rules! layout {
    ($payload:ident; $($field:ident: $ty:ident),* $(,)?) => {{
        let s = $payload::default();
        vec![$(Field {
            name: stringify!($field),
            offset: offset_of!($payload, $field),
            // The type named is the field's, or this does not compile.
            ty: { let _: $ty = s.$field; stringify!($ty) },
        }),*]
    }};
}

/// Every field of [`SensorSample`] in memory order; the test below proves
/// the list whole (no gap, no field left out).
fn sensor_sample() -> Vec<Field> {
    layout!(
        SensorSample;
        version: u32,
        flags: u32,
        step: u64,
        sim_time_ns: u64,
        publish_time_ns: u64,
        dt_ns: u64,
        z_m: f64,
        beta_rad: f64,
        phi_rad: f64,
        z_dot_m_s: f64,
        beta_dot_rad_s: f64,
        phi_dot_rad_s: f64,
        delta_m: f64,
        z_ddot_m_s2: f64,
        fz_n: f64,
        fx_n: f64,
        u_m: f64,
        u_dot_m_s: f64,
        t_a_nm: f64,
        road_seq: u64,
        damper_seq: u64,
        overruns: u64,
        road_owner_lo: u64,
        road_owner_hi: u64,
        damper_owner_lo: u64,
        damper_owner_hi: u64,
        road_owner_pid: u32,
        damper_owner_pid: u32,
    )
}

/// The commands' fields in memory order, with their payload's size and its
/// heading in docs/protocol.md and class in the Python twin.
fn commands() -> [(Vec<Field>, usize, &'static str, &'static str); 2] {
    [
        (
            layout!(
                RoadCommand;
                version: u32,
                flags: u32,
                seq: u64,
                answers_step: u64,
                sim_time_ns: u64,
                sent_time_ns: u64,
                u_m: f64,
                u_dot_m_s: f64,
            ),
            size_of::<RoadCommand>(),
            "### `qrm::RoadCommandV2`",
            "class RoadCommandV2(",
        ),
        (
            layout!(
                DamperCommand;
                version: u32,
                flags: u32,
                seq: u64,
                answers_step: u64,
                sent_time_ns: u64,
                t_a_nm: f64,
            ),
            size_of::<DamperCommand>(),
            "### `qrm::DamperCommandV2`",
            "class DamperCommandV2(",
        ),
    ]
}

fn bytes(ty: &str) -> usize {
    if ty == "u32" {
        4
    } else {
        8
    }
}

/// `(name, type)` of every field, in order.
fn names_and_types(fields: &[Field]) -> Vec<(String, String)> {
    fields
        .iter()
        .map(|f| (f.name.to_string(), f.ty.to_string()))
        .collect()
}

/// The table's column for a field of the sample, if it is one.
fn column(name: &str) -> Option<&'static Column> {
    SAMPLE.iter().chain(&INPUTS).find(|c| c.name == name)
}

/// The text between the first `open` after `start` and the next `close`.
fn block<'a>(text: &'a str, start: &str, open: &str, close: &str) -> &'a str {
    let at = text.find(start).unwrap_or_else(|| panic!("no `{start}`")) + start.len();
    let from = at + text[at..].find(open).unwrap() + open.len();
    &text[from..from + text[from..].find(close).unwrap()]
}

/// No gap, no overlap, nothing left out.
fn assert_whole(fields: &[Field], size: usize) {
    let mut next = 0;
    for f in fields {
        assert_eq!(f.offset, next, "{} leaves a gap or overlaps", f.name);
        next += bytes(f.ty);
    }
    assert_eq!(next, size);
}

#[test]
fn the_layout_lists_are_the_whole_payloads() {
    assert_whole(&sensor_sample(), size_of::<SensorSample>());
    for (fields, size, ..) in commands() {
        assert_whole(&fields, size);
    }
}

#[test]
fn the_commands_carry_the_tables_inputs_as_f64() {
    let [road, damper] = commands();
    let f64s = |fields: &[Field]| -> Vec<(&str, &str)> {
        fields
            .iter()
            .filter(|f| f.ty == "f64")
            .map(|f| (f.name, f.ty))
            .collect()
    };
    assert_eq!(
        f64s(&road.0),
        [(INPUTS[0].name, "f64"), (INPUTS[1].name, "f64")]
    );
    assert_eq!(f64s(&damper.0), [(INPUTS[2].name, "f64")]);
}

#[test]
fn the_sample_carries_the_tables_columns_in_order_as_f64() {
    let fields = sensor_sample();
    let from = fields
        .iter()
        .position(|f| f.name == SAMPLE[0].name)
        .unwrap();
    let carried = &fields[from..from + SAMPLE.len()];
    for (f, c) in carried.iter().zip(&SAMPLE) {
        assert_eq!((f.name, f.ty), (c.name, "f64"));
    }
}

/// The payload's table under `heading` in docs/protocol.md, checked against `fields`.
fn assert_doc_table(heading: &str, fields: &[Field]) {
    let doc = include_str!("../../docs/protocol.md");
    let table = block(doc, heading, "|---|", "\n\n");
    let rows: Vec<Vec<&str>> = table
        .lines()
        .filter(|l| l.starts_with('|'))
        .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
        .collect();
    assert_eq!(rows.len(), fields.len(), "{table}");
    for (row, f) in rows.iter().zip(fields) {
        let offset: usize = row[0].parse().unwrap();
        assert_eq!(
            (offset, row[1], row[2]),
            (f.offset, f.name, f.ty),
            "{row:?}"
        );
        if let Some(c) = column(f.name) {
            // The doc writes the square as a superscript.
            assert_eq!(row[3].replace('²', "^2"), c.unit, "{}", f.name);
        }
    }
}

#[test]
fn the_protocol_doc_tables_the_payloads_as_they_are() {
    assert_doc_table("### `qrm::SensorSampleV2`", &sensor_sample());
    for (fields, _, heading, _) in commands() {
        assert_doc_table(heading, &fields);
    }
}

/// `(name, type)` of the `_fields_` of the Python twin's `class`.
fn python_twin(class: &str) -> Vec<(String, String)> {
    let wire = include_str!("../python/python/qrm_client/_wire.py");
    let list = block(wire, class, "_fields_ = [", "\n    ]");
    let ctype = |t: &str| match t {
        "c_uint32" => "u32",
        "c_uint64" => "u64",
        "c_double" => "f64",
        other => panic!("ctypes.{other} is no wire type"),
    };
    list.split("(\"")
        .skip(1)
        .map(|item| {
            let (name, rest) = item.split_once("\", ctypes.").unwrap();
            let ty = rest.split(')').next().unwrap();
            (name.to_string(), ctype(ty).to_string())
        })
        .collect()
}

#[test]
fn the_python_ctypes_twins_have_the_payloads_fields() {
    assert_eq!(
        python_twin("class SensorSampleV2("),
        names_and_types(&sensor_sample())
    );
    for (fields, _, _, class) in commands() {
        assert_eq!(python_twin(class), names_and_types(&fields), "{class}");
    }
}

#[test]
fn the_python_native_sample_has_a_getter_for_every_field() {
    let native = include_str!("../python/src/lib.rs");
    let list = block(native, "sample_methods! {", "", "\n}");
    let getters: Vec<(String, String)> = list
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| {
            let (name, ty) = s.split_once(':').unwrap();
            (name.trim().to_string(), ty.trim().to_string())
        })
        .collect();
    assert_eq!(getters, names_and_types(&sensor_sample()));
}

#[test]
fn the_c_header_declares_the_samples_fields() {
    let header = include_str!("../c/include/qrm_client.h");
    let body = block(header, "typedef struct qrm_sensor_sample_v2", "{", "}");
    let mut declared = Vec::new();
    for decl in body.split(';').map(str::trim).filter(|d| !d.is_empty()) {
        let (ty, names) = decl.split_once(' ').unwrap();
        let ty = match ty {
            "uint32_t" => "u32",
            "uint64_t" => "u64",
            "double" => "f64",
            other => panic!("{other} is no wire type"),
        };
        for name in names.split(',') {
            declared.push((name.trim().to_string(), ty.to_string()));
        }
    }
    assert_eq!(declared, names_and_types(&sensor_sample()));
}
