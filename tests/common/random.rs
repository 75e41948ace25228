//! What the random-scene tests (`random_agreement.rs`, `reference.rs`)
//! share: the clouds and the sun they draw, the scene they build from
//! them, the tolerance they compare pixels with, and their proptest
//! configuration (a fixed seed, so that every run, CI's among them, draws
//! the same cases).

use cloudslice::camera::{Projection, ProjectionKind};
use cloudslice::composite::FrameBuffer;
use cloudslice::config::CloudConfig;
use cloudslice::scene::{RenderOptions, Scene, Shading};
use glam::DVec3;
use proptest::prelude::*;
use proptest::test_runner::{FileFailurePersistence, RngSeed};

/// A cloud: the first at the origin with a base radius of 1000 m (where
/// the tests' cameras aim), a second anywhere near it; levels up to
/// `max_level`, and every other field of `cloud.*` anywhere in its allowed
/// range or at its default.
pub fn cloud(first: bool, max_level: u32) -> impl Strategy<Value = CloudConfig> {
    let centre = if first {
        Just([0.0; 3]).boxed()
    } else {
        prop::array::uniform3(-1500.0f64..1500.0).boxed()
    };
    let radius = if first {
        Just(1000.0).boxed()
    } else {
        (200.0f64..1500.0).boxed()
    };
    (
        (
            centre,
            radius,
            0u32..=max_level,
            prop_oneof![Just(0.58), 0.2f64..0.95],
        ),
        (
            prop_oneof![Just(0.0), 0.0f64..=90.0],
            prop_oneof![Just(0.5), 0.0f64..=1.0],
            any::<u64>(),
            prop_oneof![Just(5.0), Just(100.0), 20.0f64..20000.0],
        ),
        (
            prop_oneof![Just([0.0; 3]), prop::array::uniform3(-20.0f64..20.0)],
            prop_oneof![Just(0.0), -0.3f64..0.3],
        ),
    )
        .prop_map(
            |(
                (center, radius, levels, child_scale),
                (jitter_deg, flatten, seed, visibility),
                (wind, evolution),
            )| CloudConfig {
                center,
                radius,
                levels,
                child_scale,
                jitter_deg,
                flatten,
                seed,
                visibility,
                wind,
                evolution,
            },
        )
}

/// One cloud, or (a quarter of the time) two that may overlap.
pub fn clouds(max_level: u32) -> impl Strategy<Value = Vec<CloudConfig>> {
    (
        cloud(true, max_level),
        prop::option::weighted(0.25, cloud(false, max_level)),
    )
        .prop_map(|(first, second)| std::iter::once(first).chain(second).collect())
}

/// Towards the sun: the default's direction, or any (normalised by
/// [`scene`]).
pub fn sun() -> impl Strategy<Value = [f64; 3]> {
    prop_oneof![
        Just([-0.45, 0.75, -0.5]),
        prop::array::uniform3(-1.0f64..1.0).prop_filter("a direction", |v| v
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            > 1e-3)
    ]
}

/// An angular (else pinhole) image of `width` × `height` pixels, `fov_x_deg`
/// wide, `fov_y_deg` tall (`None`: from the aspect ratio).
pub fn projection(
    angular: bool,
    (width, height): (u32, u32),
    fov_x_deg: f64,
    fov_y_deg: Option<f64>,
) -> Projection {
    let kind = if angular {
        ProjectionKind::Angular
    } else {
        ProjectionKind::Pinhole
    };
    Projection::new(kind, width, height, fov_x_deg, fov_y_deg)
}

/// The scene of `clouds` seen through `projection`, the sun towards `sun`,
/// with the early exit at `min_transmittance` and level of detail
/// `lod_pixel_fraction`.
pub fn scene(
    clouds: &[CloudConfig],
    projection: Projection,
    sun: [f64; 3],
    min_transmittance: f64,
    lod_pixel_fraction: Option<f64>,
) -> Scene {
    Scene::new(
        projection,
        clouds.iter().map(CloudConfig::spec).collect(),
        Shading {
            sun_direction: DVec3::from_array(sun).normalize(),
            ..Shading::default()
        },
        RenderOptions {
            min_transmittance,
            lod_pixel_fraction,
        },
    )
}

/// Pixel `k` of `fb`: RGBA and depth.
pub fn pixel(fb: &FrameBuffer, k: usize) -> ([f64; 4], f64) {
    (fb.rgba()[k].map(f64::from), f64::from(fb.depth()[k]))
}

/// The first of `n` pixels, `width` a row, where `got` and `want` differ by
/// more than the tolerance of `agreement.rs` (alpha 1e-4, colour 1e-3,
/// depth 1e-3 relative; infinite depths equal), described.
pub fn first_difference(
    width: u32,
    n: usize,
    got: impl Fn(usize) -> ([f64; 4], f64),
    want: impl Fn(usize) -> ([f64; 4], f64),
) -> Option<String> {
    for k in 0..n {
        let ((a, za), (b, zb)) = (got(k), want(k));
        let colour = (a[3] - b[3]).abs() <= 1e-4 && (0..3).all(|c| (a[c] - b[c]).abs() <= 1e-3);
        let depth = if za.is_infinite() || zb.is_infinite() {
            za == zb
        } else {
            (za - zb).abs() <= 1e-3 * zb.max(1e-3)
        };
        if !(colour && depth) {
            let (i, j) = (k as u32 % width, k as u32 / width);
            return Some(format!(
                "pixel ({i}, {j}): rgba {a:?} z {za} against rgba {b:?} z {zb}"
            ));
        }
    }
    None
}

/// The proptest configuration: `default_cases` cases (or
/// `CLOUDSLICE_RANDOM_CASES`), drawn from a fixed seed (or
/// `CLOUDSLICE_RANDOM_SEED`: a number, or `random` for new cases each run,
/// a hunt by hand), failures kept in `regressions` (a path from the
/// package root, where cargo runs the tests) and replayed first.
pub fn config(default_cases: u32, regressions: &'static str) -> ProptestConfig {
    let cases = std::env::var("CLOUDSLICE_RANDOM_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(default_cases);
    let rng_seed = match std::env::var("CLOUDSLICE_RANDOM_SEED").ok().as_deref() {
        Some("random") => RngSeed::Random,
        Some(n) => RngSeed::Fixed(
            n.parse()
                .expect("CLOUDSLICE_RANDOM_SEED: a u64 or `random`"),
        ),
        None => RngSeed::Fixed(20_261_224),
    };
    ProptestConfig {
        cases,
        rng_seed,
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(regressions))),
        ..ProptestConfig::default()
    }
}
