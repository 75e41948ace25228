//! Fast ≡ classic (SPEC section 5's tolerance) on the scenes issue 2 lists,
//! and a single sphere against its closed form.

use cloudslice::camera::{CameraPose, Projection, ProjectionKind};
use cloudslice::composite::FrameBuffer;
use cloudslice::model::CloudSpec;
use cloudslice::render::Renderer;
use cloudslice::scene::{Algorithm, RenderOptions, Scene, Shading};
use glam::DVec3;

/// The default cloud at level `levels`, with the SPEC's 30° jitter.
fn cloud(levels: u32) -> CloudSpec {
    cloudslice::config::CloudConfig {
        levels,
        jitter_deg: 30.0,
        ..Default::default()
    }
    .spec()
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

/// The fast renderer on `threads` threads with bands `band_width` columns
/// wide (`None`: the default for the image height) and occlusion on or off.
fn fast_renderer(threads: usize, band_width: Option<u32>, occlusion: bool) -> Renderer {
    Renderer::new(Algorithm::Fast, threads)
        .unwrap()
        .with_fast_options(cloudslice::fast::FastOptions {
            band_width,
            occlusion,
        })
}

/// Asserts SPEC section 5's tolerance and returns the covered share.
fn assert_agree(scene: &Scene, pose: CameraPose, threads: usize, what: &str) -> f64 {
    assert_agree_at(scene, pose, 0.0, threads, what)
}

/// [`assert_agree`] at scene time `t`.
fn assert_agree_at(scene: &Scene, pose: CameraPose, t: f64, threads: usize, what: &str) -> f64 {
    let f = render(scene, pose, t, Algorithm::Fast, threads);
    let c = render(scene, pose, t, Algorithm::Classic, threads);
    let mut covered = 0usize;
    for k in 0..f.rgba().len() {
        let (a, b) = (f.rgba()[k], c.rgba()[k]);
        assert!(
            (a[3] - b[3]).abs() <= 1e-4,
            "{what}: pixel {k} alpha {} vs {}",
            a[3],
            b[3]
        );
        for ch in 0..3 {
            assert!(
                (a[ch] - b[ch]).abs() <= 1e-3,
                "{what}: pixel {k} rgb {a:?} vs {b:?}"
            );
        }
        let (za, zb) = (f.depth()[k], c.depth()[k]);
        if za.is_infinite() || zb.is_infinite() {
            assert_eq!(za, zb, "{what}: pixel {k} depth");
        } else {
            assert!(
                (za - zb).abs() <= 1e-3 * zb.max(1e-3),
                "{what}: pixel {k} depth {za} vs {zb}"
            );
        }
        if b[3] > 0.0 {
            covered += 1;
        }
    }
    covered as f64 / f.rgba().len() as f64
}

fn table1_pose() -> CameraPose {
    CameraPose::from_attitude(DVec3::new(0.0, 0.0, -2800.0), 0.0, 0.0, 0.0)
}

/// A pose that sees the table1 cloud from elsewhere (another frame).
fn other_pose() -> CameraPose {
    CameraPose::from_attitude(DVec3::new(300.0, 50.0, -2500.0), -10.0, 2.0, 0.0)
}

#[test]
fn table1_levels_3_to_7() {
    // Level 7 at this size puts most leaves under parents one run of rows
    // tall (the fast renderer's grouped leaf path).
    for level in 3..=7 {
        let s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(level)], 0.2);
        let cov = assert_agree(&s, table1_pose(), 2, &format!("table1 level {level}"));
        assert!(cov > 0.1, "level {level}: cloud covers {cov}");
    }
}

#[test]
fn eye_inside_base_sphere() {
    let s = scene(ProjectionKind::Pinhole, 120, 90, vec![cloud(4)], 0.2);
    let pose = CameraPose::from_attitude(DVec3::new(100.0, 150.0, -300.0), 25.0, -10.0, 5.0);
    assert_agree(&s, pose, 2, "eye inside base sphere");
}

#[test]
fn eye_inside_leaf_sphere() {
    let spec = cloud(4);
    let gen = cloudslice::model::CloudGenerator::new(spec.clone());
    let mut leaves = Vec::new();
    gen.for_each_at_level(4, 0.0, |s| leaves.push(*s));
    // A leaf, and the eye a third of its radius from its centre.
    let leaf = leaves[leaves.len() / 3];
    let eye = leaf.center + DVec3::new(0.2, 0.1, -0.25) * leaf.radius;
    let s = scene(ProjectionKind::Pinhole, 120, 90, vec![spec], 0.2);
    for heading in [0.0, 135.0] {
        let pose = CameraPose::from_attitude(eye, heading, 15.0, 0.0);
        let cov = assert_agree(&s, pose, 2, "eye inside leaf sphere");
        assert_eq!(cov, 1.0, "inside a sphere every ray meets it");
    }
}

#[test]
fn cloud_half_behind_the_eye() {
    let s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(4)], 0.2);
    let pose = CameraPose::from_attitude(DVec3::new(1100.0, 0.0, 0.0), -20.0, 0.0, 0.0);
    // The base sphere straddles the eye's plane.
    let c = pose.world_to_camera(DVec3::ZERO);
    assert!(c.z.abs() < 1000.0);
    let cov = assert_agree(&s, pose, 2, "half behind");
    assert!(cov > 0.05);
}

#[test]
fn angular_projection() {
    let s = scene(ProjectionKind::Angular, 160, 120, vec![cloud(4)], 0.2);
    assert_agree(&s, table1_pose(), 2, "angular");
    // A wide angular view from inside, past 180°.
    let mut wide = scene(ProjectionKind::Angular, 160, 80, vec![cloud(4)], 0.2);
    wide.projection = Projection::new(ProjectionKind::Angular, 160, 80, 240.0, Some(120.0));
    let pose = CameraPose::from_attitude(DVec3::new(0.0, -200.0, -600.0), 10.0, 0.0, 0.0);
    assert_agree(&wide, pose, 2, "angular 240°");
}

/// A band wider than a half turn once missed every sphere that both its
/// edge planes passed on one side: in a 300° angular view 60 columns wide
/// (one band by default), a cloud 100° right of the view's centre, more
/// than a half turn from the band's left edge, was not drawn at all
/// (found by `tests/random_agreement.rs`). Bands are now cut to a quarter
/// turn (`Projection::max_band_columns`), whatever `render.band_width`
/// asks.
#[test]
fn one_band_across_a_wide_angular_view() {
    let mut wide = scene(ProjectionKind::Angular, 60, 20, vec![cloud(3)], 0.2);
    wide.projection = Projection::new(ProjectionKind::Angular, 60, 20, 300.0, Some(60.0));
    let pose = CameraPose::from_attitude(DVec3::new(0.0, 0.0, -3000.0), -100.0, 0.0, 0.0);
    let cov = assert_agree(&wide, pose, 2, "a cloud 100° right in a 300° view");
    assert!(cov > 0.01, "the cloud is in view: {cov}");
    let frame = wide.frame(pose, 0.0);
    let (columns, _) = fast_renderer(2, Some(1), true).render(&frame);
    for band_width in [60, 45, 4096] {
        let (fb, _) = fast_renderer(2, Some(band_width), true).render(&frame);
        assert!(
            fb == columns,
            "bands of {band_width} columns changed the image"
        );
    }
}

#[test]
fn pitched_and_rolled_camera() {
    let s = scene(ProjectionKind::Pinhole, 120, 120, vec![cloud(4)], 0.2);
    let pose = CameraPose::from_attitude(DVec3::new(300.0, -2500.0, -600.0), 30.0, 80.0, 120.0);
    let cov = assert_agree(&s, pose, 2, "pitch 80 roll 120");
    assert!(cov > 0.05, "the camera looks up at the cloud: {cov}");
}

#[test]
fn early_exit_on_and_off_and_threads() {
    for min_t in [0.0, 0.2, 0.6] {
        let s = scene(ProjectionKind::Pinhole, 96, 72, vec![cloud(5)], min_t);
        for threads in [1, 3] {
            assert_agree(
                &s,
                table1_pose(),
                threads,
                &format!("min_t {min_t} threads {threads}"),
            );
        }
    }
}

#[test]
fn several_clouds_overlapping() {
    let mut second = cloud(4);
    second.center = DVec3::new(700.0, 300.0, 600.0);
    second.seed = 7;
    second.radius = 800.0;
    let s = scene(
        ProjectionKind::Pinhole,
        128,
        96,
        vec![cloud(4), second],
        0.2,
    );
    assert_agree(&s, table1_pose(), 2, "two clouds");
}

/// One sphere (level 0): the alpha of a pixel is `1 − T'` from the chord
/// whose length follows from the ray's distance to the centre.
#[test]
fn single_sphere_closed_form() {
    let mut one = cloud(0);
    one.radius = 100.0;
    one.center = DVec3::new(30.0, -20.0, 500.0);
    let (w, h) = (64u32, 48u32);
    let s = scene(ProjectionKind::Pinhole, w, h, vec![one.clone()], 0.0);
    let pose = CameraPose::from_attitude(DVec3::ZERO, 0.0, 0.0, 0.0);
    let sigma = -(0.02f64.ln()) / one.visibility;
    let mut checked = 0;
    for alg in [Algorithm::Fast, Algorithm::Classic] {
        let fb = render(&s, pose, 0.0, alg, 2);
        for j in 0..h {
            for i in 0..w {
                let dir = s.projection.spec_direction(i, j).normalize();
                let dist = one.center.cross(dir).length();
                let a = fb.rgba()[fb.index(i, j)][3] as f64;
                if dist >= one.radius {
                    assert_eq!(a, 0.0);
                    continue;
                }
                let chord = 2.0 * (one.radius * one.radius - dist * dist).sqrt();
                let f = 1.0 - dist / one.radius;
                let t_mod = (-sigma * chord).exp() * f + 1.0 - f;
                assert!(
                    (a - (1.0 - t_mod)).abs() < 1e-6,
                    "{alg:?} ({i},{j}): {a} vs {}",
                    1.0 - t_mod
                );
                let z = fb.depth()[fb.index(i, j)] as f64;
                let entry = one.center.dot(dir) - chord / 2.0;
                assert!((z - entry).abs() < 1e-3, "depth {z} vs {entry}");
                checked += 1;
            }
        }
    }
    assert!(checked > 200, "{checked} pixels inside the disc");
    // With the early exit the centre ray goes opaque: A = 1, colour renormalised.
    one.center = DVec3::new(0.0, 0.0, 500.0);
    let s = scene(ProjectionKind::Pinhole, w, h, vec![one], 0.2);
    for alg in [Algorithm::Fast, Algorithm::Classic] {
        let fb = render(&s, pose, 0.0, alg, 1);
        let dir = s.projection.spec_direction(w / 2, h / 2).normalize();
        let px = fb.rgba()[fb.index(w / 2, h / 2)];
        assert_eq!(px[3], 1.0);
        let cos_sun = {
            let c = DVec3::new(0.0, 0.0, 500.0);
            let entry = c.dot(dir) - (100.0f64.powi(2) - c.cross(dir).length_squared()).sqrt();
            ((dir * entry - c) / 100.0).dot(s.shading.sun_direction)
        };
        let expect = s.shading.color(cos_sun);
        for ch in 0..3 {
            assert!(
                (px[ch] as f64 - expect[ch]).abs() < 1e-5,
                "{alg:?} {px:?} vs {expect:?}"
            );
        }
    }
}

#[test]
fn deterministic_across_runs_and_threads() {
    let s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(5)], 0.2);
    for alg in [Algorithm::Fast, Algorithm::Classic] {
        let a = render(&s, table1_pose(), 0.0, alg, 1);
        let b = render(&s, table1_pose(), 0.0, alg, 2);
        let c = render(&s, table1_pose(), 0.0, alg, 2);
        assert!(a == b && b == c, "{alg:?} differs across runs or threads");
    }
}

/// Occlusion culling changes the work, never the image: bit for bit the
/// frame of computing and sorting every hit.
#[test]
fn occlusion_is_exact() {
    let s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(6)], 0.2);
    let inside = CameraPose::from_attitude(DVec3::new(50.0, 100.0, -200.0), 30.0, 5.0, 0.0);
    for pose in [table1_pose(), inside] {
        let frame = s.frame(pose, 0.0);
        let mut images = Vec::new();
        for (occlusion, band_width) in [(false, 16), (true, 16), (true, 5), (true, 160)] {
            let (fb, stats) = fast_renderer(2, Some(band_width), occlusion).render(&frame);
            images.push((fb, stats));
        }
        let (reference, full) = &images[0];
        for (fb, stats) in &images[1..] {
            assert!(fb == reference, "occlusion or band width changed the image");
            assert!(
                stats.hits_computed < full.hits_computed,
                "occlusion saved nothing"
            );
        }
    }
}

/// Rendering into a reused buffer (of another size, full of NaN) gives the
/// very frame a fresh buffer gets: every pixel is overwritten, by both
/// algorithms.
#[test]
fn render_into_overwrites_every_pixel() {
    let s = scene(ProjectionKind::Pinhole, 97, 61, vec![cloud(5)], 0.2);
    let frame = s.frame(table1_pose(), 0.0);
    for alg in [Algorithm::Fast, Algorithm::Classic] {
        let r = Renderer::new(alg, 2).unwrap();
        let (fresh, _) = r.render(&frame);
        for (w, h) in [(97, 61), (200, 150), (10, 3)] {
            let mut reused = FrameBuffer::new(w, h);
            reused.rgba_mut().fill([f32::NAN; 4]);
            reused.depth_mut().fill(f32::NAN);
            r.render_into(&frame, &mut reused);
            assert!(reused == fresh, "{alg:?}: reused {w}x{h} buffer differs");
        }
    }
}

/// One buffer through frames whose clouds cover different pixels (a
/// moving camera), other band widths and the classic renderer, and after
/// writes of its own: each time it holds exactly the frame a fresh buffer
/// gets. The fast renderer skips clearing the pixels the buffer knows
/// clear; this is what would show a pixel wrongly taken as clear.
#[test]
fn reused_buffer_follows_the_frames() {
    let s = scene(ProjectionKind::Pinhole, 160, 130, vec![cloud(5)], 0.2);
    let here = s.frame(table1_pose(), 0.0);
    let there = s.frame(other_pose(), 0.0);
    let fast = Renderer::new(Algorithm::Fast, 2).unwrap();
    let narrow = fast_renderer(2, Some(8), true);
    let classic = Renderer::new(Algorithm::Classic, 2).unwrap();
    let (fresh_here, _) = fast.render(&here);
    let (fresh_there, _) = fast.render(&there);
    assert!(fresh_here != fresh_there, "the two frames must differ");
    let mut fb = FrameBuffer::new(1, 1);
    let steps: [(&Renderer, _, _, &str); 6] = [
        (&fast, &here, &fresh_here, "fast here"),
        (&fast, &there, &fresh_there, "fast there after here"),
        (&narrow, &here, &fresh_here, "narrow bands here"),
        (&fast, &there, &fresh_there, "fast there after narrow"),
        (&fast, &there, &fresh_there, "fast there again"),
        (&fast, &here, &fresh_here, "fast here after there"),
    ];
    for (r, frame, fresh, what) in steps {
        r.render_into(frame, &mut fb);
        assert!(fb == *fresh, "{what}");
    }
    // Writes from outside, at pixels the fast renderer left clear.
    let sky = fresh_here.rgba().iter().position(|p| p[3] == 0.0).unwrap();
    fb.rgba_mut()[sky] = [f32::NAN; 4];
    fb.depth_mut()[sky + 1] = 1.0;
    fast.render_into(&here, &mut fb);
    assert!(fb == fresh_here, "after writes of its own");
    classic.render_into(&there, &mut fb);
    fast.render_into(&here, &mut fb);
    assert!(fb == fresh_here, "fast after classic");
}

/// One renderer alternating image sizes (its threads' scratch changes
/// layout between frames, and is otherwise left clean by each band for
/// the next) gives what a new renderer gives each time.
#[test]
fn one_renderer_across_image_sizes() {
    let sizes = [(160, 120), (97, 61), (160, 120), (200, 150), (97, 61)];
    let r = Renderer::new(Algorithm::Fast, 2).unwrap();
    let mut fb = FrameBuffer::new(0, 0);
    for (w, h) in sizes {
        let s = scene(ProjectionKind::Pinhole, w, h, vec![cloud(6)], 0.2);
        let frame = s.frame(table1_pose(), 0.0);
        r.render_into(&frame, &mut fb);
        let (fresh, _) = Renderer::new(Algorithm::Fast, 2).unwrap().render(&frame);
        assert!(fb == fresh, "{w}x{h} after other sizes differs");
    }
}

/// The fast renderer schedules bands by the last frame's costs: a renderer
/// with history (of this frame or another) gives the same bits as a new one.
#[test]
fn band_schedule_never_changes_the_image() {
    let s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(6)], 0.2);
    let frame = s.frame(table1_pose(), 0.0);
    let other = s.frame(other_pose(), 0.0);
    let r = fast_renderer(3, Some(8), true);
    let (first, _) = r.render(&frame);
    let (again, _) = r.render(&frame);
    r.render(&other);
    let (after_other, _) = r.render(&frame);
    assert!(first == again && again == after_other);
}

/// Level of detail is one rule for both renderers (where to stop, the
/// stand-in's density and extent): with it on they still agree to SPEC
/// section 5's tolerance, and it does cut the work.
#[test]
fn level_of_detail_agrees() {
    let mut s = scene(ProjectionKind::Pinhole, 160, 120, vec![cloud(7)], 0.2);
    let exact_work = render_stats(&s);
    s.options.lod_pixel_fraction = Some(3.0);
    let covered = assert_agree(&s, table1_pose(), 2, "LOD 3 px");
    assert!(covered > 0.05, "the cloud is there");
    assert!(render_stats(&s) < exact_work, "LOD did not cut the work");
}

fn render_stats(s: &Scene) -> u64 {
    let r = Renderer::new(Algorithm::Fast, 2).unwrap();
    r.render(&s.frame(table1_pose(), 0.0)).1.spheres_tested
}

/// The x86-64-v3 build of the fast renderer (AVX2, FMA, BMI; chosen at run
/// time) renders the baseline build's image bit for bit, and so does the
/// classic one's: the scene from outside and from inside the cloud, exact
/// and with level of detail. Without those features both runs take the
/// baseline (said on stderr), and the test checks only that.
#[test]
fn wide_isa_renders_the_baseline_image() {
    use cloudslice::cpu::Isa;
    if !cloudslice::cpu::has_x86_64_v3() {
        eprintln!("this CPU lacks x86-64-v3: both builds are the baseline");
    }
    let inside = CameraPose::from_attitude(DVec3::new(50.0, 100.0, -200.0), 30.0, 5.0, 0.0);
    for lod in [None, Some(2.0)] {
        let s = Scene::new(
            Projection::new(ProjectionKind::Pinhole, 160, 120, 60.0, None),
            vec![cloud(7)],
            Shading::default(),
            RenderOptions {
                min_transmittance: 0.2,
                lod_pixel_fraction: lod,
            },
        );
        for pose in [table1_pose(), inside] {
            let frame = s.frame(pose, 0.0);
            let mut images = Vec::new();
            for alg in [Algorithm::Fast, Algorithm::Classic] {
                for isa in [Isa::Baseline, Isa::Detect] {
                    let r = Renderer::new(alg, 2).unwrap().with_isa(isa);
                    images.push((alg, isa, r.render(&frame).0));
                }
            }
            let (_, _, reference) = &images[0];
            for (alg, isa, fb) in &images[1..] {
                assert!(
                    fb == reference,
                    "{alg:?} {isa:?} differs from the fast baseline (lod {lod:?})"
                );
            }
        }
    }
}

/// The default flight 3.7 s in, where the eye is inside many leaf spheres
/// at once (21 at 800×600): every ray enters each of them at 0, so their
/// hits tie on entry and are ordered by sun cosine (`Hit::before`), in
/// lists that saturate at entry 0, and the hits that come later tie the
/// saturation depth (328 k such stores in the two frames at 100 m). The
/// fast image is the classic one, occlusion changes no bit of it (nor
/// does the baseline build), and without occlusion the fast renderer
/// stores the classic one's hits, no leaf twice (those holding the eye
/// are queued before the descent, `fast::eye`). (A tied hit that
/// composites after the saturating one used to be kept in the list; here
/// a later hit in front always cut it off again, so these frames could
/// not show it: `fast::pixels`' `saturated_lists_keep_only_what_composites`
/// does.)
#[test]
fn eye_inside_many_leaf_spheres() {
    for visibility in [100.0, 5.0] {
        let sets = [
            "image.width=160".to_string(),
            "image.height=120".to_string(),
            format!("cloud.visibility={visibility}"),
        ];
        let cfg =
            cloudslice::config::parse(cloudslice::config::DEFAULT_YAML, "default", &sets).unwrap();
        let path = cloudslice::path::FlightPath::new(&cfg.path, &cfg.camera).unwrap();
        let s = cfg.scene();
        for t in [3.7, 3.73] {
            let pose = path.pose_at(t);
            let what = format!("default flight at {t} s, visibility {visibility} m");
            let cov = assert_agree_at(&s, pose, t, 2, &what);
            assert_eq!(cov, 1.0, "inside a sphere every ray meets it");
            let frame = s.frame(pose, t);
            let [(full, all), (culled, _)] =
                [false, true].map(|occlusion| fast_renderer(2, None, occlusion).render(&frame));
            assert!(culled == full, "{what}: occlusion changed the image");
            // Each leaf rendered once, those holding the eye (queued before
            // the descent, `fast::eye`) included: without occlusion every
            // chord is stored, the classic renderer's count.
            let classic = Renderer::new(Algorithm::Classic, 2)
                .unwrap()
                .render(&frame)
                .1;
            assert_eq!(all.hits_computed, classic.hits_computed, "{what}");
            // The baseline build of that band loop renders the same bits.
            let baseline = Renderer::new(Algorithm::Fast, 2)
                .unwrap()
                .with_isa(cloudslice::cpu::Isa::Baseline)
                .render(&frame)
                .0;
            assert!(baseline == culled, "{what}: the baseline build differs");
        }
    }
}
