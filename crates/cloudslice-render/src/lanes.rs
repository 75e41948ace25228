//! Runs of [`ROW_LANES`] rows tested at once: the three per-row tests of
//! the fast renderer's inner loops, as bit masks (bit k = row k of the
//! run). SSE2 on x86-64 (part of its baseline, so always available; two
//! rows per instruction and no branch per row), plain Rust elsewhere. The
//! only `unsafe` is calling the SSE2 functions, sound because the build
//! enables SSE2 for the whole program. Both forms do the same IEEE
//! operations in the same order, so they give the same masks (tested), and
//! the image does not depend on which one ran. [`RunTests`] picks the
//! SSE2 forms or AVX ones (four rows per instruction) for the build of the
//! hot loops that runs. (An AVX-512 form, one register per run, called out
//! of line from the baseline build, measured no faster and was dropped.)
//! The run tests and the hit arithmetic on lanes ([`hit_pair`],
//! [`RunTests::hit_quad`]) are written once, in `run_tests!` and
//! `hit_lanes!`, over per-width primitives, so the SSE2 and AVX forms
//! cannot drift apart.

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

/// Rows whose ray meets the ball of squared radius `r2` seen in the slice
/// at forward `a`, up `b`, `d2` off the plane (as [`near_rows`]) and
/// enters it no farther than the row's saturation depth: `p − √(r2 − h²)
/// ≤ sat` with `p = a cos γ + b sin γ` and `h² = d2 + (a sin γ − b cos
/// γ)²`, the near root of the ray–sphere quadratic for a unit direction.
/// The rows a subtree inside the ball can still change (the caller widens
/// the ball to cover rounding; see `fast::Band::covers_open_ray`).
///
/// Tested without the square root: for `h² < r2` the condition is `p −
/// sat ≤ √(r2 − h²)`, i.e. `t² ≤ r2 − h²` with `t = max(p − sat, 0)`
/// (true at once where the ray enters before `sat`, `t = 0`). Both forms
/// round within a few ulp of `p`, far inside the caller's widening
/// (10⁻⁶ of the radius), so either passes every row a subtree can
/// change; the square root form's `vsqrtpd` made table1 level 10 exact
/// 1.008–1.014× as long (`bench --trial-pairs`, 150–200 pairs, session
/// 20; LOD and level 8 even).
#[inline]
pub fn entry_open_rows(
    ball: (f64, f64, f64, f64),
    saturation: &Run,
    cos_g: &Run,
    sin_g: &Run,
) -> u32 {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    // SAFETY: as in `open_rows`: SSE2 is enabled for the whole build.
    return unsafe { sse2::entry_open_rows(ball, saturation, cos_g, sin_g) };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    portable::entry_open_rows(ball, saturation, cos_g, sin_g)
}

/// The three run tests of one build of the hot loops: [`BaselineTests`]
/// (the functions above) or [`AvxTests`] (four rows per instruction). Both
/// give the same masks and maxima bit for bit (tested), so the image does
/// not depend on which ran.
pub trait RunTests: Copy {
    /// Whether the build these tests belong to has `floor` and `ceil` as
    /// single instructions (SSE4.1's `roundsd`, which AVX implies; or a
    /// target other than x86-64), rather than as a libm call
    /// ([`crate::camera::Projection::screen_rect`]).
    const ROUND_INSTRUCTIONS: bool;
    /// Whether the frame's saturating lists are likely to start with hits
    /// of equal entry (the eye inside leaves: their hits at entry 0 are
    /// queued first), so that a list's sort at saturation skips the rank
    /// sort, which finds a tie only after its whole square ([`TiesFirst`]).
    const TIES_FIRST: bool = false;
    /// [`open_rows`].
    fn open_rows(self, key: f64, saturation: &Run) -> u32;
    /// [`run_max`].
    fn run_max(self, saturation: &Run) -> f64;
    /// [`near_rows`].
    fn near_rows(self, a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32;
    /// [`entry_open_rows`] for the ball `(a, b, d2, r2)`.
    fn entry_open_rows(
        self,
        ball: (f64, f64, f64, f64),
        saturation: &Run,
        cos_g: &Run,
        sin_g: &Run,
    ) -> u32;
    /// [`hit_row`] for four rows at once: lane k is the hit of the ray
    /// `(cos_g[k], sin_g[k])`, bit for bit.
    fn hit_quad(self, s: &SliceSphere, cos_g: &Quad, sin_g: &Quad) -> HitQuad;
}

/// The run tests `L` of a frame with the eye inside leaves
/// ([`RunTests::TIES_FIRST`]): the same tests, so the same image; only the
/// sort at saturation differs. Its own type, so that the build of every
/// other frame has no trace of it (table1 has no ties; the default
/// flight's frame inside the cloud, 7 M hits, spent 17.5% of its time in
/// the sort at saturation, half of it in rank sorts that failed on the
/// tie: BENCHMARKS.md "Session 28").
#[derive(Clone, Copy, Debug)]
pub struct TiesFirst<L>(pub L);

impl<L: RunTests> RunTests for TiesFirst<L> {
    const ROUND_INSTRUCTIONS: bool = L::ROUND_INSTRUCTIONS;
    const TIES_FIRST: bool = true;
    #[inline(always)]
    fn open_rows(self, key: f64, saturation: &Run) -> u32 {
        self.0.open_rows(key, saturation)
    }
    #[inline(always)]
    fn run_max(self, saturation: &Run) -> f64 {
        self.0.run_max(saturation)
    }
    #[inline(always)]
    fn near_rows(self, a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
        self.0.near_rows(a, b, d2, r2, cos_g, sin_g)
    }
    #[inline(always)]
    fn entry_open_rows(
        self,
        ball: (f64, f64, f64, f64),
        saturation: &Run,
        cos_g: &Run,
        sin_g: &Run,
    ) -> u32 {
        self.0.entry_open_rows(ball, saturation, cos_g, sin_g)
    }
    #[inline(always)]
    fn hit_quad(self, s: &SliceSphere, cos_g: &Quad, sin_g: &Quad) -> HitQuad {
        self.0.hit_quad(s, cos_g, sin_g)
    }
}

/// Four consecutive rows of a run: one value per row.
pub type Quad = [f64; 4];

/// The hit arithmetic of four rows at once: lane k is what [`hit_row`]
/// gives for the ray `(cos_g[k], sin_g[k])`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HitQuad {
    /// Bit k: lane k meets the sphere in front of the eye.
    pub valid: u32,
    /// Entry distance per lane (meaningless where not valid).
    pub entry: Quad,
    /// Modified transmittance `T'` per lane.
    pub transmittance: Quad,
    /// Sun cosine at the entry point per lane.
    pub cos_sun: Quad,
}

/// The baseline run tests (SSE2 on x86-64, plain Rust elsewhere).
#[derive(Clone, Copy, Debug, Default)]
pub struct BaselineTests;

impl RunTests for BaselineTests {
    const ROUND_INSTRUCTIONS: bool =
        cfg!(any(not(target_arch = "x86_64"), target_feature = "sse4.1"));
    #[inline(always)]
    fn open_rows(self, key: f64, saturation: &Run) -> u32 {
        open_rows(key, saturation)
    }
    #[inline(always)]
    fn run_max(self, saturation: &Run) -> f64 {
        run_max(saturation)
    }
    #[inline(always)]
    fn near_rows(self, a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
        near_rows(a, b, d2, r2, cos_g, sin_g)
    }
    #[inline(always)]
    fn entry_open_rows(
        self,
        ball: (f64, f64, f64, f64),
        saturation: &Run,
        cos_g: &Run,
        sin_g: &Run,
    ) -> u32 {
        entry_open_rows(ball, saturation, cos_g, sin_g)
    }
    #[inline(always)]
    fn hit_quad(self, s: &SliceSphere, cos_g: &Quad, sin_g: &Quad) -> HitQuad {
        // Two pairs.
        let lo = hit_pair(s, [cos_g[0], cos_g[1]], [sin_g[0], sin_g[1]]);
        let hi = hit_pair(s, [cos_g[2], cos_g[3]], [sin_g[2], sin_g[3]]);
        let join = |a: [f64; 2], b: [f64; 2]| [a[0], a[1], b[0], b[1]];
        HitQuad {
            valid: lo.valid | hi.valid << 2,
            entry: join(lo.entry, hi.entry),
            transmittance: join(lo.transmittance, hi.transmittance),
            cos_sun: join(lo.cos_sun, hi.cos_sun),
        }
    }
}

/// The AVX run tests: four rows per instruction. Only [`AvxTests::detect`]
/// makes one, after finding AVX and AVX2 on this CPU, so holding one
/// proves the CPU can run them. They are inlined where the caller is built with AVX
/// (the x86-64-v3 build of the fast renderer); elsewhere each is a call.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub struct AvxTests(());

#[cfg(target_arch = "x86_64")]
impl AvxTests {
    /// The AVX tests, if this CPU has AVX and AVX2 (the hit arithmetic's
    /// 64-bit integer lanes).
    pub fn detect() -> Option<Self> {
        (std::is_x86_feature_detected!("avx") && std::is_x86_feature_detected!("avx2"))
            .then_some(AvxTests(()))
    }
}

#[cfg(target_arch = "x86_64")]
impl RunTests for AvxTests {
    const ROUND_INSTRUCTIONS: bool = true;
    #[inline(always)]
    fn open_rows(self, key: f64, saturation: &Run) -> u32 {
        // SAFETY: an `AvxTests` exists only once `detect` found AVX on
        // this CPU, the functions' one requirement. No pointers involved.
        unsafe { avx::open_rows(key, saturation) }
    }
    #[inline(always)]
    fn run_max(self, saturation: &Run) -> f64 {
        // SAFETY: as in `open_rows`.
        unsafe { avx::run_max(saturation) }
    }
    #[inline(always)]
    fn near_rows(self, a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
        // SAFETY: as in `open_rows`.
        unsafe { avx::near_rows(a, b, d2, r2, cos_g, sin_g) }
    }
    #[inline(always)]
    fn entry_open_rows(
        self,
        ball: (f64, f64, f64, f64),
        saturation: &Run,
        cos_g: &Run,
        sin_g: &Run,
    ) -> u32 {
        // SAFETY: as in `open_rows`.
        unsafe { avx::entry_open_rows(ball, saturation, cos_g, sin_g) }
    }
    #[inline(always)]
    fn hit_quad(self, s: &SliceSphere, cos_g: &Quad, sin_g: &Quad) -> HitQuad {
        // SAFETY: an `AvxTests` exists only once `detect` found AVX and
        // AVX2 on this CPU, the function's requirements.
        unsafe { avx::hit_quad(s, cos_g, sin_g) }
    }
}

/// AVX forms of the run tests: rows in fours, one unaligned load each;
/// the same IEEE operations as the plain forms. Safe inside;
/// only calling them needs AVX present.
#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{HitQuad, Quad, Run, SliceSphere};
    use crate::composite::EXP2_64THS;
    use std::arch::x86_64::*;

    /// Rows per register.
    const WIDTH: usize = 4;

    /// Rows `k .. k + 4` of a run in one unaligned load (`_mm256_set_pd`
    /// of the four was sometimes compiled as five shuffles and blends).
    #[inline]
    #[target_feature(enable = "avx")]
    fn load(v: &Run, k: usize) -> V {
        let four: &[f64; 4] = v[k..k + 4].try_into().unwrap();
        // SAFETY: `four` is a live reference to 4 contiguous f64, so the
        // 32 bytes read are in bounds and initialised; `loadu` has no
        // alignment requirement; AVX is enabled for this function. The
        // lane tests against the plain forms cover every use.
        unsafe { _mm256_loadu_pd(four.as_ptr()) }
    }

    /// The largest of the four lanes: high half onto low, then the pair.
    #[inline]
    #[target_feature(enable = "avx")]
    fn max_lane(m: V) -> f64 {
        let m2 = _mm_max_pd(_mm256_castpd256_pd128(m), _mm256_extractf128_pd::<1>(m));
        let hi = _mm_unpackhi_pd(m2, m2);
        _mm_cvtsd_f64(_mm_max_sd(m2, hi))
    }

    super::run_tests!("avx");

    /// The four lanes of a register.
    #[inline]
    #[target_feature(enable = "avx")]
    fn lanes(v: __m256d) -> Quad {
        let mut out = [0.0; 4];
        // SAFETY: `out` is 4 writable f64 (32 bytes); `storeu` has no
        // alignment requirement; AVX is enabled for this function.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
        out
    }

    /// [`super::hit_row`] in four lanes: every step is the scalar one's
    /// (and the SSE2 pair's, from the same `hit_lanes!` body), so every
    /// lane has the same bits. Rows whose run tests passed are usually
    /// consecutive, and the hit's arithmetic is one long dependent chain
    /// (square root, division, `exp`), so four lanes of it cost about what
    /// two did: a run of eight open rows is two quads instead of four
    /// pairs.
    #[inline]
    #[target_feature(enable = "avx,avx2")]
    pub fn hit_quad(s: &SliceSphere, cos_g: &Quad, sin_g: &Quad) -> HitQuad {
        // SAFETY (both loads): each reference is 4 contiguous initialised
        // f64, the 32 bytes read; `loadu` has no alignment requirement.
        let cg = unsafe { _mm256_loadu_pd(cos_g.as_ptr()) };
        let sg = unsafe { _mm256_loadu_pd(sin_g.as_ptr()) };
        let (valid, entry, tp, cos_sun) = super::hit_lanes!(s, cg, sg);
        HitQuad {
            valid,
            entry: lanes(entry),
            transmittance: lanes(tp),
            cos_sun: lanes(cos_sun),
        }
    }

    // The primitives of `hit_lanes!` and `run_tests!` on four f64 lanes: per lane the
    // scalar code's IEEE operation (compares ordered and quiet: false on
    // NaN, as Rust's `>`).
    type V = __m256d;
    type I = __m256i;
    super::lane_ops!(
        "avx",
        add = _mm256_add_pd,
        sub = _mm256_sub_pd,
        mul = _mm256_mul_pd,
        div = _mm256_div_pd,
        max = _mm256_max_pd,
        min = _mm256_min_pd,
        gt = _mm256_cmp_pd::<_CMP_GT_OQ>,
        le = _mm256_cmp_pd::<_CMP_LE_OQ>,
        lt = _mm256_cmp_pd::<_CMP_LT_OQ>;
        splat(f64) = _mm256_set1_pd,
        sqrt(V) = _mm256_sqrt_pd
    );
    /// Bit k: lane k of `a` has its sign bit set.
    #[inline]
    #[target_feature(enable = "avx")]
    fn sign_bits(a: V) -> u32 {
        _mm256_movemask_pd(a) as u32
    }
    /// Bit k: lane k of `a & b` has its sign bit set.
    #[inline]
    #[target_feature(enable = "avx")]
    fn mask_and(a: V, b: V) -> u32 {
        _mm256_movemask_pd(_mm256_and_pd(a, b)) as u32
    }
    /// `a` where `mask` (all ones or all zeros per lane, as compares
    /// give), else `b`.
    #[inline]
    #[target_feature(enable = "avx")]
    fn select(mask: V, a: V, b: V) -> V {
        _mm256_blendv_pd(b, a, mask)
    }
    /// The lanes' bits minus `k`'s, as 64-bit integers.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn bits_minus(a: V, k: f64) -> I {
        _mm256_sub_epi64(
            _mm256_castpd_si256(a),
            _mm256_set1_epi64x(k.to_bits() as i64),
        )
    }
    /// `2^floor(m/64)` per lane (`composite::exp_neg`'s scale): m + 2^22
    /// is positive and a multiple of 64 away from m, so a logical shift
    /// gives floor(m/64) + 2^16.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn exp2_floor_64th(m: I) -> V {
        let k = _mm256_srli_epi64::<6>(_mm256_add_epi64(m, _mm256_set1_epi64x(1 << 22)));
        let e = _mm256_add_epi64(k, _mm256_set1_epi64x(1023 - (1 << 16)));
        _mm256_castsi256_pd(_mm256_slli_epi64::<52>(e))
    }
    /// `EXP2_64THS[m & 63]` per lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn exp2_table(m: I) -> V {
        let index = _mm256_and_si256(m, _mm256_set1_epi64x(63));
        let table: &[f64; 64] = &EXP2_64THS;
        // SAFETY: every index is in 0..64 (masked just above) and `table`
        // is a live reference to 64 f64, so each of the four 8-byte reads
        // (index × scale 8) is in bounds; AVX2 is enabled here.
        unsafe { _mm256_i64gather_pd::<8>(table.as_ptr(), index) }
    }
}

/// One rendered sphere seen in one column's slice: what the hit arithmetic
/// of its rows shares (seed steps 4–6).
#[derive(Clone, Copy, Debug, Default)]
pub struct SliceSphere {
    /// Centre's coordinate along the slice's forward line (seed step 4).
    pub a: f64,
    /// Centre's coordinate up the slice.
    pub b: f64,
    /// Squared distance of the centre from the slice plane (seed eqs. 1–3).
    pub d2: f64,
    /// `|c|² − r²`.
    pub q: f64,
    /// Radius.
    pub r: f64,
    /// Radius squared.
    pub r2: f64,
    /// `1 / r`, once per sphere: the sun cosine and the rim fade multiply
    /// by it, so that a hit costs one division (the chord's) instead of
    /// three ([`crate::composite::make_hit`]).
    pub inv_r: f64,
    /// Extinction of the sphere's level.
    pub sigma: f64,
    /// The sun in slice coordinates: `w·sun = cosγ sun_a + sinγ sun_y`.
    pub sun_a: f64,
    /// See `sun_a`.
    pub sun_y: f64,
    /// `c·sun`.
    pub c_sun: f64,
}

/// The hit arithmetic of two rows at once: lane k is what
/// [`hit_row`] gives for the ray `(cos_g[k], sin_g[k])`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HitPair {
    /// Bit k: lane k meets the sphere in front of the eye.
    pub valid: u32,
    /// Entry distance per lane (meaningless where not valid).
    pub entry: [f64; 2],
    /// Modified transmittance `T'` per lane.
    pub transmittance: [f64; 2],
    /// Sun cosine at the entry point per lane.
    pub cos_sun: [f64; 2],
}

/// Seed steps 5–6 for one row of a [`SliceSphere`]: `(entry, T', cos_sun)`
/// by the stable chord ([`crate::composite::chord`]) and
/// [`crate::composite::hit_transmittance`], the sun cosine at the entry
/// point, all in f64 (the hit rounds `T'` and the cosine when it is made,
/// [`crate::composite::Hit::new`]); `None` when the ray misses or the
/// sphere is behind the eye. The reference of [`hit_pair`].
#[inline(always)]
pub fn hit_row(s: &SliceSphere, cg: f64, sg: f64) -> Option<(f64, f64, f64)> {
    // Nearest-approach distance and in-slice offset of the centre.
    let p = s.a * cg + s.b * sg;
    let e = s.a * sg - s.b * cg;
    let h2 = s.d2 + e * e;
    let (entry, length) = crate::composite::chord(p, h2, s.q, s.r2)?;
    let cos_sun = (entry * (cg * s.sun_a + sg * s.sun_y) - s.c_sun) * s.inv_r;
    let transmittance = crate::composite::hit_transmittance(length, h2, s.inv_r, s.sigma);
    Some((entry, transmittance, cos_sun))
}

/// [`hit_row`] for two rows in the lanes of one SIMD register each (SSE2;
/// the same IEEE operations in the same order, so the same bits), or the
/// plain form twice elsewhere. Halves the square roots, divisions and
/// `exp` of the leaf loop.
#[inline]
pub fn hit_pair(s: &SliceSphere, cos_g: [f64; 2], sin_g: [f64; 2]) -> HitPair {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    // SAFETY: as in `open_rows`: SSE2 is enabled for the whole build.
    return unsafe { sse2::hit_pair(s, cos_g, sin_g) };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    portable::hit_pair(s, cos_g, sin_g)
}

/// Primitives of `hit_lanes!` and `run_tests!` over the invoking module's
/// vector type `V`: two-operand ones `name = intrinsic`, then one-operand
/// ones `name(argument type) = intrinsic`, each built for `$feature`.
macro_rules! lane_ops {
    (
        $feature:literal,
        $($name:ident = $intrinsic:path),*;
        $($unary:ident($arg:ty) = $unary_intrinsic:path),*
    ) => {
        $(
            #[inline]
            #[target_feature(enable = $feature)]
            fn $name(a: V, b: V) -> V {
                $intrinsic(a, b)
            }
        )*
        $(
            #[inline]
            #[target_feature(enable = $feature)]
            fn $unary(a: $arg) -> V {
                $unary_intrinsic(a)
            }
        )*
    };
}
use lane_ops;

/// The run tests ([`open_rows`], [`run_max`], [`near_rows`],
/// [`entry_open_rows`]) of one SIMD width, written once for both builds
/// over the primitives of the module that invokes it: `WIDTH` rows a
/// register, `load` (rows `k ..` of a run), `splat`, `add`, `sub`, `mul`,
/// `max`, `le`, `lt` (ordered: false on NaN, as Rust's compares),
/// `sign_bits` and `max_lane`; each function is built for `$feature`. The
/// same IEEE operations in the same order as the plain forms, so the same
/// masks and maxima.
macro_rules! run_tests {
    ($feature:literal) => {
        #[inline]
        #[target_feature(enable = $feature)]
        pub fn open_rows(key: f64, saturation: &Run) -> u32 {
            let key = splat(key);
            let mut bits = 0;
            for k in (0..saturation.len()).step_by(WIDTH) {
                // `key <= sat`, false on NaN, as the plain `<=`.
                bits |= sign_bits(le(key, load(saturation, k))) << k;
            }
            bits
        }

        #[inline]
        #[target_feature(enable = $feature)]
        pub fn run_max(saturation: &Run) -> f64 {
            let mut m = splat(f64::NEG_INFINITY);
            for k in (0..saturation.len()).step_by(WIDTH) {
                m = max(load(saturation, k), m);
            }
            max_lane(m)
        }

        #[inline]
        #[target_feature(enable = $feature)]
        pub fn near_rows(a: f64, b: f64, d2: f64, r2: f64, cos_g: &Run, sin_g: &Run) -> u32 {
            let (a, b, d2, r2) = (splat(a), splat(b), splat(d2), splat(r2));
            let mut bits = 0;
            for k in (0..cos_g.len()).step_by(WIDTH) {
                let e = sub(mul(a, load(sin_g, k)), mul(b, load(cos_g, k)));
                let h2 = add(d2, mul(e, e));
                // `h2 < r2`, false on NaN, as the plain `<`.
                bits |= sign_bits(lt(h2, r2)) << k;
            }
            bits
        }

        #[inline]
        #[target_feature(enable = $feature)]
        pub fn entry_open_rows(
            ball: (f64, f64, f64, f64),
            saturation: &Run,
            cos_g: &Run,
            sin_g: &Run,
        ) -> u32 {
            let mut bits = 0;
            for k in (0..cos_g.len()).step_by(WIDTH) {
                let (sat, cg, sg) = (load(saturation, k), load(cos_g, k), load(sin_g, k));
                bits |= super::entry_lanes!(ball, sat, cg, sg) << k;
            }
            bits
        }
    };
}
use run_tests;

/// [`entry_open_rows`]' arithmetic for the lanes of one register: the
/// ball `(a, b, d2, r2)` against the saturation depths `sat` of rays
/// `(cg, sg)`; the mask of the lanes that meet the ball (`h2 < r2`) and
/// enter it no farther than `sat`, compares false on NaN as the plain
/// form's. Written once for both builds with the primitives (`splat`,
/// `add`, `sub`, `mul`, `max`, `gt`, `le`, `mask_and`) of the module that
/// invokes it, as `hit_lanes!`.
macro_rules! entry_lanes {
    ($ball:expr, $sat:expr, $cg:expr, $sg:expr) => {{
        let ((a, b, d2, r2), sat, cg, sg) = ($ball, $sat, $cg, $sg);
        let (a, b, d2, r2) = (splat(a), splat(b), splat(d2), splat(r2));
        let e = sub(mul(a, sg), mul(b, cg));
        let h2 = add(d2, mul(e, e));
        let p = add(mul(a, cg), mul(b, sg));
        // `p − √(r2 − h2) ≤ sat` squared (see `entry_open_rows`): an
        // open pixel (sat +∞) gives t = 0, the padding (−∞) t = +∞.
        let t = max(sub(p, sat), splat(0.0));
        // `r2 > h2` is `h2 < r2`: both false on NaN.
        mask_and(gt(r2, h2), le(mul(t, t), sub(r2, h2)))
    }};
}
use entry_lanes;

/// The hit arithmetic of [`hit_row`] on SIMD lanes, written once for
/// both widths: `$cg`, `$sg` are the rays' direction lanes, and the
/// primitives (`splat`, `add`, `sub`, `mul`, `div`, `sqrt`, `max`, `min`,
/// `gt`, `mask_and`, `select`, `bits_minus`, `exp2_floor_64th`,
/// `exp2_table`) are those of the module that invokes it (SSE2 pairs, AVX
/// quads), each the scalar code's IEEE operation per lane, in the same
/// order, so every lane has the scalar bits. Gives
/// `(valid mask, entry, T', sun cosine)`.
macro_rules! hit_lanes {
    ($s:expr, $cg:expr, $sg:expr) => {{
        let (s, cg, sg) = ($s, $cg, $sg);
        let zero = splat(0.0);
        let one = splat(1.0);
        let (a, b) = (splat(s.a), splat(s.b));
        // Nearest approach and offset (as `hit_row`).
        let p = add(mul(a, cg), mul(b, sg));
        let e = sub(mul(a, sg), mul(b, cg));
        let h2 = add(splat(s.d2), mul(e, e));
        // The chord as `composite::chord`, by the same per-sphere choice.
        let disc = sub(splat(s.r2), h2);
        let meets = gt(disc, zero);
        let sq = sqrt(disc);
        // exp(−σ · length): for the eye outside (q > 0, nearly always)
        // `(2σ)·sq`, the bits of `σ·(sq + sq)` (doubling is exact; below
        // the normal range, where they may differ in the last place,
        // `exp_neg` gives 1 for both), so the exponential waits for the
        // square root only.
        let sigma_2sq = || mul(splat(s.sigma + s.sigma), sq);
        let (valid, entry, x) = if s.q > 3.0 * s.r2 {
            // The eye more than 2r away: entry `p − sq`, in front where
            // p > 0; no division.
            (mask_and(meets, gt(p, zero)), sub(p, sq), sigma_2sq())
        } else {
            // Near or inside: both roots from the one without
            // cancellation, chosen by the sign of p.
            let forward = gt(p, zero);
            let far = select(forward, add(p, sq), sub(p, sq));
            let near = div(splat(s.q), far);
            let l1 = select(forward, near, far);
            let l2 = select(forward, far, near);
            let x = if s.q > 0.0 {
                sigma_2sq()
            } else {
                mul(splat(s.sigma), l2)
            };
            // max(l1, 0): the second operand (+0) where l1 is NaN or
            // ≤ 0, as the scalar select.
            (mask_and(meets, gt(l2, zero)), max(l1, zero), x)
        };
        // Sun cosine at the entry point.
        let w_sun = add(mul(cg, splat(s.sun_a)), mul(sg, splat(s.sun_y)));
        let cos_sun = mul(sub(mul(entry, w_sun), splat(s.c_sun)), splat(s.inv_r));
        // exp(−x) as `composite::exp_neg`.
        let k = crate::composite::EXP_NEG_CONSTANTS;
        let y = sub(zero, min(max(x, zero), splat(708.0)));
        let t = add(mul(y, splat(k.inv_ln2_64)), splat(k.round));
        let m_f = sub(t, splat(k.round));
        let m = bits_minus(t, k.round);
        let r = sub(
            sub(y, mul(m_f, splat(k.ln2_64_hi))),
            mul(m_f, splat(k.ln2_64_lo)),
        );
        let r2 = mul(r, r);
        let poly = add(
            add(one, r),
            mul(
                r2,
                add(
                    add(splat(0.5), mul(r, splat(1.0 / 6.0))),
                    mul(r2, add(splat(1.0 / 24.0), mul(r, splat(1.0 / 120.0)))),
                ),
            ),
        );
        let base = mul(mul(exp2_table(m), poly), exp2_floor_64th(m));
        // T' = T·f + 1 − f with f = 1 − h/r (`composite::make_hit`).
        let f = sub(one, mul(sqrt(h2), splat(s.inv_r)));
        let tp = sub(add(mul(base, f), one), f);
        (valid, entry, tp, cos_sun)
    }};
}
use hit_lanes;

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
    pub fn hit_pair(s: &super::SliceSphere, cos_g: [f64; 2], sin_g: [f64; 2]) -> super::HitPair {
        let mut out = super::HitPair {
            valid: 0,
            entry: [0.0; 2],
            transmittance: [0.0; 2],
            cos_sun: [0.0; 2],
        };
        for k in 0..2 {
            if let Some((entry, t, cos_sun)) = super::hit_row(s, cos_g[k], sin_g[k]) {
                out.valid |= 1 << k;
                out.entry[k] = entry;
                out.transmittance[k] = t;
                out.cos_sun[k] = cos_sun;
            }
        }
        out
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

    #[inline]
    pub fn entry_open_rows(
        (a, b, d2, r2): (f64, f64, f64, f64),
        saturation: &Run,
        cos_g: &Run,
        sin_g: &Run,
    ) -> u32 {
        let mut bits = 0;
        for k in 0..cos_g.len() {
            let e = a * sin_g[k] - b * cos_g[k];
            let h2 = d2 + e * e;
            let ahead = (a * cos_g[k] + b * sin_g[k]) - saturation[k];
            // `max(ahead, 0)` as the lanes' `max` (its second operand
            // unless the first is greater).
            let t = if ahead > 0.0 { ahead } else { 0.0 };
            bits |= ((h2 < r2 && t * t <= r2 - h2) as u32) << k;
        }
        bits
    }
}

/// SSE2 forms: rows in pairs, `_mm_set_pd` loads and lane extracts (no
/// pointers; LLVM makes each adjacent pair one load). The functions are
/// safe inside; only calling them needs SSE2 present.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
mod sse2 {
    use super::{HitPair, Run, SliceSphere};
    use crate::composite::EXP2_64THS;
    use std::arch::x86_64::*;

    /// Rows per register.
    const WIDTH: usize = 2;

    /// Rows `k, k + 1` of a run.
    #[inline]
    #[target_feature(enable = "sse2")]
    fn load(v: &Run, k: usize) -> V {
        _mm_set_pd(v[k + 1], v[k])
    }

    /// The larger of the two lanes.
    #[inline]
    #[target_feature(enable = "sse2")]
    fn max_lane(m: V) -> f64 {
        let hi = _mm_unpackhi_pd(m, m);
        _mm_cvtsd_f64(_mm_max_sd(m, hi))
    }

    super::run_tests!("sse2");

    /// [`super::hit_row`] in two lanes; every step is the scalar one's
    /// (the `hit_lanes!` body, shared with the AVX quad).
    #[inline]
    #[target_feature(enable = "sse2")]
    pub fn hit_pair(s: &SliceSphere, cos_g: [f64; 2], sin_g: [f64; 2]) -> HitPair {
        let cg = _mm_set_pd(cos_g[1], cos_g[0]);
        let sg = _mm_set_pd(sin_g[1], sin_g[0]);
        let (valid, entry, tp, cos_sun) = super::hit_lanes!(s, cg, sg);
        HitPair {
            valid,
            entry: lanes(entry),
            transmittance: lanes(tp),
            cos_sun: lanes(cos_sun),
        }
    }

    // The primitives of `hit_lanes!` and `run_tests!` on two f64 lanes (as
    // the AVX ones).
    type V = __m128d;
    type I = __m128i;
    super::lane_ops!(
        "sse2",
        add = _mm_add_pd,
        sub = _mm_sub_pd,
        mul = _mm_mul_pd,
        div = _mm_div_pd,
        max = _mm_max_pd,
        min = _mm_min_pd,
        gt = _mm_cmpgt_pd,
        le = _mm_cmple_pd,
        lt = _mm_cmplt_pd;
        splat(f64) = _mm_set1_pd,
        sqrt(V) = _mm_sqrt_pd
    );
    /// Bit k: lane k of `a` has its sign bit set.
    #[inline]
    #[target_feature(enable = "sse2")]
    fn sign_bits(a: V) -> u32 {
        _mm_movemask_pd(a) as u32
    }
    #[inline]
    #[target_feature(enable = "sse2")]
    fn mask_and(a: V, b: V) -> u32 {
        _mm_movemask_pd(_mm_and_pd(a, b)) as u32
    }
    #[inline]
    #[target_feature(enable = "sse2")]
    fn select(mask: V, a: V, b: V) -> V {
        _mm_or_pd(_mm_and_pd(mask, a), _mm_andnot_pd(mask, b))
    }
    #[inline]
    #[target_feature(enable = "sse2")]
    fn bits_minus(a: V, k: f64) -> I {
        _mm_sub_epi64(_mm_castpd_si128(a), _mm_set1_epi64x(k.to_bits() as i64))
    }
    #[inline]
    #[target_feature(enable = "sse2")]
    fn exp2_floor_64th(m: I) -> V {
        let k = _mm_srli_epi64::<6>(_mm_add_epi64(m, _mm_set1_epi64x(1 << 22)));
        let e = _mm_add_epi64(k, _mm_set1_epi64x(1023 - (1 << 16)));
        _mm_castsi128_pd(_mm_slli_epi64::<52>(e))
    }
    #[inline]
    #[target_feature(enable = "sse2")]
    fn exp2_table(m: I) -> V {
        let m0 = _mm_cvtsi128_si64(m);
        let m1 = _mm_cvtsi128_si64(_mm_unpackhi_epi64(m, m));
        _mm_set_pd(
            EXP2_64THS[(m1 & 63) as usize],
            EXP2_64THS[(m0 & 63) as usize],
        )
    }

    /// The two lanes of a register (no pointers).
    #[inline]
    #[target_feature(enable = "sse2")]
    fn lanes(v: __m128d) -> [f64; 2] {
        [_mm_cvtsd_f64(v), _mm_cvtsd_f64(_mm_unpackhi_pd(v, v))]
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

    /// A sphere for the hit tests from the random run `v`, by `t % 4`:
    /// around the eye (q < 0), behind it, or in front; grazed to missed
    /// (offset up to 1.05 r off the slice), thin and thick (σ times
    /// `thickness`). With the direction of its centre in the slice and the
    /// angle that spans ±1.5 r around it.
    fn test_sphere(t: usize, v: &Run, thickness: f64) -> (SliceSphere, f64, f64) {
        let r = 0.5 + (v[0] + 20.0) * 2.0;
        let d = (v[1] + 20.0) / 40.0 * r * 1.05;
        let a = match t % 4 {
            0 => v[2] * 0.02 * r,       // the eye near or inside
            1 => -(v[2].abs() + r),     // behind the eye
            _ => (v[2] + 20.0) * 100.0, // in front
        };
        let b = v[3] * 2.0 * r / 40.0 + a * 0.001 * v[4];
        let s = SliceSphere {
            a,
            b,
            d2: d * d,
            q: a * a + b * b + d * d - r * r,
            r,
            r2: r * r,
            inv_r: 1.0 / r,
            sigma: 0.0391 * (1.0 + v[5].abs()) * thickness,
            sun_a: 0.5,
            sun_y: 0.6,
            c_sun: a * 0.5 + b * 0.6,
        };
        let spread = 1.5 * r / (a * a + b * b).sqrt().max(r);
        (s, b.atan2(a), spread)
    }

    /// The SIMD hit pair is the plain form's, bit for bit, lane by lane:
    /// spheres in front, around the eye (q < 0), behind it, grazed and
    /// missed, thin and thick.
    #[test]
    fn hit_pair_matches_the_plain_form() {
        let mut next = runs(11);
        let mut valid_lanes = 0;
        for t in 0..50_000 {
            let v = next();
            let (s, base, spread) = test_sphere(t, &v, 1.0);
            // Two rays near the centre's direction, spread over ±1.5 r.
            let g = [base + v[6] / 20.0 * spread, base + v[7] / 20.0 * spread];
            let (cos_g, sin_g) = ([g[0].cos(), g[1].cos()], [g[0].sin(), g[1].sin()]);
            let simd = hit_pair(&s, cos_g, sin_g);
            let plain = portable::hit_pair(&s, cos_g, sin_g);
            assert_eq!(simd.valid, plain.valid, "{s:?} {g:?}");
            for k in 0..2 {
                if plain.valid & (1 << k) != 0 {
                    valid_lanes += 1;
                    assert_eq!(simd.entry[k].to_bits(), plain.entry[k].to_bits());
                    assert_eq!(
                        simd.transmittance[k].to_bits(),
                        plain.transmittance[k].to_bits()
                    );
                    assert_eq!(simd.cos_sun[k].to_bits(), plain.cos_sun[k].to_bits());
                }
            }
        }
        // Most lanes meet their sphere, and some do not.
        assert!((30_000..95_000).contains(&valid_lanes), "{valid_lanes}");
    }

    /// Both builds' hit quads are the plain form's, bit for bit, lane by
    /// lane, on the spheres of `hit_pair_matches_the_plain_form` with four
    /// rays each; the AVX one exercises every `exp` table index.
    #[test]
    fn hit_quad_matches_the_plain_form() {
        let mut next = runs(17);
        let (mut valid_lanes, mut indices) = (0, [false; 64]);
        for t in 0..50_000 {
            let v = next();
            let w = next();
            let (s, base, spread) = test_sphere(t, &v, 1.0 + w[4].abs());
            let g = [v[6], v[7], w[0], w[1]].map(|x| base + x / 20.0 * spread);
            let (cos_g, sin_g) = (g.map(f64::cos), g.map(f64::sin));
            let plain: Vec<_> = (0..4).map(|k| hit_row(&s, cos_g[k], sin_g[k])).collect();
            let mut quads = vec![BaselineTests.hit_quad(&s, &cos_g, &sin_g)];
            #[cfg(target_arch = "x86_64")]
            if let Some(avx) = AvxTests::detect() {
                quads.push(avx.hit_quad(&s, &cos_g, &sin_g));
            }
            for quad in &quads {
                for (k, want) in plain.iter().enumerate() {
                    assert_eq!(quad.valid >> k & 1 == 1, want.is_some(), "{s:?} {g:?}");
                    if let Some((entry, tp, cos_sun)) = *want {
                        assert_eq!(quad.entry[k].to_bits(), entry.to_bits());
                        assert_eq!(quad.transmittance[k].to_bits(), tp.to_bits());
                        assert_eq!(quad.cos_sun[k].to_bits(), cos_sun.to_bits());
                    }
                }
            }
            for (k, want) in plain.iter().enumerate() {
                if want.is_some() {
                    valid_lanes += 1;
                    // Roughly the table index `exp_neg` takes for this
                    // lane's optical depth (for the coverage check only).
                    let k64 = crate::composite::EXP_NEG_CONSTANTS.inv_ln2_64;
                    let y = -(s.sigma * chord_length(&s, cos_g[k], sin_g[k])).clamp(0.0, 708.0);
                    indices[((y * k64).round() as i64 & 63) as usize] = true;
                }
            }
        }
        assert!((60_000..190_000).contains(&valid_lanes), "{valid_lanes}");
        assert!(indices.iter().all(|&b| b), "every exp table index met");
    }

    /// The path length of the ray through `s` (0 where it misses).
    fn chord_length(s: &SliceSphere, cg: f64, sg: f64) -> f64 {
        let p = s.a * cg + s.b * sg;
        let e = s.a * sg - s.b * cg;
        crate::composite::chord(p, s.d2 + e * e, s.q, s.r2).map_or(0.0, |(_, length)| length)
    }

    /// The SIMD forms give exactly the plain forms' masks and maxima,
    /// including the infinities of the padding and of open pixels.
    #[test]
    fn simd_forms_match_the_plain_ones() {
        let mut next = runs(3);
        let mut mixed_entries = 0;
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
            // The entry test on these values, and on unit rays (±0.5 rad)
            // towards a ball at distance 10 of radius 3 that about half
            // of them meet, entering near depths from 6.5 to 10.5 (the
            // infinities of `sat` kept): masks of every kind.
            let ball = (a, b, d2, r2);
            let entry = portable::entry_open_rows(ball, &sat, &cos_g, &sin_g);
            assert_eq!(entry_open_rows(ball, &sat, &cos_g, &sin_g), entry);
            let (cos_u, sin_u) = (
                cos_g.map(|x| (x / 40.0).cos()),
                cos_g.map(|x| (x / 40.0).sin()),
            );
            let sat_u = sat.map(|x| if x.is_finite() { 8.5 + x / 10.0 } else { x });
            let ball_u = (10.0, sin_g[0] / 40.0, (sin_g[1] / 20.0).powi(2), 9.0);
            let entry_u = portable::entry_open_rows(ball_u, &sat_u, &cos_u, &sin_u);
            assert_eq!(entry_open_rows(ball_u, &sat_u, &cos_u, &sin_u), entry_u);
            if entry_u != 0 && entry_u != 0xFF {
                mixed_entries += 1;
            }
            #[cfg(target_arch = "x86_64")]
            if let Some(avx) = AvxTests::detect() {
                assert_eq!(avx.open_rows(key, &sat), portable::open_rows(key, &sat));
                assert_eq!(
                    avx.run_max(&sat).to_bits(),
                    portable::run_max(&sat).to_bits()
                );
                assert_eq!(
                    avx.near_rows(a, b, d2, r2, &cos_g, &sin_g),
                    portable::near_rows(a, b, d2, r2, &cos_g, &sin_g)
                );
                assert_eq!(avx.entry_open_rows(ball, &sat, &cos_g, &sin_g), entry);
                assert_eq!(avx.entry_open_rows(ball_u, &sat_u, &cos_u, &sin_u), entry_u);
            }
        }
        assert!(
            mixed_entries > 5000,
            "entry masks mixed {mixed_entries} times"
        );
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
