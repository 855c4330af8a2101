//! `qrm study`: the paper's parametric studies.

use std::fmt::Write as _;
use std::io::IsTerminal;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qrm_plant::study::{run_study, StudyOptions, StudyTable};
use qrm_plant::trajectory::format_f64;

use super::args::StudyArgs;
use super::plot::{self, Series};
use super::write_atomic;

pub fn run(kind: qrm_plant::study::StudyKind, a: &StudyArgs) -> Result<()> {
    qrm_bridge::run_folder::check_output(&a.out, qrm_bridge::run_folder::OutputKind::Folder)
        .context("--out")?;
    let (p, rover) = super::load_rover(&a.rover)?;
    let mut opts = StudyOptions::defaults(kind);
    if let Some(v) = a.from {
        opts.from = v;
    }
    if let Some(v) = a.to {
        opts.to = v;
    }
    if let Some(v) = a.steps {
        opts.points = v;
    }
    if a.log {
        opts.log_spacing = true;
    }
    if a.linear {
        opts.log_spacing = false;
    }
    opts.dt_s = a.dt;
    opts.seeds = a.seeds;
    opts.phi0 = a.phi0;
    opts.waviness = a.waviness;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;

    let bar = if std::io::stderr().is_terminal() {
        let b = ProgressBar::new(0);
        b.set_style(
            ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} runs, {eta} left")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b.set_message(format!("study {}", kind));
        b
    } else {
        ProgressBar::hidden()
    };
    let table = run_study(kind, &opts, &p, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("study {} failed", kind))?;
    bar.finish_and_clear();

    let stem = a.out.join(kind.name());
    let csv_path = stem.with_extension("csv");
    let png_path = stem.with_extension("png");
    let findings_path = a.out.join(format!("{}_findings.txt", kind.name()));
    write_atomic(&csv_path, csv(&table).as_bytes())?;
    let mut findings = format!("qrm study {} (rover {rover})\n", kind);
    for f in &table.findings {
        let _ = writeln!(findings, "- {f}");
    }
    write_atomic(&findings_path, findings.as_bytes())?;
    let title = format!(
        "qrm study {}: {} points, rover {rover}",
        kind,
        table.rows.len()
    );
    plot::panels(
        &png_path,
        &title,
        table.kind.parameter(),
        &series(&table),
        table.log_x,
    )?;

    if a.json {
        println!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        print!("{}", pretty(&table));
        println!();
        print!("{findings}");
        println!(
            "\nwrote {}, {}, {}",
            csv_path.display(),
            png_path.display(),
            findings_path.display()
        );
    }
    Ok(())
}

fn csv(t: &StudyTable) -> String {
    let mut out = t.columns.join(",");
    out.push('\n');
    let mut buf = ryu_buffer();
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

fn ryu_buffer() -> qrm_plant::trajectory::FloatBuffer {
    qrm_plant::trajectory::FloatBuffer::new()
}

fn pretty(t: &StudyTable) -> String {
    let mut rows = vec![t.columns.clone()];
    for r in &t.rows {
        rows.push(r.iter().map(|v| format!("{v:.6e}")).collect());
    }
    super::output::table(&rows)
}

fn series(t: &StudyTable) -> Vec<Series> {
    let x = t.column(t.kind.parameter()).unwrap_or_default();
    let mut out = Vec::new();
    for panel in &t.panels {
        let title = panel.join(", ");
        for name in panel {
            if let Some(y) = t.column(name) {
                out.push(Series {
                    panel: title.clone(),
                    name: name.clone(),
                    x: x.clone(),
                    y,
                });
            }
        }
    }
    out
}
