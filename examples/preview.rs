use cloudslice::camera::{CameraPose, Projection, ProjectionKind};
use cloudslice::model::CloudSpec;
use cloudslice::render::Renderer;
use cloudslice::scene::{Algorithm, RenderOptions, Scene, Shading};
use glam::DVec3;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let level: u32 = args[1].parse().unwrap();
    let alg = if args[2] == "fast" {
        Algorithm::Fast
    } else {
        Algorithm::Classic
    };
    let threads: usize = args[3].parse().unwrap();
    let s = Scene::new(
        Projection::new(ProjectionKind::Pinhole, 800, 600, 60.0, None),
        vec![CloudSpec {
            center: DVec3::ZERO,
            radius: 1000.0,
            levels: level,
            child_scale: 0.58,
            jitter_deg: 30.0,
            flatten: 0.5,
            seed: 1,
            visibility: 100.0,
            wind: DVec3::ZERO,
            evolution: 0.0,
        }],
        Shading::default(),
        RenderOptions::default(),
    );
    let pose = CameraPose::from_attitude(DVec3::new(0.0, 0.0, -2800.0), 0.0, 0.0, 0.0);
    let bw: u32 = std::env::var("BAND")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(16);
    let r = Renderer::new(alg, threads)
        .unwrap()
        .with_fast_options(cloudslice::fast::FastOptions {
            band_width: bw,
            occlusion: true,
        });
    let f = s.frame(pose, 0.0);
    let mut times = vec![];
    let mut out = None;
    for _ in 0..args.get(4).map(|a| a.parse().unwrap()).unwrap_or(1) {
        let t = std::time::Instant::now();
        let (fb, st) = r.render(&f);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        out = Some((fb, st));
    }
    let (fb, st) = out.unwrap();
    println!("{times:?} ms {st:?}");
    let sky = s.shading.sky_color;
    if args.get(5).map(String::as_str) == Some("nosave") {
        return;
    }
    let img = image::RgbImage::from_fn(800, 600, |i, j| {
        let p = fb.rgba[fb.index(i, j)];
        let t = 1.0 - p[3];
        let enc = |x: f32| {
            let x = x.clamp(0.0, 1.0);
            let v = if x <= 0.0031308 {
                12.92 * x
            } else {
                1.055 * x.powf(1.0 / 2.4) - 0.055
            };
            (v * 255.0 + 0.5) as u8
        };
        image::Rgb([
            enc(p[0] + t * sky[0] as f32),
            enc(p[1] + t * sky[1] as f32),
            enc(p[2] + t * sky[2] as f32),
        ])
    });
    if args.get(5).map(String::as_str) != Some("nosave") {
        img.save(format!("/tmp/preview_{level}_{}.png", args[2]))
            .unwrap();
    }
}
