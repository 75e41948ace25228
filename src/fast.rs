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

use crate::camera::{lane_run, ColumnSlice, Projection, ROW_LANES};
use crate::composite::{hit_order, sort_hits, FrameBuffer, Hit, PixelAccumulator};
use crate::cpu::Isa;
use crate::lanes::{self, BaselineTests, RunTests, SliceSphere};
use crate::model::Sphere;
use crate::render::Workers;
use crate::scene::{FrameSetup, RenderStats};
use std::cell::RefCell;
use std::cmp::Reverse;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The switch of a change under trial: code being measured reads it
/// (once per band, or per leaf) and takes the new way when it is on;
/// `cloudslice bench --trial-pairs N` flips it frame by frame and prints
/// the ratio ([`crate::bench::BenchArgs::trial_pairs`]). Off outside a
/// trial; nothing in a landed change reads it (a trial ends by keeping
/// one way), so that it never changes an image.
pub static TRIAL: AtomicBool = AtomicBool::new(false);

/// Tuning of the fast renderer. Neither field changes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FastOptions {
    /// Columns per band (the parallel unit and the unit of tree descent);
    /// `None`: [`band_width_for`] the image's height.
    pub band_width: Option<u32>,
    /// Skip hits and subtrees that the early exit would throw away.
    pub occlusion: bool,
}

/// Pixels a band of [`band_width_for`] holds at most.
pub const BAND_PIXELS: u32 = 18_000;

/// The default band width for an image `height` rows tall: the widest
/// multiple of 8 columns whose band holds at most [`BAND_PIXELS`] pixels
/// (8 at the least, 64 at the most): 24 columns at 600 rows, 16 at 1080.
///
/// A band's per-pixel state (list header, saturation depth, product: 40
/// bytes a pixel, and the lists' hits) is what its thread works in; kept
/// near the L2 cache's size, it stays there. Table1, measured within one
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

/// Spheres taller than this many rows get exact per-column row ranges
/// (seed step 4). Below, the bounding rows in runs of [`ROW_LANES`] with
/// the lane test are cheaper than the exact range's square root and
/// divisions (table1, 1 thread: from 12 to 64 rows, level 6 28 -> 22 ms,
/// level 8 unchanged; exact rows everywhere made level 8 78 ms against 61).
/// The exact rows stay for large spheres, where a rectangle wastes up to
/// 1 − π/4 of its runs.
const EXACT_ROWS_ABOVE: u32 = 64;

/// Hits a pixel's list has room for from the start ([`BandScratch`]).
/// Grown from empty as hits came (4, then 8 …), each list sat wherever
/// the allocator had room then; made at once in pixel order, neighbouring
/// pixels' lists lie side by side. Table1, interleaved runs of two
/// binaries (session 15): level 6 0.95–0.97, level 10 0.96–0.98,
/// 1920×1080 0.98–0.99, level 8 even; 16 read level 6 1.015–1.026 and
/// level 8 0.985 against 8. Peak memory: 4.6 MB a thread more at 800×600
/// (level 10 52.8 → 58.2 MiB).
const LIST_ROOM: usize = 8;

/// Block bounds a column's cull scan compares with a key at once
/// ([`covers_open_pixel`]): one AVX register. Eight read level 6 1.012 /
/// 1.018 (two / one thread) and 1920×1080 1.019 against four (`bench
/// --trial-pairs`, session 17).
const BLOCK_CHUNK: usize = 4;

/// Per-thread scratch, reused from band to band and frame to frame. Pixels
/// are column-major within the band (`column * H + row`).
#[derive(Default)]
struct BandScratch {
    queue: BucketQueue,
    hits: Vec<Vec<Hit>>,
    saturation: Vec<f64>,
    product: Vec<f64>,
    block_max: Vec<f64>,
    touched: Vec<u64>,
    batch: Vec<PendingHit>,
    /// The column stride `saturation` and `product` are clean for (every
    /// pixel open, every product 1, the padding closed); 0 when unknown.
    clean_stride: usize,
}

/// How a band's per-pixel arrays are laid out (see [`BandPixels`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct BandLayout {
    /// Column stride of the pixel arrays: the rows and a run of padding.
    stride: usize,
    /// Pixels of the band's arrays, padding included.
    pixels: usize,
    /// `u64` words of touched bits a column.
    words: usize,
    /// Blocks of [`ROW_LANES`] rows a column.
    blocks: usize,
}

impl BandLayout {
    /// The layout of a band of `columns` columns of `h` rows.
    #[inline(always)]
    fn new(columns: usize, h: usize) -> Self {
        let stride = h + ROW_LANES;
        BandLayout {
            stride,
            pixels: columns * stride,
            words: h.div_ceil(64),
            blocks: h.div_ceil(ROW_LANES),
        }
    }
}

impl BandScratch {
    /// Makes the scratch ready for a band of `columns` columns of `h`
    /// rows, and gives its layout: every pixel open, with an empty list
    /// and a product of 1, no pixel touched. Saturation depths, products and lists are left
    /// clean by the last band's flush, which resets the pixels it
    /// composited (no other pixel changes): only a new column layout, a
    /// wider band, or a band that never finished (`clean_stride` 0: a
    /// panic unwound through it, leaving its lists full) resets them all.
    /// Inlined, so that the band loop knows the lengths set here (out of
    /// line, level 8 took 2 M more instructions a frame).
    #[inline(always)]
    fn start_band(&mut self, columns: usize, h: usize) -> BandLayout {
        let layout = BandLayout::new(columns, h);
        let (stride, n_pixels) = (layout.stride, layout.pixels);
        if self.hits.len() < n_pixels {
            // Every list made with room for `LIST_ROOM` hits, in pixel
            // order, so that the allocator carves them one after another
            // from fresh memory: a column's lists are neighbours, as a
            // leaf's hits come down its columns.
            self.hits
                .resize_with(n_pixels, || Vec::with_capacity(LIST_ROOM));
        }
        if self.clean_stride != stride || self.saturation.len() < n_pixels {
            self.hits.iter_mut().for_each(Vec::clear);
            self.saturation.clear();
            self.saturation.resize(n_pixels, f64::INFINITY);
            for col in self.saturation.chunks_exact_mut(stride) {
                col[h..].fill(f64::NEG_INFINITY);
            }
            self.product.clear();
            self.product.resize(n_pixels, 1.0);
        }
        // Unclean until this band's flush has run.
        self.clean_stride = 0;
        self.touched.clear();
        self.touched.resize(columns * layout.words, 0);
        self.batch.resize(BATCH, PendingHit::default());
        self.block_max.clear();
        // Room for a last chunk of `BLOCK_CHUNK` bounds read from any block
        // of the last column (`covers_open_pixel`).
        self.block_max
            .resize(columns * layout.blocks + BLOCK_CHUNK, f64::INFINITY);
        layout
    }
}

thread_local! {
    static SCRATCH: RefCell<BandScratch> = RefCell::new(BandScratch::default());
}

/// The pixels of one band being rendered. Per-pixel arrays are
/// column-major with a padded column stride (`column * stride + row`,
/// `stride = H + ROW_LANES`) so that any [`ROW_LANES`] rows from a real row
/// load as one run; padding pixels are never touched.
struct BandPixels<'a, L: RunTests> {
    /// The run tests of the build that runs.
    tests: L,
    /// Per pixel: the hits that can still be composited (see [`Self::insert`]).
    hits: &'a mut [Vec<Hit>],
    /// Per pixel: entry of the hit at which the list saturates (infinity
    /// while it does not; minus infinity in the padding, so that no lane
    /// there is ever open). Nothing entering beyond it can matter.
    saturation: &'a mut [f64],
    /// Per pixel: `Π T'` over its list (meaningful while not saturated).
    product: &'a mut [f64],
    /// Per column and aligned block of [`ROW_LANES`] rows: an upper bound of
    /// the block's saturation depths, so that a closed block is skipped in
    /// one compare. Saturation depths only fall, so a stale value stays a
    /// bound; [`covers_open_pixel`] refreshes a block when it reads it.
    block_max: &'a mut [f64],
    blocks: usize,
    /// One bit per pixel that holds hits; `words` u64 a column.
    touched: &'a mut [u64],
    stride: usize,
    words: usize,
    /// The product of `T'` at which a list saturates and is cut: the early
    /// exit's `min_t` with occlusion on, else −1, which no product of
    /// transmittances (≥ 0) reaches, so lists are only collected.
    cut_below: f64,
    occlusion: bool,
    /// Hits of the leaf being rendered, computed and not yet stored
    /// ([`HitBatch`]).
    batch: HitBatch<'a>,
}

/// The hits of one leaf, computed and waiting to be stored: a leaf's hit
/// arithmetic (a chain of about a hundred cycles: square root, division,
/// `exp`) is done for all its columns before any of its hits goes into a
/// pixel list, whose branches depend on the hit's values and mispredict
/// often. Stored at once, the chains of many columns overlap; interleaved,
/// each mispredict in a store waited for its hit's chain and discarded
/// the work behind it. A leaf never meets one pixel twice, so storing its
/// hits later changes nothing it tests (its runs' occlusion tests read
/// other pixels): the same hits, counters and image.
///
/// Used for every leaf rendered on its own. Leaves one run of rows tall
/// (level 8's), whose columns are one run each: level 8 two threads 0.95,
/// 1920×1080 0.95–0.96 (interleaved A/B, 11 rounds, session 6, with room
/// for 64 hits). Taller leaves (level 6's, about 23 rows) were left to
/// store as they went while the batch held 64 hits: a leaf of theirs
/// computes about 200, so it overflowed every few columns and level 6
/// read +2–5% (sessions 6 and 11). With room for 512, a whole leaf's
/// chains overlap before its first store: table1 level 6 0.947–0.965,
/// 1920×1080 0.966–0.977, level 10 with level of detail 0.964–0.965
/// (`bench --trial-pairs`, session 14; 256 read 1.008 against 512 at
/// level 6, 2048 even).
///
/// Not used for a [`render_leaf_group`]'s leaves, which may meet one pixel
/// between them: batched at the group's end, level 10 read 1.006 (1.034
/// with the batch stored only when full), as a batch of quads did.
struct HitBatch<'a> {
    hits: &'a mut [PendingHit],
    len: usize,
}

impl HitBatch<'_> {
    /// Writes the hit `(entry, T', sun cosine)` of band column `cl`, row
    /// `row` in the slot after the batch's hits, without counting it: the
    /// caller adds it to `len` (or, for a lane that missed, not).
    #[inline(always)]
    fn write(&mut self, cl: usize, row: usize, (entry, transmittance, cos_sun): (f64, f64, f64)) {
        self.hits[self.len] = PendingHit {
            cl: cl as u32,
            row: row as u32,
            entry,
            transmittance,
            cos_sun,
        };
    }
}

/// One hit in a [`HitBatch`]: band column, row, and the hit's values.
#[derive(Clone, Copy, Debug, Default)]
struct PendingHit {
    cl: u32,
    row: u32,
    entry: f64,
    transmittance: f64,
    cos_sun: f64,
}

/// Capacity of a [`HitBatch`] (16 KiB, in L1): room for 128 quads. The
/// unit tests' build takes 16, so that leaves overflow it mid-leaf often
/// (`batched_leaves_render_the_classic_image`).
const BATCH: usize = if cfg!(test) { 16 } else { 512 };

/// Runs of a taller leaf's column whose candidate rows are gathered into
/// one mask ([`LeafLanes::batch_candidates`]): 64 rows, a `u64`. The unit
/// tests' build takes one run, so that chunks end mid-column and the
/// batch of 16 is stored between them.
const CHUNK_RUNS: usize = if cfg!(test) { 1 } else { 8 };

impl<L: RunTests> BandPixels<'_, L> {
    /// The saturation depths of the run of [`ROW_LANES`] rows from row
    /// `j` of band column `cl` (into the padding below the last row). Cut
    /// from the column's slice, not from one offset into the whole array:
    /// so written, the run's bounds checks fold away (level 8 +3 M
    /// instructions a frame the other way).
    #[inline]
    fn saturation_run(&self, cl: usize, j: usize) -> &[f64; ROW_LANES] {
        self.saturation[cl * self.stride..(cl + 1) * self.stride][j..j + ROW_LANES]
            .try_into()
            .unwrap()
    }

    /// Adds a hit to pixel (cl, j), unless it enters behind the pixel's
    /// saturation depth. Until the pixel saturates its list is kept
    /// unsorted, with the product of all its `T'` (order does not matter
    /// for whether it can saturate); once that product reaches
    /// `cut_below` the list is sorted, cut after the hit at which the
    /// sorted prefix product first reaches it (exactly the product
    /// compositing will form, in the same order), and from then on kept
    /// sorted.
    #[inline(always)]
    fn insert(&mut self, cl: usize, j: usize, hit: Hit) {
        let px = cl * self.stride + j;
        let saturation = self.saturation[px];
        // Nothing entering behind the saturation depth can be composited.
        if hit.entry > saturation {
            return;
        }
        let list = &mut self.hits[px];
        // Mark the pixel on its first hit only (a list never empties before
        // the flush: a cut keeps the saturating hit).
        if list.is_empty() {
            self.touched[cl * self.words + j / 64] |= 1 << (j % 64);
        }
        if saturation != f64::INFINITY {
            // Saturated lists are sorted and end at their saturating hit.
            // One pass: the hit's place (after every hit before it,
            // counted without an early exit) and the product of the hits
            // in front of it, in compositing order (times 1 for the rest:
            // exact, so the product is the one compositing will form).
            let mut at = 0;
            let mut t = 1.0;
            for h in list.iter() {
                let before = h.before(&hit);
                at += before as usize;
                t *= if before { h.transmittance } else { 1.0 };
            }
            t *= hit.transmittance;
            // The new saturating hit: this one, or one of those behind it
            // (the old last one at the latest, as Π only fell).
            let mut keep = at;
            while t > self.cut_below && keep < list.len() {
                t *= list[keep].transmittance;
                keep += 1;
            }
            if t <= self.cut_below {
                list.truncate(keep);
                insert_by_swaps(list, at, hit);
                self.saturation[px] = list[keep].entry;
            } else {
                // Rounding in the new order left Π just above min_t: the
                // pixel is open again, and so is its block's bound.
                insert_by_swaps(list, at, hit);
                self.product[px] = t;
                self.saturation[px] = f64::INFINITY;
                self.block_max[cl * self.blocks + j / ROW_LANES] = f64::INFINITY;
            }
            return;
        }
        list.push(hit);
        self.product[px] *= hit.transmittance;
        if self.product[px] > self.cut_below {
            return;
        }
        // Saturated now: sort, then cut after the hit at which the sorted
        // prefix products (non-increasing) first reach min_t.
        sort_hits(list);
        let mut t = 1.0;
        let mut above = 0;
        for h in list.iter() {
            t *= h.transmittance;
            above += (t > self.cut_below) as usize;
        }
        if above == list.len() {
            // Rounding in another order kept it just above: not saturated.
            self.product[px] = t;
            return;
        }
        list.truncate(above + 1);
        self.saturation[px] = list[above].entry;
    }
}

/// `list.insert(at, hit)` without its call to `memmove`: a saturated
/// list holds a few hits (table1 level 6: 5), and moving them one by one
/// costs less than the call's dispatch on the size (see `rank_sort`'s
/// copy; the two together: level 6 0.99, level 8 0.994, level 10 even,
/// by `bench --trial-pairs`).
#[inline(always)]
fn insert_by_swaps(list: &mut Vec<Hit>, at: usize, hit: Hit) {
    let mut carry = hit;
    for h in &mut list[at..] {
        std::mem::swap(h, &mut carry);
    }
    list.push(carry);
}

/// The frame-buffer pixels one band owns, its columns of every row,
/// written in place by [`Self::write`], in parallel with the other bands,
/// with no copy.
///
/// It holds pointers into the frame's two planes rather than a slice per
/// row: splitting every row at band boundaries made 2 · H · bands slices
/// a frame (table1 at 1920×1080: 130 k, 2 MB), written before any band
/// could start and read back by the band's thread, 2 ms of serial setup
/// an 85 ms frame on this host (0.2–0.6 ms at 800×600).
///
/// Made only by [`BandTarget::split`], which gives each band a distinct
/// range of columns and borrows the planes mutably for `'a`; every write
/// is checked to lie in its band's columns and the image's rows. So no
/// two targets ever write one pixel, nothing else reads or writes the
/// planes while any target lives, and every write is in bounds: the
/// pointers are used as the slices they came from, split by columns.
/// `band_targets_write_each_pixel_once` checks it from threads, and
/// passes under Miri (`cargo +nightly miri test --lib band_targets`).
struct BandTarget<'a> {
    rgba: *mut [f32; 4],
    depth: *mut f32,
    /// Image width and height.
    width: usize,
    height: usize,
    /// The band's first column and its number of columns.
    first: usize,
    columns: usize,
    /// The band's columns of the frame's known-clear bits
    /// ([`FrameBuffer`]): `words` u64 a column, as `touched`.
    known_clear: &'a mut [u64],
    /// The planes' borrow, which the pointers stand for.
    planes: std::marker::PhantomData<(&'a mut [[f32; 4]], &'a mut [f32])>,
}

// SAFETY: a target's pointers reach only its own columns (checked in
// `write`), which no other target reaches, and the planes are mutably
// borrowed for its lifetime, so moving it to another thread lets that
// thread write pixels no other thread touches, as a `&mut` of disjoint
// parts would (`[f32; 4]` and `f32` are `Send`).
unsafe impl Send for BandTarget<'_> {}

impl<'a> BandTarget<'a> {
    /// The targets of bands `band_width` columns wide (the last one
    /// narrower) over the planes of a `width` × `height` frame, row-major,
    /// and their known-clear bits, `words` a column.
    fn split(
        (rgba, depth): (&'a mut [[f32; 4]], &'a mut [f32]),
        known_clear: &'a mut [u64],
        (width, height): (usize, usize),
        band_width: usize,
        words: usize,
    ) -> Vec<BandTarget<'a>> {
        assert!(rgba.len() == width * height && depth.len() == width * height);
        assert!(band_width > 0 && known_clear.len() == width * words);
        let (rgba, depth) = (rgba.as_mut_ptr(), depth.as_mut_ptr());
        known_clear
            .chunks_mut(band_width * words)
            .enumerate()
            .map(|(b, known_clear)| BandTarget {
                rgba,
                depth,
                width,
                height,
                first: b * band_width,
                columns: band_width.min(width - b * band_width),
                known_clear,
                planes: std::marker::PhantomData,
            })
            .collect()
    }

    /// Sets pixel (band column `cl`, row `j`) to `(rgba, depth)`.
    #[inline(always)]
    fn write(&mut self, cl: usize, j: usize, (rgba, depth): ([f32; 4], f32)) {
        assert!(
            cl < self.columns && j < self.height,
            "pixel outside the band"
        );
        let at = j * self.width + self.first + cl;
        // SAFETY: `at` is a pixel of this band's columns (asserted), inside
        // both planes of `width · height` pixels (asserted in `split`),
        // which stay mutably borrowed for `'a`; no other target reaches
        // this column (see the type's comment).
        unsafe {
            self.rgba.add(at).write(rgba);
            self.depth.add(at).write(depth);
        }
    }
}

/// Buckets of a [`BucketQueue`] over the roots' key range. Measured
/// frame by frame against 4096 (table1, two threads): 2048 level 6
/// 0.996, level 8 0.988, level 10 0.988 / 1.000, LOD 0.995, 1920×1080
/// 0.990; 1024 level 10 0.981 / 0.985 but LOD 1.008; 512 and 256 level
/// 10 1.008 and 1.08, 16384 1.01–1.02 everywhere. Coarser buckets walk
/// fewer empty ones and take more nodes last in first out, nearer the
/// node just expanded; too coarse, the front-to-back order goes.
const QUEUE_BUCKETS: usize = 2048;

/// The best-first queue of a band's descent: nodes (sphere, cloud and
/// screen rectangle) by entry bound, in [`QUEUE_BUCKETS`] buckets over the roots' key range (table1:
/// 1 m each, against level 9 nodes of ~8 m radius), last in first out within
/// a bucket. Keys never fall below the last one taken (a child's bound
/// sphere lies in its parent's, so its entry bound is not nearer), so a
/// cursor walks the buckets once per band: a push and a pop are a few
/// instructions, where the binary heap's sifts were ~13% of level 10's
/// time and mispredicted. Within a bucket the order is not by key, which
/// changes only which hits get computed (the image does not depend on the
/// order: occlusion culls only what is behind a saturated front), and is
/// the same on every run. Nodes stay in one arena for the band, 48 bytes
/// each: the sphere without its radius (its level gives it), its
/// rectangle, the bucket link, and cloud and level in one word; the key
/// is recomputed when a node is taken (stored, it measured even at
/// level 10, and once put the peak memory 5 MiB up). Level 10's peak
/// memory is mostly these arenas: 56-byte nodes read 58.7–60.0 MiB run
/// alone, these 57.4–58.1.
///
/// A node's screen rectangle is computed when it is pushed, not when it
/// is taken: pushed in the loop over a parent's five children, their
/// rectangles' square roots and divisions overlap, where taken one by one
/// each sat on the path to the node's cull test (table1, interleaved, 9
/// rounds: level 10 0.97 / 0.94, 1920×1080 0.97 / 0.96, level 8 0.99 /
/// 0.96, LOD even; against that, the 48-byte node: 1920×1080 0.95 /
/// 0.94, level 8 0.98 / 0.95, LOD 0.99 / 0.93, level 10 1.03 / 1.02). A
/// node off the image is never pushed.
#[derive(Default)]
struct BucketQueue {
    /// Per bucket: its last pushed node + 1 (0: empty).
    head: Vec<u32>,
    /// Every node pushed this band, with its bucket link.
    nodes: Vec<QueuedNode>,
    /// Key of bucket 0's start, and buckets per unit of key.
    origin: f64,
    scale: f64,
    /// No bucket below this one holds a node.
    cursor: usize,
    /// No bucket above this one holds a node: an emptied queue is known
    /// at once, not after a scan of the buckets left (every band's last
    /// pop scanned up to all 4096: a quarter of an empty frame's time).
    last: usize,
}

/// A node in a [`BucketQueue`].
#[derive(Clone, Copy)]
struct QueuedNode {
    /// The sphere, but for its radius, which its level gives
    /// ([`crate::scene::FrameCloud::radius_by_level`]).
    center: glam::DVec3,
    index: u64,
    /// Its screen rectangle (columns, rows: first and last).
    rect: [u16; 4],
    /// The node pushed into its bucket before it + 1 (0: none).
    next: u32,
    /// `cloud · 16 + level` (levels are at most 12: `config`).
    cloud_level: u32,
}

/// A sphere's screen rectangle: (columns, rows), inclusive
/// ([`Projection::screen_rect`]).
type ScreenRect = ((u32, u32), (u32, u32));

impl BucketQueue {
    /// Empties the queue for keys from `near` to `far`.
    fn reset(&mut self, near: f64, far: f64) {
        // Only buckets up to `last` can hold a node (none does once the
        // queue is drained, but a band may have stopped early).
        if self.head.len() == QUEUE_BUCKETS {
            self.head[..=self.last].fill(0);
        } else {
            self.head.clear();
            self.head.resize(QUEUE_BUCKETS, 0);
        }
        self.last = 0;
        self.nodes.clear();
        self.origin = if near.is_finite() { near } else { 0.0 };
        let span = far - self.origin;
        self.scale = if span > 0.0 {
            (QUEUE_BUCKETS - 1) as f64 / span
        } else {
            0.0
        };
        self.cursor = 0;
    }

    /// Adds `sphere` of cloud `cloud` with entry bound `key` and screen
    /// rectangle `rect`, kept in `u16`s (images are at most 16384 pixels
    /// a side: `config`'s `image.width` / `image.height`). Inlined by
    /// force: left to the compiler it stayed a call, 5% of level 10's
    /// time (level 10 −2.5% instructions, wall 0.98, 9 rounds).
    #[inline(always)]
    fn push(&mut self, key: f64, cloud: u32, sphere: Sphere, ((i0, i1), (j0, j1)): ScreenRect) {
        // Clamped into the range, and never behind the cursor (which a
        // key at or beyond the last one taken cannot be, but rounding
        // must not lose a node).
        let b = (((key - self.origin) * self.scale) as usize).clamp(self.cursor, QUEUE_BUCKETS - 1);
        debug_assert!(i1.max(j1) <= u16::MAX as u32, "rectangle past u16");
        debug_assert!(
            sphere.level < 16 && cloud < 1 << 28,
            "level or cloud past the packing"
        );
        self.nodes.push(QueuedNode {
            center: sphere.center,
            index: sphere.index,
            rect: [i0 as u16, i1 as u16, j0 as u16, j1 as u16],
            next: self.head[b],
            cloud_level: cloud << 4 | sphere.level,
        });
        self.head[b] = self.nodes.len() as u32;
        self.last = self.last.max(b);
    }

    /// [`Self::push`] of `sphere` with its entry bound and its screen
    /// rectangle in `proj` (made by round instructions when the build has
    /// them, [`RunTests::ROUND_INSTRUCTIONS`]); a sphere off the image is
    /// not queued.
    #[inline(always)]
    fn push_on_screen<L: RunTests>(&mut self, proj: &Projection, cloud: u32, sphere: Sphere) {
        if let Some(rect) = proj.screen_rect(sphere.center, sphere.bound(), L::ROUND_INSTRUCTIONS) {
            self.push(entry_bound(&sphere), cloud, sphere, rect);
        }
    }

    /// The cloud and index of the node [`Self::pop`] would take next if
    /// nothing were pushed before it, when it is in the cursor's bucket
    /// (`None` otherwise: an empty bucket is not looked past).
    #[inline(always)]
    fn peek(&self) -> Option<(u32, u64)> {
        let top = *self.head.get(self.cursor)?;
        (top != 0).then(|| {
            let node = &self.nodes[top as usize - 1];
            (node.cloud_level >> 4, node.index)
        })
    }

    /// The node of least bucket, last pushed first, as (cloud, sphere,
    /// rectangle);
    /// `None` when empty (the cursor then rests on the last bucket that
    /// held a node, where later pushes behind it go).
    #[inline]
    fn pop(&mut self, radius_of: impl Fn(u32, u32) -> f64) -> Option<(u32, Sphere, ScreenRect)> {
        loop {
            let top = self.head[self.cursor];
            if top != 0 {
                let node = self.nodes[top as usize - 1];
                self.head[self.cursor] = node.next;
                let [i0, i1, j0, j1] = node.rect.map(u32::from);
                let (cloud, level) = (node.cloud_level >> 4, node.cloud_level & 15);
                let sphere = Sphere {
                    index: node.index,
                    level,
                    center: node.center,
                    radius: radius_of(cloud, level),
                };
                return Some((cloud, sphere, ((i0, i1), (j0, j1))));
            }
            if self.cursor >= self.last {
                return None;
            }
            self.cursor += 1;
        }
    }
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
    let bw = opts
        .band_width
        .unwrap_or_else(|| band_width_for(h))
        .clamp(1, w);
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
    let stats = crate::render::pull_each(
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
                )
            });
            costs[b].store(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
            stats
        },
    );
    schedule.cost_ns = costs.into_iter().map(AtomicU64::into_inner).collect();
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
/// `isa` allows, else for the baseline.
fn render_band(
    frame: &FrameSetup,
    opts: FastOptions,
    isa: Isa,
    first: u32,
    columns: u32,
    target: &mut BandTarget,
    scratch: &mut BandScratch,
) -> RenderStats {
    #[cfg(target_arch = "x86_64")]
    if let (true, Some(avx)) = (isa.wide(), lanes::AvxTests::detect()) {
        // SAFETY: `render_band_v3` only differs from the baseline in the
        // instructions it may use, and `Isa::wide` has just checked at
        // run time that this CPU has every feature it is compiled for.
        return unsafe { render_band_v3(frame, opts, first, columns, target, scratch, avx) };
    }
    render_band_body(frame, opts, first, columns, target, scratch, BaselineTests)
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
    render_band_body(frame, opts, first, columns, target, scratch, tests)
}

/// Renders columns `first .. first + columns` with the run tests `tests`
/// (inlined into each build of [`render_band`]).
#[inline(always)]
fn render_band_body<L: RunTests>(
    frame: &FrameSetup,
    opts: FastOptions,
    first: u32,
    columns: u32,
    target: &mut BandTarget,
    scratch: &mut BandScratch,
    tests: L,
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
    let queued_leaf_angle = 2.5 * proj.pixel_angle();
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

/// What rendering a leaf in a band needs besides its pixels: the frame,
/// the band's slices (its first column `first`), the sun in camera space,
/// and the leaf's cloud.
#[derive(Clone, Copy)]
struct Band<'a> {
    frame: &'a FrameSetup<'a>,
    slices: &'a [ColumnSlice],
    first: u32,
    sun: glam::DVec3,
    cloud: usize,
}

impl Band<'_> {
    /// The band rectangle (band columns, rows) of a subtree of bound `s`,
    /// entry bound `key` and screen rectangle `rect` with an open pixel in
    /// it, from its first column with one; `None` when it is off the band
    /// or every pixel it can reach is saturated in front of it (culled). A
    /// node (`leaf` false) one run tall is culled by each ray's own entry
    /// ([`Self::covers_open_ray`]), anything else by `key`
    /// ([`covers_open_pixel`]).
    #[inline(always)]
    fn open_in_rect<L: RunTests>(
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
fn widened_radius(r: f64, distance: f64) -> f64 {
    r * (1.0 + 1e-6) + 1e-11 * distance
}

/// Sorts a node's leaf children nearest first (entry bound, then index):
/// an insertion sort, as there are at most five.
#[inline]
fn sort_leaves(leaves: &mut [(f64, Sphere)]) {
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
fn render_leaf<L: RunTests>(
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
fn column_entry_bound(geo: &SliceSphere, widened_r2: f64) -> f64 {
    (geo.a * geo.a + geo.b * geo.b).sqrt() - (widened_r2 - geo.d2).sqrt()
}

/// Leaf children of one node whose band rectangle (`cl0..=cl1`, `rows`)
/// is at most one run of [`ROW_LANES`] rows tall, in child order: seed
/// steps 4–6 column by column for all of them, each column's run of ray
/// directions loaded once.
#[inline(always)]
fn render_leaf_group<L: RunTests>(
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
    /// The hits' tie-break order ([`hit_order`]).
    order: u64,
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
            order: hit_order(ci, s.index),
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
        let hit = Hit {
            entry,
            order: self.order,
            transmittance,
            cos_sun,
        };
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
fn covers_open_pixel<L: RunTests>(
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

    /// The default band width: multiples of 8 columns under the pixel
    /// budget, 24 at 600 rows and 16 at 1080, 8 for the tallest images
    /// and 64 for the flattest.
    #[test]
    fn band_width_follows_the_image_height() {
        assert_eq!(band_width_for(600), 24);
        assert_eq!(band_width_for(1080), 16);
        assert_eq!(band_width_for(480), 32);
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

    /// Every slot pushed comes out once, by bucket (keys of one bucket in
    /// push order reversed), keys out of range at the ends, a key behind
    /// the cursor at the cursor; a reset empties it; a range of one key
    /// keeps everything in bucket 0.
    #[test]
    fn bucket_queue_takes_slots_by_bucket() {
        // Level 10's peak memory is the band arenas of these.
        assert_eq!(std::mem::size_of::<QueuedNode>(), 48);
        // Node n is told apart by its sphere's index.
        let node = |n: u64| Sphere {
            index: n,
            level: 0,
            center: glam::DVec3::ZERO,
            radius: 1.0,
        };
        let take = |q: &mut BucketQueue| q.pop(|_, _| 1.0).map(|(_, s, _)| s.index);
        let mut q = BucketQueue::default();
        q.reset(100.0, 100.0 + (QUEUE_BUCKETS - 1) as f64);
        // One bucket a unit of key: 103.2 and 103.7 share bucket 3.
        let keys = [103.2, 150.0, 103.7, 50.0, 1e9, 101.0];
        for (n, &k) in keys.iter().enumerate() {
            q.push(k, 7, node(n as u64), ((0, 0), (0, 0)));
        }
        // `peek` names the node `pop` takes next while it is in the
        // cursor's bucket.
        assert_eq!(q.peek(), Some((7, 3)));
        let mut taken = vec![take(&mut q).unwrap(), take(&mut q).unwrap()];
        assert_eq!(q.peek(), None, "bucket 1 is empty");
        // The key below the range went to bucket 0 and came first; the
        // cursor is at bucket 1 now.
        assert_eq!(taken, [3, 5]);
        q.push(10.0, 7, node(6), ((0, 0), (0, 0))); // behind the cursor: taken next
        while let Some(n) = take(&mut q) {
            taken.push(n);
        }
        assert_eq!(taken, [3, 5, 6, 2, 0, 1, 4]);
        // Emptied, it still takes pushes (into its last bucket).
        q.push(120.0, 3, node(7), ((16383, 2), (3, 16383)));
        // The node comes back with its cloud and rectangle.
        assert_eq!(
            q.pop(|_, _| 1.0).map(|(c, s, rect)| (c, s.index, rect)),
            Some((3, 7, ((16383, 2), (3, 16383))))
        );
        assert_eq!(take(&mut q), None);
        q.reset(5.0, 5.0);
        assert_eq!(take(&mut q), None);
        q.reset(5.0, 5.0);
        q.push(5.0, 0, node(0), ((0, 0), (0, 0)));
        q.push(7.0, 0, node(1), ((0, 0), (0, 0)));
        assert_eq!(
            (take(&mut q), take(&mut q), take(&mut q)),
            (Some(1), Some(0), None)
        );
        // Drained in a low bucket, a push beyond it is still found; a
        // band stopped with nodes left starts the next one empty.
        q.reset(0.0, (QUEUE_BUCKETS - 1) as f64);
        q.push(3.0, 0, node(0), ((0, 0), (0, 0)));
        assert_eq!((take(&mut q), take(&mut q)), (Some(0), None));
        q.push(50.0, 0, node(1), ((0, 0), (0, 0)));
        q.push(2.0, 0, node(2), ((0, 0), (0, 0)));
        assert_eq!((take(&mut q), take(&mut q)), (Some(2), Some(1)));
        q.push(60.0, 0, node(3), ((0, 0), (0, 0)));
        q.push(4000.0, 0, node(4), ((0, 0), (0, 0)));
        q.reset(0.0, (QUEUE_BUCKETS - 1) as f64);
        assert_eq!(take(&mut q), None);
        assert!(q.head.iter().all(|&h| h == 0), "a bucket kept a node");
    }

    /// The band targets of a frame cover every pixel exactly once,
    /// written from threads of their own, for band widths that do and do
    /// not divide the width (one band, the last one narrower, one column
    /// each); a write outside its band panics rather than reaching another
    /// band's pixel.
    #[test]
    fn band_targets_write_each_pixel_once() {
        for (w, h, bw) in [
            (97, 13, 32),
            (96, 5, 32),
            (7, 3, 1),
            (10, 4, 64),
            (33, 2, 8),
        ] {
            let (w, h, bw): (usize, usize, usize) = (w, h, bw);
            let words = h.div_ceil(64);
            let mut rgba = vec![[f32::NAN; 4]; w * h];
            let mut depth = vec![f32::NAN; w * h];
            let mut clear = vec![0u64; w * words];
            let targets = BandTarget::split((&mut rgba, &mut depth), &mut clear, (w, h), bw, words);
            assert_eq!(targets.len(), w.div_ceil(bw));
            std::thread::scope(|scope| {
                for mut t in targets {
                    scope.spawn(move || {
                        for cl in 0..t.columns {
                            for j in 0..h {
                                let i = (t.first + cl) as f32;
                                t.write(cl, j, ([i, j as f32, 0.0, 1.0], i + j as f32));
                            }
                        }
                    });
                }
            });
            for j in 0..h {
                for i in 0..w {
                    let (i_f, j_f) = (i as f32, j as f32);
                    assert_eq!(
                        rgba[j * w + i],
                        [i_f, j_f, 0.0, 1.0],
                        "{w}x{h}/{bw} ({i},{j})"
                    );
                    assert_eq!(depth[j * w + i], i_f + j_f);
                }
            }
        }
        let (mut rgba, mut depth, mut clear) = (vec![[0.0; 4]; 8], vec![0.0; 8], vec![0u64; 4]);
        let mut targets = BandTarget::split((&mut rgba, &mut depth), &mut clear, (4, 2), 2, 1);
        let outside = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            targets[0].write(2, 0, ([1.0; 4], 1.0));
        }));
        assert!(outside.is_err(), "a write past the band's columns");
        let below = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            targets[1].write(0, 2, ([1.0; 4], 1.0));
        }));
        assert!(below.is_err(), "a write past the last row");
        drop(targets);
        assert!(
            rgba.iter().all(|p| *p == [0.0; 4]),
            "an outside write landed"
        );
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
        let hit = Hit {
            entry: 1.0,
            order: 7,
            transmittance: 0.5,
            cos_sun: 0.0,
        };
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
        let mut px = BandPixels {
            tests: BaselineTests,
            hits: &mut scratch.hits[..layout.pixels],
            saturation: &mut scratch.saturation[..layout.pixels],
            product: &mut scratch.product[..layout.pixels],
            block_max: &mut scratch.block_max,
            blocks: layout.blocks,
            touched: &mut scratch.touched,
            stride: layout.stride,
            words: layout.words,
            cut_below: 0.2,
            occlusion: true,
            batch: HitBatch {
                hits: &mut batch,
                len: 0,
            },
        };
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
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/table1.yaml");
        let text = std::fs::read_to_string(path).unwrap();
        for level in [8, 6] {
            let sets = [format!("cloud.levels={level}")];
            let cfg = crate::config::parse(&text, "table1.yaml", &sets).unwrap();
            let scene = cfg.scene();
            let frame = scene.frame(cfg.camera_pose(), 0.0);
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
