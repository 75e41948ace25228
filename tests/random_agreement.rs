//! Fast ≡ classic on scenes drawn at random: the fixed scenes of
//! `agreement.rs` pick the cases the renderers were written for; these
//! look for the ones nobody thought of. Each case draws one cloud or two
//! (every field of `cloud.*` within its allowed range, levels 0 to 5), the
//! sun, the scene time, an image (size, projection up to 360° wide, field
//! of view), a camera outside the first cloud looking near it or anywhere
//! inside it, the early exit, level of detail, band width and threads,
//! then checks (SPEC section 5):
//! - the fast image against the classic one, pixel by pixel, within the
//!   tolerance of `agreement.rs` (alpha 1e-4, colour 1e-3, depth 1e-3
//!   relative: the two find each hit by different arithmetic);
//! - the fast image with occlusion culling against the one without, and
//!   the baseline build of the hot loops against the one this CPU runs,
//!   bit for bit (culling and the instruction set change the work, never
//!   the image);
//! - each renderer at one thread against several (up to 4), bit for bit;
//! - the fast renderer and buffer, after rendering another random case,
//!   against a fresh one, bit for bit.
//!
//! Failing cases proptest finds are kept in
//! `tests/random_agreement.proptest-regressions` and replayed first on
//! every run.

use cloudslice::camera::CameraPose;
use cloudslice::composite::FrameBuffer;
use cloudslice::config::CloudConfig;
use cloudslice::cpu::Isa;
use cloudslice::fast::FastOptions;
use cloudslice::render::Renderer;
use cloudslice::scene::{Algorithm, FrameSetup, Scene};
use glam::DVec3;
use proptest::prelude::*;

mod common;
use common::random;

/// Where the camera is: outside the cloud looking at its centre, turned
/// off it by a few degrees, or inside it looking anywhere.
#[derive(Clone, Debug)]
enum Eye {
    Outside(Outside),
    Inside(Inside),
}

/// `distance` base radii from the centre in the direction of (`azimuth`,
/// `elevation`) degrees, looking back at the centre turned by (`turn`,
/// `tilt`) degrees, rolled `roll`.
#[derive(Clone, Debug)]
struct Outside {
    distance: f64,
    azimuth: f64,
    elevation: f64,
    turn: f64,
    tilt: f64,
    roll: f64,
}

/// At `position` (base radii, inside the unit ball's bounding cube),
/// heading, pitch and roll in degrees.
#[derive(Clone, Debug)]
struct Inside {
    position: [f64; 3],
    heading: f64,
    pitch: f64,
    roll: f64,
}

impl Eye {
    /// The camera for a first cloud of base radius `radius` at the origin.
    fn pose(&self, radius: f64) -> CameraPose {
        match self {
            Eye::Outside(o) => {
                let (sa, ca) = o.azimuth.to_radians().sin_cos();
                let (se, ce) = o.elevation.to_radians().sin_cos();
                let eye = DVec3::new(sa * ce, se, ca * ce) * o.distance * radius;
                // The attitude of the look back at the centre, then turned.
                let back = -eye;
                let heading = back.x.atan2(back.z).to_degrees();
                let pitch = back.y.atan2(back.x.hypot(back.z)).to_degrees();
                CameraPose::from_attitude(eye, heading + o.turn, pitch + o.tilt, o.roll)
            }
            Eye::Inside(i) => CameraPose::from_attitude(
                DVec3::from_array(i.position) * radius,
                i.heading,
                i.pitch,
                i.roll,
            ),
        }
    }
}

fn eye() -> impl Strategy<Value = Eye> {
    prop_oneof![
        (
            1.3f64..6.0,
            -180.0f64..180.0,
            -60.0f64..60.0,
            -25.0f64..25.0,
            -20.0f64..20.0,
            -180.0f64..180.0
        )
            .prop_map(|(distance, azimuth, elevation, turn, tilt, roll)| {
                Eye::Outside(Outside {
                    distance,
                    azimuth,
                    elevation,
                    turn,
                    tilt,
                    roll,
                })
            }),
        (
            prop::array::uniform3(-1.0f64..1.0),
            -180.0f64..180.0,
            -85.0f64..85.0,
            -180.0f64..180.0
        )
            .prop_map(|(position, heading, pitch, roll)| {
                Eye::Inside(Inside {
                    position,
                    heading,
                    pitch,
                    roll,
                })
            }),
    ]
}

/// One random case: the scene and how to render it.
#[derive(Clone, Debug)]
struct Case {
    /// The clouds: one, or two that may overlap.
    clouds: Vec<CloudConfig>,
    /// Towards the sun (normalised when used).
    sun: [f64; 3],
    /// Scene time, seconds: the clouds drift and turn.
    time: f64,
    width: u32,
    height: u32,
    angular: bool,
    fov_x_deg: f64,
    /// Set where the aspect ratio would make an angular image 180° tall or
    /// more, which the config rejects (`camera.fov_y_deg`).
    fov_y_deg: Option<f64>,
    eye: Eye,
    min_transmittance: f64,
    lod_pixel_fraction: Option<f64>,
    band_width: Option<u32>,
    threads: usize,
}

fn case() -> impl Strategy<Value = Case> {
    (
        (
            random::clouds(5),
            random::sun(),
            prop_oneof![Just(0.0), 0.0f64..20.0],
        ),
        (
            1u32..=72,
            1u32..=54,
            any::<bool>(),
            1.0f64..179.0,
            120.0f64..=360.0,
        ),
        eye(),
        (
            prop_oneof![Just(0.0), Just(0.2), 0.01f64..0.9999],
            prop_oneof![3 => Just(None), 1 => (0.5f64..4.0).prop_map(Some)],
            prop_oneof![Just(None), (1u32..=24).prop_map(Some)],
            1usize..=4,
        ),
    )
        .prop_map(
            |(
                (clouds, sun, time),
                (width, height, angular, fov_deg, wide_deg),
                eye,
                (min_transmittance, lod_pixel_fraction, band_width, threads),
            )| {
                // An angular image may be up to 360° wide, not 180° tall.
                let fov_x_deg = if angular && height < width {
                    wide_deg
                } else {
                    fov_deg
                };
                let tall = fov_x_deg * height as f64 / width as f64 >= 179.0;
                let fov_y_deg = (angular && tall).then_some(fov_deg.min(179.0));
                Case {
                    clouds,
                    sun,
                    time,
                    width,
                    height,
                    angular,
                    fov_x_deg,
                    fov_y_deg,
                    eye,
                    min_transmittance,
                    lod_pixel_fraction,
                    band_width,
                    threads,
                }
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
                self.fov_y_deg,
            ),
            self.sun,
            self.min_transmittance,
            self.lod_pixel_fraction,
        )
    }

    fn fast(&self, threads: usize, occlusion: bool, isa: Isa) -> Renderer {
        Renderer::new(Algorithm::Fast, threads)
            .unwrap()
            .with_fast_options(FastOptions {
                band_width: self.band_width,
                occlusion,
            })
            .with_isa(isa)
    }
}

fn check(case: &Case, before: &Case) -> Result<(), TestCaseError> {
    let scene = case.scene();
    let frame: FrameSetup = scene.frame(case.eye.pose(1000.0), case.time);
    let renderer = case.fast(case.threads, true, Isa::Detect);
    let (fast, _) = renderer.render(&frame);
    let (classic, _) = Renderer::new(Algorithm::Classic, case.threads)
        .unwrap()
        .render(&frame);
    let n = fast.rgba().len();
    let (got, want) = (|k| random::pixel(&fast, k), |k| random::pixel(&classic, k));
    if let Some(what) = random::first_difference(fast.width, n, got, want) {
        return Err(TestCaseError::fail(format!("fast against classic: {what}")));
    }
    let (unculled, _) = case.fast(case.threads, false, Isa::Detect).render(&frame);
    prop_assert!(fast == unculled, "occlusion culling changed the image");
    let (baseline, _) = case.fast(case.threads, true, Isa::Baseline).render(&frame);
    prop_assert!(fast == baseline, "the baseline build renders another image");
    // One thread against several, or several against one.
    let other_threads = if case.threads == 1 { 3 } else { 1 };
    let (fast_other, _) = case.fast(other_threads, true, Isa::Detect).render(&frame);
    prop_assert!(
        fast == fast_other,
        "the fast image depends on the thread count"
    );
    let (classic_other, _) = Renderer::new(Algorithm::Classic, other_threads)
        .unwrap()
        .render(&frame);
    prop_assert!(
        classic == classic_other,
        "the classic image depends on the thread count"
    );
    // The same renderer and buffer after another frame (another size,
    // clouds and camera): its band schedule, its threads' scratch and the
    // buffer's record of clear pixels carried over change nothing.
    let before_scene = before.scene();
    let before_frame = before_scene.frame(before.eye.pose(1000.0), before.time);
    let mut reused = FrameBuffer::new(0, 0);
    renderer.render_into(&before_frame, &mut reused);
    renderer.render_into(&frame, &mut reused);
    prop_assert!(
        fast == reused,
        "a renderer and buffer reused from another frame"
    );
    Ok(())
}

proptest! {
    // Each case renders eight frames of up to 72 × 54 pixels, at up to
    // level 5 (3,125 leaves) in up to two clouds: about 5 ms in the release
    // test build. CLOUDSLICE_RANDOM_CASES=N runs N cases instead (a longer
    // hunt by hand: 20,000 take about a minute and a half).
    #![proptest_config(random::config(256, "tests/random_agreement.proptest-regressions"))]

    #[test]
    fn fast_agrees_with_classic_on_random_scenes((case, before) in (case(), case())) {
        check(&case, &before)?;
    }
}
