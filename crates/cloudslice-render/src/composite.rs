//! Ray–sphere chords, the per-pixel hit record and front-to-back
//! compositing (SPEC section 4), shared by both renderers so that they differ
//! only in how they find the hits.

/// One sphere met by one ray: what compositing needs and nothing more (the
/// colour is built from `cos_sun` when the hit is composited).
///
/// Sixteen bytes, four to a cache line. The fast renderer's per-pixel
/// lists are most of a band's memory: with 32-byte hits (every field 64
/// bits wide, and a sphere index for the tie-break) a band's lists
/// outgrew the L2 cache, and table1 level 6 on one thread took 421 k
/// simulated L2 misses a frame (cachegrind, 512 KiB of L2), 268 k with
/// 16-byte ones (level 8 729 k → 505 k, 1920×1080 4.05 M → 2.61 M).
/// Interleaved against the 32-byte hits on this shared host while it was
/// busy (session 23, fastest frames of 16 rounds): level 6 0.91,
/// level 8 0.97 (two threads) and 0.94 (one), level 10 exact 0.95, LOD
/// 0.95, 1920×1080 0.90; about 0.99 at quiet moments. The instructions
/// are the same; the busier the host, the more it pays.
///
/// The entry stays an f64: both renderers order hits by it, and they
/// compute it by different arithmetic (slices against 3D rays), so a
/// coarser entry would let two hits a fraction of a millimetre apart
/// (one float apart at cloud distances) round to one value in one
/// renderer and two in the other, and be composited in different orders
/// — which the early exit's renormalisation can make visible (a level-6
/// pixel read 0.907 against 0.960 that way). `transmittance` and
/// `cos_sun` are rounded to the nearest float in [`Hit::new`], through
/// which both renderers make every hit: relative errors of 6e-8, carried
/// by compositing (in f64) far below the half-float outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(16))]
pub struct Hit {
    /// Entry distance `max(l1, 0)` along the unit ray, metres.
    pub entry: f64,
    /// Modified transmittance `T' = T·f + 1 − f` (SPEC section 4 step 4).
    pub transmittance: f32,
    /// Cosine between the entry-point normal and the sun.
    pub cos_sun: f32,
}

impl Hit {
    /// The hit of entry `entry`, with the modified transmittance
    /// `transmittance` and sun cosine `cos_sun` (computed in f64) rounded
    /// to the nearest float. Every hit of both renderers is made here.
    #[inline(always)]
    pub fn new(entry: f64, transmittance: f64, cos_sun: f64) -> Hit {
        Hit {
            entry,
            transmittance: transmittance as f32,
            cos_sun: cos_sun as f32,
        }
    }

    /// Compositing order (SPEC section 4 step 6): by entry, and hits of
    /// equal entry by sun cosine, then transmittance, each in IEEE total
    /// order.
    ///
    /// SPEC section 4 leaves equal entries unordered; they are the eye
    /// inside several spheres (entry 0; anywhere else two entries are
    /// equal by accident only). Both renderers must order them alike, and
    /// there the sun cosine is the same bits in both: at entry 0 it is
    /// `−(c·sun)/r`, from the sphere's centre and radius alone, which both
    /// take from the same tree (a transmittance, computed from slices in
    /// one and from 3D rays in the other, differs in its last bits, and
    /// ordering by it first made the two renderers composite two spheres
    /// in different orders: `eye_inside_leaf_sphere` failed). Hits of
    /// equal entry and sun cosine have the same colour, so they composite
    /// alike in either order, early exit included; the transmittance
    /// after them only makes the order total, so that every sort gives
    /// the same bits. (Until session 23 a hit carried its sphere's index
    /// for the tie-break: 8 of its then 32 bytes.)
    #[inline]
    pub fn before(&self, other: &Hit) -> bool {
        // Equal entries are rare (the eye inside several spheres), so the
        // branch to the tie-break is all but never taken and predicts well;
        // the usual case is one compare (the branch-free form of both
        // compares cost ~3 instructions more per compare, 2% of level 8).
        if self.entry != other.entry {
            self.entry < other.entry
        } else {
            self.tie_break(other).is_lt()
        }
    }

    /// The order of hits of equal entry ([`Self::before`]).
    #[inline]
    fn tie_break(&self, other: &Hit) -> std::cmp::Ordering {
        self.cos_sun
            .total_cmp(&other.cos_sun)
            .then(self.transmittance.total_cmp(&other.transmittance))
    }

    /// [`Self::before`] as an [`Ordering`](std::cmp::Ordering), for the
    /// library's sorts: the entries in IEEE total order, then the
    /// tie-break. The two orders agree on every entry [`chord`] makes
    /// (never NaN, and +0 rather than −0 for the eye inside); total order
    /// alone would also separate those.
    #[inline]
    pub fn cmp_order(&self, other: &Hit) -> std::cmp::Ordering {
        self.entry
            .total_cmp(&other.entry)
            .then_with(|| self.tie_break(other))
    }
}

/// Entry and length of a unit ray's path through a sphere in front of the
/// eye (seed eq. 5 in its stable form, SPEC section 5 step 5), from:
/// `p` the distance along the ray to the point nearest the centre,
/// `h2` the squared centre-to-ray distance, `q = |c|² − r²`, `r2 = r²`.
/// Returns `(entry = max(l1, 0), length)` or `None` when the ray misses or
/// the sphere is wholly behind the eye.
///
/// The length is `2·sqrt(r² − h²)` for the eye outside (`q > 0`), and `l2`
/// for the eye inside. SPEC section 4 step 1 writes it `l = l2 − max(l1,
/// 0)`: the same quantity, but `l2 − l1` subtracts two distances of the
/// sphere's order for a chord that may be a thousandth of them, and waits
/// for the division that gives `l1`; `sq + sq` is rounded once and is
/// ready with the square root, so the SIMD hit's exponential starts there
/// (`lanes::hit_lanes!`; table1, interleaved rounds: level 8 −2.5 to −9%,
/// 1920×1080 −3 to −4%, level 10 even).
///
/// The entry likewise: the seed's stable form (`l1 = q / (p + sq)`) is
/// kept for the eye within `2r` of the centre, where `p − sq` could
/// cancel; farther away `p − sq` loses at most one bit and spares the
/// division, which sat between the square root and the hit's store
/// (level 6 −4 to −5%, 1920×1080 −2 to −5%, level 10 −1 to −3%).
#[inline]
pub fn chord(p: f64, h2: f64, q: f64, r2: f64) -> Option<(f64, f64)> {
    // Half-chord²; tangent and missing rays carry no medium.
    let disc = r2 - h2;
    if disc <= 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    if q > 3.0 * r2 {
        // The eye more than 2r from the centre: both roots in front or
        // both behind, by the sign of p. In front, p² − sq² = q > 3 sq²
        // gives p > 2 sq, so `p − sq` loses at most a bit to cancellation
        // and needs no division (nearly every sphere of a cloud seen from
        // outside it: the SIMD hit's entry then waits for the square root
        // only).
        if p <= 0.0 {
            return None;
        }
        return Some((p - sq, sq + sq));
    }
    // Near or inside: l1·l2 = q, the root without cancellation first, the
    // other derived.
    let (l1, l2) = if p > 0.0 {
        let l2 = p + sq;
        (q / l2, l2)
    } else {
        let l1 = p - sq;
        (l1, q / l1)
    };
    // Behind the eye: nothing of the sphere is in front.
    if l2 <= 0.0 {
        return None;
    }
    // The eye outside: both roots in front (q > 0 and l2 > 0), the whole
    // chord. Inside: from the eye (entry 0) to l2.
    let length = if q > 0.0 { sq + sq } else { l2 };
    // max(l1, 0) as a select: +0 for the eye inside (never −0), the very
    // operation of the SIMD form in `lanes::hit_pair`.
    Some((if l1 > 0.0 { l1 } else { 0.0 }, length))
}

/// `e^(−x)` for `x ≥ 0` (an optical depth), to within a few ulp, in plain
/// IEEE arithmetic (the same bits on every machine; libm `exp` was a call
/// per hit and the longest dependency chain of the leaf loop). Depths
/// beyond 708 give `e^(−708)` (the smallest normal range); a transmittance
/// that small is zero for every use here. Both renderers use it, through
/// [`make_hit`].
///
/// Reduction `−x = (64k + i) ln 2 / 64 + r`, `|r| ≤ ln 2 / 128`, with the
/// product split (Cody–Waite) so that it is exact; `m = 64k + i` rounded by
/// the 1.5·2⁵² trick; `e^r` by its Taylor series to `r⁵/5!` (remainder
/// below 4e-17 there) in Estrin's form; `2^(i/64)` from a table of
/// correctly rounded values, `2^k` built in the exponent bits.
#[inline]
pub fn exp_neg(x: f64) -> f64 {
    let k = EXP_NEG_CONSTANTS;
    let y = -x.clamp(0.0, 708.0);
    // m = round(y · 64 / ln 2): t and k.round share a binade of unit ulp, so
    // their bit patterns differ by m.
    let t = y * k.inv_ln2_64 + k.round;
    let m_f = t - k.round;
    let m = t.to_bits() as i64 - k.round.to_bits() as i64;
    let r = (y - m_f * k.ln2_64_hi) - m_f * k.ln2_64_lo;
    let r2 = r * r;
    let p = (1.0 + r) + r2 * ((0.5 + r * (1.0 / 6.0)) + r2 * (1.0 / 24.0 + r * (1.0 / 120.0)));
    // 2^k with k = floor(m / 64) ≥ −1022 here.
    let scale = f64::from_bits((((m >> 6) + 1023) as u64) << 52);
    EXP2_64THS[(m & 63) as usize] * p * scale
}

/// The constants of [`exp_neg`] (shared with its SIMD form in
/// [`crate::lanes`]).
pub(crate) struct ExpNegConstants {
    /// 1.5 · 2⁵²: adding it rounds to an integer held in the low bits.
    pub round: f64,
    /// 64 / ln 2.
    pub inv_ln2_64: f64,
    /// ln 2 / 64 to 32 bits (Cody–Waite: its products with m are exact).
    pub ln2_64_hi: f64,
    /// The rest of ln 2 / 64.
    pub ln2_64_lo: f64,
}

/// See [`ExpNegConstants`].
pub(crate) const EXP_NEG_CONSTANTS: ExpNegConstants = ExpNegConstants {
    round: 6755399441055744.0,
    inv_ln2_64: 92.332_482_616_893_66,
    ln2_64_hi: 0.010_830_424_693_267_56,
    ln2_64_lo: 2.981_585_826_985_293_3e-12,
};

/// `2^(i/64)`, i = 0..64, correctly rounded.
pub(crate) const EXP2_64THS: [f64; 64] = {
    let bits: [u64; 64] = [
        0x3ff0000000000000,
        0x3ff02c9a3e778061,
        0x3ff059b0d3158574,
        0x3ff0874518759bc8,
        0x3ff0b5586cf9890f,
        0x3ff0e3ec32d3d1a2,
        0x3ff11301d0125b51,
        0x3ff1429aaea92de0,
        0x3ff172b83c7d517b,
        0x3ff1a35beb6fcb75,
        0x3ff1d4873168b9aa,
        0x3ff2063b88628cd6,
        0x3ff2387a6e756238,
        0x3ff26b4565e27cdd,
        0x3ff29e9df51fdee1,
        0x3ff2d285a6e4030b,
        0x3ff306fe0a31b715,
        0x3ff33c08b26416ff,
        0x3ff371a7373aa9cb,
        0x3ff3a7db34e59ff7,
        0x3ff3dea64c123422,
        0x3ff4160a21f72e2a,
        0x3ff44e086061892d,
        0x3ff486a2b5c13cd0,
        0x3ff4bfdad5362a27,
        0x3ff4f9b2769d2ca7,
        0x3ff5342b569d4f82,
        0x3ff56f4736b527da,
        0x3ff5ab07dd485429,
        0x3ff5e76f15ad2148,
        0x3ff6247eb03a5585,
        0x3ff6623882552225,
        0x3ff6a09e667f3bcd,
        0x3ff6dfb23c651a2f,
        0x3ff71f75e8ec5f74,
        0x3ff75feb564267c9,
        0x3ff7a11473eb0187,
        0x3ff7e2f336cf4e62,
        0x3ff82589994cce13,
        0x3ff868d99b4492ed,
        0x3ff8ace5422aa0db,
        0x3ff8f1ae99157736,
        0x3ff93737b0cdc5e5,
        0x3ff97d829fde4e50,
        0x3ff9c49182a3f090,
        0x3ffa0c667b5de565,
        0x3ffa5503b23e255d,
        0x3ffa9e6b5579fdbf,
        0x3ffae89f995ad3ad,
        0x3ffb33a2b84f15fb,
        0x3ffb7f76f2fb5e47,
        0x3ffbcc1e904bc1d2,
        0x3ffc199bdd85529c,
        0x3ffc67f12e57d14b,
        0x3ffcb720dcef9069,
        0x3ffd072d4a07897c,
        0x3ffd5818dcfba487,
        0x3ffda9e603db3285,
        0x3ffdfc97337b9b5f,
        0x3ffe502ee78b3ff6,
        0x3ffea4afa2a490da,
        0x3ffefa1bee615a27,
        0x3fff50765b6e4540,
        0x3fffa7c1819e90d8,
    ];
    let mut out = [0.0; 64];
    let mut i = 0;
    while i < 64 {
        out[i] = f64::from_bits(bits[i]);
        i += 1;
    }
    out
};

/// The modified transmittance `T' = T·f + 1 − f` (SPEC section 4 steps
/// 2–4) of a ray through a sphere of radius `r` (given as `inv_r = 1 /
/// r`) whose centre is at squared distance `h2` from the ray, for a path
/// of `length` (from [`chord`]) through a medium of extinction `sigma`.
///
/// `h / r` is formed as `h · (1/r)`, the reciprocal taken once per sphere
/// by the caller: the division unit was the busiest part of the fast
/// renderer's hit loop (three divisions a hit: chord, sun cosine, this),
/// and the product differs from the quotient by at most an ulp, far below
/// anything the image shows. Both renderers form it so (SPEC section 5's
/// fast ≡ classic).
#[inline]
pub fn hit_transmittance(length: f64, h2: f64, inv_r: f64, sigma: f64) -> f64 {
    let base = exp_neg(sigma * length);
    // Modifier f = 1 − h/r fades the sphere towards its rim.
    let f = 1.0 - h2.sqrt() * inv_r;
    base * f + 1.0 - f
}

/// The hit (SPEC section 4 steps 1–4) of entry `entry`, path `length`
/// ([`chord`]) and sun cosine `cos_sun` at the entry, through a sphere
/// as [`hit_transmittance`] takes it.
#[inline]
pub fn make_hit(entry: f64, length: f64, h2: f64, inv_r: f64, sigma: f64, cos_sun: f64) -> Hit {
    Hit::new(entry, hit_transmittance(length, h2, inv_r, sigma), cos_sun)
}

/// A pixel being composited front to back (SPEC section 4 steps 6–8).
#[derive(Clone, Copy, Debug)]
pub struct PixelAccumulator {
    /// Premultiplied colour gathered so far.
    pub rgb: [f64; 3],
    /// `Π T'_k` of the hits composited so far.
    pub transmittance: f64,
    /// Entry of the first hit composited (infinity if none).
    pub depth: f64,
    /// The early exit fired: the pixel is final and opaque.
    pub opaque: bool,
}

impl Default for PixelAccumulator {
    fn default() -> Self {
        PixelAccumulator {
            rgb: [0.0; 3],
            transmittance: 1.0,
            depth: f64::INFINITY,
            opaque: false,
        }
    }
}

impl PixelAccumulator {
    /// Adds the next hit in compositing order ([`Hit::before`]):
    /// `C += c_i (1 − T_i') Π_{k<i} T_k'`. Fires the early exit once
    /// `Π ≤ min_transmittance` (> 0), making the pixel opaque with its colour
    /// scaled by `1 / (1 − Π)`. Returns true when the pixel became opaque.
    #[inline]
    pub fn add(
        &mut self,
        hit: &Hit,
        shading: &crate::scene::Shading,
        min_transmittance: f64,
    ) -> bool {
        if self.depth == f64::INFINITY {
            self.depth = hit.entry;
        }
        self.blend(hit, shading);
        if self.transmittance <= min_transmittance {
            self.exit();
        }
        self.opaque
    }

    /// `C += c_i (1 − T_i') Π_{k<i} T_k'`, then `Π *= T_i'`.
    #[inline(always)]
    fn blend(&mut self, hit: &Hit, shading: &crate::scene::Shading) {
        let c = shading.color(f64::from(hit.cos_sun));
        let w = (1.0 - f64::from(hit.transmittance)) * self.transmittance;
        self.rgb[0] += c[0] * w;
        self.rgb[1] += c[1] * w;
        self.rgb[2] += c[2] * w;
        self.transmittance *= f64::from(hit.transmittance);
    }

    /// The early exit: opaque, the colour renormalised by `1 / (1 − Π)`.
    #[inline(always)]
    fn exit(&mut self) {
        let k = 1.0 / (1.0 - self.transmittance);
        self.rgb = [self.rgb[0] * k, self.rgb[1] * k, self.rgb[2] * k];
        self.opaque = true;
    }

    /// Composites `hits` into a fresh accumulator when they are sorted and
    /// their product first reaches `min_transmittance` (> 0) at the last
    /// one — a list the fast renderer cut at its saturating hit: the very
    /// operations of [`Self::add`] hit by hit, so the same bits, with the
    /// first hit's depth and the early exit taken once instead of tested
    /// at every hit.
    #[inline]
    pub fn add_saturated(
        &mut self,
        hits: &[Hit],
        shading: &crate::scene::Shading,
        min_transmittance: f64,
    ) {
        debug_assert!(self.depth == f64::INFINITY && self.transmittance == 1.0);
        let Some(first) = hits.first() else { return };
        self.depth = first.entry;
        for hit in hits {
            debug_assert!(
                self.transmittance > min_transmittance,
                "saturated before the last hit"
            );
            self.blend(hit, shading);
        }
        debug_assert!(
            self.transmittance <= min_transmittance,
            "not saturated at the last hit"
        );
        self.exit();
    }

    /// The final pixel: premultiplied RGBA and depth (SPEC section 4 step 8).
    #[inline]
    pub fn resolve(&self) -> ([f32; 4], f32) {
        let a = if self.opaque {
            1.0
        } else {
            1.0 - self.transmittance
        };
        (
            [
                self.rgb[0] as f32,
                self.rgb[1] as f32,
                self.rgb[2] as f32,
                a as f32,
            ],
            self.depth as f32,
        )
    }
}

/// Sorts hits into compositing order, [`Hit::before`] (seed step 7):
/// lists of 3 to [`RANK_SORT_MAX`] hits by rank ([`sort_by_rank`]), the
/// others (ties, and lists of 2) up to 32 hits by insertion, else the
/// library sort (at level 10 lists reach 20–30 hits when they saturate;
/// the library sort there cost 2% of the frame). The order is total, so
/// every sort gives the same sequence.
#[inline(always)]
pub fn sort_hits(list: &mut [Hit]) {
    let n = list.len();
    if n <= 2 || n > RANK_SORT_MAX || !sort_by_rank(list) {
        sort_without_rank(list);
    }
}

/// [`sort_hits`] for a list whose first two hits share their entry (the
/// eye inside spheres): the rank sort would fail on that tie after its
/// whole square, so the insertion sort (the library sort past 32 hits)
/// sorts it at once; any other list as [`sort_hits`] does. The same order.
#[inline(always)]
pub fn sort_hits_ties_first(list: &mut [Hit]) {
    if list.len() >= 2 && list[0].entry == list[1].entry {
        sort_without_rank(list);
    } else {
        sort_hits(list);
    }
}

/// [`sort_hits`]'s sort for the lists the rank sort does not take: up to
/// 32 hits by insertion, else the library sort.
#[inline(always)]
fn sort_without_rank(list: &mut [Hit]) {
    if list.len() <= 32 {
        insertion_sort(list);
    } else {
        list.sort_unstable_by(Hit::cmp_order);
    }
}

/// The longest list [`sort_by_rank`] sorts: 32, level 10's saturated
/// lists (20 hits on average) included. Up to 16 until session 11, where
/// the insertion sort was thought better for the longer lists; measured
/// frame by frame (`bench --trial-pairs`), squares of 24 and 32 for them
/// made table1 level 10 0.986–0.990 (two threads) and 0.986 (one), level
/// 10 LOD even.
pub const RANK_SORT_MAX: usize = 32;

/// Sorts a list of at most [`RANK_SORT_MAX`] hits whose entries are all
/// distinct, without a branch on the entries: each hit's place is the
/// number of entries smaller than its own, counted over a fixed square of
/// compares (4 × 4 for up to 4 hits, 8 × 8 up to 8, then 16, 24 and 32;
/// the padding's entries are +∞, never smaller than a real one), and
/// every hit is then moved once to its place. (The square of 4, one AVX
/// register a row, took table1 level 6 from 88 M to 87 M instructions a
/// frame and level 8 from 213 M to 210 M, and read 0.993 at level 6 by
/// trial, 150 pairs, even at levels 8 and 10: session 23; lists of up to
/// four had taken the square of 8.) The insertion sort branches on every
/// compare, and on the nearly sorted lists the early exit sees (table1
/// level 6: 5 hits, 1.9 moves; level 8: 8.6 hits, 6.6 moves) its loop
/// exits mispredict about every other hit. Returns false, leaving the
/// list untouched, when two entries are equal (the eye inside several
/// spheres: the tie-break of [`Hit::before`] decides) or the list is
/// longer: equal entries share a place, which is detected.
#[inline(always)]
pub fn sort_by_rank(list: &mut [Hit]) -> bool {
    match list.len() {
        0..=4 => rank_sort::<4>(list),
        5..=8 => rank_sort::<8>(list),
        9..=16 => rank_sort::<16>(list),
        17..=24 => rank_sort::<24>(list),
        25..=RANK_SORT_MAX => rank_sort::<RANK_SORT_MAX>(list),
        _ => false,
    }
}

/// [`sort_by_rank`] over an `N × N` square of compares (`list.len() ≤ N ≤ 32`).
#[inline(always)]
fn rank_sort<const N: usize>(list: &mut [Hit]) -> bool {
    let n = list.len();
    // The entries, +∞ past the list. Written as a test of each index
    // against `n`, not as a zip over the list: built for a CPU with
    // AVX-512 (`target-cpu=native` on Zen 5), the zip became a masked
    // gather and a masked store to the stack, from which the compares'
    // broadcasts could not forward; so it loads them into registers
    // (AMD EPYC Zen 5, interleaved, 30 rounds, fastest frames: table1
    // level 6 0.93–0.95, level 8 0.95–0.96, 1920×1080 0.96, level 10
    // even; session 29).
    let mut entry = [f64::INFINITY; N];
    for (i, e) in entry.iter_mut().enumerate() {
        if i < n {
            *e = list[i].entry;
        }
    }
    // place[i] = #{j : entry[j] < entry[i]}, in lanes as wide as the
    // entries' so that the compares vectorise (N / 4 AVX registers a row).
    let mut place = [0u64; N];
    for e in entry {
        for (p, &ei) in place.iter_mut().zip(entry.iter()) {
            *p += (e < ei) as u64;
        }
    }
    // Distinct entries give n distinct places below n, summing to
    // n(n − 1)/2, and the N − n padding entries (+∞, above every real one)
    // place n each; each pair of equal entries (or a NaN) leaves a place
    // one short, so the sum is short exactly when the places are not a
    // permutation. (The sum is a few vector adds; the bitmask of taken
    // places it replaced was a chain of n shifts and ors: table1 level 6
    // 0.993, level 10 0.996, level 8 0.998 by trial, 150 pairs, session 20.)
    let n64 = n as u64;
    let distinct = place.iter().sum::<u64>() == (n64 * n64 - n64) / 2 + (N as u64 - n64) * n64;
    if !distinct {
        return false;
    }
    let mut sorted = [Hit {
        entry: 0.0,
        transmittance: 0.0,
        cos_sun: 0.0,
    }; N];
    for (h, &p) in list.iter().zip(place.iter()) {
        sorted[p as usize] = *h;
    }
    // Field by field: a copy of whole hits (`copy_from_slice`, or a loop
    // the compiler turns into one) is a call to `memmove`, whose dispatch
    // on the size cost more than these few hits' stores (with the
    // insert by swaps in `fast`: table1 level 6 0.99, level 8 0.994, by
    // trial).
    for (d, s) in list.iter_mut().zip(&sorted) {
        // Destructured whole, so that a field added to `Hit` cannot be
        // left out of the copy.
        let Hit {
            entry,
            transmittance,
            cos_sun,
        } = *s;
        (d.entry, d.transmittance, d.cos_sun) = (entry, transmittance, cos_sun);
    }
    true
}

/// Sorts `list` by [`Hit::before`], inserting each hit behind the ones
/// before it.
#[inline]
fn insertion_sort(list: &mut [Hit]) {
    for n in 1..list.len() {
        let hit = list[n];
        let mut at = n;
        while at > 0 && hit.before(&list[at - 1]) {
            list[at] = list[at - 1];
            at -= 1;
        }
        list[at] = hit;
    }
}

/// Composites a list of hits (any order) into one pixel: sort into
/// compositing order ([`Hit::before`]), then add front to back until the
/// early exit. Returns the pixel and how many hits were composited.
pub fn composite_sorted(
    hits: &mut [Hit],
    shading: &crate::scene::Shading,
    min_transmittance: f64,
) -> (PixelAccumulator, u64) {
    sort_hits(hits);
    let mut acc = PixelAccumulator::default();
    let mut used = 0;
    for h in hits.iter() {
        used += 1;
        if acc.add(h, shading, min_transmittance) {
            break;
        }
    }
    (acc, used)
}

/// A rendered frame: premultiplied scene-linear RGBA and depth, row-major
/// (row 0 at the top), the one output type of both renderers.
///
/// Its pixels are read through [`Self::rgba`] / [`Self::depth`] and
/// written through [`Self::pixels_mut`] (or the two `_mut` accessors),
/// which keeps the two planes the frame's size and lets the buffer know
/// which pixels it holds clear: the fast renderer records the pixels it
/// left clear, and clears only those that it does not hit now and that
/// are not known clear already, instead of writing the whole 9.6 MB of an
/// 800×600 frame (larger than a core's L2) every frame. Any other write
/// forgets that knowledge, so it is never stale.
#[derive(Clone, Debug)]
pub struct FrameBuffer {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Premultiplied RGBA per pixel, `j * width + i`.
    rgba: Vec<[f32; 4]>,
    /// Distance along the ray to the first sphere met (infinity where none).
    depth: Vec<f32>,
    /// Pixels known to hold exactly the clear bits (RGBA +0, depth +∞):
    /// bit `j % 64` of word `i * ceil(height / 64) + j / 64` for pixel
    /// (i, j). Empty when nothing is known.
    known_clear: Vec<u64>,
}

/// Frames are equal when their sizes and pixel values are (what is known
/// about them is not part of the frame).
impl PartialEq for FrameBuffer {
    fn eq(&self, other: &Self) -> bool {
        self.width == other.width
            && self.height == other.height
            && self.rgba == other.rgba
            && self.depth == other.depth
    }
}

impl FrameBuffer {
    /// A transparent frame with infinite depth.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        FrameBuffer {
            width,
            height,
            rgba: vec![[0.0; 4]; n],
            depth: vec![f32::INFINITY; n],
            known_clear: Vec::new(),
        }
    }

    /// Makes the buffer `width` × `height`, keeping its allocation when it
    /// is large enough. Pixel values are left unspecified: for renderers
    /// that overwrite every pixel.
    pub fn reshape(&mut self, width: u32, height: u32) {
        if (width, height) != (self.width, self.height) {
            // Pixels move to other places: forget which are clear.
            self.known_clear.clear();
        }
        let n = width as usize * height as usize;
        self.width = width;
        self.height = height;
        self.rgba.resize(n, [0.0; 4]);
        self.depth.resize(n, f32::INFINITY);
    }

    /// Premultiplied RGBA per pixel, `j * width + i`.
    #[inline]
    pub fn rgba(&self) -> &[[f32; 4]] {
        &self.rgba
    }

    /// Depth per pixel, `j * width + i`: the distance along the ray to the
    /// first sphere met (infinity where none).
    #[inline]
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// Both planes to write (forgetting which pixels are known clear).
    #[inline]
    pub fn pixels_mut(&mut self) -> (&mut [[f32; 4]], &mut [f32]) {
        self.known_clear.clear();
        (&mut self.rgba, &mut self.depth)
    }

    /// The RGBA plane to write (see [`Self::pixels_mut`]).
    #[inline]
    pub fn rgba_mut(&mut self) -> &mut [[f32; 4]] {
        self.pixels_mut().0
    }

    /// The depth plane to write (see [`Self::pixels_mut`]).
    #[inline]
    pub fn depth_mut(&mut self) -> &mut [f32] {
        self.pixels_mut().1
    }

    /// Words of [`Self::known_clear`] per column: `ceil(height / 64)`.
    #[inline]
    pub(crate) fn clear_words(&self) -> usize {
        (self.height as usize).div_ceil(64)
    }

    /// Both planes and the per-column known-clear bits (made the frame's
    /// size, all unknown if they were not), for a renderer that keeps the
    /// bits true: every pixel it writes a non-clear value into it marks
    /// unknown, every pixel it clears it may mark known.
    pub(crate) fn pixels_and_known_clear(&mut self) -> (&mut [[f32; 4]], &mut [f32], &mut [u64]) {
        let words = self.width as usize * self.clear_words();
        if self.known_clear.len() != words {
            self.known_clear.clear();
            self.known_clear.resize(words, 0);
        }
        (&mut self.rgba, &mut self.depth, &mut self.known_clear)
    }

    /// Index of pixel (i, j).
    #[inline]
    pub fn index(&self, i: u32, j: u32) -> usize {
        j as usize * self.width as usize + i as usize
    }

    /// The frame composited over a uniform sky, still scene-linear RGB.
    pub fn over_sky(&self, sky: [f64; 3]) -> Vec<[f32; 3]> {
        self.rgba()
            .iter()
            .map(|p| {
                let t = 1.0 - p[3];
                [
                    p[0] + t * sky[0] as f32,
                    p[1] + t * sky[1] as f32,
                    p[2] + t * sky[2] as f32,
                ]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Shading;

    /// The polynomial exponential against libm over every depth that
    /// occurs (and beyond), relative error within a few ulp.
    #[test]
    fn exp_neg_matches_libm() {
        let mut worst = 0.0f64;
        for k in 0..200_000 {
            let x = k as f64 * 1e-4 * (1.0 + (k % 7) as f64 * 0.13);
            let (ours, libm) = (exp_neg(x), (-x).exp());
            worst = worst.max(((ours - libm) / libm).abs());
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert!(exp_neg(1e6) > 0.0 && exp_neg(1e6) < 1e-300);
        assert_eq!(exp_neg(-3.0), 1.0, "negative depths clamp to 0");
        assert!((exp_neg(700.0) / (-700.0f64).exp() - 1.0).abs() < 1e-14);
    }

    /// Every sort of `sort_hits` (by rank, by insertion, the library's)
    /// gives the order of a plain stable sort by [`Hit::cmp_order`], on
    /// lists of every length up to 40 with distinct entries, with ties
    /// (several at 0, the eye inside; equal sun cosines among them, so
    /// that the transmittance decides), sorted, reversed and shuffled;
    /// and the rank sort declines exactly the lists with a tie. The
    /// eye build's sort ([`sort_hits_ties_first`]) gives the same order.
    #[test]
    fn sort_hits_orders_by_entry_then_values() {
        let mut next = crate::xorshift(0x9e37_79b9_7f4a_7c15);
        for len in 0..=40usize {
            for case in 0..60 {
                let mut list: Vec<Hit> = (0..len)
                    .map(|i| {
                        let entry = match case % 4 {
                            0 => (next() % 1000) as f64 * 0.37,
                            1 => (next() % 4) as f64, // many ties
                            2 => i as f64,            // sorted
                            _ => (len - i) as f64,    // reversed
                        };
                        let cosines = if case % 2 == 1 { 3 } else { 1000 };
                        let cos_sun = (next() % cosines) as f64 / 1000.0;
                        Hit::new(entry, (next() % 100) as f64 / 100.0, cos_sun)
                    })
                    .collect();
                if case % 8 == 7 {
                    list.iter_mut().take(3).for_each(|h| h.entry = 0.0);
                }
                let mut want = list.clone();
                want.sort_by(Hit::cmp_order);
                let mut got = list.clone();
                sort_hits(&mut got);
                assert_eq!(got, want, "length {len}, case {case}");
                let mut got = list.clone();
                sort_hits_ties_first(&mut got);
                assert_eq!(got, want, "ties first: length {len}, case {case}");
                let mut ranked = list.clone();
                let tie = (1..len).any(|i| want[i].entry == want[i - 1].entry);
                let ranks = len <= RANK_SORT_MAX && !tie;
                assert_eq!(
                    sort_by_rank(&mut ranked),
                    ranks,
                    "length {len}, case {case}"
                );
                assert_eq!(ranked, if ranks { want } else { list });
            }
        }
    }

    #[test]
    fn chord_of_centred_ray() {
        // Ray through the centre of a sphere of radius 10 at distance 50.
        let (entry, length) = chord(50.0, 0.0, 2500.0 - 100.0, 100.0).unwrap();
        assert!((entry - 40.0).abs() < 1e-12 && length == 20.0);
        // Eye inside: entry clamps to 0, the length is to the exit.
        let (entry, length) = chord(3.0, 0.0, 9.0 - 100.0, 100.0).unwrap();
        assert_eq!(entry, 0.0);
        assert!((length - 13.0).abs() < 1e-12);
        // Inside, looking away from the centre: 10 − 3 of medium ahead.
        let (entry, length) = chord(-3.0, 0.0, 9.0 - 100.0, 100.0).unwrap();
        assert_eq!(entry, 0.0);
        assert!((length - 7.0).abs() < 1e-12);
        // A chord a millionth of the distance: exactly the half-chords'
        // sum, where l2 − l1 would keep about half the digits.
        let (r, d) = (1.0, 1e6);
        let h2 = r * r * 0.75; // half-chord 0.5
        let (_, length) = chord(d, h2, d * d + h2 - r * r, r * r).unwrap();
        assert_eq!(length, 1.0);
        // Wholly behind.
        assert!(chord(-50.0, 0.0, 2400.0, 100.0).is_none());
        // Miss.
        assert!(chord(50.0, 101.0, 2400.0, 100.0).is_none());
    }

    /// A sorted list cut at its saturating hit composites to the bits
    /// `add` gives hit by hit, with the depth, colour, opacity and count.
    #[test]
    fn saturated_list_composites_as_hit_by_hit() {
        let mut unit = crate::test_rng::unit_numbers(0x2545_f491_4f6c_dd1d);
        let shading = Shading::default();
        let min_t = 0.2;
        let mut checked = 0;
        for case in 0..2000 {
            let mut hits: Vec<Hit> = (0..1 + case % 30)
                .map(|_| Hit::new(100.0 * unit(), 0.3 + 0.7 * unit(), 2.0 * unit() - 1.0))
                .collect();
            sort_hits(&mut hits);
            // Cut after the hit where the product first reaches min_t.
            let mut t = 1.0f64;
            let Some(last) = hits.iter().position(|h| {
                t *= f64::from(h.transmittance);
                t <= min_t
            }) else {
                continue;
            };
            hits.truncate(last + 1);
            let mut one_by_one = PixelAccumulator::default();
            let mut added = 0;
            for h in &hits {
                added += 1;
                if one_by_one.add(h, &shading, min_t) {
                    break;
                }
            }
            let mut at_once = PixelAccumulator::default();
            at_once.add_saturated(&hits, &shading, min_t);
            assert_eq!(added, hits.len());
            assert_eq!(at_once.resolve(), one_by_one.resolve());
            assert_eq!(
                at_once.rgb.map(f64::to_bits),
                one_by_one.rgb.map(f64::to_bits)
            );
            assert!(at_once.opaque && one_by_one.opaque);
            checked += 1;
        }
        assert!(checked > 1000, "{checked} saturated lists");
    }

    /// The eye more than 2r away: the entry `p − sq` is the stable
    /// quotient `q / (p + sq)` to within a few ulp (a bit lost at most);
    /// nearer, the quotient itself.
    #[test]
    fn far_entry_agrees_with_the_stable_quotient() {
        let mut unit = crate::test_rng::unit_numbers(0x853c_49e6_748f_ea9b);
        let mut far = 0;
        for _ in 0..20_000 {
            let r = 0.1 + 100.0 * unit();
            let dist = r * (1.01 + 3.0 * unit());
            let h2 = (r * unit()).powi(2);
            let p = (dist * dist - h2).sqrt();
            let (q, r2) = (dist * dist - r * r, r * r);
            let (entry, length) = chord(p, h2, q, r2).unwrap();
            let sq = (r2 - h2).sqrt();
            let stable = q / (p + sq);
            if q > 3.0 * r2 {
                far += 1;
                assert!(
                    (entry - stable).abs() <= 4.0 * f64::EPSILON * stable,
                    "{entry} {stable}"
                );
            } else {
                assert_eq!(entry, stable);
            }
            assert_eq!(length, sq + sq);
        }
        assert!((10_000..17_000).contains(&far), "{far}");
    }

    /// Two hits out of order composite front to back to the closed form;
    /// with an early exit at 0.5 the third is never reached and the colour
    /// is renormalised. The transmittances are exact in f32, as
    /// [`Hit::new`] stores them, so the sums are exact to a few ulp.
    #[test]
    fn compositing_order_and_early_exit() {
        let s = Shading::default();
        let h = |entry, t| Hit::new(entry, t, 1.0);
        // Exact sum: alpha = 1 − Π T' = 1 − 0.75 · 0.5.
        let (acc, n) = composite_sorted(&mut [h(5.0, 0.5), h(1.0, 0.75)], &s, 0.0);
        assert_eq!(n, 2);
        assert_eq!(acc.resolve().0[3], 0.625);
        assert_eq!(acc.depth, 1.0);
        // Colour: c(1 − 0.75) + c(1 − 0.5)·0.75 = 0.625 c.
        let c = s.color(1.0);
        assert!((acc.rgb[0] - 0.625 * c[0]).abs() < 1e-12);
        // Early exit at 0.5: stops after the second hit and renormalises.
        let (acc, n) = composite_sorted(&mut [h(5.0, 0.5), h(1.0, 0.75), h(9.0, 0.1)], &s, 0.5);
        assert_eq!(n, 2);
        assert!(acc.opaque);
        assert_eq!(acc.resolve().0[3], 1.0);
        assert!((acc.rgb[0] - c[0]).abs() < 1e-12);
    }

    /// Hits of equal entry are ordered by sun cosine, then transmittance,
    /// whatever order they come in; hits equal in every field composite
    /// to the same bits either way round.
    #[test]
    fn equal_entries_are_ordered_by_their_values() {
        let s = Shading::default();
        let a = Hit::new(0.0, 0.5, -0.5);
        let b = Hit::new(0.0, 0.25, 0.5);
        let c = Hit::new(0.0, 0.5, 0.5);
        assert!(a.before(&b) && b.before(&c) && a.before(&c));
        assert!(!b.before(&a) && !c.before(&b) && !a.before(&a));
        let mut shuffled = [c, a, b];
        sort_hits(&mut shuffled);
        assert_eq!(shuffled, [a, b, c]);
        let mut reversed = [c, b, a];
        let (one, _) = composite_sorted(&mut reversed, &s, 0.0);
        let (other, _) = composite_sorted(&mut [b, a, c], &s, 0.0);
        assert_eq!(one.rgb.map(f64::to_bits), other.rgb.map(f64::to_bits));
        // Equal entry and sun cosine (b, c): one colour, so either order
        // composites alike to rounding, and so does the early exit, which
        // at 0.3 fires after b alone one way round and after both the other.
        for min_t in [0.0, 0.2, 0.3] {
            let in_order = |first: &Hit, second: &Hit| {
                let mut acc = PixelAccumulator::default();
                if !acc.add(first, &s, min_t) {
                    acc.add(second, &s, min_t);
                }
                acc.resolve()
            };
            let (one, other) = (in_order(&b, &c), in_order(&c, &b));
            for ch in 0..4 {
                assert!(
                    (one.0[ch] - other.0[ch]).abs() < 1e-6,
                    "{min_t}: {one:?} {other:?}"
                );
            }
            assert_eq!(one.1, other.1);
        }
    }

    /// Sixteen bytes, four hits to a cache line ([`Hit`]).
    #[test]
    fn hits_take_sixteen_bytes() {
        assert_eq!(std::mem::size_of::<Hit>(), 16);
        assert_eq!(std::mem::align_of::<Hit>(), 16);
    }
}
