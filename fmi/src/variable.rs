//! The variable table: one list per model, from which the modelDescription.xml
//! of either FMI version, docs/fmi.md's tables and the ABI's checks are all made,
//! so what a tool reads and what the FMU does cannot disagree.

/// What a variable is for (FMI `causality`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    /// Simulation time, the independent variable.
    Independent,
    /// Set before the run (in initialization), fixed during it.
    Parameter,
    /// Set by the importing tool at every communication point.
    Input,
    /// Read by the importing tool.
    Output,
}

impl Causality {
    /// The XML word.
    pub fn name(self) -> &'static str {
        match self {
            Causality::Independent => "independent",
            Causality::Parameter => "parameter",
            Causality::Input => "input",
            Causality::Output => "output",
        }
    }
}

/// When a variable's value may change (FMI `variability`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    /// Set once, before the run starts.
    Fixed,
    /// Changes only at communication points (booleans, integers).
    Discrete,
    /// Changes continuously in time.
    Continuous,
}

impl Variability {
    /// The XML word.
    pub fn name(self) -> &'static str {
        match self {
            Variability::Fixed => "fixed",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// The type and the value range of a variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kind {
    /// FMI 2 `Real`, FMI 3 `Float64`.
    Real {
        /// The SI unit in FMI's notation (`m/s2`, `N.m`), `None` for a pure number.
        unit: Option<&'static str>,
        /// The start value (parameters and inputs).
        start: Option<f64>,
        /// The smallest allowed value.
        min: Option<f64>,
        /// The largest allowed value.
        max: Option<f64>,
    },
    /// FMI 2 `Integer`, FMI 3 `Int32`.
    Integer {
        /// The start value.
        start: Option<i32>,
        /// The smallest allowed value.
        min: Option<i32>,
        /// The largest allowed value.
        max: Option<i32>,
    },
    /// FMI `Boolean`.
    Boolean,
}

impl Kind {
    /// The type's name in FMI 2 and in FMI 3.
    pub fn type_names(&self) -> (&'static str, &'static str) {
        match self {
            Kind::Real { .. } => ("Real", "Float64"),
            Kind::Integer { .. } => ("Integer", "Int32"),
            Kind::Boolean => ("Boolean", "Boolean"),
        }
    }
}

/// One variable of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    /// The name, as in every file of qrm-hil (`z_dot_m_s`, `c_s_nm_rad`).
    pub name: &'static str,
    /// The value reference, unique in the model.
    pub vr: u32,
    /// Its role.
    pub causality: Causality,
    /// When it changes.
    pub variability: Variability,
    /// Type and range.
    pub kind: Kind,
    /// What it is, in a few words.
    pub description: String,
    /// For an output: the value references of the inputs it depends on at the
    /// same instant (direct feedthrough); empty when it depends on the state only.
    pub feedthrough: Vec<u32>,
}

impl Variable {
    /// A real variable.
    pub fn real(
        name: &'static str,
        vr: u32,
        causality: Causality,
        unit: Option<&'static str>,
        description: impl Into<String>,
    ) -> Variable {
        let variability = match causality {
            Causality::Parameter => Variability::Fixed,
            _ => Variability::Continuous,
        };
        Variable {
            name,
            vr,
            causality,
            variability,
            kind: Kind::Real {
                unit,
                start: None,
                min: None,
                max: None,
            },
            description: description.into(),
            feedthrough: Vec::new(),
        }
    }

    /// The same variable with a start value (reals and integers).
    pub fn start(mut self, value: f64) -> Variable {
        match &mut self.kind {
            Kind::Real { start, .. } => *start = Some(value),
            Kind::Integer { start, .. } => *start = Some(value as i32),
            Kind::Boolean => {}
        }
        self
    }

    /// The same real variable with an allowed range.
    pub fn range(mut self, lo: f64, hi: f64) -> Variable {
        if let Kind::Real { min, max, .. } = &mut self.kind {
            *min = Some(lo);
            *max = Some(hi);
        }
        self
    }

    /// The same output, depending at once on `inputs`.
    pub fn feeds_through(mut self, inputs: &[u32]) -> Variable {
        self.feedthrough = inputs.to_vec();
        self
    }

    /// Whether a value fits the variable's range, and the range as text when not.
    pub fn check_real(&self, value: f64) -> Result<(), String> {
        let Kind::Real { min, max, .. } = self.kind else {
            return Err(format!("{} is not a real variable", self.name));
        };
        let lo = min.unwrap_or(f64::NEG_INFINITY);
        let hi = max.unwrap_or(f64::INFINITY);
        if value.is_finite() && value >= lo && value <= hi {
            return Ok(());
        }
        Err(format!(
            "{} = {value} refused: it must be finite{}",
            self.name,
            match (min, max) {
                (Some(lo), Some(hi)) => format!(" and in [{lo}, {hi}]"),
                (Some(lo), None) => format!(" and >= {lo}"),
                (None, Some(hi)) => format!(" and <= {hi}"),
                (None, None) => String::new(),
            }
        ))
    }

    /// Whether an integer fits the variable's range.
    pub fn check_integer(&self, value: i32) -> Result<(), String> {
        let Kind::Integer { min, max, .. } = self.kind else {
            return Err(format!("{} is not an integer variable", self.name));
        };
        let lo = min.unwrap_or(i32::MIN);
        let hi = max.unwrap_or(i32::MAX);
        if (lo..=hi).contains(&value) {
            return Ok(());
        }
        Err(format!(
            "{} = {value} refused: it must be in [{lo}, {hi}]",
            self.name
        ))
    }
}

/// The FMI unit names the models use with their SI base-unit exponents
/// (kg, m, s, rad), for `<UnitDefinitions>`.
pub const UNITS: [(&str, [i32; 4]); 15] = [
    ("s", [0, 0, 1, 0]),
    ("m", [0, 1, 0, 0]),
    ("rad", [0, 0, 0, 1]),
    ("m/s", [0, 1, -1, 0]),
    ("rad/s", [0, 0, -1, 1]),
    ("m/s2", [0, 1, -2, 0]),
    ("rad/s2", [0, 0, -2, 1]),
    ("N", [1, 1, -2, 0]),
    ("N.m", [1, 2, -2, 0]),
    ("kg", [1, 0, 0, 0]),
    ("kg.m2", [1, 2, 0, 0]),
    ("N.m/rad", [1, 2, -2, -1]),
    ("N.m.s/rad", [1, 2, -1, -1]),
    ("N/m", [1, 0, -2, 0]),
    ("N.s/m", [1, 0, -1, 0]),
];

/// qrm-hil's ASCII unit (`m/s^2`, `N m`, as `qrm_plant::columns` writes them)
/// in FMI's notation.
pub fn fmi_unit(ascii: &str) -> Option<&'static str> {
    Some(match ascii {
        "s" => "s",
        "m" => "m",
        "rad" => "rad",
        "m/s" => "m/s",
        "rad/s" => "rad/s",
        "m/s^2" => "m/s2",
        "rad/s^2" => "rad/s2",
        "N" => "N",
        "N m" => "N.m",
        _ => return None,
    })
}

/// The unit of a rover parameter from its key's suffix (`c_s_nm_rad` -> `N.m/rad`).
pub fn unit_of_key(key: &str) -> Option<&'static str> {
    const SUFFIXES: [(&str, &str); 10] = [
        ("_nm_s_rad", "N.m.s/rad"),
        ("_nm_rad", "N.m/rad"),
        ("_n_s_m", "N.s/m"),
        ("_n_m", "N/m"),
        ("_kg_m2", "kg.m2"),
        ("_m_s2", "m/s2"),
        ("_kg", "kg"),
        ("_nm", "N.m"),
        ("_m", "m"),
        ("_s", "s"),
    ];
    SUFFIXES
        .iter()
        .find(|(suffix, _)| key.ends_with(suffix))
        .map(|(_, unit)| *unit)
}

/// The units `table` uses, in [`UNITS`]' order.
pub fn units_used(table: &[Variable]) -> Vec<(&'static str, [i32; 4])> {
    UNITS
        .iter()
        .filter(|(name, _)| {
            table
                .iter()
                .any(|v| matches!(v.kind, Kind::Real { unit: Some(u), .. } if u == *name))
        })
        .copied()
        .collect()
}

/// The variables as a Markdown table (docs/fmi.md's tables are these,
/// checked by a test).
pub fn markdown_table(table: &[Variable]) -> String {
    let mut out = String::from(
        "| name | vr | causality | type | unit | start | range | description |\n|---|---|---|---|---|---|---|---|\n",
    );
    for v in table {
        let (two, three) = v.kind.type_names();
        let (unit, start, range) = match v.kind {
            Kind::Real {
                unit,
                start,
                min,
                max,
            } => (
                unit.unwrap_or(""),
                start.map(|s| format!("{s}")).unwrap_or_default(),
                match (min, max) {
                    (Some(lo), Some(hi)) => format!("[{lo}, {hi}]"),
                    _ => String::new(),
                },
            ),
            Kind::Integer { start, min, max } => (
                "",
                start.map(|s| s.to_string()).unwrap_or_default(),
                match (min, max) {
                    (Some(lo), Some(hi)) => format!("[{lo}, {hi}]"),
                    _ => String::new(),
                },
            ),
            Kind::Boolean => ("", String::new(), String::new()),
        };
        out.push_str(&format!(
            "| `{}` | {} | {} | {two} / {three} | {unit} | {start} | {range} | {} |\n",
            v.name,
            v.vr,
            v.causality.name(),
            v.description
        ));
    }
    out
}
