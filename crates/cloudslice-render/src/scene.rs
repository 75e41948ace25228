//! What one frame renders: the clouds, the camera, the medium and the light,
//! and the per-frame setup both renderers share (SPEC sections 1–4).

use crate::camera::{CameraPose, Projection, ProjectionKind};
use crate::model::{CloudGenerator, CloudSpec, Sphere};
use glam::DVec3;

/// Light and colour (SPEC section 4 step 5). Colours are scene-linear
/// Rec.709.
#[derive(Clone, Debug, PartialEq)]
pub struct Shading {
    /// Unit vector towards the sun, world.
    pub sun_direction: DVec3,
    /// Sun radiance reaching the cloud.
    pub sun_color: [f64; 3],
    /// Ambient sky light on the cloud.
    pub ambient_color: [f64; 3],
    /// Cloud albedo per channel.
    pub albedo: [f64; 3],
    /// Sky behind the cloud, for previews and video (EXR keeps alpha).
    pub sky_color: [f64; 3],
}

impl Default for Shading {
    fn default() -> Self {
        Shading {
            sun_direction: DVec3::new(-0.45, 0.75, -0.5).normalize(),
            sun_color: [1.0, 0.96, 0.88],
            ambient_color: [0.42, 0.47, 0.56],
            albedo: [0.9, 0.9, 0.9],
            sky_color: [0.22, 0.40, 0.72],
        }
    }
}

impl Shading {
    /// Colour `c_i` of a sphere whose entry-point normal makes cosine
    /// `cos_sun` with the sun: albedo × (sun × max(cos, 0) + ambient).
    #[inline]
    pub fn color(&self, cos_sun: f64) -> [f64; 3] {
        let l = cos_sun.max(0.0);
        [
            self.albedo[0] * (self.sun_color[0] * l + self.ambient_color[0]),
            self.albedo[1] * (self.sun_color[1] * l + self.ambient_color[1]),
            self.albedo[2] * (self.sun_color[2] * l + self.ambient_color[2]),
        ]
    }
}

/// Which of SPEC section 5's algorithms renders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// β/α ray classification (SPEC section 5, steps 1–6).
    Fast,
    /// Per-ray hierarchical tracing (the seed's baseline).
    Classic,
}

impl Algorithm {
    /// The config / CLI spelling.
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Fast => "fast",
            Algorithm::Classic => "classic",
        }
    }
}

/// Render options shared by both algorithms.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Early exit threshold of SPEC section 4 step 7 (0 = exact sum).
    pub min_transmittance: f64,
    /// Level of detail: stop descending where a sphere's angular radius is
    /// below this fraction of a pixel's angular size. `None` = exact.
    pub lod_pixel_fraction: Option<f64>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            min_transmittance: 0.2,
            lod_pixel_fraction: None,
        }
    }
}

/// A whole scene: everything needed to render any frame of it but the time
/// and the camera pose, which vary per frame.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Image geometry.
    pub projection: Projection,
    /// The clouds, each its own tree and seed (SPEC section 3).
    pub clouds: Vec<CloudGenerator>,
    /// Light and colours.
    pub shading: Shading,
    /// Early exit and level of detail.
    pub options: RenderOptions,
}

impl Scene {
    /// Builds a scene from its parts.
    pub fn new(
        projection: Projection,
        clouds: Vec<CloudSpec>,
        shading: Shading,
        options: RenderOptions,
    ) -> Self {
        // The kept offsets' budget is the scene's, shared by its clouds.
        let budget = crate::model::OFFSET_CACHE_BUDGET / clouds.len().max(1);
        Scene {
            projection,
            clouds: clouds
                .into_iter()
                .map(|spec| CloudGenerator::with_offset_budget(spec, budget))
                .collect(),
            shading,
            options,
        }
    }

    /// The benchmark scene of SPEC section 6 (the seed's Table 1) with the
    /// cloud at `levels` and the image `width`×`height`, and its camera: a
    /// pinhole of 60° across at (0, 0, −2800) looking north at the cloud
    /// of radius 1000 m at the origin (visibility 100 m, seed 1, the
    /// model's other fields at their defaults, default shading, early
    /// exit at 0.2). It is the scene `configs/table1.yaml` gives, field
    /// by field (`cloudslice`'s `tests/table1_scene.rs`); this crate's
    /// tests render it, as they cannot read configs.
    pub fn table1(levels: u32, width: u32, height: u32) -> (Scene, CameraPose) {
        let projection = Projection::new(ProjectionKind::Pinhole, width, height, 60.0, None);
        let cloud = CloudSpec {
            center: DVec3::ZERO,
            radius: 1000.0,
            levels,
            child_scale: 0.58,
            jitter_deg: 45.0,
            flatten: 0.5,
            seed: 1,
            visibility: 100.0,
            wind: DVec3::ZERO,
            evolution: 0.0,
        };
        let scene = Scene::new(
            projection,
            vec![cloud],
            Shading::default(),
            RenderOptions::default(),
        );
        let pose = CameraPose::from_attitude(DVec3::new(0.0, 0.0, -2800.0), 0.0, 0.0, 0.0);
        (scene, pose)
    }

    /// Prepares one frame at time `t` seen from `pose`.
    pub fn frame(&self, pose: CameraPose, t: f64) -> FrameSetup<'_> {
        let lod_limit = self
            .options
            .lod_pixel_fraction
            .map(|f| f * self.projection.pixel_angle());
        let clouds = self
            .clouds
            .iter()
            .map(|g| {
                let root = g.root(t);
                FrameCloud {
                    generator: g,
                    root: Sphere {
                        center: pose.world_to_camera(root.center),
                        ..root
                    },
                    sigma_by_level: (0..=g.spec.levels)
                        .map(|k| g.spec.sigma_at_level(k))
                        .collect(),
                    radius_by_level: (0..=g.spec.levels)
                        .scan(root.radius, |r, _| {
                            let here = *r;
                            *r *= g.spec.child_scale;
                            Some(here)
                        })
                        .collect(),
                    stand_in_scale_by_level: (0..=g.spec.levels)
                        .map(|k| LOD_EXTENT_PER_LEVEL.powi((g.spec.levels - k) as i32))
                        .collect(),
                }
            })
            .collect();
        FrameSetup {
            scene: self,
            pose,
            time: t,
            clouds,
            sun_camera: pose.rotate_to_camera(self.shading.sun_direction),
            lod_limit,
        }
    }
}

/// One cloud prepared for one frame.
#[derive(Clone, Debug)]
pub struct FrameCloud<'a> {
    /// The cloud's generator.
    pub generator: &'a CloudGenerator,
    /// Its base sphere in camera space.
    pub root: Sphere,
    /// Extinction per level (level of detail), per metre.
    pub sigma_by_level: Vec<f64>,
    /// Radius of the spheres of each level, as the tree forms them (each
    /// level's the one above times `child_scale`, as
    /// [`CloudGenerator::children_with`] does), so that a sphere can be
    /// stored by its level alone (the fast renderer's queue does).
    pub radius_by_level: Vec<f64>,
    /// Per level k, the factor a level-of-detail stand-in's radius is
    /// scaled by, `LOD_EXTENT_PER_LEVEL^(K−k)` (1 at K):
    /// [`FrameSetup::leaf_sphere`] reads it rather than calling `powi`,
    /// which the compiler evaluated for every leaf, stand-in or not (0.4%
    /// of table1 level 10 exact, by time).
    pub stand_in_scale_by_level: Vec<f64>,
}

/// Everything constant over one frame, in camera space (seed step 1).
#[derive(Clone, Debug)]
pub struct FrameSetup<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// The camera of this frame (`M`).
    pub pose: CameraPose,
    /// Time, seconds.
    pub time: f64,
    /// The clouds, roots in camera space.
    pub clouds: Vec<FrameCloud<'a>>,
    /// Unit vector to the sun, camera space.
    pub sun_camera: DVec3,
    /// Angular-radius limit of level of detail, radians.
    lod_limit: Option<f64>,
}

impl FrameSetup<'_> {
    /// The five children of a camera-space sphere of cloud `cloud`.
    /// Always inlined: called out of line, it ran in the baseline build
    /// (two lanes, not the AVX build's four, for the offsets), which a
    /// change elsewhere in the band code once made the compiler choose.
    #[inline(always)]
    pub fn children(&self, cloud: usize, s: &Sphere) -> [Sphere; 5] {
        let pose = &self.pose;
        self.clouds[cloud]
            .generator
            .children_with(s, self.time, |v| pose.rotate_to_camera(v))
    }

    /// The sphere a leaf is rendered as (both renderers): itself at level
    /// K; a level-of-detail stand-in shrunk to the extent of its
    /// descendants ([`LOD_EXTENT_PER_LEVEL`]). Callers cull with the
    /// sphere itself (its full bound), so culling is unchanged.
    #[inline]
    pub fn leaf_sphere(&self, cloud: usize, s: &Sphere) -> Sphere {
        // Level K's factor is 1: the product is `s.radius` exactly.
        Sphere {
            radius: s.radius * self.clouds[cloud].stand_in_scale_by_level[s.level as usize],
            ..*s
        }
    }

    /// Whether a camera-space sphere is rendered as it is rather than through
    /// its children: it is at the cloud's level K, or level of detail stops
    /// there because its angular radius (`r/|c|`, exact to within 1% below
    /// 0.1 rad) is under the limit. The same rule in both renderers.
    #[inline]
    pub fn is_leaf(&self, cloud: usize, s: &Sphere) -> bool {
        if s.level >= self.clouds[cloud].generator.spec.levels {
            return true;
        }
        match self.lod_limit {
            Some(limit) => s.radius < limit * s.center.length(),
            None => false,
        }
    }
}

/// Radius of a level-of-detail stand-in per level it stands for: a sphere
/// of level k drawn in place of its level-K descendants has radius
/// `r · LOD_EXTENT_PER_LEVEL^(K−k)`. Not in SPEC section 3, which keeps `r`:
/// the descendants' union reaches less far than their ancestor (each child
/// ends at `((1 − s)ρ + s)·r`, 0.94 r for the mean ρ, and less between the
/// five directions), so a full-size stand-in grew the silhouette by a rim
/// that was the whole of the LOD error. Measured on table1 at level 10
/// (`lod_pixel_fraction` 6 / 12): p99 |ΔA| 0.019 / 0.25 at 1.0, 0.0015 /
/// 0.16 at 0.95, 0.003 / 0.17 at 0.93, 0.023 / 0.25 at 0.9; the mean error
/// falls too (0.0033 → 0.0025 at 6).
pub const LOD_EXTENT_PER_LEVEL: f64 = 0.95;

/// Per-frame work counters (for the bench and the timing report).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RenderStats {
    /// Sphere tests: β-slice tests (fast) or ray–bound tests (classic).
    pub spheres_tested: u64,
    /// Ray–sphere chords computed that met a rendered sphere.
    pub hits_computed: u64,
    /// Hits that reached the compositing (before the early exit).
    pub hits_composited: u64,
    /// Subtrees skipped because every pixel they cover was already opaque.
    pub subtrees_culled: u64,
    /// CPU time of the descent (classification and intersection, which the
    /// fast renderer interleaves for occlusion; per-ray tracing for the
    /// classic one), summed over threads, ns. Varies run to run.
    pub descend_ns: u64,
    /// CPU time of compositing the hit lists and assembling the frame,
    /// summed over threads, ns. Varies run to run.
    pub composite_ns: u64,
}

impl RenderStats {
    /// The share of a render's wall time spent compositing (0 when not
    /// measured): the stage split of the timing report.
    pub fn composite_share(&self) -> f64 {
        let total = self.descend_ns + self.composite_ns;
        if total == 0 {
            0.0
        } else {
            self.composite_ns as f64 / total as f64
        }
    }
}

impl std::ops::AddAssign for RenderStats {
    fn add_assign(&mut self, o: Self) {
        self.spheres_tested += o.spheres_tested;
        self.hits_computed += o.hits_computed;
        self.hits_composited += o.hits_composited;
        self.subtrees_culled += o.subtrees_culled;
        self.descend_ns += o.descend_ns;
        self.composite_ns += o.composite_ns;
    }
}

#[cfg(test)]
mod tests {
    use super::Scene;

    /// `radius_by_level` is, bit for bit, the radius of the spheres the
    /// tree generates at each level (down the first and the last child).
    #[test]
    fn radius_by_level_is_the_trees() {
        let (scene, pose) = Scene::table1(8, 800, 600);
        let frame = scene.frame(pose, 0.0);
        let cloud = &frame.clouds[0];
        for pick in [0, 4] {
            let mut s = cloud.root;
            for k in 0..=cloud.generator.spec.levels {
                assert_eq!(s.level, k);
                assert_eq!(
                    cloud.radius_by_level[k as usize].to_bits(),
                    s.radius.to_bits()
                );
                s = frame.children(0, &s)[pick];
            }
        }
    }
}
