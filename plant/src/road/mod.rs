//! Road inputs u(t) for the rig plate (docs/model.md §10).
//!
//! A [`RoadProfile`] answers `u` and `u_dot` at any time. A [`RoadSampler`]
//! answers them on a fixed time grid (the integration's stage times) and is
//! what the step loop uses: it caches the last point and, for the ISO 8608
//! road, advances the harmonics by a phasor rotation instead of calling
//! sin/cos N times. Its value at grid index j depends on j alone, so
//! same-seed runs are bit-identical however they are stepped.

mod bump;
mod drive_file;
pub(crate) mod iso8608;
mod rotate;
mod sample;
mod sweep;

pub use bump::{CosineBump, RectBump};
pub use drive_file::{DriveFileError, DriveTrace};
pub use iso8608::{load_phases, seeded_phases, Iso8608Road, Iso8608Spec, PhasesError, RoadClass};
pub use sample::RoadSample;
pub use sweep::{SineSweep, SweepLaw};

/// A road input for the rig plate.
#[derive(Debug, Clone, PartialEq)]
pub enum RoadProfile {
    /// The plate at a fixed height \[m\].
    Flat {
        /// Plate height \[m\].
        height_m: f64,
    },
    /// Rectangular bump (eq 18).
    RectBump(RectBump),
    /// Cosine bump (eq 19 corrected).
    CosineBump(CosineBump),
    /// ISO 8608 random road (eqs 20-26).
    Iso8608(Iso8608Road),
    /// A recorded plate trace, linearly interpolated.
    DriveFile(DriveTrace),
    /// Sine sweep of the plate.
    SineSweep(SineSweep),
}

impl RoadProfile {
    /// `u` and `u_dot` at time `t_s`, evaluated directly.
    pub fn sample(&self, t_s: f64) -> RoadSample {
        match self {
            RoadProfile::Flat { height_m } => RoadSample {
                u_m: *height_m,
                u_dot_m_s: 0.0,
            },
            RoadProfile::RectBump(b) => b.sample(t_s),
            RoadProfile::CosineBump(b) => b.sample(t_s),
            RoadProfile::Iso8608(r) => r.sample(t_s),
            RoadProfile::DriveFile(d) => d.sample(t_s),
            RoadProfile::SineSweep(s) => s.sample(t_s),
        }
    }

    /// A sampler on the grid `t_j = j * grid_s`.
    pub fn sampler(&self, grid_s: f64) -> RoadSampler {
        let phasors = match self {
            RoadProfile::Iso8608(r) => Some(r.phasors(grid_s)),
            _ => None,
        };
        RoadSampler {
            profile: self.clone(),
            grid_s,
            phasors,
            cached: None,
        }
    }

    /// A single bump's end: when the wheel has left it \[s\] (`None` for
    /// other roads).
    pub fn bump_end_s(&self) -> Option<f64> {
        match self {
            RoadProfile::RectBump(b) => Some(b.edge_times_s()[1]),
            RoadProfile::CosineBump(b) => Some(b.end_s()),
            _ => None,
        }
    }

    /// Short kind name, as in the scenario file.
    pub fn kind(&self) -> &'static str {
        match self {
            RoadProfile::Flat { .. } => "flat",
            RoadProfile::RectBump(_) => "rect_bump",
            RoadProfile::CosineBump(_) => "cosine_bump",
            RoadProfile::Iso8608(_) => "iso8608",
            RoadProfile::DriveFile(_) => "drive_file",
            RoadProfile::SineSweep(_) => "sine_sweep",
        }
    }
}

/// Evaluates a road on a fixed time grid; allocation-free after creation.
#[derive(Debug, Clone)]
pub struct RoadSampler {
    profile: RoadProfile,
    grid_s: f64,
    phasors: Option<iso8608::Phasors>,
    cached: Option<(u64, RoadSample)>,
}

impl RoadSampler {
    /// The grid spacing \[s\].
    pub fn grid_s(&self) -> f64 {
        self.grid_s
    }

    /// The time of grid index `j` \[s\].
    #[inline]
    pub fn time_s(&self, j: u64) -> f64 {
        j as f64 * self.grid_s
    }

    /// `u` and `u_dot` at grid index `j` (time `j * grid_s`).
    #[inline]
    pub fn sample(&mut self, j: u64) -> RoadSample {
        if let Some((cj, s)) = self.cached {
            if cj == j {
                return s;
            }
        }
        let s = match &mut self.phasors {
            Some(ph) => ph.at(j),
            None => self.profile.sample(self.time_s(j)),
        };
        self.cached = Some((j, s));
        s
    }

    /// The profile sampled.
    pub fn profile(&self) -> &RoadProfile {
        &self.profile
    }
}
