//! Which FMU variable gets which sample field, which output is the torque,
//! and which parameters are set: the map file checked against the FMU's
//! description, every name refused with the list of what the FMU has.

use crate::description::{Causality, ModelDescription, Variable};

use super::fields::{self, SampleField};
use super::map::{MapFile, DEFAULT_OUTPUT};

/// One FMU input and what feeds it: `value = gain * field`.
#[derive(Debug, Clone, Copy)]
pub struct Feed {
    /// The FMU input's value reference.
    pub value_reference: u32,
    /// The sample field.
    pub field: &'static SampleField,
    /// sign * scale.
    pub gain: f64,
}

/// An FMU wired to the samples.
#[derive(Debug, Clone)]
pub struct Binding {
    /// The inputs set before every step.
    pub feeds: Vec<Feed>,
    /// The output read after it.
    pub output_reference: u32,
    /// torque = output_gain * output.
    pub output_gain: f64,
    /// (value reference, value) set before initialization.
    pub parameters: Vec<(u32, f64)>,
    /// FMU inputs nothing feeds: they keep their start values.
    pub unfed: Vec<String>,
}

/// Why a map does not fit the FMU.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// No variable of that name with the causality the map gives it.
    #[error(
        "MapError::Unknown: the FMU has no {causality} named {name}; its {causality}s: {have}"
    )]
    Unknown {
        /// The name in the map.
        name: String,
        /// The role it is given: `input`, `output` or `parameter`.
        causality: &'static str,
        /// What the FMU has of that causality.
        have: String,
    },
    /// A variable of another causality.
    #[error(
        "MapError::Causality: {name} is the FMU's {actual}, not an {wanted}; its {wanted}s: {have}"
    )]
    Causality {
        /// The variable.
        name: String,
        /// Its causality.
        actual: &'static str,
        /// The one the map needs.
        wanted: &'static str,
        /// What the FMU has of that causality.
        have: String,
    },
    /// A variable that is not a real (`Real` / `Float64`).
    #[error("MapError::NotReal: {name} is an FMU {type_name}; this host sets and reads Real / Float64 only")]
    NotReal {
        /// The variable.
        name: String,
        /// Its type.
        type_name: String,
    },
    /// An FMI 3 array variable.
    #[error("MapError::Array: {name} is an array; this host sets and reads scalars only")]
    Array {
        /// The variable.
        name: String,
    },
    /// A sample field that does not exist.
    #[error("MapError::UnknownField: input {input}: no sample field {field}; the fields: {have}")]
    UnknownField {
        /// The FMU input.
        input: String,
        /// The name given.
        field: String,
        /// Every field.
        have: String,
    },
    /// A scale, sign or parameter value that cannot be used.
    #[error("MapError::Value: {what} = {value}: {expected}")]
    Value {
        /// Where, e.g. `inputs.v_body.scale`.
        what: String,
        /// The value given.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
}

fn gain(what: String, scale: f64, sign: i8) -> Result<f64, MapError> {
    if !scale.is_finite() || scale == 0.0 {
        return Err(MapError::Value {
            what: what + ".scale",
            value: scale,
            expected: "a finite, non-zero number",
        });
    }
    if sign != 1 && sign != -1 {
        return Err(MapError::Value {
            what: what + ".sign",
            value: f64::from(sign),
            expected: "1 or -1",
        });
    }
    Ok(f64::from(sign) * scale)
}

/// The real variable `name` of `causality`, or why not.
pub(super) fn real<'d>(
    d: &'d ModelDescription,
    name: &str,
    causality: Causality,
) -> Result<&'d Variable, MapError> {
    let wanted = causality.as_str();
    let v = d.variable(name).ok_or_else(|| MapError::Unknown {
        name: name.to_string(),
        causality: wanted,
        have: d.list(causality),
    })?;
    if v.causality != causality {
        return Err(MapError::Causality {
            name: name.to_string(),
            actual: v.causality.as_str(),
            wanted,
            have: d.list(causality),
        });
    }
    if !v.is_real() {
        return Err(MapError::NotReal {
            name: name.to_string(),
            type_name: v.type_name.clone(),
        });
    }
    if v.is_array {
        return Err(MapError::Array {
            name: name.to_string(),
        });
    }
    Ok(v)
}

impl Binding {
    /// Checks `map` against the FMU: every FMU input named like a sample
    /// field gets it unless the map says otherwise, the output is
    /// `t_a_nm` unless the map names another.
    pub fn resolve(d: &ModelDescription, map: &MapFile) -> Result<Binding, MapError> {
        let mut feeds = Vec::new();
        for (name, m) in &map.inputs {
            let v = real(d, name, Causality::Input)?;
            let field = fields::field(&m.field).ok_or_else(|| MapError::UnknownField {
                input: name.clone(),
                field: m.field.clone(),
                have: fields::names(),
            })?;
            feeds.push(Feed {
                value_reference: v.value_reference,
                field,
                gain: gain(format!("inputs.{name}"), m.scale, m.sign)?,
            });
        }
        let mut unfed = Vec::new();
        for v in d
            .variables
            .iter()
            .filter(|v| v.causality == Causality::Input)
        {
            if map.inputs.contains_key(&v.name) {
                continue;
            }
            match fields::field(&v.name) {
                Some(field) => feeds.push(Feed {
                    value_reference: real(d, &v.name, Causality::Input)?.value_reference,
                    field,
                    gain: 1.0,
                }),
                None => unfed.push(v.name.clone()),
            }
        }
        let (out_name, out_gain) = match &map.output {
            Some(o) => (o.name.as_str(), gain("output".into(), o.scale, o.sign)?),
            None => (DEFAULT_OUTPUT, 1.0),
        };
        let output = real(d, out_name, Causality::Output)?;
        let mut parameters = Vec::new();
        for (name, &value) in &map.parameters {
            let v = real(d, name, Causality::Parameter)?;
            if !value.is_finite() {
                return Err(MapError::Value {
                    what: format!("parameters.{name}"),
                    value,
                    expected: "a finite number",
                });
            }
            parameters.push((v.value_reference, value));
        }
        Ok(Binding {
            feeds,
            output_reference: output.value_reference,
            output_gain: out_gain,
            parameters,
            unfed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FMU: &str = r#"<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="t">
  <CoSimulation modelIdentifier="m"/>
  <ModelVariables>
    <Float64 name="z_dot_m_s" valueReference="0" causality="input" start="0"/>
    <Float64 name="beta_rad" valueReference="1" causality="input" start="0"/>
    <Float64 name="angle_deg" valueReference="7" causality="input" start="0"/>
    <Float64 name="t_a_nm" valueReference="2" causality="output"/>
    <Float64 name="torque_kn_m" valueReference="8" causality="output"/>
    <Float64 name="c_sky_n_s_m" valueReference="3" causality="parameter" variability="fixed" start="2000"/>
    <Int32 name="fault" valueReference="6" causality="parameter" variability="fixed" start="0"/>
    <Int32 name="z_m" valueReference="9" causality="input" start="0"/>
  </ModelVariables>
</fmiModelDescription>"#;

    fn d(xml: &str) -> ModelDescription {
        ModelDescription::parse(xml).unwrap()
    }

    #[test]
    fn inputs_named_like_fields_are_fed_by_default() {
        let xml = FMU.replace(
            r#"<Int32 name="z_m" valueReference="9" causality="input" start="0"/>"#,
            "",
        );
        let b = Binding::resolve(&d(&xml), &MapFile::default()).unwrap();
        let fed: Vec<(u32, &str, f64)> = b
            .feeds
            .iter()
            .map(|f| (f.value_reference, f.field.name, f.gain))
            .collect();
        assert_eq!(fed, [(0, "z_dot_m_s", 1.0), (1, "beta_rad", 1.0)]);
        assert_eq!((b.output_reference, b.output_gain), (2, 1.0));
        assert_eq!(b.unfed, ["angle_deg"]);
        assert!(b.parameters.is_empty());
    }

    #[test]
    fn a_map_scales_signs_and_sets_parameters() {
        let xml = FMU.replace(
            r#"<Int32 name="z_m" valueReference="9" causality="input" start="0"/>"#,
            "",
        );
        let map: MapFile = toml::from_str(
            r#"
            [parameters]
            c_sky_n_s_m = 1500.0
            [inputs.angle_deg]
            field = "beta_rad"
            scale = 57.29577951308232
            [output]
            name = "torque_kn_m"
            scale = 1000.0
            sign = -1
            "#,
        )
        .unwrap();
        let b = Binding::resolve(&d(&xml), &map).unwrap();
        assert_eq!(b.feeds[0].value_reference, 7);
        assert_eq!(b.feeds[0].gain, 57.29577951308232);
        assert_eq!((b.output_reference, b.output_gain), (8, -1000.0));
        assert_eq!(b.parameters, [(3, 1500.0)]);
        assert!(b.unfed.is_empty());
    }

    #[test]
    fn bad_maps_are_refused_with_what_the_fmu_has() {
        let cases = [
            ("", "NotReal: z_m is an FMU Int32"),
            ("[inputs.speed]\nfield = \"z_m\"\n", "no input named speed; its inputs: z_dot_m_s (input Float64, start 0)"),
            ("[inputs.angle_deg]\nfield = \"theta\"\n", "no sample field theta; the fields: t_s, z_m"),
            ("[inputs.t_a_nm]\nfield = \"z_m\"\n", "t_a_nm is the FMU's output, not an input"),
            ("[inputs.angle_deg]\nfield = \"z_m\"\nsign = 2\n", "inputs.angle_deg.sign = 2: 1 or -1"),
            ("[inputs.angle_deg]\nfield = \"z_m\"\nscale = 0.0\n", "scale = 0: a finite"),
            ("[output]\nname = \"torque\"\n", "no output named torque; its outputs: t_a_nm (output Float64), torque_kn_m"),
            ("[parameters]\nc_sky = 1.0\n", "no parameter named c_sky; its parameters: c_sky_n_s_m (parameter Float64, start 2000), fault (parameter Int32)"),
            ("[parameters]\nfault = 1.0\n", "fault is an FMU Int32"),
            ("[parameters]\nc_sky_n_s_m = nan\n", "parameters.c_sky_n_s_m = NaN: a finite number"),
        ];
        for (map, words) in cases {
            // The Int32 input z_m, fed by name, is refused first: only the
            // first case keeps it.
            let xml = if map.is_empty() {
                FMU.to_string()
            } else {
                FMU.replace(
                    r#"<Int32 name="z_m" valueReference="9" causality="input" start="0"/>"#,
                    "",
                )
            };
            let m: MapFile = toml::from_str(map).unwrap();
            let e = Binding::resolve(&d(&xml), &m).unwrap_err().to_string();
            assert!(e.contains(words), "{map}: {e}");
        }
    }
}
