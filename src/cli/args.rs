//! Every command and flag of `qrm`, each defined once with its doc.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use qrm_plant::study::StudyKind;
use qrm_plant::{InputSampling, IntegratorKind};

/// qrm-hil: a hardware-in-the-loop plant for the quarter rover model with
/// trailing-arm suspension on a hydro-pulse rig.
#[derive(Debug, Parser)]
#[command(name = "qrm", version, about, long_about = None)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Static equilibrium and linear modes of the rover.
    Equilibrium(EquilibriumArgs),
    /// Run a scenario offline and write its trajectory CSV.
    Simulate(SimulateArgs),
    /// The paper's parametric studies: tables, plots and findings.
    Study(StudyArgs),
}

/// Where the rover parameters come from.
#[derive(Debug, Args)]
pub struct RoverArg {
    /// Rover parameter file (TOML, the keys of config/rover.toml); the
    /// paper's Table 1 when absent.
    #[arg(long, value_name = "FILE")]
    pub rover: Option<PathBuf>,
}

/// `qrm equilibrium`.
#[derive(Debug, Args)]
pub struct EquilibriumArgs {
    #[command(flatten)]
    pub rover: RoverArg,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Rig plate height [m].
    #[arg(
        long,
        value_name = "M",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub plate_m: f64,
    /// Constant active torque [N m].
    #[arg(
        long,
        value_name = "NM",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub torque_nm: f64,
}

/// `qrm simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML; see the README's "Scenario files").
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Step [s], overriding the scenario's dt_s (a whole number of ns).
    #[arg(long, value_name = "S")]
    pub dt: Option<f64>,
    /// Integrator, overriding the scenario's.
    #[arg(long, value_parser = parse_integrator)]
    pub integrator: Option<IntegratorKind>,
    /// Input sampling, overriding the scenario's: `exact` evaluates the road
    /// at the RK stage times, `sampled` holds u_k + u_dot_k (t - t_k) and T_a
    /// over each step as an external rig delivers them.
    #[arg(long, value_parser = parse_inputs)]
    pub inputs: Option<InputSampling>,
    /// JSON array of phases [rad] replacing the seeded phases of an iso8608
    /// road (N from its length).
    #[arg(long, value_name = "FILE")]
    pub phases: Option<PathBuf>,
    /// Trajectory CSV to write.
    #[arg(long, value_name = "FILE.csv")]
    pub out: PathBuf,
    /// Also draw the trajectory to this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print the ride metrics as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `qrm study`.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// Which parameter to sweep: cs, ds (suspension, cosine bump) or phi0,
    /// waviness (ISO 8608 random road).
    #[arg(value_parser = parse_study)]
    pub kind: StudyKind,
    /// First value (default per study: cs 1000, ds 100, phi0 1e-6, waviness 1.5).
    #[arg(long)]
    pub from: Option<f64>,
    /// Last value (default: cs 20000, ds 2000, phi0 256e-6, waviness 3.0).
    #[arg(long)]
    pub to: Option<f64>,
    /// Number of points, both ends included (default: 39, 39, 17, 16).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Space the points geometrically (the default for phi0).
    #[arg(long)]
    pub log: bool,
    /// Space the points linearly (the default except for phi0).
    #[arg(long, conflicts_with = "log")]
    pub linear: bool,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Integration step [s] (RK4, road at the stage times).
    #[arg(long, value_name = "S", default_value_t = 0.001)]
    pub dt: f64,
    /// Random-road realisations averaged per point (phi0, waviness).
    #[arg(long, default_value_t = 4)]
    pub seeds: u64,
    /// Phi0 held by the waviness study [m^2/(rad/m)] (class C).
    #[arg(long, default_value_t = 16e-6)]
    pub phi0: f64,
    /// Waviness held by the phi0 study.
    #[arg(long, default_value_t = 2.0)]
    pub waviness: f64,
    /// Folder for the CSV, the PNG and the findings.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print the table and findings as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_integrator(s: &str) -> Result<IntegratorKind, String> {
    s.parse().map_err(|e: qrm_plant::FieldError| e.to_string())
}

fn parse_inputs(s: &str) -> Result<InputSampling, String> {
    s.parse().map_err(|e: qrm_plant::FieldError| e.to_string())
}

fn parse_study(s: &str) -> Result<StudyKind, String> {
    s.parse().map_err(|e: qrm_plant::FieldError| e.to_string())
}
