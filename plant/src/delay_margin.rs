//! The linear delay margin (docs/model.md §14): the rover linearized at its
//! static equilibrium, discretized exactly over one step (zero-order hold of
//! the torque), closed with the controller's own linearization through a
//! delay of N steps, and the spectral radius of that loop against N.
//!
//! The wheel angle phi is cyclic (no force depends on it): its root is
//! exactly 1 in discrete time whatever the loop, so it is left out, as the
//! modes `qrm equilibrium` prints leave it out.

use nalgebra::{DMatrix, SMatrix};
use serde::Serialize;

use crate::control::Controller;
use crate::equilibrium::{equilibrium_with_torque, EquilibriumError};
use crate::error::FieldError;
use crate::linearize::{jacobian, torque_input_column};
use crate::model::Model;
use crate::params::Params;
use crate::state::{Inputs, State};

/// The state index of the cyclic wheel angle.
const PHI: usize = 2;
/// States kept: all but phi.
const N_X: usize = 6;

/// Why the delay margin could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum DelayMarginError {
    /// The rover is not valid.
    #[error("DelayMarginError::Params: {0}")]
    Params(#[from] FieldError),
    /// No static equilibrium to linearize about.
    #[error("DelayMarginError::Equilibrium: {0}")]
    Equilibrium(#[from] EquilibriumError),
    /// The step is not a positive finite number.
    #[error("DelayMarginError::Step: dt = {0} s is not allowed: must be > 0 and finite")]
    Step(f64),
}

/// The discretized rover and its controller's linear gain.
#[derive(Debug, Clone)]
pub struct DelayedLoop {
    /// Step \[s\].
    pub dt_s: f64,
    /// x_{k+1} = phi x_k + gamma T_k (phi left out of x).
    pub phi: SMatrix<f64, N_X, N_X>,
    /// The torque's column \[state units / (N m)\].
    pub gamma: SMatrix<f64, N_X, 1>,
    /// The controller's linearization: T = gain . (x - x_eq) \[N m / state unit\].
    pub gain: SMatrix<f64, 1, N_X>,
    /// The equilibrium state the loop is linearized about.
    pub x_eq: State,
}

/// The spectral radius at one delay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RadiusAt {
    /// Delay \[steps\].
    pub delay_steps: u32,
    /// Largest |eigenvalue| of the delayed closed loop (< 1: stable).
    pub spectral_radius: f64,
}

impl DelayedLoop {
    /// The loop of rover `p` with controller `law` at step `dt_s`. `gain`
    /// overrides the controller's own linear gain (an external controller
    /// declares one: dT/dz_dot \[N s\], the skyhook's form); 0 opens the loop.
    pub fn new(
        p: &Params,
        law: &Controller,
        dt_s: f64,
        gain_override: Option<f64>,
    ) -> Result<DelayedLoop, DelayMarginError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(DelayMarginError::Step(dt_s));
        }
        let model = Model::new(*p)?;
        // A constant torque moves the equilibrium; feedback laws act about T = 0.
        let t0 = match law {
            Controller::Constant { torque_nm } => *torque_nm,
            _ => 0.0,
        };
        let eq = equilibrium_with_torque(p, 0.0, t0)?;
        let x_eq = eq.state();
        let inputs = Inputs {
            u_m: 0.0,
            u_dot_m_s: 0.0,
            t_a_nm: t0,
        };
        let a7 = jacobian(&model, &x_eq, &inputs);
        let b7 = torque_input_column(&model, &x_eq, &inputs);
        let k7 = match gain_override {
            Some(g) => {
                let mut k = [0.0; 7];
                k[3] = g;
                k
            }
            None => law_gain(law, p, &x_eq),
        };
        let keep: Vec<usize> = (0..7).filter(|&i| i != PHI).collect();
        // Zero-order hold, exactly: exp([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, 1]].
        let mut m = SMatrix::<f64, 7, 7>::zeros();
        for (r, &i) in keep.iter().enumerate() {
            for (c, &j) in keep.iter().enumerate() {
                m[(r, c)] = a7[(i, j)] * dt_s;
            }
            m[(r, N_X)] = b7[i] * dt_s;
        }
        let e = m.exp();
        let phi = e.fixed_view::<N_X, N_X>(0, 0).into_owned();
        let gamma = e.fixed_view::<N_X, 1>(0, N_X).into_owned();
        let gain = SMatrix::<f64, 1, N_X>::from_fn(|_, c| k7[keep[c]]);
        Ok(DelayedLoop {
            dt_s,
            phi,
            gamma,
            gain,
            x_eq,
        })
    }

    /// The closed loop with the torque computed from x_k acting over step
    /// k + n: the state [x_k, T_{k-1}, ..., T_{k-n}] of 6 + n.
    pub fn matrix(&self, n: u32) -> DMatrix<f64> {
        let n = n as usize;
        let size = N_X + n;
        let mut m = DMatrix::<f64>::zeros(size, size);
        for r in 0..N_X {
            for c in 0..N_X {
                m[(r, c)] = self.phi[(r, c)];
            }
        }
        if n == 0 {
            let gk = self.gamma * self.gain;
            for r in 0..N_X {
                for c in 0..N_X {
                    m[(r, c)] += gk[(r, c)];
                }
            }
            return m;
        }
        // The oldest torque, computed n steps ago, acts now.
        for r in 0..N_X {
            m[(r, size - 1)] = self.gamma[r];
        }
        // The newest is computed from x_k ...
        for c in 0..N_X {
            m[(N_X, c)] = self.gain[c];
        }
        // ... and the others move down the line.
        for i in 1..n {
            m[(N_X + i, N_X + i - 1)] = 1.0;
        }
        m
    }

    /// The largest |eigenvalue| of the loop delayed `n` steps.
    pub fn spectral_radius(&self, n: u32) -> f64 {
        self.matrix(n)
            .complex_eigenvalues()
            .iter()
            .map(|l| l.norm())
            .fold(0.0, f64::max)
    }

    /// The spectral radius at every delay in `delays`.
    pub fn radii(&self, delays: &[u32]) -> Vec<RadiusAt> {
        delays
            .iter()
            .map(|&n| RadiusAt {
                delay_steps: n,
                spectral_radius: self.spectral_radius(n),
            })
            .collect()
    }
}

/// The first delay of `radii` (in their order) at which the loop is no
/// longer stable (spectral radius >= 1).
pub fn first_unstable(radii: &[RadiusAt]) -> Option<u32> {
    radii
        .iter()
        .find(|r| r.spectral_radius >= 1.0)
        .map(|r| r.delay_steps)
}

/// The controller's torque linearized about `x`: dT/dx by central differences.
fn law_gain(law: &Controller, p: &Params, x: &State) -> [f64; 7] {
    let x0 = x.to_array();
    let mut k = [0.0; 7];
    for (j, kj) in k.iter_mut().enumerate() {
        let h = 1e-6 * x0[j].abs().max(1.0);
        let at = |d: f64| {
            let mut xs = x0;
            xs[j] += d;
            law.torque_nm(p, &State::from_array(xs))
        };
        *kj = (at(h) - at(-h)) / (2.0 * h);
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linearize::linearize;

    #[test]
    fn the_open_loop_radius_is_the_slowest_decay_of_the_modes() {
        let p = Params::TABLE1;
        let dt = 1e-3;
        let lp = DelayedLoop::new(&p, &Controller::Passive {}, dt, None).unwrap();
        let model = Model::new(p).unwrap();
        let eq = crate::equilibrium::equilibrium(&p, 0.0).unwrap();
        let lin = linearize(&model, &eq.state(), &Inputs::default());
        let max_re = lin
            .modes
            .iter()
            .flat_map(|m| m.eigenvalues.iter().map(|e| e[0]))
            .fold(f64::NEG_INFINITY, f64::max);
        let want = (dt * max_re).exp();
        let got = lp.spectral_radius(0);
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        // A declared gain of 0 opens any loop: the same radius at every delay.
        let open = DelayedLoop::new(&p, &Controller::Passive {}, dt, Some(0.0)).unwrap();
        for n in [1, 5] {
            assert!((open.spectral_radius(n) - want).abs() < 1e-9);
        }
    }

    #[test]
    fn a_skyhook_linearizes_to_its_gain_on_z_dot() {
        let p = Params::TABLE1;
        let law = Controller::Skyhook {
            c_sky_n_s_m: 2000.0,
            max_torque_nm: Some(400.0),
        };
        let lp = DelayedLoop::new(&p, &law, 1e-3, None).unwrap();
        // T = c_sky a cos(beta_st) z_dot: index 2 of the kept states is z_dot.
        let want = 2000.0 * p.a * lp.x_eq.beta_rad.cos();
        assert!((lp.gain[2] - want).abs() < 1e-6 * want, "{}", lp.gain);
        assert!(lp
            .gain
            .iter()
            .enumerate()
            .all(|(i, g)| i == 2 || g.abs() < 1e-6));
        // The delayed loop's matrix has the delay line's shape.
        let m = lp.matrix(3);
        assert_eq!(m.shape(), (9, 9));
        assert_eq!((m[(7, 6)], m[(8, 7)]), (1.0, 1.0));
        // Delay costs margin: the radius does not shrink from 0 to 40 steps.
        assert!(lp.spectral_radius(40) >= lp.spectral_radius(0) - 1e-12);
    }
}
