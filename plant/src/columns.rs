//! The one definition of the quantities a step's row carries: each one's
//! name, SI unit and meaning. `trajectory.csv`'s header is built from it;
//! the sensor sample's fields, the flight log's columns, the MCAP channels,
//! `docs/protocol.md` and the Python twins are checked against it by tests.
//!
//! A name ends in its unit (`z_dot_m_s`), so a column read alone still says
//! what it holds.

/// One named quantity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Column {
    /// The name in every file and on the wire, the unit's suffix included.
    pub name: &'static str,
    /// The SI unit in ASCII (`m/s^2`, `N m`), as the flight log's header writes it.
    pub unit: &'static str,
    /// What it is, in a few lower-case words (the MCAP channels' descriptions).
    pub doc: &'static str,
}

const fn column(name: &'static str, unit: &'static str, doc: &'static str) -> Column {
    Column { name, unit, doc }
}

/// Sim time k dt, the first column of `trajectory.csv`.
pub const TIME: Column = column("t_s", "s", "sim time k dt");

/// The state x_k in the model's order (docs/model.md §2), that of
/// `State::to_array`.
pub const STATE: [Column; 7] = [
    column("z_m", "m", "chassis displacement"),
    column("beta_rad", "rad", "trailing-arm angle"),
    column("phi_rad", "rad", "wheel angle"),
    column("z_dot_m_s", "m/s", "chassis velocity"),
    column("beta_dot_rad_s", "rad/s", "arm angular velocity"),
    column("phi_dot_rad_s", "rad/s", "wheel angular velocity"),
    column("delta_m", "m", "bristle deflection"),
];

/// The inputs at t_k, in the order of the struct `Inputs`.
pub const INPUTS: [Column; 3] = [
    column("u_m", "m", "plate displacement"),
    column("u_dot_m_s", "m/s", "plate velocity"),
    column("t_a_nm", "N m", "active torque on the arm"),
];

/// The outputs at (x_k, inputs), in the order of the struct `Outputs` (its
/// two flags aside).
pub const OUTPUTS: [Column; 7] = [
    column("fz_n", "N", "vertical tire force"),
    column("fx_n", "N", "longitudinal tire force"),
    column("z_ddot_m_s2", "m/s^2", "chassis acceleration"),
    column("beta_ddot_rad_s2", "rad/s^2", "arm angular acceleration"),
    column("r_s_m", "m", "loaded tire radius"),
    column("v_p_m_s", "m/s", "contact point velocity"),
    column("t_s_nm", "N m", "suspension torque"),
];

/// A sample's quantities in the order `trajectory.csv` (after `t_s`) and
/// the wire's sensor sample (from `z_m`) carry them: the state, the chassis
/// acceleration, the tire forces, the inputs.
pub const SAMPLE: [Column; 13] = [
    STATE[0], STATE[1], STATE[2], STATE[3], STATE[4], STATE[5], STATE[6], OUTPUTS[2], OUTPUTS[0],
    OUTPUTS[1], INPUTS[0], INPUTS[1], INPUTS[2],
];

/// The names of `columns`, in order.
pub const fn names<const N: usize>(columns: &[Column; N]) -> [&'static str; N] {
    let mut out = [""; N];
    let mut i = 0;
    while i < N {
        out[i] = columns[i].name;
        i += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Outputs;
    use crate::state::{Inputs, State};

    /// The field names of a flat struct from its `{:?}`, `Name { a: 1.0, b: 2.0 }`.
    fn fields_of(debug: String) -> Vec<String> {
        let inner = &debug[debug.find('{').unwrap() + 1..debug.rfind('}').unwrap()];
        inner
            .split(',')
            .map(|kv| kv.split(':').next().unwrap().trim().to_string())
            .collect()
    }

    #[test]
    fn the_groups_name_the_structs_fields_in_order() {
        let state = fields_of(format!("{:?}", State::default()));
        assert_eq!(state, names(&STATE));
        let inputs = fields_of(format!("{:?}", Inputs::default()));
        assert_eq!(inputs, names(&INPUTS));
        let outputs = fields_of(format!("{:?}", Outputs::default()));
        assert_eq!(outputs[..7], names(&OUTPUTS));
        assert_eq!(outputs[7..], ["contact", "slip"]);
    }

    #[test]
    fn the_state_columns_follow_to_array() {
        let x = State::from_array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        let json = serde_json::to_value(x).unwrap();
        for (i, c) in STATE.iter().enumerate() {
            assert_eq!(json[c.name], (i + 1) as f64, "{}", c.name);
        }
    }

    #[test]
    fn names_end_in_their_unit() {
        let suffix = |unit: &str| match unit {
            "m" => "_m",
            "rad" => "_rad",
            "s" => "_s",
            "m/s" => "_m_s",
            "rad/s" => "_rad_s",
            "m/s^2" => "_m_s2",
            "rad/s^2" => "_rad_s2",
            "N" => "_n",
            "N m" => "_nm",
            other => panic!("unit {other} has no suffix here"),
        };
        for c in std::iter::once(&TIME)
            .chain(&STATE)
            .chain(&INPUTS)
            .chain(&OUTPUTS)
        {
            assert!(c.name.ends_with(suffix(c.unit)), "{} [{}]", c.name, c.unit);
            assert!(
                !c.doc.is_empty() && c.doc == c.doc.to_lowercase(),
                "{}",
                c.name
            );
        }
    }
}
