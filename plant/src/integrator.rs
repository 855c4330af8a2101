//! Fixed-step integrators (docs/model.md §12). `step` is infallible and does not
//! allocate; non-finite states are the caller's to detect.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::FieldError;
use crate::model::Model;
use crate::state::{StageInputs, State};

/// One fixed step of an explicit method.
pub trait Integrator {
    /// Advances `x` by `dt_s` with the stage inputs of that step.
    fn step(&self, model: &Model, x: &mut State, inputs: &StageInputs, dt_s: f64);
}

/// Classical 4-stage Runge-Kutta (the default).
#[derive(Debug, Clone, Copy, Default)]
pub struct Rk4;

/// Heun's method (explicit trapezoid, RK2).
#[derive(Debug, Clone, Copy, Default)]
pub struct Heun;

/// Semi-implicit (symplectic) Euler: velocities first, then positions and
/// `delta` with the new velocities.
#[derive(Debug, Clone, Copy, Default)]
pub struct SemiImplicitEuler;

impl Integrator for Rk4 {
    #[inline]
    fn step(&self, model: &Model, x: &mut State, inp: &StageInputs, dt_s: f64) {
        let h2 = 0.5 * dt_s;
        let k1 = model.derivatives(x, &inp.start);
        let k2 = model.derivatives(&x.advanced(&k1, h2), &inp.mid);
        let k3 = model.derivatives(&x.advanced(&k2, h2), &inp.mid);
        let k4 = model.derivatives(&x.advanced(&k3, dt_s), &inp.end);
        let h6 = dt_s / 6.0;
        let comb = |a: f64, b: f64, c: f64, d: f64| h6 * (a + 2.0 * (b + c) + d);
        x.z_m += comb(k1.z_dot, k2.z_dot, k3.z_dot, k4.z_dot);
        x.beta_rad += comb(k1.beta_dot, k2.beta_dot, k3.beta_dot, k4.beta_dot);
        x.phi_rad += comb(k1.phi_dot, k2.phi_dot, k3.phi_dot, k4.phi_dot);
        x.z_dot_m_s += comb(k1.z_ddot, k2.z_ddot, k3.z_ddot, k4.z_ddot);
        x.beta_dot_rad_s += comb(k1.beta_ddot, k2.beta_ddot, k3.beta_ddot, k4.beta_ddot);
        x.phi_dot_rad_s += comb(k1.phi_ddot, k2.phi_ddot, k3.phi_ddot, k4.phi_ddot);
        x.delta_m += comb(k1.delta_dot, k2.delta_dot, k3.delta_dot, k4.delta_dot);
    }
}

impl Integrator for Heun {
    #[inline]
    fn step(&self, model: &Model, x: &mut State, inp: &StageInputs, dt_s: f64) {
        let k1 = model.derivatives(x, &inp.start);
        let k2 = model.derivatives(&x.advanced(&k1, dt_s), &inp.end);
        let h2 = 0.5 * dt_s;
        x.z_m += h2 * (k1.z_dot + k2.z_dot);
        x.beta_rad += h2 * (k1.beta_dot + k2.beta_dot);
        x.phi_rad += h2 * (k1.phi_dot + k2.phi_dot);
        x.z_dot_m_s += h2 * (k1.z_ddot + k2.z_ddot);
        x.beta_dot_rad_s += h2 * (k1.beta_ddot + k2.beta_ddot);
        x.phi_dot_rad_s += h2 * (k1.phi_ddot + k2.phi_ddot);
        x.delta_m += h2 * (k1.delta_dot + k2.delta_dot);
    }
}

impl Integrator for SemiImplicitEuler {
    #[inline]
    fn step(&self, model: &Model, x: &mut State, inp: &StageInputs, dt_s: f64) {
        let d = model.derivatives(x, &inp.start);
        x.z_dot_m_s += dt_s * d.z_ddot;
        x.beta_dot_rad_s += dt_s * d.beta_ddot;
        x.phi_dot_rad_s += dt_s * d.phi_ddot;
        // delta's rate depends on the velocities: take it with the new ones,
        // at the old positions.
        let delta_dot = model.delta_rate(x, inp.start.u_m);
        x.z_m += dt_s * x.z_dot_m_s;
        x.beta_rad += dt_s * x.beta_dot_rad_s;
        x.phi_rad += dt_s * x.phi_dot_rad_s;
        x.delta_m += dt_s * delta_dot;
    }
}

/// The integrator chosen by name (`rk4`, `heun`, `semi_implicit_euler`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntegratorKind {
    /// [`Rk4`].
    #[default]
    Rk4,
    /// [`Heun`].
    Heun,
    /// [`SemiImplicitEuler`].
    SemiImplicitEuler,
}

impl IntegratorKind {
    /// Every kind, in the order the docs list them.
    pub const ALL: [IntegratorKind; 3] = [
        IntegratorKind::Rk4,
        IntegratorKind::Heun,
        IntegratorKind::SemiImplicitEuler,
    ];

    /// The name used in files and flags.
    pub fn name(self) -> &'static str {
        match self {
            IntegratorKind::Rk4 => "rk4",
            IntegratorKind::Heun => "heun",
            IntegratorKind::SemiImplicitEuler => "semi_implicit_euler",
        }
    }
}

impl Integrator for IntegratorKind {
    #[inline]
    fn step(&self, model: &Model, x: &mut State, inputs: &StageInputs, dt_s: f64) {
        match self {
            IntegratorKind::Rk4 => Rk4.step(model, x, inputs, dt_s),
            IntegratorKind::Heun => Heun.step(model, x, inputs, dt_s),
            IntegratorKind::SemiImplicitEuler => SemiImplicitEuler.step(model, x, inputs, dt_s),
        }
    }
}

impl fmt::Display for IntegratorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for IntegratorKind {
    type Err = FieldError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        IntegratorKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                FieldError::text("integrator", s, "one of rk4, heun, semi_implicit_euler")
            })
    }
}
