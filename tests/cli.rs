//! The real `cloudslice` binary, run in a temporary folder: every command
//! works on a small scene, and bad configs exit non-zero with a message
//! that names the field, never a panic.

use std::path::Path;
use std::process::{Command, Output};

const SMALL: [&str; 6] = [
    "--set",
    "image.width=64",
    "--set",
    "image.height=48",
    "--set",
    "cloud.levels=3",
];

fn run(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cloudslice"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run cloudslice")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(dir: &Path, args: &[&str]) -> Output {
    let o = run(dir, args);
    assert!(o.status.success(), "{args:?} failed: {}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"));
    o
}

/// Runs a command that must fail as a config error (exit 2), and returns
/// its stderr after checking it contains every one of `parts`.
fn config_error(dir: &Path, args: &[&str], parts: &[&str]) -> String {
    let o = run(dir, args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.starts_with("error: "), "{err}");
    for p in parts {
        assert!(err.contains(p), "{args:?}: {err:?} lacks {p:?}");
    }
    err
}

#[test]
fn frame_writes_exr_and_png() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut args = vec!["frame"];
    args.extend(SMALL);
    let o = ok(d, &[&args[..], &["-o", "f.exr"]].concat());
    assert!(stderr(&o).contains("ms"), "{}", stderr(&o));
    assert!(cloudslice::output::is_complete_exr(&d.join("f.exr")));
    ok(
        d,
        &[
            &args[..],
            &[
                "-o",
                "f.png",
                "--time",
                "2.5",
                "--algorithm",
                "classic",
                "--threads",
                "1",
            ],
        ]
        .concat(),
    );
    let png = std::fs::read(d.join("f.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A config file and --set together.
    std::fs::write(
        d.join("my.yaml"),
        "image:\n  width: 32\n  height: 16\ncloud:\n  levels: 2\n",
    )
    .unwrap();
    ok(
        d,
        &[
            "frame",
            "my.yaml",
            "--set",
            "camera.fov_x_deg=50",
            "-o",
            "m.exr",
        ],
    );
    let img = exr::prelude::read_first_flat_layer_from_file(d.join("m.exr")).unwrap();
    assert_eq!(img.layer_data.size.0, 32);
    assert_eq!(img.layer_data.size.1, 16);
}

#[test]
fn frame_rejects_unknown_extension_and_bad_flags() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = run(d, &["frame", "--set", "cloud.levels=1", "-o", "f.jpg"]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("f.jpg") && err.contains(".exr") && err.contains(".png"),
        "{err}"
    );
    assert!(!d.join("f.jpg").exists());
    for (t, rule) in [("nan", "finite"), ("2e9", "allowed [-1e9, 1e9] (seconds)")] {
        let o = run(d, &["frame", "--time", t, "-o", "f.exr"]);
        assert_eq!(o.status.code(), Some(2), "--time {t}");
        let err = stderr(&o);
        assert!(err.contains("--time") && err.contains(rule), "{err}");
    }
    let o = run(d, &["frame", "--algorithm", "magic", "-o", "f.exr"]);
    assert!(!o.status.success());
    assert!(!stderr(&o).contains("panicked"));
    // Output through a regular file: an I/O error naming the file.
    std::fs::write(d.join("plain"), "x").unwrap();
    let mut args = vec!["frame"];
    args.extend(SMALL);
    let o = run(d, &[&args[..], &["-o", "plain/f.exr"]].concat());
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("plain/f.exr") && err.contains("caused by: "),
        "{err}"
    );
}

#[test]
fn spheres_csv_and_ply() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(
        d,
        &[
            "spheres",
            "--set",
            "cloud.levels=2",
            "--format",
            "csv",
            "-o",
            "s.csv",
        ],
    );
    let csv = std::fs::read_to_string(d.join("s.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "x,y,z,r");
    assert_eq!(lines.len(), 1 + 25);
    for l in &lines[1..] {
        let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 4);
        assert!((v[3] - 1000.0 * 0.58 * 0.58).abs() < 1e-6);
    }
    // Camera space: the eye is at (0, 0, -2800) looking north, so z grows by 2800.
    ok(
        d,
        &[
            "spheres",
            "--set",
            "cloud.levels=2",
            "--space",
            "camera",
            "-o",
            "c.csv",
        ],
    );
    let cam = std::fs::read_to_string(d.join("c.csv")).unwrap();
    let z = |l: &str| l.split(',').nth(2).unwrap().parse::<f64>().unwrap();
    let (w1, c1) = (csv.lines().nth(1).unwrap(), cam.lines().nth(1).unwrap());
    assert!((z(c1) - z(w1) - 2800.0).abs() < 1e-6);
    // Binary PLY: header then 16 bytes a vertex.
    ok(
        d,
        &[
            "spheres",
            "--set",
            "cloud.levels=3",
            "--set",
            "extra_clouds=[{levels: 1, center: [3000, 0, 0]}]",
            "--format",
            "ply",
            "-o",
            "s.ply",
        ],
    );
    let ply = std::fs::read(d.join("s.ply")).unwrap();
    let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&ply[..end]);
    assert!(
        header.starts_with("ply\nformat binary_little_endian 1.0\n"),
        "{header}"
    );
    assert!(header.contains("element vertex 130\n"), "{header}");
    assert!(header.contains("property float radius\n"), "{header}");
    assert_eq!(ply.len() - end, 130 * 16);
    // ASCII PLY.
    ok(
        d,
        &[
            "spheres",
            "--set",
            "cloud.levels=1",
            "--format",
            "ply-ascii",
            "-o",
            "a.ply",
        ],
    );
    let text = std::fs::read_to_string(d.join("a.ply")).unwrap();
    assert!(text.contains("format ascii 1.0"));
    assert_eq!(
        text.split("end_header\n").nth(1).unwrap().lines().count(),
        5
    );
    // Neither --format nor a known extension.
    let o = run(d, &["spheres", "-o", "s.txt"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--format"));
}

#[test]
fn scene_prints_json() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec!["scene"];
    args.extend(SMALL);
    args.extend(["--set", "camera.heading_deg=90", "--time", "1"]);
    let o = ok(dir.path(), &args);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let cam = &v["camera"];
    assert_eq!(cam["width"], 64);
    assert_eq!(cam["height"], 48);
    assert_eq!(cam["projection"], "pinhole");
    assert_eq!(cam["fov_x_deg"], 60.0);
    let fov_y = cam["fov_y_deg"].as_f64().unwrap();
    let want = 2.0 * (30f64.to_radians().tan() * 48.0 / 64.0).atan().to_degrees();
    assert!((fov_y - want).abs() < 1e-9);
    // Heading 90: looking east.
    let fwd: Vec<f64> = cam["forward"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!((fwd[0] - 1.0).abs() < 1e-12 && fwd[2].abs() < 1e-12);
    for key in ["eye", "right", "up"] {
        assert_eq!(cam[key].as_array().unwrap().len(), 3);
    }
    assert_eq!(v["level"], 3);
    assert_eq!(v["sphere_count"], 125);
    assert_eq!(v["min_transmittance"], 0.2);
    let sigma = v["sigma_per_m"].as_f64().unwrap();
    assert!((sigma - (-(0.02f64.ln()) / 100.0)).abs() < 1e-12);
    // The frames digest the frames of this config carry.
    let digest = u64::from_str_radix(v["frames_digest"].as_str().unwrap(), 16).unwrap();
    args[0] = "frame";
    args.extend(["-o", "f.exr"]);
    ok(dir.path(), &args);
    assert_eq!(
        cloudslice::output::check_exr(&dir.path().join("f.exr")),
        cloudslice::output::FrameFile::Complete(Some(digest))
    );
}

#[test]
fn bad_configs_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("typo.yaml"),
        "image:\n  width: 64\ncloud:\n  radius: 500\n  levles: 3\n",
    )
    .unwrap();
    config_error(
        d,
        &["scene", "typo.yaml"],
        &[
            "unknown field `cloud.levles` (line 5)",
            "expected one of",
            "levels",
            "typo.yaml",
        ],
    );
    std::fs::write(d.join("type.yaml"), "cloud:\n  radius: big\n").unwrap();
    config_error(
        d,
        &["frame", "type.yaml", "-o", "x.exr"],
        &["cloud.radius = \"big\" (line 2): expected a number"],
    );
    std::fs::write(d.join("range.yaml"), "cloud:\n  levels: 14\n").unwrap();
    config_error(
        d,
        &["spheres", "range.yaml", "-o", "x.csv"],
        &["cloud.levels = 14 (line 2)", "0..=12"],
    );
    assert!(!d.join("x.exr").exists() && !d.join("x.csv").exists());
    config_error(
        d,
        &["scene", "--set", "cloud.levels=14"],
        &["cloud.levels", "0..=12", "from --set"],
    );
    config_error(
        d,
        &["scene", "--set", "cloud.radius=.nan"],
        &["cloud.radius", "NaN", "finite"],
    );
    config_error(
        d,
        &["scene", "--set", "cloud.levles=2"],
        &["unknown field `cloud.levles`"],
    );
    config_error(
        d,
        &["scene", "--set", "image.width=wide"],
        &["image.width", "expected"],
    );
    std::fs::write(
        d.join("keys.yaml"),
        "path:\n  keyframes:\n    - t: 0\n      position: [0, 0, 0]\n      look_at: [0, 0, 1]\n    - t: 2\n      position: [0, 0, 1]\n      look_at: [0, 0, 2]\n    - t: 1\n      position: [0, 0, 2]\n      look_at: [0, 0, 3]\n",
    )
    .unwrap();
    config_error(
        d,
        &["scene", "keys.yaml"],
        &["path.keyframes[2].t = 1 (line 9)", "strictly increasing"],
    );
    config_error(
        d,
        &["scene", "--set", "cloud.levels"],
        &["--set", "PATH=VALUE"],
    );
    config_error(d, &["scene", "--set", "=3"], &["--set"]);
    config_error(
        d,
        &["scene", "--set", "cloud.levels=[1"],
        &["--set", "YAML"],
    );
    config_error(
        d,
        &["scene", "missing.yaml"],
        &["missing.yaml", "caused by: "],
    );
    std::fs::write(
        d.join("syntax.yaml"),
        "cloud:\n  radius: 5\n center: [0, 0\n",
    )
    .unwrap();
    config_error(
        d,
        &["scene", "syntax.yaml"],
        &["YAML syntax error", "line", "column"],
    );
    std::fs::write(d.join("tabs.yaml"), "cloud:\n\tradius: 5\n").unwrap();
    config_error(d, &["scene", "tabs.yaml"], &["YAML syntax error"]);
    std::fs::write(d.join("list.yaml"), "- 1\n- 2\n").unwrap();
    config_error(d, &["scene", "list.yaml"], &["expected"]);
}

#[test]
fn help_lists_the_commands() {
    let dir = tempfile::tempdir().unwrap();
    let o = ok(dir.path(), &["--help"]);
    let out = String::from_utf8_lossy(&o.stdout);
    for cmd in ["frame", "spheres", "scene"] {
        assert!(out.contains(cmd), "{out}");
    }
    let o = ok(dir.path(), &["frame", "--help"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("--set <PATH=VALUE>") && out.contains("[CONFIG]"),
        "{out}"
    );
}
