//! The sRGB preview (SPEC section 7): the frame composited over the sky
//! colour, encoded with the sRGB transfer function, 8 bits per channel.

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

/// Writes the frame composited over `sky` (linear RGB) as an 8-bit sRGB
/// PNG, atomically (see [`super`]).
pub fn write_png(path: &Path, fb: &FrameBuffer, sky: [f64; 3]) -> Result<(), OutputError> {
    check_frame(path, fb)?;
    let bytes = srgb_bytes(fb, sky);
    let mut encoded = Vec::new();
    image::codecs::png::PngEncoder::new(&mut encoded)
        .write_image(&bytes, fb.width, fb.height, image::ExtendedColorType::Rgb8)
        .map_err(|source| OutputError::Png {
            path: path.to_path_buf(),
            source,
        })?;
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
        write_png(&path, &fb, [0.0, 0.0, 1.0]).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (3, 2));
        assert_eq!(img.get_pixel(0, 0).0, [188, 188, 188]);
        assert_eq!(img.get_pixel(1, 0).0, [0, 0, 255]);
    }
}
