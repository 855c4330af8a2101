//! [`RoadSample`], what every road answers: a leaf, so that the roads and
//! the sampler over them share it without importing from one another.

/// Plate displacement and velocity at one time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadSample {
    /// Plate displacement u \[m\].
    pub u_m: f64,
    /// Plate velocity u_dot \[m/s\].
    pub u_dot_m_s: f64,
}
