//! The equations of motion (docs/model.md §3-§5): kinematics, unilateral tire,
//! bristle longitudinal force with friction limit, suspension torque, and
//! the explicit solve of the 3x3 mass matrix.

use crate::error::FieldError;
use crate::params::Params;
use crate::state::{Derivatives, Inputs, State};

/// Contact forces and kinematic outputs at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Outputs {
    /// Vertical tire force on the wheel, >= 0 \[N\].
    pub fz_n: f64,
    /// Longitudinal tire force on the wheel, |F_x| <= mu F_z \[N\].
    pub fx_n: f64,
    /// Chassis acceleration \[m/s²\].
    pub z_ddot_m_s2: f64,
    /// Trailing-arm angular acceleration \[rad/s²\].
    pub beta_ddot_rad_s2: f64,
    /// Static (loaded) tire radius: wheel-centre height above the plate \[m\].
    pub r_s_m: f64,
    /// x-velocity of the wheel material point at the contact \[m/s\].
    pub v_p_m_s: f64,
    /// Suspension torque T_s (eq 7) \[N m\].
    pub t_s_nm: f64,
    /// The tire touches the plate (r_s < r_0).
    pub contact: bool,
    /// The bristle slides (|F_s| > mu F_z); always true while airborne.
    pub slip: bool,
}

/// Energy of the rover relative to z = 0, beta = 0 at a fixed plate height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Energy {
    /// Kinetic energy \[J\].
    pub kinetic_j: f64,
    /// Gravity, torsion spring, tire and bristle potential \[J\].
    pub potential_j: f64,
}

impl Energy {
    /// Kinetic + potential \[J\].
    pub fn total_j(&self) -> f64 {
        self.kinetic_j + self.potential_j
    }
}

/// The quarter rover model with its derived constants.
///
/// Building one validates the parameters; evaluating it cannot fail.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    p: Params,
    /// m_t = m_C + m_K + m_W.
    m_t: f64,
    /// m_k = s m_K + a m_W.
    m_k: f64,
    /// I_B = Theta_K + s² m_K + a² m_W.
    i_b: f64,
    m_t_g: f64,
    m_k_g: f64,
    inv_theta_w: f64,
    /// 1/d_x, or 0 when d_x = 0 (the bristle then holds while it slides).
    inv_d_x: f64,
    /// h - b: the height of B above the plate zero at z = 0.
    h_minus_b: f64,
}

impl Model {
    /// Builds the model, validating every parameter.
    pub fn new(p: Params) -> Result<Model, FieldError> {
        p.validate()?;
        let m_t = p.m_c + p.m_k + p.m_w;
        let m_k = p.s * p.m_k + p.a * p.m_w;
        let i_b = p.theta_k + p.s * p.s * p.m_k + p.a * p.a * p.m_w;
        Ok(Model {
            p,
            m_t,
            m_k,
            i_b,
            m_t_g: m_t * p.g,
            m_k_g: m_k * p.g,
            inv_theta_w: 1.0 / p.theta_w,
            inv_d_x: if p.d_x > 0.0 { 1.0 / p.d_x } else { 0.0 },
            h_minus_b: p.h - p.b,
        })
    }

    /// The parameters the model was built from.
    pub fn params(&self) -> &Params {
        &self.p
    }

    /// Total mass m_t \[kg\].
    pub fn total_mass(&self) -> f64 {
        self.m_t
    }

    /// Coupling mass m_k = s m_K + a m_W \[kg m\].
    pub fn coupling_mass(&self) -> f64 {
        self.m_k
    }

    /// Arm + wheel inertia about B, I_B \[kg m²\].
    pub fn arm_inertia(&self) -> f64 {
        self.i_b
    }

    /// State derivative (docs/model.md §6).
    #[inline(always)]
    pub fn derivatives(&self, x: &State, inp: &Inputs) -> Derivatives {
        self.evaluate(x, inp).0
    }

    /// Forces and accelerations at one instant.
    #[inline]
    pub fn outputs(&self, x: &State, inp: &Inputs) -> Outputs {
        self.evaluate(x, inp).1
    }

    /// One evaluation of the right-hand side: derivatives and the outputs
    /// they came from, so both views can never disagree.
    #[inline(always)]
    pub fn evaluate(&self, x: &State, inp: &Inputs) -> (Derivatives, Outputs) {
        let p = &self.p;
        let (sb, cb) = x.beta_rad.sin_cos();
        let betad = x.beta_dot_rad_s;
        let phid = x.phi_dot_rad_s;

        // docs/model.md §3: wheel-centre height above the plate.
        let r_s = self.h_minus_b + x.z_m + p.a * sb - inp.u_m;
        let contact = r_s < p.r0;
        let fz = if contact { p.c_z * (p.r0 - r_s) } else { 0.0 };

        // docs/model.md §4: bristle in series with a Coulomb slider.
        let v_p = p.a * sb * betad - r_s * phid;
        let f_s = -p.c_x * x.delta_m - p.d_x * v_p;
        let limit = p.mu * fz;
        let slip = f_s.abs() > limit;
        let (fx, delta_dot) = if slip {
            let fx = limit.copysign(f_s);
            (fx, -(fx + p.c_x * x.delta_m) * self.inv_d_x)
        } else {
            (f_s, v_p)
        };

        let t_s = -(p.t_s0 + p.c_s * x.beta_rad + p.d_s * betad);
        let q1 = fz - self.m_t_g + self.m_k * sb * betad * betad;
        let q2 = t_s + inp.t_a_nm - self.m_k_g * cb + p.a * (fx * sb + fz * cb);
        let q3 = -r_s * fx;

        let m12 = self.m_k * cb;
        let inv_det = 1.0 / (self.m_t * self.i_b - m12 * m12);
        let z_ddot = (self.i_b * q1 - m12 * q2) * inv_det;
        let beta_ddot = (self.m_t * q2 - m12 * q1) * inv_det;
        let phi_ddot = q3 * self.inv_theta_w;

        (
            Derivatives {
                z_dot: x.z_dot_m_s,
                beta_dot: betad,
                phi_dot: phid,
                z_ddot,
                beta_ddot,
                phi_ddot,
                delta_dot,
            },
            Outputs {
                fz_n: fz,
                fx_n: fx,
                z_ddot_m_s2: z_ddot,
                beta_ddot_rad_s2: beta_ddot,
                r_s_m: r_s,
                v_p_m_s: v_p,
                t_s_nm: t_s,
                contact,
                slip,
            },
        )
    }

    /// Bristle rate alone, for integrators that update `delta` after the velocities.
    #[inline(always)]
    pub fn delta_rate(&self, x: &State, u_m: f64) -> f64 {
        let p = &self.p;
        let sb = x.beta_rad.sin();
        let r_s = self.h_minus_b + x.z_m + p.a * sb - u_m;
        let fz = if r_s < p.r0 {
            p.c_z * (p.r0 - r_s)
        } else {
            0.0
        };
        let v_p = p.a * sb * x.beta_dot_rad_s - r_s * x.phi_dot_rad_s;
        let f_s = -p.c_x * x.delta_m - p.d_x * v_p;
        let limit = p.mu * fz;
        if f_s.abs() > limit {
            -(limit.copysign(f_s) + p.c_x * x.delta_m) * self.inv_d_x
        } else {
            v_p
        }
    }

    /// Mechanical energy with the plate fixed at `u_m` (conserved when
    /// d_s = d_x = 0, the plate is still, T_a = 0 and the bristle sticks).
    pub fn energy(&self, x: &State, u_m: f64) -> Energy {
        let p = &self.p;
        let (sb, cb) = x.beta_rad.sin_cos();
        let zd = x.z_dot_m_s;
        let bd = x.beta_dot_rad_s;
        let kinetic = 0.5 * self.m_t * zd * zd
            + self.m_k * cb * zd * bd
            + 0.5 * self.i_b * bd * bd
            + 0.5 * p.theta_w * x.phi_dot_rad_s * x.phi_dot_rad_s;
        let gravity = self.m_t_g * x.z_m + self.m_k_g * sb;
        let spring = p.t_s0 * x.beta_rad + 0.5 * p.c_s * x.beta_rad * x.beta_rad;
        let r_s = self.h_minus_b + x.z_m + p.a * sb - u_m;
        let tire = if r_s < p.r0 {
            0.5 * p.c_z * (p.r0 - r_s) * (p.r0 - r_s)
        } else {
            0.0
        };
        let bristle = 0.5 * p.c_x * x.delta_m * x.delta_m;
        Energy {
            kinetic_j: kinetic,
            potential_j: gravity + spring + tire + bristle,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Model {
        Model::new(Params::TABLE1).unwrap()
    }

    #[test]
    fn derived_masses_match_model_md() {
        let m = model();
        assert_eq!(m.total_mass(), 250.0);
        assert!((m.coupling_mass() - 14.75).abs() < 1e-12);
        assert!((m.arm_inertia() - 5.1875).abs() < 1e-12);
    }

    #[test]
    fn tire_is_unilateral() {
        let m = model();
        let x = State {
            z_m: 0.2,
            ..State::default()
        };
        let x = State {
            beta_dot_rad_s: 3.0,
            beta_rad: -0.2,
            ..x
        };
        let (d, o) = m.evaluate(&x, &Inputs::default());
        assert!(!o.contact);
        assert_eq!(o.fz_n, 0.0);
        assert_eq!(o.fx_n, 0.0);
        // In flight the centre of mass falls at g (docs/model.md §4):
        // m_t z_dd + m_k (cos(b) beta_dd - sin(b) beta_dot^2) = -m_t g.
        let (sb, cb) = x.beta_rad.sin_cos();
        let lhs = m.total_mass() * d.z_ddot
            + m.coupling_mass() * (cb * d.beta_ddot - sb * x.beta_dot_rad_s.powi(2));
        assert!((lhs + m.total_mass() * 9.81).abs() < 1e-9, "{lhs}");
    }

    #[test]
    fn friction_limit_bounds_fx_and_bristle_relaxes() {
        let m = model();
        let x = State {
            z_m: 0.0184,
            beta_rad: -0.0364,
            delta_m: 0.05,
            ..State::default()
        };
        let (d, o) = m.evaluate(&x, &Inputs::default());
        assert!(o.slip);
        assert!((o.fx_n.abs() - o.fz_n).abs() < 1e-9);
        // F_x = -c_x delta - d_x delta_dot holds in slip too.
        let p = m.params();
        let rebuilt = -p.c_x * x.delta_m - p.d_x * d.delta_dot;
        assert!((rebuilt - o.fx_n).abs() < 1e-9 * o.fz_n);
        assert_eq!(m.delta_rate(&x, 0.0), d.delta_dot);
    }

    #[test]
    fn active_torque_enters_only_the_beta_row() {
        let m = model();
        let x = State {
            z_m: 0.018,
            beta_rad: -0.036,
            ..State::default()
        };
        let base = m.derivatives(&x, &Inputs::default());
        let with_t = m.derivatives(
            &x,
            &Inputs {
                t_a_nm: 100.0,
                ..Inputs::default()
            },
        );
        // q2 changes by T_a; M^-1 spreads it: dz_dd = -m12 T_a / det, dbeta_dd = m_t T_a / det.
        let m12 = m.coupling_mass() * x.beta_rad.cos();
        let det = m.total_mass() * m.arm_inertia() - m12 * m12;
        assert!((with_t.z_ddot - base.z_ddot + m12 * 100.0 / det).abs() < 1e-10);
        assert!((with_t.beta_ddot - base.beta_ddot - m.total_mass() * 100.0 / det).abs() < 1e-9);
        assert_eq!(with_t.phi_ddot, base.phi_ddot);
    }
}
