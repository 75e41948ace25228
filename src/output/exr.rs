//! One EXR file per frame (SPEC section 7): channels R, G, B, A as half
//! floats (premultiplied, scene-linear Rec.709) and Z as a 32-bit float
//! (distance along the ray to the first sphere, infinity where none), with
//! the standard attributes `worldToCamera`, `framesPerSecond` and
//! `timeCode`, and the custom attribute `renderTimeMs` (f32). The frame
//! number is the time code's user data (its 32 user bits hold the number,
//! so `exrheader` shows it as `user data 0x...` in hex) and is repeated,
//! with the scene time, in the standard `comments` text.
//!
//! Only one custom attribute is written on purpose: the exr crate keeps
//! custom attributes in a `HashMap` and writes them in its (random)
//! iteration order, so two or more would make the file bytes differ from
//! run to run.

use super::{check_frame, write_atomically, OutputError};
use crate::camera::CameraPose;
use crate::composite::FrameBuffer;
use crate::config::ExrCompression;
use exr::meta::attribute::{AttributeValue, Matrix4x4, Rational, Text, TimeCode};
use exr::prelude::{
    f16, AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, SmallVec,
    WritableImage as _,
};
use std::path::Path;

/// The per-frame metadata written into the EXR header.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameMeta {
    /// Frame number (as in the file name).
    pub frame: u32,
    /// Scene time of the frame, seconds.
    pub time: f64,
    /// Frames per second of the sequence.
    pub fps: f64,
    /// The camera of the frame (`worldToCamera`).
    pub pose: CameraPose,
    /// Time the renderer took for this frame, milliseconds.
    pub render_ms: f64,
    /// How the pixels are compressed (`output.exr_compression`).
    pub compression: ExrCompression,
    /// The config's [`crate::config::Config::frames_digest`], in the
    /// `comments` text (see [`frames_digest_of_comments`]).
    pub digest: u64,
}

/// What a frame file on disk is, for `--resume`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameFile {
    /// Missing, empty, truncated or otherwise unreadable.
    Incomplete,
    /// Complete, with the frames digest it carries (`None`: none, a file
    /// not written by this version of cloudslice).
    Complete(Option<u64>),
}

/// The words before the frames digest in an EXR's `comments` and a PNG's
/// `tEXt` chunk.
pub const DIGEST_LABEL: &str = "frames digest ";

/// The frames digest written in `text` (after [`DIGEST_LABEL`], 16 hex
/// digits), if any.
pub fn frames_digest_of_comments(text: &str) -> Option<u64> {
    let at = text.find(DIGEST_LABEL)? + DIGEST_LABEL.len();
    let hex = text.get(at..at + 16)?;
    u64::from_str_radix(hex, 16).ok()
}

/// The exr crate's encoding for a compression choice.
fn encoding(c: ExrCompression) -> Encoding {
    use exr::prelude::{Blocks, Compression, LineOrder};
    let scan_lines = |compression| Encoding {
        compression,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    match c {
        ExrCompression::Zip => Encoding::SMALL_LOSSLESS,
        ExrCompression::Rle => scan_lines(Compression::RLE),
        ExrCompression::Piz => Encoding::SMALL_FAST_LOSSLESS,
        ExrCompression::None => scan_lines(Compression::Uncompressed),
    }
}

/// Name of the custom attribute holding the render time in ms (f32).
pub const RENDER_TIME_ATTRIBUTE: &str = "renderTimeMs";

/// `fps` as the rational OpenEXR stores: exact for whole numbers and for
/// the NTSC rates (23.976, 29.97, 59.94 as n·1000/1001), else to 1/1000.
pub fn fps_rational(fps: f64) -> Rational {
    if !fps.is_finite() || fps <= 0.0 {
        return (0, 1);
    }
    if (fps - fps.round()).abs() < 1e-9 {
        return (fps.round().min(i32::MAX as f64) as i32, 1);
    }
    let ntsc = fps * 1001.0 / 1000.0;
    if (ntsc - ntsc.round()).abs() < 1e-6 {
        return ((ntsc.round() * 1000.0).min(i32::MAX as f64) as i32, 1001);
    }
    ((fps * 1000.0).round().min(i32::MAX as f64) as i32, 1000)
}

/// The SMPTE time code of scene time `time` at `fps`: hours (mod 24),
/// minutes, seconds, and the frame within the second. SMPTE codes at most
/// 30 frames a second, so above 30 fps the frame field counts frame pairs
/// (or larger groups), as 50/60p SMPTE practice does. The 32 user bits
/// (eight 4-bit binary groups, group k = bits 4k..4k+3) hold `frame`.
pub fn time_code(time: f64, fps: f64, frame: u32) -> TimeCode {
    let t = if time.is_finite() { time.max(0.0) } else { 0.0 };
    let whole = t.floor();
    let secs = whole as u64;
    let per_group = if fps > 30.0 { (fps / 30.0).ceil() } else { 1.0 };
    let frame_in_second = if fps.is_finite() && fps > 0.0 {
        (((t - whole) * fps + 1e-6).floor() / per_group).floor()
    } else {
        0.0
    };
    TimeCode {
        hours: ((secs / 3600) % 24) as u8,
        minutes: ((secs / 60) % 60) as u8,
        seconds: (secs % 60) as u8,
        frame: frame_in_second.clamp(0.0, 29.0) as u8,
        drop_frame: false,
        color_frame: false,
        field_phase: false,
        binary_group_flags: [false; 3],
        binary_groups: std::array::from_fn(|k| ((frame >> (4 * k)) & 0xF) as u8),
    }
}

/// `M` (SPEC section 1) as OpenEXR's `worldToCamera`: Imath's row-vector
/// convention (`p' = p·M`, translation in the last row) read row by row,
/// which is glam's column-major array of the column-vector matrix.
pub fn world_to_camera_attribute(pose: &CameraPose) -> Matrix4x4 {
    let m = pose.world_to_camera_matrix().to_cols_array();
    let mut out = [0f32; 16];
    for (o, v) in out.iter_mut().zip(m) {
        *o = v as f32;
    }
    out
}

/// The frame number stored in a time code's user bits (see [`time_code`]).
pub fn frame_from_time_code(tc: &TimeCode) -> u32 {
    tc.binary_groups
        .iter()
        .enumerate()
        .fold(0, |n, (k, g)| n | (u32::from(*g & 0xF) << (4 * k)))
}

/// Writes `fb` as a scan-line, ZIP-compressed EXR at `path`, atomically
/// (see [`super`]): a failed write leaves an existing file at `path`
/// intact. Single-threaded (`non_parallel`), as the pipeline owns the cores.
pub fn write_exr(path: &Path, fb: &FrameBuffer, meta: &FrameMeta) -> Result<(), OutputError> {
    check_frame(path, fb)?;
    let half = |c: usize| -> Vec<f16> { fb.rgba().iter().map(|p| f16::from_f32(p[c])).collect() };
    let channels = vec![
        AnyChannel::new("R", FlatSamples::F16(half(0))),
        AnyChannel::new("G", FlatSamples::F16(half(1))),
        AnyChannel::new("B", FlatSamples::F16(half(2))),
        AnyChannel::new("A", FlatSamples::F16(half(3))),
        AnyChannel::new("Z", FlatSamples::F32(fb.depth().to_vec())),
    ];
    let mut attributes = LayerAttributes {
        world_to_camera: Some(world_to_camera_attribute(&meta.pose)),
        frames_per_second: Some(fps_rational(meta.fps)),
        software_name: Some(Text::from("cloudslice")),
        comments: Some(Text::from(
            format!(
                "cloudslice frame {} at t = {} s, {DIGEST_LABEL}{:016x}",
                meta.frame, meta.time, meta.digest
            )
            .as_str(),
        )),
        ..LayerAttributes::default()
    };
    attributes.other.insert(
        Text::from(RENDER_TIME_ATTRIBUTE),
        AttributeValue::F32(meta.render_ms as f32),
    );
    let layer = Layer::new(
        (fb.width as usize, fb.height as usize),
        attributes,
        encoding(meta.compression),
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    let mut image = Image::from_layer(layer);
    image.attributes.time_code = Some(time_code(meta.time, meta.fps, meta.frame));
    write_atomically(
        path,
        |file| image.write().non_parallel().to_unbuffered(file),
        |source| OutputError::Exr {
            path: path.to_path_buf(),
            source,
        },
    )
}

/// Whether `path` is a complete, readable EXR: its header parses and every
/// chunk of the offset table can be read (no decompression). A missing,
/// empty, truncated or crashed (zeroed offset table) file is incomplete.
/// Used by `--resume` to skip frames already done.
pub fn is_complete_exr(path: &Path) -> bool {
    matches!(check_exr(path), FrameFile::Complete(_))
}

/// Whether `path` is a complete EXR ([`is_complete_exr`]), and if so the
/// frames digest its `comments` carry.
pub fn check_exr(path: &Path) -> FrameFile {
    let Ok(file) = std::fs::File::open(path) else {
        return FrameFile::Incomplete;
    };
    match file.metadata() {
        Ok(m) if m.is_file() && m.len() > 0 => {}
        _ => return FrameFile::Incomplete,
    }
    let check = || -> exr::error::Result<Option<u64>> {
        let reader = exr::block::read(std::io::BufReader::new(file), true)?;
        let digest = reader
            .meta_data()
            .headers
            .first()
            .and_then(|h| h.own_attributes.comments.as_ref())
            .and_then(|c| frames_digest_of_comments(&c.to_string()));
        let chunks = reader.all_chunks(true)?;
        let _all: Vec<_> = chunks.collect::<exr::error::Result<Vec<_>>>()?;
        Ok(digest)
    };
    match check() {
        Ok(digest) => FrameFile::Complete(digest),
        Err(_) => FrameFile::Incomplete,
    }
}
