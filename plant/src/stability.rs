//! Can the chosen integrator step this rover at this dt? The step map
//! x_k -> x_k+1 of the method, linearized about the start state (in contact)
//! and about the same state airborne (where the bristle relaxes at
//! -c_x / d_x, the fastest mode of all), must not amplify any mode: its
//! spectral radius stays <= 1 (the wheel angle's marginal root, exactly 1,
//! is left out). A run that fails this would blow up however good its inputs.

use nalgebra::SMatrix;

use crate::integrator::{Integrator, IntegratorKind};
use crate::linearize::jacobian;
use crate::model::Model;
use crate::state::{Inputs, StageInputs, State};

/// Why a rover cannot be stepped at a dt.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "StabilityError::Unstable: {integrator} at dt = {dt_s} s is unstable for this rover {state}: \
     the fastest mode has |lambda| = {fastest_abs_eig:.6e} 1/s (|lambda| dt = {lambda_dt:.4}), and the \
     step map amplifies by {spectral_radius:.6} per step (> 1); the largest stable dt is about \
     {largest_stable_dt_s:.3e} s: use a smaller dt_s (or --rate-hz), another integrator, or check the rover"
)]
pub struct StabilityError {
    /// The integrator.
    pub integrator: IntegratorKind,
    /// The step \[s\].
    pub dt_s: f64,
    /// `in contact` or `airborne`.
    pub state: &'static str,
    /// The largest |eigenvalue| of the linearized model \[1/s\].
    pub fastest_abs_eig: f64,
    /// |lambda| dt.
    pub lambda_dt: f64,
    /// Spectral radius of the linearized step map.
    pub spectral_radius: f64,
    /// The largest dt whose step map does not amplify \[s\].
    pub largest_stable_dt_s: f64,
}

/// Amplification allowed beyond 1, for the finite differences' noise.
const TOLERANCE: f64 = 1e-9;

/// Spectral radius of `kind`'s step map at `dt_s` about `x`, the marginal
/// roots (|mu| = 1 within 1e-9) left out.
pub fn step_spectral_radius(
    model: &Model,
    kind: IntegratorKind,
    x: &State,
    inputs: &Inputs,
    dt_s: f64,
) -> f64 {
    let x0 = x.to_array();
    let stage = StageInputs::constant(*inputs);
    let step = |v: [f64; 7]| {
        let mut s = State::from_array(v);
        kind.step(model, &mut s, &stage, dt_s);
        s.to_array()
    };
    let mut j = SMatrix::<f64, 7, 7>::zeros();
    for c in 0..7 {
        let h = 1e-7 * x0[c].abs().max(1.0);
        let (mut a, mut b) = (x0, x0);
        a[c] += h;
        b[c] -= h;
        let (fa, fb) = (step(a), step(b));
        for r in 0..7 {
            j[(r, c)] = (fa[r] - fb[r]) / (2.0 * h);
        }
    }
    // A state that overflows a step has no finite linearization (and an
    // eigen solver may never converge on one): it amplifies without bound.
    if j.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    j.complex_eigenvalues()
        .iter()
        .map(|l| l.norm())
        .filter(|r| r.is_nan() || (r - 1.0).abs() > 1e-9)
        .fold(
            0.0,
            |m: f64, r| if r.is_nan() { f64::INFINITY } else { m.max(r) },
        )
}

fn stable(model: &Model, kind: IntegratorKind, x: &State, inputs: &Inputs, dt_s: f64) -> bool {
    step_spectral_radius(model, kind, x, inputs, dt_s) <= 1.0 + TOLERANCE
}

/// The largest stable dt about `x`, by bisection below `dt_s` \[s\].
fn largest_stable_dt(
    model: &Model,
    kind: IntegratorKind,
    x: &State,
    inputs: &Inputs,
    dt_s: f64,
) -> f64 {
    let (mut lo, mut hi) = (0.0, dt_s);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if stable(model, kind, x, inputs, mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The quick form of [`check_step_stability`], for a plant that is
/// running (live tuning): where one step amplifies (`in contact` or
/// `airborne`) and by how much, without searching for the largest stable
/// dt. `None`: stable in both.
pub fn unstable_at(
    model: &Model,
    kind: IntegratorKind,
    x: &State,
    inputs: &Inputs,
    dt_s: f64,
) -> Option<(&'static str, f64)> {
    let airborne = Inputs {
        u_m: x.z_m - 100.0,
        ..*inputs
    };
    for (u, state) in [(inputs, "in contact"), (&airborne, "airborne")] {
        let rho = step_spectral_radius(model, kind, x, u, dt_s);
        if rho > 1.0 + TOLERANCE {
            return Some((state, rho));
        }
    }
    None
}

/// Checks `kind` at `dt_s` about `x` with the plate at `inputs` (in
/// contact) and with the plate dropped away (airborne).
pub fn check_step_stability(
    model: &Model,
    kind: IntegratorKind,
    x: &State,
    inputs: &Inputs,
    dt_s: f64,
) -> Result<(), StabilityError> {
    let airborne = Inputs {
        u_m: x.z_m - 100.0,
        ..*inputs
    };
    for (u, state) in [(inputs, "in contact"), (&airborne, "airborne")] {
        let rho = step_spectral_radius(model, kind, x, u, dt_s);
        if rho <= 1.0 + TOLERANCE {
            continue;
        }
        let jac = jacobian(model, x, u);
        let fastest = if jac.iter().all(|v| v.is_finite()) {
            jac.complex_eigenvalues()
                .iter()
                .map(|l| l.norm())
                .fold(0.0, f64::max)
        } else {
            f64::INFINITY
        };
        return Err(StabilityError {
            integrator: kind,
            dt_s,
            state,
            fastest_abs_eig: fastest,
            lambda_dt: fastest * dt_s,
            spectral_radius: rho,
            largest_stable_dt_s: largest_stable_dt(model, kind, x, u, dt_s),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equilibrium::equilibrium;
    use crate::params::Params;

    fn table1() -> (Model, State) {
        let p = Params::TABLE1;
        (
            Model::new(p).unwrap(),
            equilibrium(&p, 0.0).unwrap().state(),
        )
    }

    #[test]
    fn table1_is_stable_at_1_ms_with_every_method() {
        let (m, x) = table1();
        for kind in IntegratorKind::ALL {
            check_step_stability(&m, kind, &x, &Inputs::default(), 1e-3).unwrap();
        }
    }

    #[test]
    fn the_stability_limits_are_the_reference_ones() {
        // In contact: the independent reference's limits (spec reference values).
        let (m, x) = table1();
        for (kind, want) in [
            (IntegratorKind::Rk4, 0.02094109026709756),
            (IntegratorKind::Heun, 0.006085895197226042),
            (IntegratorKind::SemiImplicitEuler, 0.008978869721974017),
        ] {
            let got = largest_stable_dt(&m, kind, &x, &Inputs::default(), 0.1);
            assert!((got / want - 1.0).abs() < 1e-3, "{kind}: {got} vs {want}");
        }
    }

    #[test]
    fn a_stiff_tire_is_refused_with_the_numbers() {
        let p = Params {
            c_z: 1e9,
            ..Params::TABLE1
        };
        let m = Model::new(p).unwrap();
        let x = equilibrium(&p, 0.0).unwrap().state();
        let e = check_step_stability(&m, IntegratorKind::Rk4, &x, &Inputs::default(), 1e-3)
            .unwrap_err();
        assert_eq!(e.state, "in contact");
        assert!(e.spectral_radius > 1.0 && e.lambda_dt > 2.0, "{e}");
        assert!(
            e.largest_stable_dt_s < 1e-3 && e.largest_stable_dt_s > 1e-6,
            "{e}"
        );
        check_step_stability(
            &m,
            IntegratorKind::Rk4,
            &x,
            &Inputs::default(),
            0.9 * e.largest_stable_dt_s,
        )
        .unwrap();
        let text = e.to_string();
        assert!(
            text.contains("largest stable dt") && text.contains("|lambda|"),
            "{text}"
        );
    }
}
