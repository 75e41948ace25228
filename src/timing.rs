//! Per-frame timing against the real-time budget (issue 3, item 5):
//! `timing.csv` (a row a frame, a column a stage), `timing.json` (the
//! summary) and `timing.png` (frame time against frame number with the
//! budget as a line, and a histogram).
//!
//! Stage columns, honestly: the fast renderer interleaves classification
//! and intersection in one front-to-back descent (occlusion culling needs
//! each pixel's hits while it descends), so they cannot be timed apart
//! without changing the algorithm: `descend_ms` is the two together, and
//! `composite_ms` the compositing of the hit lists and the frame assembly;
//! they split `render_ms` (the render call's wall time) by their shares of
//! the renderer's CPU time ([`crate::scene::RenderStats::composite_share`]). Each output has its own column
//! (`exr_ms`, `png_ms`, `video_ms`: encoding plus writing or piping).
//! `frame_ms = render_ms + Σ output ms` is the work the frame cost on the
//! critical path (queue waits excluded) and is what the budget is checked
//! against; `latency_ms` is from the job's creation to its last output
//! written (queue waits included). In real-time mode `lateness_ms` is how
//! far past its slot's end (`scheduled + 1/fps`) the frame's render
//! finished, 0 when on time.

use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// The timing of one rendered frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameTiming {
    /// Frame number (as in file names).
    pub frame: u64,
    /// Scene time, seconds.
    pub time: f64,
    /// Render call: classification + intersection + compositing (fused).
    pub render_ms: f64,
    /// EXR encode + atomic write, if written.
    pub exr_ms: Option<f64>,
    /// PNG encode + write, if written.
    pub png_ms: Option<f64>,
    /// Over-sky + sRGB conversion + pipe to ffmpeg, if a video is written.
    pub video_ms: Option<f64>,
    /// `render_ms` plus every output's ms: checked against the budget.
    pub frame_ms: f64,
    /// From job creation to the last output written, ms.
    pub latency_ms: f64,
    /// Real-time mode: how late the render finished past its slot, ms.
    pub lateness_ms: Option<f64>,
    /// The renderer's work counters for this frame.
    pub stats: crate::scene::RenderStats,
}

impl FrameTiming {
    /// The compositing stage's part of `render_ms`.
    pub fn composite_ms(&self) -> f64 {
        self.render_ms * self.stats.composite_share()
    }

    /// The descent's part (classification + intersection) of `render_ms`.
    pub fn descend_ms(&self) -> f64 {
        self.render_ms - self.composite_ms()
    }

    /// Whether the frame took longer than `budget_ms`.
    pub fn over(&self, budget_ms: f64) -> bool {
        self.frame_ms > budget_ms
    }
}

/// How frames were started.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RealtimeMode {
    /// As fast as possible.
    Off,
    /// On the 1/fps clock; late frames are counted.
    Clock,
    /// On the clock, skipping frames whose slot has passed.
    Drop,
}

/// Order statistics of one column.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Mean.
    pub mean: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// The nearest-rank percentile `p` (0–100) of sorted values.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

impl Stats {
    /// Statistics of `values` (zeros when empty).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().collect();
        if v.is_empty() {
            return Stats::default();
        }
        v.sort_by(f64::total_cmp);
        Stats {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            p50: percentile(&v, 50.0),
            p95: percentile(&v, 95.0),
            p99: percentile(&v, 99.0),
            max: v[v.len() - 1],
        }
    }
}

/// The summary written to `timing.json` and printed at the end.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Frames rendered and written.
    pub frames: usize,
    /// Mean `frame_ms`.
    pub mean: f64,
    /// Median `frame_ms`.
    pub p50: f64,
    /// 95th percentile of `frame_ms`.
    pub p95: f64,
    /// 99th percentile of `frame_ms`.
    pub p99: f64,
    /// Largest `frame_ms`.
    pub max: f64,
    /// The budget, ms.
    pub budget_ms: f64,
    /// Frames whose `frame_ms` exceeded the budget.
    pub frames_over_budget: usize,
    /// Their share of `frames`, 0–1.
    pub over_budget_share: f64,
    /// Longest run of consecutive over-budget frames.
    pub longest_overrun_run: usize,
    /// Frames written per second of wall time, over the whole run.
    pub sustained_fps: f64,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
    /// `render_ms` statistics (classification + intersection + compositing).
    pub render_ms: Stats,
    /// `descend_ms` statistics (classification + intersection, interleaved).
    pub descend_ms: Stats,
    /// `composite_ms` statistics.
    pub composite_ms: Stats,
    /// `latency_ms` statistics.
    pub latency_ms: Stats,
    /// Per-output statistics, by output name.
    pub outputs: Vec<(String, Stats)>,
    /// Real-time mode.
    pub realtime: RealtimeMode,
    /// Real-time: frames whose render finished past their slot.
    pub late_frames: usize,
    /// Real-time: lateness statistics of all rendered frames (ms).
    pub lateness_ms: Option<Stats>,
    /// Real-time drop: frames skipped to catch up with the clock.
    pub dropped_frames: Vec<u64>,
    /// Frames skipped because `--resume` found them complete.
    pub resumed_frames: usize,
    /// The run stopped early (Ctrl-C or an error).
    pub interrupted: bool,
}

/// Everything measured in one run.
#[derive(Clone, Debug, Default)]
pub struct TimingLog {
    /// Rendered frames in frame order.
    pub frames: Vec<FrameTiming>,
    /// Frames dropped by `--realtime=drop`.
    pub dropped: Vec<u64>,
    /// Frames skipped by `--resume`.
    pub resumed: usize,
}

impl TimingLog {
    /// The summary against `budget_ms` over `wall_s` seconds of run.
    pub fn summary(
        &self,
        budget_ms: f64,
        wall_s: f64,
        realtime: RealtimeMode,
        interrupted: bool,
    ) -> Summary {
        let f = &self.frames;
        let total = Stats::of(f.iter().map(|x| x.frame_ms));
        let over = f.iter().filter(|x| x.over(budget_ms)).count();
        let mut run = 0;
        let mut longest = 0;
        for x in f {
            if x.over(budget_ms) {
                run += 1;
                longest = longest.max(run);
            } else {
                run = 0;
            }
        }
        let mut outputs = Vec::new();
        for (name, get) in [
            (
                "exr_ms",
                (|x: &FrameTiming| x.exr_ms) as fn(&FrameTiming) -> Option<f64>,
            ),
            ("png_ms", |x: &FrameTiming| x.png_ms),
            ("video_ms", |x: &FrameTiming| x.video_ms),
        ] {
            if f.iter().any(|x| get(x).is_some()) {
                outputs.push((name.to_string(), Stats::of(f.iter().filter_map(get))));
            }
        }
        let lateness = if realtime == RealtimeMode::Off {
            None
        } else {
            Some(Stats::of(f.iter().filter_map(|x| x.lateness_ms)))
        };
        Summary {
            frames: f.len(),
            mean: total.mean,
            p50: total.p50,
            p95: total.p95,
            p99: total.p99,
            max: total.max,
            budget_ms,
            frames_over_budget: over,
            over_budget_share: if f.is_empty() {
                0.0
            } else {
                over as f64 / f.len() as f64
            },
            longest_overrun_run: longest,
            sustained_fps: if wall_s > 0.0 {
                f.len() as f64 / wall_s
            } else {
                0.0
            },
            wall_s,
            render_ms: Stats::of(f.iter().map(|x| x.render_ms)),
            descend_ms: Stats::of(f.iter().map(|x| x.descend_ms())),
            composite_ms: Stats::of(f.iter().map(|x| x.composite_ms())),
            latency_ms: Stats::of(f.iter().map(|x| x.latency_ms)),
            outputs,
            realtime,
            late_frames: f
                .iter()
                .filter(|x| x.lateness_ms.is_some_and(|l| l > 0.0))
                .count(),
            lateness_ms: lateness,
            dropped_frames: self.dropped.clone(),
            resumed_frames: self.resumed,
            interrupted,
        }
    }

    /// `timing.csv`: a header, then a row a frame. Empty cells for outputs
    /// not written.
    pub fn write_csv(&self, path: &Path, budget_ms: f64) -> std::io::Result<()> {
        let mut s = String::from(
            "frame,time_s,render_ms,descend_ms,composite_ms,exr_ms,png_ms,video_ms,frame_ms,latency_ms,over_budget,lateness_ms,spheres_tested,hits_computed,hits_composited,subtrees_culled\n",
        );
        let opt = |v: Option<f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
        for x in &self.frames {
            s.push_str(&format!(
                "{},{:.6},{:.6},{:.6},{:.6},{},{},{},{:.6},{:.6},{},{},{},{},{},{}\n",
                x.frame,
                x.time,
                x.render_ms,
                x.descend_ms(),
                x.composite_ms(),
                opt(x.exr_ms),
                opt(x.png_ms),
                opt(x.video_ms),
                x.frame_ms,
                x.latency_ms,
                x.over(budget_ms) as u8,
                opt(x.lateness_ms),
                x.stats.spheres_tested,
                x.stats.hits_computed,
                x.stats.hits_composited,
                x.stats.subtrees_culled,
            ));
        }
        write_atomic(path, s.as_bytes())
    }
}

/// Writes `bytes` to `path` through a temporary file renamed into place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = atomic_write_file::AtomicWriteFile::open(path)?;
    f.write_all(bytes)?;
    f.commit()
}

impl Summary {
    /// `timing.json`, pretty-printed.
    pub fn write_json(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        write_atomic(path, text.as_bytes())
    }

    /// The human summary printed at the end of a run.
    pub fn text(&self) -> String {
        let mut s = format!(
            "timing: {} frames in {:.2} s, sustained {:.1} fps{}\n",
            self.frames,
            self.wall_s,
            self.sustained_fps,
            if self.interrupted {
                " (interrupted)"
            } else {
                ""
            }
        );
        s.push_str(&format!(
            "  frame ms (render + outputs): mean {:.2}  p50 {:.2}  p95 {:.2}  p99 {:.2}  max {:.2}\n",
            self.mean, self.p50, self.p95, self.p99, self.max
        ));
        let r = &self.render_ms;
        s.push_str(&format!(
            "  render ms: mean {:.2}  p50 {:.2}  p99 {:.2}  max {:.2}\n",
            r.mean, r.p50, r.p99, r.max
        ));
        for (name, st) in [
            ("descend (classify+intersect)", &self.descend_ms),
            ("composite", &self.composite_ms),
        ] {
            s.push_str(&format!(
                "    {name} ms: mean {:.2}  p50 {:.2}  p99 {:.2}  max {:.2}\n",
                st.mean, st.p50, st.p99, st.max
            ));
        }
        for (name, st) in &self.outputs {
            s.push_str(&format!(
                "  {name}: mean {:.2}  p50 {:.2}  p99 {:.2}  max {:.2}\n",
                st.mean, st.p50, st.p99, st.max
            ));
        }
        let l = &self.latency_ms;
        s.push_str(&format!(
            "  latency ms (job to written): mean {:.2}  p50 {:.2}  p99 {:.2}  max {:.2}\n",
            l.mean, l.p50, l.p99, l.max
        ));
        s.push_str(&format!(
            "  budget {:.2} ms: {} frames over ({:.1}%), longest run of overruns {}\n",
            self.budget_ms,
            self.frames_over_budget,
            self.over_budget_share * 100.0,
            self.longest_overrun_run
        ));
        if let Some(l) = &self.lateness_ms {
            s.push_str(&format!(
                "  real time ({:?}): {} late, lateness ms p50 {:.2}  p99 {:.2}  max {:.2}; {} dropped\n",
                self.realtime,
                self.late_frames,
                l.p50,
                l.p99,
                l.max,
                self.dropped_frames.len()
            ));
        }
        if self.resumed_frames > 0 {
            s.push_str(&format!(
                "  resumed: {} frames were already complete\n",
                self.resumed_frames
            ));
        }
        s
    }
}

/// Registers the embedded DejaVu Sans as plotters' "sans-serif" (once), so
/// the plot never depends on the system's fonts.
fn register_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        )
        .is_ok()
    })
}

/// Draws `timing.png`: frame time against frame number with the budget as
/// a red line (top), and the histogram of frame times (bottom).
pub fn write_plot(path: &Path, log: &TimingLog, budget_ms: f64) -> Result<(), String> {
    use plotters::prelude::*;
    if !register_font() {
        return Err("the embedded font could not be loaded".into());
    }
    let err = |e: &dyn std::fmt::Display| format!("cannot draw {}: {e}", path.display());
    // Draw into a buffer, then write atomically (plotters writes in place).
    let (w, h) = (1000u32, 760u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (top, bottom) = root.split_vertically(h * 55 / 100);
        let f = &log.frames;
        let first = f.first().map(|x| x.frame).unwrap_or(0);
        let last = f.last().map(|x| x.frame).unwrap_or(1).max(first + 1);
        let ymax = f.iter().map(|x| x.frame_ms).fold(budget_ms, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(&top)
            .caption("frame time (render + outputs)", ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(first as f64..last as f64, 0.0..ymax)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("frame")
            .y_desc("ms")
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(LineSeries::new(
                f.iter().map(|x| (x.frame as f64, x.render_ms)),
                &BLUE.mix(0.5),
            ))
            .map_err(|e| err(&e))?
            .label("render")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.mix(0.5)));
        chart
            .draw_series(LineSeries::new(
                f.iter().map(|x| (x.frame as f64, x.frame_ms)),
                &BLACK,
            ))
            .map_err(|e| err(&e))?
            .label("render + outputs")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        chart
            .draw_series(LineSeries::new(
                [(first as f64, budget_ms), (last as f64, budget_ms)],
                RED.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(format!("budget {budget_ms:.2} ms"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;

        // Histogram: 40 bins from 0 to ymax.
        let bins = 40usize;
        let width = ymax / bins as f64;
        let mut counts = vec![0u32; bins];
        for x in f {
            let b = ((x.frame_ms / width) as usize).min(bins - 1);
            counts[b] += 1;
        }
        let cmax = counts.iter().copied().max().unwrap_or(1).max(1);
        let mut hist = ChartBuilder::on(&bottom)
            .caption("histogram of frame times", ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..ymax, 0u32..cmax + cmax / 10 + 1)
            .map_err(|e| err(&e))?;
        hist.configure_mesh()
            .x_desc("ms")
            .y_desc("frames")
            .draw()
            .map_err(|e| err(&e))?;
        hist.draw_series(counts.iter().enumerate().map(|(k, &c)| {
            let x0 = k as f64 * width;
            Rectangle::new([(x0, 0), (x0 + width, c)], BLUE.mix(0.6).filled())
        }))
        .map_err(|e| err(&e))?;
        hist.draw_series(LineSeries::new(
            [(budget_ms, 0), (budget_ms, cmax)],
            RED.stroke_width(2),
        ))
        .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| err(&"buffer size"))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| err(&e))?;
    write_atomic(path, &png).map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ft(frame: u64, ms: f64) -> FrameTiming {
        FrameTiming {
            frame,
            time: frame as f64 / 60.0,
            render_ms: ms,
            exr_ms: Some(1.0),
            png_ms: None,
            video_ms: None,
            frame_ms: ms + 1.0,
            latency_ms: ms + 2.0,
            lateness_ms: None,
            stats: Default::default(),
        }
    }

    #[test]
    fn summary_counts_overruns() {
        let log = TimingLog {
            frames: [5.0, 20.0, 30.0, 5.0, 25.0, 25.0, 25.0, 1.0]
                .iter()
                .enumerate()
                .map(|(k, &ms)| ft(k as u64 + 1, ms))
                .collect(),
            ..Default::default()
        };
        let s = log.summary(16.0, 2.0, RealtimeMode::Off, false);
        assert_eq!(s.frames, 8);
        assert_eq!(s.frames_over_budget, 5);
        assert_eq!(s.longest_overrun_run, 3);
        assert_eq!(s.max, 31.0);
        assert_eq!(s.p50, 21.0);
        assert_eq!(s.sustained_fps, 4.0);
        assert_eq!(s.outputs.len(), 1);
        assert!(s.lateness_ms.is_none());
        assert!(s.text().contains("5 frames over"));
    }

    #[test]
    fn percentiles_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        assert_eq!(percentile(&v, 50.0), 50.0);
        assert_eq!(percentile(&v, 99.0), 99.0);
        assert_eq!(percentile(&v, 100.0), 100.0);
        assert_eq!(percentile(&[3.0], 95.0), 3.0);
    }

    #[test]
    fn plot_is_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let log = TimingLog {
            frames: (1..50).map(|k| ft(k, (k % 7) as f64 * 4.0)).collect(),
            ..Default::default()
        };
        let p = dir.path().join("timing.png");
        write_plot(&p, &log, 16.0).unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() > 1000);
        // Empty log: still a valid plot, no panic.
        write_plot(&p, &TimingLog::default(), 16.0).unwrap();
    }
}
