//! Ride metrics over a time window: RMS and peak chassis
//! acceleration, ISO 2631-1 W_k weighted RMS, dynamic tire load, suspension
//! travel, time airborne, and the bump summaries of spec/reference_values.json.

mod wk;

pub use wk::WkFilter;

use serde::Serialize;

use crate::equilibrium::Equilibrium;
use crate::plant::Sample;

/// Streaming accumulator; feed every sample from t = 0 (the weighting filter
/// needs the history), only those inside the window count.
#[derive(Debug, Clone)]
pub struct RideMetrics {
    window_ns: (u64, u64),
    dt_s: f64,
    a_m: f64,
    fz_static_n: f64,
    beta_st_rad: f64,
    z_st_m: f64,
    wk: WkFilter,
    n: u64,
    sum_zdd2: f64,
    sum_wk2: f64,
    max_zdd: f64,
    min_zdd: f64,
    fz_mean: f64,
    fz_m2: f64,
    max_fz: f64,
    min_fz: f64,
    max_abs_fx: f64,
    max_beta: f64,
    min_beta: f64,
    max_dz: f64,
    min_dz: f64,
    max_abs_phi_dot: f64,
    airborne: u64,
}

/// The metrics of one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RideSummary {
    /// Samples in the window.
    pub samples: u64,
    /// Window start \[s\].
    pub window_start_s: f64,
    /// Window end \[s\].
    pub window_end_s: f64,
    /// RMS chassis acceleration \[m/s²\].
    pub rms_z_ddot_m_s2: f64,
    /// Peak |z_ddot| \[m/s²\].
    pub peak_abs_z_ddot_m_s2: f64,
    /// Largest z_ddot \[m/s²\].
    pub max_z_ddot_m_s2: f64,
    /// Smallest z_ddot \[m/s²\].
    pub min_z_ddot_m_s2: f64,
    /// ISO 2631-1 W_k weighted RMS acceleration \[m/s²\].
    pub wk_rms_m_s2: f64,
    /// std(F_z) / F_z,st \[-\].
    pub dynamic_tire_load: f64,
    /// Largest F_z \[N\].
    pub max_fz_n: f64,
    /// Smallest F_z \[N\].
    pub min_fz_n: f64,
    /// Largest |F_x| \[N\].
    pub max_abs_fx_n: f64,
    /// Largest beta \[rad\].
    pub max_beta_rad: f64,
    /// Smallest beta \[rad\].
    pub min_beta_rad: f64,
    /// Peak |beta - beta_st| \[rad\].
    pub peak_abs_dbeta_rad: f64,
    /// Largest z - z_st \[m\].
    pub max_dz_m: f64,
    /// Smallest z - z_st \[m\].
    pub min_dz_m: f64,
    /// Suspension travel: max beta - min beta \[rad\].
    pub suspension_travel_rad: f64,
    /// Suspension travel at the wheel: a (sin max beta - sin min beta) \[m\].
    pub suspension_travel_m: f64,
    /// Time with the tire off the plate \[s\].
    pub airborne_s: f64,
    /// Largest |phi_dot| \[rad/s\].
    pub max_abs_phi_dot_rad_s: f64,
}

impl RideMetrics {
    /// Metrics over `\[window_start_s, window_end_s\]` for samples `dt_s` apart,
    /// deviations taken from `eq` (plate at 0).
    pub fn new(window_s: (f64, f64), dt_s: f64, a_m: f64, eq: &Equilibrium) -> RideMetrics {
        let ns = |s: f64| (s * 1e9).round().max(0.0) as u64;
        RideMetrics {
            window_ns: (ns(window_s.0), ns(window_s.1)),
            dt_s,
            a_m,
            fz_static_n: eq.fz_st_n,
            beta_st_rad: eq.beta_st_rad,
            z_st_m: eq.z_st_m - eq.u_m,
            wk: WkFilter::new(dt_s),
            n: 0,
            sum_zdd2: 0.0,
            sum_wk2: 0.0,
            max_zdd: f64::NEG_INFINITY,
            min_zdd: f64::INFINITY,
            fz_mean: 0.0,
            fz_m2: 0.0,
            max_fz: f64::NEG_INFINITY,
            min_fz: f64::INFINITY,
            max_abs_fx: 0.0,
            max_beta: f64::NEG_INFINITY,
            min_beta: f64::INFINITY,
            max_dz: f64::NEG_INFINITY,
            min_dz: f64::INFINITY,
            max_abs_phi_dot: 0.0,
            airborne: 0,
        }
    }

    /// Adds one sample.
    pub fn push(&mut self, s: &Sample) {
        let zdd = s.outputs.z_ddot_m_s2;
        let weighted = self.wk.run(zdd);
        if s.t_ns < self.window_ns.0 || s.t_ns > self.window_ns.1 {
            return;
        }
        self.n += 1;
        self.sum_zdd2 += zdd * zdd;
        self.sum_wk2 += weighted * weighted;
        self.max_zdd = self.max_zdd.max(zdd);
        self.min_zdd = self.min_zdd.min(zdd);
        let fz = s.outputs.fz_n;
        let d = fz - self.fz_mean;
        self.fz_mean += d / self.n as f64;
        self.fz_m2 += d * (fz - self.fz_mean);
        self.max_fz = self.max_fz.max(fz);
        self.min_fz = self.min_fz.min(fz);
        self.max_abs_fx = self.max_abs_fx.max(s.outputs.fx_n.abs());
        let x = &s.state;
        self.max_beta = self.max_beta.max(x.beta_rad);
        self.min_beta = self.min_beta.min(x.beta_rad);
        let dz = x.z_m - self.z_st_m;
        self.max_dz = self.max_dz.max(dz);
        self.min_dz = self.min_dz.min(dz);
        self.max_abs_phi_dot = self.max_abs_phi_dot.max(x.phi_dot_rad_s.abs());
        if !s.outputs.contact {
            self.airborne += 1;
        }
    }

    /// The summary so far. All zero when no sample fell in the window.
    pub fn summary(&self) -> RideSummary {
        let n = self.n.max(1) as f64;
        let or0 = |v: f64| if self.n == 0 { 0.0 } else { v };
        RideSummary {
            samples: self.n,
            window_start_s: self.window_ns.0 as f64 / 1e9,
            window_end_s: self.window_ns.1 as f64 / 1e9,
            rms_z_ddot_m_s2: (self.sum_zdd2 / n).sqrt(),
            peak_abs_z_ddot_m_s2: or0(self.max_zdd.abs().max(self.min_zdd.abs())),
            max_z_ddot_m_s2: or0(self.max_zdd),
            min_z_ddot_m_s2: or0(self.min_zdd),
            wk_rms_m_s2: (self.sum_wk2 / n).sqrt(),
            dynamic_tire_load: (self.fz_m2 / n).sqrt() / self.fz_static_n,
            max_fz_n: or0(self.max_fz),
            min_fz_n: or0(self.min_fz),
            max_abs_fx_n: self.max_abs_fx,
            max_beta_rad: or0(self.max_beta),
            min_beta_rad: or0(self.min_beta),
            peak_abs_dbeta_rad: or0((self.max_beta - self.beta_st_rad)
                .abs()
                .max((self.min_beta - self.beta_st_rad).abs())),
            max_dz_m: or0(self.max_dz),
            min_dz_m: or0(self.min_dz),
            suspension_travel_rad: or0(self.max_beta - self.min_beta),
            suspension_travel_m: or0(self.a_m * (self.max_beta.sin() - self.min_beta.sin())),
            airborne_s: self.airborne as f64 * self.dt_s,
            max_abs_phi_dot_rad_s: self.max_abs_phi_dot,
        }
    }
}
