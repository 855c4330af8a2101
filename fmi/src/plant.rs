//! The plant as an FMU model: `qrm_plant::Plant` stepped over the
//! communication step, the plate held to first order and the torque to zero
//! order from the inputs set at its start, as in a lockstep run, so the
//! trajectory is `qrm simulate --inputs sampled`'s bit for bit.

use qrm_plant::columns;
use qrm_plant::{
    check_step_stability, equilibrium_with_torque, hold_stages, initial_state, Controller, Inputs,
    IntegratorKind, InternalInputs, Model, Params, Plant, Sample, Scenario, StageInputs, State,
};

use crate::model::{CoSimModel, ModelError, Restorer, Saver};
use crate::variable::{fmi_unit, unit_of_key, Causality, Kind, Variability, Variable};

/// Value references: the time, the rover's parameters from 1 in the rover
/// file's order, the run's settings, the inputs, the outputs.
pub mod vr {
    /// Simulation time.
    pub const TIME: u32 = 0;
    /// The first rover parameter (`g_m_s2`).
    pub const ROVER: u32 = 1;
    /// The internal step.
    pub const DT_S: u32 = 40;
    /// The integrator.
    pub const INTEGRATOR: u32 = 41;
    /// The torque the start equilibrium is found for.
    pub const INITIAL_TORQUE_NM: u32 = 42;
    /// The plate's height the start equilibrium stands on (plate inputs only).
    pub const INITIAL_U_M: u32 = 43;
    /// The plate's velocity at the start (plate inputs only).
    pub const INITIAL_U_DOT_M_S: u32 = 44;
    /// Plate displacement.
    pub const U_M: u32 = 50;
    /// Plate velocity.
    pub const U_DOT_M_S: u32 = 51;
    /// Active torque on the arm.
    pub const T_A_NM: u32 = 52;
    /// The first state output (`z_m`); the state in `State::to_array`'s order.
    pub const STATE: u32 = 100;
    /// The first of the outputs `columns::OUTPUTS` lists.
    pub const OUTPUTS: u32 = 110;
    /// The tire touches the plate.
    pub const CONTACT: u32 = 120;
    /// The tire slides.
    pub const SLIP: u32 = 121;
}

/// How the plant FMU is made: the defaults of its parameters and where its
/// road comes from.
#[derive(Debug, Clone)]
pub struct PlantSpec {
    /// The rover (the parameters' start values).
    pub rover: Params,
    /// The internal step's start value \[s\].
    pub dt_s: f64,
    /// The integrator's start value.
    pub integrator: IntegratorKind,
    /// A road baked in (no plate inputs); `None`: the plate is an input.
    pub scenario: Option<Scenario>,
    /// The default experiment's length \[s\].
    pub duration_s: f64,
}

/// The integrator's code in the `integrator` parameter.
pub fn integrator_code(kind: IntegratorKind) -> i32 {
    IntegratorKind::ALL
        .iter()
        .position(|k| *k == kind)
        .map_or(0, |i| i as i32)
}

fn integrator_of(code: i32) -> IntegratorKind {
    IntegratorKind::ALL
        .get(code.clamp(0, 2) as usize)
        .copied()
        .unwrap_or_default()
}

fn rover_parameters(spec: &PlantSpec, out: &mut Vec<Variable>) {
    for (i, key) in Params::keys().into_iter().enumerate() {
        let (lo, hi) = Params::range_of(key).unwrap_or((f64::MIN, f64::MAX));
        let start = spec.rover.get(key).unwrap_or(0.0);
        out.push(
            Variable::real(
                key,
                vr::ROVER + i as u32,
                Causality::Parameter,
                unit_of_key(key),
                format!("rover parameter {key} (the rover file's key)"),
            )
            .start(start)
            .range(lo, hi),
        );
    }
}

fn run_parameters(spec: &PlantSpec, out: &mut Vec<Variable>) {
    out.push(
        Variable::real(
            "dt_s",
            vr::DT_S,
            Causality::Parameter,
            Some("s"),
            "internal step; every communication step is a whole number of them",
        )
        .start(spec.dt_s)
        .range(1e-6, 0.1),
    );
    out.push(Variable {
        name: "integrator",
        vr: vr::INTEGRATOR,
        causality: Causality::Parameter,
        variability: Variability::Fixed,
        kind: Kind::Integer {
            start: Some(integrator_code(spec.integrator)),
            min: Some(0),
            max: Some(2),
        },
        description: "0 rk4, 1 heun, 2 semi_implicit_euler".into(),
        feedthrough: Vec::new(),
    });
    out.push(
        Variable::real(
            "initial_torque_nm",
            vr::INITIAL_TORQUE_NM,
            Causality::Parameter,
            Some("N.m"),
            "the constant torque the start equilibrium is found for",
        )
        .start(0.0)
        .range(-1e6, 1e6),
    );
    if spec.scenario.is_none() {
        out.push(
            Variable::real(
                "initial_u_m",
                vr::INITIAL_U_M,
                Causality::Parameter,
                Some("m"),
                "the plate height the start equilibrium stands on (z = z_st + initial_u_m)",
            )
            .start(0.0)
            .range(-10.0, 10.0),
        );
        out.push(
            Variable::real(
                "initial_u_dot_m_s",
                vr::INITIAL_U_DOT_M_S,
                Causality::Parameter,
                Some("m/s"),
                "the plate velocity at the start (z_dot = initial_u_dot_m_s)",
            )
            .start(0.0)
            .range(-1e3, 1e3),
        );
    }
}

/// The plate and torque: inputs, or for a baked road the plate as outputs.
fn input_variables(baked: bool, out: &mut Vec<Variable>) {
    let [u, u_dot, t_a] = columns::INPUTS;
    let plate = if baked {
        Causality::Output
    } else {
        Causality::Input
    };
    let ranges = [(-10.0, 10.0), (-1e3, 1e3), (-1e6, 1e6)];
    for (i, (c, causality)) in [(u, plate), (u_dot, plate), (t_a, Causality::Input)]
        .into_iter()
        .enumerate()
    {
        let doc = match (i, baked) {
            (0 | 1, true) => format!(
                "{} (the baked road, sampled at the communication point)",
                c.doc
            ),
            (0 | 1, false) => format!(
                "{} (held to first order with u_dot_m_s over the step)",
                c.doc
            ),
            _ => format!("{} (held over the step)", c.doc),
        };
        let v = Variable::real(c.name, vr::U_M + i as u32, causality, fmi_unit(c.unit), doc);
        out.push(match causality {
            Causality::Input => v.start(0.0).range(ranges[i].0, ranges[i].1),
            _ => v.feeds_through(&[]),
        });
    }
}

fn output_variables(inputs: &[u32], out: &mut Vec<Variable>) {
    for (i, c) in columns::STATE.iter().enumerate() {
        out.push(Variable::real(
            c.name,
            vr::STATE + i as u32,
            Causality::Output,
            fmi_unit(c.unit),
            c.doc,
        ));
    }
    for (i, c) in columns::OUTPUTS.iter().enumerate() {
        out.push(
            Variable::real(
                c.name,
                vr::OUTPUTS + i as u32,
                Causality::Output,
                fmi_unit(c.unit),
                c.doc,
            )
            .feeds_through(inputs),
        );
    }
    for (name, vr, doc) in [
        (
            "contact",
            vr::CONTACT,
            "the tire touches the plate (F_z > 0)",
        ),
        ("slip", vr::SLIP, "the tire slides (|F_x| at mu F_z)"),
    ] {
        out.push(Variable {
            name,
            vr,
            causality: Causality::Output,
            variability: Variability::Discrete,
            kind: Kind::Boolean,
            description: doc.into(),
            feedthrough: inputs.to_vec(),
        });
    }
}

/// The plant FMU's variables, in the XML's order.
pub fn variables(spec: &PlantSpec) -> Vec<Variable> {
    let baked = spec.scenario.is_some();
    let mut out = vec![Variable::real(
        "time",
        vr::TIME,
        Causality::Independent,
        Some("s"),
        "simulation time",
    )];
    rover_parameters(spec, &mut out);
    run_parameters(spec, &mut out);
    input_variables(baked, &mut out);
    let inputs: Vec<u32> = out
        .iter()
        .filter(|v| v.causality == Causality::Input)
        .map(|v| v.vr)
        .collect();
    output_variables(&inputs, &mut out);
    out
}

/// The settings the parameters give, as set.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Settings {
    params: Params,
    dt_s: f64,
    integrator: i32,
    initial_torque_nm: f64,
    initial_u_m: f64,
    initial_u_dot_m_s: f64,
}

/// The inputs as last set, and the step they were set at (the hold's origin).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Held {
    u_m: f64,
    u_dot_m_s: f64,
    t_a_nm: f64,
    since_step: u64,
}

/// The model once initialized.
#[derive(Debug, Clone)]
struct Running {
    plant: Plant,
    start_time_s: f64,
    /// The baked road on the internal step's grid.
    road: Option<InternalInputs>,
}

/// The plant FMU.
#[derive(Debug, Clone)]
pub struct PlantFmu {
    variables: Vec<Variable>,
    scenario: Option<Scenario>,
    defaults: Settings,
    settings: Settings,
    held: Held,
    running: Option<Running>,
    /// The sample at the current instant, made when first read.
    sample: Option<Sample>,
}

/// The mark at the head of a saved plant state.
const STATE_TAG: u64 = 0x716d_5f70_6c61_6e74;

impl PlantFmu {
    /// A plant FMU instance at its start values.
    pub fn new(spec: &PlantSpec) -> PlantFmu {
        let defaults = Settings {
            params: spec.rover,
            dt_s: spec.dt_s,
            integrator: integrator_code(spec.integrator),
            initial_torque_nm: 0.0,
            initial_u_m: 0.0,
            initial_u_dot_m_s: 0.0,
        };
        PlantFmu {
            variables: variables(spec),
            scenario: spec.scenario.clone(),
            defaults,
            settings: defaults,
            held: Held::default(),
            running: None,
            sample: None,
        }
    }

    fn dt_ns(&self) -> u64 {
        (self.settings.dt_s * 1e9).round() as u64
    }

    /// The baked scenario at the step the parameters set.
    fn scenario_at_dt(&self) -> Result<Option<Scenario>, ModelError> {
        let Some(s) = &self.scenario else {
            return Ok(None);
        };
        if s.dt_ns == self.dt_ns() {
            return Ok(Some(s.clone()));
        }
        s.with_dt(self.settings.dt_s)
            .map(Some)
            .map_err(|e| ModelError::Setup(format!("dt_s = {}: {e}", self.settings.dt_s)))
    }

    /// The start state: the static equilibrium (with `initial_torque_nm`) on
    /// the plate at `initial_u_m` moving at `initial_u_dot_m_s` (docs/model.md
    /// §10's quasi-static start), or the baked scenario's own start.
    fn start_state(&self, model: &Model, scenario: Option<&Scenario>) -> Result<State, ModelError> {
        let p = model.params();
        let t0 = self.settings.initial_torque_nm;
        let setup = |e: qrm_plant::EquilibriumError| ModelError::Setup(e.to_string());
        match scenario {
            Some(s) => {
                let mut s = s.clone();
                s.controller = Controller::Constant { torque_nm: t0 };
                initial_state(p, &s).map(|(x, _)| x).map_err(setup)
            }
            None => {
                let eq = equilibrium_with_torque(p, 0.0, t0).map_err(setup)?;
                Ok(State {
                    z_m: eq.z_st_m + self.settings.initial_u_m,
                    beta_rad: eq.beta_st_rad,
                    z_dot_m_s: self.settings.initial_u_dot_m_s,
                    ..State::default()
                })
            }
        }
    }

    fn build(&self, start_time_s: f64) -> Result<Running, ModelError> {
        let s = &self.settings;
        let dt_ns = qrm_plant::scenario::dt_ns_from_s("dt_s", s.dt_s)
            .map_err(|e| ModelError::Setup(e.to_string()))?;
        let model = Model::new(s.params).map_err(|e| ModelError::Setup(e.to_string()))?;
        let scenario = self.scenario_at_dt()?;
        let x0 = self.start_state(&model, scenario.as_ref())?;
        let integrator = integrator_of(s.integrator);
        // The plate at the start, as `Setup::new` checks it.
        let (u_m, u_dot_m_s) = match &scenario {
            Some(sc) => {
                let r0 = sc.road.sample(0.0);
                (r0.u_m, r0.u_dot_m_s)
            }
            None => (s.initial_u_m, s.initial_u_dot_m_s),
        };
        let at_start = Inputs {
            u_m,
            u_dot_m_s,
            t_a_nm: 0.0,
        };
        check_step_stability(&model, integrator, &x0, &at_start, dt_ns as f64 / 1e9)
            .map_err(|e| ModelError::Setup(e.to_string()))?;
        let road = scenario
            .map(|sc| InternalInputs::new(&sc.road, Controller::Passive {}, sc.inputs, dt_ns));
        Ok(Running {
            plant: Plant::new(model, integrator, dt_ns, x0),
            start_time_s,
            road,
        })
    }

    /// The plate at the start of step `k` and the stage inputs over it.
    fn stage_inputs(&mut self, k: u64) -> StageInputs {
        let held = self.held;
        let Some(run) = self.running.as_mut() else {
            return StageInputs::constant(Inputs::default());
        };
        if let Some(road) = run.road.as_mut() {
            return StageInputs::from_road(road.road_stages(k), held.t_a_nm);
        }
        let dt_s = run.plant.dt_s();
        let u_m = if k == held.since_step {
            held.u_m
        } else {
            held.u_m + held.u_dot_m_s * ((k - held.since_step) as f64 * dt_s)
        };
        StageInputs::from_road(hold_stages(u_m, held.u_dot_m_s, dt_s), held.t_a_nm)
    }

    /// The sample at the current instant (state, inputs, outputs), made when
    /// first read and kept until a value is set or a step taken. Before
    /// initialization ends it is the sample the model would start with now.
    fn current(&mut self) -> Result<Sample, ModelError> {
        if let Some(s) = self.sample {
            return Ok(s);
        }
        let sample = match self.running.as_ref().map(|r| r.plant.step_index()) {
            Some(k) => {
                let stage = self.stage_inputs(k);
                self.running.as_ref().map(|r| r.plant.sample(&stage.start))
            }
            None => {
                let mut start = self.clone();
                start.running = Some(self.build(0.0)?);
                start.current().ok()
            }
        };
        self.sample = sample;
        sample.ok_or_else(|| ModelError::Setup("no sample at the current instant".into()))
    }

    fn parameter(&self, vr: u32) -> Option<f64> {
        let s = &self.settings;
        match vr {
            vr::DT_S => Some(s.dt_s),
            vr::INITIAL_TORQUE_NM => Some(s.initial_torque_nm),
            vr::INITIAL_U_M => Some(s.initial_u_m),
            vr::INITIAL_U_DOT_M_S => Some(s.initial_u_dot_m_s),
            v if (vr::ROVER..vr::ROVER + 18).contains(&v) => {
                s.params.get(Params::keys()[(v - vr::ROVER) as usize])
            }
            _ => None,
        }
    }
}

/// A saved state's values within what the FMU could have reached: a state
/// made of other bytes is refused, not stepped.
fn check_saved(
    s: &Settings,
    h: &Held,
    running: Option<(f64, u64, &State)>,
) -> Result<(), ModelError> {
    let bad = |what: String| Err(ModelError::State(format!("the saved state's {what}")));
    if !(0..=2).contains(&s.integrator) {
        return bad(format!("integrator {} is not 0, 1 or 2", s.integrator));
    }
    for (name, v, bound) in [
        ("dt_s", s.dt_s, 0.1),
        ("initial_torque_nm", s.initial_torque_nm, 1e6),
        ("initial_u_m", s.initial_u_m, 10.0),
        ("initial_u_dot_m_s", s.initial_u_dot_m_s, 1e3),
        ("u_m", h.u_m, 10.0),
        ("u_dot_m_s", h.u_dot_m_s, 1e3),
        ("t_a_nm", h.t_a_nm, 1e6),
    ] {
        if !(v.is_finite() && v.abs() <= bound) {
            return bad(format!("{name} = {v} is out of range"));
        }
    }
    if let Some((start_time_s, step, x)) = running {
        if !start_time_s.is_finite() || step > 1 << 53 || h.since_step > step {
            return bad(format!(
                "time (start {start_time_s} s, step {step}, hold from step {})",
                h.since_step
            ));
        }
        if !x.to_array().iter().all(|v| v.is_finite()) {
            return bad("state is not finite".into());
        }
    } else if h.since_step != 0 {
        return bad("hold is from a step of an uninitialized FMU".into());
    }
    Ok(())
}

fn sample_value(s: &Sample, vr: u32) -> f64 {
    let o = &s.outputs;
    match vr {
        vr::U_M => s.inputs.u_m,
        vr::U_DOT_M_S => s.inputs.u_dot_m_s,
        vr::T_A_NM => s.inputs.t_a_nm,
        v if (vr::STATE..vr::STATE + 7).contains(&v) => {
            s.state.to_array()[(v - vr::STATE) as usize]
        }
        v if (vr::OUTPUTS..vr::OUTPUTS + 7).contains(&v) => [
            o.fz_n,
            o.fx_n,
            o.z_ddot_m_s2,
            o.beta_ddot_rad_s2,
            o.r_s_m,
            o.v_p_m_s,
            o.t_s_nm,
        ][(v - vr::OUTPUTS) as usize],
        _ => f64::NAN,
    }
}

impl CoSimModel for PlantFmu {
    fn variables(&self) -> &[Variable] {
        &self.variables
    }

    fn set_real(&mut self, vr: u32, value: f64) {
        self.sample = None;
        let step = self.running.as_ref().map_or(0, |r| r.plant.step_index());
        let s = &mut self.settings;
        match vr {
            vr::DT_S => s.dt_s = value,
            vr::INITIAL_TORQUE_NM => s.initial_torque_nm = value,
            vr::INITIAL_U_M => s.initial_u_m = value,
            vr::INITIAL_U_DOT_M_S => s.initial_u_dot_m_s = value,
            vr::U_M | vr::U_DOT_M_S => {
                // A new plate value starts a new hold from this instant.
                if self.held.since_step != step {
                    let now = self.current().map(|c| c.inputs);
                    if let Ok(now) = now {
                        self.held.u_m = now.u_m;
                    }
                    self.held.since_step = step;
                    self.sample = None;
                }
                if vr == vr::U_M {
                    self.held.u_m = value;
                } else {
                    self.held.u_dot_m_s = value;
                }
            }
            vr::T_A_NM => self.held.t_a_nm = value,
            v if (vr::ROVER..vr::ROVER + 18).contains(&v) => {
                let key = Params::keys()[(v - vr::ROVER) as usize];
                // The table's range was checked already; `set` checks again.
                let _ = s.params.set(key, value);
            }
            _ => {}
        }
    }

    fn get_real(&mut self, vr: u32) -> f64 {
        if vr == vr::TIME {
            return self.time_s();
        }
        if let Some(p) = self.parameter(vr) {
            return p;
        }
        match (self.current(), vr) {
            (Ok(s), _) => sample_value(&s, vr),
            // Parameters without a start state: the inputs as set.
            (Err(_), vr::U_M) => self.held.u_m,
            (Err(_), vr::U_DOT_M_S) => self.held.u_dot_m_s,
            (Err(_), vr::T_A_NM) => self.held.t_a_nm,
            (Err(_), _) => f64::NAN,
        }
    }

    fn set_integer(&mut self, vr: u32, value: i32) {
        self.sample = None;
        if vr == vr::INTEGRATOR {
            self.settings.integrator = value;
        }
    }

    fn get_integer(&mut self, vr: u32) -> i32 {
        match vr {
            vr::INTEGRATOR => self.settings.integrator,
            _ => 0,
        }
    }

    fn get_boolean(&mut self, vr: u32) -> bool {
        let Ok(s) = self.current() else {
            return false;
        };
        match vr {
            vr::CONTACT => s.outputs.contact,
            vr::SLIP => s.outputs.slip,
            _ => false,
        }
    }

    fn outputs_ready(&mut self) -> Result<(), ModelError> {
        self.current().map(|_| ())
    }

    fn initialized(&self) -> bool {
        self.running.is_some()
    }

    fn initialize(&mut self, start_time_s: f64) -> Result<(), ModelError> {
        self.running = Some(self.build(start_time_s)?);
        self.held.since_step = 0;
        self.sample = None;
        Ok(())
    }

    fn do_step(&mut self, h_s: f64) -> Result<(), ModelError> {
        let Some(run) = self.running.as_ref() else {
            return Err(ModelError::Step("the FMU is not initialized".into()));
        };
        let dt_s = run.plant.dt_s();
        let n = (h_s / dt_s).round();
        if !(n >= 1.0 && (n * dt_s - h_s).abs() <= 1e-6 * dt_s && n <= 1e9) {
            return Err(ModelError::Step(format!(
                "communicationStepSize = {h_s} s is not a whole number (>= 1) of the internal step dt_s = {dt_s} s"
            )));
        }
        for _ in 0..n as u64 {
            let Some(k) = self.running.as_ref().map(|r| r.plant.step_index()) else {
                break;
            };
            let stage = self.stage_inputs(k);
            if let Some(run) = self.running.as_mut() {
                run.plant.advance(&stage);
                let x = run.plant.state();
                if !x.to_array().iter().all(|v| v.is_finite()) {
                    self.sample = None;
                    return Err(ModelError::Diverged(format!(
                        "the state is no longer finite after step {k} (t = {} s): {x:?}",
                        k as f64 * dt_s
                    )));
                }
            }
        }
        self.sample = None;
        Ok(())
    }

    fn time_s(&self) -> f64 {
        self.running.as_ref().map_or(0.0, |r| {
            r.start_time_s + r.plant.step_index() as f64 * r.plant.dt_s()
        })
    }

    fn reset(&mut self) {
        self.settings = self.defaults;
        self.held = Held::default();
        self.running = None;
        self.sample = None;
    }

    fn save(&self) -> Vec<u8> {
        let mut w = Saver::default();
        w.u64(STATE_TAG);
        let s = &self.settings;
        for key in Params::keys() {
            w.f64(s.params.get(key).unwrap_or(f64::NAN));
        }
        w.f64(s.dt_s)
            .u64(s.integrator as u64)
            .f64(s.initial_torque_nm)
            .f64(s.initial_u_m)
            .f64(s.initial_u_dot_m_s);
        let h = &self.held;
        w.f64(h.u_m)
            .f64(h.u_dot_m_s)
            .f64(h.t_a_nm)
            .u64(h.since_step);
        match &self.running {
            None => {
                w.u64(0);
            }
            Some(r) => {
                w.u64(1).f64(r.start_time_s).u64(r.plant.step_index());
                for v in r.plant.state().to_array() {
                    w.f64(v);
                }
            }
        }
        w.0
    }

    fn restore(&mut self, saved: &[u8]) -> Result<(), ModelError> {
        let mut r = Restorer::new(saved, STATE_TAG)?;
        let mut settings = self.defaults;
        for key in Params::keys() {
            let v = r.f64()?;
            settings
                .params
                .set(key, v)
                .map_err(|e| ModelError::State(e.to_string()))?;
        }
        settings.dt_s = r.f64()?;
        settings.integrator = r.u64()? as i32;
        settings.initial_torque_nm = r.f64()?;
        settings.initial_u_m = r.f64()?;
        settings.initial_u_dot_m_s = r.f64()?;
        let held = Held {
            u_m: r.f64()?,
            u_dot_m_s: r.f64()?,
            t_a_nm: r.f64()?,
            since_step: r.u64()?,
        };
        let running = match r.u64()? {
            0 => None,
            _ => {
                let start_time_s = r.f64()?;
                let step = r.u64()?;
                let mut x = [0.0; 7];
                for v in &mut x {
                    *v = r.f64()?;
                }
                Some((start_time_s, step, State::from_array(x)))
            }
        };
        r.done()?;
        check_saved(
            &settings,
            &held,
            running.as_ref().map(|(t, k, x)| (*t, *k, x)),
        )?;
        let mut next = self.clone();
        next.settings = settings;
        next.held = held;
        next.sample = None;
        next.running = match running {
            None => None,
            Some((start_time_s, step, x)) => {
                let built = next.build(start_time_s)?;
                let p = built.plant;
                Some(Running {
                    plant: Plant::resume(p.model().clone(), p.integrator(), p.dt_ns(), step, x),
                    ..built
                })
            }
        };
        *self = next;
        Ok(())
    }
}
