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
