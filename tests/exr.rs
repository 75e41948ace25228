//! EXR output (SPEC section 7): round trip through the exr crate, an
//! independent reader (`exrheader`) where installed, byte determinism
//! across runs and thread counts, atomic writes and the resume check.

mod common;
use cloudslice::camera::CameraPose;
use cloudslice::composite::FrameBuffer;
use cloudslice::output::{is_complete_exr, write_exr, FrameMeta, OutputError};
use common::without_render_time;
use exr::meta::attribute::AttributeValue;
use exr::prelude::{FlatSamples, Text};
use glam::DVec3;
use std::path::{Path, PathBuf};
use std::process::Command;

fn test_frame(w: u32, h: u32) -> FrameBuffer {
    let mut fb = FrameBuffer::new(w, h);
    for j in 0..h {
        for i in 0..w {
            let k = fb.index(i, j);
            let a = ((i * 7 + j * 13) % 17) as f32 / 16.0;
            fb.rgba_mut()[k] = [a * 0.9, a * 0.5 + 0.001, a * 0.25, a];
            fb.depth_mut()[k] = if a == 0.0 {
                f32::INFINITY
            } else {
                1234.5 + i as f32 * 0.25 + j as f32
            };
        }
    }
    fb
}

fn meta() -> FrameMeta {
    FrameMeta {
        frame: 42,
        time: 61.5,
        fps: 24.0,
        pose: CameraPose::from_attitude(DVec3::new(10.0, 200.0, -300.0), 30.0, 5.0, 2.0),
        render_ms: 12.25,
        compression: Default::default(),
        digest: 0x00c0_ffee_0000_beef,
    }
}

/// Every compression choice reads back to the same pixels.
#[test]
fn every_compression_round_trips() {
    use cloudslice::config::ExrCompression;
    let dir = tempfile::tempdir().unwrap();
    let fb = test_frame(37, 23);
    let mut sizes = Vec::new();
    for compression in [
        ExrCompression::Zip,
        ExrCompression::Rle,
        ExrCompression::Piz,
        ExrCompression::None,
    ] {
        let path = dir.path().join(format!("{compression:?}.exr"));
        write_exr(
            &path,
            &fb,
            &FrameMeta {
                compression,
                digest: 0,
                ..meta()
            },
        )
        .unwrap();
        assert!(is_complete_exr(&path));
        let image = exr::prelude::read_all_flat_layers_from_file(&path).unwrap();
        let layer = &image.layer_data[0];
        let a = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.eq("A"))
            .unwrap();
        let alpha: Vec<f32> = a.sample_data.values_as_f32().collect();
        assert_eq!(alpha.len(), fb.rgba().len());
        for (got, px) in alpha.iter().zip(fb.rgba()) {
            assert_eq!(*got, exr::prelude::f16::from_f32(px[3]).to_f32());
        }
        sizes.push(std::fs::metadata(&path).unwrap().len());
    }
    assert!(
        sizes[0] < sizes[3],
        "zip is smaller than uncompressed: {sizes:?}"
    );
}

#[test]
fn round_trip_channels_values_and_attributes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.exr");
    let fb = test_frame(37, 23);
    let m = meta();
    write_exr(&path, &fb, &m).unwrap();
    let image = exr::prelude::read_first_flat_layer_from_file(&path).unwrap();
    let layer = &image.layer_data;
    assert_eq!(layer.size.0, 37);
    assert_eq!(layer.size.1, 23);
    let names: Vec<String> = layer
        .channel_data
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect();
    assert_eq!(names, ["A", "B", "G", "R", "Z"]);
    for ch in &layer.channel_data.list {
        let name = ch.name.to_string();
        match (&ch.sample_data, name.as_str()) {
            (FlatSamples::F16(v), "R" | "G" | "B" | "A") => {
                let c = ["R", "G", "B", "A"]
                    .iter()
                    .position(|n| *n == name)
                    .unwrap();
                assert_eq!(v.len(), fb.rgba().len());
                for (got, want) in v.iter().zip(fb.rgba()) {
                    let (g, w) = (got.to_f32(), want[c]);
                    assert!(
                        (g - w).abs() <= 1e-3 * w.abs().max(1e-3),
                        "{name}: {g} vs {w}"
                    );
                }
            }
            (FlatSamples::F32(v), "Z") => assert_eq!(v, fb.depth()),
            (other, _) => panic!("channel {name} has the wrong type: {other:?}"),
        }
    }
    let attrs = &layer.attributes;
    let w2c = attrs.world_to_camera.expect("worldToCamera");
    // Row-vector convention: p' = p·M, the translation in the last row.
    let p = DVec3::new(100.0, -50.0, 700.0);
    let q = m.pose.world_to_camera(p);
    let row = [p.x as f32, p.y as f32, p.z as f32, 1.0];
    for (c, want) in [q.x, q.y, q.z].iter().enumerate() {
        let got: f32 = (0..4).map(|r| row[r] * w2c[r * 4 + c]).sum();
        assert!((got as f64 - want).abs() < 1e-2, "{got} vs {want}");
    }
    assert_eq!(attrs.frames_per_second, Some((24, 1)));
    let tc = image.attributes.time_code.expect("timeCode");
    assert_eq!((tc.hours, tc.minutes, tc.seconds, tc.frame), (0, 1, 1, 12));
    match attrs.other.get(&Text::from("renderTimeMs")) {
        Some(AttributeValue::F32(ms)) => assert_eq!(*ms, 12.25),
        other => panic!("renderTimeMs: {other:?}"),
    }
    assert_eq!(cloudslice::output::exr::frame_from_time_code(&tc), 42);
    let comments = attrs.comments.as_ref().expect("comments").to_string();
    assert!(comments.contains("frame 42"), "{comments}");
    assert!(
        comments.contains("frames digest 00c0ffee0000beef"),
        "{comments}"
    );
    assert_eq!(
        cloudslice::output::check_exr(&path),
        cloudslice::output::FrameFile::Complete(Some(0x00c0_ffee_0000_beef))
    );
    // Exactly one custom attribute: the exr crate writes them in HashMap
    // order, so more than one would make the bytes nondeterministic.
    assert_eq!(attrs.other.len(), 1, "{:?}", attrs.other.keys());
    assert!(is_complete_exr(&path));
}

#[test]
fn exrheader_reads_our_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.exr");
    write_exr(&path, &test_frame(16, 9), &meta()).unwrap();
    match Command::new("exrheader").arg(&path).output() {
        Ok(out) => {
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(out.status.success(), "exrheader failed: {text}");
            for ch in [
                "R, 16-bit floating-point",
                "A, 16-bit floating-point",
                "Z, 32-bit floating-point",
            ] {
                assert!(text.contains(ch), "{text}");
            }
            for attr in [
                "worldToCamera",
                "framesPerSecond",
                "timeCode",
                "renderTimeMs",
                "user data 0x2a",
            ] {
                assert!(text.contains(attr), "{text}");
            }
        }
        Err(_) => println!("skipped: exrheader (Debian package openexr) is not on PATH"),
    }
}

fn same_bytes(a: &[u8], b: &[u8], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    if let Some(i) = a.iter().zip(b).position(|(x, y)| x != y) {
        panic!("{what}: files differ first at byte {i} of {}", a.len());
    }
}

fn render(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let status = Command::new(env!("CARGO_BIN_EXE_cloudslice"))
        .args([
            "frame",
            "--set",
            "image.width=96",
            "--set",
            "image.height=64",
        ])
        .args(["--set", "cloud.levels=4", "-o"])
        .arg(&out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    out
}

#[test]
fn same_config_gives_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let a = render(dir.path(), "a.exr", &[]);
    let b = render(dir.path(), "b.exr", &[]);
    same_bytes(
        &without_render_time(&a),
        &without_render_time(&b),
        "two runs",
    );
    let one = render(dir.path(), "t1.exr", &["--threads", "1"]);
    let two = render(dir.path(), "t2.exr", &["--threads", "2"]);
    same_bytes(
        &without_render_time(&one),
        &without_render_time(&two),
        "1 vs 2 threads",
    );
    same_bytes(
        &without_render_time(&a),
        &without_render_time(&one),
        "all vs 1 thread",
    );
    let c = render(
        dir.path(),
        "c.exr",
        &["--algorithm", "classic", "--threads", "2"],
    );
    assert!(is_complete_exr(&c));
    let p1 = render(dir.path(), "p1.png", &["--threads", "1"]);
    let p2 = render(dir.path(), "p2.png", &["--threads", "2"]);
    same_bytes(
        &std::fs::read(p1).unwrap(),
        &std::fs::read(p2).unwrap(),
        "PNG 1 vs 2 threads",
    );
}

#[test]
fn failed_write_keeps_the_good_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.exr");
    write_exr(&path, &test_frame(16, 9), &meta()).unwrap();
    let good = std::fs::read(&path).unwrap();
    // An encoder error (a zero-size image) after the temporary file exists.
    let err = write_exr(&path, &FrameBuffer::new(0, 0), &meta()).unwrap_err();
    assert!(matches!(err, OutputError::Exr { .. }), "{err:?}");
    assert_eq!(std::fs::read(&path).unwrap(), good);
    // No temporary files left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    // A path through a regular file (ENOTDIR).
    let err = write_exr(&path.join("sub.exr"), &test_frame(4, 4), &meta()).unwrap_err();
    assert!(matches!(err, OutputError::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("sub.exr"));
    assert_eq!(std::fs::read(&path).unwrap(), good);
    // A symlink to /dev/full at the final name is replaced, never written
    // through (the device is left alone).
    let link = dir.path().join("full.exr");
    std::os::unix::fs::symlink("/dev/full", &link).unwrap();
    write_exr(&link, &test_frame(4, 4), &meta()).unwrap();
    assert!(std::fs::symlink_metadata(&link).unwrap().is_file());
    assert!(is_complete_exr(&link));
}

#[test]
fn disk_full_keeps_the_good_file() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
        .arg(&mnt)
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !mounted {
        println!("skipped: cannot mount a small tmpfs here");
        return;
    }
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    let path = mnt.join("f.exr");
    write_exr(&path, &test_frame(8, 8), &meta()).unwrap();
    let good = std::fs::read(&path).unwrap();
    // Noise does not compress: far more than 64 KiB.
    let mut big = FrameBuffer::new(256, 256);
    let mut x: u32 = 1;
    for p in big.rgba_mut().iter_mut() {
        for c in p.iter_mut() {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            *c = (x % 10_000) as f32 / 10_000.0;
        }
    }
    let err = write_exr(&path, &big, &meta()).unwrap_err();
    println!("disk full: {err}");
    assert_eq!(std::fs::read(&path).unwrap(), good);
    assert!(is_complete_exr(&path));
}

#[test]
fn resume_check_rejects_incomplete_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.exr");
    write_exr(&path, &test_frame(64, 40), &meta()).unwrap();
    assert!(is_complete_exr(&path));
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.exr");
    for len in [bytes.len() - 1, bytes.len() / 2, 40, 1] {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        assert!(!is_complete_exr(&cut), "truncated to {len} bytes");
    }
    let empty = dir.path().join("empty.exr");
    std::fs::write(&empty, b"").unwrap();
    assert!(!is_complete_exr(&empty));
    assert!(!is_complete_exr(&dir.path().join("missing.exr")));
    assert!(!is_complete_exr(dir.path()));
    // A crashed write: the offset table (after the header's closing null
    // byte) zeroed. Header end = first "\0\0" after the last attribute is
    // hard to find generically, so zero the 8-byte offsets where the
    // table starts: just before the first chunk, which starts with y = 0.
    let mut crashed = bytes.clone();
    let table = header_end(&bytes);
    crashed[table..table + 8 * 3].fill(0);
    let crashed_path = dir.path().join("crashed.exr");
    std::fs::write(&crashed_path, &crashed).unwrap();
    assert!(!is_complete_exr(&crashed_path));
}

/// Byte offset just past the header of a single-part EXR: magic (4) and
/// version (4), then attributes (name\0 type\0 size:i32 value) up to a
/// null byte.
fn header_end(bytes: &[u8]) -> usize {
    let mut at = 8;
    loop {
        if bytes[at] == 0 {
            return at + 1;
        }
        let name_end = at + bytes[at..].iter().position(|&b| b == 0).unwrap();
        let type_end = name_end + 1 + bytes[name_end + 1..].iter().position(|&b| b == 0).unwrap();
        let size = i32::from_le_bytes(bytes[type_end + 1..type_end + 5].try_into().unwrap());
        at = type_end + 5 + size as usize;
    }
}
