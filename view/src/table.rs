//! Plain text tables with aligned columns, and the ride metrics as one.

use qrm_plant::RideSummary;

/// The header row of a percentile table: `first`, then count and p50 to max.
pub fn percentile_header(first: &str) -> Vec<String> {
    [
        first, "count", "p50", "p90", "p99", "p99.9", "p99.99", "max",
    ]
    .map(String::from)
    .to_vec()
}

/// A plain two-or-more column table with aligned columns.
pub fn table(rows: &[Vec<String>]) -> String {
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0);
    let widths: Vec<usize> = (0..cols)
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for r in rows {
        let mut line = String::new();
        for (c, cell) in r.iter().enumerate() {
            if c + 1 == r.len() {
                line.push_str(cell);
            } else {
                line.push_str(&format!("{cell:<w$}  ", w = widths[c]));
            }
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// The ride metrics as a printed table.
pub fn ride_table(r: &RideSummary) -> String {
    let row = |name: &str, v: String, unit: &str| vec![name.to_string(), v, unit.to_string()];
    let g = |v: f64| format!("{v:.6}");
    table(&[
        row(
            "window",
            format!("{} .. {}", r.window_start_s, r.window_end_s),
            "s",
        ),
        row("samples", r.samples.to_string(), ""),
        row("RMS z_ddot", g(r.rms_z_ddot_m_s2), "m/s^2"),
        row("peak |z_ddot|", g(r.peak_abs_z_ddot_m_s2), "m/s^2"),
        row(
            "max / min z_ddot",
            format!("{} / {}", g(r.max_z_ddot_m_s2), g(r.min_z_ddot_m_s2)),
            "m/s^2",
        ),
        row("ISO 2631-1 W_k RMS", g(r.wk_rms_m_s2), "m/s^2"),
        row(
            "dynamic tire load std(F_z)/F_z,st",
            g(r.dynamic_tire_load),
            "-",
        ),
        row(
            "max / min F_z",
            format!("{:.3} / {:.3}", r.max_fz_n, r.min_fz_n),
            "N",
        ),
        row("max |F_x|", format!("{:.3}", r.max_abs_fx_n), "N"),
        row(
            "max / min beta",
            format!("{} / {}", g(r.max_beta_rad), g(r.min_beta_rad)),
            "rad",
        ),
        row("peak |beta - beta_st|", g(r.peak_abs_dbeta_rad), "rad"),
        row(
            "max / min z - z_st",
            format!("{} / {}", g(r.max_dz_m), g(r.min_dz_m)),
            "m",
        ),
        row(
            "suspension travel",
            format!(
                "{} rad = {} m at the wheel",
                g(r.suspension_travel_rad),
                g(r.suspension_travel_m)
            ),
            "",
        ),
        row("time airborne", format!("{:.4}", r.airborne_s), "s"),
    ])
}
