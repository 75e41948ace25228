//! `Scene::table1`, the benchmark scene the renderer crate's own tests
//! render (they cannot read configs), is the scene of `configs/table1.yaml`
//! (SPEC section 6) field by field, at every level and size those tests use,
//! and renders the same image bit for bit.

use cloudslice::config;
use cloudslice::render::Renderer;
use cloudslice::scene::{Algorithm, Scene};

#[test]
fn scene_table1_is_the_table1_config() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/table1.yaml"))
        .unwrap();
    for (levels, width, height) in [(8, 800, 600), (6, 800, 600), (6, 200, 150), (8, 160, 120)] {
        let sets = [
            format!("cloud.levels={levels}"),
            format!("image.width={width}"),
            format!("image.height={height}"),
        ];
        let cfg = config::parse(&text, "table1.yaml", &sets).unwrap();
        let from_config = cfg.scene();
        let (scene, pose) = Scene::table1(levels, width, height);
        assert_eq!(pose, cfg.camera_pose());
        // `Projection` holds only what its constructor derives from these
        // and has no `PartialEq`: its debug text covers every field.
        assert_eq!(
            format!("{:?}", scene.projection),
            format!("{:?}", from_config.projection)
        );
        let specs = |s: &Scene| s.clouds.iter().map(|g| g.spec.clone()).collect::<Vec<_>>();
        assert_eq!(specs(&scene), specs(&from_config));
        assert_eq!(scene.shading, from_config.shading);
        assert_eq!(scene.options, from_config.options);
        if width == 200 {
            let renderer = Renderer::new(Algorithm::Fast, 1).unwrap();
            let (a, _) = renderer.render(&scene.frame(pose, 0.0));
            let (b, _) = renderer.render(&from_config.frame(cfg.camera_pose(), 0.0));
            assert!(a == b, "the same image");
            assert!(a.rgba().iter().any(|p| p[3] > 0.0), "the cloud is in view");
        }
    }
}
