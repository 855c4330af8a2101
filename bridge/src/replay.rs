//! `qrm replay RUN_DIR`: re-runs a recorded run offline from its
//! `commands.csv` (with the copied `scenario.toml` and `rover.toml`, and
//! `summary.json` for dt, steps and sources) and checks every trajectory row
//! bit for bit against `trajectory.csv`.
//!
//! The commands file holds what was applied at each step, after limits and
//! fallbacks, so late and missing commands of a realtime run replay as they
//! happened: an external plate as the first-order hold of `u_m, u_dot_m_s`,
//! the torque held over the step; an internal road from the scenario itself.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use qrm_plant::sim::{hold_stages, initial_state};
use qrm_plant::trajectory::format_row;
use qrm_plant::{InternalInputs, Model, Params, Plant, Scenario, StageInputs};
use serde::Serialize;

use crate::run_folder::COMMAND_COLUMNS;
use crate::runner::Source;

/// Why a replay could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file of the run folder is missing or unreadable.
    #[error("ReplayError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file is not what the plant writes.
    #[error("ReplayError::Format: {}: line {line}: {what}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        what: String,
    },
}

/// The first row that differs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// Step index.
    pub step: u64,
    /// Recorded row.
    pub recorded: String,
    /// Replayed row.
    pub replayed: String,
    /// Columns that differ.
    pub columns: Vec<String>,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// Steps replayed.
    pub steps: u64,
    /// Rows in `trajectory.csv`.
    pub recorded_rows: u64,
    /// Every row identical.
    pub identical: bool,
    /// The first difference, if any.
    pub first_difference: Option<Difference>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn format_err(path: &Path, line: usize, what: impl Into<String>) -> ReplayError {
    ReplayError::Format {
        path: path.to_path_buf(),
        line,
        what: what.into(),
    }
}

/// Replays `dir` and compares.
pub fn replay(dir: &Path) -> Result<ReplayReport, ReplayError> {
    let summary_path = dir.join("summary.json");
    let text = std::fs::read_to_string(&summary_path).map_err(io_err(&summary_path))?;
    let summary: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format_err(&summary_path, e.line(), e.to_string()))?;
    let field = |k: &str| {
        summary
            .get(k)
            .ok_or_else(|| format_err(&summary_path, 1, format!("no `{k}`")))
    };
    let dt_ns = field("dt_ns")?
        .as_u64()
        .ok_or_else(|| format_err(&summary_path, 1, "`dt_ns` is not a number"))?;
    let source = |k: &str| -> Result<Source, ReplayError> {
        serde_json::from_value(field(k)?.clone())
            .map_err(|e| format_err(&summary_path, 1, format!("`{k}`: {e}")))
    };
    let road_source = source("road")?;

    let scenario_path = dir.join("scenario.toml");
    let text = std::fs::read_to_string(&scenario_path).map_err(io_err(&scenario_path))?;
    let mut scenario = Scenario::from_toml_str(&text, dir)
        .map_err(|e| format_err(&scenario_path, 1, e.to_string()))?;
    if let Some(i) = summary.get("integrator").and_then(|v| v.as_str()) {
        scenario.integrator = i
            .parse()
            .map_err(|e: qrm_plant::FieldError| format_err(&summary_path, 1, e.to_string()))?;
    }
    if let Some(i) = summary.get("inputs").and_then(|v| v.as_str()) {
        scenario.inputs = i
            .parse()
            .map_err(|e: qrm_plant::FieldError| format_err(&summary_path, 1, e.to_string()))?;
    }
    let rover_path = dir.join("rover.toml");
    let params =
        Params::load(&rover_path).map_err(|e| format_err(&rover_path, 1, e.to_string()))?;
    let (x0, _) = initial_state(&params, &scenario)
        .map_err(|e| format_err(&scenario_path, 1, e.to_string()))?;
    let model = Model::new(params).map_err(|e| format_err(&rover_path, 1, e.to_string()))?;
    let mut plant = Plant::new(model, scenario.integrator, dt_ns, x0);
    let mut internal =
        InternalInputs::new(&scenario.road, scenario.controller, scenario.inputs, dt_ns);
    let dt_s = plant.dt_s();

    let cmd_path = dir.join("commands.csv");
    let traj_path = dir.join("trajectory.csv");
    let cmds = BufReader::new(std::fs::File::open(&cmd_path).map_err(io_err(&cmd_path))?);
    let traj = BufReader::new(std::fs::File::open(&traj_path).map_err(io_err(&traj_path))?);
    let mut cmd_lines = cmds.lines();
    let mut traj_lines = traj.lines();
    match cmd_lines.next() {
        Some(Ok(h)) if h == COMMAND_COLUMNS => {}
        _ => {
            return Err(format_err(
                &cmd_path,
                1,
                format!("expected the header `{COMMAND_COLUMNS}`"),
            ))
        }
    }
    let header = match traj_lines.next() {
        Some(Ok(h)) => h,
        _ => return Err(format_err(&traj_path, 1, "no header")),
    };
    let names: Vec<String> = header.split(',').map(String::from).collect();

    let mut line = String::with_capacity(400);
    let mut steps = 0u64;
    let mut first_difference = None;
    for (i, (c, t)) in cmd_lines.zip(traj_lines.by_ref()).enumerate() {
        let c = c.map_err(io_err(&cmd_path))?;
        let recorded = t.map_err(io_err(&traj_path))?;
        let f: Vec<&str> = c.split(',').collect();
        let num = |j: usize| -> Result<f64, ReplayError> {
            f.get(j).and_then(|v| v.parse::<f64>().ok()).ok_or_else(|| {
                format_err(
                    &cmd_path,
                    i + 2,
                    format!("column {} is not a number", j + 1),
                )
            })
        };
        let k = num(0)? as u64;
        if k != i as u64 {
            return Err(format_err(
                &cmd_path,
                i + 2,
                format!("step {k}, expected {i}"),
            ));
        }
        let (u, u_dot, t_a) = (num(2)?, num(3)?, num(4)?);
        let plate = match road_source {
            Source::Internal => internal.road_stages(k),
            Source::External => hold_stages(u, u_dot, dt_s),
        };
        let stage = StageInputs::from_road(plate, t_a);
        let row = plant.sample(&stage.start);
        format_row(&row, &mut line);
        let replayed = line.trim_end();
        if replayed != recorded && first_difference.is_none() {
            let columns = replayed
                .split(',')
                .zip(recorded.split(','))
                .enumerate()
                .filter(|(_, (a, b))| a != b)
                .map(|(j, (a, b))| {
                    format!(
                        "{}: recorded {b}, replayed {a}",
                        names.get(j).map_or("?", |s| s.as_str())
                    )
                })
                .collect();
            first_difference = Some(Difference {
                step: k,
                recorded: recorded.clone(),
                replayed: replayed.to_string(),
                columns,
            });
        }
        plant.advance(&stage);
        steps += 1;
    }
    let extra = traj_lines.count() as u64;
    Ok(ReplayReport {
        steps,
        recorded_rows: steps + extra,
        identical: first_difference.is_none() && extra == 0,
        first_difference,
    })
}
