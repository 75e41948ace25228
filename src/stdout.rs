//! The commands' report on standard output (the bench's tables, the
//! render's summary, the scene's JSON), written so that a reader who
//! stops early costs the command nothing it writes elsewhere.

use std::io::Write;

/// A write to standard output failed: the first failure of a
/// [`ReportLines`].
#[derive(Debug, thiserror::Error)]
#[error("cannot write to standard output")]
pub struct StdoutError(#[source] pub std::io::Error);

/// Standard output for a command's report (the bench's tables, the
/// render's summary, the scene's JSON), line by line. A failed write does
/// not stop the command: what it writes to files (the frames, the bench's
/// JSON) matters more than its report, and the reader of a pipe may stop
/// early (`cloudslice bench | head -1`; Rust ignores SIGPIPE, so the
/// write fails with `BrokenPipe`, where `println!` would panic). The
/// first failure is kept, later lines are dropped, and [`Self::finish`]
/// gives it back, for [`crate::cli::exit_code`] to exit quietly on a broken pipe and
/// report anything else.
pub struct ReportLines {
    out: std::io::Stdout,
    failed: Option<std::io::Error>,
}

impl Default for ReportLines {
    fn default() -> Self {
        ReportLines {
            out: std::io::stdout(),
            failed: None,
        }
    }
}

impl ReportLines {
    /// Writes `text` and a newline, unless a write has failed already.
    pub fn line(&mut self, text: impl std::fmt::Display) {
        self.text(format_args!("{text}\n"));
    }

    /// Writes `text` as it is (no newline added), unless a write has
    /// failed already.
    pub fn text(&mut self, text: impl std::fmt::Display) {
        if self.failed.is_none() {
            if let Err(e) = write!(self.out.lock(), "{text}") {
                self.failed = Some(e);
            }
        }
    }

    /// Flushes, and gives back the first failed write, if any.
    pub fn finish(mut self) -> Result<(), StdoutError> {
        if self.failed.is_none() {
            if let Err(e) = self.out.flush() {
                self.failed = Some(e);
            }
        }
        self.failed.map_or(Ok(()), |e| Err(StdoutError(e)))
    }
}
