//! The sensor sample's quantities an FMU input can be fed from, by the
//! names `trajectory.csv` and the wire use (`qrm_plant::columns::SAMPLE`),
//! plus the sim time `t_s`.

use qrm_protocol::wire::SensorSample;

/// One quantity of a sample.
#[derive(Debug, Clone, Copy)]
pub struct SampleField {
    /// Its name, the unit's suffix included.
    pub name: &'static str,
    /// Its SI unit.
    pub unit: &'static str,
    get: fn(&SensorSample) -> f64,
}

impl SampleField {
    /// Its value in `s`.
    pub fn of(&self, s: &SensorSample) -> f64 {
        (self.get)(s)
    }
}

const fn f(name: &'static str, unit: &'static str, get: fn(&SensorSample) -> f64) -> SampleField {
    SampleField { name, unit, get }
}

/// Every field, the sim time first, then the sample's columns in order.
pub const FIELDS: [SampleField; 14] = [
    f("t_s", "s", |s| s.sim_time_ns as f64 / 1e9),
    f("z_m", "m", |s| s.z_m),
    f("beta_rad", "rad", |s| s.beta_rad),
    f("phi_rad", "rad", |s| s.phi_rad),
    f("z_dot_m_s", "m/s", |s| s.z_dot_m_s),
    f("beta_dot_rad_s", "rad/s", |s| s.beta_dot_rad_s),
    f("phi_dot_rad_s", "rad/s", |s| s.phi_dot_rad_s),
    f("delta_m", "m", |s| s.delta_m),
    f("z_ddot_m_s2", "m/s^2", |s| s.z_ddot_m_s2),
    f("fz_n", "N", |s| s.fz_n),
    f("fx_n", "N", |s| s.fx_n),
    f("u_m", "m", |s| s.u_m),
    f("u_dot_m_s", "m/s", |s| s.u_dot_m_s),
    f("t_a_nm", "N m", |s| s.t_a_nm),
];

/// The field of that name.
pub fn field(name: &str) -> Option<&'static SampleField> {
    FIELDS.iter().find(|f| f.name == name)
}

/// The names, for a message.
pub(crate) fn names() -> String {
    FIELDS.iter().map(|f| f.name).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use qrm_plant::columns::{SAMPLE, TIME};

    #[test]
    fn the_fields_are_the_samples_columns_after_the_time() {
        assert_eq!(FIELDS[0].name, TIME.name);
        for (f, c) in FIELDS[1..].iter().zip(SAMPLE.iter()) {
            assert_eq!((f.name, f.unit), (c.name, c.unit));
        }
        assert_eq!(FIELDS.len(), SAMPLE.len() + 1);
    }

    #[test]
    fn each_field_reads_its_own_member() {
        let s = SensorSample {
            sim_time_ns: 2_500_000_000,
            z_m: 1.0,
            beta_rad: 2.0,
            phi_rad: 3.0,
            z_dot_m_s: 4.0,
            beta_dot_rad_s: 5.0,
            phi_dot_rad_s: 6.0,
            delta_m: 7.0,
            z_ddot_m_s2: 8.0,
            fz_n: 9.0,
            fx_n: 10.0,
            u_m: 11.0,
            u_dot_m_s: 12.0,
            t_a_nm: 13.0,
            ..SensorSample::default()
        };
        let values: Vec<f64> = FIELDS.iter().map(|f| f.of(&s)).collect();
        assert_eq!(values[0], 2.5);
        assert_eq!(values[1..], (1..=13).map(f64::from).collect::<Vec<_>>()[..]);
    }
}
