//! `qrm replay RUN_DIR`: a recorded run re-run offline, checked bit for bit.

use anyhow::{Context, Result};

use super::args::ReplayArgs;

/// Exit status 0 when every row is identical, 1 when not (or not replayed).
pub fn run(a: &ReplayArgs) -> Result<i32> {
    let r = qrm_bridge::replay::replay(&a.dir, !a.ignore_digests).context("cannot replay")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else if !r.problems.is_empty() {
        println!(
            "qrm replay {}: NOT REPLAYED: the folder is not what the plant wrote:",
            a.dir.display()
        );
        for p in &r.problems {
            println!("  {p}");
        }
    } else if r.identical {
        println!(
            "qrm replay {}: {} steps replayed, every row identical to trajectory.csv",
            a.dir.display(),
            r.steps
        );
    } else {
        println!(
            "qrm replay {}: {} steps replayed of {} recorded rows: DIFFERENT",
            a.dir.display(),
            r.steps,
            r.recorded_rows
        );
        if let Some(d) = &r.first_difference {
            println!("first differing step {}:", d.step);
            for c in &d.columns {
                println!("  {c}");
            }
        }
    }
    Ok(if r.identical { 0 } else { 1 })
}
