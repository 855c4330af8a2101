//! Scenario files: what to drive, for how long, with which controller.
//!
//! The format is documented in docs/files.md ("Scenario files"). Unknown
//! keys are errors; every value is range-checked with the field named.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::control::Controller;
use crate::delay::DelaySteps;
use crate::error::{non_negative, positive, FieldError};
use crate::integrator::IntegratorKind;
use crate::road::iso8608::{load_phases, Iso8608Spec};
use crate::road::{
    CosineBump, DriveFileError, DriveTrace, Iso8608Road, PhasesError, RectBump, RoadClass,
    RoadProfile, SineSweep, SweepLaw,
};
use crate::sampling::InputSampling;
use crate::state::State;

/// How the run starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialKind {
    /// Quasi-static on the road (docs/model.md §10): `z = z_st + u(0)`,
    /// `z_dot = u_dot(0)`, `beta = beta_st`, all else 0. With a constant
    /// controller the equilibrium includes its torque.
    #[default]
    Equilibrium,
    /// The `\[initial_state\]` table, missing components 0.
    State,
}

/// The `\[road\]` table as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RoadSpec {
    /// A still plate at `height_m`.
    Flat {
        /// Plate height \[m\].
        #[serde(default)]
        height_m: f64,
    },
    /// Rectangular bump.
    RectBump {
        /// Driving speed \[m/s\].
        speed_m_s: f64,
        /// Bump height \[m\] (negative: pothole).
        height_m: f64,
        /// Bump length \[m\].
        length_m: f64,
        /// Distance to the bump's start \[m\].
        start_m: f64,
    },
    /// Cosine bump.
    CosineBump {
        /// Driving speed \[m/s\].
        speed_m_s: f64,
        /// Bump height \[m\].
        height_m: f64,
        /// Bump length \[m\].
        length_m: f64,
        /// Distance to the bump's start \[m\].
        start_m: f64,
    },
    /// ISO 8608 random road; give `class` or `phi0`, not both.
    Iso8608 {
        /// Driving speed \[m/s\].
        speed_m_s: f64,
        /// Road class A..H (w = 2 centre lines).
        #[serde(default)]
        class: Option<String>,
        /// PSD level at 1 rad/m \[m²/(rad/m)\].
        #[serde(default)]
        phi0: Option<f64>,
        /// Waviness w.
        #[serde(default = "default_waviness")]
        waviness: f64,
        /// Number of harmonics.
        #[serde(default = "default_n")]
        n: usize,
        /// Lowest wave number \[rad/m\].
        #[serde(default = "default_omega_min")]
        omega_min_rad_m: f64,
        /// Highest wave number \[rad/m\].
        #[serde(default = "default_omega_max")]
        omega_max_rad_m: f64,
        /// Seed of the phase generator.
        #[serde(default = "default_seed")]
        seed: u64,
        /// JSON array of phases replacing the seeded ones (N from its length);
        /// relative to the scenario file.
        #[serde(default)]
        phases_file: Option<PathBuf>,
    },
    /// A recorded plate trace; `path` relative to the scenario file.
    DriveFile {
        /// CSV `t_s,u_m\[,u_dot_m_s\]`.
        path: PathBuf,
    },
    /// Sine sweep of the plate.
    SineSweep {
        /// Amplitude \[m\].
        amplitude_m: f64,
        /// Start frequency \[Hz\].
        f_start_hz: f64,
        /// End frequency \[Hz\].
        f_end_hz: f64,
        /// Sweep duration \[s\]; the scenario's duration less `start_s` when absent.
        #[serde(default)]
        sweep_s: Option<f64>,
        /// Delay before the sweep \[s\].
        #[serde(default)]
        start_s: f64,
        /// Raised-cosine fade at each end \[s\].
        #[serde(default)]
        taper_s: f64,
        /// `linear` or `log`.
        #[serde(default)]
        law: SweepLaw,
    },
}

fn default_waviness() -> f64 {
    2.0
}
fn default_n() -> usize {
    200
}
fn default_omega_min() -> f64 {
    std::f64::consts::TAU / 100.0
}
fn default_omega_max() -> f64 {
    std::f64::consts::TAU / 0.1
}
fn default_seed() -> u64 {
    1
}
fn default_dt() -> f64 {
    0.001
}

/// The optional `\[metrics\]` table: the window the ride metrics cover.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsSpec {
    /// Window start \[s\]; 0 when absent.
    #[serde(default)]
    pub window_start_s: Option<f64>,
    /// Window end \[s\]; the run's end when absent.
    #[serde(default)]
    pub window_end_s: Option<f64>,
}

/// A scenario file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Run length \[s\]; a whole number of steps.
    pub duration_s: f64,
    /// Step \[s\]; a whole number of ns.
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Start state.
    #[serde(default)]
    pub initial: InitialKind,
    /// Used with `initial = "state"`.
    #[serde(default)]
    pub initial_state: Option<State>,
    /// Integrator (a flag overrides it).
    #[serde(default)]
    pub integrator: Option<IntegratorKind>,
    /// Input sampling (a flag overrides it).
    #[serde(default)]
    pub inputs: Option<InputSampling>,
    /// The road.
    pub road: RoadSpec,
    /// The internal controller.
    #[serde(default)]
    pub controller: Controller,
    /// Ride-metric window.
    #[serde(default)]
    pub metrics: MetricsSpec,
    /// Injected command delays (lockstep and offline; a flag overrides it).
    #[serde(default, skip_serializing_if = "is_no_delay")]
    pub delay_steps: DelaySteps,
    /// Live-tuning changes at set times (`[[tune]]`: `at_s` and the new values).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tune: Vec<toml::Table>,
}

fn is_no_delay(d: &DelaySteps) -> bool {
    !d.any()
}

/// A validated scenario, ready to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Run length \[s\].
    pub duration_s: f64,
    /// Step \[ns\].
    pub dt_ns: u64,
    /// Number of steps.
    pub steps: u64,
    /// Start state rule.
    pub initial: InitialKind,
    /// The `\[initial_state\]` table (for `InitialKind::State`).
    pub initial_state: State,
    /// Integrator.
    pub integrator: IntegratorKind,
    /// Input sampling.
    pub inputs: InputSampling,
    /// The road.
    pub road: RoadProfile,
    /// The internal controller.
    pub controller: Controller,
    /// Ride-metric window \[s\].
    pub metrics_window_s: (f64, f64),
    /// Injected command delays \[steps\].
    pub delay_steps: DelaySteps,
    /// Scheduled live-tuning changes, in step order.
    pub tune: Vec<crate::tune::TuneEntry>,
    /// The file as written (kept for run folders and replay).
    pub file: ScenarioFile,
}

/// Why a scenario could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("ScenarioError::Io: {0}")]
    Io(#[source] std::io::Error),
    /// Malformed TOML, an unknown key or a missing one.
    #[error("ScenarioError::Parse: {0}")]
    Parse(#[source] Box<toml::de::Error>),
    /// A key inside a table has a bad value or is unknown (found by
    /// [`crate::toml_span`] where the TOML error could only name the table).
    #[error("ScenarioError::Key: line {}, `{}`: {detail} (`{}`)", at.line, at.key, at.text)]
    Key {
        /// Where.
        at: crate::toml_span::KeyAt,
        /// The TOML error's message.
        detail: String,
    },
    /// A value is out of range.
    #[error("ScenarioError::Invalid: {0}")]
    Invalid(#[source] FieldError),
    /// The road's drive file is bad.
    #[error("ScenarioError::DriveFile: {0}")]
    DriveFile(#[source] DriveFileError),
    /// The road's phases file is bad.
    #[error("ScenarioError::Phases: {0}")]
    Phases(#[source] PhasesError),
}

impl From<FieldError> for ScenarioError {
    fn from(e: FieldError) -> Self {
        ScenarioError::Invalid(e)
    }
}

/// [`ScenarioError`] with the file it came from.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", path.display())]
pub struct LoadScenarioError {
    /// The scenario file.
    pub path: PathBuf,
    /// What went wrong.
    #[source]
    pub kind: ScenarioError,
}

/// Converts a step in seconds to whole nanoseconds.
pub fn dt_ns_from_s(field: &str, dt_s: f64) -> Result<u64, FieldError> {
    if !(dt_s.is_finite() && (1e-6..=0.1).contains(&dt_s)) {
        return Err(FieldError::new(field, dt_s, "in [1e-6, 0.1] s"));
    }
    let ns = (dt_s * 1e9).round();
    if (ns - dt_s * 1e9).abs() > 1e-3 {
        return Err(FieldError::new(
            field,
            dt_s,
            "a whole number of nanoseconds",
        ));
    }
    Ok(ns as u64)
}

/// Steps of `dt_ns` in `duration_s`, which must be a whole number of them.
pub fn steps_in(duration_s: f64, dt_ns: u64) -> Result<u64, FieldError> {
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 1e6) {
        return Err(FieldError::new("duration_s", duration_s, "in (0, 1e6] s"));
    }
    let exact = duration_s * 1e9 / dt_ns as f64;
    let steps = exact.round();
    if (steps - exact).abs() > 1e-6 * exact.max(1.0) || steps < 1.0 {
        return Err(FieldError::new(
            "duration_s",
            duration_s,
            format!(
                "a whole number (>= 1) of dt_s = {} s steps",
                dt_ns as f64 / 1e9
            ),
        ));
    }
    Ok(steps as u64)
}

impl Scenario {
    /// Loads a scenario; relative paths inside are taken from its folder.
    pub fn load(path: &Path) -> Result<Scenario, LoadScenarioError> {
        let wrap = |kind| LoadScenarioError {
            path: path.to_path_buf(),
            kind,
        };
        let text = crate::input_file::read_text(path, crate::input_file::MAX_TEXT_BYTES)
            .map_err(|e| wrap(ScenarioError::Io(e)))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Scenario::from_toml_str(&text, base).map_err(wrap)
    }

    /// Parses scenario text; relative paths are taken from `base_dir`.
    pub fn from_toml_str(text: &str, base_dir: &Path) -> Result<Scenario, ScenarioError> {
        let file: ScenarioFile =
            toml::from_str(text).map_err(|e| match crate::toml_span::locate(text, &e) {
                Some(at) => ScenarioError::Key {
                    at,
                    detail: e.message().to_string(),
                },
                None => ScenarioError::Parse(Box::new(e)),
            })?;
        Scenario::from_file(file, base_dir)
    }

    /// Validates a parsed scenario.
    pub fn from_file(mut file: ScenarioFile, base_dir: &Path) -> Result<Scenario, ScenarioError> {
        let dt_ns = dt_ns_from_s("dt_s", file.dt_s)?;
        let steps = steps_in(file.duration_s, dt_ns)?;
        file.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        let road = build_road(&mut file.road, base_dir, file.duration_s)?;
        below_nyquist(&file.road, dt_ns)?;
        let initial_state = initial_state(file.initial, file.initial_state)?;
        let (start, end) = metrics_window(&file.metrics, file.duration_s)?;
        Ok(Scenario {
            duration_s: file.duration_s,
            dt_ns,
            steps,
            initial: file.initial,
            initial_state,
            integrator: file.integrator.unwrap_or_default(),
            inputs: file.inputs.unwrap_or_default(),
            road,
            controller: file.controller,
            metrics_window_s: (start, end),
            delay_steps: file.delay_steps,
            tune: crate::tune::parse_schedule(&file.tune, dt_ns, steps)?,
            file,
        })
    }

    /// The same scenario with another step (duration must stay a whole
    /// number of steps). Integrator and input sampling are kept.
    pub fn with_dt(&self, dt_s: f64) -> Result<Scenario, ScenarioError> {
        let mut file = self.file.clone();
        file.dt_s = dt_s;
        // Paths in `file` were resolved on load, so no base folder is needed.
        let mut s = Scenario::from_file(file, Path::new("."))?;
        s.integrator = self.integrator;
        s.inputs = self.inputs;
        if let (RoadProfile::Iso8608(mine), RoadProfile::Iso8608(_)) = (&self.road, &s.road) {
            s.road = RoadProfile::Iso8608(mine.clone());
        }
        Ok(s)
    }

    /// The step \[s\].
    pub fn dt_s(&self) -> f64 {
        self.dt_ns as f64 / 1e9
    }

    /// Replaces the phases of an `iso8608` road (N from their number).
    pub fn replace_phases(&mut self, phases: Vec<f64>) -> Result<(), FieldError> {
        match &self.road {
            RoadProfile::Iso8608(r) => {
                let spec = *r.spec();
                self.road = RoadProfile::Iso8608(
                    Iso8608Road::with_phases(spec, phases).map_err(|e| e.within("phases"))?,
                );
                Ok(())
            }
            other => Err(FieldError::text(
                "road.kind",
                other.kind(),
                "iso8608 when phases are given",
            )),
        }
    }
}

/// The initial state a scenario asks for: the table `[initial_state]` when
/// `initial = "state"` (each component within a rover's bounds), none else.
fn initial_state(initial: InitialKind, given: Option<State>) -> Result<State, ScenarioError> {
    match (initial, given) {
        (InitialKind::State, Some(s)) => {
            // Bounds of a rover that is still a rover: the arm within
            // a quarter turn, metres and tens of m/s at most.
            const BOUNDS: [(f64, &str); 7] = [
                (1.0, "in [-1, 1] m"),
                (std::f64::consts::FRAC_PI_2, "in [-pi/2, pi/2] rad"),
                (1e6, "in [-1e6, 1e6] rad"),
                (100.0, "in [-100, 100] m/s"),
                (1000.0, "in [-1000, 1000] rad/s"),
                (10_000.0, "in [-10000, 10000] rad/s"),
                (1.0, "in [-1, 1] m"),
            ];
            for ((name, v), (bound, range)) in crate::state::STATE_COLUMNS
                .iter()
                .zip(s.to_array())
                .zip(BOUNDS)
            {
                if !(v.is_finite() && v.abs() <= bound) {
                    return Err(FieldError::new(format!("initial_state.{name}"), v, range).into());
                }
            }
            Ok(s)
        }
        (InitialKind::State, None) => Err(FieldError::text(
            "initial_state",
            "(missing)",
            "a table [initial_state] when initial = \"state\"",
        )
        .into()),
        (InitialKind::Equilibrium, Some(_)) => Err(FieldError::text(
            "initial_state",
            "(given)",
            "absent unless initial = \"state\"",
        )
        .into()),
        (InitialKind::Equilibrium, None) => Ok(State::default()),
    }
}

/// The metrics window `(start, end)` \[s\], the whole run by default.
fn metrics_window(metrics: &MetricsSpec, duration_s: f64) -> Result<(f64, f64), ScenarioError> {
    let start = metrics.window_start_s.unwrap_or(0.0);
    let end = metrics.window_end_s.unwrap_or(duration_s);
    if !(start.is_finite() && start >= 0.0 && start < duration_s) {
        return Err(FieldError::new(
            "metrics.window_start_s",
            start,
            format!("in [0, duration_s = {duration_s})"),
        )
        .into());
    }
    if !(end.is_finite() && end > start && end <= duration_s) {
        return Err(FieldError::new(
            "metrics.window_end_s",
            end,
            format!("in (window_start_s = {start}, duration_s = {duration_s}]"),
        )
        .into());
    }
    Ok((start, end))
}

/// A sine sweep is sampled once a step: a frequency at or above half the
/// step rate would alias into another one, a road nobody asked for.
fn below_nyquist(spec: &RoadSpec, dt_ns: u64) -> Result<(), ScenarioError> {
    let RoadSpec::SineSweep {
        f_start_hz,
        f_end_hz,
        ..
    } = spec
    else {
        return Ok(());
    };
    let nyquist_hz = 0.5e9 / dt_ns as f64;
    for (field, f) in [("f_start_hz", *f_start_hz), ("f_end_hz", *f_end_hz)] {
        if f >= nyquist_hz {
            return Err(ScenarioError::Invalid(
                FieldError::new(
                    field,
                    f,
                    format!(
                        "below the step's Nyquist frequency 1/(2 dt_s) = {} Hz",
                        crate::error::show_number(nyquist_hz)
                    ),
                )
                .within("road"),
            ));
        }
    }
    Ok(())
}

fn build_road(
    spec: &mut RoadSpec,
    base_dir: &Path,
    duration_s: f64,
) -> Result<RoadProfile, ScenarioError> {
    let road = |e: FieldError| ScenarioError::Invalid(e.within("road"));
    Ok(match spec {
        RoadSpec::Flat { height_m } => RoadProfile::Flat {
            height_m: crate::error::finite("height_m", *height_m).map_err(road)?,
        },
        RoadSpec::RectBump {
            speed_m_s,
            height_m,
            length_m,
            start_m,
        } => RoadProfile::RectBump(
            RectBump::new(*speed_m_s, *height_m, *length_m, *start_m).map_err(road)?,
        ),
        RoadSpec::CosineBump {
            speed_m_s,
            height_m,
            length_m,
            start_m,
        } => RoadProfile::CosineBump(
            CosineBump::new(*speed_m_s, *height_m, *length_m, *start_m).map_err(road)?,
        ),
        RoadSpec::Iso8608 {
            speed_m_s,
            class,
            phi0,
            waviness,
            n,
            omega_min_rad_m,
            omega_max_rad_m,
            seed,
            phases_file,
        } => {
            let spec = Iso8608Spec {
                speed_m_s: *speed_m_s,
                phi0: iso8608_phi0(class.as_deref(), *phi0).map_err(road)?,
                waviness: *waviness,
                n: *n,
                omega_min_rad_m: *omega_min_rad_m,
                omega_max_rad_m: *omega_max_rad_m,
            };
            RoadProfile::Iso8608(iso8608_road(spec, *seed, phases_file, base_dir)?)
        }
        RoadSpec::DriveFile { path } => {
            let full = base_dir.join(&*path);
            let trace = DriveTrace::load(&full).map_err(ScenarioError::DriveFile)?;
            // Keep the resolved path so a run folder's copy of the scenario works anywhere.
            *path = full;
            RoadProfile::DriveFile(trace)
        }
        RoadSpec::SineSweep {
            amplitude_m,
            f_start_hz,
            f_end_hz,
            sweep_s,
            start_s,
            taper_s,
            law,
        } => {
            let start = non_negative("start_s", *start_s).map_err(road)?;
            let sweep = sweep_s.unwrap_or(duration_s - start);
            RoadProfile::SineSweep(
                SineSweep::new(
                    *amplitude_m,
                    *f_start_hz,
                    *f_end_hz,
                    sweep,
                    start,
                    *taper_s,
                    *law,
                )
                .map_err(road)?,
            )
        }
    })
}

/// The PSD level phi0 of an ISO 8608 road, from its class or given
/// directly (one of them).
fn iso8608_phi0(class: Option<&str>, phi0: Option<f64>) -> Result<f64, FieldError> {
    match (class, phi0) {
        (Some(c), None) => Ok(RoadClass::from_str(c)?.phi0()),
        (None, Some(p)) => positive("phi0", p),
        (Some(_), Some(p)) => Err(FieldError::new(
            "phi0",
            p,
            "absent when `class` is given (give one of them)",
        )),
        (None, None) => Err(FieldError::text(
            "class",
            "(missing)",
            "a class A..H, or give phi0",
        )),
    }
}

/// An ISO 8608 road with the phases of `phases_file` (resolved from
/// `base_dir` and kept so, as the drive file's path), or seeded ones.
fn iso8608_road(
    spec: Iso8608Spec,
    seed: u64,
    phases_file: &mut Option<PathBuf>,
    base_dir: &Path,
) -> Result<Iso8608Road, ScenarioError> {
    let r = match phases_file {
        Some(p) => {
            let full = base_dir.join(&*p);
            let phases = load_phases(&full).map_err(ScenarioError::Phases)?;
            *p = full;
            Iso8608Road::with_phases(spec, phases)
        }
        None => Iso8608Road::seeded(spec, seed),
    };
    r.map_err(|e| ScenarioError::Invalid(e.within("road")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml_str(text, Path::new("."))
    }

    const BUMP: &str = r#"
duration_s = 3.0
dt_s = 0.001
[road]
kind = "cosine_bump"
speed_m_s = 5.0
height_m = 0.05
length_m = 0.5
start_m = 1.0
"#;

    #[test]
    fn bump_scenario_parses() {
        let s = parse(BUMP).unwrap();
        assert_eq!(s.dt_ns, 1_000_000);
        assert_eq!(s.steps, 3000);
        assert_eq!(s.dt_s(), 0.001);
        assert_eq!(s.controller, Controller::Passive {});
        assert_eq!(s.metrics_window_s, (0.0, 3.0));
    }

    #[test]
    fn a_sweep_at_or_above_the_nyquist_frequency_is_refused() {
        let sweep = |f_end: &str, dt: &str| {
            format!(
                "duration_s = 2.0\ndt_s = {dt}\n[road]\nkind = \"sine_sweep\"\namplitude_m = 0.01\n\
                 f_start_hz = 1.0\nf_end_hz = {f_end}\n"
            )
        };
        assert!(parse(&sweep("499.0", "0.001")).is_ok());
        let e = parse(&sweep("500.0", "0.001")).unwrap_err().to_string();
        assert!(
            e.contains("road.f_end_hz") && e.contains("Nyquist frequency 1/(2 dt_s) = 500 Hz"),
            "{e}"
        );
        let e = parse(&sweep("1e9", "0.001")).unwrap_err().to_string();
        assert!(
            e.contains("road.f_end_hz") && !e.contains("unstable"),
            "{e}"
        );
        // The same sweep at a finer step is fine, and one made coarser is refused.
        let fine = parse(&sweep("2000.0", "0.0001")).unwrap();
        assert!(fine.with_dt(0.001).is_err());
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            (
                BUMP.replace("speed_m_s = 5.0", "speed_m_s = -5.0"),
                "road.speed_m_s",
            ),
            (
                BUMP.replace("dt_s = 0.001", "dt_s = 0.0010000001"),
                "whole number of nanoseconds",
            ),
            (
                BUMP.replace("duration_s = 3.0", "duration_s = 3.0005"),
                "whole number",
            ),
            (BUMP.replace("dt_s = 0.001", "dt_s = nan"), "dt_s"),
            (
                BUMP.replace("start_m = 1.0", "start_m = 1.0\nwidth_m = 2"),
                "width_m",
            ),
            (BUMP.replace("cosine_bump", "square_bump"), "square_bump"),
            (
                format!("{BUMP}\n[controller]\nkind = \"skyhook\"\nc_sky_n_s_m = -1.0\n"),
                "controller.c_sky_n_s_m",
            ),
            (
                format!("{BUMP}\n[metrics]\nwindow_start_s = 5.0\n"),
                "metrics.window_start_s",
            ),
            (
                BUMP.replace(
                    "duration_s = 3.0\n",
                    "initial = \"state\"\nduration_s = 3.0\n",
                ),
                "initial_state",
            ),
            (
                BUMP.replace(
                    "duration_s = 3.0\n",
                    "initial = \"state\"\nduration_s = 3.0\n",
                ) + "\n[initial_state]\nbeta_rad = 2.0\n",
                "initial_state.beta_rad` = 2 is not allowed: must be in [-pi/2, pi/2] rad",
            ),
            (
                BUMP.replace(
                    "duration_s = 3.0\n",
                    "initial = \"state\"\nduration_s = 3.0\n",
                ) + "\n[initial_state]\nz_dot_m_s = 1e9\n",
                "initial_state.z_dot_m_s",
            ),
        ];
        for (text, needle) in cases {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        }
    }

    #[test]
    fn iso_road_needs_exactly_one_of_class_and_phi0() {
        let base = "duration_s = 1.0\n[road]\nkind = \"iso8608\"\nspeed_m_s = 22.222\n";
        assert!(parse(&format!("{base}class = \"C\"\n")).is_ok());
        assert!(parse(&format!("{base}phi0 = 16e-6\n")).is_ok());
        let e = parse(&format!("{base}class = \"C\"\nphi0 = 1e-6\n")).unwrap_err();
        assert!(e.to_string().contains("road.phi0"), "{e}");
        let e = parse(base).unwrap_err();
        assert!(e.to_string().contains("road.class"), "{e}");
        let e = parse(&format!("{base}class = \"Z\"\n")).unwrap_err();
        assert!(e.to_string().contains("road.class"), "{e}");
    }

    #[test]
    fn replace_phases_only_on_random_roads() {
        let mut s = parse(BUMP).unwrap();
        assert_eq!(
            s.replace_phases(vec![0.0, 1.0]).unwrap_err().field,
            "road.kind"
        );
        let mut s2 = parse(
            "duration_s = 1.0\n[road]\nkind = \"iso8608\"\nspeed_m_s = 22.222\nclass = \"A\"\n",
        )
        .unwrap();
        s2.replace_phases(vec![0.0, 1.0, 2.0]).unwrap();
        match &s2.road {
            RoadProfile::Iso8608(r) => assert_eq!(r.phases(), &[0.0, 1.0, 2.0]),
            _ => unreachable!(),
        }
        s = s2;
        assert_eq!(s.steps, 1000);
    }
}
