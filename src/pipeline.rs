//! The streaming pipeline of `cloudslice render` (issue 3): a flight path
//! rendered frame by frame through staged workers into an EXR sequence, a
//! video and/or PNGs, timed against the real-time budget.
//!
//! ```text
//!  producer ──Job──▶ render ×W ──Rendered──▶ reassemble ──SinkMsg──▶ sink-exr   ─┐
//!  (frame n → t, M)   (rayon inside)          (frame order)    ├─▶ sink-png   ─┼─Event─▶ collector
//!                                                              └─▶ sink-video ─┘        (timing, progress)
//! ```
//!
//! - One typed message per stage boundary, each carrying its frame number
//!   (and its position `seq` in the run, for ordering); named threads in a
//!   `std::thread::scope`, linked by bounded crossbeam channels of capacity
//!   `pipeline.channel_capacity` (the collector's channel carries no images
//!   and is unbounded).
//! - The producer turns frame numbers into jobs: frame n has index
//!   `i = n − output.start_number`, time `t = t0 + i/fps` and the camera
//!   `FlightPath::pose_of(i)`, a pure function of n and the config.
//! - Render workers may run several frames at once (fan-out), so an ordered
//!   reassembler restores frame order before the sinks (the video needs it).
//! - One abort flag: the first error is kept (`Mutex<Option<_>>`) and
//!   reported as the cause; stages that then see a closed channel just stop.
//!   A failing video is not fatal while other outputs exist: the EXR
//!   sequence is finished (a warning says so) and the run exits non-zero
//!   with ffmpeg's status and stderr tail as the cause.
//! - Ctrl-C / SIGTERM set the interrupt flag: no new frame starts, frames
//!   already rendered are written (atomically: never a half-written file),
//!   the video is closed so ffmpeg writes its trailer, the timing report is
//!   written for what was done, and the run ends with an error (non-zero).
//!   A second signal exits at once.
//!
//! **Granularity (frame vs band).** The unit that flows is a whole frame,
//! chosen by measurement (BENCHMARKS.md, 800×600, level 8, 2 cores): the
//! fast renderer already splits each frame into bands of columns on the
//! render stage's thread and its rayon pool (with occlusion culling
//! inside a band's front-to-back
//! descent), and running this pipeline with no outputs sustains exactly
//! the renderer's own rate (16.8 fps for a mean render of 59.6 ms), so
//! there is no per-frame overhead for bands to amortise, while every sink
//! needs the whole frame (an EXR is written in one go, ffmpeg takes whole
//! frames) and bands would only be reassembled again. Two frames at once
//! on the same pool (`render_workers = 2`) measured 5.5 fps against 7.6
//! fps for one, with twice the latency, so the default is 1. File outputs
//! may use several writer threads (`file_writers`): no gain on 2 cores,
//! where the EXR encoder (~56 ms a frame on one core) already runs beside
//! the renderer.
//!
//! **Stage timing.** The fast renderer fuses classification, intersection
//! and compositing in one call (it composites during the descent so that
//! occlusion culling can skip subtrees behind opaque pixels), so they are
//! timed together as `render_ms`; each output has its own column (see
//! [`crate::timing`]).

use crate::camera::CameraPose;
use crate::composite::FrameBuffer;
use crate::config::Config;
use crate::fast::FastOptions;
use crate::frames::FrameRange;
use crate::output::sequence::SequenceNames;
use crate::output::video::{find_ffmpeg, VideoError, VideoOptions, VideoWriter};
use crate::output::{
    check_exr, check_png, write_exr, write_png, FrameFile, FrameMeta, OutputError,
};
use crate::path::{FlightPath, PathError};
use crate::render::{RenderError, Renderer};
use crate::scene::RenderStats;
use crate::timing::{FrameTiming, RealtimeMode, Summary, TimingLog};
use crossbeam_channel::{bounded, unbounded, Receiver, Sender};
use std::collections::{BTreeMap, HashMap};
use std::io::IsTerminal as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How progress is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// A progress bar on a terminal, plain periodic lines otherwise.
    Auto,
    /// Plain periodic lines.
    Lines,
    /// Nothing (nor the final summary).
    Quiet,
}

/// Options of one run besides the config.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Frames to render; `None` = the whole path.
    pub frames: Option<FrameRange>,
    /// Skip frames whose files are already complete.
    pub resume: bool,
    /// Progress display.
    pub progress: Progress,
    /// Real-time mode.
    pub realtime: RealtimeMode,
    /// The ffmpeg binary; `None` = `ffmpeg` on PATH.
    pub ffmpeg: Option<PathBuf>,
    /// Render threads; `None` = `render.threads`.
    pub threads: Option<usize>,
    /// Frames rendered at once (see the module docs; 1 by default).
    pub render_workers: usize,
    /// Writer threads for each file output (EXR, PNG); 1 by default.
    pub file_writers: usize,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            frames: None,
            resume: false,
            progress: Progress::Auto,
            realtime: RealtimeMode::Off,
            ffmpeg: None,
            threads: None,
            render_workers: 1,
            file_writers: 1,
        }
    }
}

/// Why a run failed. The first cause is reported; follow-on closed
/// channels are not errors.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The flight path is invalid.
    #[error(transparent)]
    Path(#[from] PathError),
    /// A frame of `--frames` is before `output.start_number`.
    #[error("frame {frame} is before output.start_number = {start}; frames are numbered from the start number")]
    FrameBeforeStart {
        /// The frame.
        frame: u64,
        /// `output.start_number`.
        start: u64,
    },
    /// The path spans more frames than one run may hold.
    #[error("the flight path spans {frames} frames at path.fps, more than {max}; shorten it or pick frames with --frames")]
    TooManyFrames {
        /// Frames of the path.
        frames: u64,
        /// The limit.
        max: usize,
    },
    /// The output folder cannot be created or written (checked before frame 1).
    #[error("output folder `{}` cannot be written (checked before frame 1)", dir.display())]
    OutputDir {
        /// The folder.
        dir: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The renderer could not start.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The summary could not be written to standard output (after every
    /// file of the run was). Not transparent: the [`crate::stdout::StdoutError`]
    /// stays in the chain, where `cli::exit_code` looks for a broken pipe.
    #[error("every file of the run is written, but not its summary")]
    Stdout(#[from] crate::stdout::StdoutError),
    /// Writing a frame failed.
    #[error("frame {frame}")]
    Output {
        /// The frame.
        frame: u64,
        /// The error.
        #[source]
        source: OutputError,
    },
    /// The video failed (ffmpeg's status and stderr tail).
    #[error(transparent)]
    Video(#[from] VideoError),
    /// Writing the timing report failed.
    #[error("cannot write the timing report `{}`", path.display())]
    Timing {
        /// The file.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// Ctrl-C or SIGTERM.
    #[error("interrupted: {written} of {planned} frames written, timing report written to `{}`; rerun with --resume to finish", dir.display())]
    Interrupted {
        /// Frames completely written.
        written: usize,
        /// Frames planned.
        planned: usize,
        /// The output folder.
        dir: PathBuf,
    },
}

impl PipelineError {
    /// Whether the run was refused for its input (the config's flight
    /// path, or `--frames` against it) before anything was rendered: the
    /// CLI exits 2 for it, as for a [`crate::config::ConfigError`]. These
    /// are checked when the path is built, not by `Config::validate`,
    /// because they are rules across the config and the command line
    /// (`--frames` may pick frames from a path too long to render whole).
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            PipelineError::Path(_)
                | PipelineError::FrameBeforeStart { .. }
                | PipelineError::TooManyFrames { .. }
        )
    }
}

/// What a finished run did.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// The timing summary (also in `timing.json`).
    pub summary: Summary,
    /// Every frame's timing (also in `timing.csv`).
    pub log: TimingLog,
    /// The output folder.
    pub dir: PathBuf,
    /// Warnings printed during the run.
    pub warnings: Vec<String>,
    /// The video written, if any.
    pub video: Option<PathBuf>,
}

/// Installs SIGINT and SIGTERM handlers: the first sets the returned flag
/// (the pipeline then winds down), a second one exits at once with status
/// 130.
pub fn install_signal_handlers() -> std::io::Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // Order matters: the conditional exit sees the flag before the
        // second handler sets it, so only a second signal exits.
        signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(&flag))?;
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// A frame to render: the producer's output.
#[derive(Clone, Copy, Debug)]
struct Job {
    seq: usize,
    frame: u64,
    time: f64,
    pose: CameraPose,
    created: Instant,
    /// Real-time mode: when the frame's slot starts.
    slot: Option<Instant>,
}

/// A rendered frame, shared by the sinks.
#[derive(Debug)]
struct RenderedFrame {
    job: Job,
    fb: FrameBuffer,
    render_ms: f64,
    lateness_ms: Option<f64>,
    stats: RenderStats,
    /// Where the buffer goes once the last sink is done with the frame.
    recycle: Sender<FrameBuffer>,
}

/// The last sink to drop a frame hands its buffer back to the render
/// workers: a frame's 20 bytes per pixel are reused instead of fresh pages
/// (about 2 ms of page faults per 800×600 frame). The pool holds at most
/// the frames that were in flight at once; after the run it is dropped.
impl Drop for RenderedFrame {
    fn drop(&mut self) {
        let fb = std::mem::replace(&mut self.fb, FrameBuffer::new(0, 0));
        // The workers may be gone already (end of run): then it is freed.
        let _ = self.recycle.send(fb);
    }
}

/// The render stage's output.
enum Rendered {
    Frame(Arc<RenderedFrame>),
    /// Skipped by `--realtime=drop` (its slot had passed).
    Dropped {
        seq: usize,
        frame: u64,
    },
    /// Not started because the run is stopping.
    Discarded {
        seq: usize,
    },
}

impl Rendered {
    fn seq(&self) -> usize {
        match self {
            Rendered::Frame(f) => f.job.seq,
            Rendered::Dropped { seq, .. } | Rendered::Discarded { seq } => *seq,
        }
    }
}

/// The reassembler's output, in frame order, to every sink.
#[derive(Clone)]
enum SinkMsg {
    Frame(Arc<RenderedFrame>),
    Dropped,
}

/// The outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum SinkKind {
    Exr,
    Png,
    Video,
}

/// What the collector hears.
enum Event {
    Rendered {
        seq: usize,
        frame: u64,
        time: f64,
        render_ms: f64,
        created: Instant,
        lateness_ms: Option<f64>,
        stats: RenderStats,
    },
    Dropped(u64),
    Written {
        seq: usize,
        sink: SinkKind,
        ms: f64,
        at: Instant,
    },
    /// A file of this frame could not be written: the frame is not done.
    WriteFailed {
        seq: usize,
    },
    SinkGone(SinkKind),
}

/// Shared failure state: one abort flag and the first error.
struct Failure {
    abort: AtomicBool,
    first: Mutex<Option<PipelineError>>,
}

impl Failure {
    fn fail(&self, e: PipelineError) {
        let mut g = self.first.lock().unwrap_or_else(|p| p.into_inner());
        if g.is_none() {
            *g = Some(e);
        }
        self.abort.store(true, Ordering::SeqCst);
    }
}

/// A duration of `s` seconds, clamped to [0, one year] (never panics).
fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s.clamp(0.0, 3.2e7)).unwrap_or(Duration::ZERO)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// The frames of a run: `--frames` or the whole path.
pub fn plan_frames(
    config: &Config,
    path: &FlightPath,
    range: Option<&FrameRange>,
) -> Result<Vec<u64>, PipelineError> {
    let start = config.output.start_number as u64;
    match range {
        Some(r) => {
            let f = r.frames();
            if let Some(&first) = f.first() {
                if first < start {
                    return Err(PipelineError::FrameBeforeStart {
                        frame: first,
                        start,
                    });
                }
            }
            Ok(f)
        }
        None => {
            let n = path.frame_count();
            if n > crate::frames::MAX_FRAMES as u64 {
                return Err(PipelineError::TooManyFrames {
                    frames: n,
                    max: crate::frames::MAX_FRAMES,
                });
            }
            Ok((start..start + n).collect())
        }
    }
}

/// Runs the pipeline over `config` (whose file stem is `stem`). `interrupt`
/// is the flag of [`install_signal_handlers`].
pub fn run(
    config: &Config,
    stem: &str,
    opts: &RunOptions,
    interrupt: &AtomicBool,
) -> Result<RunReport, PipelineError> {
    let wall = Instant::now();
    let path = FlightPath::new(&config.path, &config.camera)?;
    let names = SequenceNames::new(config, stem);
    let mut frames = plan_frames(config, &path, opts.frames.as_ref())?;
    let mut warnings = Vec::new();
    let quiet = opts.progress == Progress::Quiet;
    let mut warn = |w: String| {
        eprintln!("warning: {w}");
        warnings.push(w);
    };

    // Before frame 1: the folder, then resume, then ffmpeg.
    names.prepare().map_err(|source| PipelineError::OutputDir {
        dir: names.dir.clone(),
        source,
    })?;
    let out = &config.output;
    let file_outputs = out.exr || out.png;
    let mut resumed = 0;
    let digest = config.frames_digest();
    if opts.resume {
        if file_outputs {
            let before = frames.len();
            // A frame is done when each enabled file of it is complete and
            // carries this config's digest: a frame made with another
            // config (an edited cloud, another image size) is made again,
            // so that the sequence is never a mix of two configs.
            let mut made_otherwise = 0;
            frames.retain(|&n| {
                let (done, other) = frame_on_disk(&names, config, n, digest);
                made_otherwise += other as usize;
                !done
            });
            resumed = before - frames.len();
            if made_otherwise > 0 {
                warn(format!(
                    "--resume found {made_otherwise} complete frame(s) made with another config (frames digest other than this config's {digest:016x}); rendering them again"
                ));
            }
            let partial_video = out.video.as_ref().map(|v| {
                crate::output::video::partial_name(&names.file(v))
                    .file_name()
                    .map(|f| f.to_string_lossy().into_owned())
                    .unwrap_or_default()
            });
            let removed = remove_stale_temporaries(&names, partial_video.as_deref());
            if !removed.is_empty() {
                warn(format!(
                    "--resume removed {} temporary file(s) an interrupted run left: {}",
                    removed.len(),
                    removed.join(", ")
                ));
            }
        } else {
            warn("--resume has no frame files to check (output.exr and output.png are off); rendering every frame".into());
        }
    }
    let threads = opts.threads.unwrap_or(config.render.threads);
    let renderer =
        Renderer::new(config.render.algorithm, threads)?.with_fast_options(FastOptions {
            band_width: config.render.band_width,
            ..FastOptions::default()
        });
    let mut video_writer = None;
    if let Some(v) = &out.video {
        let video_path = names.file(v);
        if resumed > 0 {
            warn(format!(
                "--resume skipped {resumed} complete frames, so the video `{}` is not re-encoded (it needs every frame; rerun without --resume to write it)",
                video_path.display()
            ));
        } else {
            let started = find_ffmpeg(opts.ffmpeg.as_deref(), &video_path).and_then(|ffmpeg| {
                VideoWriter::start(VideoOptions {
                    ffmpeg,
                    path: video_path.clone(),
                    width: config.image.width,
                    height: config.image.height,
                    fps: path.fps(),
                    codec: out.codec.clone(),
                    crf: out.crf,
                    sky: config.shading.sky_color,
                })
            });
            match started {
                Ok(w) => video_writer = Some(w),
                Err(e @ VideoError::Missing { .. }) => warn(e.to_string()),
                Err(e) if file_outputs => warn(e.to_string()),
                Err(e) => return Err(e.into()),
            }
        }
    }

    let scene = config.scene();
    let cap = config.pipeline.channel_capacity.max(1);
    let planned = frames.len();
    let period = secs(1.0 / path.fps());
    let realtime = opts.realtime;
    let failure = Failure {
        abort: AtomicBool::new(false),
        first: Mutex::new(None),
    };
    let stopping = || failure.abort.load(Ordering::SeqCst) || interrupt.load(Ordering::SeqCst);
    let video_error: Mutex<Option<VideoError>> = Mutex::new(None);
    let video_path = video_writer.as_ref().map(|w| w.path().to_path_buf());
    let mut sinks: Vec<SinkKind> = Vec::new();
    if out.exr {
        sinks.push(SinkKind::Exr);
    }
    if out.png {
        sinks.push(SinkKind::Png);
    }
    if video_writer.is_some() {
        sinks.push(SinkKind::Video);
    }
    let mut progress = ProgressShow::new(opts.progress, planned as u64);
    let mut log = TimingLog {
        resumed,
        ..Default::default()
    };

    // `--realtime=drop` never drops before a first frame is rendered:
    // with nothing rendered there is nothing for the outputs to repeat (a
    // loaded machine could miss every 2 ms slot and leave an empty video,
    // which ffprobe then rejects). The SPEC is silent on the real-time
    // modes; this is our rule.
    let rendered_any = AtomicBool::new(false);
    std::thread::scope(|s| {
        let (job_tx, job_rx) = bounded::<Job>(cap);
        let (ren_tx, ren_rx) = bounded::<Rendered>(cap);
        let (ev_tx, ev_rx) = unbounded::<Event>();

        // Producer: frame numbers → jobs (on the frame clock in real time).
        let frames_ref = &frames;
        let path_ref = &path;
        let stopping_ref = &stopping;
        spawn_named(s, "producer", move || {
            let start_number = config.output.start_number as u64;
            let run_start = Instant::now();
            let t_first = frames_ref
                .first()
                .map(|&n| path_ref.time_of(n - start_number));
            for (seq, &frame) in frames_ref.iter().enumerate() {
                if stopping_ref() {
                    break;
                }
                let index = frame - start_number;
                let time = path_ref.time_of(index);
                let slot = (realtime != RealtimeMode::Off)
                    .then(|| run_start + secs(time - t_first.unwrap_or(time)));
                if let Some(slot) = slot {
                    while Instant::now() < slot {
                        if stopping_ref() {
                            return;
                        }
                        std::thread::sleep((slot - Instant::now()).min(Duration::from_millis(20)));
                    }
                }
                let job = Job {
                    seq,
                    frame,
                    time,
                    pose: path_ref.pose_of(index),
                    created: Instant::now(),
                    slot,
                };
                if job_tx.send(job).is_err() {
                    break;
                }
            }
        });

        // Render workers (rayon inside the renderer), rendering into
        // buffers handed back by the sinks when there are any.
        let (spare_tx, spare_rx) = unbounded::<FrameBuffer>();
        let rendered_any = &rendered_any;
        for w in 0..opts.render_workers.max(1) {
            let job_rx = job_rx.clone();
            let ren_tx = ren_tx.clone();
            let (spare_tx, spare_rx) = (spare_tx.clone(), spare_rx.clone());
            let renderer = &renderer;
            let scene = &scene;
            spawn_named(s, &format!("render-{w}"), move || {
                for job in job_rx.iter() {
                    let msg = if stopping_ref() {
                        Rendered::Discarded { seq: job.seq }
                    } else if realtime == RealtimeMode::Drop
                        && rendered_any.load(Ordering::Relaxed)
                        && job.slot.is_some_and(|slot| Instant::now() > slot + period)
                    {
                        Rendered::Dropped {
                            seq: job.seq,
                            frame: job.frame,
                        }
                    } else {
                        let setup = scene.frame(job.pose, job.time);
                        let mut fb = spare_rx
                            .try_recv()
                            .unwrap_or_else(|_| FrameBuffer::new(0, 0));
                        let t0 = Instant::now();
                        let stats = renderer.render_into(&setup, &mut fb);
                        rendered_any.store(true, Ordering::Relaxed);
                        let done = Instant::now();
                        let lateness_ms = job
                            .slot
                            .map(|slot| ms(done.saturating_duration_since(slot + period)));
                        Rendered::Frame(Arc::new(RenderedFrame {
                            job,
                            fb,
                            render_ms: ms(done - t0),
                            lateness_ms,
                            stats,
                            recycle: spare_tx.clone(),
                        }))
                    };
                    if ren_tx.send(msg).is_err() {
                        break;
                    }
                }
            });
        }
        drop(job_rx);
        drop(ren_tx);

        // Sinks, each on its own thread.
        let mut sink_txs: Vec<(SinkKind, Sender<SinkMsg>)> = Vec::new();
        for &kind in &sinks {
            let (tx, rx) = bounded::<SinkMsg>(cap);
            sink_txs.push((kind, tx));
            // File outputs may fan out over several writers (each file is
            // independent, so no reassembly is needed after them); the
            // video is one ordered stream.
            let writers = if kind == SinkKind::Video {
                1
            } else {
                opts.file_writers.max(1)
            };
            for k in 0..writers {
                let rx = rx.clone();
                let ev_tx = ev_tx.clone();
                let names = &names;
                let failure = &failure;
                let video_error = &video_error;
                let writer = if kind == SinkKind::Video {
                    video_writer.take()
                } else {
                    None
                };
                let fps = path.fps();
                let sky = config.shading.sky_color;
                let only_video = !file_outputs;
                spawn_named(
                    s,
                    &match kind {
                        SinkKind::Exr => format!("sink-exr-{k}"),
                        SinkKind::Png => format!("sink-png-{k}"),
                        SinkKind::Video => "sink-video".to_string(),
                    },
                    move || match kind {
                        SinkKind::Video => {
                            let Some(w) = writer else { return };
                            if let Err(e) = video_sink(w, &rx, &ev_tx) {
                                let _ = ev_tx.send(Event::SinkGone(SinkKind::Video));
                                if only_video {
                                    failure.fail(PipelineError::Video(e));
                                } else {
                                    eprintln!("warning: {e}\nwarning: the other outputs go on; the run will end with an error");
                                    *video_error.lock().unwrap_or_else(|p| p.into_inner()) =
                                        Some(e);
                                }
                            }
                        }
                        _ => {
                            for msg in rx.iter() {
                                let SinkMsg::Frame(f) = msg else { continue };
                                let t0 = Instant::now();
                                let r = if kind == SinkKind::Exr {
                                    let meta = FrameMeta {
                                        frame: u32::try_from(f.job.frame).unwrap_or(u32::MAX),
                                        time: f.job.time,
                                        fps,
                                        pose: f.job.pose,
                                        render_ms: f.render_ms,
                                        compression: config.output.exr_compression,
                                        digest,
                                    };
                                    write_exr(&names.frame_path(f.job.frame, "exr"), &f.fb, &meta)
                                } else {
                                    write_png(
                                        &names.frame_path(f.job.frame, "png"),
                                        &f.fb,
                                        sky,
                                        digest,
                                    )
                                };
                                let at = Instant::now();
                                match r {
                                    Ok(()) => {
                                        let _ = ev_tx.send(Event::Written {
                                            seq: f.job.seq,
                                            sink: kind,
                                            ms: ms(at - t0),
                                            at,
                                        });
                                    }
                                    Err(source) => {
                                        failure.fail(PipelineError::Output {
                                            frame: f.job.frame,
                                            source,
                                        });
                                        let _ = ev_tx.send(Event::WriteFailed { seq: f.job.seq });
                                        let _ = ev_tx.send(Event::SinkGone(kind));
                                        return;
                                    }
                                }
                            }
                        }
                    },
                );
            }
        }

        // Ordered reassembler: frames leave in `seq` order.
        let ev_tx_r = ev_tx.clone();
        spawn_named(s, "reassemble", move || {
            let mut next = 0usize;
            let mut waiting: BTreeMap<usize, Rendered> = BTreeMap::new();
            let mut sink_txs = sink_txs;
            for msg in ren_rx.iter() {
                waiting.insert(msg.seq(), msg);
                while let Some(msg) = waiting.remove(&next) {
                    next += 1;
                    let out = match msg {
                        Rendered::Discarded { .. } => continue,
                        Rendered::Dropped { frame, .. } => {
                            let _ = ev_tx_r.send(Event::Dropped(frame));
                            SinkMsg::Dropped
                        }
                        Rendered::Frame(f) => {
                            let _ = ev_tx_r.send(Event::Rendered {
                                seq: f.job.seq,
                                frame: f.job.frame,
                                time: f.job.time,
                                render_ms: f.render_ms,
                                created: f.job.created,
                                lateness_ms: f.lateness_ms,
                                stats: f.stats,
                            });
                            SinkMsg::Frame(f)
                        }
                    };
                    // A sink that has stopped (its error is recorded) is
                    // dropped from the fan-out; the others go on.
                    sink_txs.retain(|(_, tx)| tx.send(out.clone()).is_ok());
                }
            }
        });
        drop(ev_tx);

        // Collector on this thread: per-frame timing and progress.
        let mut live: Vec<SinkKind> = sinks.clone();
        struct Pending {
            timing: FrameTiming,
            created: Instant,
            last: Instant,
            needed: Vec<SinkKind>,
        }
        let mut pending: HashMap<usize, Pending> = HashMap::new();
        let mut announced = false;
        let finish = |p: Pending| -> FrameTiming {
            let mut t = p.timing;
            t.frame_ms = t.render_ms
                + t.exr_ms.unwrap_or(0.0)
                + t.png_ms.unwrap_or(0.0)
                + t.video_ms.unwrap_or(0.0);
            t.latency_ms = ms(p.last - p.created);
            t
        };
        loop {
            let ev = match ev_rx.recv_timeout(Duration::from_millis(200)) {
                Ok(ev) => ev,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                    if interrupt.load(Ordering::SeqCst) && !announced {
                        announced = true;
                        progress.line("interrupted: finishing the frames in flight (Ctrl-C again to quit at once)");
                    }
                    progress.tick();
                    continue;
                }
                Err(_) => break,
            };
            let mut done: Vec<usize> = Vec::new();
            match ev {
                Event::Rendered {
                    seq,
                    frame,
                    time,
                    render_ms,
                    created,
                    lateness_ms,
                    stats,
                } => {
                    let now = Instant::now();
                    pending.insert(
                        seq,
                        Pending {
                            timing: FrameTiming {
                                frame,
                                time,
                                render_ms,
                                exr_ms: None,
                                png_ms: None,
                                video_ms: None,
                                frame_ms: 0.0,
                                latency_ms: 0.0,
                                lateness_ms,
                                stats,
                            },
                            created,
                            last: now,
                            needed: live.clone(),
                        },
                    );
                    done.push(seq);
                }
                Event::Dropped(frame) => {
                    log.dropped.push(frame);
                    progress.inc();
                }
                Event::Written { seq, sink, ms, at } => {
                    if let Some(p) = pending.get_mut(&seq) {
                        match sink {
                            SinkKind::Exr => p.timing.exr_ms = Some(ms),
                            SinkKind::Png => p.timing.png_ms = Some(ms),
                            SinkKind::Video => p.timing.video_ms = Some(ms),
                        }
                        p.needed.retain(|&k| k != sink);
                        p.last = p.last.max(at);
                        done.push(seq);
                    }
                }
                Event::WriteFailed { seq } => {
                    pending.remove(&seq);
                }
                Event::SinkGone(kind) => {
                    live.retain(|&k| k != kind);
                    for (&seq, p) in pending.iter_mut() {
                        p.needed.retain(|&k| k != kind);
                        done.push(seq);
                    }
                }
            }
            for seq in done {
                if pending.get(&seq).is_some_and(|p| p.needed.is_empty()) {
                    let p = pending.remove(&seq).expect("present");
                    log.frames.push(finish(p));
                    progress.inc();
                }
            }
        }
        // Frames rendered but not written by every sink (a sink failed):
        // not counted as written.
    });
    progress.finish();
    log.frames.sort_by_key(|f| f.frame);

    let interrupted = interrupt.load(Ordering::SeqCst);
    let first = failure
        .first
        .into_inner()
        .unwrap_or_else(|p| p.into_inner());
    let video_error = video_error.into_inner().unwrap_or_else(|p| p.into_inner());
    let summary = log.summary(
        config.timing.budget_ms,
        wall.elapsed().as_secs_f64(),
        realtime,
        interrupted || first.is_some(),
    );
    let timing_result = write_timing(&names, &log, &summary);
    // The summary on standard output, whose reader may be gone
    // (`crate::stdout::ReportLines`): the run's files are written by now.
    let mut out = crate::stdout::ReportLines::default();
    if !quiet {
        out.text(summary.text());
        if let Some(p) = &video_path {
            if video_error.is_none() && first.is_none() && p.exists() {
                out.line(format_args!("video: {}", p.display()));
            }
        }
        out.line(format_args!("outputs in {}", names.dir.display()));
    }
    if let Some(e) = first {
        return Err(e);
    }
    if interrupted {
        return Err(PipelineError::Interrupted {
            written: log.frames.len(),
            planned,
            dir: names.dir.clone(),
        });
    }
    if let Some(e) = video_error {
        return Err(e.into());
    }
    timing_result?;
    out.finish()?;
    let video = video_path.filter(|p| p.exists());
    Ok(RunReport {
        summary,
        log,
        dir: names.dir.clone(),
        warnings,
        video,
    })
}

/// Removes the temporary files of `names`' sequence that an interrupted
/// run left in its folder ([`SequenceNames::is_stale_temporary`]; the
/// video's partial file is `partial_video`) and gives the names removed.
/// A file that cannot be listed or removed is left: it harms nothing.
fn remove_stale_temporaries(names: &SequenceNames, partial_video: Option<&str>) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(&names.dir) else {
        return Vec::new();
    };
    let mut removed: Vec<String> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|f| names.is_stale_temporary(f, partial_video))
        .filter(|f| std::fs::remove_file(names.file(f)).is_ok())
        .collect();
    removed.sort();
    removed
}

/// The video sink loop: frames in order, dropped frames repeat the last
/// image, then finish (stdin closed, trailer written, renamed).
fn video_sink(
    mut w: VideoWriter,
    rx: &Receiver<SinkMsg>,
    ev: &Sender<Event>,
) -> Result<u64, VideoError> {
    for msg in rx.iter() {
        match msg {
            SinkMsg::Frame(f) => {
                let t0 = Instant::now();
                w.write_frame(&f.fb)?;
                let at = Instant::now();
                let _ = ev.send(Event::Written {
                    seq: f.job.seq,
                    sink: SinkKind::Video,
                    ms: ms(at - t0),
                    at,
                });
            }
            SinkMsg::Dropped => w.repeat_last()?,
        }
    }
    w.finish()
}

fn write_timing(
    names: &SequenceNames,
    log: &TimingLog,
    summary: &Summary,
) -> Result<(), PipelineError> {
    let err = |path: PathBuf| move |source| PipelineError::Timing { path, source };
    let csv = names.file("timing.csv");
    log.write_csv(&csv, summary.budget_ms)
        .map_err(err(csv.clone()))?;
    let json = names.file("timing.json");
    summary.write_json(&json).map_err(err(json.clone()))?;
    let png = names.file("timing.png");
    crate::timing::write_plot(&png, log, summary.budget_ms).map_err(|m| PipelineError::Timing {
        path: png.clone(),
        source: std::io::Error::other(m),
    })
}

/// Progress: an indicatif bar on a terminal, a plain line every few
/// seconds otherwise, nothing when quiet.
struct ProgressShow {
    bar: Option<indicatif::ProgressBar>,
    lines: bool,
    total: u64,
    done: u64,
    start: Instant,
    last_line: Instant,
}

impl ProgressShow {
    fn new(mode: Progress, total: u64) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = (mode == Progress::Auto && terminal).then(|| {
            let b = indicatif::ProgressBar::new(total);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} frames {per_sec} eta {eta}",
            ) {
                b.set_style(style);
            }
            b
        });
        ProgressShow {
            lines: mode == Progress::Lines || (mode == Progress::Auto && !terminal),
            bar,
            total,
            done: 0,
            start: Instant::now(),
            last_line: Instant::now(),
        }
    }

    fn inc(&mut self) {
        self.done += 1;
        if let Some(b) = &self.bar {
            b.inc(1);
        }
        self.tick();
    }

    fn tick(&mut self) {
        if self.lines
            && (self.last_line.elapsed() >= Duration::from_secs(2) || self.done == self.total)
        {
            self.last_line = Instant::now();
            let secs = self.start.elapsed().as_secs_f64();
            eprintln!(
                "frame {}/{} ({:.0}%), {:.1} fps",
                self.done,
                self.total,
                100.0 * self.done as f64 / self.total.max(1) as f64,
                self.done as f64 / secs.max(1e-9)
            );
        }
    }

    fn line(&self, msg: &str) {
        match &self.bar {
            Some(b) => b.println(msg),
            None => eprintln!("{msg}"),
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// `cloudslice render` arguments.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Config and overrides.
    #[command(flatten)]
    pub config: crate::cli::ConfigArgs,
    /// Frames to render, e.g. `1-100`, `1-100:5`, `1,3,7-20:2` (numbers as
    /// in the file names); default: the whole flight path.
    #[arg(long, value_name = "RANGE")]
    pub frames: Option<String>,
    /// Skip frames whose files are already complete and valid.
    #[arg(long)]
    pub resume: bool,
    /// No progress and no summary (errors and warnings only).
    #[arg(long, short = 'q')]
    pub quiet: bool,
    /// Start frames on the 1/fps clock and count late ones; `=drop` also
    /// skips frames whose slot has passed.
    #[arg(long, value_name = "MODE", num_args = 0..=1, require_equals = true, default_missing_value = "clock")]
    pub realtime: Option<RealtimeArg>,
    /// The ffmpeg binary (default: `ffmpeg` on PATH).
    #[arg(long, value_name = "PATH")]
    pub ffmpeg: Option<PathBuf>,
    /// Render threads (0 = all cores); `render.threads` if omitted.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Frames rendered at once (each uses the whole thread pool).
    #[arg(long, default_value_t = 1, hide = true)]
    pub render_workers: usize,
    /// Writer threads per file output (EXR, PNG); default: one per 4 cores, at least 1.
    #[arg(long, hide = true)]
    pub file_writers: Option<usize>,
}

/// `--realtime` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RealtimeArg {
    /// Frames start on the clock; late frames are counted.
    Clock,
    /// As `clock`, and frames whose slot has passed are skipped.
    Drop,
}

/// `cloudslice render`: loads the config, installs the signal handlers and
/// runs the pipeline.
pub fn command(a: &RenderArgs) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let frames = a.frames.as_deref().map(FrameRange::parse).transpose()?;
    if let Some(t) = a.threads {
        if t > 1024 {
            anyhow::bail!("--threads {t}: allowed 0..=1024");
        }
    }
    if a.render_workers == 0 || a.render_workers > 64 {
        anyhow::bail!("--render-workers {}: allowed 1..=64", a.render_workers);
    }
    if let Some(n) = a.file_writers {
        if n == 0 || n > 64 {
            anyhow::bail!("--file-writers {n}: allowed 1..=64");
        }
    }
    let loaded = a.config.load()?;
    let interrupt = install_signal_handlers().context("cannot install the Ctrl-C handler")?;
    let opts = RunOptions {
        frames,
        resume: a.resume,
        progress: if a.quiet {
            Progress::Quiet
        } else {
            Progress::Auto
        },
        realtime: match a.realtime {
            None => RealtimeMode::Off,
            Some(RealtimeArg::Clock) => RealtimeMode::Clock,
            Some(RealtimeArg::Drop) => RealtimeMode::Drop,
        },
        ffmpeg: a.ffmpeg.clone(),
        threads: a.threads,
        render_workers: a.render_workers,
        file_writers: a.file_writers.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, |n| (n.get() / 4).clamp(1, 4))
        }),
    };
    run(&loaded.config, &loaded.name, &opts, &interrupt)?;
    Ok(())
}

/// The folder a config renders into (for tests and tools).
pub fn output_dir(config: &Config, stem: &str) -> PathBuf {
    SequenceNames::new(config, stem).dir
}

/// Whether frame `n`'s files are done, as `--resume` judges them: each
/// file the config enables (EXR, PNG) complete and carrying `digest` (the
/// config's [`Config::frames_digest`]); and whether any of them is
/// complete but made with another config (another digest, or none).
fn frame_on_disk(names: &SequenceNames, config: &Config, n: u64, digest: u64) -> (bool, bool) {
    let out = &config.output;
    let states = [
        out.exr.then(|| check_exr(&names.frame_path(n, "exr"))),
        out.png.then(|| check_png(&names.frame_path(n, "png"))),
    ];
    let done = states
        .iter()
        .flatten()
        .all(|s| *s == FrameFile::Complete(Some(digest)));
    let other = states
        .iter()
        .flatten()
        .any(|s| matches!(s, FrameFile::Complete(d) if *d != Some(digest)));
    (done, other)
}

/// Whether every frame of `frames` is on disk as `--resume` would skip
/// it: each frame file the config enables complete and made with this
/// config (its [`Config::frames_digest`]). With neither EXR nor PNG
/// enabled there are no frame files, and this is true.
pub fn sequence_complete(config: &Config, stem: &str, frames: &[u64]) -> bool {
    let names = SequenceNames::new(config, stem);
    let digest = config.frames_digest();
    frames
        .iter()
        .all(|&n| frame_on_disk(&names, config, n, digest).0)
}

/// Spawns a named thread in the scope.
fn spawn_named<'scope, 'env, F: FnOnce() + Send + 'scope>(
    s: &'scope std::thread::Scope<'scope, 'env>,
    name: &str,
    f: F,
) {
    std::thread::Builder::new()
        .name(name.to_string())
        .spawn_scoped(s, f)
        .expect("cannot start a pipeline thread");
}
