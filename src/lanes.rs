//! Runs of [`ROW_LANES`] rows tested at once: the three per-row tests of
//! the fast renderer's inner loops, as bit masks (bit k = row k of the
//! run). SSE2 on x86-64 (part of its baseline, so always available; two
//! rows per instruction and no branch per row), plain Rust elsewhere. The
//! only `unsafe` is calling the SSE2 functions, sound because the build
//! enables SSE2 for the whole program. Both forms do the same IEEE
//! operations in the same order, so they give the same masks (tested), and
//! the image does not depend on which one ran. (An AVX-512 form, one
//! register per run, chosen at run time, measured no faster on this
//! machine and was dropped.)

use crate::camera::ROW_LANES;

/// A run of rows: one value per row.
pub type Run = [f64; ROW_LANES];

/// Rows whose saturation depth is not in front of `key` (`key ≤ sat`): the
/// pixels a sphere or subtree entering at `key` can still change.
#[inline]
pub fn open_rows(key: f64, saturation: &Run) -> u32 {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    // SAFETY: the function's only requirement is SSE2, which this build
    // enables for the whole program (cfg above), so every CPU that runs it
    // has SSE2. No pointers are involved.
    return unsafe { sse2::open_rows(key, saturation) };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    portable::open_rows(key, saturation)
}

/// The largest saturation depth of a run (no depth is NaN).
#[inline]
pub fn run_max(saturation: &Run) -> f64 {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    // SAFETY: as in `open_rows`: SSE2 is enabled for the whole build.
    return unsafe { sse2::run_max(saturation) };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    portable::run_max(saturation)
}

/// Rows whose ray `(cos γ, sin γ)` passes closer than `√r2` to a sphere
/// seen in the slice at forward `a`, up `b`, `d2` off the plane: the
/// squared distance `d2 + (a sin γ − b cos γ)²` is below `r2` (seed
/// step 5's discriminant, before any square root).
#[inline]
pub fn near_rows(a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    // SAFETY: as in `open_rows`: SSE2 is enabled for the whole build.
    return unsafe { sse2::near_rows(a, b, d2, r2, cos_g, sin_g) };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    portable::near_rows(a, b, d2, r2, cos_g, sin_g)
}

/// The plain-Rust forms (the reference, and the code on other targets).
#[cfg_attr(all(target_arch = "x86_64", target_feature = "sse2"), allow(dead_code))]
mod portable {
    use super::Run;

    #[inline]
    pub fn open_rows(key: f64, saturation: &Run) -> u32 {
        let mut bits = 0;
        for (k, &sat) in saturation.iter().enumerate() {
            bits |= ((key <= sat) as u32) << k;
        }
        bits
    }

    #[inline]
    pub fn run_max(saturation: &Run) -> f64 {
        saturation
            .iter()
            .fold(f64::NEG_INFINITY, |m, &s| if s > m { s } else { m })
    }

    #[inline]
    pub fn near_rows(a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
        let mut bits = 0;
        for k in 0..cos_g.len() {
            let e = a * sin_g[k] - b * cos_g[k];
            bits |= ((d2 + e * e < r2) as u32) << k;
        }
        bits
    }
}

/// SSE2 forms: rows in pairs, `_mm_set_pd` loads (no pointers). The
/// functions are safe inside; only calling them needs SSE2 present.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
mod sse2 {
    use super::Run;
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "sse2")]
    fn pair(v: &Run, k: usize) -> __m128d {
        _mm_set_pd(v[k + 1], v[k])
    }

    #[inline]
    #[target_feature(enable = "sse2")]
    pub fn open_rows(key: f64, saturation: &Run) -> u32 {
        let key = _mm_set1_pd(key);
        let mut bits = 0;
        for k in (0..saturation.len()).step_by(2) {
            let open = _mm_cmple_pd(key, pair(saturation, k));
            bits |= (_mm_movemask_pd(open) as u32) << k;
        }
        bits
    }

    #[inline]
    #[target_feature(enable = "sse2")]
    pub fn run_max(saturation: &Run) -> f64 {
        let mut m = _mm_set1_pd(f64::NEG_INFINITY);
        for k in (0..saturation.len()).step_by(2) {
            m = _mm_max_pd(pair(saturation, k), m);
        }
        let hi = _mm_unpackhi_pd(m, m);
        _mm_cvtsd_f64(_mm_max_sd(m, hi))
    }

    #[inline]
    #[target_feature(enable = "sse2")]
    pub fn near_rows(a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
        let (a, b, d2, r2) = (
            _mm_set1_pd(a),
            _mm_set1_pd(b),
            _mm_set1_pd(d2),
            _mm_set1_pd(r2),
        );
        let mut bits = 0;
        for k in (0..cos_g.len()).step_by(2) {
            let e = _mm_sub_pd(_mm_mul_pd(a, pair(sin_g, k)), _mm_mul_pd(b, pair(cos_g, k)));
            let h2 = _mm_add_pd(d2, _mm_mul_pd(e, e));
            bits |= (_mm_movemask_pd(_mm_cmplt_pd(h2, r2)) as u32) << k;
        }
        bits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(seed: u64) -> impl FnMut() -> Run {
        let mut x = seed;
        move || {
            let mut v = [0.0; ROW_LANES];
            for e in &mut v {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *e = ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 40.0;
            }
            v
        }
    }

    /// The SIMD forms give exactly the plain forms' masks and maxima,
    /// including the infinities of the padding and of open pixels.
    #[test]
    fn simd_forms_match_the_plain_ones() {
        let mut next = runs(3);
        for t in 0..20_000 {
            let mut sat = next();
            sat[t % ROW_LANES] = f64::INFINITY;
            if t % 3 == 0 {
                sat[(t / 3) % ROW_LANES] = f64::NEG_INFINITY;
            }
            let (cos_g, sin_g) = (next(), next());
            let key = sat[(t / 7) % ROW_LANES] + if t % 2 == 0 { 0.0 } else { 1.5 };
            assert_eq!(open_rows(key, &sat), portable::open_rows(key, &sat));
            assert_eq!(run_max(&sat), portable::run_max(&sat));
            let (a, b, d2, r2) = (cos_g[0], sin_g[1], sat[2].abs(), 30.0 + sat[3]);
            assert_eq!(
                near_rows(a, b, d2, r2, &cos_g, &sin_g),
                portable::near_rows(a, b, d2, r2, &cos_g, &sin_g)
            );
        }
        // Spot values.
        let sat = [
            1.0,
            2.0,
            3.0,
            f64::INFINITY,
            0.5,
            2.0,
            -1.0,
            f64::NEG_INFINITY,
        ];
        assert_eq!(open_rows(2.0, &sat), 0b0010_1110);
        assert_eq!(run_max(&sat), f64::INFINITY);
    }
}
