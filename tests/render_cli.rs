//! `cloudslice render` through the real binary on small configs: the EXR
//! sequence, the video (checked with ffprobe), the timing files, frame
//! ranges, resume after SIGKILL, Ctrl-C, and the bad paths (bad keyframes,
//! unwritable folder, missing or dying ffmpeg), each a clear message naming
//! the cause.
//!
//! Tests that need ffmpeg/ffprobe fail (they do not skip) when those are
//! missing: `scripts/test.sh` installs them.

mod common;
use cloudslice::output::is_complete_exr;
use common::without_render_time;
use exr::prelude::{AttributeValue, FlatSamples, Text};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_cloudslice");

/// A small flight: 64×48, level 4, 10 frames at 10 fps.
fn small_config(dir: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "image: {{ width: 64, height: 48 }}
cloud: {{ levels: 4, wind: [20, 0, 0], evolution: 0.1 }}
render: {{ threads: 2 }}
path:
  fps: 10
  keyframes:
    - {{ t: 0.0, position: [0, 100, -4000], heading_deg: 0, pitch_deg: 0 }}
    - {{ t: 0.5, position: [50, 100, -2500], heading_deg: 5, pitch_deg: -2, roll_deg: 5 }}
    - {{ t: 0.9, position: [0, 50, -1800], look_at: [0, 0, 0] }}
output:
  dir: {}
{extra}",
        dir.join("out").display()
    );
    let p = dir.join("small.yaml");
    std::fs::write(&p, text).unwrap();
    p
}

fn render(config: &Path, args: &[&str]) -> Output {
    Command::new(BIN)
        .arg("render")
        .arg(config)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run cloudslice")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn ok(o: &Output) -> (String, String) {
    let (out, err) = text(o);
    assert!(
        o.status.success(),
        "render failed ({:?}):\n{out}\n{err}",
        o.status
    );
    (out, err)
}

fn exr_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".exr"))
        .collect();
    v.sort();
    v
}

fn names(stem: &str, frames: impl IntoIterator<Item = u64>) -> Vec<String> {
    frames
        .into_iter()
        .map(|f| format!("{stem}.{f:04}.exr"))
        .collect()
}

fn ffprobe(path: &Path) -> String {
    let o = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-count_frames",
            "-select_streams",
            "v:0",
            "-show_streams",
        ])
        .arg(path)
        .output()
        .expect("ffprobe is needed for this test: apt-get install ffmpeg");
    assert!(
        o.status.success(),
        "ffprobe failed on {}: {}",
        path.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn probe_field(probe: &str, key: &str) -> String {
    probe
        .lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("ffprobe has no {key}:\n{probe}"))
        .to_string()
}

fn assert_ffmpeg() {
    let ok = Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .status();
    assert!(
        ok.is_ok_and(|s| s.success()),
        "ffmpeg is needed for this test: apt-get install ffmpeg"
    );
}

/// CSV rows as (header, rows of cells).
fn csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let t = std::fs::read_to_string(path).unwrap();
    let mut lines = t.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

fn column(header: &[String], rows: &[Vec<String>], name: &str) -> Vec<f64> {
    let i = header.iter().position(|h| h == name).unwrap();
    rows.iter().map(|r| r[i].parse::<f64>().unwrap()).collect()
}

#[test]
fn exr_sequence_video_and_timing() {
    assert_ffmpeg();
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "  video: flight.mp4\n");
    // A stale temporary file of a killed run and an old video: both replaced
    // (ffmpeg runs with -y on the temporary name).
    std::fs::create_dir_all(d.path().join("out")).unwrap();
    std::fs::write(d.path().join("out/.flight.partial.mp4"), b"stale").unwrap();
    std::fs::write(d.path().join("out/flight.mp4"), b"old").unwrap();
    let (stdout, _) = ok(&render(&cfg, &[]));
    assert!(stdout.contains("timing: 10 frames"), "{stdout}");
    assert!(stdout.contains("p99"), "{stdout}");
    let out = d.path().join("out");
    assert_eq!(exr_files(&out), names("small", 1..=10));

    // Every EXR readable, with SPEC section 7's channels and attributes.
    for (k, name) in exr_files(&out).iter().enumerate() {
        let p = out.join(name);
        assert!(is_complete_exr(&p));
        let img = exr::prelude::read_first_flat_layer_from_file(&p).unwrap();
        let layer = &img.layer_data;
        assert_eq!((layer.size.0, layer.size.1), (64, 48));
        let ch: Vec<String> = layer
            .channel_data
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        assert_eq!(ch, ["A", "B", "G", "R", "Z"]);
        for c in &layer.channel_data.list {
            match (c.name.to_string().as_str(), &c.sample_data) {
                ("Z", FlatSamples::F32(_)) => {}
                (_, FlatSamples::F16(_)) => {}
                (n, s) => panic!("{name}: channel {n} is {s:?}"),
            }
        }
        let a = &layer.attributes;
        assert!(a.world_to_camera.is_some(), "{name}: worldToCamera");
        assert_eq!(a.frames_per_second, Some((10, 1)), "{name}");
        let tc = img.attributes.time_code.expect("timeCode");
        assert_eq!(
            cloudslice::output::exr::frame_from_time_code(&tc),
            k as u32 + 1
        );
        assert!(
            matches!(a.other.get(&Text::from("renderTimeMs")), Some(AttributeValue::F32(ms)) if *ms > 0.0)
        );
    }

    // The video: ffprobe's frame count, size, codec, pixel format, colour tags.
    let video = out.join("flight.mp4");
    let probe = ffprobe(&video);
    assert_eq!(probe_field(&probe, "nb_read_frames"), "10");
    assert_eq!(probe_field(&probe, "width"), "64");
    assert_eq!(probe_field(&probe, "height"), "48");
    assert_eq!(probe_field(&probe, "codec_name"), "h264");
    assert_eq!(probe_field(&probe, "pix_fmt"), "yuv420p");
    assert_eq!(probe_field(&probe, "color_primaries"), "bt709");
    assert_eq!(probe_field(&probe, "color_transfer"), "bt709");
    assert_eq!(probe_field(&probe, "color_space"), "bt709");
    assert_eq!(probe_field(&probe, "color_range"), "tv");
    assert!(!out.join(".flight.partial.mp4").exists());

    // timing.csv: a row a frame; timing.json agrees with it.
    let (h, rows) = csv(&out.join("timing.csv"));
    assert_eq!(rows.len(), 10);
    for col in [
        "frame",
        "render_ms",
        "exr_ms",
        "video_ms",
        "frame_ms",
        "latency_ms",
        "over_budget",
    ] {
        assert!(h.iter().any(|c| c == col), "timing.csv lacks {col}: {h:?}");
    }
    assert_eq!(
        column(&h, &rows, "frame"),
        (1..=10).map(|x| x as f64).collect::<Vec<_>>()
    );
    assert!(column(&h, &rows, "spheres_tested").iter().all(|&x| x > 0.0));
    let frame_ms = column(&h, &rows, "frame_ms");
    let render_ms = column(&h, &rows, "render_ms");
    let exr_ms = column(&h, &rows, "exr_ms");
    let video_ms = column(&h, &rows, "video_ms");
    let descend_ms = column(&h, &rows, "descend_ms");
    let composite_ms = column(&h, &rows, "composite_ms");
    for k in 0..10 {
        assert!((frame_ms[k] - (render_ms[k] + exr_ms[k] + video_ms[k])).abs() < 1e-5);
        // The render stages split the render call.
        assert!((render_ms[k] - (descend_ms[k] + composite_ms[k])).abs() < 1e-5);
        assert!(descend_ms[k] > 0.0 && composite_ms[k] > 0.0);
    }
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    let num = |k: &str| {
        j[k].as_f64()
            .unwrap_or_else(|| panic!("timing.json {k}: {j}"))
    };
    assert_eq!(num("frames"), 10.0);
    let mean = frame_ms.iter().sum::<f64>() / 10.0;
    assert!(
        (num("mean") - mean).abs() < 1e-3,
        "mean {} vs {mean}",
        num("mean")
    );
    let mut sorted = frame_ms.clone();
    sorted.sort_by(f64::total_cmp);
    assert!((num("max") - sorted[9]).abs() < 1e-3);
    assert!((num("p50") - sorted[4]).abs() < 1e-3, "p50 (nearest rank)");
    assert!((num("p95") - sorted[9]).abs() < 1e-3);
    let budget = num("budget_ms");
    let over = frame_ms.iter().filter(|&&x| x > budget).count() as f64;
    assert_eq!(num("frames_over_budget"), over);
    assert!((num("over_budget_share") - over / 10.0).abs() < 1e-9);
    assert_eq!(
        column(&h, &rows, "over_budget").iter().sum::<f64>(),
        over,
        "over_budget column"
    );
    assert!(num("sustained_fps") > 0.0);
    assert!(num("longest_overrun_run") <= over);
    let png = std::fs::read(out.join("timing.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn frame_ranges_select_frames_and_bad_ones_fail() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "");
    ok(&render(&cfg, &["--frames", "2-8:3,10", "--quiet"]));
    let out = d.path().join("out");
    assert_eq!(exr_files(&out), names("small", [2, 5, 8, 10]));
    let (h, rows) = csv(&out.join("timing.csv"));
    assert_eq!(column(&h, &rows, "frame"), vec![2.0, 5.0, 8.0, 10.0]);
    // Beyond the last keyframe the camera holds (the cloud still moves).
    ok(&render(&cfg, &["--frames", "12", "--quiet"]));
    assert!(out.join("small.0012.exr").exists());
    for bad in ["5-1", "1-", "a", "1-10:0"] {
        let o = render(&cfg, &["--frames", bad]);
        let (_, err) = text(&o);
        assert!(!o.status.success(), "{bad} accepted");
        assert!(
            err.contains("bad frame range") && err.contains(bad),
            "{bad}: {err}"
        );
        assert_eq!(
            err.lines().filter(|l| l.starts_with("error")).count(),
            1,
            "{err}"
        );
    }
    // Frame 0 is before output.start_number (1): bad input, status 2.
    let o = render(&cfg, &["--frames", "0-3"]);
    let (_, err) = text(&o);
    assert!(err.contains("before output.start_number"), "{err}");
    assert_eq!(o.status.code(), Some(2), "{err}");
    // A path of 9e8 s at 1000 fps is too long to render whole, but
    // `--frames` may pick from it.
    let long = ["--set", "path.fps=1000", "--set", "path.keyframes[2].t=9e8"];
    let o = render(&cfg, &long);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("spans 900000000001 frames") && err.contains("--frames"),
        "{err}"
    );
    let picked: Vec<&str> = long.iter().copied().chain(["--frames", "1-2"]).collect();
    ok(&render(&cfg, &picked));
    assert!(out.join("small.0001.exr").exists());
}

#[test]
fn quiet_prints_nothing_and_png_sequence() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "  png: true\n  exr: false\n");
    let (out, err) = ok(&render(&cfg, &["--quiet", "--frames", "1-3"]));
    assert!(out.is_empty(), "{out}");
    assert!(err.is_empty(), "{err}");
    let dir = d.path().join("out");
    for f in 1..=3 {
        let p = dir.join(format!("small.{f:04}.png"));
        let img = image::open(&p).unwrap();
        assert_eq!((img.width(), img.height()), (64, 48));
    }
    assert!(exr_files(&dir).is_empty());
}

/// A reader of the summary that is gone (`cloudslice render | head -1`,
/// standard output closed before the run starts) is no error: every frame
/// and the timing files are written, and the run exits 0 with nothing
/// on stderr (where `println!` panicked on the broken pipe).
#[test]
fn render_with_stdout_closed_writes_everything_and_exits_quietly() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "");
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .args(["--frames", "1-3"])
        .stdin(Stdio::null())
        .stdout(writer)
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(o.status.success(), "{:?}: {err}", o.status);
    assert!(!err.contains("panicked") && !err.contains("error"), "{err}");
    let dir = d.path().join("out");
    assert_eq!(exr_files(&dir), names("small", 1..=3));
    for n in names("small", 1..=3) {
        assert!(is_complete_exr(&dir.join(&n)), "{n} is incomplete");
    }
    assert!(dir.join("timing.csv").exists());
}

#[test]
fn pipeline_frames_match_single_frame_command() {
    // A static camera (no keyframes): frame n of the pipeline is
    // `cloudslice frame --time (n − 1)/fps`, pixel for pixel and byte for byte
    // (but the render time).
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("static.yaml");
    std::fs::write(
        &cfg,
        format!(
            "image: {{ width: 64, height: 48 }}\ncloud: {{ levels: 4, wind: [30, 5, 0], evolution: 0.3 }}\ncamera: {{ position: [0, 0, -2500] }}\npath: {{ fps: 4 }}\noutput: {{ dir: {} }}\n",
            d.path().join("out").display()
        ),
    )
    .unwrap();
    ok(&render(&cfg, &["--frames", "1-4", "--quiet"]));
    for n in 1..=4u64 {
        let single = d.path().join(format!("single{n}.exr"));
        let t = format!("{}", (n - 1) as f64 / 4.0);
        let o = Command::new(BIN)
            .args(["frame"])
            .arg(&cfg)
            .args(["--time", &t, "-o"])
            .arg(&single)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let piped = d.path().join("out").join(format!("static.{n:04}.exr"));
        assert_eq!(
            without_render_time(&piped),
            without_render_time(&single),
            "frame {n}"
        );
    }
}

#[test]
fn one_thread_gives_the_same_frames() {
    let d1 = tempfile::tempdir().unwrap();
    let d2 = tempfile::tempdir().unwrap();
    let c1 = small_config(d1.path(), "");
    let c2 = small_config(d2.path(), "");
    ok(&render(
        &c1,
        &["--threads", "1", "--quiet", "--frames", "1-10:2"],
    ));
    ok(&render(
        &c2,
        &[
            "--threads",
            "2",
            "--quiet",
            "--frames",
            "1-10:2",
            "--render-workers",
            "2",
            "--file-writers",
            "3",
        ],
    ));
    for f in [1, 3, 5, 7, 9] {
        let n = format!("small.{f:04}.exr");
        assert_eq!(
            without_render_time(&d1.path().join("out").join(&n)),
            without_render_time(&d2.path().join("out").join(&n)),
            "{n}"
        );
    }
}

/// A flight long enough to interrupt: 100 frames at 200×150, level 7, on
/// one thread.
fn slow_config(dir: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "image: {{ width: 200, height: 150 }}
cloud: {{ levels: 7 }}
render: {{ threads: 1 }}
path:
  fps: 10
  keyframes:
    - {{ t: 0.0, position: [0, 0, -3000], heading_deg: 0, pitch_deg: 0 }}
    - {{ t: 9.9, position: [0, 0, -1500], heading_deg: 10, pitch_deg: 0 }}
pipeline: {{ channel_capacity: 2 }}
output:
  dir: {}
{extra}",
        dir.join("out").display()
    );
    let p = dir.join("slow.yaml");
    std::fs::write(&p, text).unwrap();
    p
}

fn wait_for_frames(dir: &Path, n: usize, child: &mut std::process::Child) {
    let start = Instant::now();
    loop {
        if dir.exists() && exr_files(dir).len() >= n {
            return;
        }
        if let Ok(Some(s)) = child.try_wait() {
            panic!("render ended ({s}) before {n} frames were written");
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no frames after 120 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A run cut short while encoding leaves its video's partial file; a run
/// with `--resume` that finds every frame complete encodes nothing (no
/// ffmpeg is started) and removes it, saying so.
#[test]
fn resume_removes_a_partial_video() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "  video: null");
    ok(&render(&cfg, &["--quiet"]));
    let out = d.path().join("out");
    let partial = out.join(".small.partial.mp4");
    std::fs::write(&partial, b"no trailer").unwrap();
    let args = ["--resume", "--set", "output.video=small.mp4"];
    let (_, stderr) = ok(&render(&cfg, &args));
    assert!(!partial.exists(), "the partial video kept: {stderr}");
    assert!(stderr.contains(".small.partial.mp4"), "{stderr}");
    assert!(!out.join("small.mp4").exists(), "a video was encoded");
}

#[test]
fn sigkill_midway_then_resume_gives_the_same_bytes() {
    let d = tempfile::tempdir().unwrap();
    let cfg = slow_config(d.path(), "");
    let out = d.path().join("out");
    let mut child = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .arg("--quiet")
        .spawn()
        .unwrap();
    wait_for_frames(&out, 3, &mut child);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let partial = exr_files(&out);
    assert!(partial.len() < 100, "the run finished before it was killed");
    // No incomplete file under a frame name.
    for n in &partial {
        assert!(is_complete_exr(&out.join(n)), "{n} is incomplete");
    }
    // Temporary files are unnamed (O_TMPFILE) while being written; a kill in
    // the instant between linking the finished file and renaming it leaves a
    // hidden `.slow.NNNN.exr.XXXXXX`, which is then already complete.
    for e in std::fs::read_dir(&out).unwrap() {
        let n = e.unwrap().file_name().to_string_lossy().into_owned();
        if n.ends_with(".exr") || n.starts_with("timing.") {
            continue;
        }
        assert!(
            n.starts_with(".slow.") && n.contains(".exr."),
            "stray file {n}"
        );
        assert!(is_complete_exr(&out.join(&n)), "{n} is incomplete");
    }

    // What a kill between a frame's link and its rename leaves, which
    // `--resume` removes (the file above, if the kill left one, and this
    // one), and a hidden file not of that form, which it keeps.
    let stale = out.join(".slow.0002.exr.Ab12Cd");
    std::fs::write(&stale, b"cut short").unwrap();
    let other = out.join(".slow.0002.exr.notes");
    std::fs::write(&other, b"not ours").unwrap();

    let (stdout, stderr) = ok(&render(&cfg, &["--resume"]));
    assert!(
        stdout.contains(&format!("resumed: {} frames", partial.len())),
        "{stdout}"
    );
    assert!(!stale.exists(), "a stale temporary file kept");
    assert!(
        stderr.contains("removed") && stderr.contains(".slow.0002.exr.Ab12Cd"),
        "{stderr}"
    );
    assert!(other.exists(), "a file of another form removed");
    std::fs::remove_file(&other).unwrap();
    let hidden: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "left after --resume: {hidden:?}");
    assert_eq!(exr_files(&out), names("slow", 1..=100));
    let (_, rows) = csv(&out.join("timing.csv"));
    assert_eq!(
        rows.len(),
        100 - partial.len(),
        "timing of the frames rendered now"
    );

    // An uninterrupted run gives the same bytes (but the render time).
    let d2 = tempfile::tempdir().unwrap();
    let cfg2 = slow_config(d2.path(), "");
    ok(&render(&cfg2, &["--quiet"]));
    for n in names("slow", 1..=100) {
        assert_eq!(
            without_render_time(&out.join(&n)),
            without_render_time(&d2.path().join("out").join(&n)),
            "{n}"
        );
    }
}

#[test]
fn sigint_during_exr_and_video_leaves_a_playable_video() {
    assert_ffmpeg();
    let d = tempfile::tempdir().unwrap();
    let cfg = slow_config(d.path(), "  video: flight.mkv\n");
    let out = d.path().join("out");
    // In a process group of its own, signalled as a whole, as a terminal's
    // Ctrl-C does: ffmpeg must not get the SIGINT (its own group).
    use std::os::unix::process::CommandExt as _;
    let mut child = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap();
    wait_for_frames(&out, 4, &mut child);
    let group = format!("-{}", child.id());
    assert!(Command::new("kill")
        .args(["-INT", "--", &group])
        .status()
        .unwrap()
        .success());
    let o = child.wait_with_output().unwrap();
    let (stdout, stderr) = text(&o);
    assert!(!o.status.success(), "an interrupted run must exit non-zero");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert!(stdout.contains("timing:"), "summary printed: {stdout}");
    let written = exr_files(&out);
    assert!(written.len() < 100, "finished before the signal");
    for n in &written {
        assert!(is_complete_exr(&out.join(n)), "{n}");
    }
    // ffmpeg got no SIGINT; it wrote its trailer and the video is playable,
    // with one frame per frame written.
    let video = out.join("flight.mkv");
    let probe = ffprobe(&video);
    assert_eq!(
        probe_field(&probe, "nb_read_frames"),
        written.len().to_string()
    );
    let (_, rows) = csv(&out.join("timing.csv"));
    assert_eq!(rows.len(), written.len());
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    assert_eq!(j["interrupted"], serde_json::Value::Bool(true));
}

#[test]
fn missing_ffmpeg_is_one_line_and_other_outputs_are_written() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "  video: flight.mp4\n");
    let o = render(
        &cfg,
        &["--ffmpeg", "/nonexistent/bin/ffmpeg", "--frames", "1-3"],
    );
    let (_, err) = ok(&o);
    let lines: Vec<&str> = err.lines().filter(|l| l.contains("ffmpeg")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].starts_with("warning: ffmpeg not found"), "{err}");
    assert!(lines[0].contains("apt-get install ffmpeg"), "{err}");
    assert_eq!(exr_files(&d.path().join("out")), names("small", 1..=3));
    assert!(!d.path().join("out/flight.mp4").exists());
    // Not on PATH either.
    let o = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .args(["--frames", "1", "--quiet"])
        .env("PATH", d.path())
        .output()
        .unwrap();
    let (_, err) = ok(&o);
    assert!(
        err.contains("no `ffmpeg` on PATH") && err.contains("apt-get install ffmpeg"),
        "{err}"
    );
}

#[test]
fn ffmpeg_dying_mid_run_is_reported_and_exrs_are_kept() {
    let d = tempfile::tempdir().unwrap();
    // Reads one frame and a bit, then fails like a broken encoder would.
    let fake = common::script(
        d.path(),
        "fake-ffmpeg",
        "#!/bin/sh\nhead -c 12000 >/dev/null\necho 'fake ffmpeg: encoder exploded' >&2\nexit 1\n",
    );
    // An old good video must survive the failed run.
    std::fs::create_dir_all(d.path().join("out")).unwrap();
    std::fs::write(d.path().join("out/flight.mp4"), b"previous good video").unwrap();
    let cfg = small_config(d.path(), "  video: flight.mp4\n");
    let o = render(&cfg, &["--ffmpeg", fake.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("ffmpeg exited with status 1"), "{err}");
    assert!(err.contains("fake ffmpeg: encoder exploded"), "{err}");
    assert!(!err.to_lowercase().contains("broken pipe"), "{err}");
    let out = d.path().join("out");
    assert_eq!(
        exr_files(&out),
        names("small", 1..=10),
        "EXR sequence finished"
    );
    assert_eq!(
        std::fs::read(out.join("flight.mp4")).unwrap(),
        b"previous good video"
    );
    assert!(!out.join(".flight.partial.mp4").exists());
}

#[test]
fn bad_keyframes_are_named() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "");
    let o = render(&cfg, &["--set", "path.keyframes[1].t=0.0"]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("path.keyframes[1].t") && err.contains("increasing"),
        "{err}"
    );
    for (set, field) in [
        (
            "path.keyframes[0].position=[0, .nan, 0]",
            "path.keyframes[0].position",
        ),
        (
            "path.keyframes[1].heading_deg=.inf",
            "path.keyframes[1].heading_deg",
        ),
        ("path.fps=.nan", "path.fps"),
    ] {
        let o = render(&cfg, &["--set", set]);
        let (_, err) = text(&o);
        assert!(!o.status.success(), "{set}");
        assert!(err.contains(field), "{set}: {err}");
    }
    assert!(!d.path().join("out").exists(), "nothing rendered");
}

#[test]
fn unwritable_output_folder_fails_before_frame_one() {
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let cfg = small_config(d.path(), "");
    let started = Instant::now();
    let o = render(
        &cfg,
        &[
            "--set",
            &format!("output.dir={}", file.join("sub").display()),
        ],
    );
    let (out, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("cannot be written (checked before frame 1)"),
        "{err}"
    );
    assert!(err.contains("a-file/sub"), "{err}");
    assert!(!out.contains("timing:"), "no frame rendered: {out}");
    assert!(started.elapsed() < Duration::from_secs(10));

    // A read-only mount, where root may mount (else say so and skip this part).
    let ro = d.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    let bind = Command::new("mount")
        .args(["--bind"])
        .arg(&ro)
        .arg(&ro)
        .status();
    if !bind.is_ok_and(|s| s.success()) {
        eprintln!("skipped: read-only bind mount not allowed here");
        return;
    }
    let remount = Command::new("mount")
        .args(["-o", "remount,bind,ro"])
        .arg(&ro)
        .status();
    if remount.is_ok_and(|s| s.success()) {
        let o = render(&cfg, &["--set", &format!("output.dir={}", ro.display())]);
        let (_, err) = text(&o);
        assert!(!o.status.success());
        assert!(
            err.contains("cannot be written (checked before frame 1)") && err.contains("Read-only"),
            "{err}"
        );
    } else {
        eprintln!("skipped: read-only remount not allowed here");
    }
    let _ = Command::new("umount").arg(&ro).status();
}

#[test]
fn realtime_modes_report_lateness_and_drops() {
    let d = tempfile::tempdir().unwrap();
    assert_ffmpeg();
    // 1000 fps (the most allowed) at 400×300: slots of 1 ms against frames
    // of ~10 ms on one thread on a quiet host. (At 500 fps and 200×150 a
    // quiet host rendered in ~2.5 ms against 2 ms slots: near enough that
    // a faster renderer would have dropped none.)
    let fast_slots = [
        "--set",
        "path.fps=1000",
        "--set",
        "image.width=400",
        "--set",
        "image.height=300",
    ];
    let cfg = slow_config(d.path(), "  video: rt.mkv\n");
    let o = render(
        &cfg,
        &[&["--realtime=drop", "--frames", "1-60"], &fast_slots[..]].concat(),
    );
    let (stdout, _) = ok(&o);
    assert!(stdout.contains("real time (Drop)"), "{stdout}");
    let out = d.path().join("out");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    let dropped = j["dropped_frames"].as_array().unwrap().len();
    let frames = j["frames"].as_u64().unwrap() as usize;
    assert!(dropped > 0, "{j}");
    assert_eq!(frames + dropped, 60, "{j}");
    // The first frame is never dropped (on a loaded machine every slot
    // could pass, leaving nothing to repeat and an empty video).
    assert!(frames >= 1, "{j}");
    assert!(exr_files(&out).contains(&names("slow", [1])[0]), "{j}");
    assert!(j["lateness_ms"]["max"].as_f64().is_some(), "{j}");
    assert_eq!(exr_files(&out).len(), frames);
    // Dropped frames repeat the previous image: the video keeps its timing.
    let probe = ffprobe(&out.join("rt.mkv"));
    assert_eq!(probe_field(&probe, "nb_read_frames"), "60");

    let d = tempfile::tempdir().unwrap();
    let cfg = slow_config(d.path(), "");
    let (stdout, _) = ok(&render(
        &cfg,
        &[&["--realtime", "--frames", "1-20"], &fast_slots[..]].concat(),
    ));
    assert!(stdout.contains("real time (Clock)"), "{stdout}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.path().join("out/timing.json")).unwrap())
            .unwrap();
    assert_eq!(j["frames"].as_u64(), Some(20));
    assert!(j["late_frames"].as_u64().unwrap() > 0, "{j}");
    assert_eq!(j["dropped_frames"].as_array().unwrap().len(), 0);
}

/// Sends SIGKILL to its processes when dropped, so that a test failing
/// half-way leaves none running. Only for processes that are not the
/// test's own children (those are reaped by `wait`, and their pids free
/// for reuse): an orphan's pid stays its own until it exits.
struct KillOnDrop(Vec<u32>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        for pid in &self.0 {
            let _ = Command::new("kill")
                .args(["-9", &pid.to_string()])
                .stderr(Stdio::null())
                .status();
        }
    }
}

/// The child processes of `pid` (from /proc).
fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|s| s.parse().ok())
        .collect()
}

#[test]
fn ffmpeg_killed_mid_run_is_reported_and_exrs_are_kept() {
    assert_ffmpeg();
    let d = tempfile::tempdir().unwrap();
    let cfg = slow_config(d.path(), "  video: flight.mp4\n");
    let out = d.path().join("out");
    let mut child = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .arg("--quiet")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_frames(&out, 3, &mut child);
    let ffmpeg = children(child.id());
    assert_eq!(ffmpeg.len(), 1, "one ffmpeg child: {ffmpeg:?}");
    assert!(Command::new("kill")
        .args(["-9", &ffmpeg[0].to_string()])
        .status()
        .unwrap()
        .success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("ffmpeg was killed by signal 9"), "{err}");
    assert!(!err.to_lowercase().contains("broken pipe"), "{err}");
    assert_eq!(
        exr_files(&out),
        names("slow", 1..=100),
        "EXR sequence finished"
    );
    assert!(!out.join("flight.mp4").exists());
    assert!(!out.join(".flight.partial.mp4").exists());
}

#[test]
fn sigterm_interrupts_and_a_second_signal_exits_at_once() {
    let d = tempfile::tempdir().unwrap();
    let cfg = slow_config(d.path(), "");
    let out = d.path().join("out");
    let mut child = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .arg("--quiet")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_frames(&out, 2, &mut child);
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("interrupted") && err.contains("--resume"),
        "{err}"
    );
    assert!(out.join("timing.json").exists());

    // Two signals: the second exits at once with 130. The orderly stop
    // after the first must still be under way when the second arrives, and
    // a frame in flight is no guarantee: CI once finished a 640×480 frame
    // within the 5 ms between the signals (exit 1). So the video goes to a
    // fake ffmpeg that drains its input and then takes 30 s to "write its
    // trailer": the orderly stop waits for it, deterministically.
    let d = tempfile::tempdir().unwrap();
    let fake = common::script(
        d.path(),
        "slow-ffmpeg",
        "#!/bin/sh\ncat >/dev/null\nexec sleep 30\n",
    );
    let cfg = slow_config(d.path(), "  video: flight.mp4\n");
    let out = d.path().join("out");
    let mut child = Command::new(BIN)
        .arg("render")
        .arg(&cfg)
        .args(["--quiet", "--ffmpeg", fake.to_str().unwrap()])
        .spawn()
        .unwrap();
    wait_for_frames(&out, 2, &mut child);
    let ffmpeg = children(child.id());
    // Whichever way the test ends, the fake (which outlives the run in
    // its own process group) ends with it.
    let reaper = KillOnDrop(ffmpeg.clone());
    assert_eq!(ffmpeg.len(), 1, "one ffmpeg child: {ffmpeg:?}");
    let pid = child.id().to_string();
    let started = Instant::now();
    Command::new("kill").args(["-INT", &pid]).status().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the orderly stop waits for ffmpeg"
    );
    Command::new("kill").args(["-INT", &pid]).status().unwrap();
    let s = child.wait().unwrap();
    let waited = started.elapsed();
    drop(reaper);
    assert_eq!(s.code(), Some(130), "the second signal exits at once");
    assert!(
        waited < Duration::from_secs(20),
        "exited at once, not after ffmpeg: {waited:?}"
    );
    for n in exr_files(&out) {
        assert!(is_complete_exr(&out.join(&n)), "{n}");
    }
    assert!(!out.join("flight.mp4").exists(), "no video was finished");
}

#[test]
fn odd_sizes_are_padded_for_yuv420p_and_huge_paths_are_refused() {
    assert_ffmpeg();
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "  video: odd.mov\n  exr: false\n");
    ok(&render(
        &cfg,
        &[
            "--quiet",
            "--frames",
            "1-2",
            "--set",
            "image.width=63",
            "--set",
            "image.height=47",
        ],
    ));
    let probe = ffprobe(&d.path().join("out/odd.mov"));
    assert_eq!(probe_field(&probe, "width"), "64");
    assert_eq!(probe_field(&probe, "height"), "48");
    assert_eq!(probe_field(&probe, "nb_read_frames"), "2");
    // A path of 10^12 frames is an error, not an out-of-memory crash.
    let o = render(
        &cfg,
        &["--set", "path.keyframes[2].t=1e9", "--set", "path.fps=1000"],
    );
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("more than") && err.contains("--frames"),
        "{err}"
    );
}

#[test]
fn a_chatty_ffmpeg_does_not_hang_the_pipeline() {
    let d = tempfile::tempdir().unwrap();
    // 2 MB on stderr before reading anything (far beyond a pipe's buffer),
    // then the raw frames into the output file (the last argument).
    let fake = common::script(
        d.path(),
        "chatty-ffmpeg",
        "#!/bin/sh\nfor last; do :; done\nyes 'frame= chatter' | head -c 2000000 >&2\ncat > \"$last\"\nexit 0\n",
    );
    let cfg = small_config(d.path(), "  video: flight.mkv\n");
    let start = Instant::now();
    ok(&render(
        &cfg,
        &["--quiet", "--ffmpeg", fake.to_str().unwrap()],
    ));
    assert!(start.elapsed() < Duration::from_secs(60));
    // Renamed after exit 0; ten rgb24 frames of 64×48.
    let len = std::fs::metadata(d.path().join("out/flight.mkv"))
        .unwrap()
        .len();
    assert_eq!(len, 10 * 64 * 48 * 3);
}

/// `--resume` skips only frames this config made: after an edit that
/// changes the pixels, every frame of the old config is made again (a
/// warning says how many), so that the sequence is an uninterrupted run of
/// the new config; an edit that changes no pixel (the thread count) keeps
/// them.
#[test]
fn resume_after_an_edit_remakes_the_frames_of_the_old_config() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_config(d.path(), "  png: true");
    let out = d.path().join("out");
    ok(&render(&cfg, &["--quiet", "--frames", "1-6"]));
    let (stdout, stderr) = ok(&render(&cfg, &["--resume", "--frames", "1-8"]));
    assert!(stdout.contains("resumed: 6 frames"), "{stdout}");
    assert!(!stderr.contains("another config"), "{stderr}");
    let threads = ["--resume", "--set", "render.threads=1"];
    let (stdout, _) = ok(&render(&cfg, &threads));
    assert!(stdout.contains("resumed: 8 frames"), "{stdout}");

    let edited = ["--resume", "--set", "cloud.seed=7"];
    let (stdout, stderr) = ok(&render(&cfg, &edited));
    assert!(
        stderr.contains("found 10 complete frame(s) made with another config"),
        "{stderr}"
    );
    assert!(!stdout.contains("resumed:"), "{stdout}");
    let (stdout, stderr) = ok(&render(&cfg, &edited));
    assert!(stdout.contains("resumed: 10 frames"), "{stdout}");
    assert!(!stderr.contains("another config"), "{stderr}");

    // The same bytes as a run of the edited config alone (but the render
    // time), EXR and PNG.
    let d2 = tempfile::tempdir().unwrap();
    let cfg2 = small_config(d2.path(), "  png: true");
    ok(&render(&cfg2, &["--quiet", "--set", "cloud.seed=7"]));
    let out2 = d2.path().join("out");
    for n in 1..=10 {
        let exr = format!("small.{n:04}.exr");
        assert_eq!(
            without_render_time(&out.join(&exr)),
            without_render_time(&out2.join(&exr)),
            "{exr}"
        );
        let png = format!("small.{n:04}.png");
        let read = |p: PathBuf| std::fs::read(p).unwrap();
        assert_eq!(read(out.join(&png)), read(out2.join(&png)), "{png}");
    }
}
