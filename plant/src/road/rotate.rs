//! The phasor kernel of the ISO 8608 road: every harmonic's (cos, sin)
//! turned by its own rotation, and the two weighted sums, in four lanes
//! (harmonic i in lane i mod 4).
//!
//! The portable loop is what the compiler makes of it (mostly scalar on
//! baseline x86_64); with AVX the same arithmetic runs four lanes to an
//! instruction. The results are the same bits: each lane does the same
//! IEEE multiplications, additions and subtractions in the same order (Rust
//! never fuses a multiply and an add), so a trajectory does not depend on
//! the CPU it ran on.

/// Lanes; the harmonics are padded to a multiple.
pub(super) const LANES: usize = 4;

/// Four lanes of one harmonic array, aligned to their own size: a
/// four-lane load from an array of plain `f64`s (16-byte aligned by the
/// allocator) straddles two cache lines every other time.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(32))]
struct Block([f64; LANES]);

/// One harmonic array, padded to a multiple of [`LANES`] and stored in
/// aligned four-lane blocks; read and written as a slice of `f64`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct LaneArray(Vec<Block>);

impl LaneArray {
    /// `values`, padded with `fill` to `n` (a multiple of [`LANES`], at
    /// least `values.len()`).
    pub(super) fn padded(values: &[f64], n: usize, fill: f64) -> LaneArray {
        debug_assert!(n % LANES == 0 && n >= values.len());
        let mut blocks = vec![Block([fill; LANES]); n / LANES];
        for (i, &v) in values.iter().enumerate() {
            blocks[i / LANES].0[i % LANES] = v;
        }
        LaneArray(blocks)
    }
}

impl std::ops::Deref for LaneArray {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        // SAFETY: a `Block` is LANES f64s with no padding (repr(C), size
        // 32 = its alignment), so the blocks are LANES * len f64s in a row.
        unsafe { std::slice::from_raw_parts(self.0.as_ptr().cast(), self.0.len() * LANES) }
    }
}

impl std::ops::DerefMut for LaneArray {
    fn deref_mut(&mut self) -> &mut [f64] {
        // SAFETY: as in `deref`, with the unique borrow of the blocks.
        unsafe { std::slice::from_raw_parts_mut(self.0.as_mut_ptr().cast(), self.0.len() * LANES) }
    }
}

/// The harmonics' arrays, all of one length, a multiple of [`LANES`].
pub(super) struct Harmonics<'a> {
    pub cos: &'a mut [f64],
    pub sin: &'a mut [f64],
    pub rot_cos: &'a [f64],
    pub rot_sin: &'a [f64],
    pub amp_u: &'a [f64],
    pub amp_v: &'a [f64],
}

/// Which implementation runs; chosen once, when the road is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kernel {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx,
}

impl Kernel {
    /// The fastest this CPU has.
    pub(super) fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            return Kernel::Avx;
        }
        Kernel::Portable
    }

    /// Turns every phasor one grid step on and returns the lane sums
    /// `(sum amp_u sin, sum amp_v cos)`.
    #[inline]
    pub(super) fn rotate(self, h: Harmonics<'_>) -> ([f64; LANES], [f64; LANES]) {
        let n = h.cos.len();
        assert!(
            n % LANES == 0
                && [
                    h.sin.len(),
                    h.rot_cos.len(),
                    h.rot_sin.len(),
                    h.amp_u.len(),
                    h.amp_v.len()
                ]
                .iter()
                .all(|&m| m == n),
            "harmonic arrays of one padded length"
        );
        match self {
            Kernel::Portable => portable(h),
            // SAFETY: `Avx` is only made by `detect` on a CPU that has AVX;
            // the lengths were checked above.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx => unsafe { avx(h) },
        }
    }
}

fn portable(h: Harmonics<'_>) -> ([f64; LANES], [f64; LANES]) {
    let mut acc_u = [0.0; LANES];
    let mut acc_v = [0.0; LANES];
    let chunks = h
        .cos
        .chunks_exact_mut(LANES)
        .zip(h.sin.chunks_exact_mut(LANES))
        .zip(h.rot_cos.chunks_exact(LANES))
        .zip(h.rot_sin.chunks_exact(LANES))
        .zip(h.amp_u.chunks_exact(LANES))
        .zip(h.amp_v.chunks_exact(LANES));
    for (((((c, s), rc), rs), au), av) in chunks {
        for l in 0..LANES {
            let (c0, s0) = (c[l], s[l]);
            let c1 = c0 * rc[l] - s0 * rs[l];
            let s1 = s0 * rc[l] + c0 * rs[l];
            c[l] = c1;
            s[l] = s1;
            acc_u[l] += au[l] * s1;
            acc_v[l] += av[l] * c1;
        }
    }
    (acc_u, acc_v)
}

/// [`portable`], four lanes to an instruction.
///
/// # Safety
/// The CPU has AVX; every array holds `h.cos.len()` values, a multiple of 4.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn avx(h: Harmonics<'_>) -> ([f64; LANES], [f64; LANES]) {
    use std::arch::x86_64::{
        _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_setzero_pd, _mm256_storeu_pd,
        _mm256_sub_pd,
    };
    let mut acc_u = _mm256_setzero_pd();
    let mut acc_v = _mm256_setzero_pd();
    let (c, s) = (h.cos.as_mut_ptr(), h.sin.as_mut_ptr());
    let (rc, rs) = (h.rot_cos.as_ptr(), h.rot_sin.as_ptr());
    let (au, av) = (h.amp_u.as_ptr(), h.amp_v.as_ptr());
    let mut i = 0;
    while i < h.cos.len() {
        // SAFETY: i + 4 <= len for every array (the caller's promise);
        // unaligned loads and stores.
        unsafe {
            let (c0, s0) = (_mm256_loadu_pd(c.add(i)), _mm256_loadu_pd(s.add(i)));
            let (rc, rs) = (_mm256_loadu_pd(rc.add(i)), _mm256_loadu_pd(rs.add(i)));
            let c1 = _mm256_sub_pd(_mm256_mul_pd(c0, rc), _mm256_mul_pd(s0, rs));
            let s1 = _mm256_add_pd(_mm256_mul_pd(s0, rc), _mm256_mul_pd(c0, rs));
            _mm256_storeu_pd(c.add(i), c1);
            _mm256_storeu_pd(s.add(i), s1);
            acc_u = _mm256_add_pd(acc_u, _mm256_mul_pd(_mm256_loadu_pd(au.add(i)), s1));
            acc_v = _mm256_add_pd(acc_v, _mm256_mul_pd(_mm256_loadu_pd(av.add(i)), c1));
        }
        i += LANES;
    }
    let (mut u, mut v) = ([0.0; LANES], [0.0; LANES]);
    // SAFETY: four f64 each.
    unsafe {
        _mm256_storeu_pd(u.as_mut_ptr(), acc_u);
        _mm256_storeu_pd(v.as_mut_ptr(), acc_v);
    }
    (u, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Harmonics turning by awkward angles, with amplitudes over many decades.
    fn arrays(n: usize) -> [Vec<f64>; 6] {
        let f = |i: usize, a: f64| ((i as f64 + 1.0) * a).sin();
        let cos = (0..n).map(|i| f(i, 0.37).abs().sqrt()).collect::<Vec<_>>();
        let sin = cos.iter().map(|c| (1.0 - c * c).sqrt()).collect();
        let rot: Vec<f64> = (0..n).map(|i| 1e-3 * (i as f64 + 0.5)).collect();
        [
            cos,
            sin,
            rot.iter().map(|r| r.cos()).collect(),
            rot.iter().map(|r| r.sin()).collect(),
            (0..n)
                .map(|i| f(i, 1.3) * 10f64.powi(-(i as i32 % 9)))
                .collect(),
            (0..n)
                .map(|i| f(i, 2.9) * 10f64.powi(i as i32 % 7 - 3))
                .collect(),
        ]
    }

    fn run(kernel: Kernel, a: &mut [Vec<f64>; 6], turns: usize) -> Vec<u64> {
        let [cos, sin, rc, rs, au, av] = a;
        let mut bits = Vec::new();
        for _ in 0..turns {
            let (u, v) = kernel.rotate(Harmonics {
                cos,
                sin,
                rot_cos: rc,
                rot_sin: rs,
                amp_u: au,
                amp_v: av,
            });
            bits.extend(u.iter().chain(&v).map(|x| x.to_bits()));
        }
        bits.extend(cos.iter().chain(sin.iter()).map(|x| x.to_bits()));
        bits
    }

    #[test]
    fn every_kernel_gives_the_portable_bits() {
        let kernel = Kernel::detect();
        if kernel == Kernel::Portable {
            eprintln!("skipped: this CPU has no faster kernel than the portable one");
            return;
        }
        for n in [4, 8, 200, 1000] {
            let (mut a, mut b) = (arrays(n), arrays(n));
            assert_eq!(
                run(Kernel::Portable, &mut a, 300),
                run(kernel, &mut b, 300),
                "{kernel:?}, {n} harmonics"
            );
        }
    }

    #[test]
    fn a_lane_array_is_padded_and_aligned_to_four_lanes() {
        let mut a = LaneArray::padded(&[1.0, 2.0, 3.0, 4.0, 5.0], 8, -1.0);
        assert_eq!(&a[..], &[1.0, 2.0, 3.0, 4.0, 5.0, -1.0, -1.0, -1.0]);
        assert_eq!(a.as_ptr() as usize % 32, 0, "32-byte aligned");
        a[5] = 6.0;
        assert_eq!(a[5], 6.0);
        assert_eq!(LaneArray::padded(&[], 4, 1.0)[..], [1.0; 4]);
    }

    #[test]
    #[should_panic(expected = "one padded length")]
    fn arrays_of_another_length_are_refused() {
        let mut a = arrays(8);
        a[4].pop();
        run(Kernel::detect(), &mut a, 1);
    }
}
