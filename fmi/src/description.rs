//! modelDescription.xml for FMI 2.0 and FMI 3.0, written from a model's
//! variable table.

use std::fmt::Write;

use crate::variable::{units_used, Causality, Kind, Variable};

/// The FMI version of an FMU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiVersion {
    /// FMI 2.0 (`binaries/linux64/`).
    Fmi2,
    /// FMI 3.0 (`binaries/x86_64-linux/`).
    Fmi3,
}

impl FmiVersion {
    /// The folder under `binaries/` the shared library goes to on this platform.
    pub fn platform_folder(self) -> &'static str {
        match self {
            FmiVersion::Fmi2 => "linux64",
            FmiVersion::Fmi3 => "x86_64-linux",
        }
    }

    /// `2` or `3`.
    pub fn number(self) -> u8 {
        match self {
            FmiVersion::Fmi2 => 2,
            FmiVersion::Fmi3 => 3,
        }
    }
}

/// What an FMU says of itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    /// The model's name (`modelName`).
    pub model_name: String,
    /// The shared library's name without `.so` (`modelIdentifier`).
    pub identifier: String,
    /// The GUID (FMI 2) or instantiation token (FMI 3) the library checks.
    pub token: String,
    /// One line on what the model is.
    pub description: String,
    /// The variables.
    pub variables: Vec<Variable>,
    /// Start, stop and step of a default run \[s\].
    pub default_experiment: Option<(f64, f64, f64)>,
}

/// The log categories every qrm-hil FMU logs under.
pub const LOG_CATEGORIES: [(&str, &str); 2] = [
    (
        "logStatusError",
        "a call refused or failed, with the reason",
    ),
    ("logEvents", "what the FMU did at initialization and reset"),
];

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A number in its shortest round-trip form, as XML's `xs:double` reads it.
fn number(v: f64) -> String {
    let s = format!("{v:?}");
    s.replace("inf", "INF")
}

impl ModelDescription {
    /// The XML text for `version`.
    pub fn to_xml(&self, version: FmiVersion) -> String {
        let mut x = String::with_capacity(16 * 1024);
        x.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        let (version_text, token_key) = match version {
            FmiVersion::Fmi2 => ("2.0", "guid"),
            FmiVersion::Fmi3 => ("3.0", "instantiationToken"),
        };
        let _ = writeln!(
            x,
            "<fmiModelDescription fmiVersion=\"{version_text}\" modelName=\"{}\" {token_key}=\"{}\" \
             description=\"{}\" generationTool=\"qrm-hil {}\" variableNamingConvention=\"flat\"{}>",
            escape(&self.model_name),
            escape(&self.token),
            escape(&self.description),
            env!("CARGO_PKG_VERSION"),
            if version == FmiVersion::Fmi2 {
                " numberOfEventIndicators=\"0\""
            } else {
                ""
            }
        );
        self.co_simulation(&mut x, version);
        self.unit_definitions(&mut x);
        x.push_str("  <LogCategories>\n");
        for (name, what) in LOG_CATEGORIES {
            let _ = writeln!(x, "    <Category name=\"{name}\" description=\"{what}\"/>");
        }
        x.push_str("  </LogCategories>\n");
        if let Some((start, stop, step)) = self.default_experiment {
            let _ = writeln!(
                x,
                "  <DefaultExperiment startTime=\"{}\" stopTime=\"{}\" stepSize=\"{}\"/>",
                number(start),
                number(stop),
                number(step)
            );
        }
        x.push_str("  <ModelVariables>\n");
        for v in &self.variables {
            match version {
                FmiVersion::Fmi2 => variable2(&mut x, v),
                FmiVersion::Fmi3 => variable3(&mut x, v),
            }
        }
        x.push_str("  </ModelVariables>\n");
        self.model_structure(&mut x, version);
        x.push_str("</fmiModelDescription>\n");
        x
    }

    fn co_simulation(&self, x: &mut String, version: FmiVersion) {
        let _ = match version {
            FmiVersion::Fmi2 => writeln!(
                x,
                "  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" \
                 canGetAndSetFMUstate=\"true\" canSerializeFMUstate=\"true\" \
                 canNotUseMemoryManagementFunctions=\"true\"/>",
                escape(&self.identifier)
            ),
            FmiVersion::Fmi3 => writeln!(
                x,
                "  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" \
                 canGetAndSetFMUState=\"true\" canSerializeFMUState=\"true\" hasEventMode=\"false\"/>",
                escape(&self.identifier)
            ),
        };
    }

    fn unit_definitions(&self, x: &mut String) {
        let units = units_used(&self.variables);
        if units.is_empty() {
            return;
        }
        x.push_str("  <UnitDefinitions>\n");
        for (name, [kg, m, s, rad]) in units {
            let mut base = String::new();
            for (key, e) in [("kg", kg), ("m", m), ("s", s), ("rad", rad)] {
                if e != 0 {
                    let _ = write!(base, " {key}=\"{e}\"");
                }
            }
            let _ = writeln!(
                x,
                "    <Unit name=\"{}\"><BaseUnit{base}/></Unit>",
                escape(name)
            );
        }
        x.push_str("  </UnitDefinitions>\n");
    }

    /// FMI 2 lists outputs by their 1-based index in ModelVariables, FMI 3
    /// by value reference.
    fn model_structure(&self, x: &mut String, version: FmiVersion) {
        let index_of = |vr: u32| {
            self.variables
                .iter()
                .position(|v| v.vr == vr)
                .map_or(0, |i| i + 1)
        };
        let outputs: Vec<(usize, &Variable)> = self
            .variables
            .iter()
            .enumerate()
            .filter(|(_, v)| v.causality == Causality::Output)
            .collect();
        x.push_str("  <ModelStructure>\n");
        match version {
            FmiVersion::Fmi2 => {
                x.push_str("    <Outputs>\n");
                for (i, v) in &outputs {
                    let deps: Vec<String> = v
                        .feedthrough
                        .iter()
                        .map(|&d| index_of(d).to_string())
                        .collect();
                    let kinds = vec!["dependent"; deps.len()];
                    let _ = writeln!(
                        x,
                        "      <Unknown index=\"{}\" dependencies=\"{}\" dependenciesKind=\"{}\"/>",
                        i + 1,
                        deps.join(" "),
                        kinds.join(" ")
                    );
                }
                x.push_str("    </Outputs>\n    <InitialUnknowns>\n");
                for (i, _) in &outputs {
                    let _ = writeln!(x, "      <Unknown index=\"{}\"/>", i + 1);
                }
                x.push_str("    </InitialUnknowns>\n");
            }
            FmiVersion::Fmi3 => {
                for (_, v) in &outputs {
                    let deps: Vec<String> = v.feedthrough.iter().map(|d| d.to_string()).collect();
                    let kinds = vec!["dependent"; deps.len()];
                    let _ = writeln!(
                        x,
                        "    <Output valueReference=\"{}\" dependencies=\"{}\" dependenciesKind=\"{}\"/>",
                        v.vr,
                        deps.join(" "),
                        kinds.join(" ")
                    );
                }
                for (_, v) in &outputs {
                    let _ = writeln!(x, "    <InitialUnknown valueReference=\"{}\"/>", v.vr);
                }
            }
        }
        x.push_str("  </ModelStructure>\n");
    }
}

/// The attributes of a variable's type element both versions share.
fn type_attributes(kind: &Kind, with_start: bool) -> String {
    let mut a = String::new();
    match *kind {
        Kind::Real {
            unit,
            start,
            min,
            max,
        } => {
            if let Some(u) = unit {
                let _ = write!(a, " unit=\"{}\"", escape(u));
            }
            if let Some(v) = min {
                let _ = write!(a, " min=\"{}\"", number(v));
            }
            if let Some(v) = max {
                let _ = write!(a, " max=\"{}\"", number(v));
            }
            if let (true, Some(v)) = (with_start, start) {
                let _ = write!(a, " start=\"{}\"", number(v));
            }
        }
        Kind::Integer { start, min, max } => {
            if let Some(v) = min {
                let _ = write!(a, " min=\"{v}\"");
            }
            if let Some(v) = max {
                let _ = write!(a, " max=\"{v}\"");
            }
            if let (true, Some(v)) = (with_start, start) {
                let _ = write!(a, " start=\"{v}\"");
            }
        }
        Kind::Boolean => {}
    }
    a
}

/// `initial` where the standard wants it said: parameters are exact,
/// outputs calculated; inputs and time take the default.
fn initial(v: &Variable) -> &'static str {
    match v.causality {
        Causality::Parameter => " initial=\"exact\"",
        Causality::Output => " initial=\"calculated\"",
        _ => "",
    }
}

fn has_start(v: &Variable) -> bool {
    matches!(v.causality, Causality::Parameter | Causality::Input)
}

fn variable2(x: &mut String, v: &Variable) {
    let _ = writeln!(
        x,
        "    <ScalarVariable name=\"{}\" valueReference=\"{}\" description=\"{}\" causality=\"{}\" variability=\"{}\"{}>",
        escape(v.name),
        v.vr,
        escape(&v.description),
        v.causality.name(),
        v.variability.name(),
        initial(v)
    );
    let mut attributes = type_attributes(&v.kind, has_start(v));
    if let (Kind::Boolean, true) = (v.kind, has_start(v)) {
        attributes.push_str(" start=\"false\"");
    }
    let _ = writeln!(x, "      <{}{attributes}/>", v.kind.type_names().0);
    x.push_str("    </ScalarVariable>\n");
}

fn variable3(x: &mut String, v: &Variable) {
    let mut attributes = type_attributes(&v.kind, has_start(v));
    if let (Kind::Boolean, true) = (v.kind, has_start(v)) {
        attributes.push_str(" start=\"false\"");
    }
    let _ = writeln!(
        x,
        "    <{} name=\"{}\" valueReference=\"{}\" description=\"{}\" causality=\"{}\" variability=\"{}\"{}{attributes}/>",
        v.kind.type_names().1,
        escape(v.name),
        v.vr,
        escape(&v.description),
        v.causality.name(),
        v.variability.name(),
        initial(v)
    );
}
