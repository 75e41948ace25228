//! The classic algorithm (the seed's baseline, SPEC section 5 last
//! paragraph): every pixel's ray is traced on its own through the tree, a
//! parametric ray–sphere test against each sphere's bound pruning its
//! subtree on a miss; the rendered spheres met are sorted and composited
//! exactly as the fast algorithm does.
//!
//! It gets the same care as the fast one (shared hit record and compositor,
//! per-thread scratch reused across pixels, rows pulled by one task per
//! thread as the fast renderer pulls its bands) so that the
//! speed ratio measures the algorithms.

use crate::composite::{chord, composite_sorted, make_hit, FrameBuffer, Hit};
use crate::cpu::Isa;
use crate::model::Sphere;
use crate::render::Workers;
use crate::scene::{FrameSetup, RenderStats};

/// Per-thread scratch of the classic tracer.
#[derive(Default)]
struct Scratch {
    stack: Vec<(usize, Sphere)>,
    hits: Vec<Hit>,
}

/// Renders one frame with the classic per-ray tracer on the threads
/// `workers` names into `fb` (reshaped to the image; every pixel
/// overwritten). Rows are the parallel unit, pulled in order by one task
/// per thread.
pub fn render_into(
    frame: &FrameSetup,
    isa: Isa,
    workers: Workers,
    fb: &mut FrameBuffer,
) -> RenderStats {
    let proj = &frame.scene.projection;
    let (w, h) = (proj.width, proj.height);
    fb.reshape(w, h);
    // Rows in order, one at a time to each thread (`render::pull_each`,
    // as the fast renderer's bands): rows through the cloud cost orders of
    // magnitude more than rows of sky.
    let (rgba, depth) = fb.pixels_mut();
    let rows: Vec<_> = rgba
        .chunks_mut(w as usize)
        .zip(depth.chunks_mut(w as usize))
        .enumerate()
        .collect();
    crate::render::pull_each(
        rows,
        workers,
        Scratch::default,
        |scratch, (j, (rgba_row, depth_row))| {
            render_row(frame, isa, j as u32, scratch, rgba_row, depth_row)
        },
    )
}

/// Renders image row `j`: [`render_row_body`] built for x86-64-v3 when the
/// CPU has it and `isa` allows, as the fast renderer's bands are (the same care for both,
/// so that their ratio measures the algorithms), else for the baseline.
fn render_row(
    frame: &FrameSetup,
    isa: Isa,
    j: u32,
    scratch: &mut Scratch,
    rgba_row: &mut [[f32; 4]],
    depth_row: &mut [f32],
) -> RenderStats {
    #[cfg(target_arch = "x86_64")]
    if isa.wide() {
        // SAFETY: `render_row_v3` only differs from the baseline in the
        // instructions it may use, and `Isa::wide` has just checked at
        // run time that this CPU has every feature it is compiled for.
        return unsafe { render_row_v3(frame, j, scratch, rgba_row, depth_row) };
    }
    render_row_body(frame, j, scratch, rgba_row, depth_row)
}

/// [`render_row_body`] compiled for x86-64-v3; the same image bit for bit
/// (see `fast::render_band_v3`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
fn render_row_v3(
    frame: &FrameSetup,
    j: u32,
    scratch: &mut Scratch,
    rgba_row: &mut [[f32; 4]],
    depth_row: &mut [f32],
) -> RenderStats {
    render_row_body(frame, j, scratch, rgba_row, depth_row)
}

/// Traces every pixel of row `j` (inlined into each build of
/// [`render_row`]).
#[inline(always)]
fn render_row_body(
    frame: &FrameSetup,
    j: u32,
    scratch: &mut Scratch,
    rgba_row: &mut [[f32; 4]],
    depth_row: &mut [f32],
) -> RenderStats {
    let mut stats = RenderStats::default();
    let row = std::time::Instant::now();
    for (i, (px, z)) in rgba_row.iter_mut().zip(depth_row.iter_mut()).enumerate() {
        (*px, *z) = trace_pixel(frame, i as u32, j, scratch, &mut stats);
    }
    // The row's time less its compositing is its tracing.
    stats.descend_ns = (row.elapsed().as_nanos() as u64).saturating_sub(stats.composite_ns);
    stats
}

/// Traces the ray of pixel (i, j).
#[inline(always)]
fn trace_pixel(
    frame: &FrameSetup,
    i: u32,
    j: u32,
    scratch: &mut Scratch,
    stats: &mut RenderStats,
) -> ([f32; 4], f32) {
    let dir = frame.scene.projection.ray_direction(i, j);
    let dir_sun = dir.dot(frame.sun_camera);
    scratch.hits.clear();
    for (ci, cloud) in frame.clouds.iter().enumerate() {
        scratch.stack.push((ci, cloud.root));
    }
    while let Some((ci, s)) = scratch.stack.pop() {
        stats.spheres_tested += 1;
        let c = s.center;
        // Distance along the ray to the point nearest the centre.
        let p = c.dot(dir);
        // Squared centre-to-ray distance from the perpendicular itself
        // (no cancellation of |c|² − p²).
        let h2 = (c - dir * p).length_squared();
        let bound = s.bound();
        // The ray misses the bound, or the bound is wholly behind the eye:
        // prune the whole subtree.
        if h2 >= bound * bound || p + bound <= 0.0 {
            continue;
        }
        if frame.is_leaf(ci, &s) {
            let s = frame.leaf_sphere(ci, &s);
            let c = s.center;
            let r2 = s.radius * s.radius;
            let q = c.length_squared() - r2;
            if let Some((entry, length)) = chord(p, h2, q, r2) {
                stats.hits_computed += 1;
                // The fast renderer's arithmetic: 1/r once, then products
                // (`make_hit`).
                let inv_r = 1.0 / s.radius;
                let cos_sun = (entry * dir_sun - c.dot(frame.sun_camera)) * inv_r;
                let sigma = frame.clouds[ci].sigma_by_level[s.level as usize];
                scratch
                    .hits
                    .push(make_hit(entry, length, h2, inv_r, sigma, cos_sun));
            }
        } else {
            for child in frame.children(ci, &s) {
                scratch.stack.push((ci, child));
            }
        }
    }
    let min_t = frame.scene.options.min_transmittance;
    let composite = std::time::Instant::now();
    let (acc, used) = composite_sorted(&mut scratch.hits, &frame.scene.shading, min_t);
    stats.composite_ns += composite.elapsed().as_nanos() as u64;
    stats.hits_composited += used;
    acc.resolve()
}
