//! The renderers behind one interface: a frame setup in, a [`FrameBuffer`]
//! and work counters out, on a thread pool of a chosen size.

use crate::composite::FrameBuffer;
use crate::cpu::Isa;
use crate::fast::{BandSchedule, FastOptions};
use crate::scene::{Algorithm, FrameSetup, RenderStats};
use std::sync::{Arc, Mutex};

/// Error building a renderer.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The thread pool could not be created.
    #[error("cannot start {threads} render threads")]
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// Why not.
        #[source]
        source: rayon::ThreadPoolBuildError,
    },
}

/// A renderer of one algorithm on its own rayon pool. Cheap to clone.
#[derive(Clone)]
pub struct Renderer {
    algorithm: Algorithm,
    fast: FastOptions,
    /// The build of both algorithms' hot loops.
    isa: Isa,
    pool: Arc<rayon::ThreadPool>,
    /// Band costs of the last fast frame. A clone rendering at the same
    /// time finds it locked and schedules without history (no waiting).
    schedule: Arc<Mutex<BandSchedule>>,
}

impl Renderer {
    /// A renderer on `threads` threads (0 = one per core).
    pub fn new(algorithm: Algorithm, threads: usize) -> Result<Self, RenderError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("cloudslice-render-{i}"))
            .build()
            .map_err(|source| RenderError::ThreadPool { threads, source })?;
        Ok(Renderer {
            algorithm,
            fast: FastOptions::default(),
            isa: Isa::Detect,
            pool: Arc::new(pool),
            schedule: Arc::default(),
        })
    }

    /// The same renderer with other fast-algorithm tuning (image unchanged).
    pub fn with_fast_options(mut self, fast: FastOptions) -> Self {
        self.fast = fast;
        self
    }

    /// The same renderer running another build of both algorithms' hot
    /// loops (image unchanged; [`Isa`]).
    pub fn with_isa(mut self, isa: Isa) -> Self {
        self.isa = isa;
        self
    }

    /// The build of the hot loops this renderer runs, both algorithms.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// The algorithm.
    pub fn algorithm(&self) -> Algorithm {
        self.algorithm
    }

    /// Threads in the pool.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Renders one frame into a new buffer.
    pub fn render(&self, frame: &FrameSetup) -> (FrameBuffer, RenderStats) {
        let mut fb = FrameBuffer::new(0, 0);
        let stats = self.render_into(frame, &mut fb);
        (fb, stats)
    }

    /// Renders one frame into `fb`, reshaped to the image size; every pixel
    /// is overwritten, so a buffer can be reused from frame to frame (no
    /// fresh pages per frame; what a real-time loop does).
    pub fn render_into(&self, frame: &FrameSetup, fb: &mut FrameBuffer) -> RenderStats {
        self.pool.install(|| match self.algorithm {
            Algorithm::Fast => match self.schedule.try_lock() {
                Ok(mut schedule) => {
                    crate::fast::render_into(frame, self.fast, self.isa, fb, &mut schedule)
                }
                Err(_) => crate::fast::render_into(
                    frame,
                    self.fast,
                    self.isa,
                    fb,
                    &mut BandSchedule::default(),
                ),
            },
            Algorithm::Classic => crate::classic::render_into(frame, self.isa, fb),
        })
    }
}

/// Runs `work` on every item of `items` on the current rayon pool, one
/// task per thread, each pulling the next item in `items`' order as soon
/// as it is done (greedy list scheduling: with the costliest items first
/// it is longest-first). Both renderers schedule this way, the fast one
/// its bands, the classic one its rows: their units differ in cost by
/// orders of magnitude, and rayon's halving split of an indexed iterator
/// balances them by count (it left the fast renderer ~15% short of two
/// cores, the classic one 1.4–1.6× over one thread instead of 1.9–2.0×).
/// `init` makes each task's scratch; the work counters are summed.
pub(crate) fn pull_each<T: Send, S>(
    items: Vec<T>,
    init: impl Fn() -> S + Sync,
    work: impl Fn(&mut S, T) -> RenderStats + Sync,
) -> RenderStats {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let slots: Vec<Mutex<Option<T>>> = items.into_iter().map(|t| Mutex::new(Some(t))).collect();
    let next = AtomicUsize::new(0);
    let totals = Mutex::new(RenderStats::default());
    rayon::scope(|scope| {
        for _ in 0..rayon::current_num_threads().min(slots.len()) {
            scope.spawn(|_| {
                let mut scratch = init();
                let mut stats = RenderStats::default();
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(slot) = slots.get(k) else { break };
                    let Some(item) = slot.lock().unwrap().take() else {
                        continue;
                    };
                    stats += work(&mut scratch, item);
                }
                *totals.lock().unwrap() += stats;
            });
        }
    });
    totals.into_inner().unwrap()
}
