//! The ISO 8608 road generator: variance (docs/model.md §10), Welch PSD against
//! Phi0 Omega^-w per octave band, and same-seed bit identity.

use std::f64::consts::TAU;

use qrm_plant::road::{seeded_phases, Iso8608Road, Iso8608Spec, RoadClass};
use qrm_plant::RoadProfile;
use rustfft::{num_complex::Complex, FftPlanner};

const V: f64 = 22.222;

fn class_c() -> Iso8608Road {
    Iso8608Road::seeded(Iso8608Spec::reference(V, RoadClass::C.phi0()), 1).unwrap()
}

#[test]
fn variance_is_the_sum_of_line_powers() {
    let road = class_c();
    let spec = road.spec();
    // Independently of the generator's amplitudes: sum Phi(Omega_i) dOmega.
    let d_omega = (spec.omega_max_rad_m - spec.omega_min_rad_m) / (spec.n - 1) as f64;
    let expected: f64 = (0..spec.n)
        .map(|i| {
            let o = spec.omega_min_rad_m + i as f64 * d_omega;
            spec.phi0 * o.powf(-spec.waviness) * d_omega
        })
        .sum();
    assert!((road.variance_m2() / expected - 1.0).abs() < 1e-12);
    // Measured over 2000 s of road at 10 ms.
    let n = 200_000;
    let (mut s1, mut s2) = (0.0, 0.0);
    for k in 0..n {
        let u = road.sample(k as f64 * 0.01).u_m;
        s1 += u;
        s2 += u * u;
    }
    let mean = s1 / n as f64;
    let var = s2 / n as f64 - mean * mean;
    assert!(
        (var / expected - 1.0).abs() < 0.02,
        "measured {var:e} vs {expected:e}"
    );
}

/// One-sided Welch PSD in rad/m of `x` sampled every `dx` m (Hann, 50 % overlap).
fn welch(x: &[f64], dx: f64, seg: usize) -> (Vec<f64>, Vec<f64>) {
    let w: Vec<f64> = (0..seg)
        .map(|i| 0.5 * (1.0 - (TAU * i as f64 / seg as f64).cos()))
        .collect();
    let u: f64 = w.iter().map(|v| v * v).sum();
    let fft = FftPlanner::new().plan_fft_forward(seg);
    let mut psd = vec![0.0; seg / 2 + 1];
    let mut count = 0;
    let mut start = 0;
    while start + seg <= x.len() {
        let mean = x[start..start + seg].iter().sum::<f64>() / seg as f64;
        let mut buf: Vec<Complex<f64>> = (0..seg)
            .map(|i| Complex::new((x[start + i] - mean) * w[i], 0.0))
            .collect();
        fft.process(&mut buf);
        for (k, p) in psd.iter_mut().enumerate() {
            let scale = if k == 0 || k == seg / 2 { 1.0 } else { 2.0 };
            *p += scale * buf[k].norm_sqr() * dx / (TAU * u);
        }
        count += 1;
        start += seg / 2;
    }
    let omega = (0..psd.len())
        .map(|k| TAU * k as f64 / (seg as f64 * dx))
        .collect();
    (omega, psd.into_iter().map(|p| p / count as f64).collect())
}

#[test]
fn welch_psd_follows_phi0_per_octave_band() {
    for class in [RoadClass::A, RoadClass::C, RoadClass::E] {
        let road = Iso8608Road::seeded(Iso8608Spec::reference(V, class.phi0()), 7).unwrap();
        let spec = *road.spec();
        let dx = 0.02;
        let seg = 8192;
        let n = seg * 8;
        let x: Vec<f64> = (0..n).map(|k| road.sample(k as f64 * dx / V).u_m).collect();
        let (omega, psd) = welch(&x, dx, seg);
        let d_bin = omega[1];
        for (lo, hi) in [(2.0, 4.0), (4.0, 8.0), (8.0, 16.0), (16.0, 32.0)] {
            let measured: f64 = omega
                .iter()
                .zip(&psd)
                .filter(|(o, _)| **o >= lo && **o < hi)
                .map(|(_, p)| p * d_bin)
                .sum();
            // Phi0 Omega^-w integrated over the band (w = 2).
            let continuous = spec.phi0 * (1.0 / lo - 1.0 / hi);
            let lines: f64 = road
                .wave_numbers()
                .iter()
                .zip(road.amplitudes())
                .filter(|(o, _)| **o >= lo && **o < hi)
                .map(|(_, a)| 0.5 * a * a)
                .sum();
            let r_cont = measured / continuous;
            let r_lines = measured / lines;
            assert!(
                (r_cont - 1.0).abs() < 0.15,
                "{class} [{lo},{hi}): PSD/Phi = {r_cont}"
            );
            assert!(
                (r_lines - 1.0).abs() < 0.05,
                "{class} [{lo},{hi}): PSD/lines = {r_lines}"
            );
        }
    }
}

#[test]
fn same_seed_same_bits() {
    // Committed: the generator must not change under us (ChaCha20, seed 1).
    let p = seeded_phases(1, 4);
    let bits: Vec<u64> = p.iter().map(|v| v.to_bits()).collect();
    let again: Vec<u64> = seeded_phases(1, 4).iter().map(|v| v.to_bits()).collect();
    assert_eq!(bits, again);
    let hash = fnv1a(seeded_phases(1, 200).iter().map(|v| v.to_bits()));
    assert_eq!(
        hash, GOLDEN_PHASES_SEED1,
        "seeded phases changed: {hash:#018x}"
    );

    let road = RoadProfile::Iso8608(class_c());
    let run = || {
        let mut s = road.sampler(0.0005);
        fnv1a((0..20_000).flat_map(|j| {
            let r = s.sample(j);
            [r.u_m.to_bits(), r.u_dot_m_s.to_bits()]
        }))
    };
    assert_eq!(run(), run());
}

const GOLDEN_PHASES_SEED1: u64 = 0xbf53f3367f7c6381;

fn fnv1a(words: impl Iterator<Item = u64>) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for w in words {
        for b in w.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
    }
    h
}
