//! ISO 8608 random road as a sum of harmonics (docs/model.md §10, eqs 20-26).
//!
//! `Phi(Omega) = Phi0 (Omega/Omega0)^-w`, `Omega0 = 1 rad/m`, one-sided;
//! `Omega_i = linspace(Omega_min, Omega_max, N)`, `A_i = sqrt(2 Phi(Omega_i) dOmega)`,
//! `u(t) = sum A_i sin(Omega_i v t + psi_i)`. The phases come from a seeded
//! ChaCha20 generator (portable, documented) or from a file.

use std::f64::consts::TAU;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use rand_chacha::ChaCha20Rng;
use rand_core::{RngCore, SeedableRng};

use super::rotate::{Harmonics, Kernel, LaneArray, LANES};
use super::sample::RoadSample;
use crate::error::{in_range, positive, FieldError};

/// ISO 8608 road classes for waviness w = 2: Phi0 = 4^k 1e-6 m²/(rad/m).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoadClass {
    /// Very good: Phi0 = 1e-6.
    A,
    /// Good: 4e-6.
    B,
    /// Average: 16e-6.
    C,
    /// Poor: 64e-6.
    D,
    /// Very poor: 256e-6.
    E,
    /// 1024e-6.
    F,
    /// 4096e-6.
    G,
    /// 16384e-6.
    H,
}

impl RoadClass {
    const ALL: [RoadClass; 8] = [
        RoadClass::A,
        RoadClass::B,
        RoadClass::C,
        RoadClass::D,
        RoadClass::E,
        RoadClass::F,
        RoadClass::G,
        RoadClass::H,
    ];

    /// Phi0 of the class's centre line \[m²/(rad/m)\].
    pub fn phi0(self) -> f64 {
        let k = RoadClass::ALL.iter().position(|&c| c == self).unwrap_or(0) as i32;
        4f64.powi(k) * 1e-6
    }
}

impl FromStr for RoadClass {
    type Err = FieldError;

    fn from_str(s: &str) -> Result<Self, FieldError> {
        const LETTERS: &str = "ABCDEFGH";
        match (s.len(), LETTERS.find(s)) {
            (1, Some(i)) => Ok(RoadClass::ALL[i]),
            _ => Err(FieldError::text(
                "class",
                s,
                "one of A, B, C, D, E, F, G, H",
            )),
        }
    }
}

impl fmt::Display for RoadClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self:?}")
    }
}

/// The spectrum and discretization of a random road.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Iso8608Spec {
    /// Driving speed v, s = v t \[m/s\].
    pub speed_m_s: f64,
    /// PSD level at Omega0 = 1 rad/m \[m²/(rad/m)\].
    pub phi0: f64,
    /// Waviness w \[-\].
    pub waviness: f64,
    /// Number of harmonics N.
    pub n: usize,
    /// Lowest wave number \[rad/m\].
    pub omega_min_rad_m: f64,
    /// Highest wave number \[rad/m\].
    pub omega_max_rad_m: f64,
}

impl Iso8608Spec {
    /// The reference discretization of docs/model.md §10 (N = 200, 100 m to 0.1 m).
    pub fn reference(speed_m_s: f64, phi0: f64) -> Self {
        Iso8608Spec {
            speed_m_s,
            phi0,
            waviness: 2.0,
            n: 200,
            omega_min_rad_m: TAU / 100.0,
            omega_max_rad_m: TAU / 0.1,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), FieldError> {
        positive("speed_m_s", self.speed_m_s)?;
        positive("phi0", self.phi0)?;
        in_range("waviness", self.waviness, 0.0, 10.0)?;
        if !(2..=100_000).contains(&self.n) {
            return Err(FieldError::new(
                "n",
                self.n as f64,
                "an integer in [2, 100000]",
            ));
        }
        positive("omega_min_rad_m", self.omega_min_rad_m)?;
        if !(self.omega_max_rad_m.is_finite() && self.omega_max_rad_m > self.omega_min_rad_m) {
            return Err(FieldError::new(
                "omega_max_rad_m",
                self.omega_max_rad_m,
                format!("finite and > omega_min_rad_m ({})", self.omega_min_rad_m),
            ));
        }
        Ok(())
    }

    /// One-sided PSD Phi(Omega) \[m²/(rad/m)\].
    pub fn psd(&self, omega_rad_m: f64) -> f64 {
        self.phi0 * omega_rad_m.powf(-self.waviness)
    }

    /// Line spacing dOmega \[rad/m\].
    pub fn d_omega(&self) -> f64 {
        (self.omega_max_rad_m - self.omega_min_rad_m) / (self.n - 1) as f64
    }
}

/// The phases psi_i drawn from `seed`: ChaCha20 seeded by `seed_from_u64`,
/// each phase `2 pi k 2^-53` with k the top 53 bits of one `next_u64`.
pub fn seeded_phases(seed: u64, n: usize) -> Vec<f64> {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| TAU * ((rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)))
        .collect()
}

/// An ISO 8608 random road with its phases fixed.
#[derive(Debug, Clone, PartialEq)]
pub struct Iso8608Road {
    spec: Iso8608Spec,
    omega: Vec<f64>,
    amplitude: Vec<f64>,
    phase: Vec<f64>,
}

/// Why a phases file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum PhasesError {
    /// The file could not be read.
    #[error("PhasesError::Io: {}: {source}", path.display())]
    Io {
        /// The phases file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a JSON array of numbers.
    #[error("PhasesError::Parse: {}: {source} (expected a JSON array of phases in rad)", path.display())]
    Parse {
        /// The phases file.
        path: PathBuf,
        /// The JSON error, with line and column.
        source: serde_json::Error,
    },
    /// A phase is NaN or infinite, or there are fewer than 2.
    #[error("PhasesError::Invalid: {}: {source}", path.display())]
    Invalid {
        /// The phases file.
        path: PathBuf,
        /// Which entry and why.
        source: FieldError,
    },
}

/// Reads a JSON array of phases \[rad\].
pub fn load_phases(path: &Path) -> Result<Vec<f64>, PhasesError> {
    let text = crate::input_file::read_text(path, crate::input_file::MAX_TEXT_BYTES).map_err(
        |source| PhasesError::Io {
            path: path.to_path_buf(),
            source,
        },
    )?;
    let phases: Vec<f64> = serde_json::from_str(&text).map_err(|source| PhasesError::Parse {
        path: path.to_path_buf(),
        source,
    })?;
    check_phases(&phases).map_err(|source| PhasesError::Invalid {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(phases)
}

fn check_phases(phases: &[f64]) -> Result<(), FieldError> {
    if phases.len() < 2 {
        return Err(FieldError::new(
            "phases",
            phases.len() as f64,
            "an array of at least 2 phases",
        ));
    }
    for (i, &p) in phases.iter().enumerate() {
        if !p.is_finite() {
            return Err(FieldError::new(format!("phases[{i}]"), p, "finite"));
        }
    }
    Ok(())
}

impl Iso8608Road {
    /// A road with phases drawn from `seed`.
    pub fn seeded(spec: Iso8608Spec, seed: u64) -> Result<Self, FieldError> {
        spec.validate()?;
        Iso8608Road::with_phases(spec, seeded_phases(seed, spec.n))
    }

    /// A road with the given phases; N is taken from their number.
    pub fn with_phases(mut spec: Iso8608Spec, phases: Vec<f64>) -> Result<Self, FieldError> {
        check_phases(&phases)?;
        spec.n = phases.len();
        spec.validate()?;
        let d_omega = spec.d_omega();
        let omega: Vec<f64> = (0..spec.n)
            .map(|i| spec.omega_min_rad_m + i as f64 * d_omega)
            .collect();
        let amplitude = omega
            .iter()
            .map(|&o| (2.0 * spec.psd(o) * d_omega).sqrt())
            .collect();
        Ok(Iso8608Road {
            spec,
            omega,
            amplitude,
            phase: phases,
        })
    }

    /// The spectrum and discretization.
    pub fn spec(&self) -> &Iso8608Spec {
        &self.spec
    }

    /// The wave numbers Omega_i \[rad/m\].
    pub fn wave_numbers(&self) -> &[f64] {
        &self.omega
    }

    /// The amplitudes A_i \[m\].
    pub fn amplitudes(&self) -> &[f64] {
        &self.amplitude
    }

    /// The phases psi_i \[rad\].
    pub fn phases(&self) -> &[f64] {
        &self.phase
    }

    /// Variance of u over a long run: sum A_i²/2 \[m²\].
    pub fn variance_m2(&self) -> f64 {
        self.amplitude.iter().map(|a| 0.5 * a * a).sum()
    }

    /// `u`, `u_dot` at time t, by N direct sin/cos evaluations.
    pub fn sample(&self, t_s: f64) -> RoadSample {
        let v = self.spec.speed_m_s;
        let mut out = RoadSample::default();
        for ((&o, &a), &p) in self.omega.iter().zip(&self.amplitude).zip(&self.phase) {
            let (s, c) = (o * v * t_s + p).sin_cos();
            out.u_m += a * s;
            out.u_dot_m_s += a * o * v * c;
        }
        out
    }

    pub(super) fn phasors(&self, grid_s: f64) -> Phasors {
        Phasors::new(self, grid_s)
    }
}

/// Grid points between direct re-evaluations; bounds the rotation's drift
/// to about `ANCHOR_EVERY * eps` relative.
const ANCHOR_EVERY: u64 = 1024;

/// The harmonics on a time grid, advanced by one complex rotation per point.
#[derive(Debug, Clone)]
pub(super) struct Phasors {
    grid_s: f64,
    /// Omega_i v \[rad/s\].
    rate: Vec<f64>,
    phase: Vec<f64>,
    amp_u: LaneArray,
    amp_v: LaneArray,
    cos: LaneArray,
    sin: LaneArray,
    rot_cos: LaneArray,
    rot_sin: LaneArray,
    /// Grid index `cos`/`sin` hold; None before the first point.
    at_j: Option<u64>,
    kernel: Kernel,
}

impl Phasors {
    fn new(road: &Iso8608Road, grid_s: f64) -> Self {
        let n = road.omega.len().div_ceil(LANES) * LANES;
        let v = road.spec.speed_m_s;
        let pad = |mut x: Vec<f64>, fill: f64| {
            x.resize(n, fill);
            x
        };
        let rate: Vec<f64> = road.omega.iter().map(|o| o * v).collect();
        let amp_v: Vec<f64> = road
            .amplitude
            .iter()
            .zip(&rate)
            .map(|(a, r)| a * r)
            .collect();
        let (rot_sin, rot_cos): (Vec<f64>, Vec<f64>) =
            rate.iter().map(|r| (r * grid_s).sin_cos()).unzip();
        Phasors {
            grid_s,
            rate: pad(rate, 0.0),
            phase: pad(road.phase.clone(), 0.0),
            amp_u: LaneArray::padded(&road.amplitude, n, 0.0),
            amp_v: LaneArray::padded(&amp_v, n, 0.0),
            cos: LaneArray::padded(&[], n, 1.0),
            sin: LaneArray::padded(&[], n, 0.0),
            rot_cos: LaneArray::padded(&rot_cos, n, 1.0),
            rot_sin: LaneArray::padded(&rot_sin, n, 0.0),
            at_j: None,
            kernel: Kernel::detect(),
        }
    }

    /// `u`, `u_dot` at grid index j; a function of j alone.
    #[inline]
    pub(super) fn at(&mut self, j: u64) -> RoadSample {
        let k = j % ANCHOR_EVERY;
        match self.at_j {
            Some(cur) if cur == j => return self.sums(),
            Some(cur) if cur + 1 == j && k != 0 => return self.rotate_and_sum(),
            _ => {}
        }
        self.anchor(j - k);
        for _ in 0..k {
            self.rotate_and_sum();
        }
        self.at_j = Some(j);
        self.sums()
    }

    fn anchor(&mut self, j: u64) {
        let t = j as f64 * self.grid_s;
        for i in 0..self.rate.len() {
            let (s, c) = (self.rate[i] * t + self.phase[i]).sin_cos();
            self.sin[i] = s;
            self.cos[i] = c;
        }
        self.at_j = Some(j);
    }

    #[inline]
    fn rotate_and_sum(&mut self) -> RoadSample {
        let (acc_u, acc_v) = self.kernel.rotate(Harmonics {
            cos: &mut self.cos,
            sin: &mut self.sin,
            rot_cos: &self.rot_cos,
            rot_sin: &self.rot_sin,
            amp_u: &self.amp_u,
            amp_v: &self.amp_v,
        });
        if let Some(j) = self.at_j.as_mut() {
            *j += 1;
        }
        RoadSample {
            u_m: (acc_u[0] + acc_u[1]) + (acc_u[2] + acc_u[3]),
            u_dot_m_s: (acc_v[0] + acc_v[1]) + (acc_v[2] + acc_v[3]),
        }
    }

    fn sums(&self) -> RoadSample {
        let mut acc_u = [0.0; LANES];
        let mut acc_v = [0.0; LANES];
        for (i, ((s, c), (au, av))) in self
            .sin
            .iter()
            .zip(self.cos.iter())
            .zip(self.amp_u.iter().zip(self.amp_v.iter()))
            .enumerate()
        {
            acc_u[i % LANES] += au * s;
            acc_v[i % LANES] += av * c;
        }
        RoadSample {
            u_m: (acc_u[0] + acc_u[1]) + (acc_u[2] + acc_u[3]),
            u_dot_m_s: (acc_v[0] + acc_v[1]) + (acc_v[2] + acc_v[3]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn road() -> Iso8608Road {
        Iso8608Road::seeded(Iso8608Spec::reference(22.222, RoadClass::C.phi0()), 1).unwrap()
    }

    #[test]
    fn classes_follow_powers_of_four() {
        assert_eq!(RoadClass::A.phi0(), 1e-6);
        assert_eq!(RoadClass::C.phi0(), 16e-6);
        assert_eq!(RoadClass::E.phi0(), 256e-6);
        assert_eq!("E".parse::<RoadClass>().unwrap(), RoadClass::E);
        let e = "Q".parse::<RoadClass>().unwrap_err();
        assert_eq!(e.field, "class");
        assert!("AB".parse::<RoadClass>().is_err());
    }

    #[test]
    fn phasor_grid_matches_direct_evaluation() {
        let r = road();
        let grid = 0.0005;
        let mut ph = r.phasors(grid);
        let rms = r.variance_m2().sqrt();
        for j in 0..5000u64 {
            let a = ph.at(j);
            let b = r.sample(j as f64 * grid);
            assert!((a.u_m - b.u_m).abs() < 1e-12 * rms.max(1.0), "j={j}");
            assert!((a.u_dot_m_s - b.u_dot_m_s).abs() < 1e-9, "j={j}");
        }
    }

    #[test]
    fn phasor_value_depends_on_the_index_alone() {
        let r = road();
        let mut seq = r.phasors(0.001);
        let values: Vec<RoadSample> = (0..3000).map(|j| seq.at(j)).collect();
        let mut jumpy = r.phasors(0.001);
        for &j in &[2999u64, 17, 1024, 1023, 2048, 5, 0, 2500] {
            let v = jumpy.at(j);
            assert_eq!(v.u_m.to_bits(), values[j as usize].u_m.to_bits(), "j={j}");
            assert_eq!(
                v.u_dot_m_s.to_bits(),
                values[j as usize].u_dot_m_s.to_bits()
            );
        }
    }

    #[test]
    fn seeded_phases_are_uniform_and_stable() {
        let a = seeded_phases(1, 200);
        assert_eq!(a, seeded_phases(1, 200));
        assert_ne!(a, seeded_phases(2, 200));
        assert!(a.iter().all(|p| (0.0..TAU).contains(p)));
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        assert!((mean - std::f64::consts::PI).abs() < 0.4, "{mean}");
    }

    #[test]
    fn bad_spectrum_names_the_field() {
        let mut s = Iso8608Spec::reference(22.222, 16e-6);
        s.n = 1;
        assert_eq!(Iso8608Road::seeded(s, 1).unwrap_err().field, "n");
        let mut s = Iso8608Spec::reference(22.222, 16e-6);
        s.omega_max_rad_m = 0.01;
        assert_eq!(
            Iso8608Road::seeded(s, 1).unwrap_err().field,
            "omega_max_rad_m"
        );
        let s = Iso8608Spec::reference(22.222, -1.0);
        assert_eq!(Iso8608Road::seeded(s, 1).unwrap_err().field, "phi0");
        let e = Iso8608Road::with_phases(Iso8608Spec::reference(5.0, 1e-6), vec![0.0, f64::NAN])
            .unwrap_err();
        assert_eq!(e.field, "phases[1]");
    }
}
