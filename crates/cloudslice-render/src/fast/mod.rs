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
//! 2. For every rendered sphere and column of its range: the circle in the
//!    slice (centre `a, b`, radius `ρ = sqrt(r² − d²)`), its rows (SPEC step
//!    4, [`Projection::rows_for_circle`] for spheres over 64 rows, else the
//!    sphere's bounding rows), taken in runs of [`ROW_LANES`] rows whose
//!    discriminant and occlusion tests are SIMD compares ([`lanes`]; for a
//!    sphere one run tall the occlusion test comes before any of the
//!    column's slice arithmetic, so a closed column costs one test); per
//!    candidate row the chord by the stable seed eq. 5 (step 5) with the
//!    direction tables of seed step 6, four rows at a time
//!    ([`RunTests::hit_quad`]). The hit goes into the pixel's list (step 7,
//!    see 3); a sphere one run tall computes all its columns' hits before
//!    storing them (`HitBatch`), so that their arithmetic overlaps.
//! 3. Occlusion, exact: each pixel knows the *saturation depth* of the hits
//!    it holds, the entry of the hit at which its sorted list first brings
//!    `Π T'` to `min_transmittance` (SPEC section 4 step 7). A hit entering
//!    beyond it can never be composited, because more hits in front only
//!    lower the product and move the exit earlier; so it is not stored, the
//!    list is cut after the saturating hit, and a subtree whose entry bound
//!    `|c| − R` lies beyond the saturation depth of every pixel under its
//!    bounding rectangle is dropped whole. Nodes are visited best first
//!    (a bucket queue on the entry bound, `BucketQueue`), so that the
//!    front saturates pixels before what lies behind is reached (the
//!    order changes which hits are computed, never the image); depth
//!    first, nearest child first, computed 1.5× the hits (table1 level 8: 0.71 M against
//!    0.46 M) and took 1.25× as long. Small leaves are not queued: a
//!    node's leaf children under 2.5 px are rendered when it is taken,
//!    nearest first (a few more hits, much less queue work: level 10 −22%
//!    instructions; level 8's ~3.5 px leaves are queued, 7% fewer hits and
//!    5–8% faster); under a node one run of rows tall they
//!    are rendered together over its rectangle, column by column, without
//!    a rectangle and cull scan of their own (`render_leaf_group`; level
//!    10 −15%), in child order. A node that tall is culled by each ray's
//!    own entry into its bound, not just by `|c| − R`
//!    (`Band::covers_open_ray`). The final image is that of the full
//!    sort.
//! 4. Each pixel's list is composited front to back at the end of the band,
//!    straight into the band's columns of the frame buffer; pixels no
//!    sphere met are cleared unless the buffer knows them clear
//!    ([`FrameBuffer`]).
//!
//! Bands are taken costliest first (by the last frame's band times,
//! [`BandSchedule`]), one task per thread pulling the next.
//!
//! This module runs the bands: the descent loop and the flush. Its parts
//! are private submodules:
//! - `queue`: the best-first queue of the descent;
//! - `cull`: the occlusion tests of a subtree's rectangle and rays;
//! - `eye`: the leaves that hold the eye, queued first in compositing
//!   order, by a build of the band loop of their own;
//! - `leaf`: a rendered sphere's columns, candidate rows, hits and stores;
//! - `pixels`: the band's per-pixel lists, saturation depths and scratch;
//! - `target`: the band's pixels of the frame buffer.

use crate::camera::{lane_run, ColumnSlice, Projection, ROW_LANES};
use crate::composite::{sort_hits, sort_hits_ties_first, FrameBuffer, Hit, PixelAccumulator};
use crate::cpu::Isa;
use crate::lanes::{self, BaselineTests, RunTests, SliceSphere, TiesFirst};
use crate::model::Sphere;
use crate::render::Workers;
use crate::scene::{FrameSetup, RenderStats};
use std::cell::RefCell;
use std::cmp::Reverse;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

mod cull;
mod eye;
mod leaf;
mod pixels;
mod queue;
mod target;

use cull::*;
use eye::*;
use leaf::*;
use pixels::*;
use queue::*;
use target::*;

/// The switch of a change under trial: code being measured reads it
/// (once per band, or per leaf) and takes the new way when it is on;
/// `cloudslice bench --trial-pairs N` flips it frame by frame and prints
/// the ratio (`cloudslice`'s `bench::BenchArgs::trial_pairs`). Off outside a
/// trial; nothing in a landed change reads it (a trial ends by keeping
/// one way), so that it never changes an image.
pub static TRIAL: AtomicBool = AtomicBool::new(false);

/// Tuning of the fast renderer. Neither field changes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FastOptions {
    /// Columns per band (the parallel unit and the unit of tree descent);
    /// `None`: [`band_width_for`] the image's height, half that (8 at the
    /// least) in a frame with the eye inside leaves.
    pub band_width: Option<u32>,
    /// Skip hits and subtrees that the early exit would throw away.
    pub occlusion: bool,
}

/// Pixels a band of [`band_width_for`] holds at most.
pub const BAND_PIXELS: u32 = 19_200;

/// The default band width for an image `height` rows tall: the widest
/// multiple of 8 columns whose band holds at most [`BAND_PIXELS`] pixels
/// (8 at the least, 64 at the most): 32 columns at 600 rows, 16 at 1080.
///
/// A band's per-pixel state (list header, saturation depth, product: 40
/// bytes a pixel, and the lists' hits) is what its thread works in; kept
/// near the L2 cache's size, it stays there. The budget was 18,000 pixels
/// (24 columns at 600 rows) until session 23 halved the hits: with
/// 16-byte hits, 32 columns at 600 rows read, interleaved against 24
/// (`render.band_width` wrappers, 12–20 rounds, session 23), level 8
/// 0.979–0.983 (one thread) and 0.978–0.987 (two), level 6 0.998–1.007,
/// level 10 exact 0.992–1.025, LOD 0.983 and 1.056 in two runs; 28
/// columns level 8 0.985–1.001; at 1080 rows 24 columns read 1.044
/// against 16 (two threads). Table1, measured within one
/// process frame by frame (`bench --trial-pairs`, BENCHMARKS.md "Session
/// 11"; ratios to 32 columns, the fixed width until then): 1920×1080 at 16
/// columns 0.91 (one thread) and 0.93 (two), at 12 and 14 no better than
/// 16; 800×600 at 24 columns level 6 0.97, level 8 0.99, level 10 0.997,
/// LOD 1.005, level 8 on one thread 1.01; at 20 much the same, at 28 level
/// 6 and 8 1% behind 24; 48 and 64 were 2–16% slower everywhere. (Before,
/// instruction counts had chosen 32: they fall as bands widen, the descent
/// being shared by more columns, but the time does not.)
pub fn band_width_for(height: u32) -> u32 {
    (BAND_PIXELS / height.max(1) / 8 * 8).clamp(8, 64)
}

impl Default for FastOptions {
    fn default() -> Self {
        FastOptions {
            band_width: None,
            occlusion: true,
        }
    }
}

thread_local! {
    static SCRATCH: RefCell<BandScratch> = RefCell::new(BandScratch::default());
}

/// Whether a sphere of centre `c` and bound `r` meets at least one slice
/// plane of the band whose edge columns are `first` and `last`.
///
/// The signed distance to the plane at β is `g(β) = ρ_h sin(φ − β)`; over a
/// band narrower than π it changes sign exactly when a plane between the
/// edges holds the centre, and otherwise |g| is smallest at an edge. Bands
/// are never wider than a quarter turn ([`Projection::max_band_columns`]).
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

/// Renders one frame with the fast algorithm on the threads `workers`
/// names into
/// `fb`, which is reshaped to the image size; every pixel is overwritten,
/// by the build of the hot loops `isa` allows ([`Isa`]).
/// `schedule` carries band costs from the last frame (see
/// [`BandSchedule`]). Reusing one buffer from frame to frame spares the 20 bytes per pixel of
/// fresh pages (at 800×600, allocation and page faults cost about as much
/// as rendering a sparse frame).
pub fn render_into(
    frame: &FrameSetup,
    opts: FastOptions,
    isa: Isa,
    workers: Workers,
    fb: &mut FrameBuffer,
    schedule: &mut BandSchedule,
) -> RenderStats {
    let proj = &frame.scene.projection;
    let (w, h) = (proj.width, proj.height);
    fb.reshape(w, h);
    // The leaves holding the eye, once a frame (none for the eye outside
    // the clouds' leaves).
    let (eye_leaves, eye_tested) = EyeLeaves::find(frame, queued_leaf_angle(proj));
    // With the eye inside leaves every pixel's list holds about fifteen
    // hits, twice what `band_width_for` budgets: half as many columns
    // keep a band's lists nearer the L2 cache (the table1 eye at the
    // cloud's centre, 16 columns against 32, 40 interleaved rounds:
    // fastest frame 0.947 on two threads, 0.966 on one; BENCHMARKS.md
    // "Session 28"). Never wider than the slice test of a band allows
    // (an angular image of a half turn or more;
    // `Projection::max_band_columns`).
    let default_width = || match eye_leaves.is_empty() {
        true => band_width_for(h),
        false => (band_width_for(h) / 2).max(8),
    };
    let bw = opts
        .band_width
        .unwrap_or_else(default_width)
        .clamp(1, w)
        .min(proj.max_band_columns());
    let bands = w.div_ceil(bw) as usize;
    let words = fb.clear_words();
    let (rgba, depth, known_clear) = fb.pixels_and_known_clear();
    let targets = BandTarget::split(
        (rgba, depth),
        known_clear,
        (w as usize, h as usize),
        bw as usize,
        words,
    );
    // Costliest bands first (by the last frame's costs), each thread
    // pulling the next band when done: greedy longest-first scheduling
    // (`render::pull_each`).
    let order = schedule.order(bands);
    let items: Vec<(usize, BandTarget)> = {
        let mut targets: Vec<Option<BandTarget>> = targets.into_iter().map(Some).collect();
        order
            .iter()
            .map(|&b| (b, targets[b].take().expect("each band once")))
            .collect()
    };
    let costs: Vec<AtomicU64> = (0..bands).map(|_| AtomicU64::new(0)).collect();
    let mut stats = crate::render::pull_each(
        items,
        workers,
        || (),
        |_, (b, mut target)| {
            // The band's columns, as `BandTarget::split` cut them.
            let (first, columns) = (target.first as u32, target.columns as u32);
            let started = std::time::Instant::now();
            let stats = SCRATCH.with(|s| {
                render_band(
                    frame,
                    opts,
                    isa,
                    first,
                    columns,
                    &mut target,
                    &mut s.borrow_mut(),
                    &eye_leaves,
                )
            });
            costs[b].store(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
            stats
        },
    );
    schedule.cost_ns = costs.into_iter().map(AtomicU64::into_inner).collect();
    stats.spheres_tested += eye_tested;
    stats
}

/// What the fast renderer keeps from frame to frame to schedule its bands:
/// each band's render time in the last frame, so that the costliest start
/// first. It changes the order of work only, never the image.
#[derive(Clone, Debug, Default)]
pub struct BandSchedule {
    cost_ns: Vec<u64>,
}

impl BandSchedule {
    /// Band indices costliest first (ties and bands without history in
    /// index order).
    fn order(&self, bands: usize) -> Vec<usize> {
        let mut order: Vec<usize> = (0..bands).collect();
        if self.cost_ns.len() == bands {
            order.sort_by_key(|&b| Reverse(self.cost_ns[b]));
        }
        order
    }
}

/// [`render_into`] a new frame buffer, on the current rayon pool.
pub fn render(frame: &FrameSetup, opts: FastOptions) -> (FrameBuffer, RenderStats) {
    let mut fb = FrameBuffer::new(0, 0);
    let stats = render_into(
        frame,
        opts,
        Isa::Detect,
        Workers::Current,
        &mut fb,
        &mut BandSchedule::default(),
    );
    (fb, stats)
}

/// Renders columns `first .. first + columns`: [`render_band_body`] built
/// for x86-64-v3 (AVX2, FMA, BMI1/2, LZCNT) when the CPU has it and
/// `isa` allows, else for the baseline; with the leaves holding the eye
/// `eye` queued first when there are any (`EyeLeaves`), by a build of
/// its own, so that the descent of every other frame is built without
/// them.
#[allow(clippy::too_many_arguments)]
fn render_band(
    frame: &FrameSetup,
    opts: FastOptions,
    isa: Isa,
    first: u32,
    columns: u32,
    target: &mut BandTarget,
    scratch: &mut BandScratch,
    eye: &EyeLeaves,
) -> RenderStats {
    #[cfg(target_arch = "x86_64")]
    if let (true, Some(avx)) = (isa.wide(), lanes::AvxTests::detect()) {
        // SAFETY: `render_band_v3` and `render_band_v3_eye` only differ
        // from the baseline in the instructions they may use, and
        // `Isa::wide` has just checked at run time that this CPU has every
        // feature they are compiled for.
        return unsafe {
            if eye.is_empty() {
                render_band_v3(frame, opts, first, columns, target, scratch, avx)
            } else {
                render_band_v3_eye(frame, opts, (first, columns), target, scratch, avx, eye)
            }
        };
    }
    let band = (first, columns);
    if eye.is_empty() {
        render_band_body::<_, false>(frame, opts, band, target, scratch, BaselineTests, eye)
    } else {
        let tests = TiesFirst(BaselineTests);
        render_band_body::<_, true>(frame, opts, band, target, scratch, tests, eye)
    }
}

/// [`render_band_body`] compiled for x86-64-v3. The image is the baseline's
/// bit for bit: the same IEEE operations in the same order (Rust never
/// contracts a multiply and an add into an FMA unless asked, so enabling
/// `fma` only lets explicit `mul_add`s use the instruction, and there are
/// none in the renderer); the wider features give VEX three-operand forms,
/// `tzcnt`/`blsr` in the bit loops and fewer moves (table1, instructions
/// per frame: see BENCHMARKS.md), and the run tests take four rows an
/// instruction ([`lanes::AvxTests`]). Tested against the baseline build by
/// `wide_isa_renders_the_baseline_image`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
fn render_band_v3(
    frame: &FrameSetup,
    opts: FastOptions,
    first: u32,
    columns: u32,
    target: &mut BandTarget,
    scratch: &mut BandScratch,
    tests: lanes::AvxTests,
) -> RenderStats {
    let none = EyeLeaves::default();
    render_band_body::<_, false>(frame, opts, (first, columns), target, scratch, tests, &none)
}

/// [`render_band_v3`] for a frame with leaves holding the eye, `eye`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
fn render_band_v3_eye(
    frame: &FrameSetup,
    opts: FastOptions,
    band: (u32, u32),
    target: &mut BandTarget,
    scratch: &mut BandScratch,
    tests: lanes::AvxTests,
    eye: &EyeLeaves,
) -> RenderStats {
    render_band_body::<_, true>(frame, opts, band, target, scratch, TiesFirst(tests), eye)
}

/// Renders columns `first .. first + columns` (`band`) with the run
/// tests `tests` (inlined into each build of [`render_band`]); with `EYE`,
/// the leaves holding the eye `eye` first (`EyeLeaves`), else `eye` is
/// unread and nothing of it is built.
#[inline(always)]
fn render_band_body<L: RunTests, const EYE: bool>(
    frame: &FrameSetup,
    opts: FastOptions,
    (first, columns): (u32, u32),
    target: &mut BandTarget,
    scratch: &mut BandScratch,
    tests: L,
    eye: &EyeLeaves,
) -> RenderStats {
    let proj: &Projection = &frame.scene.projection;
    let h = proj.height as usize;
    let sun = frame.sun_camera;
    let min_t = frame.scene.options.min_transmittance;
    let slices = &proj.columns()[first as usize..(first + columns) as usize];
    let (edge0, edge1) = (slices[0], slices[slices.len() - 1]);
    let mut stats = RenderStats::default();
    let started = std::time::Instant::now();

    let BandLayout {
        stride,
        pixels: n_pixels,
        words,
        blocks,
    } = scratch.start_band(columns as usize, h);
    let mut px = BandPixels {
        tests,
        hits: &mut scratch.hits[..n_pixels],
        saturation: &mut scratch.saturation[..n_pixels],
        product: &mut scratch.product[..n_pixels],
        block_max: &mut scratch.block_max,
        blocks,
        touched: &mut scratch.touched,
        stride,
        words,
        // Lists are cut at the early exit only with occlusion on; otherwise
        // a threshold no product of transmittances (≥ 0) reaches.
        cut_below: if opts.occlusion && min_t > 0.0 {
            min_t
        } else {
            -1.0
        },
        occlusion: opts.occlusion,
        batch: HitBatch {
            hits: &mut scratch.batch,
            len: 0,
        },
    };
    // The queue's keys range over the roots' bounds: from the nearest
    // entry bound to the farthest exit.
    let (mut near, mut far) = (f64::INFINITY, 0.0f64);
    for cloud in frame.clouds.iter() {
        near = near.min(entry_bound(&cloud.root));
        far = far.max(cloud.root.center.length() + cloud.root.bound());
    }
    let queue = &mut scratch.queue;
    queue.reset(near, far);
    for (ci, cloud) in frame.clouds.iter().enumerate().rev() {
        stats.spheres_tested += 1;
        if band_meets(&edge0, &edge1, cloud.root.center, cloud.root.bound()) {
            queue.push_on_screen::<L>(proj, ci as u32, cloud.root);
        }
    }
    if EYE {
        // After the roots, so that they come first (`EyeLeaves`).
        eye.queue_meeting::<L>(proj, (&edge0, &edge1), queue);
    }
    // Leaves of more than this angular radius (2.5 px) are queued like
    // nodes: their order matters more than the queue's cost. Table1
    // (interleaved rounds, session 9): level 8's leaves (~3.5 px) queued
    // compute 7.4% fewer hits (508 → 471 k) and take 0.92 (two threads) /
    // 0.945 (one) of the time they took rendered at their parent's turn
    // (the 4 px of sessions 3–8, chosen by instructions: level 8 +1.5%
    // then); queued from 2 px, 0.92–0.95 on one thread but 1.01–1.03 on
    // two; level 10's ~1.4 px leaves queued compute 7% fewer hits but
    // take 1.2× as long. From 2.5 px rather than 3 (the rest of level
    // 8's leaves, the farther ones, queued too), on the AMD EPYC by
    // trial (session 21, 100 and 150 pairs): level 8 0.979–0.987 (one
    // thread) and 0.981–0.984 (two), level 10, LOD and 1920×1080 even;
    // from 2 px against 2.5, even.
    let queued_leaf_angle = queued_leaf_angle(proj);
    let radius_of =
        |cloud: u32, level: u32| frame.clouds[cloud as usize].radius_by_level[level as usize];
    while let Some((cloud, s, rect)) = queue.pop(radius_of) {
        // The kept child offsets of the node likely taken next, on their
        // way into the cache while this one is rendered: read when that
        // node is taken, they missed the cache (8 MiB of them, by parent
        // index, while nodes come by depth), and their read was 3.5% of
        // level 10's frame. Table1, `bench --trial-pairs`, session 15:
        // level 10 0.98, level 8 0.987, level 6 and LOD even.
        if let Some((next_cloud, next_index)) = queue.peek() {
            if let Some(p) = frame.clouds[next_cloud as usize]
                .generator
                .kept_offsets_at(next_index)
            {
                // Sixty bytes: two lines at most.
                prefetch(p);
                prefetch(p.cast::<u8>().wrapping_add(59));
            }
        }
        // The queue's key (`BucketQueue` keeps nodes only).
        let key = entry_bound(&s);
        let ci = cloud as usize;
        let band = Band {
            frame,
            slices,
            first,
            sun,
            cloud: ci,
        };
        let leaf = frame.is_leaf(ci, &s);
        // A leaf holding the eye is culled where the eye's leaves before it
        // have saturated a pixel (`EyeLeaves::key_of`).
        let key = if EYE && leaf {
            eye.key_of(cloud, s.index, key)
        } else {
            key
        };
        let Some((cols, rows)) = band.open_in_rect(&mut px, &mut stats, &s, key, rect, leaf) else {
            continue;
        };
        if leaf {
            render_leaf(&band, &mut px, cols, rows, (key, &s), &mut stats);
            continue;
        }
        // Small leaf children are rendered at once; the others wait in
        // the queue.
        let mut leaves = [(0.0f64, s); 5];
        let mut n = 0;
        for child in frame.children(ci, &s) {
            stats.spheres_tested += 1;
            if band_meets(&edge0, &edge1, child.center, child.bound()) {
                if frame.is_leaf(ci, &child)
                    && child.radius < queued_leaf_angle * child.center.length()
                {
                    leaves[n] = (entry_bound(&child), child);
                    n += 1;
                } else if EYE && frame.is_leaf(ci, &child) && eye.holds(cloud, child.index) {
                    // Queued before the descent (`EyeLeaves`).
                } else {
                    // The rectangle now, while the five children's
                    // chains overlap, rather than on the critical path
                    // when the node is taken.
                    queue.push_on_screen::<L>(proj, cloud, child);
                }
            }
        }
        let leaves = &mut leaves[..n];
        // In a group the leaves are not sorted: column by column, order
        // changes only a few hits (table1 level 10 +3% hits, −1.5%
        // instructions; wall 0.97–0.98, LOD even, 9 rounds).
        // Under a parent one run of rows tall, the leaves are rendered
        // together over the parent's rectangle, column by column: its
        // columns are slice-tested per leaf anyway, one run per column
        // costs what a leaf's own would, and the leaf's rectangle and cull
        // scan (as dear as rendering it) are skipped; the run test still
        // skips saturated pixels. Taller parents: each leaf on its own.
        if rows.1 - rows.0 < ROW_LANES as u32 {
            render_leaf_group(&band, &mut px, cols, rows, leaves, &mut stats);
            continue;
        }
        // Taller parents: each leaf on its own, nearest first.
        sort_leaves(leaves);
        for &(key, leaf) in leaves.iter() {
            let Some(rect) = proj.screen_rect(leaf.center, leaf.bound(), L::ROUND_INSTRUCTIONS)
            else {
                continue;
            };
            let Some((cols, rows)) = band.open_in_rect(&mut px, &mut stats, &leaf, key, rect, true)
            else {
                continue;
            };
            render_leaf(&band, &mut px, cols, rows, (key, &leaf), &mut stats);
        }
    }

    // Everything is found: composite each pixel's list front to back.
    let descended = std::time::Instant::now();
    stats.descend_ns = (descended - started).as_nanos() as u64;
    // Pixels not hit now are cleared unless the frame buffer knows them
    // clear already; from now on it knows every such pixel clear, and the
    // hit ones (written below) not.
    // Words by column and word of the column (`w / words` and `w % words`
    // took two divisions a word: most of an empty frame's band time).
    let column_words = (0..columns as usize).flat_map(|cl| (0..words).map(move |k| (cl, k)));
    for (cl, k) in column_words.clone() {
        let (w, row0) = (cl * words + k, k * 64);
        // The rows of this word inside the image.
        let rows = if h - row0 >= 64 {
            u64::MAX
        } else {
            (1u64 << (h - row0)) - 1
        };
        let clear = rows & !px.touched[w];
        let mut stale = clear & !target.known_clear[w];
        while stale != 0 {
            let j = row0 + stale.trailing_zeros() as usize;
            stale &= stale - 1;
            target.write(cl, j, ([0.0; 4], f32::INFINITY));
        }
        target.known_clear[w] = clear;
    }
    for (cl, k) in column_words {
        // Band column and first row of this word of touched bits.
        let (w, row0) = (cl * words + k, k * 64);
        let mut bits = px.touched[w];
        while bits != 0 {
            let j = row0 + bits.trailing_zeros() as usize;
            let k = cl * stride + j;
            bits &= bits - 1;
            // The list two touched pixels on, into the cache while this
            // one is composited (see `prefetch`).
            let ahead = bits & bits.wrapping_sub(1);
            if ahead != 0 {
                prefetch(px.hits[cl * stride + row0 + ahead.trailing_zeros() as usize].as_ptr());
            }
            let mut acc = PixelAccumulator::default();
            if px.saturation[k] == f64::INFINITY {
                sort_hits(&mut px.hits[k]);
                for hit in px.hits[k].iter() {
                    stats.hits_composited += 1;
                    if acc.add(hit, &frame.scene.shading, min_t) {
                        break;
                    }
                }
            } else {
                // Saturated: sorted and cut at the hit where the product
                // first reaches min_t (`BandPixels::insert`), which is
                // where `add` would exit.
                acc.add_saturated(&px.hits[k], &frame.scene.shading, min_t);
                stats.hits_composited += px.hits[k].len() as u64;
            }
            px.hits[k].clear();
            px.saturation[k] = f64::INFINITY;
            px.product[k] = 1.0;
            target.write(cl, j, acc.resolve());
        }
    }
    scratch.clean_stride = stride;
    stats.composite_ns = descended.elapsed().as_nanos() as u64;
    stats
}

/// The angular radius from which a leaf is queued like a node rather
/// than rendered at its parent's turn: 2.5 pixels (see the descent loop).
#[inline]
fn queued_leaf_angle(proj: &Projection) -> f64 {
    2.5 * proj.pixel_angle()
}

/// Asks the cache for the line at `p`, without waiting for it: the next
/// node's kept child offsets (see the descent loop), and lists in the
/// flush. The flush reads each touched pixel's list once, from wherever
/// its heap block is:
/// at 1920×1080 a band's lists outgrow the L2 cache, and the first read
/// of each list was 60% of the frame's simulated L2 read misses; the
/// compositing loop's early exit mispredicts, so the out-of-order core
/// rarely reaches the next pixel's miss by itself.
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint that never faults and never changes
    // memory or registers, whatever the address (an empty list's dangling
    // pointer included); SSE, which it needs, is part of the x86-64
    // baseline. Every render test runs through it.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p.cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default band width: multiples of 8 columns under the pixel
    /// budget, 32 at 600 rows and 16 at 1080, 8 for the tallest images
    /// and 64 for the flattest.
    #[test]
    fn band_width_follows_the_image_height() {
        assert_eq!(band_width_for(600), 32);
        assert_eq!(band_width_for(1080), 16);
        assert_eq!(band_width_for(480), 40);
        assert_eq!(band_width_for(16384), 8);
        assert_eq!(band_width_for(1), 64);
        assert_eq!(band_width_for(0), 64);
        for h in 1..5000 {
            let bw = band_width_for(h);
            assert!(bw.is_multiple_of(8) && (8..=64).contains(&bw), "{h}: {bw}");
            assert!(bw == 8 || bw * h <= BAND_PIXELS, "{h}: {bw}");
            assert!(bw == 64 || (bw + 8) * h > BAND_PIXELS, "{h}: {bw}");
        }
    }

    /// A scratch left by a band that never finished (lists full,
    /// saturation depths and products changed, `clean_stride` 0) starts
    /// the next band as a new one does; a clean one keeps its memory.
    #[test]
    fn unfinished_band_scratch_starts_clean() {
        let (columns, h) = (3, 20);
        let mut fresh = BandScratch::default();
        fresh.start_band(columns, h);
        let mut left = BandScratch::default();
        left.start_band(columns, h);
        let hit = Hit::new(1.0, 0.5, 0.0);
        for px in [0, 5, h + ROW_LANES + 3] {
            left.hits[px].push(hit);
            left.saturation[px] = 1.0;
            left.product[px] = 0.5;
        }
        left.touched[1] = 0b101;
        left.block_max[2] = 0.0;
        // `clean_stride` is still 0: the band never reached its flush.
        left.start_band(columns, h);
        assert!(left.hits.iter().all(Vec::is_empty), "stale hits kept");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&left.saturation), bits(&fresh.saturation));
        assert_eq!(bits(&left.product), bits(&fresh.product));
        assert_eq!(left.touched, fresh.touched);
        assert_eq!(bits(&left.block_max), bits(&fresh.block_max));
        // The padding below the last row is closed, every pixel open.
        let stride = h + ROW_LANES;
        assert!(left.saturation[..h].iter().all(|&s| s == f64::INFINITY));
        assert!(left.saturation[h..stride]
            .iter()
            .all(|&s| s == f64::NEG_INFINITY));
        // A flushed band's scratch is trusted: nothing is reset wholesale.
        left.clean_stride = stride;
        left.product[4] = 0.25;
        left.start_band(columns, h);
        assert_eq!(left.product[4], 0.25, "a clean scratch is not reset");
    }

    /// The table1 scene, 800×600, at level 8 (leaves one run tall) and
    /// level 6 (leaves about 23 rows tall), every leaf's hits batched; the
    /// test build's batch of 16 is stored mid-leaf whenever a leaf has
    /// over 8 hits (a level-6 leaf, every few runs; at smaller sizes level
    /// 8's leaves go in groups, unbatched): the fast image is the classic
    /// one to SPEC section 5's tolerance, pixel by pixel, and covers the
    /// cloud; without occlusion it stores exactly the classic renderer's
    /// number of hits. A hit lost or stored at the wrong pixel by the
    /// batch shows here (dropping each batch's last hit fails it).
    #[test]
    fn batched_leaves_render_the_classic_image() {
        for level in [8, 6] {
            let (scene, pose) = crate::scene::Scene::table1(level, 800, 600);
            let frame = scene.frame(pose, 0.0);
            let (fast, stats) = render(&frame, FastOptions::default());
            let mut classic = FrameBuffer::new(0, 0);
            let classic_stats =
                crate::classic::render_into(&frame, Isa::Detect, Workers::Current, &mut classic);
            // Without occlusion every chord is computed and stored: exactly
            // the classic renderer's count.
            let all = FastOptions {
                occlusion: false,
                ..FastOptions::default()
            };
            let (_, all_stats) = render(&frame, all);
            assert_eq!(all_stats.hits_computed, classic_stats.hits_computed);
            let mut covered = 0;
            for (k, (a, b)) in fast.rgba().iter().zip(classic.rgba()).enumerate() {
                assert!(
                    (a[3] - b[3]).abs() <= 1e-4,
                    "level {level} pixel {k}: alpha {a:?} vs {b:?}"
                );
                for ch in 0..3 {
                    assert!(
                        (a[ch] - b[ch]).abs() <= 1e-3,
                        "level {level} pixel {k}: {a:?} vs {b:?}"
                    );
                }
                covered += (b[3] > 0.0) as usize;
            }
            assert!(
                covered > 5_000,
                "level {level}: the cloud covers {covered} pixels"
            );
            assert!(stats.hits_computed > 50_000, "level {level}: {stats:?}");
        }
    }
}
