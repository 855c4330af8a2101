//! The studies' tables: a parametric study's and the latency study's, as
//! CSV and as text.

use std::fmt::Write as _;

use qrm_bridge::latency_study::{LatencyStudy, METRICS};
use qrm_plant::study::StudyTable;
use qrm_plant::trajectory::{format_f64, FloatBuffer};

use crate::table::table;

/// A parametric study as its CSV: the table's columns, numbers in their
/// shortest round-trip form.
pub fn study_csv(t: &StudyTable) -> String {
    let mut out = t.columns.join(",");
    out.push('\n');
    let mut buf = FloatBuffer::new();
    for r in &t.rows {
        let cells: Vec<String> = r
            .iter()
            .map(|v| format_f64(&mut buf, *v).to_string())
            .collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

/// A parametric study's table as text.
pub fn study_text(t: &StudyTable) -> String {
    let mut rows = vec![t.columns.clone()];
    for r in &t.rows {
        rows.push(r.iter().map(|v| format!("{v:.6e}")).collect());
    }
    table(&rows)
}

fn cell(buf: &mut FloatBuffer, v: f64) -> String {
    format_f64(buf, v).to_string()
}

/// The latency study as latency.csv: a row per delay, numbers in their
/// shortest round-trip form.
pub fn latency_csv(s: &LatencyStudy) -> String {
    let mut out = String::from("delay_steps,delay_s");
    for m in METRICS {
        out.push(',');
        out.push_str(m);
    }
    out.push_str(",decay_ratio,spectral_radius,completed,end_s\n");
    let mut buf = FloatBuffer::new();
    for p in &s.points {
        let _ = write!(out, "{},{}", p.delay_steps, cell(&mut buf, p.delay_s));
        for m in METRICS {
            let _ = write!(out, ",{}", cell(&mut buf, p.metric(m).unwrap_or(f64::NAN)));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{}",
            cell(&mut buf, p.decay_ratio.unwrap_or(f64::NAN)),
            cell(&mut buf, p.spectral_radius),
            u8::from(p.completed),
            cell(&mut buf, p.end_s)
        );
    }
    out
}

/// The latency study as text: the table per delay, the runs' wall time
/// `wall_s` \[s\], the latency budget and the linear delay margin.
pub fn latency_text(s: &LatencyStudy, wall_s: f64) -> String {
    let mut rows = vec![vec![
        "delay".to_string(),
        "W_k RMS".into(),
        "RMS z_ddot".into(),
        "dyn. tire load".into(),
        "susp. travel [m]".into(),
        "peak |beta|".into(),
        "decay ratio".into(),
        "radius".into(),
        "end".into(),
    ]];
    for p in &s.points {
        rows.push(vec![
            format!("{} ({:.3} ms)", p.delay_steps, p.delay_s * 1e3),
            format!("{:.4}", p.wk_rms_m_s2),
            format!("{:.4}", p.rms_z_ddot_m_s2),
            format!("{:.4}", p.dynamic_tire_load),
            format!("{:.5}", p.suspension_travel_m),
            format!("{:.4}", p.peak_abs_beta_rad),
            p.decay_ratio.map_or("-".into(), |r| format!("{r:.3}")),
            format!("{:.6}", p.spectral_radius),
            if p.completed {
                "completed".into()
            } else {
                format!("stopped at {:.3} s", p.end_s)
            },
        ]);
    }
    let mut out = table(&rows);
    let _ = writeln!(
        out,
        "\n{} runs of {} steps in {wall_s:.3} s",
        s.points.len(),
        s.steps_per_run
    );
    let _ = writeln!(
        out,
        "\nLatency budget (largest delay within tolerance of zero delay):"
    );
    for b in &s.budget {
        let _ = writeln!(
            out,
            "  {:<22} {:>6}  (zero delay {:.5}, within {} %)",
            b.metric,
            match b.largest_delay_steps {
                Some(n) => format!(
                    "{n} steps ({:.3} ms)",
                    b.largest_delay_s.unwrap_or(0.0) * 1e3
                ),
                None => "none".to_string(),
            },
            b.zero_delay,
            b.tolerance_pct
        );
    }
    let _ = writeln!(
        out,
        "\nLinear delay margin (gain {:.1} N s on z_dot): {}",
        s.linear.gain_z_dot_n_s,
        match s.linear.first_unstable_delay_steps {
            Some(n) => format!(
                "the loop goes unstable at {n} steps ({:.3} ms)",
                n as f64 * s.dt_s * 1e3
            ),
            None => "stable at every delay of the sweep".to_string(),
        }
    );
    out
}

/// A recorded run's delay profile placed among the latency study's fixed
/// delays (the `profile` of latency.json), as a paragraph.
pub fn profile_text(p: &serde_json::Value) -> String {
    format!(
        "\nThe delay profile of {}: W_k RMS {:.5} m/s^2 (the run itself: {:.5}); {}",
        p["run"].as_str().unwrap_or("?"),
        p["point"]["wk_rms_m_s2"].as_f64().unwrap_or(f64::NAN),
        p["realtime_run"]["wk_rms_m_s2"]
            .as_f64()
            .unwrap_or(f64::NAN),
        match p["equivalent_delay_steps"].as_u64() {
            Some(n) => format!("as a fixed delay, about {n} steps"),
            None => "the run is not as long as the study's runs: no fixed delay to compare".into(),
        }
    )
}
