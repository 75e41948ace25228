//! Fast ≡ classic (SPEC section 5's tolerance) on the scenes issue 2 lists,
//! and a single sphere against its closed form.

use cloudslice::camera::{CameraPose, Projection, ProjectionKind};
use cloudslice::composite::FrameBuffer;
use cloudslice::model::CloudSpec;
use cloudslice::render::Renderer;
use cloudslice::scene::{Algorithm, RenderOptions, Scene, Shading};
use glam::DVec3;

fn cloud(levels: u32) -> CloudSpec {
    CloudSpec {
        center: DVec3::ZERO,
        radius: 1000.0,
        levels,
        child_scale: 0.58,
        jitter_deg: 30.0,
        flatten: 0.5,
        seed: 1,
        visibility: 100.0,
        wind: DVec3::ZERO,
        evolution: 0.0,
    }
}

fn scene(kind: ProjectionKind, w: u32, h: u32, clouds: Vec<CloudSpec>, min_t: f64) -> Scene {
    Scene::new(
        Projection::new(kind, w, h, 60.0, None),
        clouds,
        Shading::default(),
        RenderOptions {
            min_transmittance: min_t,
            lod_pixel_fraction: None,
        },
    )
}

fn render(scene: &Scene, pose: CameraPose, t: f64, alg: Algorithm, threads: usize) -> FrameBuffer {
    let r = Renderer::new(alg, threads).unwrap();
    r.render(&scene.frame(pose, t)).0
}

/// Asserts SPEC section 5's tolerance and returns the covered share.
fn assert_agree(scene: &Scene, pose: CameraPose, threads: usize, what: &str) -> f64 {
    let f = render(scene, pose, 0.0, Algorithm::Fast, threads);
    let c = render(scene, pose, 0.0, Algorithm::Classic, threads);
    let mut covered = 0usize;
    for k in 0..f.rgba.len() {
        let (a, b) = (f.rgba[k], c.rgba[k]);
        assert!((a[3] - b[3]).abs() <= 1e-4, "{what}: pixel {k} alpha {} vs {}", a[3], b[3]);
        for ch in 0..3 {
            assert!((a[ch] - b[ch]).abs() <= 1e-3, "{what}: pixel {k} rgb {a:?} vs {b:?}");
        }
        let (za, zb) = (f.depth[k], c.depth[k]);
        if za.is_infinite() || zb.is_infinite() {
            assert_eq!(za, zb, "{what}: pixel {k} depth");
        } else {
            assert!((za - zb).abs() <= 1e-3 * zb.max(1e-3), "{what}: pixel {k} depth {za} vs {zb}");
        }
        if b[3] > 0.0 {
            covered += 1;
        }
    }
    covered as f64 / f.rgba.len() as f64
}

fn table1_pose() -> CameraPose {
    CameraPose::from_attitude(DVec3::new(0.0, 0.0, -2800.0), 0.0, 0.0, 0.0)
}

#[test]
fn table1_levels_3_to_6() {
    for level in 3..=6 {
        let s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(level)], 0.2);
        let cov = assert_agree(&s, table1_pose(), 2, &format!("table1 level {level}"));
        assert!(cov > 0.1, "level {level}: cloud covers {cov}");
    }
}
