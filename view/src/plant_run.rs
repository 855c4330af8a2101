//! What `qrm plant` shows of a finished run: the latency table with the
//! run's facts, and its two plots.

use std::path::PathBuf;

use qrm_bridge::plant_service::RunReport;
use qrm_protocol::wire::HISTOGRAM_NAMES;

use crate::plot::{self, PlotError, Series};
use crate::table::{percentile_header, ride_table, table};

/// Why a run's plots were not drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlantPlotError {
    /// The trajectory could not be read back.
    #[error("PlantPlotError::Read: {}: {source}", path.display())]
    Read {
        /// `trajectory.csv`.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("PlantPlotError::Plot: {0}")]
    Plot(#[from] PlotError),
}

fn us(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1000.0)
}

/// The latency table and the run's facts, as printed at the end.
pub fn summary_text(r: &RunReport) -> String {
    let s = &r.summary;
    let mut out =
        format!(
        "qrm plant: instance {}, {:?}, {} Hz, {} of {} steps in {:.3} s ({:.0} steps/s), end: {}\n",
        s.instance, s.mode, s.rate_hz, s.steps, s.steps_planned, s.wall_s, s.achieved_rate_hz, s.end
    );
    out.push_str(&format!(
        "road {:?}, damper {:?}, wait {}, overruns {} (+{} in grace), skipped ticks {}, run folder {}\n",
        s.road, s.damper, s.wait, s.pace.overruns, s.pace.overruns_in_grace, s.pace.skipped_ticks, r.dir.display()
    ));
    for line in &s.realtime_setup {
        out.push_str(&format!("{line}\n"));
    }
    let mut rows = vec![percentile_header("histogram")];
    for name in HISTOGRAM_NAMES {
        let Some(h) = s.histograms.get(name) else {
            continue;
        };
        let steps = name.ends_with("_steps");
        let f = |v: u64| if steps { v.to_string() } else { us(v) };
        rows.push(vec![
            format!("{name}{}", if steps { "" } else { " [us]" }).replace("_ns [us]", " [us]"),
            h.count.to_string(),
            f(h.p50),
            f(h.p90),
            f(h.p99),
            f(h.p99_9),
            f(h.p99_99),
            f(h.max),
        ]);
    }
    out.push('\n');
    out.push_str(&table(&rows));
    if let Some(ride) = &s.ride {
        out.push_str("\nRide metrics\n");
        out.push_str(&ride_table(ride));
    }
    out
}

/// `trajectory.png` and `latency.png` in the run folder.
pub fn plots(r: &RunReport) -> Result<(), PlantPlotError> {
    // Trajectory, read back from the CSV exported from the flight log.
    let path = r.dir.join("trajectory.csv");
    let text =
        std::fs::read_to_string(&path).map_err(|source| PlantPlotError::Read { path, source })?;
    let rows = text.lines().count().saturating_sub(1).max(1);
    let stride = rows.div_ceil(20_000);
    let cols = [
        (1, "z [m]"),
        (2, "beta [rad]"),
        (8, "z_ddot [m/s^2]"),
        (9, "F_z [N]"),
        (11, "u [m]"),
        (13, "T_a [N m]"),
    ];
    let mut series: Vec<Series> = cols.iter().map(|(_, n)| Series::new(n, n)).collect();
    for (i, line) in text.lines().skip(1).enumerate() {
        if i % stride != 0 {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        for (s, (c, _)) in series.iter_mut().zip(cols) {
            s.x.push(v[0]);
            s.y.push(v[c]);
        }
    }
    plot::panels(
        &r.dir.join("trajectory.png"),
        "trajectory",
        "t [s]",
        &series,
        false,
    )?;
    // Latency percentile curves: value against 1/(1 - percentile), as HdrHistogram plots them.
    let mut lat = Vec::new();
    for (name, h) in r.records.named() {
        if h.is_empty() || name.ends_with("_steps") {
            continue;
        }
        let mut s = Series::new("latency by percentile [us] vs 1/(1-p)", name);
        for v in h.iter_quantiles(5) {
            let q = v.quantile_iterated_to();
            if q >= 1.0 {
                break;
            }
            s.x.push(1.0 / (1.0 - q));
            // At least 1 ns, so the logarithmic axis can show it.
            s.y.push((v.value_iterated_to() as f64).max(1.0) / 1000.0);
        }
        lat.push(s);
    }
    if !lat.is_empty() {
        plot::panels_scaled(
            &r.dir.join("latency.png"),
            "latency percentiles",
            "1/(1-p): 10 = p90, 100 = p99, 1000 = p99.9",
            &lat,
            true,
            true,
        )?;
    }
    Ok(())
}
