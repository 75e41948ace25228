//! Frame outputs (SPEC section 7): the EXR frame with its metadata
//! ([`exr`]) and the sRGB PNG preview over the sky ([`png`]). Both write
//! atomically: a temporary file in the same folder, synced, renamed over the
//! final name, so a failed or interrupted write never leaves a broken file
//! under the final name nor destroys a good one that was there.

pub mod exr;
pub mod png;
pub mod sequence;
pub mod video;

pub use self::exr::{check_exr, is_complete_exr, write_exr, FrameFile, FrameMeta};
pub use self::png::{check_png, srgb_encode, write_png};

use std::path::{Path, PathBuf};

/// Why a frame could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// Creating, writing, syncing or renaming the file failed.
    #[error("cannot write `{}`", path.display())]
    Io {
        /// The final file name.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The EXR encoder failed.
    #[error("cannot write EXR `{}`", path.display())]
    Exr {
        /// The final file name.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: ::exr::error::Error,
    },
    /// The frame's buffers do not match its size (a bug upstream).
    #[error("cannot write `{}`: frame buffer of {width}x{height} has {rgba} colour and {depth} depth pixels", path.display())]
    BadFrame {
        /// The final file name.
        path: PathBuf,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Length of `rgba`.
        rgba: usize,
        /// Length of `depth`.
        depth: usize,
    },
    /// The PNG encoder failed.
    #[error("cannot write PNG `{}`", path.display())]
    Png {
        /// The final file name.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

/// Checks that the buffers of `fb` hold width × height pixels.
pub(crate) fn check_frame(
    path: &Path,
    fb: &crate::composite::FrameBuffer,
) -> Result<(), OutputError> {
    let n = fb.width as usize * fb.height as usize;
    if fb.rgba().len() != n || fb.depth().len() != n {
        return Err(OutputError::BadFrame {
            path: path.to_path_buf(),
            width: fb.width,
            height: fb.height,
            rgba: fb.rgba().len(),
            depth: fb.depth().len(),
        });
    }
    Ok(())
}

/// Writes a file atomically: `write` fills a temporary file beside `path`,
/// which is then synced and renamed over `path` (and the folder synced);
/// on any error the temporary file is removed and `path` is untouched.
pub(crate) fn write_atomically<E>(
    path: &Path,
    write: impl FnOnce(&atomic_write_file::AtomicWriteFile) -> Result<(), E>,
    wrap: impl FnOnce(E) -> OutputError,
) -> Result<(), OutputError> {
    let io = |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = atomic_write_file::AtomicWriteFile::options()
        .open(path)
        .map_err(io)?;
    match write(&file) {
        Ok(()) => file.commit().map_err(io),
        Err(e) => {
            // Dropping discards too; discard explicitly to ignore its error.
            let _ = file.discard();
            Err(wrap(e))
        }
    }
}
