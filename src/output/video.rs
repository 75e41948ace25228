//! The video output (SPEC section 7): frames composited over the sky,
//! sRGB-encoded, piped as raw `rgb24` to ffmpeg through ffmpeg-sidecar and
//! encoded as `yuv420p` with bt709 colour tags (H.264 by default).
//!
//! Traps designed around (see `PITFALLS.md`):
//! - ffmpeg comes from `--ffmpeg PATH` or the `PATH` ([`find_ffmpeg`]),
//!   started with `FfmpegCommand::new_with_path` (never a binary beside our
//!   own executable, never a download).
//! - It encodes to a hidden temporary name in the same folder
//!   (`.NAME.partial.EXT`, overwritten with `-y`: the policy is explicit) and
//!   the file is renamed over the final name only after ffmpeg exits 0, so
//!   a killed ffmpeg never leaves an unplayable file under the final name
//!   nor destroys the previous good video.
//! - It runs in its own process group, so a Ctrl-C at the terminal reaches
//!   us and not ffmpeg; on shutdown we close its stdin and it writes the
//!   trailer and exits 0.
//! - Its stderr is drained on its own thread (else a chatty ffmpeg blocks
//!   the pipeline); the last lines are kept for error messages.
//! - The child is always waited for, on success, error and drop.
//! - When ffmpeg dies, our write fails with `BrokenPipe`; the error we report
//!   is ffmpeg's exit status and its stderr tail.

use crate::composite::FrameBuffer;
use crate::output::png::srgb_bytes;
use ffmpeg_sidecar::child::FfmpegChild;
use ffmpeg_sidecar::command::FfmpegCommand;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, ExitStatus};
use std::thread::JoinHandle;

/// Lines of ffmpeg's stderr kept for error messages.
const STDERR_TAIL_LINES: usize = 12;

/// What the video output needs to know.
#[derive(Clone, Debug)]
pub struct VideoOptions {
    /// The ffmpeg binary (see [`find_ffmpeg`]).
    pub ffmpeg: PathBuf,
    /// Final file name; the container follows its extension.
    pub path: PathBuf,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames per second.
    pub fps: f64,
    /// ffmpeg video codec (`libx264`).
    pub codec: String,
    /// Constant rate factor.
    pub crf: u32,
    /// Sky behind the cloud, linear RGB.
    pub sky: [f64; 3],
}

/// Why the video could not be written.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// No ffmpeg binary.
    #[error("ffmpeg not found ({where_}); install it with `apt-get install ffmpeg` or pass --ffmpeg PATH; the video `{}` is not written, the other outputs are", video.display())]
    Missing {
        /// Where we looked.
        where_: String,
        /// The video that will not be written.
        video: PathBuf,
    },
    /// ffmpeg could not be started.
    #[error("cannot start ffmpeg `{}`", ffmpeg.display())]
    Spawn {
        /// The binary.
        ffmpeg: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// ffmpeg exited with an error (during or at the end of the run).
    #[error("ffmpeg {status} after {frames} frames; the video `{}` is not written. ffmpeg said:\n{tail}", video.display())]
    Failed {
        /// Its exit status.
        status: String,
        /// Frames sent before it failed.
        frames: u64,
        /// The final name that was not written.
        video: PathBuf,
        /// The last lines of its stderr.
        tail: String,
    },
    /// Renaming the finished temporary file failed.
    #[error("cannot rename `{}` to `{}`", from.display(), to.display())]
    Rename {
        /// The temporary file.
        from: PathBuf,
        /// The final name.
        to: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// Finds ffmpeg: `explicit` (from `--ffmpeg`) if given, else the first
/// `ffmpeg` on `PATH`. The error names where it looked.
pub fn find_ffmpeg(explicit: Option<&Path>, video: &Path) -> Result<PathBuf, VideoError> {
    let missing = |where_: String| VideoError::Missing {
        where_,
        video: video.to_path_buf(),
    };
    if let Some(p) = explicit {
        return if p.is_file() {
            Ok(p.to_path_buf())
        } else {
            Err(missing(format!(
                "--ffmpeg `{}` does not exist",
                p.display()
            )))
        };
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    for dir in std::env::split_paths(&path) {
        let candidate = dir.join("ffmpeg");
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    Err(missing("no `ffmpeg` on PATH".into()))
}

/// The muxer of a file name's extension.
pub fn container_of(path: &Path) -> Option<&'static str> {
    match path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .as_deref()
    {
        Some("mp4") => Some("mp4"),
        Some("mov") => Some("mov"),
        Some("mkv") => Some("matroska"),
        _ => None,
    }
}

/// The temporary name beside `path` that ffmpeg encodes to.
pub fn partial_name(path: &Path) -> PathBuf {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial.{ext}"))
}

/// A running ffmpeg encoding one video.
pub struct VideoWriter {
    child: Option<FfmpegChild>,
    stdin: Option<ChildStdin>,
    stderr: Option<JoinHandle<VecDeque<String>>>,
    tmp: PathBuf,
    options: VideoOptions,
    frames: u64,
    last: Option<Vec<u8>>,
    /// Frames dropped before any image existed: the first image is sent
    /// that many extra times, so the video keeps one frame per slot.
    held: u64,
}

impl VideoWriter {
    /// Starts ffmpeg (see the module documentation for the arguments).
    pub fn start(options: VideoOptions) -> Result<Self, VideoError> {
        let container = container_of(&options.path).unwrap_or("mp4");
        let tmp = partial_name(&options.path);
        let mut cmd = FfmpegCommand::new_with_path(&options.ffmpeg);
        // yuv420p needs even sizes: pad odd ones by a row/column of edge.
        let pad = if options.width % 2 == 1 || options.height % 2 == 1 {
            "pad=ceil(iw/2)*2:ceil(ih/2)*2,"
        } else {
            ""
        };
        cmd.arg("-y")
            .hide_banner()
            .args(["-nostats", "-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{}x{}", options.width, options.height)])
            .args(["-r", &format!("{}", options.fps)])
            .args(["-i", "-", "-an"])
            // RGB → Y'CbCr with the bt709 matrix and TV range, matching the tags.
            .args([
                "-vf",
                &format!("{pad}scale=out_color_matrix=bt709:out_range=tv,format=yuv420p"),
            ])
            .args(["-c:v", &options.codec, "-crf", &options.crf.to_string()])
            .args(["-pix_fmt", "yuv420p"])
            .args(["-color_primaries", "bt709", "-color_trc", "bt709"])
            .args(["-colorspace", "bt709", "-color_range", "tv"]);
        if container != "matroska" {
            cmd.args(["-movflags", "+faststart"]);
        }
        cmd.args(["-f", container]).arg(&tmp);
        {
            use std::os::unix::process::CommandExt as _;
            // Own process group: the terminal's Ctrl-C must not reach ffmpeg.
            cmd.as_inner_mut().process_group(0);
        }
        let mut child = cmd.spawn().map_err(|source| {
            if source.kind() == std::io::ErrorKind::NotFound {
                VideoError::Missing {
                    where_: format!("`{}` cannot be run", options.ffmpeg.display()),
                    video: options.path.clone(),
                }
            } else {
                VideoError::Spawn {
                    ffmpeg: options.ffmpeg.clone(),
                    source,
                }
            }
        })?;
        let stdin = child.take_stdin();
        let stderr = child.take_stderr().and_then(|err| {
            std::thread::Builder::new()
                .name("ffmpeg-stderr".into())
                .spawn(move || {
                    let mut tail = VecDeque::with_capacity(STDERR_TAIL_LINES + 1);
                    for line in BufReader::new(err).split(b'\n') {
                        let Ok(line) = line else { break };
                        let line = String::from_utf8_lossy(&line).trim_end().to_string();
                        if line.is_empty() {
                            continue;
                        }
                        tail.push_back(line);
                        if tail.len() > STDERR_TAIL_LINES {
                            tail.pop_front();
                        }
                    }
                    tail
                })
                .ok()
        });
        Ok(VideoWriter {
            child: Some(child),
            stdin,
            stderr,
            tmp,
            options,
            frames: 0,
            last: None,
            held: 0,
        })
    }

    /// The final file name.
    pub fn path(&self) -> &Path {
        &self.options.path
    }

    /// Frames sent so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Sends one frame (over the sky, sRGB). On a write error, waits for
    /// ffmpeg and reports its exit status and stderr tail.
    pub fn write_frame(&mut self, fb: &FrameBuffer) -> Result<(), VideoError> {
        let bytes = srgb_bytes(fb, self.options.sky);
        // Slots dropped before the first image show the first image.
        for _ in 0..std::mem::take(&mut self.held) {
            self.send(&bytes)?;
        }
        self.send(&bytes)?;
        self.last = Some(bytes);
        Ok(())
    }

    /// Sends the previous frame again (a frame dropped in real-time mode:
    /// the display would keep showing the last image). Before the first
    /// frame, the slot is held and filled with the first image when it
    /// comes (a run whose every frame is dropped has no video frames).
    pub fn repeat_last(&mut self) -> Result<(), VideoError> {
        match self.last.take() {
            Some(bytes) => {
                let r = self.send(&bytes);
                self.last = Some(bytes);
                r
            }
            None => {
                self.held += 1;
                Ok(())
            }
        }
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), VideoError> {
        let result = match self.stdin.as_mut() {
            Some(stdin) => stdin.write_all(bytes),
            None => Err(std::io::ErrorKind::BrokenPipe.into()),
        };
        match result {
            Ok(()) => {
                self.frames += 1;
                Ok(())
            }
            // The broken pipe is a symptom; ffmpeg's status is the cause.
            Err(_) => Err(self.fail()),
        }
    }

    /// Waits for ffmpeg and returns its status and stderr tail.
    fn wait(&mut self) -> (Option<ExitStatus>, String) {
        self.stdin = None;
        let status = self.child.as_mut().and_then(|c| c.wait().ok());
        self.child = None;
        let tail = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .map(|t| t.into_iter().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default();
        (status, tail)
    }

    fn fail(&mut self) -> VideoError {
        let (status, tail) = self.wait();
        let _ = std::fs::remove_file(&self.tmp);
        VideoError::Failed {
            status: match status {
                Some(s) => describe(s),
                None => "could not be waited for".into(),
            },
            frames: self.frames,
            video: self.options.path.clone(),
            tail: if tail.is_empty() {
                "(nothing)".into()
            } else {
                tail
            },
        }
    }

    /// Closes ffmpeg's stdin (it writes the trailer), waits for it and, if
    /// it exited 0, renames the temporary file to the final name. Returns
    /// the frames written.
    pub fn finish(mut self) -> Result<u64, VideoError> {
        let (status, tail) = self.wait();
        match status {
            Some(s) if s.success() => {
                std::fs::rename(&self.tmp, &self.options.path).map_err(|source| {
                    VideoError::Rename {
                        from: self.tmp.clone(),
                        to: self.options.path.clone(),
                        source,
                    }
                })?;
                Ok(self.frames)
            }
            other => {
                let _ = std::fs::remove_file(&self.tmp);
                Err(VideoError::Failed {
                    status: other.map_or_else(|| "could not be waited for".into(), describe),
                    frames: self.frames,
                    video: self.options.path.clone(),
                    tail,
                })
            }
        }
    }
}

impl Drop for VideoWriter {
    /// Never leaves ffmpeg unreaped: close stdin and wait (it exits at the
    /// end of its input). Without [`VideoWriter::finish`] the temporary file
    /// stays where it is and the final name is untouched.
    fn drop(&mut self) {
        if self.child.is_some() {
            let _ = self.wait();
        }
    }
}

fn describe(s: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt as _;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(sig)) => format!("was killed by signal {sig}"),
        _ => format!("ended ({s})"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Slots dropped before the first image are filled with it, so the
    /// video keeps one frame per slot (a stand-in ffmpeg stores stdin in
    /// its last argument, the temporary file).
    #[test]
    fn drops_before_the_first_frame_are_held() {
        use std::os::unix::fs::PermissionsExt as _;
        let d = tempfile::tempdir().unwrap();
        let fake = d.path().join("ffmpeg");
        std::fs::write(&fake, "#!/bin/sh\nfor last; do :; done\ncat > \"$last\"\n").unwrap();
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
        let (w, h) = (4u32, 2u32);
        let mut v = VideoWriter::start(VideoOptions {
            ffmpeg: fake,
            path: d.path().join("v.mkv"),
            width: w,
            height: h,
            fps: 30.0,
            codec: "libx264".into(),
            crf: 18,
            sky: [0.2, 0.4, 0.7],
        })
        .unwrap();
        let fb = FrameBuffer::new(w, h);
        v.repeat_last().unwrap();
        v.repeat_last().unwrap();
        v.write_frame(&fb).unwrap();
        v.repeat_last().unwrap();
        assert_eq!(v.finish().unwrap(), 4);
        let bytes = std::fs::metadata(d.path().join("v.mkv")).unwrap().len();
        assert_eq!(bytes, 4 * (w * h * 3) as u64);
    }

    #[test]
    fn names() {
        assert_eq!(container_of(Path::new("a/b.MKV")), Some("matroska"));
        assert_eq!(container_of(Path::new("a/b.mov")), Some("mov"));
        assert_eq!(container_of(Path::new("a/b.avi")), None);
        assert_eq!(
            partial_name(Path::new("out/x/v.mp4")),
            Path::new("out/x/.v.partial.mp4")
        );
    }

    #[test]
    fn missing_ffmpeg_names_apt() {
        let e =
            find_ffmpeg(Some(Path::new("/nonexistent/ffmpeg")), Path::new("v.mp4")).unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("apt-get install ffmpeg") && s.contains("/nonexistent/ffmpeg"),
            "{s}"
        );
        assert!(!s.contains('\n'));
    }
}
