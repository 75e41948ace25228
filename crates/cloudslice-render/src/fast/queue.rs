//! The best-first queue of a band's descent (the tree walk of SPEC
//! section 5, ordered by entry bound for occlusion).

use super::*;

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
pub(super) struct BucketQueue {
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
pub(super) type ScreenRect = ((u32, u32), (u32, u32));

impl BucketQueue {
    /// Empties the queue for keys from `near` to `far`.
    #[inline]
    pub(super) fn reset(&mut self, near: f64, far: f64) {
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
    pub(super) fn push_on_screen<L: RunTests>(
        &mut self,
        proj: &Projection,
        cloud: u32,
        sphere: Sphere,
    ) {
        if let Some(rect) = proj.screen_rect(sphere.center, sphere.bound(), L::ROUND_INSTRUCTIONS) {
            self.push(entry_bound(&sphere), cloud, sphere, rect);
        }
    }

    /// The cloud and index of the node [`Self::pop`] would take next if
    /// nothing were pushed before it, when it is in the cursor's bucket
    /// (`None` otherwise: an empty bucket is not looked past).
    #[inline(always)]
    pub(super) fn peek(&self) -> Option<(u32, u64)> {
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
    pub(super) fn pop(
        &mut self,
        radius_of: impl Fn(u32, u32) -> f64,
    ) -> Option<(u32, Sphere, ScreenRect)> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
