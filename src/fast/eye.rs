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
//! their sun cosine at entry 0 (`−(c·sun)/r`, the normal at the eye): each
//! pixel's list then saturates in order, at the least hits the image
//! allows, and the later leaves' hits, tying its depth but compositing
//! after, are dropped at once. The descent loop leaves out a leaf child
//! that is one of these ([`EyeLeaves::holds`]), so that each is rendered
//! once. The order changes which hits are kept, never the image.
//!
//! A frame with no leaf holding the eye (every table1 frame) runs the
//! descent built without any of this (`fast::render_band`): session 24
//! had rendered these leaves in order from inside the one descent loop,
//! and this session queued them from it, and either cost table1 level 8
//! and level 10 3–9% more instructions (and 5–6% more time) in code its
//! frames never ran.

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
        let mut found: Vec<(f64, u32, Sphere)> = Vec::new();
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
                    let rendered = frame.leaf_sphere(cloud as usize, &child);
                    let cos_sun = -rendered.center.dot(frame.sun_camera) / rendered.radius;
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
        let in_order: Vec<(u32, Sphere)> = found.iter().map(|&(_, c, s)| (c, s)).collect();
        let mut members: Vec<(u32, u64)> = in_order.iter().map(|&(c, s)| (c, s.index)).collect();
        members.sort_unstable();
        (EyeLeaves { in_order, members }, tested)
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

    /// The default flight 3.7 s in, the eye inside many leaves: the walk
    /// finds exactly the leaves of entry bound 0 that the descent would
    /// queue, as a visit of every node of the tree finds them, walking a
    /// small part of the tree, and gives them in the queue's order (sun
    /// cosine at entry 0 not increasing: the least goes in last and comes
    /// out first). In table1's frame the eye is outside the cloud: none,
    /// and nothing walked.
    #[test]
    fn the_walk_finds_every_leaf_holding_the_eye() {
        let sets = [
            "image.width=160".to_string(),
            "image.height=120".to_string(),
        ];
        let cfg = crate::config::parse(crate::config::DEFAULT_YAML, "default", &sets).unwrap();
        let path = crate::path::FlightPath::new(&cfg.path, &cfg.camera).unwrap();
        let scene = cfg.scene();
        let t = 3.7;
        let frame = scene.frame(path.pose_at(t), t);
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
        assert!(want.len() >= 10, "{} leaves hold the eye", want.len());
        assert_eq!(eye.members, want);
        assert!(!eye.is_empty());
        assert!(
            tested * 100 < visited,
            "walked {tested} of {visited} spheres"
        );
        let cos = |s: &Sphere| -s.center.dot(frame.sun_camera) / s.radius;
        assert!(eye
            .in_order
            .windows(2)
            .all(|w| cos(&w[0].1) >= cos(&w[1].1)));
        for &(cloud, index) in &want {
            assert!(eye.holds(cloud, index));
        }
        assert!(!eye.holds(0, frame.clouds[0].root.index));

        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/table1.yaml");
        let text = std::fs::read_to_string(path).unwrap();
        let cfg = crate::config::parse(&text, "table1.yaml", &[]).unwrap();
        let scene = cfg.scene();
        let frame = scene.frame(cfg.camera_pose(), 0.0);
        let (eye, tested) = EyeLeaves::find(&frame, angle);
        assert!(eye.is_empty() && tested == 0);
    }
}
