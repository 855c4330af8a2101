//! `qrm report`'s figures: a realtime run beside its two resimulations.

use std::fmt::Write as _;
use std::path::Path;

use qrm_bridge::latency_study::{LatencyPoint, METRICS};

use crate::table::table;

/// The three runs, measured: the realtime run and its two resimulations.
pub struct Measured {
    /// The realtime run.
    pub realtime: LatencyPoint,
    /// Its zero-delay resimulation.
    pub zero: LatencyPoint,
    /// Its delay-profile resimulation.
    pub profile: LatencyPoint,
    /// The delay-profile resimulation repeats the run bit for bit.
    pub identical: bool,
}

impl Measured {
    /// What the loop's latency cost metric `m` against zero delay \[%\].
    pub fn cost(&self, m: &str) -> f64 {
        let z = self.zero.metric(m).unwrap_or(f64::NAN);
        let p = self.realtime.metric(m).unwrap_or(f64::NAN);
        100.0 * (p - z) / z
    }

    /// The report as text: the run in `dir` of `steps` steps, the
    /// resimulations' controller `cmd`, the files in `out_dir`.
    pub fn text(&self, dir: &Path, steps: u64, cmd: &str, out_dir: &Path) -> String {
        let m = self;
        let mut rows = vec![vec![
            "metric".to_string(),
            "zero delay (lockstep)".into(),
            "delay profile (lockstep)".into(),
            "the realtime run".into(),
            "latency cost".into(),
        ]];
        for x in METRICS {
            rows.push(vec![
                x.to_string(),
                format!("{:.6}", m.zero.metric(x).unwrap_or(f64::NAN)),
                format!("{:.6}", m.profile.metric(x).unwrap_or(f64::NAN)),
                format!("{:.6}", m.realtime.metric(x).unwrap_or(f64::NAN)),
                format!("{:+.2} %", m.cost(x)),
            ]);
        }
        let mut out = format!(
            "{}: {steps} realtime steps; controller for the resimulations: {cmd}\n",
            dir.display()
        );
        out.push_str(&table(&rows));
        let _ = writeln!(
            out,
            "\nthis loop's latency cost {:+.2} % of W_k comfort ({:+.2} % dynamic tire load)",
            m.cost("wk_rms_m_s2"),
            m.cost("dynamic_tire_load")
        );
        let _ = writeln!(
            out,
            "the delay-profile resimulation {} the realtime run{}",
            if m.identical {
                "repeats"
            } else {
                "differs from"
            },
            if m.identical {
                " bit for bit"
            } else {
                " (a controller that is not deterministic, or not the run's)"
            }
        );
        let _ = writeln!(out, "wrote {}", out_dir.display());
        out
    }
}
