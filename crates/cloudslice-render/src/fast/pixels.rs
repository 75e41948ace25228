//! A band's per-pixel state (SPEC section 5 step 7 with occlusion): the
//! hit lists, saturation depths and products, the block bounds, the
//! batch of a leaf's hits waiting to be stored, and the scratch they live
//! in.

use super::*;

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
pub(super) const BLOCK_CHUNK: usize = 4;

/// Per-thread scratch, reused from band to band and frame to frame. Pixels
/// are column-major within the band (`column * H + row`).
#[derive(Default)]
pub(super) struct BandScratch {
    pub(super) queue: BucketQueue,
    pub(super) hits: Vec<Vec<Hit>>,
    pub(super) saturation: Vec<f64>,
    pub(super) product: Vec<f64>,
    pub(super) block_max: Vec<f64>,
    pub(super) touched: Vec<u64>,
    pub(super) batch: Vec<PendingHit>,
    /// The column stride `saturation` and `product` are clean for (every
    /// pixel open, every product 1, the padding closed); 0 when unknown.
    pub(super) clean_stride: usize,
}

/// How a band's per-pixel arrays are laid out (see [`BandPixels`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct BandLayout {
    /// Column stride of the pixel arrays: the rows and a run of padding.
    pub(super) stride: usize,
    /// Pixels of the band's arrays, padding included.
    pub(super) pixels: usize,
    /// `u64` words of touched bits a column.
    pub(super) words: usize,
    /// Blocks of [`ROW_LANES`] rows a column.
    pub(super) blocks: usize,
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
    pub(super) fn start_band(&mut self, columns: usize, h: usize) -> BandLayout {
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

/// The pixels of one band being rendered. Per-pixel arrays are
/// column-major with a padded column stride (`column * stride + row`,
/// `stride = H + ROW_LANES`) so that any [`ROW_LANES`] rows from a real row
/// load as one run; padding pixels are never touched.
pub(super) struct BandPixels<'a, L: RunTests> {
    /// The run tests of the build that runs.
    pub(super) tests: L,
    /// Per pixel: the hits that can still be composited (see [`Self::insert`]).
    pub(super) hits: &'a mut [Vec<Hit>],
    /// Per pixel: entry of the hit at which the list saturates (infinity
    /// while it does not; minus infinity in the padding, so that no lane
    /// there is ever open). Nothing entering beyond it can matter.
    pub(super) saturation: &'a mut [f64],
    /// Per pixel: `Π T'` over its list (meaningful while not saturated).
    pub(super) product: &'a mut [f64],
    /// Per column and aligned block of [`ROW_LANES`] rows: an upper bound of
    /// the block's saturation depths, so that a closed block is skipped in
    /// one compare. Saturation depths only fall, so a stale value stays a
    /// bound; [`covers_open_pixel`] refreshes a block when it reads it.
    pub(super) block_max: &'a mut [f64],
    pub(super) blocks: usize,
    /// One bit per pixel that holds hits; `words` u64 a column.
    pub(super) touched: &'a mut [u64],
    pub(super) stride: usize,
    pub(super) words: usize,
    /// The product of `T'` at which a list saturates and is cut: the early
    /// exit's `min_t` with occlusion on, else −1, which no product of
    /// transmittances (≥ 0) reaches, so lists are only collected.
    pub(super) cut_below: f64,
    pub(super) occlusion: bool,
    /// Hits of the leaf being rendered, computed and not yet stored
    /// ([`HitBatch`]).
    pub(super) batch: HitBatch<'a>,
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
pub(super) struct HitBatch<'a> {
    pub(super) hits: &'a mut [PendingHit],
    pub(super) len: usize,
}

impl HitBatch<'_> {
    /// Writes the hit `(entry, T', sun cosine)` of band column `cl`, row
    /// `row` in the slot after the batch's hits, without counting it: the
    /// caller adds it to `len` (or, for a lane that missed, not).
    #[inline(always)]
    pub(super) fn write(
        &mut self,
        cl: usize,
        row: usize,
        (entry, transmittance, cos_sun): (f64, f64, f64),
    ) {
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
pub(super) struct PendingHit {
    pub(super) cl: u32,
    pub(super) row: u32,
    pub(super) entry: f64,
    pub(super) transmittance: f64,
    pub(super) cos_sun: f64,
}

/// Capacity of a [`HitBatch`] (16 KiB, in L1): room for 128 quads. The
/// unit tests' build takes 16, so that leaves overflow it mid-leaf often
/// (`batched_leaves_render_the_classic_image`).
pub(super) const BATCH: usize = if cfg!(test) { 16 } else { 512 };

impl<L: RunTests> BandPixels<'_, L> {
    /// The saturation depths of the run of [`ROW_LANES`] rows from row
    /// `j` of band column `cl` (into the padding below the last row). Cut
    /// from the column's slice, not from one offset into the whole array:
    /// so written, the run's bounds checks fold away (level 8 +3 M
    /// instructions a frame the other way).
    #[inline]
    pub(super) fn saturation_run(&self, cl: usize, j: usize) -> &[f64; ROW_LANES] {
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
    pub(super) fn insert(&mut self, cl: usize, j: usize, hit: Hit) {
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
            // A hit that ties its entry (the saturation depth) but
            // composites after it (`Hit::before`'s tie-break; the eye
            // inside several spheres, every ray entering them at 0) is
            // never reached: compositing stops at the saturating hit.
            // Kept, it was composited past the early exit (found in
            // session 24); told by the last hit alone, it costs no scan.
            if list.last().is_some_and(|last| last.before(&hit)) {
                return;
            }
            // One pass: the hit's place (after every hit before it,
            // counted without an early exit) and the product of the hits
            // in front of it, in compositing order (times 1 for the rest:
            // exact, so the product is the one compositing will form).
            let mut at = 0;
            let mut t = 1.0;
            for h in list.iter() {
                let before = h.before(&hit);
                at += before as usize;
                t *= if before {
                    f64::from(h.transmittance)
                } else {
                    1.0
                };
            }
            t *= f64::from(hit.transmittance);
            // The new saturating hit: this one, or one of those behind it
            // (the old last one at the latest, as Π only fell).
            let mut keep = at;
            while t > self.cut_below && keep < list.len() {
                t *= f64::from(list[keep].transmittance);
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
        self.product[px] *= f64::from(hit.transmittance);
        if self.product[px] > self.cut_below {
            return;
        }
        // Saturated now: sort, then cut after the hit at which the sorted
        // prefix products (non-increasing) first reach min_t.
        if L::TIES_FIRST {
            sort_hits_ties_first(list);
        } else {
            sort_hits(list);
        }
        let mut t = 1.0;
        let mut above = 0;
        for h in list.iter() {
            t *= f64::from(h.transmittance);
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

#[cfg(test)]
impl<'a> BandPixels<'a, BaselineTests> {
    /// The pixels of a band that `scratch.start_band` has just laid out
    /// (`layout`), with the baseline tests, occlusion on, lists cut at
    /// `cut_below`, and `batch` for the hit batch: the unit tests' band.
    pub(super) fn over(
        scratch: &'a mut BandScratch,
        layout: BandLayout,
        batch: &'a mut [PendingHit],
        cut_below: f64,
    ) -> Self {
        BandPixels {
            tests: BaselineTests,
            hits: &mut scratch.hits[..layout.pixels],
            saturation: &mut scratch.saturation[..layout.pixels],
            product: &mut scratch.product[..layout.pixels],
            block_max: &mut scratch.block_max,
            blocks: layout.blocks,
            touched: &mut scratch.touched,
            stride: layout.stride,
            words: layout.words,
            cut_below,
            occlusion: true,
            batch: HitBatch {
                hits: batch,
                len: 0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pixel's list saturates at the hit whose sorted prefix product
    /// first reaches the cut, and keeps only what compositing will use:
    /// a hit in front re-cuts it, and a hit that ties the saturating one
    /// on entry but composites after it (`Hit::before`'s tie-break) is
    /// not kept, as compositing would stop before it.
    #[test]
    fn saturated_lists_keep_only_what_composites() {
        let mut scratch = BandScratch::default();
        let layout = scratch.start_band(1, 8);
        let mut batch = vec![PendingHit::default(); BATCH];
        let mut px = BandPixels::over(&mut scratch, layout, &mut batch, 0.2);
        let (near, far) = (Hit::new(1.0, 0.5, 0.1), Hit::new(2.0, 0.25, 0.1));
        px.insert(0, 3, far);
        assert_eq!(px.saturation[3], f64::INFINITY, "0.25 is above the cut");
        px.insert(0, 3, near);
        // 0.5 · 0.25 ≤ 0.2 at `far`.
        assert_eq!(px.saturation[3], 2.0);
        assert_eq!(px.hits[3], [near, far]);
        // Tied with `far` on entry, after it by sun cosine: never composited.
        let tied_after = Hit::new(2.0, 0.5, 0.9);
        assert!(far.before(&tied_after));
        px.insert(0, 3, tied_after);
        assert_eq!(
            px.hits[3],
            [near, far],
            "a hit behind the saturating one kept"
        );
        assert_eq!(px.saturation[3], 2.0);
        // Tied with `far`, before it by sun cosine: it saturates first.
        let tied_before = Hit::new(2.0, 0.25, -0.5);
        assert!(tied_before.before(&far));
        px.insert(0, 3, tied_before);
        assert_eq!(px.hits[3], [near, tied_before]);
        assert_eq!(px.saturation[3], 2.0);
        // In front of everything: the cut moves forward.
        let front = Hit::new(0.5, 0.1, 0.0);
        px.insert(0, 3, front);
        assert_eq!(px.hits[3], [front]);
        assert_eq!(px.saturation[3], 0.5);
    }
}
