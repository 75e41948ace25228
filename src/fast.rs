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

/// A pixel of the band: its compositing state and its hits found but not
/// yet composited, sorted by (entry, order) from `head` on.
#[derive(Default)]
struct PixelState {
    acc: PixelAccumulator,
    pending: Vec<Hit>,
    head: usize,
}

impl PixelState {
    fn reset(&mut self) {
        self.acc = PixelAccumulator::default();
        self.pending.clear();
        self.head = 0;
    }

    /// Composites the pending hits whose entry is strictly before `frontier`
    /// (every hit still to be found enters at or after it).
    #[inline]
    fn commit_before(&mut self, frontier: f64, shading: &Shading, min_t: f64, stats: &mut RenderStats) {
        while self.head < self.pending.len() && self.pending[self.head].entry < frontier {
            stats.hits_composited += 1;
            let opaque = self.acc.add(&self.pending[self.head], shading, min_t);
            self.head += 1;
            if opaque {
                self.head = self.pending.len();
            }
        }
        if self.head == self.pending.len() && self.head != 0 {
            self.pending.clear();
            self.head = 0;
        }
    }

    /// Inserts a hit in (entry, order) order; hits arrive nearly sorted, so
    /// the search runs from the back.
    #[inline]
    fn insert(&mut self, hit: Hit) {
        let mut at = self.pending.len();
        while at > self.head && hit.before(&self.pending[at - 1]) {
            at -= 1;
        }
        self.pending.insert(at, hit);
    }
}

/// Per-thread scratch, reused from band to band and frame to frame.
#[derive(Default)]
struct BandScratch {
    queue: BinaryHeap<Queued>,
    pixels: Vec<PixelState>,
}

thread_local! {
    static SCRATCH: RefCell<BandScratch> = RefCell::new(BandScratch::default());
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
    let h = proj.height;
    let shading = &frame.scene.shading;
    let min_t = frame.scene.options.min_transmittance;
    let sun = frame.sun_camera;
    let slices = &proj.columns()[first as usize..(first + columns) as usize];
    let (edge0, edge1) = (slices[0], slices[slices.len() - 1]);
    let mut stats = RenderStats::default();

    let n_pixels = (columns * h) as usize;
    if scratch.pixels.len() < n_pixels {
        scratch.pixels.resize_with(n_pixels, PixelState::default);
    }
    let pixels = &mut scratch.pixels[..n_pixels];
    for px in pixels.iter_mut() {
        px.reset();
    }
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

    while let Some(node) = queue.pop() {
        let s = node.sphere;
        let ci = node.cloud as usize;
        let c = s.center;
        let frontier = node.key;
        if frame.is_leaf(ci, &s) {
            // Seed steps 4–6 for every column of the band the sphere meets.
            let r = s.radius;
            let r2 = r * r;
            let q = c.length_squared() - r2;
            let c_sun = c.dot(sun);
            let sigma = frame.clouds[ci].sigma_by_level[s.level as usize];
            let order = hit_order(ci, s.index);
            for (cl, slice) in slices.iter().enumerate() {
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
                let Some((j0, j1)) = proj.rows_for_circle(i, a, b, (r2 - d2).sqrt()) else {
                    continue;
                };
                let dirs = proj.column_slice_directions(i);
                // w·sun = cosγ (sinβ sx + cosβ sz) + sinγ sy.
                let sun_a = slice.sin_beta * sun.x + slice.cos_beta * sun.z;
                let col = &mut pixels[cl * h as usize..(cl + 1) * h as usize];
                for j in j0..=j1 {
                    let px = &mut col[j as usize];
                    if opts.occlusion {
                        if px.acc.opaque {
                            continue;
                        }
                        px.commit_before(frontier, shading, min_t, &mut stats);
                        if px.acc.opaque {
                            continue;
                        }
                    }
                    let [cg, sg] = dirs[j as usize];
                    // Nearest-approach distance and in-slice offset of the centre.
                    let p = a * cg + b * sg;
                    let e = a * sg - b * cg;
                    let h2 = d2 + e * e;
                    if let Some((entry, exit)) = chord(p, h2, q, r2) {
                        stats.hits_computed += 1;
                        let cos_sun = (entry * (cg * sun_a + sg * sun.y) - c_sun) / r;
                        px.insert(make_hit(entry, exit, h2, r, sigma, cos_sun, order));
                    }
                }
            }
            continue;
        }
        if opts.occlusion && !covers_open_pixel(proj, slices, first, pixels, &s, frontier, shading, min_t, &mut stats)
        {
            stats.subtrees_culled += 1;
            continue;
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

    // Everything is found: composite what remains, in order.
    let mut rgba = Vec::with_capacity(n_pixels);
    let mut depth = Vec::with_capacity(n_pixels);
    for px in pixels.iter_mut() {
        px.commit_before(f64::INFINITY, shading, min_t, &mut stats);
        let (c, z) = px.acc.resolve();
        rgba.push(c);
        depth.push(z);
    }
    BandImage {
        first_column: first,
        columns,
        rgba,
        depth,
        stats,
    }
}

/// Whether some pixel under the bound of `s` in this band can still change:
/// it is not opaque after compositing everything before `frontier`.
#[allow(clippy::too_many_arguments)]
fn covers_open_pixel(
    proj: &Projection,
    slices: &[ColumnSlice],
    first: u32,
    pixels: &mut [PixelState],
    s: &Sphere,
    frontier: f64,
    shading: &Shading,
    min_t: f64,
    stats: &mut RenderStats,
) -> bool {
    let h = proj.height as usize;
    let r = s.bound();
    for (cl, slice) in slices.iter().enumerate() {
        let d = slice.signed_distance(s.center);
        if d.abs() >= r {
            continue;
        }
        let i = first + cl as u32;
        let rho = (r * r - d * d).sqrt();
        let Some((j0, j1)) = proj.rows_for_circle(i, slice.forward_coordinate(s.center), s.center.y, rho)
        else {
            continue;
        };
        for px in &mut pixels[cl * h + j0 as usize..=cl * h + j1 as usize] {
            if px.acc.opaque {
                continue;
            }
            px.commit_before(frontier, shading, min_t, stats);
            if !px.acc.opaque {
                return true;
            }
        }
    }
    false
}
