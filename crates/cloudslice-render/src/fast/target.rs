//! The frame-buffer pixels one band owns, written in place by its flush.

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
pub(super) struct BandTarget<'a> {
    rgba: *mut [f32; 4],
    depth: *mut f32,
    /// Image width and height.
    width: usize,
    height: usize,
    /// The band's first column and its number of columns.
    pub(super) first: usize,
    pub(super) columns: usize,
    /// The band's columns of the frame's known-clear bits
    /// ([`crate::composite::FrameBuffer`]): `words` u64 a column, as `touched`.
    pub(super) known_clear: &'a mut [u64],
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
    pub(super) fn split(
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
    pub(super) fn write(&mut self, cl: usize, j: usize, (rgba, depth): ([f32; 4], f32)) {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
