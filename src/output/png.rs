//! The sRGB preview (SPEC section 7): the frame composited over the sky
//! colour, encoded with the sRGB transfer function, 8 bits per channel.

use super::exr::{frames_digest_of_comments, FrameFile, DIGEST_LABEL};
use super::{check_frame, write_atomically, OutputError};
use crate::composite::FrameBuffer;
use std::io::Write;
use std::path::Path;

/// The sRGB encoding of a scene-linear value (IEC 61966-2-1, piecewise:
/// `12.92·x` up to 0.0031308, else `1.055·x^(1/2.4) − 0.055`), clamped to
/// [0, 1] and rounded to 8 bits. NaN encodes as 0.
pub fn srgb_encode(linear: f32) -> u8 {
    let x = if linear.is_nan() {
        0.0
    } else {
        linear.clamp(0.0, 1.0)
    };
    let v = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// The frame over the sky as 8-bit sRGB, row-major RGB bytes.
pub fn srgb_bytes(fb: &FrameBuffer, sky: [f64; 3]) -> Vec<u8> {
    fb.over_sky(sky)
        .iter()
        .flat_map(|p| p.map(srgb_encode))
        .collect()
}

/// The `tEXt` keyword of the chunk holding the frames digest.
pub const TEXT_KEYWORD: &str = "cloudslice";

/// Bytes of the PNG signature and of the `IHDR` chunk, which comes first.
const SIGNATURE_AND_HEADER: usize = 8 + 4 + 4 + 13 + 4;

/// Writes the frame composited over `sky` (linear RGB) as an 8-bit sRGB
/// PNG, atomically (see [`super`]), with `digest` (the config's
/// [`crate::config::Config::frames_digest`]) in a `tEXt` chunk after the
/// header (read back by [`check_png`]).
pub fn write_png(
    path: &Path,
    fb: &FrameBuffer,
    sky: [f64; 3],
    digest: u64,
) -> Result<(), OutputError> {
    check_frame(path, fb)?;
    let bytes = srgb_bytes(fb, sky);
    let mut encoded = Vec::new();
    image::codecs::png::PngEncoder::new(&mut encoded)
        .write_image(&bytes, fb.width, fb.height, image::ExtendedColorType::Rgb8)
        .map_err(|source| OutputError::Png {
            path: path.to_path_buf(),
            source,
        })?;
    // The image crate's encoder writes no text; PNG allows a `tEXt` chunk
    // anywhere between `IHDR` and `IEND`.
    let text = format!("{TEXT_KEYWORD}\0{DIGEST_LABEL}{digest:016x}");
    let chunk = png_chunk(b"tEXt", text.as_bytes());
    encoded.splice(SIGNATURE_AND_HEADER..SIGNATURE_AND_HEADER, chunk);
    write_atomically(
        path,
        |mut file| file.write_all(&encoded),
        |source| OutputError::Io {
            path: path.to_path_buf(),
            source,
        },
    )
}

use image::ImageEncoder as _;

/// The CRC-32 a PNG chunk ends with: over its type and data.
fn chunk_crc(kind: &[u8], data: &[u8]) -> [u8; 4] {
    let mut crc = crc32fast::Hasher::new();
    crc.update(kind);
    crc.update(data);
    crc.finalize().to_be_bytes()
}

/// One PNG chunk: length, type, data and [`chunk_crc`].
fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let len = u32::try_from(data.len()).expect("a short chunk");
    [&len.to_be_bytes()[..], kind, data, &chunk_crc(kind, data)].concat()
}

/// Whether `path` is a complete PNG, and if so the frames digest of its
/// `tEXt` chunk ([`write_png`]). Complete: the signature, then chunks
/// whose lengths fit the file and whose CRCs match, up to `IEND` at the
/// very end (a truncated or damaged file is incomplete).
pub fn check_png(path: &Path) -> FrameFile {
    let Ok(bytes) = std::fs::read(path) else {
        return FrameFile::Incomplete;
    };
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
    if !bytes.starts_with(&SIGNATURE) {
        return FrameFile::Incomplete;
    }
    let (mut at, mut digest) = (SIGNATURE.len(), None);
    while let Some(head) = bytes.get(at..at + 8) {
        let len = u32::from_be_bytes(head[..4].try_into().unwrap()) as usize;
        let kind = &head[4..8];
        let Some(data) = bytes.get(at + 8..at + 8 + len) else {
            return FrameFile::Incomplete;
        };
        let Some(crc) = bytes.get(at + 8 + len..at + 12 + len) else {
            return FrameFile::Incomplete;
        };
        if chunk_crc(kind, data) != crc {
            return FrameFile::Incomplete;
        }
        at += 12 + len;
        match kind {
            b"IEND" if at == bytes.len() => return FrameFile::Complete(digest),
            b"IEND" => return FrameFile::Incomplete,
            b"tEXt" => {
                let mut parts = data.splitn(2, |&b| b == 0);
                if parts.next() == Some(TEXT_KEYWORD.as_bytes()) {
                    let text = String::from_utf8_lossy(parts.next().unwrap_or_default());
                    digest = frames_digest_of_comments(&text);
                }
            }
            _ => {}
        }
    }
    FrameFile::Incomplete
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_transfer_function() {
        assert_eq!(srgb_encode(0.0), 0);
        assert_eq!(srgb_encode(1.0), 255);
        assert_eq!(srgb_encode(2.0), 255);
        assert_eq!(srgb_encode(-1.0), 0);
        assert_eq!(srgb_encode(f32::NAN), 0);
        // Linear 0.18 (mid grey) is sRGB 0.4613 -> 118.
        assert_eq!(srgb_encode(0.18), 118);
        // The linear segment: 0.002 * 12.92 * 255 = 6.59 -> 7.
        assert_eq!(srgb_encode(0.002), 7);
        // Monotonic.
        let mut last = 0;
        for i in 0..=1000 {
            let v = srgb_encode(i as f32 / 1000.0);
            assert!(v >= last);
            last = v;
        }
    }

    #[test]
    fn png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut fb = FrameBuffer::new(3, 2);
        fb.rgba_mut()[0] = [0.5, 0.5, 0.5, 1.0];
        let path = dir.path().join("a.png");
        write_png(&path, &fb, [0.0, 0.0, 1.0], 0x0123_4567_89ab_cdef).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (3, 2));
        assert_eq!(img.get_pixel(0, 0).0, [188, 188, 188]);
        assert_eq!(img.get_pixel(1, 0).0, [0, 0, 255]);
        assert_eq!(
            check_png(&path),
            FrameFile::Complete(Some(0x0123_4567_89ab_cdef))
        );
    }

    /// A PNG cut short anywhere, or with any byte changed, is incomplete;
    /// one without the digest chunk is complete without a digest.
    #[test]
    fn damaged_pngs_are_incomplete() {
        let dir = tempfile::tempdir().unwrap();
        let mut fb = FrameBuffer::new(5, 4);
        fb.rgba_mut()[3] = [0.2, 0.1, 0.5, 0.7];
        let path = dir.path().join("a.png");
        write_png(&path, &fb, [0.1, 0.2, 0.3], 7).unwrap();
        let good = std::fs::read(&path).unwrap();
        let damaged = dir.path().join("b.png");
        for cut in 0..good.len() {
            std::fs::write(&damaged, &good[..cut]).unwrap();
            assert_eq!(check_png(&damaged), FrameFile::Incomplete, "cut at {cut}");
        }
        for at in 0..good.len() {
            let mut bad = good.clone();
            bad[at] ^= 0x10;
            std::fs::write(&damaged, &bad).unwrap();
            assert_eq!(check_png(&damaged), FrameFile::Incomplete, "byte {at}");
        }
        let mut long = good.clone();
        long.push(0);
        std::fs::write(&damaged, &long).unwrap();
        assert_eq!(
            check_png(&damaged),
            FrameFile::Incomplete,
            "a byte after IEND"
        );
        let mut plain = Vec::new();
        image::codecs::png::PngEncoder::new(&mut plain)
            .write_image(&[9; 12], 2, 2, image::ExtendedColorType::Rgb8)
            .unwrap();
        std::fs::write(&damaged, &plain).unwrap();
        assert_eq!(check_png(&damaged), FrameFile::Complete(None));
    }
}
