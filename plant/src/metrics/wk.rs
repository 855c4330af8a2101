//! ISO 2631-1 frequency weighting W_k (vertical, whole body) as a cascade of
//! four biquads: band limiting (0.4 Hz high-pass, 100 Hz low-pass, Q = 1/sqrt 2),
//! the acceleration-velocity transition (f3 = f4 = 12.5 Hz, Q4 = 0.63) and the
//! upward step (f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91).
//! Each analog section is mapped by the bilinear transform, pre-warped at
//! its own pole frequency.

use std::f64::consts::{FRAC_1_SQRT_2, TAU};

/// One second-order section, direct form II transposed.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    z: [f64; 2],
}

impl Biquad {
    /// Maps `(b2 s² + b1 s + b0) / (s² + a1 s + a0)` at sampling step `dt_s`,
    /// pre-warped at `omega_p` \[rad/s\].
    fn bilinear(num: [f64; 3], den: [f64; 3], omega_p: f64, dt_s: f64) -> Biquad {
        let k = omega_p / (0.5 * omega_p * dt_s).tan();
        let k2 = k * k;
        let map = |c: [f64; 3]| {
            let [c2, c1, c0] = c;
            [
                c2 * k2 + c1 * k + c0,
                2.0 * (c0 - c2 * k2),
                c2 * k2 - c1 * k + c0,
            ]
        };
        let (n, d) = (map(num), map(den));
        Biquad {
            b: [n[0] / d[0], n[1] / d[0], n[2] / d[0]],
            a: [d[1] / d[0], d[2] / d[0]],
            z: [0.0; 2],
        }
    }

    #[inline]
    fn run(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.z[0];
        self.z[0] = self.b[1] * x - self.a[0] * y + self.z[1];
        self.z[1] = self.b[2] * x - self.a[1] * y;
        y
    }

    /// |H(e^{j omega dt})|.
    fn gain(&self, omega: f64, dt_s: f64) -> f64 {
        let (s1, c1) = (omega * dt_s).sin_cos();
        let (s2, c2) = (2.0 * omega * dt_s).sin_cos();
        let num = (
            self.b[0] + self.b[1] * c1 + self.b[2] * c2,
            -(self.b[1] * s1 + self.b[2] * s2),
        );
        let den = (
            1.0 + self.a[0] * c1 + self.a[1] * c2,
            -(self.a[0] * s1 + self.a[1] * s2),
        );
        (num.0.hypot(num.1)) / (den.0.hypot(den.1))
    }
}

/// The W_k weighting filter at a fixed sampling step.
#[derive(Debug, Clone, PartialEq)]
pub struct WkFilter {
    sections: Vec<Biquad>,
    dt_s: f64,
}

impl WkFilter {
    /// The filter for samples `dt_s` apart. Above 0.45 of the sampling rate the
    /// 100 Hz band limit cannot be represented and is left out: W_k already
    /// falls off there.
    pub fn new(dt_s: f64) -> WkFilter {
        let w = |f: f64| TAU * f;
        let q1 = FRAC_1_SQRT_2;
        let (w1, w2, w3, w4, w5, w6) = (w(0.4), w(100.0), w(12.5), w(12.5), w(2.37), w(3.35));
        let (q4, q5, q6) = (0.63, 0.91, 0.91);
        let mut sections = vec![Biquad::bilinear(
            [1.0, 0.0, 0.0],
            [1.0, w1 / q1, w1 * w1],
            w1,
            dt_s,
        )];
        if 100.0 < 0.45 / dt_s {
            sections.push(Biquad::bilinear(
                [0.0, 0.0, w2 * w2],
                [1.0, w2 / q1, w2 * w2],
                w2,
                dt_s,
            ));
        }
        sections.push(Biquad::bilinear(
            [0.0, w4 * w4 / w3, w4 * w4],
            [1.0, w4 / q4, w4 * w4],
            w4,
            dt_s,
        ));
        // DC gain (f5/f6)^2 ~ 0.5 and unity at high frequency, as ISO's table has it.
        sections.push(Biquad::bilinear(
            [1.0, w5 / q5, w5 * w5],
            [1.0, w6 / q6, w6 * w6],
            w6,
            dt_s,
        ));
        WkFilter { sections, dt_s }
    }

    /// Filters one sample.
    #[inline]
    pub fn run(&mut self, x: f64) -> f64 {
        self.sections.iter_mut().fold(x, |v, s| s.run(v))
    }

    /// The weighting's magnitude at `f_hz`.
    pub fn gain(&self, f_hz: f64) -> f64 {
        self.sections
            .iter()
            .map(|s| s.gain(TAU * f_hz, self.dt_s))
            .product()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ISO 2631-1:1997 Table 3, W_k, at one-third-octave centres.
    const TABLE: [(f64, f64); 12] = [
        (0.5, 0.418),
        (1.0, 0.482),
        (1.6, 0.494),
        (2.0, 0.531),
        (3.15, 0.804),
        (4.0, 0.967),
        (6.3, 1.054),
        (8.0, 1.036),
        (12.5, 0.902),
        (16.0, 0.768),
        (31.5, 0.405),
        (63.0, 0.186),
    ];

    #[test]
    fn gain_follows_the_iso_table() {
        for dt in [1e-3, 1e-4] {
            let f = WkFilter::new(dt);
            for (hz, want) in TABLE {
                let got = f.gain(hz);
                assert!(
                    (got / want - 1.0).abs() < 0.02,
                    "dt={dt} {hz} Hz: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn filtered_sine_has_the_table_gain() {
        let dt = 1e-3;
        let mut f = WkFilter::new(dt);
        let (hz, want) = (8.0, 1.036);
        let mut sum = 0.0;
        let mut n = 0;
        for k in 0..20_000 {
            let y = f.run((TAU * hz * k as f64 * dt).sin());
            if k >= 10_000 {
                sum += y * y;
                n += 1;
            }
        }
        let rms = (sum / n as f64).sqrt();
        assert!((rms * 2f64.sqrt() / want - 1.0).abs() < 0.02, "{rms}");
    }
}
