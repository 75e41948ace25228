//! The cloud model (SPEC section 3): an implicit 5-ary tree of spheres,
//! every sphere generated from its parent alone, in O(1), from a hash of
//! (seed, sphere index), so no tree is ever stored.
//!
//! Sphere 0 is the base sphere; sphere n has children `5n + j`, j = 1..5
//! (seed step 3, `n^{k+1}_j = m n^k + j`). A child has radius
//! `child_scale · r` and sits at an offset of length at most
//! `(1 − child_scale) · r` from its parent's centre, so it lies inside its
//! parent and every sphere bounds its whole subtree.

use glam::DVec3;

/// Children per sphere (the seed's `m`).
pub const BRANCHING: u64 = 5;

/// Deepest level the model accepts (5^12 ≈ 244 million spheres).
pub const MAX_LEVEL: u32 = 12;

/// Elevation of the four horizon directions of a child set, degrees (SPEC 3).
const HORIZON_ELEVATION_DEG: f64 = -10.0;

/// One cloud's parameters (SPEC section 3), all in world metres and seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudSpec {
    /// Base sphere centre at time 0, world.
    pub center: DVec3,
    /// Base sphere radius, metres.
    pub radius: f64,
    /// Rendered level K (5^K spheres).
    pub levels: u32,
    /// Child radius over parent radius.
    pub child_scale: f64,
    /// Largest random turn of a child direction, degrees.
    pub jitter_deg: f64,
    /// Fraction by which downward direction components are shortened.
    pub flatten: f64,
    /// Seed of the hash that drives every random choice.
    pub seed: u64,
    /// Meteorological visibility `S_m`, metres.
    pub visibility: f64,
    /// Drift of the whole cloud, m/s.
    pub wind: DVec3,
    /// Turn rate of node offsets about the vertical, rad/s at level 1.
    pub evolution: f64,
}

impl CloudSpec {
    /// Extinction coefficient `σ = −ln 0.02 / S_m` (seed eq. 6 and
    /// `S_m = ln 0.02 / ln t`), per metre.
    pub fn sigma(&self) -> f64 {
        -(0.02f64.ln()) / self.visibility
    }

    /// Extinction for a sphere of level `k` standing for its whole subtree
    /// (level of detail, SPEC section 3): `σ·(5·s³)^(K−k)`.
    pub fn sigma_at_level(&self, k: u32) -> f64 {
        let fill = BRANCHING as f64 * self.child_scale.powi(3);
        self.sigma() * fill.powi(self.levels.saturating_sub(k) as i32)
    }

    /// Radius of every sphere of level `k`.
    pub fn radius_at_level(&self, k: u32) -> f64 {
        self.radius * self.child_scale.powi(k as i32)
    }

    /// Number of spheres at the rendered level, 5^K.
    pub fn sphere_count(&self) -> u64 {
        BRANCHING.pow(self.levels)
    }
}

/// A sphere of the tree in some frame of reference (world or camera).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    /// Index in the implicit tree (0 = base sphere).
    pub index: u64,
    /// Level, 0 = base sphere.
    pub level: u32,
    /// Centre.
    pub center: DVec3,
    /// Radius.
    pub radius: f64,
}

impl Sphere {
    /// Radius of a sphere enclosing this sphere's whole subtree. The model
    /// keeps children inside their parent (offset ≤ (1 − s)·r), so it is the
    /// sphere's own radius; the renderers prune by this, never by `radius`.
    #[inline]
    pub fn bound(&self) -> f64 {
        self.radius
    }
}

/// The per-node random numbers, from a hash of (seed, index, purpose).
#[inline]
fn hash(seed: u64, index: u64, salt: u64) -> u64 {
    // splitmix64 finaliser over a mix of the three inputs.
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index.wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add(salt.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from 21 bits of `h` starting at bit `shift`. The
/// 21-bit value converts through `i32` (exactly, as through `u64`): that
/// conversion vectorises, in `CloudGenerator::child_offsets`' lanes.
#[inline]
fn unit(h: u64, shift: u32) -> f64 {
    ((h >> shift) & 0x1F_FFFF) as i32 as f64 * (1.0 / (1u64 << 21) as f64)
}

/// Bits of a spin angle (`unit`'s 21) and of each of its three table
/// digits.
const SPIN_BITS: u32 = 21;
const SPIN_DIGIT_BITS: u32 = 7;

/// `(sin, cos)` of `k · 2π / 2^(7(d+1))` for digit `d` = 0, 1, 2 and
/// `k < 2^7`: the angles of [`spin_sin_cos`]'s three digits.
static SPIN_TABLE: std::sync::LazyLock<[[(f64, f64); 1 << SPIN_DIGIT_BITS]; 3]> =
    std::sync::LazyLock::new(|| {
        let mut t = [[(0.0, 0.0); 1 << SPIN_DIGIT_BITS]; 3];
        for (d, digit) in t.iter_mut().enumerate() {
            let step = std::f64::consts::TAU / (1u64 << (SPIN_DIGIT_BITS * (d as u32 + 1))) as f64;
            for (k, e) in digit.iter_mut().enumerate() {
                *e = (k as f64 * step).sin_cos();
            }
        }
        t
    });

/// `(sin, cos)` of the spin `unit(h, 0) · 2π` of a child set: the 21-bit
/// angle split into three 7-bit digits, each looked up, then composed by
/// the angle-sum formulas (within a few ulp of `sin_cos`, tested; libm's
/// `sin_cos` was a quarter of generating the children).
#[inline(always)]
fn spin_sin_cos(h: u64) -> (f64, f64) {
    let m = h & ((1 << SPIN_BITS) - 1);
    let mask = (1 << SPIN_DIGIT_BITS) - 1;
    let t = &*SPIN_TABLE;
    let (s0, c0) = t[0][(m >> (2 * SPIN_DIGIT_BITS)) as usize];
    let (s1, c1) = t[1][((m >> SPIN_DIGIT_BITS) & mask) as usize];
    let (s2, c2) = t[2][(m & mask) as usize];
    let (s01, c01) = (s0 * c1 + c0 * s1, c0 * c1 - s0 * s1);
    (s01 * c2 + c01 * s2, c01 * c2 - s01 * s2)
}

/// Memory the kept child offsets of a scene's static clouds may take
/// ([`CloudGenerator::with_offset_budget`]; a scene shares it equally
/// among its clouds): 8 MiB holds the top 8 levels' parents
/// (97,656 of them, 60 bytes each: 5.9 MB), so a level-8 tree is kept
/// whole and a deeper one down to level 8 (level-10 table1 peak 56 → 62
/// MiB), the rest generated as it is met. Table1, instructions per frame:
/// level 8 −8%, level 10 with level of detail −6%, level 10 exact −3.5%.
pub const OFFSET_CACHE_BUDGET: usize = 8 << 20;

/// Precomputed per-cloud constants for generating children quickly.
#[derive(Clone, Debug)]
pub struct CloudGenerator {
    /// The parameters this generator was built from.
    pub spec: CloudSpec,
    tan_jitter: f64,
    horizon_cos: f64,
    horizon_sin: f64,
    down_scale: f64,
    offset_scale: f64,
    /// For a static cloud (`evolution` 0): the children's world offsets of
    /// the parents of the top levels that fit the budget, by parent index
    /// (indices are dense, level by level), exactly what
    /// [`Self::child_offsets`] gives (its offsets are f32 values); shared
    /// by clones (an `Arc<Vec>`: made into an `Arc<[_]>` it would be
    /// copied, and the freed first copy stayed resident, +5.9 MB peak).
    offsets: Option<std::sync::Arc<Vec<[glam::Vec3; 5]>>>,
}

impl CloudGenerator {
    /// [`Self::with_offset_budget`] with the whole [`OFFSET_CACHE_BUDGET`].
    pub fn new(spec: CloudSpec) -> Self {
        Self::with_offset_budget(spec, OFFSET_CACHE_BUDGET)
    }

    /// Prepares the constants of `spec`, and for a static cloud the child
    /// offsets of as many top levels as fit `budget` bytes (both renderers
    /// read them).
    pub fn with_offset_budget(spec: CloudSpec, budget: usize) -> Self {
        let (hs, hc) = HORIZON_ELEVATION_DEG.to_radians().sin_cos();
        let mut g = CloudGenerator {
            tan_jitter: spec.jitter_deg.to_radians().tan(),
            horizon_cos: hc,
            horizon_sin: hs,
            down_scale: 1.0 - spec.flatten,
            offset_scale: 1.0 - spec.child_scale,
            spec,
            offsets: None,
        };
        // Parents of the top k levels: (5^k − 1) / 4 nodes; the most
        // levels that fit.
        let parents = |k: u32| (BRANCHING.pow(k) - 1) / (BRANCHING - 1);
        let fits = |k: u32| parents(k) as usize * std::mem::size_of::<[glam::Vec3; 5]>() <= budget;
        let kept_levels = (0..=g.spec.levels).rev().find(|&k| fits(k)).unwrap_or(0);
        if g.spec.evolution == 0.0 && kept_levels > 0 {
            let mut offsets = Vec::with_capacity(parents(kept_levels) as usize);
            // Level by level, radii as `children_with` forms them (each
            // the parent's times the scale), so the offsets are the same.
            let (mut first, mut count, mut r) = (0u64, 1u64, g.spec.radius);
            for level in 0..kept_levels {
                for index in first..first + count {
                    offsets.push(g.child_offsets(index, level, r, 0.0).map(|v| v.as_vec3()));
                }
                first += count;
                count *= BRANCHING;
                r *= g.spec.child_scale;
            }
            g.offsets = Some(std::sync::Arc::new(offsets));
        }
        g
    }

    /// Where the kept offsets of the children of parent index `parent`
    /// lie, if they are kept: for the renderer's prefetch of the node it
    /// takes next (a pointer, never dereferenced there).
    #[inline(always)]
    pub fn kept_offsets_at(&self, parent: u64) -> Option<*const [glam::Vec3; 5]> {
        let kept = self.offsets.as_deref()?;
        kept.get(parent as usize).map(|o| o as *const _)
    }

    /// Whether any of the tree's offsets are kept (see
    /// [`Self::with_offset_budget`]).
    pub fn caches_offsets(&self) -> bool {
        self.offsets.is_some()
    }

    /// The base sphere at time `t` (it drifts with the wind), world.
    pub fn root(&self, t: f64) -> Sphere {
        Sphere {
            index: 0,
            level: 0,
            center: self.spec.center + self.spec.wind * t,
            radius: self.spec.radius,
        }
    }

    /// World offsets from a parent's centre to its five children at time
    /// `t`, for a parent of index `parent` and radius `r` (SPEC section 3).
    ///
    /// One direction points up and four lie around the horizon 90° apart at
    /// −10° elevation, the set spun by a random angle about the vertical;
    /// each is turned by a random angle of up to `jitter` (its tip moved by a
    /// random vector of the disc of radius tan(jitter) perpendicular to it),
    /// its downward component shortened by `1 − flatten`, and scaled to
    /// `(1 − s)·r·ρ` with ρ in [0.7, 1]. With `evolution` ≠ 0 each offset then
    /// turns about the vertical at `evolution · f · s^−(k−1)` rad/s, f in
    /// [−1, 1]: finer levels turn faster, in proportion to their smaller
    /// offsets, so every level moves at about the same speed in metres.
    ///
    /// Computed child-parallel, in eight lanes of which five are children
    /// (written so, the loops vectorise: four lanes an AVX register; five,
    /// or four beside a scalar up child, did not): the same IEEE operations
    /// as the formula written child by child (kept in the tests as
    /// `plain_child_offsets`, which the offsets match bit for bit), the two
    /// branches as selects of an exact factor (`x / 1` and `x · 1` are `x`).
    /// Table1 level 10 exact generates the children of level-9 parents as it
    /// meets them (the kept offsets stop at level 8): 80 → 53 ns a call,
    /// frames 0.95 (`bench --trial-pairs`, two threads). The tip's length
    /// from its closed form, not from its components (one square root and
    /// one division a lane instead of two each): 41–43 → 34–35 ns a call
    /// (AVX2), level 10 exact 0.982–0.985 by trial (session 20). It
    /// differs from `normalize` by a few f64 ulp, which the f32 rounding
    /// absorbs: none of 10.4 M offset components of table1's tree changed,
    /// nor its level-10 image.
    #[inline(always)]
    pub fn child_offsets(&self, parent: u64, parent_level: u32, r: f64, t: f64) -> [DVec3; 5] {
        let set_hash = hash(self.spec.seed, parent, 0x5E7);
        let (ss, sc) = spin_sin_cos(set_hash);
        let base_len = self.offset_scale * r;
        let level_rate = if self.spec.evolution != 0.0 && t != 0.0 {
            self.spec.evolution * t * self.spec.child_scale.powi(-(parent_level as i32))
        } else {
            0.0
        };
        let (hc, hs) = (self.horizon_cos, self.horizon_sin);
        let tj = self.tan_jitter;
        let tj2 = tj * tj;
        // 1/|tip| of a point on the disc's rim.
        let rim_rl = 1.0 / (1.0 + tj2).sqrt();
        let down = self.down_scale;
        let first = parent * BRANCHING + 1;
        // Lanes: the five children, then three spare lanes (computed like
        // the up child and dropped): eight lanes vectorise, five did not.
        let sa = [0.0, ss, sc, -ss, -sc, 0.0, 0.0, 0.0];
        let ca = [0.0, sc, -ss, -sc, ss, 0.0, 0.0, 0.0];
        let mut dx = [0.0; 8];
        let mut dy = [1.0; 8];
        let mut dz = [0.0; 8];
        let mut e1x = [sc; 8];
        let mut e1y = [0.0; 8];
        let mut e1z = [-ss; 8];
        let mut e2x = [ss; 8];
        let mut e2y = [0.0; 8];
        let mut e2z = [sc; 8];
        // Base direction and two unit vectors perpendicular to it, per child:
        // up, then the azimuth spin + (j−1)·90° (quarter turns of (sin, cos));
        // the second is `d × tangent` written out as glam's `cross`.
        for j in 1..5 {
            let (d, tan) = ((hc * sa[j], hs, hc * ca[j]), (ca[j], 0.0, -sa[j]));
            (dx[j], dy[j], dz[j]) = d;
            (e1x[j], e1y[j], e1z[j]) = tan;
            e2x[j] = d.1 * tan.2 - tan.1 * d.2;
            e2y[j] = d.2 * tan.0 - tan.2 * d.0;
            e2z[j] = d.0 * tan.1 - tan.0 * d.1;
        }
        let mut u0 = [0.0; 8];
        let mut u21 = [0.0; 8];
        let mut u42 = [0.0; 8];
        // Each child's three random numbers.
        for j in 0..5 {
            let h = hash(self.spec.seed, first + j as u64, 0xC41D);
            (u0[j], u21[j], u42[j]) = (unit(h, 0), unit(h, 21), unit(h, 42));
        }
        let mut ox = [0.0; 8];
        let mut oy = [0.0; 8];
        let mut oz = [0.0; 8];
        for j in 0..8 {
            // A random point of the unit disc (points of the square outside
            // it are pulled onto its rim), scaled to tan(jitter): k = tj
            // inside, tj / √m2 on the rim.
            let p = 2.0 * u0[j] - 1.0;
            let q = 2.0 * u21[j] - 1.0;
            let m2 = p * p + q * q;
            let rim = m2 > 1.0;
            // The tip d + k·(p·e1 + q·e2) has |tip|² = 1 + k²·m2, (d, e1,
            // e2) being orthonormal: 1 + tj² on the rim, 1 + tj²·m2 inside
            // (see `tip_scales`). One square root and one division a lane
            // give both k and 1/|tip|.
            let s = (if rim { m2 } else { 1.0 + tj2 * m2 }).sqrt();
            let inv = 1.0 / s;
            let k = if rim { tj * inv } else { tj };
            let rl = if rim { rim_rl } else { inv };
            // The tip moved by it, normalised.
            let x = dx[j] + (e1x[j] * p + e2x[j] * q) * k;
            let y = dy[j] + (e1y[j] * p + e2y[j] * q) * k;
            let z = dz[j] + (e1z[j] * p + e2z[j] * q) * k;
            let (x, y, z) = (x * rl, y * rl, z * rl);
            // Downward components shortened; length (1 − s)·r·ρ.
            let y = y * if y < 0.0 { down } else { 1.0 };
            let len = base_len * (0.7 + 0.3 * u42[j]);
            ox[j] = x * len;
            oy[j] = y * len;
            oz[j] = z * len;
        }
        let mut out = [DVec3::ZERO; 5];
        for j in 0..5 {
            out[j] = DVec3::new(ox[j], oy[j], oz[j]);
        }
        // Evolution's turn about the vertical, then the f32 rounding.
        for (j, off) in out.iter_mut().enumerate() {
            if level_rate != 0.0 {
                let f = 2.0 * unit(hash(self.spec.seed, first + j as u64, 0xE70), 0) - 1.0;
                let (s, c) = (level_rate * f).sin_cos();
                *off = DVec3::new(off.x * c + off.z * s, off.y, off.z * c - off.x * s);
            }
            *off = off.as_vec3().as_dvec3();
        }
        out
    }

    /// The five children of `parent` at time `t`, in the same frame as the
    /// parent, given `rotate` mapping world offsets into that frame (the
    /// identity for world space, `M`'s rotation for camera space).
    #[inline(always)]
    pub fn children_with(
        &self,
        parent: &Sphere,
        t: f64,
        rotate: impl Fn(DVec3) -> DVec3,
    ) -> [Sphere; 5] {
        // A static cloud's offsets do not depend on t.
        let offs = match self.offsets.as_deref() {
            Some(kept) if (parent.index as usize) < kept.len() => {
                kept[parent.index as usize].map(|v| v.as_dvec3())
            }
            _ => self.child_offsets(parent.index, parent.level, parent.radius, t),
        };
        let r = parent.radius * self.spec.child_scale;
        let mut out = [*parent; 5];
        for (j, (slot, off)) in out.iter_mut().zip(offs).enumerate() {
            *slot = Sphere {
                index: parent.index * BRANCHING + 1 + j as u64,
                level: parent.level + 1,
                center: parent.center + rotate(off),
                radius: r,
            };
        }
        out
    }

    /// Calls `visit` for every sphere of level `level` (≤ K) at time `t`, in
    /// index order, in world space. Storage is one path of the tree.
    pub fn for_each_at_level(&self, level: u32, t: f64, mut visit: impl FnMut(&Sphere)) {
        fn walk(
            g: &CloudGenerator,
            s: &Sphere,
            level: u32,
            t: f64,
            visit: &mut dyn FnMut(&Sphere),
        ) {
            if s.level == level {
                visit(s);
                return;
            }
            for c in g.children_with(s, t, |v| v) {
                walk(g, &c, level, t, visit);
            }
        }
        walk(self, &self.root(t), level, t, &mut visit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn spec() -> CloudSpec {
        CloudSpec {
            center: DVec3::ZERO,
            radius: 1000.0,
            levels: 4,
            child_scale: 0.58,
            jitter_deg: 30.0,
            flatten: 0.5,
            seed: 1,
            visibility: 100.0,
            wind: DVec3::ZERO,
            evolution: 0.0,
        }
    }

    /// A static cloud's kept offsets give every parent's children bit for
    /// bit as generating them does (and at any time: the wind moves the
    /// whole tree); a turning cloud keeps none, a level-10 one its top 8
    /// levels' parents, or 7 on a third of the budget.
    #[test]
    fn kept_offsets_are_the_generated_ones() {
        let spec = CloudSpec {
            levels: 6,
            wind: DVec3::new(3.0, 0.0, -1.0),
            ..spec()
        };
        let kept = CloudGenerator::new(spec.clone());
        assert!(kept.caches_offsets());
        let made = CloudGenerator {
            offsets: None,
            ..kept.clone()
        };
        let mut parents = 0;
        for t in [0.0, 7.5] {
            let mut stack = vec![kept.root(t)];
            while let Some(s) = stack.pop() {
                if s.level == spec.levels {
                    continue;
                }
                parents += 1;
                let (a, b) = (
                    kept.children_with(&s, t, |v| v),
                    made.children_with(&s, t, |v| v),
                );
                for (x, y) in a.iter().zip(&b) {
                    assert_eq!(x.index, y.index);
                    assert_eq!(x.radius.to_bits(), y.radius.to_bits());
                    assert_eq!(
                        x.center.to_array().map(f64::to_bits),
                        y.center.to_array().map(f64::to_bits)
                    );
                }
                stack.extend(a);
            }
        }
        assert_eq!(parents, 2 * (5u64.pow(6) - 1) / 4);
        assert!(!CloudGenerator::new(CloudSpec {
            evolution: 0.3,
            ..spec.clone()
        })
        .caches_offsets());
        let deep = CloudGenerator::new(CloudSpec {
            levels: 10,
            ..spec.clone()
        });
        let kept = (5usize.pow(8) - 1) / 4;
        assert_eq!(deep.offsets.as_ref().map(|o| o.len()), Some(kept));
        // The prefetch address is the kept entry's, and none past them.
        let entry = |i: usize| deep.offsets.as_ref().map(|o| &o[i] as *const _);
        assert_eq!(deep.kept_offsets_at(0), entry(0));
        assert_eq!(deep.kept_offsets_at(kept as u64 - 1), entry(kept - 1));
        assert_eq!(deep.kept_offsets_at(kept as u64), None);
        // A third of the budget (three clouds in a scene) keeps 7 levels.
        let shared = CloudGenerator::with_offset_budget(
            CloudSpec { levels: 10, ..spec },
            OFFSET_CACHE_BUDGET / 3,
        );
        assert_eq!(
            shared.offsets.map(|o| o.len()),
            Some((5usize.pow(7) - 1) / 4)
        );
    }

    #[test]
    fn children_stay_inside_parent() {
        for evolution in [0.0, 0.3] {
            let g = CloudGenerator::new(CloudSpec {
                evolution,
                ..spec()
            });
            let mut count = 0;
            // Every sphere lies inside its parent, hence inside every ancestor.
            fn check(g: &CloudGenerator, s: &Sphere, count: &mut u64) {
                if s.level == 4 {
                    *count += 1;
                    return;
                }
                for c in g.children_with(s, 7.5, |v| v) {
                    let gap = (c.center - s.center).length() + c.radius;
                    assert!(gap <= s.radius * (1.0 + 1e-12), "{gap} > {}", s.radius);
                    assert_eq!(c.index, s.index * 5 + 1 + (c.index - 1) % 5);
                    check(g, &c, count);
                }
            }
            check(&g, &g.root(7.5), &mut count);
            assert_eq!(count, 625);
        }
    }

    proptest::proptest! {
        /// For every shape `cloud.*` allows (child scale in (0, 1), jitter
        /// up to 90°, any flattening, seed, turn rate and time), every
        /// sphere lies inside its parent: `Sphere::bound` is the radius,
        /// and both renderers prune whole subtrees by it, so a child
        /// poking out would vanish from both images alike (which no fast ≡
        /// classic test could see).
        #[test]
        fn children_stay_inside_parent_for_any_shape(
            child_scale in 0.001f64..0.999,
            jitter_deg in 0.0f64..=90.0,
            flatten in 0.0f64..=1.0,
            seed: u64,
            evolution in -2.0f64..2.0,
            t in 0.0f64..100.0,
        ) {
            let g = CloudGenerator::new(CloudSpec {
                child_scale,
                jitter_deg,
                flatten,
                seed,
                evolution,
                levels: 3,
                ..spec()
            });
            let mut stack = vec![g.root(t)];
            while let Some(s) = stack.pop() {
                if s.level == 3 {
                    continue;
                }
                for c in g.children_with(&s, t, |v| v) {
                    let gap = (c.center - s.center).length() + c.radius;
                    proptest::prop_assert!(
                        gap <= s.radius * (1.0 + 1e-12),
                        "child {} reaches {gap} from the centre of its parent of radius {}",
                        c.index,
                        s.radius
                    );
                    stack.push(c);
                }
            }
        }
    }

    /// The table spin is the angle `unit(h, 0) · 2π` to within 1e-15.
    #[test]
    fn spin_tables_give_the_angle() {
        for k in 0..100_000u64 {
            let h = hash(3, k, 11);
            let (s, c) = spin_sin_cos(h);
            let (s_ref, c_ref) = (unit(h, 0) * std::f64::consts::TAU).sin_cos();
            assert!(
                (s - s_ref).abs() < 1e-15 && (c - c_ref).abs() < 1e-15,
                "{h:x}"
            );
        }
        // The extremes of the 21 bits.
        for m in [0u64, 1, (1 << 21) - 1, 1 << 20, 1 << 14, 1 << 7] {
            let (s, c) = spin_sin_cos(m);
            let (s_ref, c_ref) = (unit(m, 0) * std::f64::consts::TAU).sin_cos();
            assert!(
                (s - s_ref).abs() < 1e-15 && (c - c_ref).abs() < 1e-15,
                "{m}"
            );
        }
    }

    /// A jitter tip's scale `k` (tan(jitter) inside the unit disc, pulled
    /// onto its rim outside) and its `1/|d + k·(p·e1 + q·e2)|` for `m2 =
    /// p² + q²`, by the closed form `|tip|² = 1 + k²·m2` and its operations
    /// in [`CloudGenerator::child_offsets`].
    fn tip_scales(tj: f64, m2: f64) -> (f64, f64) {
        if m2 > 1.0 {
            (tj * (1.0 / m2.sqrt()), 1.0 / (1.0 + tj * tj).sqrt())
        } else {
            (tj, 1.0 / (1.0 + tj * tj * m2).sqrt())
        }
    }

    /// The closed form of the tip's length is the one `normalize` finds
    /// (to a few ulp of f64), and the f32 offsets it gives are those of
    /// the tip normalised: tips of random bases, jitters and disc points,
    /// inside the disc and outside it.
    #[test]
    fn tip_scales_normalise_the_tip() {
        let mut next = crate::test_rng::unit_numbers(0x1234_5678);
        let mut f32_differ = 0;
        for i in 0..200_000 {
            let tj = (60.0 * next()).to_radians().tan();
            let (p, q) = (2.0 * next() - 1.0, 2.0 * next() - 1.0);
            // An orthonormal basis around a random direction.
            let d = DVec3::new(next() - 0.5, next() - 0.5, next() - 0.5).normalize();
            let e1 = d.any_orthonormal_vector();
            let e2 = d.cross(e1);
            let (k, rl) = tip_scales(tj, p * p + q * q);
            let tip = d + (e1 * p + e2 * q) * k;
            let (closed, normalised) = (tip * rl, tip.normalize());
            assert!(
                (closed - normalised).length() < 1e-15,
                "{i}: {closed} {normalised}"
            );
            let len = 100.0 * (1.0 + next());
            let (a, b) = ((closed * len).as_vec3(), (normalised * len).as_vec3());
            for (x, y) in a.to_array().into_iter().zip(b.to_array()) {
                let ulps = (x.to_bits() as i64 - y.to_bits() as i64).abs();
                assert!(ulps <= 1, "{i}: {a} {b}");
                f32_differ += (ulps != 0) as usize;
            }
        }
        // The f64 difference crosses an f32 rounding boundary rarely.
        assert!(f32_differ < 60, "{f32_differ} of 600000 f32 components");
    }

    /// The offsets child by child, as SPEC section 3 reads: the reference
    /// the lane form of [`CloudGenerator::child_offsets`] must match.
    fn plain_child_offsets(
        g: &CloudGenerator,
        parent: u64,
        parent_level: u32,
        r: f64,
        t: f64,
    ) -> [DVec3; 5] {
        let set_hash = hash(g.spec.seed, parent, 0x5E7);
        let (ss, sc) = spin_sin_cos(set_hash);
        let base_len = g.offset_scale * r;
        let level_rate = if g.spec.evolution != 0.0 && t != 0.0 {
            g.spec.evolution * t * g.spec.child_scale.powi(-(parent_level as i32))
        } else {
            0.0
        };
        // Base direction and two unit vectors perpendicular to it, per child:
        // up, then the azimuth spin + (j−1)·90° (quarter turns of (sin, cos)).
        let horizon = |sa: f64, ca: f64| {
            let d = DVec3::new(g.horizon_cos * sa, g.horizon_sin, g.horizon_cos * ca);
            let tangent = DVec3::new(ca, 0.0, -sa);
            (d, tangent, d.cross(tangent))
        };
        let bases = [
            (DVec3::Y, DVec3::new(sc, 0.0, -ss), DVec3::new(ss, 0.0, sc)),
            horizon(ss, sc),
            horizon(sc, -ss),
            horizon(-ss, -sc),
            horizon(-sc, ss),
        ];
        let mut out = [DVec3::ZERO; 5];
        for (j, (slot, &(dir, e1, e2))) in out.iter_mut().zip(&bases).enumerate() {
            let child = parent * BRANCHING + 1 + j as u64;
            let h = hash(g.spec.seed, child, 0xC41D);
            // A random point of the unit disc (points of the square outside it
            // are pulled onto its rim), scaled to tan(jitter).
            let p = 2.0 * unit(h, 0) - 1.0;
            let q = 2.0 * unit(h, 21) - 1.0;
            let m2 = p * p + q * q;
            // The tip's k and 1/|tip| by the closed form of `child_offsets`
            // (`tip_scales` checks it against `normalize`).
            let (k, rl) = tip_scales(g.tan_jitter, m2);
            let mut d = (dir + (e1 * p + e2 * q) * k) * rl;
            if d.y < 0.0 {
                d.y *= g.down_scale;
            }
            let rho = 0.7 + 0.3 * unit(h, 42);
            let mut off = d * (base_len * rho);
            if level_rate != 0.0 {
                let f = 2.0 * unit(hash(g.spec.seed, child, 0xE70), 0) - 1.0;
                let (s, c) = (level_rate * f).sin_cos();
                off = DVec3::new(off.x * c + off.z * s, off.y, off.z * c - off.x * s);
            }
            // Rounded to f32 (0.06 mm in a kilometre; SPEC section 3 is
            // silent on precision), so that a static tree's offsets keep in
            // half the memory and read back exactly as generated.
            *slot = off.as_vec3().as_dvec3();
        }
        out
    }

    /// The lane form gives the plain form's offsets bit for bit: static and
    /// evolving clouds, several levels, radii and seeds, and sets with no
    /// spin (exact zeros in the bases).
    #[test]
    fn child_offsets_match_the_plain_formula() {
        for (seed, evolution, t) in [(1, 0.0, 0.0), (7, 0.3, 12.5), (3, -0.05, 1.0)] {
            let g = CloudGenerator::with_offset_budget(
                CloudSpec {
                    seed,
                    evolution,
                    ..spec()
                },
                0,
            );
            // Parents whose set is not spun (angle 0: sin 0, cos 1, and
            // signed zeros in the bases), found by their hash.
            let unspun: Vec<u64> = (0..40_000_000u64)
                .filter(|&p| hash(seed, p, 0x5E7) & ((1 << SPIN_BITS) - 1) == 0)
                .take(3)
                .collect();
            assert!(!unspun.is_empty(), "seed {seed}");
            for parent in (0..20_000u64)
                .chain([5u64.pow(9), 5u64.pow(12) + 3])
                .chain(unspun)
            {
                let level = (parent as f64).log(5.0) as u32;
                let r = 100.0 * 0.58f64.powi(level as i32);
                let (lanes, plain) = (
                    g.child_offsets(parent, level, r, t),
                    plain_child_offsets(&g, parent, level, r, t),
                );
                for (a, b) in lanes.iter().zip(&plain) {
                    assert_eq!(
                        a.to_array().map(f64::to_bits),
                        b.to_array().map(f64::to_bits),
                        "seed {seed}, parent {parent}"
                    );
                }
            }
        }
    }

    #[test]
    fn deterministic_and_seed_dependent() {
        let a = CloudGenerator::new(spec()).child_offsets(17, 2, 10.0, 0.0);
        let b = CloudGenerator::new(spec()).child_offsets(17, 2, 10.0, 0.0);
        let c =
            CloudGenerator::new(CloudSpec { seed: 2, ..spec() }).child_offsets(17, 2, 10.0, 0.0);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn directions_respect_jitter_and_flatten() {
        let g = CloudGenerator::new(CloudSpec {
            flatten: 0.0,
            ..spec()
        });
        for parent in 0..500u64 {
            let offs = g.child_offsets(parent, 1, 100.0, 0.0);
            // The up child stays within the jitter cone about the vertical
            // (to the f32 rounding of offsets, a relative 6e-8).
            let up = offs[0].normalize();
            assert!(up.y >= 30f64.to_radians().cos() - 1e-6);
            for o in offs {
                let len = o.length();
                assert!((0.7 * 42.0 - 1e-5..=42.0 + 1e-5).contains(&len), "{len}");
            }
        }
    }

    #[test]
    fn level_of_detail_density() {
        let s = CloudSpec {
            levels: 8,
            ..spec()
        };
        assert_eq!(s.sigma_at_level(8), s.sigma());
        let fill = 5.0 * 0.58f64.powi(3);
        assert!((s.sigma_at_level(6) - s.sigma() * fill * fill).abs() < 1e-15);
        assert!((s.sigma() - 3.912023005428146 / 100.0).abs() < 1e-12);
    }

    #[test]
    fn wind_moves_the_whole_cloud() {
        let g = CloudGenerator::new(CloudSpec {
            wind: DVec3::new(5.0, 0.0, -2.0),
            ..spec()
        });
        let mut at0 = Vec::new();
        g.for_each_at_level(2, 0.0, |s| at0.push(s.center));
        let mut at10 = Vec::new();
        g.for_each_at_level(2, 10.0, |s| at10.push(s.center));
        assert_eq!(at0.len(), 25);
        for (a, b) in at0.iter().zip(&at10) {
            assert!((*b - *a - DVec3::new(50.0, 0.0, -20.0)).length() < 1e-9);
        }
    }
}
