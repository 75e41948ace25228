//! The README's "Using the library" example, compiled and run: a flight
//! simulator's image generator renders each frame of its own camera into
//! one reused buffer.

use cloudslice::composite::FrameBuffer;
use cloudslice::config;
use cloudslice::path::FlightPath;
use cloudslice::render::Renderer;

#[test]
fn the_readme_example_renders_a_flight() -> Result<(), Box<dyn std::error::Error>> {
    let mut seen = 0;
    // README "Using the library" begins.
    let sets = ["image.width=160", "image.height=120"].map(String::from);
    let cfg = config::load(None, &sets)?.config; // the built-in default, validated
    let scene = cfg.scene(); // the clouds, light and projection
    let renderer = Renderer::new(cfg.render.algorithm, 0)?; // 0: a thread per core
    let path = FlightPath::new(&cfg.path, &cfg.camera)?; // or your own camera
    let mut fb = FrameBuffer::new(cfg.image.width, cfg.image.height);
    for i in (0..path.frame_count()).step_by(30) {
        let frame = scene.frame(path.pose_of(i), path.time_of(i));
        let stats = renderer.render_into(&frame, &mut fb);
        // fb.rgba(): premultiplied linear RGBA, row by row from the top;
        // fb.depth(): metres along each ray to the first sphere (∞: none).
        println!("frame {i}: {} hits composited", stats.hits_composited);
        // README "Using the library" ends.
        seen += fb.rgba().iter().any(|p| p[3] > 0.0) as usize;
        let alone = renderer.render(&frame).0;
        assert_eq!(
            alone.rgba(),
            fb.rgba(),
            "frame {i}: a reused buffer is a fresh one"
        );
    }
    assert!(seen >= 4, "the cloud is in view in {seen} of the 7 frames");
    Ok(())
}

/// The README shows the example above as it is here.
#[test]
fn the_readme_shows_this_example() {
    let trimmed = |text: &str| -> Vec<String> {
        text.lines()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect()
    };
    let this = std::fs::read_to_string("tests/library.rs").unwrap();
    let example = this
        .split("// README \"Using the library\" begins.\n")
        .nth(1)
        .and_then(|rest| rest.split("// README \"Using the library\" ends.").next())
        .unwrap();
    let readme = std::fs::read_to_string("README.md").unwrap();
    let block = readme
        .split("## Using the library")
        .nth(1)
        .and_then(|rest| rest.split("```rust\n").nth(1))
        .and_then(|rest| rest.split("```").next())
        .unwrap();
    let mut shown = trimmed(block);
    assert_eq!(shown.pop().as_deref(), Some("}"), "the loop's end");
    assert_eq!(shown, trimmed(example));
}
