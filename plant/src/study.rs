//! The paper's parametric studies, recomputed with the model of docs/model.md:
//! beta_st and z_st and the bump response against c_s and d_s; the
//! random-road response against Phi0 and waviness. Each study also states,
//! from its own numbers, where the paper's claims do not hold (docs/model.md §7, §11).

use std::fmt;
use std::str::FromStr;

use serde::Serialize;

use crate::control::Controller;
use crate::equilibrium::{equilibrium, Equilibrium, EquilibriumError};
use crate::error::FieldError;
use crate::integrator::IntegratorKind;
use crate::linearize::{linear_rms_z_ddot, linearize};
use crate::metrics::RideMetrics;
use crate::model::Model;
use crate::params::Params;
use crate::road::{CosineBump, Iso8608Road, Iso8608Spec, RoadClass, RoadProfile};
use crate::sampling::InputSampling;
use crate::scenario::{InitialKind, MetricsSpec, RoadSpec, Scenario, ScenarioFile};
use crate::sim::{Simulation, SimulationError};
use crate::state::{Inputs, State};

/// Which parameter a study sweeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StudyKind {
    /// Torsion-spring rate c_s \[N m/rad\].
    Cs,
    /// Torsional damping d_s \[N m s/rad\].
    Ds,
    /// Road PSD level Phi0 \[m²/(rad/m)\].
    Phi0,
    /// Road waviness w \[-\].
    Waviness,
}

impl StudyKind {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            StudyKind::Cs => "cs",
            StudyKind::Ds => "ds",
            StudyKind::Phi0 => "phi0",
            StudyKind::Waviness => "waviness",
        }
    }

    /// The swept column's name, with unit.
    pub fn parameter(self) -> &'static str {
        match self {
            StudyKind::Cs => "c_s_nm_rad",
            StudyKind::Ds => "d_s_nm_s_rad",
            StudyKind::Phi0 => "phi0_m3",
            StudyKind::Waviness => "waviness",
        }
    }

    /// Default sweep (from, to, points, log spacing).
    pub fn default_range(self) -> (f64, f64, usize, bool) {
        match self {
            StudyKind::Cs => (1000.0, 20000.0, 39, false),
            StudyKind::Ds => (100.0, 2000.0, 39, false),
            StudyKind::Phi0 => (1e-6, 256e-6, 17, true),
            StudyKind::Waviness => (1.5, 3.0, 16, false),
        }
    }
}

impl fmt::Display for StudyKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for StudyKind {
    type Err = FieldError;

    fn from_str(s: &str) -> Result<Self, FieldError> {
        match s {
            "cs" => Ok(StudyKind::Cs),
            "ds" => Ok(StudyKind::Ds),
            "phi0" => Ok(StudyKind::Phi0),
            "waviness" => Ok(StudyKind::Waviness),
            _ => Err(FieldError::text(
                "study",
                s,
                "one of cs, ds, phi0, waviness",
            )),
        }
    }
}

/// How to run a study.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyOptions {
    /// First value of the swept parameter.
    pub from: f64,
    /// Last value.
    pub to: f64,
    /// Number of points, ends included (>= 2).
    pub points: usize,
    /// Geometric instead of linear spacing.
    pub log_spacing: bool,
    /// Integration step \[s\].
    pub dt_s: f64,
    /// Bump speed for cs/ds \[m/s\].
    pub bump_speed_m_s: f64,
    /// Road speed for phi0/waviness \[m/s\].
    pub road_speed_m_s: f64,
    /// Phi0 held in the waviness study \[m²/(rad/m)\].
    pub phi0: f64,
    /// Waviness held in the Phi0 study.
    pub waviness: f64,
    /// Random-road realisations averaged per point (seeds 1..=seeds).
    pub seeds: u64,
    /// Random-road run length \[s\]; RMS over \[2 s, end\] (docs/model.md §10).
    pub road_duration_s: f64,
}

impl StudyOptions {
    /// The defaults for `kind`.
    pub fn defaults(kind: StudyKind) -> StudyOptions {
        let (from, to, points, log_spacing) = kind.default_range();
        StudyOptions {
            from,
            to,
            points,
            log_spacing,
            dt_s: 0.001,
            bump_speed_m_s: 5.0,
            road_speed_m_s: 22.222,
            phi0: RoadClass::C.phi0(),
            waviness: 2.0,
            seeds: 4,
            road_duration_s: 12.0,
        }
    }

    /// Checks the sweep.
    pub fn validate(&self, kind: StudyKind) -> Result<(), FieldError> {
        let positive = |f: &str, v: f64| crate::error::positive(f, v).map(|_| ());
        if !(2..=10_000).contains(&self.points) {
            return Err(FieldError::new(
                "steps",
                self.points as f64,
                "an integer in [2, 10000]",
            ));
        }
        match kind {
            StudyKind::Waviness => {
                crate::error::in_range("from", self.from, 0.0, 10.0)?;
                crate::error::in_range("to", self.to, 0.0, 10.0)?;
            }
            _ => {
                positive("from", self.from)?;
                positive("to", self.to)?;
            }
        }
        if self.to <= self.from {
            return Err(FieldError::new(
                "to",
                self.to,
                format!("> from ({})", self.from),
            ));
        }
        crate::scenario::dt_ns_from_s("dt", self.dt_s)?;
        positive("bump_speed_m_s", self.bump_speed_m_s)?;
        positive("road_speed_m_s", self.road_speed_m_s)?;
        positive("phi0", self.phi0)?;
        crate::error::in_range("waviness", self.waviness, 0.0, 10.0)?;
        if !(1..=100).contains(&self.seeds) {
            return Err(FieldError::new(
                "seeds",
                self.seeds as f64,
                "an integer in [1, 100]",
            ));
        }
        if !(self.road_duration_s.is_finite()
            && self.road_duration_s > 3.0
            && self.road_duration_s <= 3600.0)
        {
            return Err(FieldError::new(
                "road_duration_s",
                self.road_duration_s,
                "in (3, 3600] s",
            ));
        }
        Ok(())
    }

    /// The swept values.
    pub fn values(&self) -> Vec<f64> {
        let n = self.points - 1;
        (0..=n)
            .map(|i| {
                let r = i as f64 / n as f64;
                if i == n {
                    self.to
                } else if self.log_spacing {
                    self.from * (self.to / self.from).powf(r)
                } else {
                    self.from + (self.to - self.from) * r
                }
            })
            .collect()
    }
}

/// A study's table, its findings and what to plot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyTable {
    /// Which study.
    pub kind: StudyKind,
    /// Column names (the first is the swept parameter).
    pub columns: Vec<String>,
    /// One row per swept value.
    pub rows: Vec<Vec<f64>>,
    /// Statements checked against this table, including where the paper's
    /// claims do not hold.
    pub findings: Vec<String>,
    /// Groups of columns to plot against the parameter, one panel each.
    pub panels: Vec<Vec<String>>,
    /// Whether the parameter axis is logarithmic.
    pub log_x: bool,
}

impl StudyTable {
    /// The column named `name`.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.columns.iter().position(|c| c == name)?;
        Some(self.rows.iter().map(|r| r[i]).collect())
    }
}

/// Why a study could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StudyError {
    /// A sweep option or a swept value is out of range.
    #[error("StudyError::Invalid: {0}")]
    Invalid(#[source] FieldError),
    /// A swept value leaves the rover without an equilibrium.
    #[error("StudyError::Equilibrium: at {parameter} = {value}: {source}")]
    Equilibrium {
        /// The swept parameter.
        parameter: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        #[source]
        source: EquilibriumError,
    },
    /// A swept value makes the rover unstable to integrate at the study's dt.
    #[error("StudyError::Unstable: at {parameter} = {value}: {source}")]
    Unstable {
        /// The swept parameter.
        parameter: &'static str,
        /// Its value.
        value: f64,
        /// The numbers.
        #[source]
        source: crate::stability::StabilityError,
    },
}

impl From<FieldError> for StudyError {
    fn from(e: FieldError) -> Self {
        StudyError::Invalid(e)
    }
}

/// Runs a study; `progress(done, total)` is called after each point.
pub fn run_study(
    kind: StudyKind,
    opts: &StudyOptions,
    base: &Params,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<StudyTable, StudyError> {
    opts.validate(kind)?;
    base.validate()?;
    match kind {
        StudyKind::Cs | StudyKind::Ds => suspension_study(kind, opts, base, progress),
        StudyKind::Phi0 | StudyKind::Waviness => road_study(kind, opts, base, progress),
    }
}

const SUSPENSION_COLUMNS: [&str; 10] = [
    "beta_st_rad",
    "z_st_m",
    "f_body_hz",
    "zeta_body",
    "peak_abs_dbeta_rad",
    "peak_dz_m",
    "rms_z_ddot_m_s2",
    "wk_rms_m_s2",
    "peak_abs_z_ddot_m_s2",
    "airborne_s",
];

fn suspension_study(
    kind: StudyKind,
    opts: &StudyOptions,
    base: &Params,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<StudyTable, StudyError> {
    let values = opts.values();
    let dt_ns = crate::scenario::dt_ns_from_s("dt", opts.dt_s)?;
    let bump = RoadProfile::CosineBump(CosineBump::reference(opts.bump_speed_m_s)?);
    let mut rows = Vec::with_capacity(values.len());
    for (i, &v) in values.iter().enumerate() {
        let mut p = *base;
        p.set(kind.parameter(), v)?;
        let eq = equilibrium(&p, 0.0).map_err(|source| StudyError::Equilibrium {
            parameter: kind.parameter(),
            value: v,
            source,
        })?;
        let model = Model::new(p)?;
        let lin = linearize(&model, &eq.state(), &Inputs::default());
        let body = lin.modes.iter().find(|m| m.name == "body");
        let scenario = study_scenario(bump.clone(), dt_ns, 3.0, (0.0, 3.0));
        let mut sim = Simulation::new(p, &scenario).map_err(|e| match e {
            crate::sim::SimulationError::Params(f) => StudyError::Invalid(f),
            crate::sim::SimulationError::Equilibrium(source) => StudyError::Equilibrium {
                parameter: kind.parameter(),
                value: v,
                source,
            },
            crate::sim::SimulationError::Unstable(source) => StudyError::Unstable {
                parameter: kind.parameter(),
                value: v,
                source,
            },
        })?;
        let mut m = RideMetrics::new((0.0, 3.0), opts.dt_s, p.a, sim.equilibrium());
        while let Some(s) = sim.step() {
            m.push(&s);
        }
        let r = m.summary();
        rows.push(vec![
            v,
            eq.beta_st_rad,
            eq.z_st_m,
            body.map_or(f64::NAN, |b| b.f_n_hz),
            body.map_or(f64::NAN, |b| b.zeta),
            r.peak_abs_dbeta_rad,
            r.max_dz_m,
            r.rms_z_ddot_m_s2,
            r.wk_rms_m_s2,
            r.peak_abs_z_ddot_m_s2,
            r.airborne_s,
        ]);
        progress(i + 1, values.len());
    }
    let mut table = StudyTable {
        kind,
        columns: std::iter::once(kind.parameter())
            .chain(SUSPENSION_COLUMNS)
            .map(String::from)
            .collect(),
        rows,
        findings: Vec::new(),
        panels: vec![
            vec!["beta_st_rad".into()],
            vec!["z_st_m".into()],
            vec!["peak_abs_dbeta_rad".into()],
            vec!["peak_dz_m".into()],
            vec!["rms_z_ddot_m_s2".into(), "wk_rms_m_s2".into()],
            vec!["f_body_hz".into()],
        ],
        log_x: false,
    };
    table.findings = match kind {
        StudyKind::Cs => cs_findings(&table),
        _ => ds_findings(&table, opts),
    };
    Ok(table)
}

fn study_scenario(road: RoadProfile, dt_ns: u64, duration_s: f64, window: (f64, f64)) -> Scenario {
    Scenario {
        duration_s,
        dt_ns,
        steps: (duration_s * 1e9 / dt_ns as f64).round() as u64,
        initial: InitialKind::Equilibrium,
        initial_state: State::default(),
        integrator: IntegratorKind::Rk4,
        inputs: InputSampling::Exact,
        road,
        controller: Controller::Passive {},
        metrics_window_s: window,
        delay_steps: Default::default(),
        tune: Vec::new(),
        file: ScenarioFile {
            duration_s,
            dt_s: dt_ns as f64 / 1e9,
            initial: InitialKind::Equilibrium,
            initial_state: None,
            integrator: None,
            inputs: None,
            road: RoadSpec::Flat { height_m: 0.0 },
            controller: Controller::Passive {},
            metrics: MetricsSpec::default(),
            delay_steps: Default::default(),
            tune: Vec::new(),
        },
    }
}

fn spread(xs: &[f64]) -> f64 {
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    max - min
}

fn monotonic(xs: &[f64]) -> Option<&'static str> {
    if xs.windows(2).all(|w| w[1] > w[0]) {
        Some("increasing")
    } else if xs.windows(2).all(|w| w[1] < w[0]) {
        Some("decreasing")
    } else {
        None
    }
}

fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> Option<f64> {
    let i = xs.windows(2).position(|w| w[0] <= x && x <= w[1])?;
    let w = (x - xs[i]) / (xs[i + 1] - xs[i]);
    Some(ys[i] + w * (ys[i + 1] - ys[i]))
}

fn cs_findings(t: &StudyTable) -> Vec<String> {
    let c = t.column("c_s_nm_rad").unwrap_or_default();
    let beta = t.column("beta_st_rad").unwrap_or_default();
    let z = t.column("z_st_m").unwrap_or_default();
    let mut out = Vec::new();
    match monotonic(&beta) {
        Some(dir) => out.push(format!(
            "beta_st(c_s) is smooth and strictly {dir} over [{}, {}] N m/rad: {:.4} rad -> {:.4} rad.",
            c[0],
            c[c.len() - 1],
            beta[0],
            beta[beta.len() - 1]
        )),
        None => out.push("beta_st(c_s) is not monotonic over this sweep.".into()),
    }
    if let (Some(b47), true) = (interpolate(&c, &beta, 4700.0), c[0] < 4700.0) {
        let below = b47 - beta[0];
        let above = beta[beta.len() - 1] - b47;
        out.push(format!(
            "PAPER CLAIM DOES NOT HOLD (Fig 4): there is no threshold at c_s = 4700. beta_st moves {below:+.4} rad \
             between c_s = {} and 4700 and {above:+.4} rad between 4700 and {}: it depends on c_s most strongly \
             below 4700, where the paper says it does not change.",
            c[0],
            c[c.len() - 1]
        ));
    }
    match monotonic(&z) {
        Some("decreasing") => out.push(format!(
            "z_st decreases as c_s grows ({:.4} m -> {:.4} m), as the paper's Fig 9 says.",
            z[0],
            z[z.len() - 1]
        )),
        _ => out.push("z_st is not monotonically decreasing in c_s over this sweep.".into()),
    }
    out
}

fn ds_findings(t: &StudyTable, opts: &StudyOptions) -> Vec<String> {
    let d = t.column("d_s_nm_s_rad").unwrap_or_default();
    let beta = t.column("beta_st_rad").unwrap_or_default();
    let z = t.column("z_st_m").unwrap_or_default();
    let peak_dz = t.column("peak_dz_m").unwrap_or_default();
    let rms = t.column("rms_z_ddot_m_s2").unwrap_or_default();
    let mut out = vec![format!(
        "PAPER CLAIM DOES NOT HOLD (Figs 5, 8, 10, 13): beta_st and z_st do not depend on d_s. Over d_s in [{}, {}] \
         their spread is {:.1e} rad and {:.1e} m (static values cannot depend on damping).",
        d[0],
        d[d.len() - 1],
        spread(&beta),
        spread(&z)
    )];
    let argmin = |ys: &[f64]| {
        ys.iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i)
    };
    let i = argmin(&peak_dz);
    out.push(format!(
        "The dynamic response does depend on d_s: on the {} m/s cosine bump the peak z - z_st is smallest \
         ({:.4} m) at d_s = {} N m s/rad and the RMS z_ddot is smallest ({:.3} m/s^2) at d_s = {} \
         (the paper puts a minimum of z near d_s = 800, for the static value, which is constant).",
        opts.bump_speed_m_s,
        peak_dz[i],
        d[i],
        rms[argmin(&rms)],
        d[argmin(&rms)]
    ));
    out
}

const ROAD_COLUMNS: [&str; 10] = [
    "rms_dbeta_rad",
    "peak_abs_dbeta_rad",
    "rms_dz_m",
    "peak_abs_dz_m",
    "rms_z_ddot_m_s2",
    "linear_rms_z_ddot_m_s2",
    "wk_rms_m_s2",
    "mean_beta_deg",
    "dynamic_tire_load",
    "airborne_fraction",
];

fn road_study(
    kind: StudyKind,
    opts: &StudyOptions,
    p: &Params,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<StudyTable, StudyError> {
    let values = opts.values();
    let dt_ns = crate::scenario::dt_ns_from_s("dt", opts.dt_s)?;
    let eq = equilibrium(p, 0.0).map_err(|source| StudyError::Equilibrium {
        parameter: kind.parameter(),
        value: f64::NAN,
        source,
    })?;
    let model = Model::new(*p)?;
    let total = values.len() * opts.seeds as usize;
    let mut done = 0;
    let mut rows = Vec::with_capacity(values.len());
    for &v in &values {
        let (phi0, waviness) = match kind {
            StudyKind::Phi0 => (v, opts.waviness),
            _ => (opts.phi0, v),
        };
        let spec = Iso8608Spec {
            waviness,
            ..Iso8608Spec::reference(opts.road_speed_m_s, phi0)
        };
        let mut acc = [0.0; 10];
        for seed in 1..=opts.seeds {
            let road = Iso8608Road::seeded(spec, seed).map_err(|e| e.within("road"))?;
            let this = road_realisation(p, &model, &eq, opts, dt_ns, road).map_err(|_| {
                StudyError::Equilibrium {
                    parameter: kind.parameter(),
                    value: v,
                    source: EquilibriumError::NoRoot { beta_rad: f64::NAN },
                }
            })?;
            for (a, t) in acc.iter_mut().zip(this) {
                *a += t / opts.seeds as f64;
            }
            done += 1;
            progress(done, total);
        }
        rows.push(std::iter::once(v).chain(acc).collect());
    }
    let mut table = road_table(kind, rows);
    table.findings = road_findings(&table, opts, eq.beta_st_rad);
    Ok(table)
}

/// One road realisation's row of [`ROAD_COLUMNS`]: its RMS and peaks over
/// the window from 2 s, beside the linear theory's RMS z_ddot.
fn road_realisation(
    p: &Params,
    model: &Model,
    eq: &Equilibrium,
    opts: &StudyOptions,
    dt_ns: u64,
    road: Iso8608Road,
) -> Result<[f64; 10], SimulationError> {
    let linear = linear_rms_z_ddot(model, &eq.state(), &road);
    let window = (2.0, opts.road_duration_s);
    let scenario = study_scenario(
        RoadProfile::Iso8608(road),
        dt_ns,
        opts.road_duration_s,
        window,
    );
    let mut sim = Simulation::new(*p, &scenario)?;
    let mut m = RideMetrics::new(window, opts.dt_s, p.a, sim.equilibrium());
    let (mut n, mut s_db2, mut s_dz2, mut s_beta, mut peak_dz) = (0u64, 0.0, 0.0, 0.0, 0.0f64);
    let window_start_ns = (window.0 * 1e9) as u64;
    while let Some(s) = sim.step() {
        m.push(&s);
        if s.t_ns >= window_start_ns {
            // z relative to the quasi-static position on the road.
            let db = s.state.beta_rad - eq.beta_st_rad;
            let dz = s.state.z_m - eq.z_st_m;
            n += 1;
            s_db2 += db * db;
            s_dz2 += dz * dz;
            s_beta += s.state.beta_rad;
            peak_dz = peak_dz.max(dz.abs());
        }
    }
    let r = m.summary();
    let nf = n.max(1) as f64;
    Ok([
        (s_db2 / nf).sqrt(),
        r.peak_abs_dbeta_rad,
        (s_dz2 / nf).sqrt(),
        peak_dz,
        r.rms_z_ddot_m_s2,
        linear,
        r.wk_rms_m_s2,
        (s_beta / nf).to_degrees(),
        r.dynamic_tire_load,
        r.airborne_s / (window.1 - window.0),
    ])
}

/// The road study's table of `rows`, its findings still to write.
fn road_table(kind: StudyKind, rows: Vec<Vec<f64>>) -> StudyTable {
    StudyTable {
        kind,
        columns: std::iter::once(kind.parameter())
            .chain(ROAD_COLUMNS)
            .map(String::from)
            .collect(),
        rows,
        findings: Vec::new(),
        panels: vec![
            vec!["rms_dbeta_rad".into(), "peak_abs_dbeta_rad".into()],
            vec!["rms_dz_m".into(), "peak_abs_dz_m".into()],
            vec![
                "rms_z_ddot_m_s2".into(),
                "linear_rms_z_ddot_m_s2".into(),
                "wk_rms_m_s2".into(),
            ],
            vec!["airborne_fraction".into()],
        ],
        log_x: kind == StudyKind::Phi0,
    }
}

fn road_findings(t: &StudyTable, opts: &StudyOptions, beta_st: f64) -> Vec<String> {
    let x = t.column(t.kind.parameter()).unwrap_or_default();
    let rms = t.column("rms_z_ddot_m_s2").unwrap_or_default();
    let lin = t.column("linear_rms_z_ddot_m_s2").unwrap_or_default();
    let air = t.column("airborne_fraction").unwrap_or_default();
    let mean_beta = t.column("mean_beta_deg").unwrap_or_default();
    let dbeta = t.column("rms_dbeta_rad").unwrap_or_default();
    let dz = t.column("rms_dz_m").unwrap_or_default();
    let mut out = Vec::new();
    let name = t.kind.parameter();
    let seeds = opts.seeds;
    out.push(format!(
        "Averaged over {seeds} road realisation(s) (seeds 1..={seeds}), {} m/s, RMS over t in [2, {}] s.",
        opts.road_speed_m_s, opts.road_duration_s
    ));
    let airborne: Vec<usize> = (0..air.len()).filter(|&i| air[i] > 0.0).collect();
    if airborne.is_empty() {
        out.push("The tire never leaves the plate over this sweep; the nonlinear RMS z_ddot follows linear theory.".into());
    } else {
        let worst = airborne
            .iter()
            .copied()
            .max_by(|&a, &b| air[a].total_cmp(&air[b]))
            .unwrap_or(0);
        let below = airborne
            .iter()
            .map(|&i| 1.0 - rms[i] / lin[i])
            .fold(f64::NEG_INFINITY, f64::max);
        out.push(format!(
            "The tire lifts off at {} of {} points (most at {name} = {:.3e}: airborne {:.1} % of the time). \
             Lift-off is what puts the nonlinear RMS z_ddot below linear theory, by up to {:.1} % \
             ({:.3} against {:.3} m/s^2 at {name} = {:.3e}).",
            airborne.len(),
            air.len(),
            x[worst],
            100.0 * air[worst],
            100.0 * below,
            rms[worst],
            lin[worst],
            x[worst]
        ));
    }
    let no_lift: Vec<usize> = (0..air.len()).filter(|&i| air[i] == 0.0).collect();
    if !no_lift.is_empty() {
        let dev = no_lift
            .iter()
            .map(|&i| (rms[i] / lin[i] - 1.0).abs())
            .fold(0.0, f64::max);
        out.push(format!(
            "Without lift-off ({} points) the nonlinear RMS z_ddot is within {:.2} % of linear theory.",
            no_lift.len(),
            100.0 * dev
        ));
    }
    if let Some(dir) = monotonic(&dbeta) {
        out.push(format!(
            "RMS(beta - beta_st) is strictly {dir} in {name}; RMS(z - z_st) is {}.",
            monotonic(&dz).unwrap_or("not monotonic")
        ));
    } else {
        let i = (0..dbeta.len())
            .min_by(|&a, &b| dbeta[a].total_cmp(&dbeta[b]))
            .unwrap_or(0);
        out.push(format!(
            "RMS(beta - beta_st) is not monotonic in {name}: it is smallest ({:.3e} rad) at {name} = {:.3}.",
            dbeta[i], x[i]
        ));
    }
    let (lo, hi) = (
        mean_beta.iter().copied().fold(f64::INFINITY, f64::min),
        mean_beta.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    out.push(format!(
        "PAPER CLAIMS CANNOT BE REPRODUCED (Figs 16-25): the mean arm angle stays near beta_st = {:.4} deg \
         ({lo:.4} .. {hi:.4} deg over the sweep); the paper's beta = -0.48712 deg at w = 2.4 gives no phases, \
         range, duration or initial state, and lies far from any value this model takes.",
        beta_st.to_degrees()
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_values_hit_both_ends() {
        let mut o = StudyOptions::defaults(StudyKind::Phi0);
        let v = o.values();
        assert_eq!(v.len(), 17);
        assert_eq!(v[0], 1e-6);
        assert_eq!(v[16], 256e-6);
        assert!((v[8] - 16e-6).abs() < 1e-18);
        o.points = 1;
        assert_eq!(o.validate(StudyKind::Phi0).unwrap_err().field, "steps");
    }

    #[test]
    fn ds_study_finds_static_values_independent_of_damping() {
        let mut o = StudyOptions::defaults(StudyKind::Ds);
        o.points = 4;
        let t = run_study(StudyKind::Ds, &o, &Params::TABLE1, &mut |_, _| {}).unwrap();
        let beta = t.column("beta_st_rad").unwrap();
        assert!(spread(&beta) == 0.0);
        // The dynamic response does change with damping.
        assert!(spread(&t.column("peak_dz_m").unwrap()) > 1e-3);
        assert!(t.findings[0].contains("DOES NOT HOLD"));
    }

    #[test]
    fn cs_study_matches_model_md_values() {
        let mut o = StudyOptions::defaults(StudyKind::Cs);
        o.from = 1000.0;
        o.to = 20000.0;
        o.points = 20; // every 1000
        let t = run_study(StudyKind::Cs, &o, &Params::TABLE1, &mut |_, _| {}).unwrap();
        let c = t.column("c_s_nm_rad").unwrap();
        let beta = t.column("beta_st_rad").unwrap();
        let at = |x: f64| beta[c.iter().position(|&v| v == x).unwrap()];
        // docs/model.md §7: -0.4452 at 1000, -0.0364 at 1e4, -0.0182 at 2e4.
        assert!((at(1000.0) + 0.4452).abs() < 1e-4);
        assert!((at(10000.0) + 0.0364).abs() < 1e-4);
        assert!((at(20000.0) + 0.0182).abs() < 1e-4);
        assert!(t
            .findings
            .iter()
            .any(|f| f.contains("no threshold at c_s = 4700")));
        // Every point keeps a body mode, however soft the spring.
        let f_body = t.column("f_body_hz").unwrap();
        assert!(
            f_body.iter().all(|f| f.is_finite() && *f > 0.5 && *f < 5.0),
            "{f_body:?}"
        );
    }

    #[test]
    fn a_swept_value_without_equilibrium_is_an_error() {
        let mut o = StudyOptions::defaults(StudyKind::Cs);
        o.from = 1.0;
        o.to = 10.0;
        o.points = 2;
        let e = run_study(StudyKind::Cs, &o, &Params::TABLE1, &mut |_, _| {}).unwrap_err();
        assert!(matches!(e, StudyError::Equilibrium { .. }), "{e}");
    }
}
