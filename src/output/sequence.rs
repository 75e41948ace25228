//! Names and folder of a frame sequence: `DIR/NAME.%0Pd.EXT` with the
//! configured start number and padding, and the check that the folder can
//! be written, made before frame 1.

use crate::config::Config;
use std::path::{Path, PathBuf};

/// Where a run's files go.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceNames {
    /// Output folder (`output.dir`, default `out/NAME`).
    pub dir: PathBuf,
    /// Base name (`output.name`, default the config file's stem).
    pub name: String,
    /// Digits of the frame number.
    pub padding: usize,
}

impl SequenceNames {
    /// The names of `config`, whose file stem is `stem`.
    pub fn new(config: &Config, stem: &str) -> Self {
        let name = config
            .output
            .name
            .clone()
            .unwrap_or_else(|| stem.to_string());
        let dir = match &config.output.dir {
            Some(d) => PathBuf::from(d),
            None => Path::new("out").join(&name),
        };
        SequenceNames {
            dir,
            name,
            padding: config.output.padding as usize,
        }
    }

    /// `DIR/NAME.0042.EXT` for frame 42 with padding 4.
    pub fn frame_path(&self, frame: u64, ext: &str) -> PathBuf {
        self.dir.join(format!(
            "{}.{:0width$}.{ext}",
            self.name,
            frame,
            width = self.padding
        ))
    }

    /// A file directly in the folder.
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Whether `file`, a name in the folder, is a temporary file of this
    /// sequence that an interrupted run left: a frame's
    /// `.NAME.NNNN.EXT.XXXXXX` (EXT `exr` or `png`; XXXXXX the six letters
    /// and digits `atomic-write-file` adds, the file linked under that name
    /// just before its rename when a kill fell between the two), or the
    /// video's `.VIDEO.partial.EXT` (`video_partial`,
    /// [`crate::output::video::partial_name`], whose encoding the kill
    /// cut short). `--resume` removes them.
    pub fn is_stale_temporary(&self, file: &str, video_partial: Option<&str>) -> bool {
        if video_partial == Some(file) {
            return true;
        }
        let Some(rest) = file
            .strip_prefix('.')
            .and_then(|f| f.strip_prefix(self.name.as_str()))
            .and_then(|f| f.strip_prefix('.'))
        else {
            return false;
        };
        // NNNN.EXT.XXXXXX
        let mut parts = rest.split('.');
        let (Some(number), Some(ext), Some(suffix), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return false;
        };
        number.len() >= self.padding.max(1)
            && number.bytes().all(|b| b.is_ascii_digit())
            && (ext == "exr" || ext == "png")
            && suffix.len() == 6
            && suffix.bytes().all(|b| b.is_ascii_alphanumeric())
    }

    /// Creates the folder if needed and proves it writable by creating and
    /// removing a probe file (permission bits alone say nothing for root;
    /// a read-only mount or a path through a regular file fail here).
    pub fn prepare(&self) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        let probe = self
            .dir
            .join(format!(".cloudslice-probe-{}", std::process::id()));
        std::fs::write(&probe, b"probe")?;
        std::fs::remove_file(&probe)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The temporary names of this sequence's frames and video, and
    /// nothing else: not a frame itself, not another sequence's, not a
    /// name with another suffix.
    #[test]
    fn stale_temporaries_are_told_apart() {
        let n = SequenceNames::new(&Config::default(), "flight");
        let video = Some(".flight.partial.mp4");
        for stale in [
            ".flight.0007.exr.a1B2c3",
            ".flight.0123.png.ZZZZZZ",
            ".flight.12345.exr.000000",
            ".flight.partial.mp4",
        ] {
            assert!(n.is_stale_temporary(stale, video), "{stale}");
        }
        for kept in [
            "flight.0007.exr",
            ".flight.0007.exr",
            "flight.0007.exr.a1B2c3",
            ".other.0007.exr.a1B2c3",
            ".flight.007.exr.a1B2c3",
            ".flight.0007.tif.a1B2c3",
            ".flight.0007.exr.a1B2c",
            ".flight.0007.exr.a1B2c3.x",
            ".flight.0007.exr.a1-2c3",
            ".flight.partial.mkv",
            "timing.csv",
            ".cloudslice-probe-1",
        ] {
            assert!(!n.is_stale_temporary(kept, video), "{kept}");
        }
        assert!(!n.is_stale_temporary(".flight.partial.mp4", None));
    }

    #[test]
    fn default_names() {
        let c = Config::default();
        let n = SequenceNames::new(&c, "flight");
        assert_eq!(n.dir, Path::new("out/flight"));
        assert_eq!(
            n.frame_path(7, "exr"),
            Path::new("out/flight/flight.0007.exr")
        );
    }

    #[test]
    fn unwritable_folder_fails_early() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("file");
        std::fs::write(&file, b"x").unwrap();
        let n = SequenceNames {
            dir: file.join("sub"),
            name: "x".into(),
            padding: 4,
        };
        assert!(n.prepare().is_err());
    }
}
