//! Scale invariance: every length of a scene (the camera's position, the
//! clouds' centres, radii, visibility and wind) times a power of two gives
//! the same image bit for bit, and depths times that power.
//!
//! SPEC sections 1–4 are homogeneous in length: a ray's slopes, `h / r`,
//! `σ l` and the normals do not change when every length does, and a power
//! of two scales every product and sum exactly (no rounding changes) as
//! long as nothing overflows or underflows. So any difference is a length
//! the code holds in absolute units (an epsilon in metres, a fixed near
//! plane), or arithmetic that overflows at the edge of the lengths
//! `Config::validate` allows; this test runs both renderers at both edges.

mod common;

use cloudslice::config::{self, Config, MAX_LENGTH, MIN_LENGTH};
use cloudslice::scene::Algorithm;
use common::render_config;

/// `configs/NAME.yaml` at `w` × `h`, `levels`, with every length times
/// `scale`.
fn scaled(name: &str, (w, h): (u32, u32), levels: u32, scale: f64) -> Config {
    let text = std::fs::read_to_string(format!("configs/{name}.yaml")).unwrap();
    let base = config::parse(&text, name, &[]).unwrap();
    let v3 = |v: [f64; 3]| format!("[{}, {}, {}]", v[0] * scale, v[1] * scale, v[2] * scale);
    let c = &base.cloud;
    // The pose of the path's first keyframe, or of `camera`: the frame of
    // a flight that starts inside the cloud, for `inside_cloud`.
    let (position, angles) = match base.path.keyframes.first() {
        Some(k) => (
            k.position,
            [k.heading_deg, k.pitch_deg, k.roll_deg].map(|a| a.unwrap_or(0.0)),
        ),
        None => (
            base.camera.position,
            [
                base.camera.heading_deg,
                base.camera.pitch_deg,
                base.camera.roll_deg,
            ],
        ),
    };
    let sets = [
        format!("image.width={w}"),
        format!("image.height={h}"),
        format!("cloud.levels={levels}"),
        format!("cloud.center={}", v3(c.center)),
        format!("cloud.radius={}", c.radius * scale),
        format!("cloud.visibility={}", c.visibility * scale),
        format!("cloud.wind={}", v3(c.wind)),
        format!("camera.position={}", v3(position)),
        format!("camera.heading_deg={}", angles[0]),
        format!("camera.pitch_deg={}", angles[1]),
        format!("camera.roll_deg={}", angles[2]),
    ];
    // Parsing validates: a scale past the allowed lengths fails here.
    config::parse(&text, name, &sets).unwrap_or_else(|e| panic!("{name} at scale {scale}: {e}"))
}

/// Asserts that `cfg` at `2^k` renders `base` bit for bit, depths × `2^k`.
fn assert_scaled_alike(name: &str, size: (u32, u32), levels: u32, t: f64, k: i32) {
    let s = 2f64.powi(k);
    let (base, big) = (
        scaled(name, size, levels, 1.0),
        scaled(name, size, levels, s),
    );
    for alg in [Algorithm::Fast, Algorithm::Classic] {
        let (a, b) = (render_config(&base, alg, t), render_config(&big, alg, t));
        let covered = a.rgba().iter().filter(|p| p[3] > 0.0).count();
        assert!(
            covered > a.rgba().len() / 20,
            "{name}: the cloud is in view"
        );
        for i in 0..a.rgba().len() {
            let (pa, pb) = (a.rgba()[i], b.rgba()[i]);
            assert!(
                pa.map(f32::to_bits) == pb.map(f32::to_bits),
                "{name} {alg:?} at 2^{k}: pixel {i} {pa:?} against {pb:?}"
            );
            let (za, zb) = (a.depth()[i], b.depth()[i]);
            assert!(
                (za * s as f32).to_bits() == zb.to_bits(),
                "{name} {alg:?} at 2^{k}: pixel {i} depth {za} × 2^{k} against {zb}"
            );
        }
    }
}

/// The smallest and largest powers of two that keep every length of
/// `configs/NAME.yaml` within what `validate` allows.
fn edges(name: &str) -> (i32, i32) {
    let cfg = scaled(name, (8, 8), 1, 1.0);
    let c = &cfg.cloud;
    let largest = [c.radius, c.visibility]
        .into_iter()
        .chain(c.center.iter().chain(&cfg.camera.position).map(|x| x.abs()))
        .chain(c.wind.iter().map(|x| x.abs()))
        .fold(0.0, f64::max);
    let smallest = c.radius.min(c.visibility);
    (
        (MIN_LENGTH / smallest).log2().ceil() as i32,
        (MAX_LENGTH / largest).log2().floor() as i32,
    )
}

#[test]
fn the_default_frame_is_the_same_at_either_edge_of_the_allowed_lengths() {
    let (lo, hi) = edges("default");
    assert!(lo < -10 && hi > 10, "{lo}..{hi}");
    for k in [lo, -1, 3, hi] {
        assert_scaled_alike("default", (96, 72), 5, 1.5, k);
    }
}

#[test]
fn a_frame_inside_the_cloud_is_the_same_at_either_edge_of_the_allowed_lengths() {
    let (lo, hi) = edges("inside_cloud");
    for k in [lo, hi] {
        assert_scaled_alike("inside_cloud", (96, 72), 5, 0.0, k);
    }
}
