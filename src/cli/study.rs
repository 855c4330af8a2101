//! `qrm study`: the paper's parametric studies.

use std::fmt::Write as _;

use anyhow::{Context, Result};
use qrm_bridge::run_folder::{check_output, write_atomic, OutputKind};
use qrm_plant::study::{run_study, StudyKind, StudyOptions};
use qrm_view::studies::{study_csv, study_text};

use super::args::StudyArgs;
use super::shared::{load_rover, progress_bar};

pub fn run(kind: StudyKind, a: &StudyArgs) -> Result<()> {
    check_output(&a.out, OutputKind::Folder).context("--out")?;
    let (p, rover) = load_rover(&a.rover)?;
    let opts = options(kind, a);
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let bar = progress_bar(0, "{msg} {bar:40} {pos}/{len} runs, {eta} left");
    bar.set_message(format!("study {}", kind));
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
    let mut findings = format!("qrm study {} (rover {rover})\n", kind);
    for f in &table.findings {
        let _ = writeln!(findings, "- {f}");
    }
    for (path, text) in [
        (&csv_path, study_csv(&table)),
        (&findings_path, findings.clone()),
    ] {
        write_atomic(path, text.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let title = format!(
        "qrm study {}: {} points, rover {rover}",
        kind,
        table.rows.len()
    );
    qrm_view::figures::study(&png_path, &title, &table)?;

    if a.json {
        println!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        print!("{}", study_text(&table));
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

/// The study's defaults with the flags' changes.
fn options(kind: StudyKind, a: &StudyArgs) -> StudyOptions {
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
    opts
}
