//! Golden images: small frames of the shipped configs, rendered by both
//! renderers and compared with images stored in `tests/golden/` by a
//! metric with a tolerance.
//!
//! The other image tests compare the renderers with each other
//! (`agreement.rs`, `random_agreement.rs`) or with a brute-force reference
//! (`reference.rs`). All of them build the same cloud from the same
//! generator and light it with the same shading, so a change there (a
//! child's offset, a hash, the sun term) moves every image alike and none
//! of them sees it. These do: a frame of the same config must stay the
//! same from one version to the next, which users re-rendering part of an
//! animation rely on.
//!
//! The stored images are EXRs written by `cloudslice`'s own writer (half
//! RGBA, float Z). After an intended change of the image, rewrite them:
//! `CLOUDSLICE_BLESS=1 cargo test --release --test golden`, and say why
//! in the commit.

mod common;

use cloudslice::composite::FrameBuffer;
use cloudslice::config;
use cloudslice::output::{write_exr, FrameMeta};
use cloudslice::scene::Algorithm;
use exr::prelude::f16;
use std::path::{Path, PathBuf};

/// One golden frame: `configs/CONFIG.yaml` with `sets`, at scene time `t`.
struct Golden {
    name: &'static str,
    config: &'static str,
    sets: &'static [&'static str],
    t: f64,
}

const GOLDEN: &[Golden] = &[
    // The default cloud from the table1 eye.
    Golden {
        name: "default",
        config: "default",
        sets: &["image.width=128", "image.height=96", "cloud.levels=6"],
        t: 1.5,
    },
    // Inside the cloud: the eye within leaves, hits at entry 0.
    Golden {
        name: "inside",
        config: "inside_cloud",
        sets: &[
            "image.width=96",
            "image.height=72",
            "cloud.levels=5",
            "camera.position=[-500, 100, -300]",
            "camera.heading_deg=40",
            "camera.roll_deg=10",
        ],
        t: 0.0,
    },
    // The seed's angular projection, 200° wide, two clouds, level of
    // detail on.
    Golden {
        name: "angular",
        config: "angular",
        sets: &[
            "image.width=192",
            "image.height=48",
            "camera.fov_x_deg=200",
            "camera.fov_y_deg=60",
            "cloud.levels=6",
            "extra_clouds[0].center=[2500, 300, 500]",
            "extra_clouds[0].radius=600",
            "extra_clouds[0].levels=5",
            "render.lod_pixel_fraction=2",
        ],
        t: 0.0,
    },
];

fn golden_path(name: &str) -> PathBuf {
    Path::new("tests/golden").join(format!("{name}.exr"))
}

fn render(g: &Golden, alg: Algorithm) -> FrameBuffer {
    let text = std::fs::read_to_string(format!("configs/{}.yaml", g.config)).unwrap();
    let sets: Vec<String> = g.sets.iter().map(|s| s.to_string()).collect();
    let cfg = config::parse(&text, g.config, &sets).unwrap(); // validated
    common::render_config(&cfg, alg, g.t)
}

/// The stored image: width, height, RGBA (as stored, half floats read
/// back as f32) and depth.
fn read(path: &Path) -> (usize, usize, Vec<[f32; 4]>, Vec<f32>) {
    let image = exr::prelude::read_first_flat_layer_from_file(path)
        .unwrap_or_else(|e| panic!("{}: {e} (bless with CLOUDSLICE_BLESS=1)", path.display()));
    let layer = &image.layer_data;
    let (w, h) = layer.size.into();
    let channel = |name: &str| -> Vec<f32> {
        let c = layer.channel_data.list.iter().find(|c| c.name.eq(name));
        c.unwrap().sample_data.values_as_f32().collect()
    };
    let [r, g, b, a] = ["R", "G", "B", "A"].map(channel);
    let rgba = (0..w * h).map(|i| [r[i], g[i], b[i], a[i]]).collect();
    (w, h, rgba, channel("Z"))
}

/// How a render differs from its golden image, each value rounded to half
/// first as the stored image was.
#[derive(Debug)]
struct Difference {
    /// Largest |Δ| of any colour or alpha value.
    max: f32,
    /// Mean |ΔA| over the image.
    mean_alpha: f64,
    /// Largest relative |ΔZ| where both are finite, and the visible
    /// pixels where only one of them is.
    depth: f32,
    depth_coverage: usize,
}

fn difference(
    fb: &FrameBuffer,
    (w, h, rgba, depth): &(usize, usize, Vec<[f32; 4]>, Vec<f32>),
) -> Difference {
    assert_eq!(
        (fb.width as usize, fb.height as usize),
        (*w, *h),
        "image size"
    );
    let half = |x: f32| f16::from_f32(x).to_f32();
    let mut d = Difference {
        max: 0.0,
        mean_alpha: 0.0,
        depth: 0.0,
        depth_coverage: 0,
    };
    for (i, (got, want)) in fb.rgba().iter().zip(rgba).enumerate() {
        for c in 0..4 {
            d.max = d.max.max((half(got[c]) - want[c]).abs());
        }
        d.mean_alpha += f64::from((half(got[3]) - want[3]).abs());
        let (zg, zw) = (fb.depth()[i], depth[i]);
        if zg.is_finite() && zw.is_finite() {
            d.depth = d.depth.max((zg - zw).abs() / zw.max(1e-3));
        } else if zg.is_finite() != zw.is_finite() && got[3].max(want[3]) > 1e-3 {
            // A ray grazing a sphere (alpha near 0) may miss it by an ulp
            // of another libm's camera; a visible pixel may not.
            d.depth_coverage += 1;
        }
    }
    d.mean_alpha /= fb.rgba().len() as f64;
    d
}

#[test]
fn shipped_configs_render_their_golden_images() {
    let bless = std::env::var_os("CLOUDSLICE_BLESS").is_some();
    for g in GOLDEN {
        let path = golden_path(g.name);
        let fast = render(g, Algorithm::Fast);
        let covered = fast.rgba().iter().filter(|p| p[3] > 0.0).count();
        assert!(
            covered > fast.rgba().len() / 50,
            "{}: the cloud is in view",
            g.name
        );
        if bless {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            let meta = FrameMeta {
                frame: 1,
                time: g.t,
                fps: 30.0,
                pose: cloudslice::camera::CameraPose::from_attitude(
                    glam::DVec3::ZERO,
                    0.0,
                    0.0,
                    0.0,
                ),
                render_ms: 0.0,
                compression: Default::default(),
                digest: 0,
            };
            write_exr(&path, &fast, &meta).unwrap();
            eprintln!("blessed {}", path.display());
            continue;
        }
        let stored = read(&path);
        // Fast: the same image up to half-float rounding of values a few
        // ulp apart (another libm's sine for the camera); classic: also
        // SPEC section 5's tolerance.
        for (alg, fb, max) in [
            (Algorithm::Fast, fast, 1e-3),
            (Algorithm::Classic, render(g, Algorithm::Classic), 2e-3),
        ] {
            let d = difference(&fb, &stored);
            assert!(
                d.max <= max && d.mean_alpha <= 1e-5 && d.depth <= 1e-3 && d.depth_coverage == 0,
                "{} {alg:?} against {}: {d:?}",
                g.name,
                path.display()
            );
        }
    }
}
