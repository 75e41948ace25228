//! The fast algorithm: β-slice / α-slice ray classification (SPEC section 5,
//! seed steps 1–10), made robust and organised for speed.
//!
//! What the seed does per column, this does per *band* of adjacent columns
//! (the unit of parallel work):
//!
//! 1. The tree is descended once per band, not once per column: a node goes
//!    on when its bound meets at least one of the band's slice planes (an
//!    exact test on the band's two edge planes, [`band_meets`]). The seed's
//!    per-column slice test (eqs. 1–3) is then made per column for every
//!    rendered sphere, so generating a node is shared by the band's columns.
//! 2. Nodes are visited front to back, by a lower bound of the entry distance
//!    of anything in their subtree (`|c| − R`), from a binary heap instead of
//!    the seed's two level lists. Each pixel keeps the hits not yet
//!    composited sorted by entry, and composites every hit whose entry lies
//!    before the current bound: nothing found later can come before it.
//!    Compositing thus happens in exactly the order of the seed's step 7
//!    sort, and the result is the same as sorting the whole list.
//! 3. Occlusion: a pixel whose early exit has fired (SPEC section 4 step 7) is
//!    final, so its rows are skipped, and a node all of whose pixels are final
//!    is dropped with its whole subtree. The image is unchanged; only work
//!    that the full sort would have thrown away is not done.
//!
//! For every rendered sphere and column: the circle in the slice (centre
//! `a, b`, radius `ρ = sqrt(r² − d²)`), its rows ([`Projection::rows_for_circle`],
//! SPEC step 4) and for each row the chord by the stable seed eq. 5 (step 5),
//! with the direction tables of seed step 6.

use crate::camera::{ColumnSlice, Projection};
use crate::composite::{chord, hit_order, make_hit, FrameBuffer, Hit, PixelAccumulator};
use crate::model::Sphere;
use crate::scene::{FrameSetup, RenderStats, Shading};
use rayon::prelude::*;
use std::cell::RefCell;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Tuning of the fast renderer. Neither field changes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FastOptions {
    /// Columns per band (the parallel unit and the unit of tree descent).
    pub band_width: u32,
    /// Skip rows and subtrees whose pixels are already opaque.
    pub occlusion: bool,
}

impl Default for FastOptions {
    fn default() -> Self {
        FastOptions {
            band_width: 16,
            occlusion: true,
        }
    }
}

/// Spheres taller than this many rows get exact per-column row ranges.
const EXACT_ROWS_ABOVE: u32 = 12;

/// A node waiting in the band's front-to-back queue.
#[derive(Clone, Copy)]
struct Queued {
    /// Lower bound of the entry distance of every ray into the subtree.
    key: f64,
    cloud: u32,
    sphere: Sphere,
}

impl PartialEq for Queued {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    /// Reversed, so that `BinaryHeap` pops the nearest node first; ties by
    /// cloud and index so that the order is total.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .key
            .total_cmp(&self.key)
            .then(other.cloud.cmp(&self.cloud))
            .then(other.sphere.index.cmp(&self.sphere.index))
    }
}

/// Hits of one pixel found but not yet composited, sorted by (entry,
/// order) from `head` on.
#[derive(Default)]
struct Pending {
    hits: Vec<Hit>,
    head: usize,
}

impl Pending {
    /// Inserts a hit in (entry, order) order; hits arrive nearly sorted, so
    /// the search runs from the back.
    #[inline]
    fn insert(&mut self, hit: Hit) {
        let mut at = self.hits.len();
        while at > self.head && hit.before(&self.hits[at - 1]) {
            at -= 1;
        }
        self.hits.insert(at, hit);
    }
}

/// Per-thread scratch, reused from band to band and frame to frame. Pixels
/// are column-major within the band (`column * H + row`), split by use: the
/// opaque bits are what the hot loops read.
#[derive(Default)]
struct BandScratch {
    queue: BinaryHeap<Queued>,
    acc: Vec<PixelAccumulator>,
    pending: Vec<Pending>,
    /// One bit per pixel, set once its early exit has fired; `words` u64 a column.
    opaque: Vec<u64>,
    /// One bit per pixel, set once a hit was found for it.
    touched: Vec<u64>,
}

thread_local! {
    static SCRATCH: RefCell<BandScratch> = RefCell::new(BandScratch::default());
}

/// The pixel state of one band being rendered.
struct BandPixels<'a> {
    acc: &'a mut [PixelAccumulator],
    pending: &'a mut [Pending],
    opaque: &'a mut [u64],
    touched: &'a mut [u64],
    height: usize,
    words: usize,
    shading: &'a Shading,
    min_t: f64,
}

impl BandPixels<'_> {
    /// Composites pixel `px`'s pending hits whose entry is strictly before
    /// `frontier` (every hit still to be found enters at or after it).
    /// Returns whether the pixel is now opaque (final); only called for
    /// pixels not yet opaque, or where the answer is not needed.
    #[inline(always)]
    fn settle(&mut self, cl: usize, j: u32, frontier: f64, stats: &mut RenderStats) -> bool {
        let px = cl * self.height + j as usize;
        let pend = &mut self.pending[px];
        if pend.head == pend.hits.len() || pend.hits[pend.head].entry >= frontier {
            // Nothing to composite yet (the common case).
            return false;
        }
        let acc = &mut self.acc[px];
        while pend.head < pend.hits.len() && pend.hits[pend.head].entry < frontier {
            stats.hits_composited += 1;
            let opaque = acc.add(&pend.hits[pend.head], self.shading, self.min_t);
            pend.head += 1;
            if opaque {
                pend.head = pend.hits.len();
                self.opaque[cl * self.words + j as usize / 64] |= 1 << (j % 64);
            }
        }
        if pend.head == pend.hits.len() {
            pend.hits.clear();
            pend.head = 0;
        }
        acc.opaque
    }

    /// Records a hit for pixel `px`.
    #[inline(always)]
    fn push(&mut self, cl: usize, j: u32, hit: Hit) {
        self.touched[cl * self.words + j as usize / 64] |= 1 << (j % 64);
        self.pending[cl * self.height + j as usize].insert(hit);
    }

    /// Calls `visit(row)` for every row in `j0..=j1` of band column `cl`
    /// that is not opaque (all rows when `skip_opaque` is false), in order,
    /// until it returns `false`. Returns whether it was stopped.
    #[inline]
    fn open_rows(&mut self, cl: usize, j0: u32, j1: u32, skip_opaque: bool, mut visit: impl FnMut(&mut Self, u32) -> bool) -> bool {
        if !skip_opaque {
            for j in j0..=j1 {
                if !visit(self, j) {
                    return true;
                }
            }
            return false;
        }
        let (w0, w1) = (j0 as usize / 64, j1 as usize / 64);
        for w in w0..=w1 {
            let mut free = !self.opaque[cl * self.words + w];
            if w == w0 {
                free &= u64::MAX << (j0 % 64);
            }
            if w == w1 && j1 % 64 != 63 {
                free &= (1u64 << (j1 % 64 + 1)) - 1;
            }
            while free != 0 {
                let j = (w * 64) as u32 + free.trailing_zeros();
                free &= free - 1;
                if !visit(self, j) {
                    return true;
                }
            }
        }
        false
    }
}

/// The rendered pixels of one band, column-major (`column * H + row`).
struct BandImage {
    first_column: u32,
    columns: u32,
    rgba: Vec<[f32; 4]>,
    depth: Vec<f32>,
    stats: RenderStats,
}

/// Whether a sphere of centre `c` and bound `r` meets at least one slice
/// plane of the band whose edge columns are `first` and `last`.
///
/// The signed distance to the plane at β is `g(β) = ρ_h sin(φ − β)`; over a
/// band narrower than π it changes sign exactly when a plane between the
/// edges holds the centre, and otherwise |g| is smallest at an edge.
#[inline]
pub fn band_meets(first: &ColumnSlice, last: &ColumnSlice, c: glam::DVec3, r: f64) -> bool {
    let g0 = first.signed_distance(c);
    let g1 = last.signed_distance(c);
    g0 * g1 <= 0.0 || g0.abs().min(g1.abs()) <= r
}

/// Lower bound of `max(l1, 0)` over every ray and every sphere of the
/// subtree bounded by `s`.
#[inline]
fn entry_bound(s: &Sphere) -> f64 {
    (s.center.length() - s.bound()).max(0.0)
}

/// Renders one frame with the fast algorithm on the current rayon pool.
pub fn render(frame: &FrameSetup, opts: FastOptions) -> (FrameBuffer, RenderStats) {
    let proj = &frame.scene.projection;
    let (w, h) = (proj.width, proj.height);
    let bw = opts.band_width.clamp(1, w);
    let bands = w.div_ceil(bw);
    let images: Vec<BandImage> = (0..bands)
        .into_par_iter()
        .map(|b| {
            let first = b * bw;
            let columns = bw.min(w - first);
            SCRATCH.with(|s| render_band(frame, opts, first, columns, &mut s.borrow_mut()))
        })
        .collect();
    let mut fb = FrameBuffer::new(w, h);
    let mut stats = RenderStats::default();
    for img in images {
        for cl in 0..img.columns {
            let i = img.first_column + cl;
            for j in 0..h {
                let src = (cl * h + j) as usize;
                let dst = fb.index(i, j);
                fb.rgba[dst] = img.rgba[src];
                fb.depth[dst] = img.depth[src];
            }
        }
        stats += img.stats;
    }
    (fb, stats)
}

/// Renders columns `first .. first + columns`.
fn render_band(
    frame: &FrameSetup,
    opts: FastOptions,
    first: u32,
    columns: u32,
    scratch: &mut BandScratch,
) -> BandImage {
    let proj: &Projection = &frame.scene.projection;
    let h = proj.height as usize;
    let sun = frame.sun_camera;
    let slices = &proj.columns()[first as usize..(first + columns) as usize];
    let (edge0, edge1) = (slices[0], slices[slices.len() - 1]);
    let last = first + columns - 1;
    let mut stats = RenderStats::default();

    // Reset the band's pixels (pending lists are left empty by the last flush).
    let n_pixels = columns as usize * h;
    let words = h.div_ceil(64);
    if scratch.acc.len() < n_pixels {
        scratch.acc.resize(n_pixels, PixelAccumulator::default());
        scratch.pending.resize_with(n_pixels, Pending::default);
    }
    // Accumulators are left at their defaults by the previous flush.
    scratch.opaque.clear();
    scratch.opaque.resize(columns as usize * words, 0);
    scratch.touched.clear();
    scratch.touched.resize(columns as usize * words, 0);
    let mut px = BandPixels {
        acc: &mut scratch.acc[..n_pixels],
        pending: &mut scratch.pending[..n_pixels],
        opaque: &mut scratch.opaque,
        touched: &mut scratch.touched,
        height: h,
        words,
        shading: &frame.scene.shading,
        min_t: frame.scene.options.min_transmittance,
    };
    let queue = &mut scratch.queue;
    queue.clear();
    for (ci, cloud) in frame.clouds.iter().enumerate() {
        stats.spheres_tested += 1;
        if band_meets(&edge0, &edge1, cloud.root.center, cloud.root.bound()) {
            queue.push(Queued {
                key: entry_bound(&cloud.root),
                cloud: ci as u32,
                sphere: cloud.root,
            });
        }
    }
    // The band columns (local indices) whose slices may meet a sphere.
    let band_columns = |c: glam::DVec3, r: f64| -> Option<(usize, usize)> {
        let (lo, hi) = proj.columns_for_sphere(c, r)?;
        let (lo, hi) = (lo.max(first), hi.min(last));
        (lo <= hi).then(|| ((lo - first) as usize, (hi - first) as usize))
    };

    while let Some(node) = queue.pop() {
        let s = node.sphere;
        let ci = node.cloud as usize;
        let c = s.center;
        let frontier = node.key;
        if frame.is_leaf(ci, &s) {
            // Seed steps 4–6 for every column of the band the sphere meets.
            let Some(((cl0, cl1), rect_rows)) = band_columns(c, s.radius).zip(proj.rows_for_sphere(c, s.radius))
            else {
                continue;
            };
            // A sphere a few rows tall takes its bounding rows in every column
            // (the chord test rejects the corners); a taller one gets the
            // exact rows of its circle in each slice (seed step 4).
            let exact_rows = rect_rows.1 - rect_rows.0 > EXACT_ROWS_ABOVE;
            let r = s.radius;
            let r2 = r * r;
            let q = c.length_squared() - r2;
            let c_sun = c.dot(sun);
            let sigma = frame.clouds[ci].sigma_by_level[s.level as usize];
            let order = hit_order(ci, s.index);
            for (cl, slice) in slices.iter().enumerate().take(cl1 + 1).skip(cl0) {
                stats.spheres_tested += 1;
                // Slice test (seed eqs. 1–3).
                let d = slice.signed_distance(c);
                if d.abs() >= r {
                    continue;
                }
                let d2 = d * d;
                let a = slice.forward_coordinate(c);
                let b = c.y;
                let i = first + cl as u32;
                let (j0, j1) = if exact_rows {
                    match proj.rows_for_circle(i, a, b, (r2 - d2).sqrt()) {
                        Some(rows) => rows,
                        None => continue,
                    }
                } else {
                    rect_rows
                };
                let dirs = proj.column_slice_directions(i);
                // w·sun = cosγ (sinβ sx + cosβ sz) + sinγ sy.
                let sun_a = slice.sin_beta * sun.x + slice.cos_beta * sun.z;
                px.open_rows(cl, j0, j1, opts.occlusion, |px, j| {
                    if opts.occlusion && px.settle(cl, j, frontier, &mut stats) {
                        return true;
                    }
                    let [cg, sg] = dirs[j as usize];
                    // Nearest-approach distance and in-slice offset of the centre.
                    let p = a * cg + b * sg;
                    let e = a * sg - b * cg;
                    let h2 = d2 + e * e;
                    if let Some((entry, exit)) = chord(p, h2, q, r2) {
                        stats.hits_computed += 1;
                        let cos_sun = (entry * (cg * sun_a + sg * sun.y) - c_sun) / r;
                        px.push(cl, j, make_hit(entry, exit, h2, r, sigma, cos_sun, order));
                    }
                    true
                });
            }
            continue;
        }
        if opts.occlusion {
            // Drop the subtree when every pixel under its bound is final.
            let open = band_columns(c, s.bound())
                .zip(proj.rows_for_sphere(c, s.bound()))
                .is_some_and(|(cols, rows)| covers_open_pixel(&mut px, cols, rows, frontier, &mut stats));
            if !open {
                stats.subtrees_culled += 1;
                continue;
            }
        }
        for child in frame.children(ci, &s) {
            stats.spheres_tested += 1;
            if band_meets(&edge0, &edge1, child.center, child.bound()) {
                queue.push(Queued {
                    key: entry_bound(&child),
                    cloud: node.cloud,
                    sphere: child,
                });
            }
        }
    }

    // Everything is found: composite what remains, in order, and leave the
    // accumulators at their defaults for the next band.
    let mut rgba = vec![[0.0f32; 4]; n_pixels];
    let mut depth = vec![f32::INFINITY; n_pixels];
    for w in 0..px.touched.len() {
        let mut bits = px.touched[w];
        while bits != 0 {
            let (cl, j) = (w / words, ((w % words) * 64) as u32 + bits.trailing_zeros());
            let k = cl * h + j as usize;
            bits &= bits - 1;
            px.settle(cl, j, f64::INFINITY, &mut stats);
            (rgba[k], depth[k]) = px.acc[k].resolve();
            px.acc[k] = PixelAccumulator::default();
        }
    }
    BandImage {
        first_column: first,
        columns,
        rgba,
        depth,
        stats,
    }
}

/// Whether some pixel of the bounding rectangle of `s` in band columns
/// `cl0..=cl1` and rows `j0..=j1` can still change: it is not opaque after
/// compositing everything before `frontier`. The rectangle holds every
/// pixel the subtree can reach, so `false` means the subtree cannot change
/// the image.
fn covers_open_pixel(
    px: &mut BandPixels,
    (cl0, cl1): (usize, usize),
    (j0, j1): (u32, u32),
    frontier: f64,
    stats: &mut RenderStats,
) -> bool {
    (cl0..=cl1).any(|cl| px.open_rows(cl, j0, j1, true, |px, j| px.settle(cl, j, frontier, stats)))
}
