//! The commands' figures: a trajectory (`qrm simulate --plot`), a
//! parametric study, the latency study, a report's run against its
//! resimulation.

use std::path::Path;

use qrm_bridge::flight_log::FlightLogReader;
use qrm_bridge::latency_study::{LatencyStudy, METRICS};
use qrm_plant::study::StudyTable;
use qrm_plant::Sample;

use crate::plot::{panels, PlotError, Series};

/// The points of a trajectory's plot, taken every few steps as the run goes
/// (at most about 20 000 per line).
pub struct TrajectoryPlot {
    series: Vec<Series>,
    stride: u64,
    z_st_m: f64,
}

impl TrajectoryPlot {
    /// For a run of `steps` steps around the equilibrium height `z_st_m` \[m\].
    pub fn new(steps: u64, z_st_m: f64) -> TrajectoryPlot {
        let series = [
            ("z - z_st [m]", "z - z_st"),
            ("beta [rad]", "beta"),
            ("z_ddot [m/s^2]", "z_ddot"),
            ("F_z [N]", "F_z"),
            ("u [m]", "u"),
            ("T_a [N m]", "T_a"),
        ]
        .into_iter()
        .map(|(panel, name)| Series::new(panel, name))
        .collect();
        TrajectoryPlot {
            series,
            stride: (steps / 20_000).max(1),
            z_st_m,
        }
    }

    /// One step of the run.
    pub fn push(&mut self, s: &Sample) {
        if s.step % self.stride != 0 {
            return;
        }
        let t = s.t_s();
        for (ser, v) in self.series.iter_mut().zip([
            s.state.z_m - self.z_st_m,
            s.state.beta_rad,
            s.outputs.z_ddot_m_s2,
            s.outputs.fz_n,
            s.inputs.u_m,
            s.inputs.t_a_nm,
        ]) {
            ser.x.push(t);
            ser.y.push(v);
        }
    }

    /// Draws the plot to the PNG `path`.
    pub fn draw(&self, path: &Path, title: &str) -> Result<(), PlotError> {
        panels(path, title, "t [s]", &self.series, false)
    }
}

/// A parametric study's panels against its parameter, to the PNG `path`.
pub fn study(path: &Path, title: &str, t: &StudyTable) -> Result<(), PlotError> {
    let x = t.column(t.kind.parameter()).unwrap_or_default();
    let mut series = Vec::new();
    for panel in &t.panels {
        let title = panel.join(", ");
        for name in panel {
            if let Some(y) = t.column(name) {
                series.push(Series {
                    panel: title.clone(),
                    name: name.clone(),
                    x: x.clone(),
                    y,
                });
            }
        }
    }
    panels(path, title, t.kind.parameter(), &series, t.log_x)
}

/// The latency study's metrics, linear spectral radius and decay ratio
/// against the delay, to the PNG `path`.
pub fn latency_study(
    path: &Path,
    s: &LatencyStudy,
    scenario: &Path,
    rover: &str,
) -> Result<(), PlotError> {
    let x: Vec<f64> = s.points.iter().map(|p| p.delay_steps as f64).collect();
    let line = |panel: &str, name: &str, y: Vec<f64>| Series {
        panel: panel.into(),
        name: name.into(),
        x: x.clone(),
        y,
    };
    let mut series: Vec<Series> = METRICS
        .iter()
        .map(|m| {
            let y = s.points.iter().map(|p| p.metric(m).unwrap_or(f64::NAN));
            line(m, m, y.collect())
        })
        .collect();
    let radius = "linear spectral radius (1: margin)";
    series.push(line(
        radius,
        "spectral radius",
        s.points.iter().map(|p| p.spectral_radius).collect(),
    ));
    series.push(line(radius, "1", vec![1.0; x.len()]));
    if s.points.iter().any(|p| p.decay_ratio.is_some()) {
        series.push(line(
            "decay ratio after the bump (<1 decays)",
            "decay ratio",
            s.points
                .iter()
                .map(|p| p.decay_ratio.unwrap_or(f64::NAN))
                .collect(),
        ));
    }
    let title = format!(
        "qrm study latency: {}, rover {rover}, {} delays",
        scenario.display(),
        s.points.len()
    );
    panels(path, &title, "delay [steps]", &series, false)
}

/// A recorded realtime run (folder `dir`, log `run`) against its zero-delay
/// resimulation `zero`: chassis acceleration and damper torque, to the PNG
/// `path`.
pub fn report(
    path: &Path,
    run: &FlightLogReader,
    zero: &FlightLogReader,
    dir: &Path,
) -> Result<(), PlotError> {
    let stride = (run.len() / 20_000).max(1) as usize;
    let mut series = Vec::new();
    for (log, name) in [(zero, "zero delay"), (run, "realtime run")] {
        let mut z = Series::new("chassis acceleration z_ddot [m/s^2]", name);
        let mut t = Series::new("damper torque T_a [N m]", name);
        for rec in log.records().step_by(stride) {
            let s = rec.sample();
            let time = s.t_ns as f64 / 1e9;
            z.x.push(time);
            z.y.push(s.outputs.z_ddot_m_s2);
            t.x.push(time);
            t.y.push(s.inputs.t_a_nm);
        }
        series.push(z);
        series.push(t);
    }
    let title = format!(
        "qrm report {}: the realtime run against its zero-delay resimulation",
        dir.display()
    );
    panels(path, &title, "t [s]", &series, false)
}
