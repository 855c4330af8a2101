//! `qrm export RUN_DIR`: a run folder's CSVs and histograms from its flight
//! log, or with `--mcap` the run as one MCAP file.

use anyhow::{Context, Result};
use qrm_view::mcap_export::export_mcap;
use qrm_view::table::ride_table;

use super::args::ExportArgs;

pub fn run(a: &ExportArgs) -> Result<()> {
    if let Some(file) = &a.mcap {
        return mcap(a, file);
    }
    let r = qrm_bridge::export::export_run(&a.dir, a.force).context("cannot export")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "qrm export {}: {} of {} planned steps into trajectory.csv and commands.csv ({})",
        a.dir.display(),
        r.rows,
        r.steps_planned,
        if r.closed {
            "the run ended normally"
        } else {
            "the plant did not close its log: killed, or still running"
        }
    );
    for (name, h) in &r.histograms {
        if h.count > 0 {
            println!(
                "  {name}: count {}, p50 {}, p99 {}, max {}",
                h.count, h.p50, h.p99, h.max
            );
        }
    }
    if let Some(ride) = &r.ride {
        print!("\nRide metrics\n{}", ride_table(ride));
    }
    Ok(())
}

fn mcap(a: &ExportArgs, file: &std::path::Path) -> Result<()> {
    let r = export_mcap(&a.dir, file)
        .map_err(|e| {
            let flag = e.is_output_path();
            let e = anyhow::Error::new(e);
            if flag {
                e.context("--mcap")
            } else {
                e
            }
        })
        .with_context(|| format!("cannot export {} as MCAP", a.dir.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "qrm export {}: {} steps into {} ({}; attached: {})",
        a.dir.display(),
        r.steps,
        r.file.display(),
        r.messages
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        r.attachments.join(", ")
    );
    Ok(())
}
