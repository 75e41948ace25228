//! `cloudslice bench` through the real binary, on a tiny scene.

use std::process::Command;

#[test]
fn bench_prints_table_and_writes_json() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let out = Command::new(env!("CARGO_BIN_EXE_cloudslice"))
        .args([
            "bench",
            "configs/table1.yaml",
            "--set",
            "image.width=64",
            "--set",
            "image.height=48",
        ])
        .args([
            "--levels",
            "2,3",
            "--threads",
            "1,2",
            "--runs",
            "2",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("paper ms") && stdout.contains("classic") && stdout.contains("fast"),
        "{stdout}"
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2 * 2 * 2, "levels x threads x algorithms");
    for key in [
        "level",
        "threads",
        "width",
        "height",
        "algorithm",
        "median_ms",
        "min_ms",
        "max_ms",
        "runs",
        "hits_per_pixel",
        "spheres_tested",
        "peak_rss_mib",
        "speed_probe",
        "memory_probe_ns",
        "composite_share",
        "cpu",
        "target_cpu",
        "profile",
    ] {
        assert!(rows.iter().all(|r| r.get(key).is_some()), "missing {key}");
    }
    // The host's speed is read before every row and said in the table.
    assert!(rows
        .iter()
        .all(|r| r["speed_probe"].as_f64().unwrap() > 0.0));
    assert!(stdout.contains("host speed probe"), "{stdout}");
    // And the latency of its shared caches, around every row.
    assert!(rows
        .iter()
        .all(|r| r["memory_probe_ns"].as_f64().unwrap() > 0.0));
    assert!(stdout.contains("host memory probe"), "{stdout}");
    // The machine, the CPU the binary was compiled for and its profile
    // guidance are named in the first line and in every row.
    let cpu = cloudslice::cpu::description();
    let target = cloudslice::cpu::TARGET_CPU;
    let profile = cloudslice::cpu::PROFILE;
    assert!(!target.is_empty());
    let first = stdout.lines().next().unwrap();
    assert!(
        first.ends_with(&format!(
            "compiled for target-cpu {target}, profile guidance {profile}; cpu: {cpu}"
        )),
        "{stdout}"
    );
    assert!(rows.iter().all(|r| r["cpu"] == cpu.as_str()));
    assert!(rows.iter().all(|r| r["target_cpu"] == target));
    assert!(rows.iter().all(|r| r["profile"] == profile));
    // Compositing is a share of the render: some, not all.
    assert!(rows.iter().all(|r| {
        let share = r["composite_share"].as_f64().unwrap();
        share > 0.0 && share < 1.0
    }));
    for r in rows {
        assert_eq!(r["width"], 64);
        assert_eq!(r["runs"], 2);
        let (min, med, max) = (
            r["min_ms"].as_f64().unwrap(),
            r["median_ms"].as_f64().unwrap(),
            r["max_ms"].as_f64().unwrap(),
        );
        assert!(min <= med && med <= max);
    }
    // Both algorithms see the same cloud: the same hits reach the compositing.
    let composited = |alg: &str, level: u64| {
        rows.iter()
            .find(|r| r["algorithm"] == alg && r["level"] == level && r["threads"] == 1)
            .map(|r| r["hits_composited"].as_u64().unwrap())
            .unwrap()
    };
    assert_eq!(composited("fast", 3), composited("classic", 3));
}

#[test]
fn bench_rejects_zero_runs() {
    let out = Command::new(env!("CARGO_BIN_EXE_cloudslice"))
        .args(["bench", "--runs", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--runs"), "{stderr}");
}

/// `--isa baseline` measures the baseline build of the hot loops, says so
/// in the table's first line and in every JSON row, and finds the same
/// work as the build the CPU allows.
#[test]
fn bench_isa_choice_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let mut rows = Vec::new();
    for isa in ["baseline", "detect"] {
        let json = dir.path().join(format!("{isa}.json"));
        let out = Command::new(env!("CARGO_BIN_EXE_cloudslice"))
            .args(["bench", "configs/table1.yaml", "--set", "image.width=64"])
            .args([
                "--set",
                "image.height=48",
                "--levels",
                "3",
                "--threads",
                "1",
            ])
            .args([
                "--runs",
                "1",
                "--algorithms",
                "fast",
                "--isa",
                isa,
                "--json",
            ])
            .arg(&json)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        let built = if isa == "baseline" || !cloudslice::cpu::has_x86_64_v3() {
            "baseline"
        } else {
            "x86-64-v3"
        };
        assert!(
            stdout.starts_with(&format!("hot loops: {built} build")),
            "{stdout}"
        );
        let row: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(row[0]["isa"], built);
        rows.push(row[0].clone());
    }
    for key in ["hits_computed", "hits_composited", "spheres_tested"] {
        assert_eq!(rows[0][key], rows[1][key], "{key}");
    }
}

/// `--trial-pairs` times frames with the trial switch off and on and
/// prints one line per fast row (none for classic ones), leaving the
/// table as it is.
#[test]
fn bench_trial_pairs_print_a_ratio_per_fast_row() {
    let out = Command::new(env!("CARGO_BIN_EXE_cloudslice"))
        .args(["bench", "configs/table1.yaml"])
        .args(["--set", "image.width=64", "--set", "image.height=48"])
        .args(["--levels", "2,3", "--threads", "1", "--runs", "1"])
        .args(["--trial-pairs", "3"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("trial ")).collect();
    assert_eq!(lines.len(), 2, "one per fast row: {stderr}");
    for (line, level) in lines.iter().zip(["level 2", "level 3"]) {
        assert!(
            line.contains(level) && line.contains("3 pairs") && line.contains("median(on/off) "),
            "{line}"
        );
    }
    assert!(String::from_utf8_lossy(&out.stdout).contains("paper ms"));
}

/// The bench's arguments on a tiny scene, writing JSON to `json`.
fn tiny_bench(json: &std::path::Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cloudslice"));
    cmd.args(["bench", "configs/table1.yaml"])
        .args(["--set", "image.width=32", "--set", "image.height=24"])
        .args(["--levels", "2", "--threads", "1", "--runs", "1", "--json"])
        .arg(json);
    cmd
}

/// A reader that stops early (`cloudslice bench | head -1`) is no error:
/// standard output closed before the first line, the bench still measures,
/// writes its JSON and exits 0, with nothing on stderr but its progress
/// (where `println!` panicked on the broken pipe).
#[test]
fn bench_with_stdout_closed_still_writes_json_and_exits_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    // A pipe whose reading end is closed before the bench starts: every
    // write to it fails with EPIPE (Rust ignores SIGPIPE).
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = tiny_bench(&json).stdout(writer).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(
        !stderr.contains("panicked") && !stderr.contains("error"),
        "{stderr}"
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rows.as_array().unwrap().len(), 2, "classic and fast");
}

/// Any other failure to write standard output (here a full device) is
/// reported, with its cause, and fails the command; the JSON is written
/// all the same.
#[test]
fn bench_reports_a_failing_stdout() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let out = tiny_bench(&json).stdout(full).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error: cannot write to standard output")
            && stderr.contains("caused by: No space left on device"),
        "{stderr}"
    );
    assert!(json.exists());
}
