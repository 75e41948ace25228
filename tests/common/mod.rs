//! Helpers shared by the integration tests (each test crate uses some).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub mod random;

/// The frame of `cfg`'s static camera (`camera.*`) at scene time `t`,
/// rendered by `alg` on two threads.
pub fn render_config(
    cfg: &cloudslice::config::Config,
    alg: cloudslice::scene::Algorithm,
    t: f64,
) -> cloudslice::composite::FrameBuffer {
    let scene = cfg.scene();
    cloudslice::render::Renderer::new(alg, 2)
        .unwrap()
        .render(&scene.frame(cfg.camera_pose(), t))
        .0
}

/// The EXR file's bytes with its `renderTimeMs` value (the only field that
/// varies between runs of the same config) zeroed.
pub fn without_render_time(path: &Path) -> Vec<u8> {
    let mut bytes = std::fs::read(path).unwrap();
    let key = b"renderTimeMs\0float\0";
    let at = bytes
        .windows(key.len())
        .position(|w| w == key)
        .expect("renderTimeMs attribute")
        + key.len()
        + 4;
    bytes[at..at + 4].fill(0);
    bytes
}

/// An executable shell script `name` in `dir` (a stand-in for ffmpeg).
pub fn script(dir: &Path, name: &str, body: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt as _;
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}
