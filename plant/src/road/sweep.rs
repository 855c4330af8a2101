//! Sine sweep of the rig plate, for frequency-response runs.

use std::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

use super::sample::RoadSample;
use crate::error::{non_negative, positive, FieldError};

/// How the frequency moves from `f_start_hz` to `f_end_hz`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SweepLaw {
    /// f(tau) = f0 + (f1 - f0) tau / T.
    #[default]
    Linear,
    /// f(tau) = f0 (f1/f0)^(tau/T): equal time per octave.
    Log,
}

/// `u = A e(tau) sin(phase(tau))` for `0 <= tau = t - start_s <= sweep_s`, 0 outside,
/// with a raised-cosine envelope e of `taper_s` at each end (so u and u_dot
/// start and end at 0 when `taper_s > 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineSweep {
    amplitude_m: f64,
    f_start_hz: f64,
    f_end_hz: f64,
    sweep_s: f64,
    start_s: f64,
    taper_s: f64,
    law: SweepLaw,
}

impl SineSweep {
    /// Validates and builds a sweep.
    pub fn new(
        amplitude_m: f64,
        f_start_hz: f64,
        f_end_hz: f64,
        sweep_s: f64,
        start_s: f64,
        taper_s: f64,
        law: SweepLaw,
    ) -> Result<Self, FieldError> {
        let sweep_s = positive("sweep_s", sweep_s)?;
        if !(taper_s.is_finite() && taper_s >= 0.0 && 2.0 * taper_s <= sweep_s) {
            return Err(FieldError::new(
                "taper_s",
                taper_s,
                format!("finite, >= 0 and <= sweep_s / 2 ({})", sweep_s / 2.0),
            ));
        }
        Ok(SineSweep {
            amplitude_m: non_negative("amplitude_m", amplitude_m)?,
            f_start_hz: positive("f_start_hz", f_start_hz)?,
            f_end_hz: positive("f_end_hz", f_end_hz)?,
            sweep_s,
            start_s: non_negative("start_s", start_s)?,
            taper_s,
            law,
        })
    }

    /// Instantaneous frequency at `tau` into the sweep \[Hz\].
    pub fn frequency_hz(&self, tau_s: f64) -> f64 {
        let r = tau_s / self.sweep_s;
        match self.law {
            SweepLaw::Linear => self.f_start_hz + (self.f_end_hz - self.f_start_hz) * r,
            SweepLaw::Log => self.f_start_hz * (self.f_end_hz / self.f_start_hz).powf(r),
        }
    }

    fn phase_rad(&self, tau: f64) -> f64 {
        let (f0, f1, t) = (self.f_start_hz, self.f_end_hz, self.sweep_s);
        match self.law {
            SweepLaw::Log if f0 != f1 => {
                let k = (f1 / f0).ln() / t;
                TAU * f0 * (k * tau).exp_m1() / k
            }
            _ => TAU * (f0 * tau + 0.5 * (f1 - f0) * tau * tau / t),
        }
    }

    /// Envelope and its time derivative.
    fn envelope(&self, tau: f64) -> (f64, f64) {
        let tp = self.taper_s;
        if tp <= 0.0 {
            return (1.0, 0.0);
        }
        let edge = |x: f64, sign: f64| {
            let a = PI * x / tp;
            (0.5 * (1.0 - a.cos()), sign * 0.5 * PI / tp * a.sin())
        };
        if tau < tp {
            edge(tau, 1.0)
        } else if tau > self.sweep_s - tp {
            edge(self.sweep_s - tau, -1.0)
        } else {
            (1.0, 0.0)
        }
    }

    /// `u`, `u_dot` at time t.
    pub fn sample(&self, t_s: f64) -> RoadSample {
        let tau = t_s - self.start_s;
        if !(0.0..=self.sweep_s).contains(&tau) {
            return RoadSample::default();
        }
        let (e, de) = self.envelope(tau);
        let (s, c) = self.phase_rad(tau).sin_cos();
        let w = TAU * self.frequency_hz(tau);
        RoadSample {
            u_m: self.amplitude_m * e * s,
            u_dot_m_s: self.amplitude_m * (de * s + e * w * c),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_is_the_derivative_of_displacement() {
        for law in [SweepLaw::Linear, SweepLaw::Log] {
            let s = SineSweep::new(0.01, 0.5, 30.0, 10.0, 0.5, 1.0, law).unwrap();
            for t in [0.7, 1.2, 3.3, 7.0, 10.2] {
                let h = 1e-6;
                let fd = (s.sample(t + h).u_m - s.sample(t - h).u_m) / (2.0 * h);
                assert!((fd - s.sample(t).u_dot_m_s).abs() < 1e-6, "{law:?} t={t}");
            }
            assert_eq!(s.sample(0.2), RoadSample::default());
            assert!(s.sample(10.5).u_m.abs() < 1e-15);
        }
    }

    #[test]
    fn log_sweep_frequency_ends() {
        let s = SineSweep::new(0.01, 1.0, 16.0, 4.0, 0.0, 0.0, SweepLaw::Log).unwrap();
        assert!((s.frequency_hz(0.0) - 1.0).abs() < 1e-12);
        assert!((s.frequency_hz(2.0) - 4.0).abs() < 1e-12);
        assert!((s.frequency_hz(4.0) - 16.0).abs() < 1e-12);
    }

    #[test]
    fn taper_longer_than_half_the_sweep_is_refused() {
        let e = SineSweep::new(0.01, 1.0, 2.0, 1.0, 0.0, 0.6, SweepLaw::Linear).unwrap_err();
        assert_eq!(e.field, "taper_s");
    }
}
