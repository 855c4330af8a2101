//! `modelDescription.xml` of an FMI 2.0 or 3.0 FMU: what a co-simulation
//! master needs of it (the version, the names, the co-simulation interface,
//! the variables, the default experiment), read once at open.

use std::fmt;

use roxmltree::{Document, Node};

/// The FMI version of an FMU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiVersion {
    /// FMI 2.0.
    V2,
    /// FMI 3.0.
    V3,
}

impl FmiVersion {
    /// The prefix of the standard's C functions, `fmi2` or `fmi3`.
    pub fn prefix(self) -> &'static str {
        match self {
            FmiVersion::V2 => "fmi2",
            FmiVersion::V3 => "fmi3",
        }
    }

    /// The folder of the 64-bit Linux binary under `binaries/`.
    pub fn platform_folder(self) -> &'static str {
        match self {
            FmiVersion::V2 => "linux64",
            FmiVersion::V3 => "x86_64-linux",
        }
    }
}

impl fmt::Display for FmiVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FmiVersion::V2 => "FMI 2.0",
            FmiVersion::V3 => "FMI 3.0",
        })
    }
}

/// A variable's causality (the standard's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    /// `parameter`: set before initialization, fixed afterwards.
    Parameter,
    /// `calculatedParameter`.
    CalculatedParameter,
    /// `input`: set by the master every step.
    Input,
    /// `output`: read by the master every step.
    Output,
    /// `local`.
    Local,
    /// `independent`: the time.
    Independent,
    /// `structuralParameter` (FMI 3).
    StructuralParameter,
}

impl Causality {
    fn parse(s: &str) -> Option<Causality> {
        Some(match s {
            "parameter" => Causality::Parameter,
            "calculatedParameter" => Causality::CalculatedParameter,
            "input" => Causality::Input,
            "output" => Causality::Output,
            "local" => Causality::Local,
            "independent" => Causality::Independent,
            "structuralParameter" => Causality::StructuralParameter,
            _ => return None,
        })
    }

    /// The standard's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Causality::Parameter => "parameter",
            Causality::CalculatedParameter => "calculatedParameter",
            Causality::Input => "input",
            Causality::Output => "output",
            Causality::Local => "local",
            Causality::Independent => "independent",
            Causality::StructuralParameter => "structuralParameter",
        }
    }
}

/// A variable's variability (the standard's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    /// `constant`.
    Constant,
    /// `fixed`: set before initialization only.
    Fixed,
    /// `tunable`: may change at events.
    Tunable,
    /// `discrete`.
    Discrete,
    /// `continuous`.
    Continuous,
}

impl Variability {
    fn parse(s: &str) -> Option<Variability> {
        Some(match s {
            "constant" => Variability::Constant,
            "fixed" => Variability::Fixed,
            "tunable" => Variability::Tunable,
            "discrete" => Variability::Discrete,
            "continuous" => Variability::Continuous,
            _ => return None,
        })
    }

    /// The standard's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Variability::Constant => "constant",
            Variability::Fixed => "fixed",
            Variability::Tunable => "tunable",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// One model variable.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    /// Its name, unique in the FMU.
    pub name: String,
    /// The handle the C functions take.
    pub value_reference: u32,
    /// The XML element of its type: `Real`, `Integer`, ... (FMI 2) or
    /// `Float64`, `Int32`, ... (FMI 3).
    pub type_name: String,
    /// Its causality.
    pub causality: Causality,
    /// Its variability.
    pub variability: Variability,
    /// Its start value, when it is a real one and has one.
    pub start: Option<f64>,
    /// Its unit, when declared.
    pub unit: Option<String>,
    /// An FMI 3 array (it has `<Dimension>`s): this host sets scalars only.
    pub is_array: bool,
}

impl Variable {
    /// A 64-bit float: FMI 2's `Real` or FMI 3's `Float64`, the one type
    /// this host sets and gets.
    pub fn is_real(&self) -> bool {
        self.type_name == "Real" || self.type_name == "Float64"
    }
}

impl fmt::Display for Variable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ({} {}",
            self.name,
            self.causality.as_str(),
            self.type_name
        )?;
        if let Some(u) = &self.unit {
            write!(f, " [{u}]")?;
        }
        if let Some(s) = self.start {
            write!(f, ", start {s}")?;
        }
        f.write_str(")")
    }
}

/// The co-simulation interface the FMU declares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CoSimulation {
    /// The shared library's name without its suffix.
    pub model_identifier: String,
    /// It can save and restore its state.
    pub can_get_and_set_fmu_state: bool,
}

/// The experiment the FMU suggests; every field optional.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DefaultExperiment {
    /// \[s\]
    pub start_time_s: Option<f64>,
    /// \[s\]
    pub stop_time_s: Option<f64>,
    /// Relative tolerance.
    pub tolerance: Option<f64>,
    /// Communication step \[s\].
    pub step_size_s: Option<f64>,
}

/// What the master needs of `modelDescription.xml`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    /// 2.0 or 3.0.
    pub version: FmiVersion,
    /// `modelName`.
    pub model_name: String,
    /// FMI 2's `guid` or FMI 3's `instantiationToken`, handed back at instantiation.
    pub token: String,
    /// The co-simulation interface; `None` for a model-exchange-only FMU.
    pub co_simulation: Option<CoSimulation>,
    /// Every variable, in the file's order.
    pub variables: Vec<Variable>,
    /// `DefaultExperiment`.
    pub default_experiment: DefaultExperiment,
}

/// Why `modelDescription.xml` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum DescriptionError {
    /// Not well-formed XML.
    #[error("DescriptionError::Xml: modelDescription.xml is not XML: {0}")]
    Xml(#[from] roxmltree::Error),
    /// The root element is not `fmiModelDescription`.
    #[error("DescriptionError::NotFmi: the root element is <{0}>, not <fmiModelDescription>")]
    NotFmi(String),
    /// An FMI version other than 2.0 and 3.0.
    #[error("DescriptionError::Version: fmiVersion \"{0}\": this host reads FMI 2.0 and 3.0")]
    Version(String),
    /// A required attribute is absent.
    #[error("DescriptionError::Missing: <{element}> has no attribute {attribute}")]
    Missing {
        /// The element (and the variable's name when it is one).
        element: String,
        /// The attribute.
        attribute: &'static str,
    },
    /// An attribute's value is not of its kind.
    #[error("DescriptionError::Value: <{element}> {attribute}=\"{value}\" is not {expected}")]
    Value {
        /// The element (and the variable's name when it is one).
        element: String,
        /// The attribute.
        attribute: &'static str,
        /// Its text.
        value: String,
        /// What it must be.
        expected: &'static str,
    },
    /// Two variables of one name.
    #[error("DescriptionError::Duplicate: two variables are named {0}")]
    Duplicate(String),
}

impl ModelDescription {
    /// Reads an FMI 2.0 or 3.0 `modelDescription.xml`.
    pub fn parse(xml: &str) -> Result<ModelDescription, DescriptionError> {
        let doc = Document::parse(xml)?;
        let root = doc.root_element();
        if root.tag_name().name() != "fmiModelDescription" {
            return Err(DescriptionError::NotFmi(root.tag_name().name().to_string()));
        }
        let version_text = required(root, "fmiModelDescription", "fmiVersion")?;
        let version = match version_text {
            "2.0" => FmiVersion::V2,
            v if v.starts_with("3.") => FmiVersion::V3,
            v => return Err(DescriptionError::Version(v.to_string())),
        };
        let token_attribute = match version {
            FmiVersion::V2 => "guid",
            FmiVersion::V3 => "instantiationToken",
        };
        let variables = match child(root, "ModelVariables") {
            Some(v) => variables(version, v)?,
            None => Vec::new(),
        };
        let mut names: Vec<&str> = variables.iter().map(|v| v.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(DescriptionError::Duplicate(w[0].to_string()));
        }
        Ok(ModelDescription {
            version,
            model_name: required(root, "fmiModelDescription", "modelName")?.to_string(),
            token: required(root, "fmiModelDescription", token_attribute)?.to_string(),
            co_simulation: child(root, "CoSimulation")
                .map(|c| co_simulation(version, c))
                .transpose()?,
            variables,
            default_experiment: child(root, "DefaultExperiment")
                .map(default_experiment)
                .transpose()?
                .unwrap_or_default(),
        })
    }

    /// The variable of that name.
    pub fn variable(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// The variables of one causality, as a list for a message.
    pub fn list(&self, causality: Causality) -> String {
        let of: Vec<String> = self
            .variables
            .iter()
            .filter(|v| v.causality == causality)
            .map(Variable::to_string)
            .collect();
        if of.is_empty() {
            "none".to_string()
        } else {
            of.join(", ")
        }
    }
}

fn child<'a, 'i>(node: Node<'a, 'i>, name: &str) -> Option<Node<'a, 'i>> {
    node.children()
        .find(|c| c.is_element() && c.tag_name().name() == name)
}

fn required<'a>(
    node: Node<'a, '_>,
    element: &str,
    attribute: &'static str,
) -> Result<&'a str, DescriptionError> {
    node.attribute(attribute)
        .ok_or_else(|| DescriptionError::Missing {
            element: element.to_string(),
            attribute,
        })
}

fn number(
    node: Node,
    element: &str,
    attribute: &'static str,
) -> Result<Option<f64>, DescriptionError> {
    node.attribute(attribute)
        .map(|text| {
            text.trim()
                .parse::<f64>()
                .map_err(|_| DescriptionError::Value {
                    element: element.to_string(),
                    attribute,
                    value: text.to_string(),
                    expected: "a number",
                })
        })
        .transpose()
}

fn boolean(node: Node, attribute: &'static str) -> Result<bool, DescriptionError> {
    match node.attribute(attribute) {
        None | Some("false") => Ok(false),
        Some("true") => Ok(true),
        Some(other) => Err(DescriptionError::Value {
            element: node.tag_name().name().to_string(),
            attribute,
            value: other.to_string(),
            expected: "true or false",
        }),
    }
}

fn co_simulation(version: FmiVersion, node: Node) -> Result<CoSimulation, DescriptionError> {
    // FMI 2 spells it `FMUstate`, FMI 3 `FMUState`.
    let state = match version {
        FmiVersion::V2 => "canGetAndSetFMUstate",
        FmiVersion::V3 => "canGetAndSetFMUState",
    };
    Ok(CoSimulation {
        model_identifier: required(node, "CoSimulation", "modelIdentifier")?.to_string(),
        can_get_and_set_fmu_state: boolean(node, state)?,
    })
}

fn default_experiment(node: Node) -> Result<DefaultExperiment, DescriptionError> {
    let e = "DefaultExperiment";
    Ok(DefaultExperiment {
        start_time_s: number(node, e, "startTime")?,
        stop_time_s: number(node, e, "stopTime")?,
        tolerance: number(node, e, "tolerance")?,
        step_size_s: number(node, e, "stepSize")?,
    })
}

fn variables(version: FmiVersion, list: Node) -> Result<Vec<Variable>, DescriptionError> {
    let elements = list.children().filter(Node::is_element);
    match version {
        // <ScalarVariable name= valueReference= ...><Real start=/></ScalarVariable>
        FmiVersion::V2 => elements
            .filter(|n| n.tag_name().name() == "ScalarVariable")
            .map(|n| {
                let name = required(n, "ScalarVariable", "name")?;
                let typed = n.children().find(Node::is_element).ok_or_else(|| {
                    DescriptionError::Missing {
                        element: format!("ScalarVariable name=\"{name}\""),
                        attribute: "a type element (<Real>, <Integer>, ...)",
                    }
                })?;
                variable(version, n, typed)
            })
            .collect(),
        // <Float64 name= valueReference= start= .../>
        FmiVersion::V3 => elements.map(|n| variable(version, n, n)).collect(),
    }
}

/// One variable from its element (`attrs`) and its type's element (`typed`):
/// the same node in FMI 3, the `ScalarVariable` and its child in FMI 2.
fn variable(version: FmiVersion, attrs: Node, typed: Node) -> Result<Variable, DescriptionError> {
    let name = required(attrs, attrs.tag_name().name(), "name")?;
    let element = format!("{} name=\"{name}\"", attrs.tag_name().name());
    let type_name = typed.tag_name().name().to_string();
    let reference = required(attrs, &element, "valueReference")?;
    let value_reference = reference
        .trim()
        .parse::<u32>()
        .map_err(|_| DescriptionError::Value {
            element: element.clone(),
            attribute: "valueReference",
            value: reference.to_string(),
            expected: "an unsigned 32-bit integer",
        })?;
    let causality = match attrs.attribute("causality") {
        None => Causality::Local,
        Some(c) => Causality::parse(c).ok_or_else(|| DescriptionError::Value {
            element: element.clone(),
            attribute: "causality",
            value: c.to_string(),
            expected: "a causality of the standard",
        })?,
    };
    let is_float = type_name == "Real" || type_name.starts_with("Float");
    let variability = match attrs.attribute("variability") {
        // FMI 3 makes non-float variables discrete by default.
        None if version == FmiVersion::V3 && !is_float => Variability::Discrete,
        None => Variability::Continuous,
        Some(v) => Variability::parse(v).ok_or_else(|| DescriptionError::Value {
            element: element.clone(),
            attribute: "variability",
            value: v.to_string(),
            expected: "a variability of the standard",
        })?,
    };
    let is_real = type_name == "Real" || type_name == "Float64";
    let start = if is_real {
        number(typed, &element, "start")?
    } else {
        None
    };
    Ok(Variable {
        name: name.to_string(),
        value_reference,
        type_name,
        causality,
        variability,
        start,
        unit: typed.attribute("unit").map(str::to_string),
        is_array: attrs
            .children()
            .any(|c| c.is_element() && c.tag_name().name() == "Dimension"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const FMI2: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="skyhook" guid="{6a1c}" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="qrm_skyhook" canGetAndSetFMUstate="true" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="5" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="z_dot_m_s" valueReference="0" causality="input" variability="continuous">
      <Real start="0" unit="m/s"/>
    </ScalarVariable>
    <ScalarVariable name="beta_rad" valueReference="1" causality="input">
      <Real start="0"/>
    </ScalarVariable>
    <ScalarVariable name="t_a_nm" valueReference="2" causality="output" initial="calculated">
      <Real/>
    </ScalarVariable>
    <ScalarVariable name="c_sky_n_s_m" valueReference="3" causality="parameter" variability="fixed">
      <Real start="2000"/>
    </ScalarVariable>
    <ScalarVariable name="mode" valueReference="4" causality="parameter" variability="fixed">
      <Integer start="1"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="3"/></Outputs></ModelStructure>
</fmiModelDescription>"#;

    pub(crate) const FMI3: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="skyhook" instantiationToken="{6a1c}">
  <CoSimulation modelIdentifier="qrm_skyhook" canGetAndSetFMUState="true"/>
  <ModelVariables>
    <Float64 name="time" valueReference="9" causality="independent"/>
    <Float64 name="z_dot_m_s" valueReference="0" causality="input" start="0" unit="m/s"/>
    <Float64 name="t_a_nm" valueReference="2" causality="output"/>
    <Float64 name="a_m" valueReference="5" causality="parameter" variability="fixed" start="0.4"/>
    <Int32 name="fault" valueReference="6" causality="parameter" start="0"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="2"/></ModelStructure>
</fmiModelDescription>"#;

    #[test]
    fn fmi2_names_types_causalities_and_starts() {
        let d = ModelDescription::parse(FMI2).unwrap();
        assert_eq!(d.version, FmiVersion::V2);
        assert_eq!(d.token, "{6a1c}");
        assert_eq!(
            d.co_simulation,
            Some(CoSimulation {
                model_identifier: "qrm_skyhook".into(),
                can_get_and_set_fmu_state: true
            })
        );
        assert_eq!(d.default_experiment.step_size_s, Some(0.001));
        assert_eq!(d.variables.len(), 5);
        let z = d.variable("z_dot_m_s").unwrap();
        assert_eq!((z.value_reference, z.causality), (0, Causality::Input));
        assert_eq!(z.unit.as_deref(), Some("m/s"));
        let c = d.variable("c_sky_n_s_m").unwrap();
        assert_eq!((c.start, c.variability), (Some(2000.0), Variability::Fixed));
        let mode = d.variable("mode").unwrap();
        assert!(!mode.is_real());
        assert_eq!(mode.start, None);
        assert!(d.variable("t_a_nm").unwrap().is_real());
    }

    #[test]
    fn fmi3_typed_variables_and_token() {
        let d = ModelDescription::parse(FMI3).unwrap();
        assert_eq!(d.version, FmiVersion::V3);
        assert_eq!(d.token, "{6a1c}");
        assert!(d.co_simulation.as_ref().unwrap().can_get_and_set_fmu_state);
        assert_eq!(d.default_experiment, DefaultExperiment::default());
        let t = d.variable("time").unwrap();
        assert_eq!(t.causality, Causality::Independent);
        let a = d.variable("a_m").unwrap();
        assert_eq!((a.value_reference, a.start), (5, Some(0.4)));
        assert!(!a.is_array);
        let xml = FMI3.replace(
            r#"unit="m/s"/>"#,
            r#"unit="m/s"><Dimension start="3"/></Float64>"#,
        );
        assert!(
            ModelDescription::parse(&xml)
                .unwrap()
                .variable("z_dot_m_s")
                .unwrap()
                .is_array
        );
        let fault = d.variable("fault").unwrap();
        assert_eq!(
            (fault.type_name.as_str(), fault.variability),
            ("Int32", Variability::Discrete)
        );
        assert_eq!(d.list(Causality::Output), "t_a_nm (output Float64)");
    }

    #[test]
    fn model_exchange_only_has_no_co_simulation() {
        let xml = FMI2.replace("<CoSimulation", "<ModelExchange");
        assert_eq!(ModelDescription::parse(&xml).unwrap().co_simulation, None);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let cases = [
            ("<a/>".to_string(), "NotFmi"),
            ("<fmi".to_string(), "Xml"),
            (
                FMI2.replace("\"2.0\"", "\"1.0\""),
                "Version: fmiVersion \"1.0\"",
            ),
            (FMI2.replace(" guid=\"{6a1c}\"", ""), "no attribute guid"),
            (
                FMI3.replace("valueReference=\"5\"", "valueReference=\"-5\""),
                "\"-5\"",
            ),
            (
                FMI2.replace("start=\"2000\"", "start=\"lots\""),
                "c_sky_n_s_m",
            ),
            (
                FMI3.replace("causality=\"independent\"", "causality=\"outlet\""),
                "outlet",
            ),
            (FMI3.replace("name=\"a_m\"", "name=\"t_a_nm\""), "Duplicate"),
        ];
        for (xml, words) in cases {
            let e = ModelDescription::parse(&xml).unwrap_err().to_string();
            assert!(e.contains(words), "{words}: {e}");
        }
    }
}
