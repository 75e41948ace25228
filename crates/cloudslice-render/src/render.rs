//! The renderers behind one interface: a frame setup in, a [`FrameBuffer`]
//! and work counters out, on a thread pool of a chosen size.

use crate::composite::FrameBuffer;
use crate::cpu::Isa;
use crate::fast::{BandSchedule, FastOptions};
use crate::scene::{Algorithm, FrameSetup, RenderStats};
use std::sync::{Arc, Mutex, TryLockError};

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

/// A renderer of one algorithm on `threads` threads: the thread that asks
/// for a frame and a rayon pool of the others. Cheap to clone.
///
/// The caller renders as one of the threads rather than waiting for the
/// pool: a thread blocked on a frame was woken 18–22 µs after the frame's
/// last band, and the pool thread that started the frame 4–8 µs after
/// the call. Table1 level 6 on two threads: the threads' band times over
/// twice the caller's wall time went from 0.983 to 0.990 (BENCHMARKS.md,
/// "Session 18"). Clones
/// may render at the same time (the pipeline's render workers); one
/// caller at a time takes part, and the others' frames run on the pool
/// alone, so that no more than `threads` threads ever render.
#[derive(Clone)]
pub struct Renderer {
    algorithm: Algorithm,
    fast: FastOptions,
    /// The build of both algorithms' hot loops.
    isa: Isa,
    /// Render threads, the caller's included.
    threads: usize,
    /// The other `threads − 1` (none for one thread).
    pool: Option<Arc<rayon::ThreadPool>>,
    /// Held by the caller that renders as one of the threads.
    caller_turn: Arc<Mutex<()>>,
    /// Band costs of the last fast frame. A clone rendering at the same
    /// time finds it locked and schedules without history (no waiting).
    schedule: Arc<Mutex<BandSchedule>>,
}

impl Renderer {
    /// A renderer on `threads` threads (0 = one per core).
    pub fn new(algorithm: Algorithm, threads: usize) -> Result<Self, RenderError> {
        let threads = match threads {
            0 => std::thread::available_parallelism().map_or(1, usize::from),
            n => n,
        };
        let pool = if threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("cloudslice-render-{}", i + 1))
                .build()
                .map_err(|source| RenderError::ThreadPool { threads, source })?;
            Some(Arc::new(pool))
        } else {
            None
        };
        Ok(Renderer {
            algorithm,
            fast: FastOptions::default(),
            isa: Isa::Detect,
            threads,
            pool,
            caller_turn: Arc::default(),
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

    /// Render threads, the caller's included.
    pub fn threads(&self) -> usize {
        self.threads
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
        let mut render = |workers: Workers| match self.algorithm {
            Algorithm::Fast => {
                let (mut held, mut without) = (self.schedule.try_lock(), BandSchedule::default());
                let schedule = match &mut held {
                    Ok(schedule) => &mut **schedule,
                    Err(_) => &mut without,
                };
                crate::fast::render_into(frame, self.fast, self.isa, workers, fb, schedule)
            }
            Algorithm::Classic => crate::classic::render_into(frame, self.isa, workers, fb),
        };
        let Some(pool) = &self.pool else {
            // One thread: this one, one frame at a time.
            let _turn = self.caller_turn.lock().unwrap_or_else(|e| e.into_inner());
            return render(Workers::Caller);
        };
        let turn = match self.caller_turn.try_lock() {
            Ok(turn) => Some(turn),
            // A panic while a caller took part: the turn is free again.
            Err(TryLockError::Poisoned(turn)) => Some(turn.into_inner()),
            Err(TryLockError::WouldBlock) => None,
        };
        match turn {
            Some(_turn) => render(Workers::CallerAnd(pool)),
            // Another caller takes part: this frame on the pool alone.
            None => pool.install(move || render(Workers::Current)),
        }
    }
}

/// The threads that render a frame's units (`pull_each`).
#[derive(Clone, Copy)]
pub enum Workers<'a> {
    /// The calling thread alone.
    Caller,
    /// The calling thread and every thread of the pool.
    CallerAnd(&'a rayon::ThreadPool),
    /// The threads of the rayon pool the caller runs in (the global pool
    /// outside any), the caller waiting.
    Current,
}

/// Runs `work` on every item of `items` on the threads `workers` names, one
/// task per thread, each pulling the next item in `items`' order as soon
/// as it is done (greedy list scheduling: with the costliest items first
/// it is longest-first). Both renderers schedule this way, the fast one
/// its bands, the classic one its rows: their units differ in cost by
/// orders of magnitude, and rayon's halving split of an indexed iterator
/// balances them by count (it left the fast renderer ~15% short of two
/// cores, the classic one 1.4–1.6× over one thread instead of 1.9–2.0×).
/// `init` makes each task's scratch; the work counters are summed. The
/// image does not depend on which thread renders which item.
pub(crate) fn pull_each<T: Send, S>(
    items: Vec<T>,
    workers: Workers,
    init: impl Fn() -> S + Sync,
    work: impl Fn(&mut S, T) -> RenderStats + Sync,
) -> RenderStats {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let slots: Vec<Mutex<Option<T>>> = items.into_iter().map(|t| Mutex::new(Some(t))).collect();
    let next = AtomicUsize::new(0);
    let totals = Mutex::new(RenderStats::default());
    // One task: pull items until none is left.
    let task = || {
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
    };
    match workers {
        Workers::Caller => task(),
        Workers::CallerAnd(pool) => {
            let helpers = pool
                .current_num_threads()
                .min(slots.len().saturating_sub(1));
            let running = AtomicUsize::new(helpers);
            pool.in_place_scope(|scope| {
                for _ in 0..helpers {
                    scope.spawn(|_| {
                        task();
                        running.fetch_sub(1, Ordering::Release);
                    });
                }
                task();
                // The helpers are on their last items: wait for them
                // awake (a blocked thread takes ~20 µs to wake), for as
                // long as a short band takes at most, then asleep.
                let until = std::time::Instant::now() + std::time::Duration::from_micros(500);
                while running.load(Ordering::Acquire) > 0 && std::time::Instant::now() < until {
                    std::hint::spin_loop();
                }
            });
        }
        Workers::Current => rayon::scope(|scope| {
            for _ in 0..rayon::current_num_threads().min(slots.len()) {
                scope.spawn(|_| task());
            }
        }),
    }
    totals.into_inner().unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;

    /// Every way a frame's threads are made up renders the same image: the
    /// caller with the pool, the pool alone while another caller holds the
    /// turn, the caller alone on one thread, and the caller again after a
    /// panic left the turn poisoned; for both algorithms.
    #[test]
    fn every_make_up_of_threads_renders_one_image() {
        // Table1 at level 6, 200 × 150.
        let (scene, pose) = Scene::table1(6, 200, 150);
        let frame = scene.frame(pose, 0.0);
        for algorithm in [Algorithm::Fast, Algorithm::Classic] {
            let renderer = Renderer::new(algorithm, 2).unwrap();
            assert_eq!(renderer.threads(), 2);
            // The caller and one pool thread.
            assert_eq!(renderer.pool.as_ref().unwrap().current_num_threads(), 1);
            let (with_pool, _) = renderer.render(&frame);
            assert!(with_pool.rgba().iter().any(|p| p[3] > 0.0));
            let pool_alone = {
                let _held = renderer.caller_turn.lock().unwrap();
                renderer.render(&frame).0
            };
            assert!(pool_alone == with_pool, "{algorithm:?}: the pool alone");
            let one = Renderer::new(algorithm, 1).unwrap();
            assert!(one.pool.is_none());
            assert!(
                one.render(&frame).0 == with_pool,
                "{algorithm:?}: one thread"
            );
            let turn = Arc::clone(&renderer.caller_turn);
            let poisoned = std::thread::spawn(move || {
                let _held = turn.lock().unwrap();
                panic!("a render failed while taking part");
            })
            .join();
            assert!(poisoned.is_err() && renderer.caller_turn.is_poisoned());
            assert!(
                renderer.render(&frame).0 == with_pool,
                "{algorithm:?}: after a panic"
            );
        }
    }

    /// Clones rendering at the same time, from several threads, each get
    /// the lone render's image.
    #[test]
    fn clones_render_at_the_same_time() {
        // Table1 at level 6, 200 × 150.
        let (scene, pose) = Scene::table1(6, 200, 150);
        let frame = scene.frame(pose, 0.0);
        let renderer = Renderer::new(Algorithm::Fast, 2).unwrap();
        let (want, _) = renderer.render(&frame);
        std::thread::scope(|s| {
            for _ in 0..3 {
                let (renderer, frame, want) = (renderer.clone(), &frame, &want);
                s.spawn(move || {
                    let mut fb = FrameBuffer::new(0, 0);
                    for _ in 0..5 {
                        renderer.render_into(frame, &mut fb);
                        assert!(fb == *want);
                    }
                });
            }
        });
    }
}
