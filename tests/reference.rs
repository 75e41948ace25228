//! Both renderers against a brute-force reference written from SPEC
//! section 4 alone, here: every sphere of the rendered level against every
//! pixel's ray, no tree, no pruning, no occlusion, none of the renderers'
//! code but the scene's own data (the spheres, the projection's rays, the
//! shading constants). Fast ≡ classic (`agreement.rs`,
//! `random_agreement.rs`) cannot see a fault the two share — in the hit
//! arithmetic, the order of compositing, the early exit, or a subtree
//! pruned by a bound too small for it; this can.

use cloudslice::camera::CameraPose;
use cloudslice::config::CloudConfig;
use cloudslice::render::Renderer;
use cloudslice::scene::{Algorithm, Scene, Shading};
use glam::DVec3;
use proptest::prelude::*;

mod common;
use common::random;

/// One sphere a ray meets: SPEC section 4 steps 1–5.
struct RefHit {
    /// `max(l1, 0)`.
    entry: f64,
    /// `T' = T f + 1 − f`.
    transmittance: f64,
    /// The sun term's cosine at the entry point.
    cos_sun: f64,
}

/// The pixel SPEC section 4 defines for the ray from the eye along the
/// unit vector `dir` (camera space) through `spheres` (camera-space
/// centre, radius, σ): premultiplied RGBA and depth.
fn reference_pixel(
    dir: DVec3,
    spheres: &[(DVec3, f64, f64)],
    sun: DVec3,
    shading: &Shading,
    min_t: f64,
) -> ([f64; 4], f64) {
    let mut hits = Vec::new();
    for &(c, r, sigma) in spheres {
        // Distance of the centre from the ray's line, and the roots.
        let along = c.dot(dir);
        let h = (c - along * dir).length();
        if h >= r {
            continue;
        }
        let half = (r * r - h * h).sqrt();
        let (l1, l2) = (along - half, along + half);
        if l2 <= 0.0 {
            continue;
        }
        let entry = l1.max(0.0);
        let t = (-sigma * (l2 - entry)).exp();
        let f = 1.0 - h / r;
        let normal = (entry * dir - c) / r;
        hits.push(RefHit {
            entry,
            transmittance: t * f + 1.0 - f,
            cos_sun: normal.dot(sun),
        });
    }
    // By entry; equal entries (the eye inside several spheres: entry 0) by
    // sun cosine, then transmittance, as the renderers tie-break them
    // (`Hit::before`; any order is SPEC's, and with the early exit the
    // order of ties shows).
    hits.sort_by(|a, b| {
        (a.entry, a.cos_sun, a.transmittance)
            .partial_cmp(&(b.entry, b.cos_sun, b.transmittance))
            .unwrap()
    });
    let (mut rgb, mut product, mut opaque) = ([0.0f64; 3], 1.0f64, false);
    for hit in &hits {
        let l = hit.cos_sun.max(0.0);
        let w = (1.0 - hit.transmittance) * product;
        for (k, channel) in rgb.iter_mut().enumerate() {
            *channel +=
                shading.albedo[k] * (shading.sun_color[k] * l + shading.ambient_color[k]) * w;
        }
        product *= hit.transmittance;
        if min_t > 0.0 && product <= min_t {
            // The early exit: opaque, the colour renormalised.
            rgb = rgb.map(|x| x / (1.0 - product));
            opaque = true;
            break;
        }
    }
    let alpha = if opaque { 1.0 } else { 1.0 - product };
    let depth = hits.first().map_or(f64::INFINITY, |h| h.entry);
    ([rgb[0], rgb[1], rgb[2], alpha], depth)
}

/// A small scene of its own.
#[derive(Clone, Debug)]
struct Case {
    clouds: Vec<CloudConfig>,
    width: u32,
    height: u32,
    angular: bool,
    fov_x_deg: f64,
    /// The eye, base radii from the first cloud's centre (inside the cube
    /// around it, or farther out).
    eye: [f64; 3],
    heading: f64,
    pitch: f64,
    roll: f64,
    /// Whether the camera looks back at the first cloud (else anywhere).
    look_at_cloud: bool,
    min_transmittance: f64,
    sun: [f64; 3],
    time: f64,
}

fn case() -> impl Strategy<Value = Case> {
    (
        random::clouds(4),
        (1u32..=40, 1u32..=30, any::<bool>(), 10.0f64..150.0),
        (
            prop::array::uniform3(-3.0f64..3.0),
            -180.0f64..180.0,
            -80.0f64..80.0,
            -180.0f64..180.0,
            any::<bool>(),
        ),
        (
            prop_oneof![Just(0.0), Just(0.2), 0.01f64..0.9],
            random::sun(),
            prop_oneof![Just(0.0), 0.0f64..20.0],
        ),
    )
        .prop_map(
            |(
                clouds,
                (width, height, angular, fov_x_deg),
                (eye, heading, pitch, roll, look_at_cloud),
                (min_transmittance, sun, time),
            )| Case {
                clouds,
                width,
                height,
                // An angular image under 180° tall: the config's rule.
                angular: angular && fov_x_deg * height as f64 / (width as f64) < 179.0,
                fov_x_deg,
                eye,
                heading,
                pitch,
                roll,
                look_at_cloud,
                min_transmittance,
                sun,
                time,
            },
        )
}

impl Case {
    fn scene(&self) -> Scene {
        random::scene(
            &self.clouds,
            random::projection(
                self.angular,
                (self.width, self.height),
                self.fov_x_deg,
                None,
            ),
            self.sun,
            self.min_transmittance,
            None,
        )
    }

    fn pose(&self) -> CameraPose {
        let eye = DVec3::from_array(self.eye) * 1000.0;
        let (heading, pitch) = if self.look_at_cloud {
            let back = -eye;
            (
                back.x.atan2(back.z).to_degrees() + self.heading / 8.0,
                back.y.atan2(back.x.hypot(back.z)).to_degrees() + self.pitch / 8.0,
            )
        } else {
            (self.heading, self.pitch)
        };
        CameraPose::from_attitude(eye, heading, pitch, self.roll)
    }
}

/// The reference image of `scene` from `pose` at time `t`: every sphere
/// of every cloud's rendered level, in camera space, against every pixel.
fn reference_image(scene: &Scene, pose: CameraPose, t: f64) -> Vec<([f64; 4], f64)> {
    let mut spheres = Vec::new();
    for g in &scene.clouds {
        let sigma = g.spec.sigma_at_level(g.spec.levels);
        g.for_each_at_level(g.spec.levels, t, |s| {
            spheres.push((pose.world_to_camera(s.center), s.radius, sigma))
        });
    }
    let sun = pose.world_to_camera(scene.shading.sun_direction) - pose.world_to_camera(DVec3::ZERO);
    let proj = &scene.projection;
    let mut image = Vec::new();
    for j in 0..proj.height {
        for i in 0..proj.width {
            let dir = proj.ray_direction(i, j).normalize();
            image.push(reference_pixel(
                dir,
                &spheres,
                sun,
                &scene.shading,
                scene.options.min_transmittance,
            ));
        }
    }
    image
}

proptest! {
    // A fixed seed: every run draws the same cases (`common::random`).
    #![proptest_config(random::config(96, "tests/reference.proptest-regressions"))]

    /// Both renderers give SPEC section 4's pixels, to the tolerance of
    /// `agreement.rs`, on random scenes of up to 625 spheres a cloud.
    #[test]
    fn renderers_match_the_brute_force_reference(case in case()) {
        let scene = case.scene();
        let pose = case.pose();
        let reference = reference_image(&scene, pose, case.time);
        let frame = scene.frame(pose, case.time);
        for algorithm in [Algorithm::Fast, Algorithm::Classic] {
            let (fb, _) = Renderer::new(algorithm, 2).unwrap().render(&frame);
            let n = reference.len();
            let (got, want) = (|k| random::pixel(&fb, k), |k| reference[k]);
            if let Some(what) = random::first_difference(fb.width, n, got, want) {
                return Err(TestCaseError::fail(format!("{algorithm:?}: {what}")));
            }
        }
    }
}
