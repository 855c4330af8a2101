//! The trajectory CSV: one row per step, every float in its shortest
//! round-trip form, so a file read back gives the same bits.

use std::io::{self, Write};

use crate::columns;
use crate::plant::Sample;

/// The columns, in order: [`columns::TIME`] and [`columns::SAMPLE`]'s
/// (the header adds `step,contact,slip`).
pub const COLUMNS: [&str; 14] = {
    let mut out = [columns::TIME.name; 14];
    let mut i = 0;
    while i < columns::SAMPLE.len() {
        out[i + 1] = columns::SAMPLE[i].name;
        i += 1;
    }
    out
};

/// Writes trajectory rows to any sink (buffer it: rows are small).
#[derive(Debug)]
pub struct TrajectoryWriter<W: Write> {
    out: W,
    line: String,
}

impl<W: Write> TrajectoryWriter<W> {
    /// Writes the header line.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{},step,contact,slip", COLUMNS.join(","))?;
        Ok(TrajectoryWriter {
            out,
            line: String::with_capacity(512),
        })
    }

    /// Writes one row.
    pub fn write(&mut self, s: &Sample) -> io::Result<()> {
        format_row(s, &mut self.line);
        self.out.write_all(self.line.as_bytes())
    }

    /// Flushes and returns the sink.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// One trajectory row as text, newline included, into `line` (cleared first).
pub fn format_row(s: &Sample, line: &mut String) {
    let x = &s.state;
    let values = [
        s.t_s(),
        x.z_m,
        x.beta_rad,
        x.phi_rad,
        x.z_dot_m_s,
        x.beta_dot_rad_s,
        x.phi_dot_rad_s,
        x.delta_m,
        s.outputs.z_ddot_m_s2,
        s.outputs.fz_n,
        s.outputs.fx_n,
        s.inputs.u_m,
        s.inputs.u_dot_m_s,
        s.inputs.t_a_nm,
    ];
    line.clear();
    let mut buf = ryu::Buffer::new();
    for v in values {
        line.push_str(format_f64(&mut buf, v));
        line.push(',');
    }
    line.push_str(&s.step.to_string());
    line.push(',');
    line.push(if s.outputs.contact { '1' } else { '0' });
    line.push(',');
    line.push(if s.outputs.slip { '1' } else { '0' });
    line.push('\n');
}

/// Scratch space for [`format_f64`].
pub type FloatBuffer = ryu::Buffer;

/// Shortest round-trip text of `v` (`NaN`, `inf`, `-inf` for non-finite).
pub fn format_f64(buf: &mut ryu::Buffer, v: f64) -> &str {
    if v.is_finite() {
        buf.format_finite(v)
    } else if v.is_nan() {
        "NaN"
    } else if v > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Outputs;
    use crate::state::{Inputs, State};

    #[test]
    fn the_header_is_the_tables_names_and_has_not_moved() {
        let w = TrajectoryWriter::new(Vec::new()).unwrap();
        let header = String::from_utf8(w.finish().unwrap()).unwrap();
        assert_eq!(
            header,
            "t_s,z_m,beta_rad,phi_rad,z_dot_m_s,beta_dot_rad_s,phi_dot_rad_s,delta_m,\
             z_ddot_m_s2,fz_n,fx_n,u_m,u_dot_m_s,t_a_nm,step,contact,slip\n"
        );
    }

    #[test]
    fn each_value_is_under_its_columns_name() {
        let s = Sample {
            step: 3,
            t_ns: 0,
            state: State::from_array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),
            outputs: Outputs {
                z_ddot_m_s2: 8.0,
                fz_n: 9.0,
                fx_n: 10.0,
                ..Outputs::default()
            },
            inputs: Inputs {
                u_m: 11.0,
                u_dot_m_s: 12.0,
                t_a_nm: 13.0,
            },
        };
        let mut line = String::new();
        format_row(&s, &mut line);
        let row: Vec<&str> = line.trim_end().split(',').collect();
        assert_eq!(row[0], "0.0");
        for (i, c) in columns::SAMPLE.iter().enumerate() {
            assert_eq!(row[i + 1], format!("{}.0", i + 1), "{}", c.name);
        }
    }

    #[test]
    fn rows_round_trip_bit_for_bit() {
        let s = Sample {
            step: 7,
            t_ns: 7_000_000,
            state: State {
                z_m: 0.018419140634420912,
                beta_rad: -0.03642522404620756,
                phi_rad: 1e-300,
                z_dot_m_s: -1.0 / 3.0,
                beta_dot_rad_s: 5e-324,
                phi_dot_rad_s: 123456789.0,
                delta_m: -0.0,
            },
            inputs: Inputs {
                u_m: 0.1,
                u_dot_m_s: 0.2,
                t_a_nm: 0.30000000000000004,
            },
            outputs: Outputs {
                contact: true,
                ..Outputs::default()
            },
        };
        let mut w = TrajectoryWriter::new(Vec::new()).unwrap();
        w.write(&s).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
        let back: Vec<f64> = row[..14].iter().map(|v| v.parse().unwrap()).collect();
        let x = s.state.to_array();
        for i in 0..7 {
            assert_eq!(
                back[i + 1].to_bits(),
                x[i].to_bits(),
                "column {}",
                COLUMNS[i + 1]
            );
        }
        assert_eq!(back[13].to_bits(), 0.30000000000000004f64.to_bits());
        assert_eq!(&row[14..], &["7", "1", "0"]);
    }
}
