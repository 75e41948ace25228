//! Rendering a leaf (seed steps 4–7): its columns' slice coordinates,
//! candidate rows, hit arithmetic and stores, alone or in a group.

use super::*;

/// Spheres taller than this many rows get exact per-column row ranges
/// (seed step 4). Below, the bounding rows in runs of [`ROW_LANES`] with
/// the lane test are cheaper than the exact range's square root and
/// divisions (table1, 1 thread: from 12 to 64 rows, level 6 28 -> 22 ms,
/// level 8 unchanged; exact rows everywhere made level 8 78 ms against 61).
/// The exact rows stay for large spheres, where a rectangle wastes up to
/// 1 − π/4 of its runs.
const EXACT_ROWS_ABOVE: u32 = 64;

/// Runs of a taller leaf's column whose candidate rows are gathered into
/// one mask ([`LeafLanes::batch_candidates`]): 64 rows, a `u64`. The unit
/// tests' build takes one run, so that chunks end mid-column and the
/// batch of 16 is stored between them.
const CHUNK_RUNS: usize = if cfg!(test) { 1 } else { 8 };

/// What rendering a leaf in a band needs besides its pixels: the frame,
/// the band's slices (its first column `first`), the sun in camera space,
/// and the leaf's cloud.
#[derive(Clone, Copy)]
pub(super) struct Band<'a> {
    pub(super) frame: &'a FrameSetup<'a>,
    pub(super) slices: &'a [ColumnSlice],
    pub(super) first: u32,
    pub(super) sun: glam::DVec3,
    pub(super) cloud: usize,
}

impl Band<'_> {
    /// The sphere leaf `s` of the band's cloud is rendered as (itself or
    /// its level-of-detail stand-in, [`FrameSetup::leaf_sphere`]): its
    /// column-independent hit inputs and its centre.
    ///
    /// `key` is `s`'s entry bound, which the caller has; `inv_r` holds a
    /// radius and its reciprocal, reused when the rendered sphere has that
    /// radius (a group's leaves share theirs) and replaced otherwise.
    #[inline(always)]
    fn leaf(
        &self,
        s: &Sphere,
        key: f64,
        occlusion: bool,
        inv_r: &mut (f64, f64),
    ) -> (LeafLanes, glam::DVec3) {
        let rendered = self.frame.leaf_sphere(self.cloud, s);
        // A level-of-detail stand-in is smaller: its own, later bound.
        let key = match (occlusion, rendered.radius == s.radius) {
            (false, _) => f64::NEG_INFINITY,
            (true, true) => key,
            (true, false) => entry_bound(&rendered),
        };
        if inv_r.0 != rendered.radius {
            *inv_r = (rendered.radius, 1.0 / rendered.radius);
        }
        (
            LeafLanes::new(self.frame, self.cloud, &rendered, self.sun, key, inv_r.1),
            rendered.center,
        )
    }
}

/// Sorts a node's leaf children nearest first (entry bound, then index):
/// an insertion sort, as there are at most five.
#[inline]
pub(super) fn sort_leaves(leaves: &mut [(f64, Sphere)]) {
    for n in 1..leaves.len() {
        let item = leaves[n];
        let mut at = n;
        while at > 0 && {
            let prev = &leaves[at - 1];
            (item.0 < prev.0) | ((item.0 == prev.0) & (item.1.index < prev.1.index))
        } {
            leaves[at] = leaves[at - 1];
            at -= 1;
        }
        leaves[at] = item;
    }
}

/// Seed steps 4–6 for one rendered sphere over the band columns `cl0..=cl1`
/// of its range; `rect_rows` are its bounding rows.
#[inline(always)]
pub(super) fn render_leaf<L: RunTests>(
    band: &Band,
    px: &mut BandPixels<L>,
    (cl0, cl1): (usize, usize),
    rect_rows: (u32, u32),
    (key, s): (f64, &Sphere),
    stats: &mut RenderStats,
) {
    let Band {
        frame,
        slices,
        first,
        sun,
        ..
    } = *band;
    let proj = &frame.scene.projection;
    let (mut leaf, c) = band.leaf(s, key, px.occlusion, &mut (0.0, 0.0));
    // A sphere a few rows tall takes its bounding rows in every column (the
    // chord test rejects the corners, a lane each); a taller one gets the
    // exact rows of its circle in each slice (seed step 4).
    let exact_rows = rect_rows.1 - rect_rows.0 > EXACT_ROWS_ABOVE;
    let one_run = rect_rows.1 - rect_rows.0 < ROW_LANES as u32;
    // A taller sphere's columns are culled by their own slice's entry
    // bound (`column_entry_bound`), with the radius widened as for a
    // ray's cull (`widened_radius`); none without occlusion.
    let widened_r2 = if px.occlusion && !one_run {
        let r = widened_radius(leaf.geo.r, c.length());
        r * r
    } else {
        f64::NAN
    };
    for (cl, slice) in (cl0..).zip(&slices[cl0..cl1 + 1]) {
        stats.spheres_tested += 1;
        if one_run {
            // One run of rows (level 8's leaves): occlusion first, so that
            // a closed column costs one run test and none of the column's
            // slice arithmetic (31% of level 8's runs are closed). The
            // same masks as below, in another order: nothing before the
            // test changes this column's saturation depths.
            let j = rect_rows.0 as usize;
            let wanted = (1u32 << (rect_rows.1 - rect_rows.0 + 1)) - 1;
            let open = wanted & px.tests.open_rows(leaf.key, px.saturation_run(cl, j));
            if open == 0 {
                continue;
            }
            if !leaf.set_slice(slice, c, slice_sun(slice, sun)) {
                continue;
            }
            let column = proj.column_lanes(first + cl as u32);
            leaf.render_open_run::<_, true>(px, cl, j, open, column, stats);
            continue;
        }
        if !leaf.set_slice(slice, c, slice_sun(slice, sun)) {
            continue;
        }
        let i = first + cl as u32;
        let (j0, j1) = if exact_rows {
            let g = &leaf.geo;
            match proj.rows_for_circle(i, g.a, g.b, (g.r2 - g.d2).sqrt()) {
                Some(rows) => rows,
                None => continue,
            }
        } else {
            rect_rows
        };
        let column = proj.column_lanes(i);
        let (j0, j1) = (j0 as usize, j1 as usize);
        // The runs tested by this column's entry bound when it is the
        // later one (NaN, without occlusion, leaves the sphere's).
        let key = leaf.key.max(column_entry_bound(&leaf.geo, widened_r2));
        let g = &leaf.geo;
        // The column's candidate rows (open, and passing the discriminant
        // test of `LeafLanes::render_open_run`) gathered a chunk of
        // `CHUNK_RUNS` runs at a time into one mask, then their hits: no
        // branch per run on whether it is open, and a quad may take rows
        // of two runs (table1, against run by run: level 6 0.972,
        // 1920×1080 0.983, level 10 with level of detail 0.975, `bench
        // --trial-pairs`, session 14).
        let mut chunk = j0;
        while chunk <= j1 {
            let last = j1.min(chunk + CHUNK_RUNS * ROW_LANES - 1);
            let mut candidates = 0u64;
            let mut j = chunk;
            while j <= last {
                let wanted = (1u32 << (last - j + 1).min(ROW_LANES)) - 1;
                let open = wanted & px.tests.open_rows(key, px.saturation_run(cl, j));
                let (cos_g, sin_g) = lane_run(column, j);
                let near = px.tests.near_rows(g.a, g.b, g.d2, g.r2, cos_g, sin_g);
                candidates |= ((open & near) as u64) << (j - chunk);
                j += ROW_LANES;
            }
            leaf.batch_candidates(px, cl, chunk, candidates, column, stats);
            chunk += CHUNK_RUNS * ROW_LANES;
        }
    }
    leaf.store_batch(px, stats);
}

/// Leaf children of one node whose band rectangle (`cl0..=cl1`, `rows`)
/// is at most one run of [`ROW_LANES`] rows tall, in child order: seed
/// steps 4–6 column by column for all of them, each column's run of ray
/// directions loaded once.
#[inline(always)]
pub(super) fn render_leaf_group<L: RunTests>(
    band: &Band,
    px: &mut BandPixels<L>,
    (cl0, cl1): (usize, usize),
    rows: (u32, u32),
    leaves: &[(f64, Sphere)],
    stats: &mut RenderStats,
) {
    let (proj, sun) = (&band.frame.scene.projection, band.sun);
    let mut group = [(LeafLanes::default(), glam::DVec3::ZERO); 5];
    // The leaves share their radius: one division for the group.
    let mut inv_r = (0.0, 0.0);
    for (slot, (key, leaf)) in group.iter_mut().zip(leaves) {
        *slot = band.leaf(leaf, *key, px.occlusion, &mut inv_r);
    }
    let group = &mut group[..leaves.len()];
    let j = rows.0 as usize;
    let wanted = (1u32 << (rows.1 - rows.0 + 1)) - 1;
    // The slice test (seed eqs. 1–3, `LeafLanes::set_slice`'s) of every
    // leaf at once, in lanes (eight, the spare ones off every slice: a
    // radius of −1), and then only the leaves that meet the column's slice
    // are visited: the same distances and the same leaves, without a
    // branch per leaf whose outcome the predictor cannot know (table1
    // level 10 0.986, `bench --trial-pairs`; interleaved, level 10
    // 0.97–0.99 and LOD 0.98–1.03; session 14). The test is `|d| < r`:
    // written `!(|d| ≥ r)`, as `set_slice` has it, level 10 read 0.997. A
    // NaN distance therefore meets no slice here where `set_slice` lets it
    // through, but a NaN centre gives no hit either way.
    let mut cx = [0.0f64; 8];
    let mut cz = [0.0f64; 8];
    let mut radius = [-1.0f64; 8];
    for (l, (leaf, c)) in group.iter().enumerate() {
        (cx[l], cz[l], radius[l]) = (c.x, c.z, leaf.geo.r);
    }
    for (cl, slice) in (cl0..).zip(&band.slices[cl0..cl1 + 1]) {
        let column = proj.column_lanes(band.first + cl as u32);
        let sun_a = slice_sun(slice, sun);
        let mut d = [0.0f64; 8];
        let mut meets = 0u32;
        for l in 0..8 {
            d[l] = cx[l] * slice.cos_beta - cz[l] * slice.sin_beta;
            meets |= ((d[l].abs() < radius[l]) as u32) << l;
        }
        stats.spheres_tested += group.len() as u64;
        while meets != 0 {
            let l = meets.trailing_zeros() as usize;
            meets &= meets - 1;
            let (leaf, c) = &mut group[l];
            leaf.enter_slice(slice, *c, d[l], sun_a);
            // Stored at once: the group's leaves may meet one pixel, and
            // each tests what those before it stored.
            leaf.render_run(px, cl, j, wanted, column, stats);
        }
    }
}

/// The sun term of a column's slice, `sinβ sx + cosβ sz` for the sun `sun`
/// in camera space: with it, `w·sun = cosγ · this + sinγ sy` for the ray
/// of slope γ in the slice ([`lanes::SliceSphere::sun_a`]).
#[inline(always)]
fn slice_sun(slice: &ColumnSlice, sun: glam::DVec3) -> f64 {
    slice.sin_beta * sun.x + slice.cos_beta * sun.z
}

/// One rendered sphere seen from one column's slice: what its rows share.
#[derive(Clone, Copy, Default)]
struct LeafLanes {
    /// The hit arithmetic's inputs (slice fields set per column).
    geo: SliceSphere,
    /// Entry bound `|c| − r` (minus infinity without occlusion).
    key: f64,
}

impl LeafLanes {
    /// The column-independent part for the rendered sphere `s` of cloud
    /// `ci`, of entry bound `key` (minus infinity without occlusion) and
    /// radius `1 / inv_r` (its slice fields are set per column by
    /// [`Self::set_slice`]).
    #[inline]
    fn new(
        frame: &FrameSetup,
        ci: usize,
        s: &Sphere,
        sun: glam::DVec3,
        key: f64,
        inv_r: f64,
    ) -> Self {
        let (c, r) = (s.center, s.radius);
        LeafLanes {
            geo: SliceSphere {
                a: 0.0,
                b: c.y,
                d2: 0.0,
                q: c.length_squared() - r * r,
                r,
                r2: r * r,
                inv_r,
                sigma: frame.clouds[ci].sigma_by_level[s.level as usize],
                sun_a: 0.0,
                sun_y: sun.y,
                c_sun: c.dot(sun),
            },
            key,
        }
    }

    /// Slice test (seed eqs. 1–3) against the slice of `slice`, whose sun
    /// term is `sun_a`; when the sphere meets it, its slice coordinates
    /// are set (seed step 4) and `true` returned.
    #[inline(always)]
    fn set_slice(&mut self, slice: &ColumnSlice, c: glam::DVec3, sun_a: f64) -> bool {
        let d = slice.signed_distance(c);
        if d.abs() >= self.geo.r {
            return false;
        }
        self.enter_slice(slice, c, d, sun_a);
        true
    }

    /// Sets the slice coordinates (seed step 4) of the sphere of centre
    /// `c` for the slice of `slice`, which it meets at signed distance `d`
    /// from its plane, and the slice's sun term `sun_a`.
    #[inline(always)]
    fn enter_slice(&mut self, slice: &ColumnSlice, c: glam::DVec3, d: f64, sun_a: f64) {
        self.geo.d2 = d * d;
        self.geo.a = slice.forward_coordinate(c);
        self.geo.sun_a = sun_a;
    }

    /// Seed steps 5–7 for the rows `wanted` of the run from row `j` of band
    /// column `cl` (its ray directions `column`, [`Projection::column_lanes`]): the occlusion test
    /// (the pixel's saturation depth is not in front of the sphere), then
    /// [`Self::render_open_run`] on its open rows, none or some, each hit
    /// stored at once (a [`render_leaf_group`]'s leaves): the
    /// discriminant test of a closed run costs less than a branch on
    /// whether it is closed, which a quarter of level 10's runs are (table1
    /// level 10 0.986, level 8 0.997, `bench --trial-pairs`, session 14).
    #[inline(always)]
    fn render_run<L: RunTests>(
        &self,
        px: &mut BandPixels<L>,
        cl: usize,
        j: usize,
        wanted: u32,
        column: (&[f64], &[f64]),
        stats: &mut RenderStats,
    ) {
        let open = wanted & px.tests.open_rows(self.key, px.saturation_run(cl, j));
        self.render_open_run::<L, false>(px, cl, j, open, column, stats);
    }

    /// Seed steps 5–7 for a run whose open rows (wanted, and passing the
    /// occlusion test) the caller has found: those whose ray passes closer
    /// than `r` to the centre (seed step 5's discriminant, SIMD compares
    /// over the lanes, [`lanes`]) get their hits ([`Self::render_rows`]).
    #[inline(always)]
    fn render_open_run<L: RunTests, const BATCHED: bool>(
        &self,
        px: &mut BandPixels<L>,
        cl: usize,
        j: usize,
        open: u32,
        column: (&[f64], &[f64]),
        stats: &mut RenderStats,
    ) {
        let g = &self.geo;
        let (cos_g, sin_g) = lane_run(column, j);
        let bits = open & px.tests.near_rows(g.a, g.b, g.d2, g.r2, cos_g, sin_g);
        if BATCHED && px.batch.len + ROW_LANES > BATCH {
            // Room for a whole run, each lane written (`render_rows`): at
            // most two quads, as the first takes four rows.
            self.store_batch(px, stats);
        }
        self.render_rows::<L, BATCHED>(px, cl, j, bits.into(), column, stats);
    }

    /// Seed steps 5–7 for the candidate rows `bits` (bit k: row `j + k`;
    /// a run's, or a chunk's of [`Self::batch_candidates`]) of band column
    /// `cl`, whose ray directions are `column`
    /// ([`Projection::column_lanes`]): four rows from the first candidate
    /// left through [`RunTests::hit_quad`] when they hold two or more (four
    /// rows at once; the hit's arithmetic is one long dependent chain, so a
    /// quad costs about what a pair did), a lone candidate through
    /// [`lanes::hit_row`]; each hit that can still matter is stored in its
    /// pixel. A quad starts at its first candidate rather than at a fixed
    /// half of the run, so that a few candidate rows take one quad wherever
    /// they fall (table1 level 8: 24% fewer lone rows, 6% fewer quads).
    /// Its rows past the candidates read the column's next directions, or
    /// its padding (a candidate is a real row, so the quad's last is at
    /// most three past the last real row, inside the `ROW_LANES` rows of
    /// padding); their lanes are not candidates and are dropped. Table1,
    /// level 1 (one hit a pixel): the hit arithmetic was 39% of the time in
    /// pairs. Batched, the caller has made room in the batch for every
    /// lane written.
    #[inline(always)]
    fn render_rows<L: RunTests, const BATCHED: bool>(
        &self,
        px: &mut BandPixels<L>,
        cl: usize,
        j: usize,
        bits: u64,
        (cos_col, sin_col): (&[f64], &[f64]),
        stats: &mut RenderStats,
    ) {
        let mut rest = bits;
        while rest != 0 {
            let k0 = rest.trailing_zeros() as usize;
            let four = ((rest >> k0) & 0xF) as u32;
            rest &= !(0xF << k0);
            let j0 = j + k0;
            if four == 1 {
                // A lone row: the scalar form (the same bits).
                if let Some(hit) = lanes::hit_row(&self.geo, cos_col[j0], sin_col[j0]) {
                    self.store::<L, BATCHED>(px, cl, j0, hit, stats);
                }
                continue;
            }
            let quad = px.tests.hit_quad(
                &self.geo,
                cos_col[j0..j0 + 4].try_into().unwrap(),
                sin_col[j0..j0 + 4].try_into().unwrap(),
            );
            let mut valid = four & quad.valid;
            if BATCHED {
                // Every lane written, the length advanced by the valid
                // ones: no branch on the hit's values.
                for k in 0..4 {
                    let hit = (quad.entry[k], quad.transmittance[k], quad.cos_sun[k]);
                    px.batch.write(cl, j0 + k, hit);
                    px.batch.len += (valid >> k & 1) as usize;
                }
                continue;
            }
            while valid != 0 {
                let k = valid.trailing_zeros() as usize;
                valid &= valid - 1;
                let hit = (quad.entry[k], quad.transmittance[k], quad.cos_sun[k]);
                self.store::<L, false>(px, cl, j0 + k, hit, stats);
            }
        }
    }

    /// Seed steps 5–6 for the candidate rows `candidates` (bit k: row
    /// `j0 + k`) of band column `cl`, a chunk of up to [`CHUNK_RUNS`] runs,
    /// into the batch ([`HitBatch`]) by [`Self::render_rows`].
    #[inline(always)]
    fn batch_candidates<L: RunTests>(
        &self,
        px: &mut BandPixels<L>,
        cl: usize,
        j0: usize,
        candidates: u64,
        column: (&[f64], &[f64]),
        stats: &mut RenderStats,
    ) {
        // Room for every lane the chunk can write: its quads take
        // disjoint windows of four rows, one slot a lane at most.
        if px.batch.len + CHUNK_RUNS * ROW_LANES + 1 > BATCH {
            self.store_batch(px, stats);
        }
        self.render_rows::<L, true>(px, cl, j0, candidates, column, stats);
    }

    /// Stores the hit `(entry, T', sun cosine)` of row `row` of band
    /// column `cl` in its pixel, unless the pixel is saturated in front of
    /// it (seed step 7 with occlusion).
    #[inline(always)]
    fn store<L: RunTests, const BATCHED: bool>(
        &self,
        px: &mut BandPixels<L>,
        cl: usize,
        row: usize,
        (entry, transmittance, cos_sun): (f64, f64, f64),
        stats: &mut RenderStats,
    ) {
        if BATCHED {
            px.batch.write(cl, row, (entry, transmittance, cos_sun));
            px.batch.len += 1;
            return;
        }
        stats.hits_computed += 1;
        let hit = Hit::new(entry, transmittance, cos_sun);
        px.insert(cl, row, hit);
    }

    /// Stores the hits waiting in the batch ([`HitBatch`]), in the order
    /// they were computed, and empties it.
    #[inline(always)]
    fn store_batch<L: RunTests>(&self, px: &mut BandPixels<L>, stats: &mut RenderStats) {
        for k in 0..px.batch.len {
            let p = px.batch.hits[k];
            let hit = (p.entry, p.transmittance, p.cos_sun);
            self.store::<L, false>(px, p.cl as usize, p.row as usize, hit, stats);
        }
        px.batch.len = 0;
    }
}
