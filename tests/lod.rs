//! Level of detail against the exact image (issue 4): on the table1 scene
//! at level 10, and at level 8 from twice the distance, mean |ΔA| ≤ 0.01 and
//! its 99th percentile ≤ 0.05; and LOD must actually cut the work.

use cloudslice::bench::{alpha_error, DEFAULT_LOD_FRACTION};
use cloudslice::config;
use cloudslice::render::Renderer;
use cloudslice::scene::Algorithm;

fn render(
    sets: &[&str],
) -> (
    cloudslice::composite::FrameBuffer,
    cloudslice::scene::RenderStats,
) {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let cfg = config::load(Some(std::path::Path::new("configs/table1.yaml")), &sets)
        .expect("config")
        .config;
    let r = Renderer::new(Algorithm::Fast, 2).unwrap();
    r.render(&cfg.scene().frame(cfg.camera_pose(), 0.0))
}

fn check(extra: &[&str], what: &str) {
    let lod = format!("render.lod_pixel_fraction={DEFAULT_LOD_FRACTION}");
    let (exact, exact_stats) = render(extra);
    let mut with_lod: Vec<&str> = extra.to_vec();
    with_lod.push(&lod);
    let (approx, lod_stats) = render(&with_lod);
    let (mean, p99) = alpha_error(&approx, &exact);
    eprintln!(
        "{what}: mean |dA| {mean:.5}, p99 {p99:.5}; tested {} -> {}",
        exact_stats.spheres_tested, lod_stats.spheres_tested
    );
    assert!(mean <= 0.01, "{what}: mean |dA| = {mean}");
    assert!(p99 <= 0.05, "{what}: p99 |dA| = {p99}");
    assert!(
        lod_stats.spheres_tested < exact_stats.spheres_tested,
        "{what}: LOD did not cut the work"
    );
    assert!(
        approx.rgba().iter().filter(|p| p[3] > 0.0).count() > 10_000,
        "{what}: the cloud is there"
    );
}

#[test]
fn level_10_table1() {
    check(&["cloud.levels=10"], "level 10");
}

#[test]
fn level_8_twice_the_distance() {
    check(
        &["cloud.levels=8", "camera.position=[0,0,-5600]"],
        "level 8 at 2x",
    );
}
