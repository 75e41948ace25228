//! The leaves that hold the eye, queued first and in compositing order
//! (SPEC section 4 step 6 at entry 0).
//!
//! Every ray enters a leaf that holds the eye at 0, so all such leaves
//! share the queue's first key, and the queue takes them last in first
//! out, in tree order. Their hits then arrive in no particular order of
//! compositing (equal entries composite by sun cosine, [`Hit::before`]):
//! lists filled with hits at entry 0 before they saturated, and each was
//! sorted with ties (the insertion sort) and scanned on every later hit.
//! In the default flight the eye is inside 21 leaves at 3.7 s (frame 112,
//! 21 hits a pixel of which 14.6 composite).
//!
//! [`EyeLeaves::find`] finds them once a frame, by a walk down the nodes
//! whose bound holds the eye, and each band queues them
//! ([`EyeLeaves::queue_meeting`]) so that its queue gives them first, by
//! their sun cosine at entry 0 (`−(c·sun)·(1/r)`, the normal at the
//! eye): each pixel's list then saturates in order, at the least hits
//! the image allows, and the later leaves' hits, tying its depth but compositing
//! after, are dropped at once. The descent loop leaves out a leaf child
//! that is one of these ([`EyeLeaves::holds`]), so that each is rendered
//! once. Then the later leaves are culled where those before them have
//! saturated a pixel at depth 0 ([`EyeLeaves::key_of`]): frame 112
//! computes 7.03 M hits, all composited, where it computed 10.08 M. The
//! order and the cull change which hits are computed, never the image.
//! These frames' build runs on [`crate::lanes::TiesFirst`]: a list whose
//! first two hits tie (these leaves' hits at entry 0) is sorted at
//! saturation without the rank sort, which would fail on the tie after
//! its whole square (17–20% of such a frame, BENCHMARKS.md "Session 28").
//!
//! A frame with no leaf holding the eye (every table1 frame) runs the
//! descent built without any of this (`fast::render_band`). Session 24
//! had rendered these leaves in order from inside the one descent loop
//! (table1 level 8 +3–9 M instructions a frame), and session 25 first
//! queued them from it (level 8 +5 M, level 10 +32 M, and 5–6% more
//! time), in code those frames never ran (BENCHMARKS.md "Session 25").

use super::*;

/// Nodes whose centre is within this fraction of their bound beyond it
/// are walked: the generator keeps a child inside its parent, but its
/// centre is placed through `f32` offsets, so a leaf holding the eye at
/// its surface may poke out of its parent by a few `f32` ulps. Walking a
/// few nodes too many costs nothing; one too few would only lose the
/// order (the loop renders any leaf the walk did not find).
const WALK_MARGIN: f64 = 1e-4;

/// The leaves holding the eye in one frame: in the order they are
/// queued, and as (cloud, index), sorted, for [`Self::holds`].
#[derive(Default)]
pub(super) struct EyeLeaves {
    in_order: Vec<(u32, Sphere)>,
    members: Vec<(u32, u64)>,
    /// Their sun cosines at entry 0 are all distinct ([`Self::key_of`]).
    cull_behind: bool,
}

impl EyeLeaves {
    /// Finds the leaf children of entry bound 0 that the descent would
    /// queue (at least `queued_leaf_angle` in angular radius) under the
    /// nodes whose bound holds the eye, in every cloud, in the order the
    /// queue must be given them ([`Self::queue_meeting`]); with the
    /// spheres it tested. Once a frame: none, and nothing walked past the
    /// roots, for the eye outside them.
    #[inline(never)]
    pub(super) fn find(frame: &FrameSetup, queued_leaf_angle: f64) -> (Self, u64) {
        let near_eye = |s: &Sphere| s.center.length() <= s.bound() * (1.0 + WALK_MARGIN);
        let mut walk: Vec<(u32, Sphere)> = Vec::new();
        let mut tested = 0;
        for (ci, cloud) in frame.clouds.iter().enumerate() {
            let root = cloud.root;
            if !frame.is_leaf(ci, &root) && near_eye(&root) {
                walk.push((ci as u32, root));
            }
        }
        // (sun cosine at entry 0, cloud, leaf)
        let mut found: Vec<(f32, u32, Sphere)> = Vec::new();
        // No two of them tie on the sun cosine (nor is one's sign that of
        // a zero, which `0·w − c·sun` could flip).
        let mut lone = true;
        while let Some((cloud, node)) = walk.pop() {
            for child in frame.children(cloud as usize, &node) {
                tested += 1;
                if !near_eye(&child) {
                    continue;
                }
                if !frame.is_leaf(cloud as usize, &child) {
                    walk.push((cloud, child));
                } else if entry_bound(&child) == 0.0
                    && child.radius >= queued_leaf_angle * child.center.length()
                {
                    // (A leaf under `queued_leaf_angle` is rendered at its
                    // parent's turn, not queued: for a leaf holding the
                    // eye, with pixels over 0.4 rad.)
                    // The sun cosine of every hit at entry 0, as the hit
                    // arithmetic forms it and `Hit::new` rounds it:
                    // `(0·w − c·sun)·(1/r)`, the same bits for every ray.
                    let rendered = frame.leaf_sphere(cloud as usize, &child);
                    let c_sun = rendered.center.dot(frame.sun_camera);
                    let cos_sun = (-c_sun * (1.0 / rendered.radius)) as f32;
                    lone &= c_sun != 0.0;
                    found.push((cos_sun, cloud, child));
                }
            }
        }
        // The queue takes a bucket's nodes last in first out: the first to
        // composite (the least sun cosine) goes in last. Ties by cloud and
        // index, so that the order is the same on every run.
        found.sort_by(|a, b| {
            b.0.total_cmp(&a.0)
                .then(b.1.cmp(&a.1))
                .then(b.2.index.cmp(&a.2.index))
        });
        lone &= found.windows(2).all(|w| w[0].0.total_cmp(&w[1].0).is_ne());
        let in_order: Vec<(u32, Sphere)> = found.iter().map(|&(_, c, s)| (c, s)).collect();
        let mut members: Vec<(u32, u64)> = in_order.iter().map(|&(c, s)| (c, s.index)).collect();
        members.sort_unstable();
        let leaves = EyeLeaves {
            in_order,
            members,
            cull_behind: lone,
        };
        (leaves, tested)
    }

    /// The key by which a leaf taken from the queue is culled and its
    /// runs tested, for its entry bound `key`: for one of these leaves,
    /// the least positive double (`5e-324`) instead of 0 when their sun
    /// cosines are all distinct, so that a pixel saturated at depth 0 is
    /// closed to it (the open test is `key ≤ depth`), else `key`.
    ///
    /// Exact: the queue gives these leaves first, by their sun cosine at
    /// entry 0 (each the same for every ray, and all distinct), so when
    /// one is taken a pixel saturated at depth 0 was saturated by a hit
    /// at entry 0 of one taken before it (only a sphere holding the eye
    /// has a ray entering at 0), whose lesser sun cosine composites it
    /// first (`Hit::before`): none of this leaf's hits there could be
    /// composited. No entry lies between 0 and the least positive double.
    /// Without it, each later leaf's hits were computed on every pixel
    /// and dropped at the store (the default flight's frame 112: 10.08 M
    /// hits computed, 7.03 M composited).
    #[inline]
    pub(super) fn key_of(&self, cloud: u32, index: u64, key: f64) -> f64 {
        if key == 0.0 && self.cull_behind && self.holds(cloud, index) {
            f64::from_bits(1)
        } else {
            key
        }
    }

    /// Whether no leaf holds the eye (the descent then runs without this
    /// module: `fast::render_band`).
    #[inline]
    pub(super) fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Queues those of the leaves that meet the band of edge columns
    /// `first` and `last`, so that the queue gives them first, in
    /// compositing order. Call it after the roots are queued and before
    /// anything is taken.
    #[inline]
    pub(super) fn queue_meeting<L: RunTests>(
        &self,
        proj: &Projection,
        (first, last): (&ColumnSlice, &ColumnSlice),
        queue: &mut BucketQueue,
    ) {
        for &(cloud, leaf) in &self.in_order {
            if band_meets(first, last, leaf.center, leaf.bound()) {
                queue.push_on_screen::<L>(proj, cloud, leaf);
            }
        }
    }

    /// Whether the leaf `index` of cloud `cloud` is one of these: the
    /// descent loop, which meets it as a child, then leaves it out.
    #[inline]
    pub(super) fn holds(&self, cloud: u32, index: u64) -> bool {
        self.members.binary_search(&(cloud, index)).is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table1's cloud seen from its centre, the eye inside many leaves
    /// (the bench's `eye` scenes; the default flight's frames 111–113 are
    /// such frames): the walk
    /// finds exactly the leaves of entry bound 0 that the descent would
    /// queue, as a visit of every node of the tree finds them, walking a
    /// small part of the tree, and gives them in the queue's order (sun
    /// cosine at entry 0 not increasing: the least goes in last and comes
    /// out first), each keyed to be culled behind a front saturated at 0.
    /// In table1's own frame the eye is outside the cloud: none, and
    /// nothing walked. (That the order and the cull keep the image is
    /// `tests/agreement.rs`' `eye_inside_many_leaf_spheres`; queued in
    /// the reverse order, it fails.)
    #[test]
    fn the_walk_finds_every_leaf_holding_the_eye() {
        let (scene, table1_pose) = crate::scene::Scene::table1(8, 160, 120);
        let inside = crate::camera::CameraPose::from_attitude(glam::DVec3::ZERO, 30.0, 10.0, 0.0);
        let frame = scene.frame(inside, 0.0);
        let angle = queued_leaf_angle(&frame.scene.projection);
        let (eye, tested) = EyeLeaves::find(&frame, angle);
        let mut want = Vec::new();
        let mut nodes: Vec<(usize, Sphere)> = (frame.clouds.iter().enumerate())
            .map(|(ci, c)| (ci, c.root))
            .collect();
        let mut visited = 0u64;
        while let Some((ci, node)) = nodes.pop() {
            for child in frame.children(ci, &node) {
                visited += 1;
                if !frame.is_leaf(ci, &child) {
                    nodes.push((ci, child));
                } else if entry_bound(&child) == 0.0
                    && child.radius >= angle * child.center.length()
                {
                    want.push((ci as u32, child.index));
                }
            }
        }
        want.sort_unstable();
        assert!(want.len() >= 5, "{} leaves hold the eye", want.len());
        assert_eq!(eye.members, want);
        assert!(!eye.is_empty());
        assert!(
            tested * 100 < visited,
            "walked {tested} of {visited} spheres"
        );
        let cos = |s: &Sphere| (-s.center.dot(frame.sun_camera) * (1.0 / s.radius)) as f32;
        assert!(eye
            .in_order
            .windows(2)
            .all(|w| cos(&w[0].1) >= cos(&w[1].1)));
        for &(cloud, index) in &want {
            assert!(eye.holds(cloud, index));
            // Their sun cosines differ, so each is culled behind a front
            // saturated at 0 by those before it.
            assert_eq!(eye.key_of(cloud, index, 0.0), f64::from_bits(1));
            assert_eq!(eye.key_of(cloud, index, 2.0), 2.0);
        }
        let root = frame.clouds[0].root.index;
        assert!(!eye.holds(0, root));
        assert_eq!(eye.key_of(0, root, 0.0), 0.0, "not one of them");
        // Two leaves tying on the sun cosine would each need the
        // transmittance to order them, pixel by pixel: no cull then.
        let tied = EyeLeaves {
            cull_behind: false,
            ..EyeLeaves::find(&frame, angle).0
        };
        assert_eq!(tied.key_of(want[0].0, want[0].1, 0.0), 0.0);

        let frame = scene.frame(table1_pose, 0.0);
        let (eye, tested) = EyeLeaves::find(&frame, angle);
        assert!(eye.is_empty() && tested == 0);
    }
}
