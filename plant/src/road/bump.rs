//! Single bumps driven over at constant speed: x = v t (docs/model.md §10).

use std::f64::consts::TAU;

use super::sample::RoadSample;
use crate::error::{finite, non_negative, positive, FieldError};

/// The geometry shared by both bumps.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Bump {
    speed_m_s: f64,
    height_m: f64,
    length_m: f64,
    start_m: f64,
}

impl Bump {
    fn new(speed_m_s: f64, height_m: f64, length_m: f64, start_m: f64) -> Result<Self, FieldError> {
        Ok(Bump {
            speed_m_s: positive("speed_m_s", speed_m_s)?,
            height_m: finite("height_m", height_m)?,
            length_m: positive("length_m", length_m)?,
            start_m: non_negative("start_m", start_m)?,
        })
    }

    /// Distance into the bump at time t \[m\].
    fn offset_m(&self, t_s: f64) -> f64 {
        self.speed_m_s * t_s - self.start_m
    }
}

/// Rectangular bump (eq 18): `u = H` for `0 <= x - s0 < l`, 0 elsewhere.
///
/// A true step for a point contact: `u_dot` is a Dirac pulse the model does
/// not need, so it is reported as 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RectBump(Bump);

impl RectBump {
    /// A bump of `height_m` (negative: a pothole) and `length_m`, starting at
    /// `start_m`, driven over at `speed_m_s`.
    pub fn new(
        speed_m_s: f64,
        height_m: f64,
        length_m: f64,
        start_m: f64,
    ) -> Result<Self, FieldError> {
        Bump::new(speed_m_s, height_m, length_m, start_m).map(RectBump)
    }

    /// `u`, `u_dot` at time t.
    pub fn sample(&self, t_s: f64) -> RoadSample {
        let x = self.0.offset_m(t_s);
        let on = (0.0..self.0.length_m).contains(&x);
        RoadSample {
            u_m: if on { self.0.height_m } else { 0.0 },
            u_dot_m_s: 0.0,
        }
    }

    /// Times the plate jumps \[s\], for aligning steps with the edges.
    pub fn edge_times_s(&self) -> [f64; 2] {
        let b = &self.0;
        [
            b.start_m / b.speed_m_s,
            (b.start_m + b.length_m) / b.speed_m_s,
        ]
    }
}

/// Cosine bump (eq 19 corrected): `u = H/2 (1 - cos(2 pi (x - s0)/l))` on `0 <= x - s0 <= l`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CosineBump(Bump);

impl CosineBump {
    /// A bump of `height_m` and `length_m` starting at `start_m`, at `speed_m_s`.
    pub fn new(
        speed_m_s: f64,
        height_m: f64,
        length_m: f64,
        start_m: f64,
    ) -> Result<Self, FieldError> {
        Bump::new(speed_m_s, height_m, length_m, start_m).map(CosineBump)
    }

    /// When the wheel leaves the bump \[s\].
    pub fn end_s(&self) -> f64 {
        (self.0.start_m + self.0.length_m) / self.0.speed_m_s
    }

    /// The reference bump of docs/model.md §10: H = 5 cm, l = 0.5 m, s0 = 1 m.
    pub fn reference(speed_m_s: f64) -> Result<Self, FieldError> {
        CosineBump::new(speed_m_s, 0.05, 0.5, 1.0)
    }

    /// `u`, `u_dot` at time t.
    pub fn sample(&self, t_s: f64) -> RoadSample {
        let b = &self.0;
        let x = b.offset_m(t_s);
        if !(0.0..=b.length_m).contains(&x) {
            return RoadSample::default();
        }
        let (s, c) = (TAU * x / b.length_m).sin_cos();
        RoadSample {
            u_m: 0.5 * b.height_m * (1.0 - c),
            u_dot_m_s: 0.5 * b.height_m * (TAU * b.speed_m_s / b.length_m) * s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_bump_shape_and_velocity() {
        let b = CosineBump::reference(5.0).unwrap();
        assert_eq!(b.sample(0.0), RoadSample::default());
        // Top of the bump at x - s0 = l/2: t = 1.25 m / 5 m/s.
        let top = b.sample(0.25);
        assert!((top.u_m - 0.05).abs() < 1e-15);
        assert!(top.u_dot_m_s.abs() < 1e-12);
        // u_dot is the time derivative of u.
        let (t, h) = (0.22, 1e-6);
        let fd = (b.sample(t + h).u_m - b.sample(t - h).u_m) / (2.0 * h);
        assert!((fd - b.sample(t).u_dot_m_s).abs() < 1e-7);
        assert_eq!(b.sample(0.31).u_m, 0.0);
    }

    #[test]
    fn rect_bump_edges() {
        let b = RectBump::new(5.0, 0.02, 0.5, 1.0).unwrap();
        assert_eq!(b.edge_times_s(), [0.2, 0.3]);
        assert_eq!(b.sample(0.1999).u_m, 0.0);
        assert_eq!(b.sample(0.2).u_m, 0.02);
        assert_eq!(b.sample(0.2999).u_m, 0.02);
        assert_eq!(b.sample(0.3).u_m, 0.0);
    }

    #[test]
    fn bad_geometry_names_the_field() {
        let e = CosineBump::new(0.0, 0.05, 0.5, 1.0).unwrap_err();
        assert_eq!(e.field, "speed_m_s");
        let e = RectBump::new(5.0, f64::NAN, 0.5, 1.0).unwrap_err();
        assert_eq!(e.field, "height_m");
        let e = RectBump::new(5.0, 0.1, -0.5, 1.0).unwrap_err();
        assert_eq!(e.field, "length_m");
    }
}
