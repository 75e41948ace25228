//! Occlusion culling (SPEC section 5, fast algorithm): whether a
//! subtree's rectangle still holds a pixel, or a ray, that it can change,
//! and the widened bounds that keep the tests conservative.

use super::*;

impl Band<'_> {
    /// The band rectangle (band columns, rows) of a subtree of bound `s`,
    /// entry bound `key` and screen rectangle `rect` with an open pixel in
    /// it, from its first column with one; `None` when it is off the band
    /// or every pixel it can reach is saturated in front of it (culled). A
    /// node (`leaf` false) one run tall is culled by each ray's own entry
    /// ([`Self::covers_open_ray`]), anything else by `key`
    /// ([`covers_open_pixel`]).
    #[inline(always)]
    pub(super) fn open_in_rect<L: RunTests>(
        &self,
        px: &mut BandPixels<L>,
        stats: &mut RenderStats,
        s: &Sphere,
        key: f64,
        ((lo, hi), rows): ScreenRect,
        leaf: bool,
    ) -> Option<((usize, usize), (u32, u32))> {
        let last = self.first + self.slices.len() as u32 - 1;
        let (lo, hi) = (lo.max(self.first), hi.min(last));
        if lo > hi {
            return None;
        }
        let cols = ((lo - self.first) as usize, (hi - self.first) as usize);
        if !px.occlusion {
            return Some((cols, rows));
        }
        let open = if rows.1 - rows.0 < ROW_LANES as u32 && !leaf {
            self.covers_open_ray(px, cols, rows.0 as usize, rows.1 - rows.0, s, key)
        } else {
            covers_open_pixel(px, cols, rows, key)
        };
        let Some(cols) = open else {
            stats.subtrees_culled += 1;
            return None;
        };
        Some((cols, rows))
    }

    /// The columns from the first of a subtree's bounding rectangle (band
    /// columns `cl0..=cl1` and one run of rows from row `j`, `extra` rows
    /// below it, fewer than [`ROW_LANES`]) with a ray that can still change
    /// its pixel, to `cl1` (as [`covers_open_pixel`]); `None` when no ray
    /// can. A ray can when it meets the subtree's bound `s` and enters it
    /// no farther than the pixel's saturation depth, beyond which nothing
    /// inside can matter.
    /// Per column: the run by `key` alone first (one compare, as
    /// [`covers_open_pixel`]), then its open rows by their ray's own entry
    /// ([`lanes::entry_open_rows`]) in the column's slice of the bound.
    ///
    /// `key` is the entry of the ray through the centre; rays off it
    /// enter later, and those through the rectangle's corners meet
    /// nothing. Table1 level 10: of the level-9 nodes `key` lets through,
    /// 18% are culled so, and with them their children's offsets and
    /// slice tests (−6% instructions and wall time). Only for nodes one
    /// run tall (level 9's there, whose leaves are rendered in a group at
    /// once): for taller nodes, and for leaves, it cost more than it
    /// saved (level 6, 8 and 1920×1080 +5–6% instructions; BENCHMARKS.md
    /// "Session 8").
    ///
    /// The bound is widened for rounding ([`ray_cull_radius`]), so the
    /// test passes wherever a leaf below could store a hit, and the image
    /// is the same.
    #[inline(always)]
    fn covers_open_ray<L: RunTests>(
        &self,
        px: &mut BandPixels<L>,
        (cl0, cl1): (usize, usize),
        j: usize,
        extra: u32,
        s: &Sphere,
        key: f64,
    ) -> Option<(usize, usize)> {
        let proj = &self.frame.scene.projection;
        let c = s.center;
        let r = ray_cull_radius(s);
        let in_rect = (1u32 << (extra + 1)) - 1;
        for (cl, slice) in (cl0..).zip(&self.slices[cl0..cl1 + 1]) {
            let run = px.saturation_run(cl, j);
            let open = in_rect & px.tests.open_rows(key, run);
            if open == 0 {
                continue;
            }
            // The bound in this column's slice (seed step 4).
            let d = slice.signed_distance(c);
            if d.abs() >= r {
                continue;
            }
            let ball = (slice.forward_coordinate(c), c.y, d * d, r * r);
            let (cos_g, sin_g) = proj.run_lanes(self.first + cl as u32, j);
            if open & px.tests.entry_open_rows(ball, run, cos_g, sin_g) != 0 {
                return Some((cl, cl1));
            }
        }
        None
    }
}

/// The radius [`Band::covers_open_ray`] tests a subtree's rays against:
/// its bound `R` widened to `R' = R (1 + 10⁻⁶) + 10⁻¹¹ |c|`.
///
/// A hit stored by a leaf inside the bound enters no nearer than its ray's
/// entry `t(R)` into the bound, and `t(R') ≤ t(R) − (R' − R)` (as
/// `√(R'² − h²) − √(R² − h²) ≥ R' − R`). `R' − R` exceeds the rounding of
/// either computed entry (a few ulp of `|c|`; near grazing, the square
/// root's `ε|c| / √(2·10⁻⁶)`) by orders of magnitude, and a ray meeting
/// the leaf passes within `R` of the centre, inside `R'` with the same
/// room. Tested by `ray_cull_passes_every_hit_of_a_leaf_inside`.
#[inline(always)]
fn ray_cull_radius(s: &Sphere) -> f64 {
    widened_radius(s.bound(), s.center.length())
}

/// A radius `r` of a sphere at `distance` from the eye widened for the
/// rounding of the entries tested against it, `r (1 + 10⁻⁶) + 10⁻¹¹ ·
/// distance`: the widening of [`ray_cull_radius`] and
/// [`column_entry_bound`], whose arguments it serves.
#[inline(always)]
pub(super) fn widened_radius(r: f64, distance: f64) -> f64 {
    r * (1.0 + 1e-6) + 1e-11 * distance
}

/// A lower bound of the entry of every ray of one column's slice into the
/// sphere `geo` (its slice fields set), `widened_r2` the square of its
/// [`widened_radius`].
///
/// The slice is a plane through the eye; the sphere meets it in the disc
/// of centre `(a, b)` and radius `ρ = √(r² − d²)`, and a ray of the
/// plane enters the sphere where it enters the disc, no nearer than the
/// disc's nearest point, at `√(a² + b²) − ρ`. From a sphere's middle
/// columns that is its own bound `|c| − r`; towards its edges it falls
/// back to `√(|c|² − r²)`, the grazing rays' entry, so that runs there
/// which the sphere's bound left open close (table1: level 6 300 k → 283
/// k hits computed a frame, 1920×1080 2.68 M → 2.56 M; measured frame by
/// frame, level 6 0.985–0.99, 1920×1080 0.987). With `r` widened to `r'`,
/// `ρ' − ρ ≥ r' − r` (as in `ray_cull_radius`), which exceeds the
/// rounding of a computed entry (a few ulp of `|c|`, and near grazing
/// `√ε · r` from `√(r² − h²)`, `h²` being `d² + e²` summed without
/// cancellation) and of this bound by orders of magnitude: every stored
/// hit passes (`column_bound_passes_every_hit_of_its_slice`), and the
/// image is unchanged.
#[inline(always)]
pub(super) fn column_entry_bound(geo: &SliceSphere, widened_r2: f64) -> f64 {
    (geo.a * geo.a + geo.b * geo.b).sqrt() - (widened_r2 - geo.d2).sqrt()
}

/// The columns of the bounding rectangle (band columns `cl0..=cl1`, rows
/// `j0..=j1`) of a subtree whose entry bound is `key` from the first with
/// a pixel that can still change (its saturation depth is not in front of
/// `key`) to `cl1`; `None` when there is no such pixel. Column by column
/// from `cl0`, stopping at the first open one: the closed columns before
/// it can take no hit from the subtree, so its renderer starts there
/// (table1, against the whole rectangle: level 6 0.975, 1920×1080 0.988,
/// level 10 with level of detail 0.979, level 8 even, `bench
/// --trial-pairs`, session 15, with the same for
/// [`Band::covers_open_ray`]; interleaved against session 14's binary,
/// level 6 0.97–0.98, 1920×1080 0.97, level 8 even). The closed columns
/// after the last open one are left to the renderer's own run tests:
/// found by a second scan from `cl1` back, level 8 read 1.05, 1920×1080
/// 1.02 and level 6 1.01. The loops stay written out: the scan as a
/// `find` over a per-column function read level 8 1.06–1.07 and
/// 1920×1080 1.05 (interleaved). The pair carries `cl1` back although the
/// caller has it: returning the first column alone read level 6 1.04–1.05
/// (interleaved, two readings; level 10 even), a matter of code layout.
///
/// Per column, aligned blocks of [`ROW_LANES`] rows: a block whose bound
/// is in front of `key` is closed by one compare, made for
/// [`BLOCK_CHUNK`] blocks at once (a level 6 rectangle spans three or
/// four), so that a closed column costs one run of compares and one
/// branch (table1, against a compare and a branch a block: level 6 0.993
/// / 0.996 on one and two threads, 1920×1080 0.990, level 10 0.996,
/// `bench --trial-pairs`, 200 pairs, session 17); otherwise its bound is
/// refreshed from its rows (one run of compares) and, if still open, its
/// rows in the rectangle are looked at. A 2-D bound over 8 columns × 8
/// rows, checked before the columns, lost (level 6 1.01–1.03: the scans'
/// time is in open regions, where such a bound is open too).
#[inline(always)]
pub(super) fn covers_open_pixel<L: RunTests>(
    px: &mut BandPixels<L>,
    (cl0, cl1): (usize, usize),
    rows: (u32, u32),
    key: f64,
) -> Option<(usize, usize)> {
    let (j0, j1) = (rows.0 as usize, rows.1 as usize);
    // A rectangle at most one run tall: that run of each column, in one
    // compare each (the block bounds would take two blocks a column as
    // often as not).
    if j1 - j0 < ROW_LANES {
        let in_rect = (1u32 << (j1 - j0 + 1)) - 1;
        for cl in cl0..cl1 + 1 {
            if px.tests.open_rows(key, px.saturation_run(cl, j0)) & in_rect != 0 {
                return Some((cl, cl1));
            }
        }
        return None;
    }
    let (b0, b1) = (j0 / ROW_LANES, j1 / ROW_LANES);
    for cl in cl0..cl1 + 1 {
        let col = cl * px.blocks;
        let mut chunk = b0;
        while chunk <= b1 {
            // The chunk's blocks in the rectangle whose bound is not in
            // front of `key`, in one run of compares.
            let bounds: &[f64; BLOCK_CHUNK] = px.block_max[col + chunk..col + chunk + BLOCK_CHUNK]
                .try_into()
                .unwrap();
            let mut maybe = 0u32;
            for (k, bound) in bounds.iter().enumerate() {
                maybe |= ((key <= *bound) as u32) << k;
            }
            maybe &= (1u32 << (b1 - chunk + 1).min(BLOCK_CHUNK)) - 1;
            while maybe != 0 {
                let b = chunk + maybe.trailing_zeros() as usize;
                maybe &= maybe - 1;
                let at = cl * px.stride + b * ROW_LANES;
                let run: &[f64; ROW_LANES] = px.saturation[at..at + ROW_LANES].try_into().unwrap();
                let m = px.tests.run_max(run);
                px.block_max[col + b] = m;
                if key > m {
                    continue;
                }
                // The block's rows inside the rectangle.
                let row0 = b * ROW_LANES;
                let lo = j0.saturating_sub(row0);
                let hi = (j1 - row0).min(ROW_LANES - 1);
                let in_rect = (u32::MAX >> (31 - hi)) & !((1u32 << lo) - 1);
                if px.tests.open_rows(key, run) & in_rect != 0 {
                    return Some((cl, cl1));
                }
            }
            chunk += BLOCK_CHUNK;
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cull scan of a rectangle ([`covers_open_pixel`]) finds the
    /// first column with a pixel in the rectangle that `key` does not
    /// close (brute force over its pixels), from block bounds that are
    /// stale but upper bounds, as the renderer keeps them; and leaves
    /// every bound an upper bound of its block. Rectangles from one row to
    /// the whole column, so that one run, one chunk of [`BLOCK_CHUNK`]
    /// blocks and several chunks are all scanned, the last ones against
    /// the bounds' spare slots after the last column.
    #[test]
    fn cull_scan_finds_the_first_open_column() {
        let (columns, h) = (7usize, 75usize);
        let mut next = crate::test_rng::unit_numbers(0xC0FFEE);
        let mut scratch = BandScratch::default();
        let layout = scratch.start_band(columns, h);
        let mut batch = vec![PendingHit::default(); BATCH];
        let mut px = BandPixels::over(&mut scratch, layout, &mut batch, 0.2);
        // Block `b` of column `cl`: its rows' saturation depths.
        let stride = layout.stride;
        fn block_rows(saturation: &[f64], stride: usize, cl: usize, b: usize) -> &[f64] {
            &saturation[cl * stride + b * ROW_LANES..][..ROW_LANES]
        }
        let mut chunked = 0;
        for round in 0..3000 {
            // Saturation depths: open pixels (+∞) and depths in 0..10,
            // mostly closed at the keys below in the later rounds.
            if round % 50 == 0 {
                let open_share = [0.3, 0.05, 0.01][round / 50 % 3];
                for cl in 0..columns {
                    for j in 0..h {
                        px.saturation[cl * layout.stride + j] = if next() < open_share {
                            f64::INFINITY
                        } else {
                            10.0 * next()
                        };
                    }
                }
                // Bounds: the block's maximum, or a stale one above it.
                for cl in 0..columns {
                    for b in 0..layout.blocks {
                        let max = block_rows(px.saturation, stride, cl, b)
                            .iter()
                            .fold(f64::NEG_INFINITY, |m, &x| m.max(x));
                        px.block_max[cl * layout.blocks + b] = match (next() * 3.0) as u32 {
                            0 => max,
                            1 => max + next(),
                            _ => f64::INFINITY,
                        };
                    }
                }
            }
            let cl0 = (next() * columns as f64) as usize;
            let cl1 = cl0 + (next() * (columns - cl0) as f64) as usize;
            let j0 = (next() * h as f64) as usize;
            let tall = [1, 8, 30, h][(next() * 4.0) as usize];
            let j1 = (j0 + (next() * tall as f64) as usize).min(h - 1);
            let key = 12.0 * next();
            let expected = (cl0..cl1 + 1)
                .find(|&cl| (j0..j1 + 1).any(|j| key <= px.saturation[cl * layout.stride + j]))
                .map(|cl| (cl, cl1));
            let got = covers_open_pixel(&mut px, (cl0, cl1), (j0 as u32, j1 as u32), key);
            assert_eq!(
                got, expected,
                "round {round}: {cl0}..={cl1} x {j0}..={j1}, key {key}"
            );
            chunked += (j1 / ROW_LANES - j0 / ROW_LANES >= BLOCK_CHUNK) as u32;
            for cl in 0..columns {
                for b in 0..layout.blocks {
                    assert!(
                        block_rows(px.saturation, stride, cl, b)
                            .iter()
                            .all(|&x| x <= px.block_max[cl * layout.blocks + b]),
                        "round {round}: block {b} of column {cl} under its rows"
                    );
                }
            }
        }
        assert!(chunked > 100, "only {chunked} scans took several chunks");
    }

    /// The hit arithmetic's inputs for the sphere of centre `c` and radius
    /// `r` in a slice where its coordinates are `(a, b, d²)` (no sun).
    fn slice_sphere((a, b, d2): (f64, f64, f64), c: glam::DVec3, r: f64) -> lanes::SliceSphere {
        lanes::SliceSphere {
            a,
            b,
            d2,
            q: c.length_squared() - r * r,
            r,
            r2: r * r,
            inv_r: 1.0 / r,
            sigma: 0.01,
            sun_a: 0.0,
            sun_y: 1.0,
            c_sun: 0.0,
        }
    }

    /// The per-ray cull's rounding argument ([`ray_cull_radius`]), tested
    /// where it is tightest: leaves inside a bound, touching it from
    /// inside, met by rays through their rims, the saturation depth at the
    /// leaf's own computed entry (a hit there is stored). The cull must
    /// pass every such ray, and must close rays whose saturation depth is
    /// in front of the bound (so the test can fail both ways).
    #[test]
    fn ray_cull_passes_every_hit_of_a_leaf_inside() {
        use glam::DVec3;
        let mut unit = crate::test_rng::unit_numbers(0x9E37_79B9_7F4A_7C15);
        let (mut hits, mut closed) = (0, 0);
        for t in 0..200_000 {
            // A bound far or near, large or tiny.
            let dist = 10f64.powf(1.0 + 4.0 * unit());
            let big_r = dist * 10f64.powf(-5.0 + 4.0 * unit());
            let c = DVec3::new(unit() - 0.5, unit() - 0.5, 1.0).normalize() * dist;
            let parent = Sphere {
                index: 0,
                level: 9,
                center: c,
                radius: big_r,
            };
            // A leaf touching it from inside (or nearly), in a random
            // direction `u`, or (every other case) where the bound's rim
            // as seen from the eye is (`u·c = −R`): there a ray grazes
            // both, and their entries agree but for rounding.
            let r = big_r * (0.2 + 0.6 * unit());
            let side = c
                .cross(DVec3::new(unit() - 0.5, unit() - 0.5, 0.0))
                .normalize();
            let u = if t % 2 == 0 {
                let k = big_r / dist;
                -c.normalize() * k + side * (1.0 - k * k).sqrt()
            } else {
                DVec3::new(unit() - 0.5, unit() - 0.5, unit() - 0.5).normalize()
            };
            let leaf = c + u * (big_r - r) * if t % 4 == 3 { unit() } else { 1.0 };
            // A ray through the leaf's rim, within 10⁻⁹ of it either side:
            // at the touching point, or elsewhere on it.
            let rim = if t % 2 == 0 {
                leaf + u * r * (1.0 + 2e-9 * (unit() - 0.5))
            } else {
                let v = u.cross(DVec3::new(0.3, 0.9, 0.1)).normalize();
                leaf + v * r * (1.0 + 2e-6 * (unit() - 0.5))
            };
            let w = rim.normalize();
            // Its slice (β) and slope (γ), as the camera's tables give them.
            let beta = w.x.atan2(w.z);
            let (sb, cb) = beta.sin_cos();
            let (cg, sg) = (w.x * sb + w.z * cb, w.y);
            let slice = |p: DVec3| (p.z * cb + p.x * sb, p.y, (p.x * cb - p.z * sb).powi(2));
            let (a, b, d2) = slice(leaf);
            let leaf_slice = slice_sphere((a, b, d2), leaf, r);
            let (a, b, d2) = slice(c);
            let rc = ray_cull_radius(&parent);
            let ball = (a, b, d2, rc * rc);
            let (cos_g, sin_g) = ([cg; ROW_LANES], [sg; ROW_LANES]);
            if let Some((entry, _, _)) = lanes::hit_row(&leaf_slice, cg, sg) {
                hits += 1;
                let open = lanes::entry_open_rows(ball, &[entry; ROW_LANES], &cos_g, &sin_g);
                assert_eq!(open, 0xFF, "case {t}: a stored hit culled");
                // Saturated a tenth of the bound in front of the ray's
                // entry into it: closed.
                let p = a * cg + b * sg;
                let e = a * sg - b * cg;
                let t_in = p - (big_r * big_r - d2 - e * e).max(0.0).sqrt();
                let sat = [t_in - 0.1 * big_r; ROW_LANES];
                let open = lanes::entry_open_rows(ball, &sat, &cos_g, &sin_g);
                assert_eq!(open, 0, "case {t}: a saturated ray left open");
                closed += 1;
            }
        }
        assert!(hits > 50_000 && closed == hits, "{hits} rim hits");
    }

    /// `column_entry_bound` is at most the entry of every hit its column's
    /// rays compute: spheres near and far, large and tiny (and around the
    /// eye), columns anywhere across them (down to 10⁻¹² of the radius
    /// from the edge), rays anywhere across the slice's disc (down to
    /// 10⁻¹² of its angular radius from grazing, and just outside). And
    /// it is worth having: towards a sphere's edge it is well past the
    /// sphere's own bound.
    #[test]
    fn column_bound_passes_every_hit_of_its_slice() {
        use glam::DVec3;
        let mut unit = crate::test_rng::unit_numbers(0x2545_F491_4F6C_DD1D);
        let (mut hits, mut later) = (0, 0);
        for t in 0..200_000 {
            let dist = 10f64.powf(1.0 + 4.0 * unit());
            // Every eighth sphere holds the eye.
            let r = if t % 8 == 7 {
                dist * (1.0 + unit())
            } else {
                dist * 10f64.powf(-5.0 + 4.7 * unit())
            };
            let c = DVec3::new(unit() - 0.5, unit() - 0.5, 1.0).normalize() * dist;
            // Near the sphere's edge one time in two.
            let edge = |u: f64, v: f64| {
                let f = if t % 2 == 0 {
                    1.0 - 10f64.powf(-12.0 * u)
                } else {
                    u
                };
                if v < 0.5 {
                    f
                } else {
                    -f
                }
            };
            // The slice at signed distance d = f r from the centre (the
            // eye's planes through the up axis: d = |c_h| sin(φ − β)).
            let ch = c.x.hypot(c.z);
            let d = (edge(unit(), unit()) * r).clamp(-ch, ch);
            let beta = c.x.atan2(c.z) - (d / ch).asin();
            let (sb, cb) = beta.sin_cos();
            let slice = ColumnSlice {
                cos_beta: cb,
                sin_beta: sb,
            };
            let d = slice.signed_distance(c);
            if d.abs() >= r {
                continue;
            }
            let geo = slice_sphere((slice.forward_coordinate(c), c.y, d * d), c, r);
            let widened = widened_radius(r, c.length());
            let bound = column_entry_bound(&geo, widened * widened);
            if bound > (dist - r) * (1.0 + 1e-3) {
                later += 1;
            }
            // Rays across the disc, as seen from the eye (all of them
            // when the eye is inside it), near grazing one time in two.
            let (big_d, rho) = (geo.a.hypot(geo.b), (geo.r2 - geo.d2).sqrt());
            let half = if big_d > rho {
                (rho / big_d).asin()
            } else {
                std::f64::consts::PI
            };
            for _ in 0..4 {
                let g = edge(unit(), unit()) * (1.0 + 1e-9 * (unit() - 0.5));
                let gamma = geo.b.atan2(geo.a) + half * g;
                let (sg, cg) = gamma.sin_cos();
                if let Some((entry, _, _)) = lanes::hit_row(&geo, cg, sg) {
                    hits += 1;
                    assert!(
                        entry >= bound,
                        "case {t}: entry {entry} in front of the column bound {bound}"
                    );
                }
            }
        }
        assert!(
            hits > 200_000 && later > 20_000,
            "{hits} hits, {later} bounds later"
        );
    }
}
