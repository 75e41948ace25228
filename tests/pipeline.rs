//! The pipeline as a library: frames bit-identical to single-frame renders
//! (`Renderer::render` at the same time and pose), any subset of frames the
//! same as the full run, and one failure reported as the root cause.

mod common;
use cloudslice::config::{self, Config};
use cloudslice::fast::FastOptions;
use cloudslice::frames::FrameRange;
use cloudslice::output::{write_exr, FrameMeta};
use cloudslice::path::FlightPath;
use cloudslice::pipeline::{run, sequence_complete, PipelineError, Progress, RunOptions};
use cloudslice::render::Renderer;
use common::without_render_time;
use std::path::Path;
use std::sync::atomic::AtomicBool;

fn small(dir: &Path) -> Config {
    let text = format!(
        "image: {{ width: 48, height: 36 }}
cloud: {{ levels: 4, wind: [15, 0, 3], evolution: 0.2 }}
path:
  fps: 8
  keyframes:
    - {{ t: 0.0, position: [0, 100, -3500], heading_deg: 0, pitch_deg: 0 }}
    - {{ t: 0.5, position: [100, 0, -2000], heading_deg: -10, pitch_deg: 3, roll_deg: 20 }}
    - {{ t: 1.0, position: [0, 0, -1500], look_at: [0, 0, 0] }}
output:
  dir: {}
",
        dir.display()
    );
    config::parse(&text, "test", &[]).unwrap()
}

fn quiet() -> RunOptions {
    RunOptions {
        progress: Progress::Quiet,
        ..RunOptions::default()
    }
}

#[test]
fn pipeline_frames_are_bit_identical_to_single_renders() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small(&d.path().join("out"));
    let report = run(&cfg, "small", &quiet(), &AtomicBool::new(false)).unwrap();
    assert_eq!(report.log.frames.len(), 9);
    let path = FlightPath::new(&cfg.path, &cfg.camera).unwrap();
    let scene = cfg.scene();
    for threads in [1, 2] {
        let r = Renderer::new(cfg.render.algorithm, threads)
            .unwrap()
            .with_fast_options(FastOptions {
                band_width: cfg.render.band_width,
                ..FastOptions::default()
            });
        for i in 0..9u64 {
            let (t, pose) = (path.time_of(i), path.pose_of(i));
            let (fb, _) = r.render(&scene.frame(pose, t));
            let single = d.path().join(format!("single-{threads}-{i}.exr"));
            let meta = FrameMeta {
                frame: i as u32 + 1,
                time: t,
                fps: 8.0,
                pose,
                render_ms: 0.0,
                compression: Default::default(),
                digest: cfg.frames_digest(),
            };
            write_exr(&single, &fb, &meta).unwrap();
            let piped = d.path().join(format!("out/small.{:04}.exr", i + 1));
            assert_eq!(
                without_render_time(&piped),
                without_render_time(&single),
                "frame {} on {threads} threads",
                i + 1
            );
        }
    }
}

#[test]
fn any_subset_renders_the_same() {
    let d = tempfile::tempdir().unwrap();
    let full = small(&d.path().join("full"));
    run(&full, "small", &quiet(), &AtomicBool::new(false)).unwrap();
    let part = small(&d.path().join("part"));
    let opts = RunOptions {
        frames: Some(FrameRange::parse("7,3").unwrap()),
        render_workers: 2,
        ..quiet()
    };
    let report = run(&part, "small", &opts, &AtomicBool::new(false)).unwrap();
    let frames: Vec<u64> = report.log.frames.iter().map(|f| f.frame).collect();
    assert_eq!(frames, vec![3, 7]);
    for n in [3, 7] {
        let name = format!("small.{n:04}.exr");
        assert_eq!(
            without_render_time(&d.path().join("full").join(&name)),
            without_render_time(&d.path().join("part").join(&name)),
        );
    }
}

/// `sequence_complete` judges frames as `--resume` does: complete files
/// made with this config (its frames digest), each output it enables.
#[test]
fn sequence_complete_wants_this_configs_frames() {
    let d = tempfile::tempdir().unwrap();
    let mut cfg = small(&d.path().join("out"));
    cfg.output.png = true;
    let all: Vec<u64> = (1..=9).collect();
    assert!(
        !sequence_complete(&cfg, "small", &all),
        "nothing rendered yet"
    );
    run(&cfg, "small", &quiet(), &AtomicBool::new(false)).unwrap();
    assert!(sequence_complete(&cfg, "small", &all));
    let mut threads = cfg.clone();
    threads.render.threads = 1;
    assert!(
        sequence_complete(&threads, "small", &all),
        "the thread count does not change the frames"
    );
    let mut edited = cfg.clone();
    edited.cloud.seed += 1;
    assert!(
        !sequence_complete(&edited, "small", &all),
        "frames of another cloud"
    );
    std::fs::remove_file(d.path().join("out/small.0005.png")).unwrap();
    assert!(!sequence_complete(&cfg, "small", &all), "a PNG is missing");
    assert!(sequence_complete(&cfg, "small", &[1, 2, 3, 4, 6]));
    cfg.output.png = false;
    assert!(sequence_complete(&cfg, "small", &all), "EXRs only");
}

#[test]
fn a_failing_sink_is_the_reported_cause() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    // Frame 4's name is taken by a folder: its write fails.
    std::fs::create_dir_all(out.join("small.0004.exr")).unwrap();
    let cfg = small(&out);
    let e = run(&cfg, "small", &quiet(), &AtomicBool::new(false)).unwrap_err();
    assert!(matches!(e, PipelineError::Output { frame: 4, .. }), "{e:?}");
    let chain = format!("{:#}", anyhow::Error::from(e));
    assert!(
        chain.contains("frame 4") && chain.contains("small.0004.exr"),
        "{chain}"
    );
    assert!(!chain.contains("channel"), "{chain}");
    // Frames before the failure are complete; the timing report was written.
    for n in 1..=3 {
        assert!(cloudslice::output::is_complete_exr(
            &out.join(format!("small.{n:04}.exr"))
        ));
    }
    assert!(out.join("timing.json").exists());
    let csv = std::fs::read_to_string(out.join("timing.csv")).unwrap();
    assert!(
        !csv.lines().any(|l| l.starts_with("4,")),
        "frame 4 was not written, so it has no timing row:\n{csv}"
    );
}

#[test]
fn interrupt_before_start_writes_nothing_but_the_report() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    let cfg = small(&out);
    let e = run(&cfg, "small", &quiet(), &AtomicBool::new(true)).unwrap_err();
    assert!(
        matches!(
            e,
            PipelineError::Interrupted {
                written: 0,
                planned: 9,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(out.join("timing.csv").exists());
}

fn shipped(name: &str) -> Config {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    config::load(Some(&p), &[]).unwrap().config
}

#[test]
fn shipped_flights_do_what_they_say() {
    // Every shipped config gives a valid path.
    for e in std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs")).unwrap() {
        let p = e.unwrap().path();
        let c = config::load(Some(&p), &[]).unwrap().config;
        let path = FlightPath::new(&c.path, &c.camera).unwrap();
        assert!(path.frame_count() >= 1, "{}", p.display());
    }
    let dist = |c: &Config, i: u64| {
        let path = FlightPath::new(&c.path, &c.camera).unwrap();
        let centre = glam::DVec3::from_array(c.cloud.center)
            + glam::DVec3::from_array(c.cloud.wind) * path.time_of(i);
        (path.pose_of(i).eye - centre, path)
    };
    // The default flight approaches, flies through and leaves on the far side.
    let d = shipped("default.yaml");
    let (_, path) = dist(&d, 0);
    let n = path.frame_count();
    assert!(n <= 240, "default flight is short: {n} frames");
    let r = d.cloud.radius;
    assert!(dist(&d, 0).0.z < -2.0 * r);
    assert!(
        (0..n).any(|i| dist(&d, i).0.length() < 0.3 * r),
        "through the cloud"
    );
    assert!(dist(&d, n - 1).0.z > 2.0 * r);
    assert!(d.output.video.as_deref() == Some("default.mp4"));
    // The inside flight never leaves the base sphere.
    let c = shipped("inside_cloud.yaml");
    let (_, path) = dist(&c, 0);
    for i in 0..path.frame_count() {
        assert!(dist(&c, i).0.length() < 0.8 * c.cloud.radius, "frame {i}");
    }
    // The 60 Hz pass: straight, constant speed, long.
    let s = shipped("straight_60hz.yaml");
    let path = FlightPath::new(&s.path, &s.camera).unwrap();
    assert_eq!(s.path.fps, 60.0);
    assert!(path.frame_count() >= 600);
    let step = path.pose_of(1).eye - path.pose_of(0).eye;
    for i in 1..path.frame_count() {
        let d = path.pose_of(i).eye - path.pose_of(i - 1).eye;
        assert!((d - step).length() < 1e-6, "frame {i}");
    }
}
