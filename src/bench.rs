//! `cloudslice bench`: the seed's Table 1 (SPEC section 6) re-measured, and
//! the real-time targets of the performance work, as a table and as JSON.
//!
//! Every measurement renders the scene N times after one warm-up render,
//! frame render only (no file output), and reports the median, min and max
//! wall time, the work counters of one render and the process's peak
//! resident memory during that measurement (the kernel's high-water mark,
//! reset before each measurement through `/proc/self/clear_refs`).

use crate::composite::FrameBuffer;
use crate::config::Config;
use crate::cpu::Isa;
use crate::fast::FastOptions;
use crate::render::Renderer;
use crate::scene::{Algorithm, FrameSetup, RenderStats};
use crate::stdout::ReportLines;
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::time::Instant;

/// The seed's Table 1: (level, classic ms, ray classification ms), one core
/// of an Intel Core 2 Duo E6600, 800×600.
pub const PAPER_TABLE1: [(u32, f64, f64); 3] = [
    (6, 4750.0, 1171.0),
    (8, 9203.0, 2422.0),
    (10, 22116.0, 8844.0),
];

/// Which set of measurements to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// The seed's Table 1: both algorithms at each level and thread count.
    Table1,
    /// The real-time targets (issue 4), with must/aim beside each value.
    Realtime,
}

/// Options of `cloudslice bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Config and overrides; the bench varies `cloud.levels` and threads.
    #[command(flatten)]
    pub config: crate::cli::ConfigArgs,
    /// Levels K to measure (table1 preset).
    #[arg(long, value_delimiter = ',', default_value = "6,8,10")]
    pub levels: Vec<u32>,
    /// Thread counts to measure (table1 preset).
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub threads: Vec<usize>,
    /// Algorithms to measure (table1 preset).
    #[arg(long, value_delimiter = ',', default_values = ["classic", "fast"])]
    pub algorithms: Vec<crate::cli::AlgorithmArg>,
    /// Timed runs per measurement (after one warm-up).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Also write the measurements as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// Which measurements.
    #[arg(long, value_enum, default_value_t = Preset::Table1)]
    pub preset: Preset,
    /// Level-of-detail fraction of the realtime preset's LOD row.
    #[arg(long, default_value_t = DEFAULT_LOD_FRACTION)]
    pub lod_fraction: f64,
    /// Also time this many pairs of frames per measurement with the fast
    /// renderer's trial switch ([`crate::fast::TRIAL`]) off and on, in
    /// ABBA order, and print both medians and the median of the pairs'
    /// ratios: a change under trial measured within one process, frame by
    /// frame, where this shared host's drift cancels (repeatable to
    /// ±0.5%, where runs of two binaries swing ±5%). With nothing reading
    /// the switch it is an A/A check of the method.
    #[arg(long, default_value_t = 0)]
    pub trial_pairs: usize,
    /// Which build of the hot loops runs (both algorithms): `detect` takes
    /// x86-64-v3 when the CPU has it; `baseline` measures without it.
    #[arg(long, value_enum, default_value_t = Isa::Detect)]
    pub isa: Isa,
}

/// The LOD fraction of the realtime preset: a sphere is drawn as it is,
/// with its descendants' density (and extent, `scene::LOD_EXTENT_PER_LEVEL`),
/// once its angular radius is under this many pixels. Chosen by measurement
/// on table1 at level 10: mean |ΔA| 0.0005 / 0.0015 / 0.0025 / 0.0027 /
/// 0.0040 and p99 0 / 0 / 0.0015 / 0.0125 / 0.11 at 2 / 4 / 6 / 8 / 10 px:
/// 8 keeps the error well inside issue 4's bounds (0.01, 0.05) with the
/// least work (10 px crosses the p99 bound).
pub const DEFAULT_LOD_FRACTION: f64 = 8.0;

/// One measurement: the JSON record of `--json`.
#[derive(Clone, Debug, Serialize)]
pub struct Measurement {
    /// What the row measures (realtime preset), e.g. `level 8, 800x600`.
    pub name: String,
    /// Rendered level K.
    pub level: u32,
    /// Render threads.
    pub threads: usize,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// `fast` or `classic`.
    pub algorithm: &'static str,
    /// The build of the hot loops that ran: `x86-64-v3` or `baseline`.
    pub isa: &'static str,
    /// The machine: CPU model and logical CPUs ([`crate::cpu::description`]).
    pub cpu: String,
    /// The CPU the binary was compiled for ([`crate::cpu::TARGET_CPU`]).
    pub target_cpu: &'static str,
    /// Profile-guided optimisation of the binary: `none`,
    /// `profile-guided` or `instrumented` ([`crate::cpu::PROFILE`]).
    pub profile: &'static str,
    /// Level-of-detail fraction, if on.
    pub lod_pixel_fraction: Option<f64>,
    /// Median wall time of the runs, ms.
    pub median_ms: f64,
    /// Fastest run, ms.
    pub min_ms: f64,
    /// Slowest run, ms.
    pub max_ms: f64,
    /// Timed runs.
    pub runs: usize,
    /// Hits composited per pixel (mean over the image).
    pub hits_per_pixel: f64,
    /// Ray–sphere hits computed per frame.
    pub hits_computed: u64,
    /// Hits that reached the compositing per frame.
    pub hits_composited: u64,
    /// Sphere tests per frame.
    pub spheres_tested: u64,
    /// Peak resident memory of the process during the measurement, MiB.
    pub peak_rss_mib: f64,
    /// Target to reach, ms (realtime preset).
    pub must_ms: Option<f64>,
    /// Target to aim at, ms (realtime preset).
    pub aim_ms: Option<f64>,
    /// LOD rows: mean |ΔA| against the exact image.
    pub mean_abs_delta_alpha: Option<f64>,
    /// LOD rows: 99th percentile of |ΔA| against the exact image.
    pub p99_abs_delta_alpha: Option<f64>,
    /// The host's speed just before the measurement, G additions/s
    /// ([`speed_probe`]):
    /// times are comparable only between runs whose probes agree.
    pub speed_probe: f64,
    /// The host's memory latency around the measurement, ns per dependent
    /// load over a working set past the L2 cache ([`memory_probe`], the
    /// slower of one before the runs and one after): the contention
    /// [`Self::speed_probe`] cannot see.
    pub memory_probe_ns: f64,
    /// Median over the runs of the share of the renderer's CPU time spent
    /// compositing the hit lists and writing the frame buffer (the rest is
    /// classification, intersection and hit storage; fast renderer:
    /// [`RenderStats::composite_share`]).
    pub composite_share: f64,
}

/// Steps of one [`speed_probe`] chain.
const PROBE_STEPS: u64 = 20_000_000;

/// How fast this thread runs now: the best of three timed chains of
/// dependent f64 additions, in billions of additions a second. Each step
/// waits for the last and IEEE addition may not be reassociated, so no
/// out-of-order, vector or compiler trick shortens the chain: its rate is
/// the core's clock over the adder's latency (2 to 4 cycles). It measures
/// the host, not cloudslice: on this shared machine a busy neighbour or
/// a lowered clock reads lower and the same binary is slower in proportion
/// (BENCHMARKS.md gives the quiet reading), so the bench prints it beside
/// every row and a reader can tell a slow program from a slow machine.
pub fn speed_probe() -> f64 {
    let step = std::hint::black_box(1e-9f64);
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let started = Instant::now();
        let mut x = std::hint::black_box(0.0f64);
        for _ in 0..PROBE_STEPS {
            x += step;
        }
        std::hint::black_box(x);
        best = best.min(started.elapsed().as_secs_f64());
    }
    PROBE_STEPS as f64 / best / 1e9
}

/// Bytes of [`memory_probe`]'s chain: eight times this AMD EPYC's L2 (512
/// KiB a core), an eighth of its L3: about a band's hit lists.
const MEMORY_PROBE_BYTES: usize = 4 << 20;

/// Loads of one [`memory_probe`] chain: about 2 ms on a quiet host.
const MEMORY_PROBE_LOADS: usize = 1 << 17;

/// How long a load from the shared caches takes now: the median of five
/// timed chains of dependent loads, each at a place the last one read,
/// through one random cycle over 4 MiB, in nanoseconds a load.
///
/// [`speed_probe`] times one core's adder, which a neighbour on this
/// shared host cannot slow down; a neighbour that fills the L3 cache or
/// the memory bus can, and the renderer's hit lists (a band's outgrow the
/// L2 cache) feel it. Session 22 saw level 8 take 1.75× its quiet time
/// with the add probe at 0.94 of its quiet reading; over 400 level-8
/// frames, each after a short load chain, frame time followed the loads'
/// latency (correlation 0.38) and not the additions' (0.05; BENCHMARKS.md
/// "Session 22"). So the bench prints both. It is an indicator, not a
/// correction: a burst may fall between the probes and a row.
///
/// The bench frees the chain's 4 MiB before it resets a row's peak memory
/// mark, and takes the second probe after it has read the peak.
pub fn memory_probe() -> f64 {
    let next = probe_cycle(MEMORY_PROBE_BYTES / std::mem::size_of::<u32>());
    let mut at = 0usize;
    let times = (0..MEMORY_PROBE_CHAINS)
        .map(|_| {
            let started = Instant::now();
            for _ in 0..MEMORY_PROBE_LOADS {
                at = next[std::hint::black_box(at)] as usize;
            }
            started.elapsed().as_secs_f64()
        })
        .collect();
    std::hint::black_box(at);
    median(times) / MEMORY_PROBE_LOADS as f64 * 1e9
}

/// The [`memory_probe`]'s chain over `n` slots: `next[i]` is the slot
/// read after slot `i`, all `n` in one cycle (Sattolo's shuffle, from a
/// fixed seed, so every run walks the same order). No prefetcher can guess
/// the next address, and each load waits for the last.
fn probe_cycle(n: usize) -> Vec<u32> {
    let mut next: Vec<u32> = (0..n as u32).collect();
    let mut random = cloudslice_render::xorshift(0x9e37_79b9_7f4a_7c15);
    for i in (1..n).rev() {
        // A partner `j < i` (never `i` itself) is what makes the
        // permutation a single cycle.
        next.swap(i, (random() % i as u64) as usize);
    }
    next
}

/// Timed chains of one [`memory_probe`], of which it takes the median:
/// contention comes in bursts, which the best of them would hide.
const MEMORY_PROBE_CHAINS: usize = 5;

/// Peak resident set size of this process since the last reset, MiB.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Resets the peak-RSS mark to the current RSS (Linux ≥ 4.0).
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Median of a non-empty list.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One scene to measure.
struct Case {
    name: String,
    config: Config,
    algorithm: Algorithm,
    threads: usize,
    /// Fast renderer's exact occlusion culling (off only to show what it buys).
    occlusion: bool,
    must_ms: Option<f64>,
    aim_ms: Option<f64>,
}

/// Renders `case` once for warm-up and `runs` times timed (after
/// `trial_pairs` pairs of trial frames, [`BenchArgs::trial_pairs`]).
fn measure(
    case: &Case,
    runs: usize,
    isa: Isa,
    trial_pairs: usize,
) -> Result<(Measurement, FrameBuffer)> {
    let cfg = &case.config;
    cfg.validate().context("bench config")?;
    let scene = cfg.scene();
    let renderer = Renderer::new(case.algorithm, case.threads)?
        .with_fast_options(FastOptions {
            band_width: cfg.render.band_width,
            occlusion: case.occlusion,
        })
        .with_isa(isa);
    // Before the peak memory mark is reset: the probe's chain is freed.
    let memory_probe_ns = memory_probe();
    reset_peak_rss();
    let speed_probe = speed_probe();
    let frame = scene.frame(cfg.camera_pose(), 0.0);
    // One buffer for all runs, as a real-time loop renders (issue 4: frame
    // render only).
    let (mut fb, mut stats): (_, RenderStats) = renderer.render(&frame);
    // Only the fast renderer reads the switch.
    if trial_pairs > 0 && matches!(case.algorithm, Algorithm::Fast) {
        trial(&case.name, trial_pairs, &renderer, &frame, &mut fb);
    }
    let mut times = Vec::with_capacity(runs);
    let mut shares = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t0 = Instant::now();
        stats = renderer.render_into(&frame, &mut fb);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        shares.push(stats.composite_share());
    }
    let pixels = (cfg.image.width as f64) * (cfg.image.height as f64);
    // Read before the second memory probe allocates its chain.
    let peak_rss_mib = peak_rss_mib().unwrap_or(f64::NAN);
    // Bursts of contention last seconds: the slower of the probes before
    // and after the runs.
    let memory_probe_ns = memory_probe_ns.max(memory_probe());
    let m = Measurement {
        name: case.name.clone(),
        level: cfg.cloud.levels,
        threads: renderer.threads(),
        width: cfg.image.width,
        height: cfg.image.height,
        algorithm: case.algorithm.name(),
        isa: renderer.isa().build_name(),
        cpu: crate::cpu::description(),
        target_cpu: crate::cpu::TARGET_CPU,
        profile: crate::cpu::PROFILE,
        lod_pixel_fraction: cfg.render.lod_pixel_fraction,
        median_ms: median(times.clone()),
        min_ms: times.iter().copied().fold(f64::INFINITY, f64::min),
        max_ms: times.iter().copied().fold(0.0, f64::max),
        runs,
        hits_per_pixel: stats.hits_composited as f64 / pixels,
        hits_computed: stats.hits_computed,
        hits_composited: stats.hits_composited,
        spheres_tested: stats.spheres_tested,
        peak_rss_mib,
        must_ms: case.must_ms,
        aim_ms: case.aim_ms,
        mean_abs_delta_alpha: None,
        p99_abs_delta_alpha: None,
        speed_probe,
        memory_probe_ns,
        composite_share: median(shares),
    };
    Ok((m, fb))
}

/// The trial of [`BenchArgs::trial_pairs`]: `pairs` pairs of
/// frames of `frame` into `fb`, one with [`crate::fast::TRIAL`] off (A)
/// and one with it on (B), the first of each pair alternating; prints
/// both medians and the median of the pairs' B/A to stderr, and leaves
/// the switch off.
fn trial(name: &str, pairs: usize, renderer: &Renderer, frame: &FrameSetup, fb: &mut FrameBuffer) {
    use std::sync::atomic::Ordering::Relaxed;
    let (mut a, mut b, mut ratios) = (vec![], vec![], vec![]);
    for i in 0..pairs {
        let mut pair = [0.0; 2];
        for k in 0..2 {
            let on = (i + k) % 2;
            crate::fast::TRIAL.store(on == 1, Relaxed);
            let t0 = Instant::now();
            renderer.render_into(frame, fb);
            pair[on] = t0.elapsed().as_secs_f64() * 1e3;
        }
        a.push(pair[0]);
        b.push(pair[1]);
        ratios.push(pair[1] / pair[0]);
    }
    crate::fast::TRIAL.store(false, Relaxed);
    eprintln!(
        "trial {} ({} thread(s), {} pairs): off {:.3} ms, on {:.3} ms, median(on/off) {:.4}",
        name,
        renderer.threads(),
        pairs,
        median(a),
        median(b),
        median(ratios)
    );
}

/// Mean and 99th percentile of |ΔA| between two frames of one size.
pub fn alpha_error(a: &FrameBuffer, b: &FrameBuffer) -> (f64, f64) {
    let mut d: Vec<f64> = a
        .rgba()
        .iter()
        .zip(b.rgba())
        .map(|(x, y)| (x[3] - y[3]).abs() as f64)
        .collect();
    let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
    d.sort_by(f64::total_cmp);
    let p99 = d
        .get(((d.len() as f64 * 0.99) as usize).min(d.len().saturating_sub(1)))
        .copied()
        .unwrap_or(0.0);
    (mean, p99)
}

/// Runs `cloudslice bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs = 0: allowed 1 or more");
    }
    // The report on standard output; a reader that stops early does not
    // stop the measurements or the JSON (`crate::stdout::ReportLines`).
    let mut out = ReportLines::default();
    out.line(format_args!(
        "hot loops: {} build; compiled for target-cpu {}, profile guidance {}; cpu: {}",
        args.isa.build_name(),
        crate::cpu::TARGET_CPU,
        crate::cpu::PROFILE,
        crate::cpu::description()
    ));
    let loaded = args.config.load()?;
    let base = loaded.config;
    let mut results = Vec::new();
    match args.preset {
        Preset::Table1 => {
            for &level in &args.levels {
                for &threads in &args.threads {
                    for &algorithm in &args.algorithms {
                        let algorithm = Algorithm::from(algorithm);
                        let mut config = base.clone();
                        config.cloud.levels = level;
                        let case = Case {
                            name: format!("level {level}"),
                            config,
                            algorithm,
                            threads,
                            occlusion: true,
                            must_ms: None,
                            aim_ms: None,
                        };
                        eprintln!(
                            "measuring level {level}, {threads} thread(s), {}",
                            algorithm.name()
                        );
                        results.push(measure(&case, args.runs, args.isa, args.trial_pairs)?.0);
                    }
                }
            }
            print_table1(&results, &mut out);
        }
        Preset::Realtime => {
            results = realtime(&base, args)?;
            print_realtime(&results, &mut out);
        }
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&results)?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(out.finish()?)
}

/// The realtime preset's rows (issue 4's table).
fn realtime(base: &Config, args: &BenchArgs) -> Result<Vec<Measurement>> {
    let with = |level: u32, w: u32, h: u32, lod: Option<f64>| {
        let mut c = base.clone();
        c.cloud.levels = level;
        c.image.width = w;
        c.image.height = h;
        c.render.lod_pixel_fraction = lod;
        c
    };
    // A row; `targets` are issue 4's (must, aim) in ms, if it has any.
    let case = |name: &str, config: Config, algorithm, threads, targets: Option<(f64, f64)>| Case {
        name: name.to_string(),
        config,
        algorithm,
        threads,
        occlusion: true,
        must_ms: targets.map(|t| t.0),
        aim_ms: targets.map(|t| t.1),
    };
    let fast = Algorithm::Fast;
    let rows = vec![
        case(
            "level 6, 800x600",
            with(6, 800, 600, None),
            fast,
            2,
            Some((4.0, 2.0)),
        ),
        case(
            "level 8, 800x600",
            with(8, 800, 600, None),
            fast,
            2,
            Some((1000.0 / 60.0, 8.0)),
        ),
        case(
            "level 8, 800x600",
            with(8, 800, 600, None),
            fast,
            1,
            Some((33.0, 16.0)),
        ),
        case(
            "level 10 exact, 800x600",
            with(10, 800, 600, None),
            fast,
            2,
            Some((50.0, 25.0)),
        ),
        case(
            "level 10 LOD, 800x600",
            with(10, 800, 600, Some(args.lod_fraction)),
            fast,
            2,
            Some((1000.0 / 60.0, 10.0)),
        ),
        case(
            "level 8, 1920x1080",
            with(8, 1920, 1080, None),
            fast,
            2,
            Some((50.0, 25.0)),
        ),
    ];
    let mut out = Vec::new();
    let mut exact10 = None;
    for row in rows {
        eprintln!("measuring {}, {} thread(s)", row.name, row.threads);
        let (mut m, fb) = measure(&row, args.runs, args.isa, args.trial_pairs)?;
        if row.config.cloud.levels == 10 && row.config.render.lod_pixel_fraction.is_none() {
            exact10 = Some(fb);
        } else if let (Some(_), Some(exact)) = (row.config.render.lod_pixel_fraction, &exact10) {
            let (mean, p99) = alpha_error(&fb, exact);
            m.mean_abs_delta_alpha = Some(mean);
            m.p99_abs_delta_alpha = Some(p99);
        }
        out.push(m);
    }
    // LOD accuracy at level 8 from twice the distance (issue 4).
    let mut far = with(8, 800, 600, None);
    far.camera.position = [
        2.0 * base.camera.position[0],
        2.0 * base.camera.position[1],
        2.0 * base.camera.position[2],
    ];
    let exact_far = measure(
        &case("level 8 exact, 2x distance", far.clone(), fast, 2, None),
        args.runs,
        args.isa,
        args.trial_pairs,
    )?;
    far.render.lod_pixel_fraction = Some(args.lod_fraction);
    let (mut lod_far, fb) = measure(
        &case("level 8 LOD, 2x distance", far, fast, 2, None),
        args.runs,
        args.isa,
        args.trial_pairs,
    )?;
    let (mean, p99) = alpha_error(&fb, &exact_far.1);
    lod_far.mean_abs_delta_alpha = Some(mean);
    lod_far.p99_abs_delta_alpha = Some(p99);
    out.push(exact_far.0);
    out.push(lod_far);
    // What exact occlusion culling buys: the paper's way, every hit computed
    // and sorted (same image).
    let full = Case {
        occlusion: false,
        ..case(
            "level 8, no occlusion",
            with(8, 800, 600, None),
            fast,
            2,
            None,
        )
    };
    eprintln!("measuring level 8 without occlusion culling, 2 thread(s)");
    out.push(measure(&full, args.runs, args.isa, args.trial_pairs)?.0);
    // Fast ÷ classic at level 8, same threads.
    for threads in [1, 2] {
        let classic = case(
            "level 8 classic",
            with(8, 800, 600, None),
            Algorithm::Classic,
            threads,
            None,
        );
        eprintln!("measuring level 8 classic, {threads} thread(s)");
        out.push(measure(&classic, args.runs.min(3), args.isa, 0)?.0);
    }
    Ok(out)
}

/// Prints the table1 preset in the shape of the seed's Table 1.
fn print_table1(results: &[Measurement], out: &mut ReportLines) {
    out.line(format_args!(
        "{:>5} {:>10} {:>3} {:>8} | {:>10} {:>10} {:>10} {:>8} | {:>10} {:>8} | {:>8} {:>12} {:>12} {:>8} | {:>5} {:>6}",
        "level", "spheres", "thr", "algo", "median ms", "min ms", "max ms", "speed-up", "paper ms", "paper x", "hits/px", "hits", "tested", "peak MiB", "probe", "mem ns"
    ));
    for m in results {
        let paper = PAPER_TABLE1.iter().find(|p| p.0 == m.level);
        let classic = results
            .iter()
            .find(|c| c.level == m.level && c.threads == m.threads && c.algorithm == "classic");
        // Classic ÷ this row, "-" when classic was not measured.
        let speedup = classic
            .map(|c| format!("{:.1}", c.median_ms / m.median_ms))
            .unwrap_or_else(|| "-".to_string());
        let (paper_ms, paper_x) = match paper {
            Some(&(_, classic_ms, fast_ms)) if m.algorithm == "fast" => (
                format!("{fast_ms:.0}"),
                format!("{:.1}", classic_ms / fast_ms),
            ),
            Some(&(_, classic_ms, _)) => (format!("{classic_ms:.0}"), "1.0".to_string()),
            None => ("-".to_string(), "-".to_string()),
        };
        out.line(format_args!(
            "{:>5} {:>10} {:>3} {:>8} | {:>10.2} {:>10.2} {:>10.2} {:>8} | {:>10} {:>8} | {:>8.2} {:>12} {:>12} {:>8.1} | {:>5.2} {:>6.1}",
            m.level,
            5u64.pow(m.level),
            m.threads,
            m.algorithm,
            m.median_ms,
            m.min_ms,
            m.max_ms,
            speedup,
            paper_ms,
            paper_x,
            m.hits_per_pixel,
            m.hits_computed,
            m.spheres_tested,
            m.peak_rss_mib,
            m.speed_probe,
            m.memory_probe_ns
        ));
    }
    print_probe_note(results, out);
}

/// Says what the host probes read, and warns when they disagree: then the
/// host changed speed between rows and their times do not compare.
fn print_probe_note(results: &[Measurement], out: &mut ReportLines) {
    if results.is_empty() {
        return;
    }
    let range = |probe: fn(&Measurement) -> f64| {
        let values = results.iter().map(probe);
        let lo = values.clone().fold(f64::INFINITY, f64::min);
        (lo, values.fold(0.0, f64::max))
    };
    let (lo, hi) = range(|m| m.speed_probe);
    out.line(format_args!("host speed probe: {lo:.2} to {hi:.2} G dependent additions/s before the rows (probe column)"));
    if lo < 0.9 * hi {
        out.line(format_args!(
            "warning: the host's speed changed by {:.0}% during the bench; compare rows only where the probes agree",
            100.0 * (1.0 - lo / hi)
        ));
    }
    let (lo, hi) = range(|m| m.memory_probe_ns);
    out.line(format_args!(
        "host memory probe: {lo:.1} to {hi:.1} ns a dependent load over {} MiB around the rows (mem ns column)",
        MEMORY_PROBE_BYTES >> 20
    ));
    if hi > MEMORY_SLOWER * lo {
        out.line(format_args!(
            "warning: the host's shared caches slowed by {:.0}% during the bench (a busy neighbour); compare rows only where the memory probes agree",
            100.0 * (hi / lo - 1.0)
        ));
    }
}

/// How much slower the slowest [`memory_probe`] of a bench may read than
/// the fastest before the bench warns: loads vary more than additions on
/// a quiet host.
const MEMORY_SLOWER: f64 = 1.25;

/// Prints the realtime preset with must/aim beside each value.
fn print_realtime(results: &[Measurement], out: &mut ReportLines) {
    out.line(format_args!(
        "{:<28} {:>3} {:>10} {:>8} {:>8} {:>6} | {:>8} {:>11} {:>11} {:>11} {:>8} | {:>9} {:>9} | {:>5} {:>6}",
        "scene",
        "thr",
        "median ms",
        "must",
        "aim",
        "",
        "hits/px",
        "tested",
        "computed",
        "composited",
        "peak MiB",
        "mean|dA|",
        "p99|dA|",
        "probe",
        "mem ns"
    ));
    for m in results {
        let verdict = match (m.must_ms, m.aim_ms) {
            (Some(must), Some(aim)) if m.median_ms <= aim => {
                format!("{:>8.1} {:>8.1} {:>6}", must, aim, "AIM")
            }
            (Some(must), Some(aim)) if m.median_ms <= must => {
                format!("{:>8.1} {:>8.1} {:>6}", must, aim, "MUST")
            }
            (Some(must), Some(aim)) => format!("{:>8.1} {:>8.1} {:>6}", must, aim, "MISS"),
            _ => format!("{:>8} {:>8} {:>6}", "-", "-", ""),
        };
        let err = |x: Option<f64>| {
            x.map(|v| format!("{v:.5}"))
                .unwrap_or_else(|| "-".to_string())
        };
        out.line(format_args!(
            "{:<28} {:>3} {:>10.2} {} | {:>8.2} {:>11} {:>11} {:>11} {:>8.1} | {:>9} {:>9} | {:>5.2} {:>6.1}",
            format!("{} {}", m.name, m.algorithm),
            m.threads,
            m.median_ms,
            verdict,
            m.hits_per_pixel,
            m.spheres_tested,
            m.hits_computed,
            m.hits_composited,
            m.peak_rss_mib,
            err(m.mean_abs_delta_alpha),
            err(m.p99_abs_delta_alpha),
            m.speed_probe,
            m.memory_probe_ns
        ));
    }
    print_probe_note(results, out);
    // Memory target and the fast ÷ classic ratio.
    if let Some(m) = results
        .iter()
        .find(|m| m.level == 10 && m.lod_pixel_fraction.is_none())
    {
        let v = if m.peak_rss_mib <= 64.0 {
            "AIM"
        } else if m.peak_rss_mib <= 256.0 {
            "MUST"
        } else {
            "MISS"
        };
        out.line(format_args!(
            "peak memory, level 10 exact, 2 threads: {:.1} MiB (must 256, aim 64) {v}",
            m.peak_rss_mib
        ));
    }
    for threads in [1, 2] {
        let fast = results.iter().find(|m| {
            m.level == 8
                && m.width == 800
                && m.algorithm == "fast"
                && m.threads == threads
                && m.must_ms.is_some()
        });
        let classic = results
            .iter()
            .find(|m| m.level == 8 && m.algorithm == "classic" && m.threads == threads);
        if let (Some(f), Some(c)) = (fast, classic) {
            let x = c.median_ms / f.median_ms;
            let v = if x >= 30.0 {
                "AIM"
            } else if x >= 10.0 {
                "MUST"
            } else {
                "MISS"
            };
            out.line(format_args!(
                "fast / classic, level 8, {threads} thread(s): {x:.1}x (must 10, aim 30) {v}"
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    /// The memory probe's chain visits every slot once before it closes,
    /// for sizes from one slot up, and the probe reads a latency of a
    /// memory load's size (neither a folded loop's nor a page fault's).
    #[test]
    fn memory_probe_walks_one_cycle_and_reads_a_plausible_latency() {
        for n in [1, 2, 3, 10, 1000] {
            let next = probe_cycle(n);
            let mut seen = vec![false; n];
            let mut at = 0;
            for _ in 0..n {
                assert!(!seen[at], "slot {at} of {n} visited twice");
                seen[at] = true;
                at = next[at] as usize;
            }
            assert_eq!(at, 0, "the walk over {n} slots closes");
            assert!(seen.iter().all(|&s| s));
        }
        let ns = memory_probe();
        assert!((0.1..10_000.0).contains(&ns), "probe read {ns} ns a load");
    }

    /// The probe times real work: a chain of 20 M dependent additions
    /// cannot be folded away (a folded loop would read thousands), so it
    /// reads a rate of a clock's size.
    #[test]
    fn clock_probe_reads_a_plausible_clock() {
        let a = speed_probe();
        assert!((0.01..10.0).contains(&a), "probe read {a} G additions/s");
    }

    #[test]
    fn peak_memory_is_readable() {
        reset_peak_rss();
        let v = peak_rss_mib().expect("VmHWM in /proc/self/status");
        assert!(v > 0.0);
    }
}
