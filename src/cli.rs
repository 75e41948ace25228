//! The command line (`cloudslice COMMAND`), built with clap's derive API.
//!
//! Every command takes a config file (the built-in default when omitted)
//! and `--set PATH=VALUE` overrides through the shared [`ConfigArgs`]. To
//! add a command, add a variant to [`Command`] holding its `clap::Args`
//! struct (with `#[command(flatten)] config: ConfigArgs`) and an arm in
//! [`run`].

use crate::config::{self, ConfigError, LoadedConfig};
use crate::fast::FastOptions;
use crate::model::CloudGenerator;
use crate::output::{self, FrameMeta};
use crate::pipeline::PipelineError;
use crate::render::Renderer;
use crate::scene::Algorithm;
use crate::stdout::{ReportLines, StdoutError};
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use glam::DVec3;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `cloudslice`: renders clouds built from a hierarchy of spheres by fast
/// backward ray tracing (β/α slice classification).
#[derive(Debug, Parser)]
#[command(name = "cloudslice", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Render one frame at the static camera (`camera.*`) to EXR or PNG.
    Frame(FrameArgs),
    /// Write the spheres of the rendered level as CSV or PLY (point cloud).
    Spheres(SpheresArgs),
    /// Print the resolved scene (camera, medium, sphere count) as JSON.
    Scene(SceneArgs),
    /// Measure both algorithms on the table1 scene (the seed's Table 1) or
    /// the real-time targets, and print a table (and JSON).
    Bench(crate::bench::BenchArgs),
    /// Render the flight path (`path.*`) to an EXR sequence, a video and/or
    /// PNGs, with per-frame timing against the budget (`timing.*` files).
    Render(crate::pipeline::RenderArgs),
}

/// The config options every command takes (SPEC: every number is a config
/// field).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// config file; the built-in default if omitted
    pub config: Option<PathBuf>,
    /// override a config field, VALUE parsed as YAML (repeatable), e.g.
    /// `--set cloud.levels=6 --set camera.position=[0,200,-300]`
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub sets: Vec<String>,
}

impl ConfigArgs {
    /// Loads and validates the config ([`config::load`]), with the file
    /// named in the error context.
    pub fn load(&self) -> Result<LoadedConfig> {
        let what = match &self.config {
            Some(p) => format!("invalid config `{}`", p.display()),
            None => "invalid config (built-in default)".to_string(),
        };
        config::load(self.config.as_deref(), &self.sets).context(what)
    }
}

/// `--algorithm` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AlgorithmArg {
    /// β/α ray classification (SPEC section 5).
    Fast,
    /// Per-ray hierarchical tracing (the seed's baseline).
    Classic,
}

impl From<AlgorithmArg> for Algorithm {
    fn from(a: AlgorithmArg) -> Self {
        match a {
            AlgorithmArg::Fast => Algorithm::Fast,
            AlgorithmArg::Classic => Algorithm::Classic,
        }
    }
}

/// `cloudslice frame`.
#[derive(Debug, clap::Args)]
pub struct FrameArgs {
    /// Config and overrides.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Scene time, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub time: f64,
    /// Algorithm; `render.algorithm` of the config if omitted.
    #[arg(long, value_enum)]
    pub algorithm: Option<AlgorithmArg>,
    /// Render threads (0 = all cores); `render.threads` if omitted.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output file: `.exr` (SPEC section 7 channels) or `.png` (sRGB over the sky).
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    pub output: PathBuf,
}

/// `--space` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Space {
    /// World metres (x east, y up, z north).
    World,
    /// The static camera's frame (x right, y up, z forward), SPEC section 1.
    Camera,
}

/// `--format` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SphereFormat {
    /// `x,y,z,r` with a header line.
    Csv,
    /// Binary little-endian PLY, vertices with `x y z radius` floats.
    Ply,
    /// ASCII PLY, the same properties.
    PlyAscii,
}

/// `cloudslice spheres`.
#[derive(Debug, clap::Args)]
pub struct SpheresArgs {
    /// Config and overrides.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Scene time, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub time: f64,
    /// Coordinates to write.
    #[arg(long, value_enum, default_value_t = Space::World)]
    pub space: Space,
    /// File format; from the extension (`.csv`, `.ply`) if omitted.
    #[arg(long, value_enum)]
    pub format: Option<SphereFormat>,
    /// Output file.
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    pub output: PathBuf,
}

/// `cloudslice scene`.
#[derive(Debug, clap::Args)]
pub struct SceneArgs {
    /// Config and overrides.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Scene time, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub time: f64,
}

/// Parses the process arguments and runs the command.
pub fn main() -> Result<()> {
    run(Cli::parse())
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Frame(a) => frame(&a),
        Command::Spheres(a) => spheres(&a),
        Command::Scene(a) => scene(&a),
        Command::Bench(a) => crate::bench::run(&a),
        Command::Render(a) => crate::pipeline::command(&a),
    }
}

/// The process exit code for an error: 2 when a [`ConfigError`] is in its
/// chain (a bad config or `--set`) or a [`PipelineError`] of bad input
/// ([`PipelineError::is_bad_input`]: the flight path, or `--frames`
/// against it), 0 when the error is only that standard
/// output was closed by its reader (a [`StdoutError`] of a broken pipe:
/// `cloudslice bench | head -1`; the command did its work), 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    let bad_input = |e: &(dyn std::error::Error + 'static)| {
        e.is::<ConfigError>()
            || e.downcast_ref::<PipelineError>()
                .is_some_and(PipelineError::is_bad_input)
    };
    if err.chain().any(bad_input) {
        2
    } else if stdout_closed(err) {
        0
    } else {
        1
    }
}

/// Whether `err` is a [`StdoutError`] from a reader that went away (a
/// broken pipe).
fn stdout_closed(err: &anyhow::Error) -> bool {
    err.chain()
        .any(|e| matches!(e.downcast_ref::<StdoutError>(), Some(StdoutError(io)) if io.kind() == std::io::ErrorKind::BrokenPipe))
}

/// Prints `error: ...` and one `caused by: ...` line per source to stderr
/// and returns the exit code ([`exit_code`]); prints nothing for a closed
/// standard output (exit code 0: its reader has gone, the work was done).
pub fn report(err: &anyhow::Error) -> u8 {
    let code = exit_code(err);
    if code == 0 {
        return code;
    }
    let mut stderr = std::io::stderr().lock();
    let _ = writeln!(stderr, "error: {err}");
    for cause in err.chain().skip(1) {
        let _ = writeln!(stderr, "caused by: {cause}");
    }
    code
}

fn check_time(t: f64) -> Result<()> {
    Ok(config::check_time("--time", t)?)
}

/// Output kinds of `cloudslice frame`.
enum FrameKind {
    Exr,
    Png,
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
}

/// `cloudslice frame`: one frame at the static camera and time `--time`.
pub fn frame(a: &FrameArgs) -> Result<()> {
    check_time(a.time)?;
    let kind = match extension(&a.output).as_deref() {
        Some("exr") => FrameKind::Exr,
        Some("png") => FrameKind::Png,
        _ => bail!(
            "output `{}`: unknown image type; use a .exr (scene-linear RGBA + Z) or .png (sRGB preview) file name",
            a.output.display()
        ),
    };
    let loaded = a.config.load()?;
    let cfg = &loaded.config;
    let threads = a.threads.unwrap_or(cfg.render.threads);
    if threads > 1024 {
        bail!("--threads {threads}: allowed 0..=1024");
    }
    let algorithm: Algorithm = a.algorithm.map_or(cfg.render.algorithm, Into::into);
    let scene = cfg.scene();
    let pose = cfg.camera_pose();
    let renderer = Renderer::new(algorithm, threads)?.with_fast_options(FastOptions {
        band_width: cfg.render.band_width,
        ..FastOptions::default()
    });
    let setup = scene.frame(pose, a.time);
    let start = Instant::now();
    let (fb, stats) = renderer.render(&setup);
    let render_ms = start.elapsed().as_secs_f64() * 1e3;
    match kind {
        FrameKind::Exr => {
            let frame_in_seq = (a.time * cfg.path.fps).round().clamp(0.0, u32::MAX as f64) as u32;
            let meta = FrameMeta {
                frame: cfg.output.start_number.saturating_add(frame_in_seq),
                time: a.time,
                fps: cfg.path.fps,
                pose,
                render_ms,
                compression: cfg.output.exr_compression,
                digest: cfg.frames_digest(),
            };
            output::write_exr(&a.output, &fb, &meta)?;
        }
        FrameKind::Png => {
            output::write_png(&a.output, &fb, cfg.shading.sky_color, cfg.frames_digest())?
        }
    }
    let spheres: u64 = cfg.cloud_specs().iter().map(|c| c.sphere_count()).sum();
    eprintln!(
        "{}: {}x{} {} on {} threads, t={} s, {} spheres: {:.1} ms; tested {}, hits {}, composited {}, culled {}",
        a.output.display(),
        fb.width,
        fb.height,
        algorithm.name(),
        renderer.threads(),
        a.time,
        spheres,
        render_ms,
        stats.spheres_tested,
        stats.hits_computed,
        stats.hits_composited,
        stats.subtrees_culled,
    );
    Ok(())
}

/// `cloudslice spheres`: streams the spheres of every cloud's rendered
/// level to a buffered file (written atomically), never holding them all.
pub fn spheres(a: &SpheresArgs) -> Result<()> {
    check_time(a.time)?;
    let format = match (a.format, extension(&a.output).as_deref()) {
        (Some(f), _) => f,
        (None, Some("csv")) => SphereFormat::Csv,
        (None, Some("ply")) => SphereFormat::Ply,
        _ => bail!(
            "output `{}`: give --format csv|ply|ply-ascii or a .csv/.ply file name",
            a.output.display()
        ),
    };
    let loaded = a.config.load()?;
    let cfg = &loaded.config;
    let pose = cfg.camera_pose();
    let generators: Vec<CloudGenerator> = cfg
        .cloud_specs()
        .into_iter()
        .map(CloudGenerator::new)
        .collect();
    let count: u64 = generators.iter().map(|g| g.spec.sphere_count()).sum();
    let space = a.space;
    let to_space = |c: DVec3| match space {
        Space::World => c,
        Space::Camera => pose.world_to_camera(c),
    };
    let path = &a.output;
    let io = |e: std::io::Error| {
        anyhow::Error::new(e).context(format!("cannot write `{}`", path.display()))
    };
    let file = atomic_write_file::AtomicWriteFile::options()
        .open(path)
        .map_err(io)?;
    {
        let mut w = std::io::BufWriter::with_capacity(1 << 20, &file);
        match format {
            SphereFormat::Csv => writeln!(w, "x,y,z,r").map_err(io)?,
            SphereFormat::Ply | SphereFormat::PlyAscii => {
                let enc = if format == SphereFormat::Ply {
                    "binary_little_endian"
                } else {
                    "ascii"
                };
                write!(
                    w,
                    "ply\nformat {enc} 1.0\ncomment cloudslice spheres, {} space, t = {} s\nelement vertex {count}\nproperty float x\nproperty float y\nproperty float z\nproperty float radius\nend_header\n",
                    match space {
                        Space::World => "world",
                        Space::Camera => "camera",
                    },
                    a.time
                )
                .map_err(io)?;
            }
        }
        let mut result = Ok(());
        for g in &generators {
            g.for_each_at_level(g.spec.levels, a.time, |s| {
                if result.is_err() {
                    return;
                }
                let c = to_space(s.center);
                result = match format {
                    SphereFormat::Csv => writeln!(w, "{},{},{},{}", c.x, c.y, c.z, s.radius),
                    SphereFormat::PlyAscii => {
                        writeln!(
                            w,
                            "{} {} {} {}",
                            c.x as f32, c.y as f32, c.z as f32, s.radius as f32
                        )
                    }
                    SphereFormat::Ply => {
                        let mut rec = [0u8; 16];
                        for (k, v) in [c.x, c.y, c.z, s.radius].into_iter().enumerate() {
                            rec[4 * k..4 * k + 4].copy_from_slice(&(v as f32).to_le_bytes());
                        }
                        w.write_all(&rec)
                    }
                };
            });
        }
        result.map_err(io)?;
        w.flush().map_err(io)?;
    }
    file.commit().map_err(io)?;
    eprintln!(
        "{}: {count} spheres ({} space)",
        path.display(),
        match space {
            Space::World => "world",
            Space::Camera => "camera",
        }
    );
    Ok(())
}

/// The JSON `cloudslice scene` prints: the resolved camera, medium and
/// sphere counts.
pub fn scene_json(loaded: &LoadedConfig, time: f64) -> serde_json::Value {
    let cfg = &loaded.config;
    let pose = cfg.camera_pose();
    let projection = cfg.projection();
    let v = |d: DVec3| [d.x, d.y, d.z];
    let specs = cfg.cloud_specs();
    let clouds: Vec<serde_json::Value> = specs
        .iter()
        .map(|s| {
            let root = CloudGenerator::new(s.clone()).root(time);
            serde_json::json!({
                "center": v(root.center),
                "radius": s.radius,
                "level": s.levels,
                "sphere_count": s.sphere_count(),
                "sphere_radius": s.radius_at_level(s.levels),
                "seed": s.seed,
                "visibility_m": s.visibility,
                "sigma_per_m": s.sigma(),
            })
        })
        .collect();
    serde_json::json!({
        "name": loaded.name,
        "source": loaded.source.as_ref().map(|p| p.display().to_string()),
        "time": time,
        "camera": {
            "eye": v(pose.eye),
            "right": v(pose.right),
            "up": v(pose.up),
            "forward": v(pose.forward),
            "projection": match cfg.camera.projection {
                crate::camera::ProjectionKind::Pinhole => "pinhole",
                crate::camera::ProjectionKind::Angular => "angular",
            },
            "fov_x_deg": cfg.camera.fov_x_deg,
            "fov_y_deg": cfg.camera.fov_y_deg.unwrap_or(projection.fov_y.to_degrees()),
            "width": projection.width,
            "height": projection.height,
        },
        "sigma_per_m": specs[0].sigma(),
        "min_transmittance": cfg.render.min_transmittance,
        "algorithm": cfg.render.algorithm.name(),
        "frames_digest": format!("{:016x}", cfg.frames_digest()),
        "level": cfg.cloud.levels,
        "sphere_count": specs.iter().map(|s| s.sphere_count()).sum::<u64>(),
        "clouds": clouds,
    })
}

/// `cloudslice scene`: prints [`scene_json`] to stdout.
pub fn scene(a: &SceneArgs) -> Result<()> {
    check_time(a.time)?;
    let loaded = a.config.load()?;
    let json = serde_json::to_string_pretty(&scene_json(&loaded, a.time))?;
    let mut out = ReportLines::default();
    out.line(json);
    Ok(out.finish()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Error, ErrorKind};

    /// A config error exits 2 wherever it sits in the chain; a closed
    /// standard output (a broken pipe) exits 0 and prints nothing; any
    /// other error, a failed write to standard output among them, exits 1.
    #[test]
    fn exit_codes_follow_the_error_chain() {
        let config = anyhow::Error::new(ConfigError::BadSet {
            arg: "x".into(),
            reason: "no `=`".into(),
        })
        .context("loading the config");
        assert_eq!(exit_code(&config), 2);
        let closed = anyhow::Error::new(StdoutError(Error::from(ErrorKind::BrokenPipe)))
            .context("writing the table");
        assert_eq!(exit_code(&closed), 0);
        assert_eq!(report(&closed), 0);
        let full = anyhow::Error::new(StdoutError(Error::from(ErrorKind::StorageFull)));
        assert_eq!(exit_code(&full), 1);
        assert_eq!(exit_code(&anyhow::anyhow!("ffmpeg exited with 1")), 1);
        let long = anyhow::Error::new(PipelineError::TooManyFrames {
            frames: 20_000_000,
            max: crate::frames::MAX_FRAMES,
        });
        assert_eq!(exit_code(&long), 2);
        let early = anyhow::Error::new(PipelineError::FrameBeforeStart { frame: 0, start: 1 });
        assert_eq!(exit_code(&early), 2);
        let interrupted = anyhow::Error::new(PipelineError::Interrupted {
            written: 1,
            planned: 2,
            dir: "out".into(),
        });
        assert_eq!(exit_code(&interrupted), 1);
    }
}
