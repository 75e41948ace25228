//! The example of this crate's README, compiled and run: an image
//! generator that owns its camera builds a scene by hand and renders each
//! frame into one reused buffer, on any number of threads with the same
//! bits.

use cloudslice_render::camera::{CameraPose, Projection, ProjectionKind};
use cloudslice_render::composite::FrameBuffer;
use cloudslice_render::model::CloudSpec;
use cloudslice_render::render::Renderer;
use cloudslice_render::scene::{Algorithm, RenderOptions, Scene, Shading};
use glam::DVec3;

/// The README's scene: one level-6 cloud 1 km across, a pinhole camera
/// of 60° across, the early exit at its default.
fn readme_scene(width: u32, height: u32) -> Scene {
    let projection = Projection::new(ProjectionKind::Pinhole, width, height, 60.0, None);
    let cloud = CloudSpec {
        center: DVec3::ZERO,
        radius: 1000.0,
        levels: 6,
        child_scale: 0.58,
        jitter_deg: 45.0,
        flatten: 0.5,
        seed: 7,
        visibility: 100.0,
        wind: DVec3::new(5.0, 0.0, 0.0),
        evolution: 0.0,
    };
    Scene::new(
        projection,
        vec![cloud],
        Shading::default(),
        RenderOptions::default(),
    )
}

/// Renders the README's flight (the eye approaching along the z axis,
/// 0.1 s a frame) on `threads` threads; returns every frame's RGBA and
/// the hits each composited.
fn readme_flight(threads: usize) -> Vec<(Vec<[f32; 4]>, u64)> {
    let scene = readme_scene(160, 120);
    let renderer = Renderer::new(Algorithm::Fast, threads).unwrap();
    let mut fb = FrameBuffer::new(160, 120);
    let mut frames = Vec::new();
    for i in 0..5 {
        let t = 0.1 * f64::from(i);
        let eye = DVec3::new(0.0, 0.0, -3000.0 + 100.0 * f64::from(i));
        let frame = scene.frame(CameraPose::from_attitude(eye, 0.0, 0.0, 0.0), t);
        let stats = renderer.render_into(&frame, &mut fb);
        frames.push((fb.rgba().to_vec(), stats.hits_composited));
    }
    frames
}

#[test]
fn the_readme_flight_renders_the_cloud_the_same_on_any_thread_count() {
    let one = readme_flight(1);
    // The cloud is ahead in every frame: hits, and an opaque centre.
    for (rgba, hits) in &one {
        assert!(*hits > 1_000, "{hits} hits");
        let centre = rgba[60 * 160 + 80];
        assert_eq!(centre[3], 1.0, "the centre pixel is opaque: {centre:?}");
        // Scene-linear (a lit side may exceed 1), never negative or
        // NaN; alpha in [0, 1], and no colour without alpha.
        assert!(rgba.iter().all(|p| {
            p[..3].iter().all(|&c| c >= 0.0 && c.is_finite())
                && (0.0..=1.0).contains(&p[3])
                && (p[3] > 0.0 || p[..3] == [0.0; 3])
        }));
        // A corner is sky (the cloud, 1 km across from 3 km, fills about
        // a third of the 60° view).
        assert_eq!(rgba[0][3], 0.0);
    }
    // The eye comes closer: the cloud covers more pixels frame by frame.
    let covered = |rgba: &Vec<[f32; 4]>| rgba.iter().filter(|p| p[3] > 0.0).count();
    assert!(covered(&one[4].0) > covered(&one[0].0));
    // The same bits on two threads.
    let two = readme_flight(2);
    for ((a, ha), (b, hb)) in one.iter().zip(&two) {
        assert_eq!(ha, hb);
        assert!(a
            .iter()
            .zip(b)
            .all(|(p, q)| p.map(f32::to_bits) == q.map(f32::to_bits)));
    }
}
