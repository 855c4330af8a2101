//! Linearization about a state (docs/model.md §8): the 7x7 Jacobian, its
//! eigenvalues, and the modes they form (natural frequency and damping ratio).

use nalgebra::{Complex, SMatrix};
use serde::Serialize;

use crate::model::Model;
use crate::state::{Inputs, State};

/// The 7x7 Jacobian of the state derivative, row-major in the state order.
pub type Jacobian = SMatrix<f64, 7, 7>;

/// One vibration mode of the linearized rover.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mode {
    /// `body`, `wheel_hop`, `wheel_spin`, or `other`.
    pub name: String,
    /// A longer description for tables.
    pub label: String,
    /// Natural frequency f_n = omega_n / 2 pi \[Hz\]; for a real pair, the
    /// equivalent sqrt(lambda1 lambda2) / 2 pi.
    pub f_n_hz: f64,
    /// Damped frequency |Im lambda| / 2 pi \[Hz\]; 0 for an overdamped pair.
    pub f_damped_hz: f64,
    /// Damping ratio -(lambda1 + lambda2) / (2 omega_n); > 1 when overdamped
    /// (meaningless for an unstable mode).
    pub zeta: f64,
    /// The mode's eigenvalues as `\[re, im\]` \[1/s\].
    pub eigenvalues: Vec<[f64; 2]>,
    /// An eigenvalue has a positive real part: the mode grows, the
    /// equilibrium is unstable (f_n and zeta then describe no oscillator).
    pub unstable: bool,
}

/// The linearized rover.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Linearization {
    /// d(state derivative)/d(state).
    #[serde(skip)]
    pub jacobian: Jacobian,
    /// All 7 eigenvalues as `\[re, im\]` \[1/s\], sorted by |lambda|.
    pub eigenvalues: Vec<[f64; 2]>,
    /// The modes (eigenvalue pairs), the cyclic `phi` root left out.
    pub modes: Vec<Mode>,
}

/// Jacobian by central differences with one Richardson extrapolation
/// (error O(h^4)); exact enough for 1e-10 relative eigenvalues away from the
/// contact and stick/slip kinks, where the derivative is smooth.
pub fn jacobian(model: &Model, x: &State, inputs: &Inputs) -> Jacobian {
    let x0 = x.to_array();
    let f = |xs: [f64; 7]| model.derivatives(&State::from_array(xs), inputs).to_array();
    let mut jac = Jacobian::zeros();
    for j in 0..7 {
        let h = 1e-5 * x0[j].abs().max(1.0);
        let central = |h: f64| {
            let mut plus = x0;
            let mut minus = x0;
            plus[j] += h;
            minus[j] -= h;
            let (fp, fm) = (f(plus), f(minus));
            let mut d = [0.0; 7];
            for i in 0..7 {
                d[i] = (fp[i] - fm[i]) / (2.0 * h);
            }
            d
        };
        let (d1, d2) = (central(h), central(2.0 * h));
        for i in 0..7 {
            jac[(i, j)] = (4.0 * d1[i] - d2[i]) / 3.0;
        }
    }
    jac
}

/// Linearizes about `x` and sorts the eigenvalues into modes.
pub fn linearize(model: &Model, x: &State, inputs: &Inputs) -> Linearization {
    let jac = jacobian(model, x, inputs);
    let mut eig: Vec<Complex<f64>> = jac.complex_eigenvalues().iter().copied().collect();
    eig.sort_by(|a, b| a.norm().total_cmp(&b.norm()).then(a.im.total_cmp(&b.im)));
    let scale = eig.iter().map(|l| l.norm()).fold(0.0, f64::max).max(1.0);
    let r_s = model.outputs(x, inputs).r_s_m;

    // Pair the non-zero roots: complex conjugates together, real roots with
    // their neighbours in value (phi is cyclic: its lambda = 0 is left out).
    let roots: Vec<Complex<f64>> = eig
        .iter()
        .copied()
        .filter(|l| l.norm() > 1e-9 * scale)
        .collect();
    let mut pairs: Vec<(Complex<f64>, Complex<f64>)> = roots
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|&l| (l, l.conj()))
        .collect();
    let mut reals: Vec<Complex<f64>> = roots.iter().copied().filter(|l| l.im == 0.0).collect();
    reals.sort_by(|a, b| a.re.total_cmp(&b.re));
    for chunk in reals.chunks(2) {
        pairs.push((chunk[0], *chunk.last().unwrap_or(&chunk[0])));
    }

    // Name each pair by what moves most in its eigenvectors: the tire
    // circumference (r_s phi: wheel spin), the chassis (z: body) or the wheel
    // centre (z + a cos(beta) beta: wheel hop). In the body mode the wheel
    // nearly stays on the plate while the chassis moves; in wheel hop the
    // chassis nearly stays.
    let a_cos = model.params().a * x.beta_rad.cos();
    let shares: Vec<[f64; 3]> = pairs
        .iter()
        .map(|&(l1, l2)| {
            let mut share = [0.0; 3];
            for l in [l1, l2] {
                let v = eigenvector(&jac, l);
                let w = [v[0].norm(), (v[0] + v[1] * a_cos).norm(), r_s * v[2].norm()];
                let total: f64 = w.iter().sum::<f64>().max(f64::MIN_POSITIVE);
                for k in 0..3 {
                    share[k] += w[k] / total;
                }
            }
            share
        })
        .collect();
    let mut names: Vec<Option<usize>> = vec![None; pairs.len()];
    // Spin first (the clearest), then body, then wheel hop.
    for kind in [2usize, 0, 1] {
        let best = (0..pairs.len())
            .filter(|&i| names[i].is_none())
            .max_by(|&a, &b| {
                let score = |i: usize| shares[i][kind] - shares[i].iter().sum::<f64>() / 3.0;
                score(a).total_cmp(&score(b))
            });
        if let Some(i) = best {
            names[i] = Some(kind);
        }
    }
    const NAMES: [(&str, &str); 3] = [
        ("body", "body (chassis bounce)"),
        ("wheel_hop", "wheel hop (trailing arm)"),
        ("wheel_spin", "wheel spin / longitudinal tire"),
    ];
    let mut modes: Vec<(usize, Mode)> = pairs
        .iter()
        .zip(&names)
        .map(|(&(l1, l2), name)| match name {
            Some(k) => (*k, pair_mode(NAMES[*k].0, NAMES[*k].1, l1, l2)),
            None => (3, pair_mode("other", "other", l1, l2)),
        })
        .collect();
    modes.sort_by_key(|(k, _)| *k);
    let modes = modes.into_iter().map(|(_, m)| m).collect();
    Linearization {
        jacobian: jac,
        eigenvalues: eig.iter().map(|l| [l.re, l.im]).collect(),
        modes,
    }
}

fn pair_mode(name: &str, label: &str, l1: Complex<f64>, l2: Complex<f64>) -> Mode {
    let tau = std::f64::consts::TAU;
    let omega_n = (l1 * l2).re.abs().sqrt();
    let overdamped = l1.im == 0.0 && l2.im == 0.0;
    let unstable = l1.re > 0.0 || l2.re > 0.0;
    let label = if unstable {
        let grow = l1.re.max(l2.re);
        format!(
            "{label}, UNSTABLE (eigenvalue {grow:+.4} 1/s: grows e-fold every {:.4} s)",
            1.0 / grow
        )
    } else if overdamped && l1 != l2 {
        format!("{label}, overdamped real pair")
    } else {
        label.to_string()
    };
    let mut eigenvalues = vec![[l1.re, l1.im], [l2.re, l2.im]];
    eigenvalues.sort_by(|a, b| b[1].total_cmp(&a[1]).then(b[0].total_cmp(&a[0])));
    Mode {
        name: name.to_string(),
        label,
        f_n_hz: omega_n / tau,
        f_damped_hz: l1.im.abs() / tau,
        zeta: -(l1.re + l2.re) / (2.0 * omega_n),
        eigenvalues,
        unstable,
    }
}

/// d(state derivative)/du: how the plate displacement drives the linearized
/// rover (u_dot enters no force, docs/model.md §6).
pub fn plate_input_column(model: &Model, x: &State, inputs: &Inputs) -> [f64; 7] {
    input_column(model, x, inputs, 1e-6, |i, d| i.u_m += d)
}

/// d(state derivative)/dT_a: how the active torque drives the linearized rover.
pub fn torque_input_column(model: &Model, x: &State, inputs: &Inputs) -> [f64; 7] {
    input_column(model, x, inputs, 1e-3, |i, d| i.t_a_nm += d)
}

/// d(state derivative)/d(one input), by central differences of step `h`
/// with one Richardson extrapolation; `nudge` moves that input.
fn input_column(
    model: &Model,
    x: &State,
    inputs: &Inputs,
    h: f64,
    nudge: impl Fn(&mut Inputs, f64),
) -> [f64; 7] {
    let at = |d: f64| {
        let mut i = *inputs;
        nudge(&mut i, d);
        model.derivatives(x, &i).to_array()
    };
    let (p1, m1, p2, m2) = (at(h), at(-h), at(2.0 * h), at(-2.0 * h));
    let mut b = [0.0; 7];
    for i in 0..7 {
        let d1 = (p1[i] - m1[i]) / (2.0 * h);
        let d2 = (p2[i] - m2[i]) / (4.0 * h);
        b[i] = (4.0 * d1 - d2) / 3.0;
    }
    b
}

/// Linear plate-to-chassis-acceleration transfer |Z_ddot / U| at `omega_rad_s`.
pub fn z_ddot_gain(jac: &Jacobian, b: &[f64; 7], omega_rad_s: f64) -> f64 {
    let jw = Complex::new(0.0, omega_rad_s);
    let a = SMatrix::<Complex<f64>, 7, 7>::identity() * jw - jac.map(|v| Complex::new(v, 0.0));
    let rhs = nalgebra::SVector::<Complex<f64>, 7>::from_fn(|i, _| Complex::new(b[i], 0.0));
    match a.lu().solve(&rhs) {
        // z_ddot = j omega z_dot.
        Some(x) => (jw * x[3]).norm(),
        None => f64::INFINITY,
    }
}

/// RMS chassis acceleration of the linearized rover on a random road: the
/// discrete sum `sqrt(sum A_i^2/2 |H(j Omega_i v)|^2)` (spec/reference_values.json).
pub fn linear_rms_z_ddot(model: &Model, x: &State, road: &crate::road::Iso8608Road) -> f64 {
    let inputs = Inputs::default();
    let jac = jacobian(model, x, &inputs);
    let b = plate_input_column(model, x, &inputs);
    let v = road.spec().speed_m_s;
    road.wave_numbers()
        .iter()
        .zip(road.amplitudes())
        .map(|(&o, &a)| 0.5 * a * a * z_ddot_gain(&jac, &b, o * v).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// A unit right eigenvector for `lambda`: the right singular vector of
/// `A - lambda I` with the smallest singular value.
fn eigenvector(jac: &Jacobian, lambda: Complex<f64>) -> [Complex<f64>; 7] {
    let a = jac.map(|v| Complex::new(v, 0.0)) - SMatrix::<Complex<f64>, 7, 7>::identity() * lambda;
    let svd = a.svd(false, true);
    let v_t = svd.v_t.expect("v_t was requested");
    let (k, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .unwrap_or((0, &0.0));
    let mut v = [Complex::new(0.0, 0.0); 7];
    for (i, slot) in v.iter_mut().enumerate() {
        *slot = v_t[(k, i)].conj();
    }
    v
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_pair_with_a_positive_root_is_named_unstable() {
        let m = super::pair_mode(
            "wheel_hop",
            "wheel hop",
            Complex::new(21.4, 0.0),
            Complex::new(-45.4, 0.0),
        );
        assert!(m.unstable);
        assert!(
            m.label.contains("UNSTABLE") && !m.label.contains("overdamped"),
            "{}",
            m.label
        );
        let ok = super::pair_mode("x", "x", Complex::new(-21.4, 0.0), Complex::new(-45.4, 0.0));
        assert!(!ok.unstable && ok.label.contains("overdamped"));
    }

    use super::*;
    use crate::equilibrium::equilibrium;
    use crate::params::Params;

    #[test]
    fn finite_difference_jacobian_is_consistent_with_a_step() {
        // A small perturbation evolves as J dx to first order.
        let p = Params::TABLE1;
        let m = Model::new(p).unwrap();
        let x = equilibrium(&p, 0.0).unwrap().state();
        let j = jacobian(&m, &x, &Inputs::default());
        let mut dx = [1e-7, -2e-7, 0.0, 3e-7, 1e-7, -1e-7, 2e-9];
        let xa = x.to_array();
        for i in 0..7 {
            dx[i] += xa[i];
        }
        let d = m
            .derivatives(&State::from_array(dx), &Inputs::default())
            .to_array();
        let mut pert = [0.0; 7];
        for i in 0..7 {
            pert[i] = dx[i] - xa[i];
        }
        for i in 0..7 {
            let lin: f64 = (0..7).map(|k| j[(i, k)] * pert[k]).sum();
            assert!((lin - d[i]).abs() < 1e-9, "row {i}: {lin} vs {}", d[i]);
        }
    }
}
