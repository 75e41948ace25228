//! The renderers of cloudslice: fast backward ray tracing of clouds built
//! from a hierarchy of spheres, by β/α-slice ray classification (Ostroushko
//! & Belous), and the classic per-ray baseline. `SPEC.md` sections are
//! cited throughout.
//!
//! The modules follow a frame's way: [`model`] (the cloud), [`camera`]
//! (frames of reference and projection), [`scene`] (what a frame renders),
//! [`fast`] and [`classic`] (the two algorithms: classification and
//! intersection), [`composite`] (hits and compositing), [`render`] (one
//! interface over both); [`lanes`] holds the fast renderer's per-run SIMD
//! tests and [`cpu`] which build of them runs.
//!
//! The `cloudslice` crate (configs, flight paths, the pipeline, outputs
//! and the CLI) re-exports every module under the same name.
#![warn(missing_docs)]

pub mod camera;
pub mod classic;
pub mod composite;
pub mod cpu;
pub mod fast;
pub mod lanes;
pub mod model;
pub mod render;
pub mod scene;

/// A xorshift64 generator seeded with `state` (non-zero): a fixed,
/// portable sequence of `u64` (the bench's memory probe, the unit tests).
pub fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

/// Helpers of the unit tests.
#[cfg(test)]
mod test_rng {
    /// Uniform numbers in [0, 1) from [`crate::xorshift`] seeded `seed`:
    /// its top 53 bits over 2⁵³.
    pub fn unit_numbers(seed: u64) -> impl FnMut() -> f64 {
        let mut bits = crate::xorshift(seed);
        move || (bits() >> 11) as f64 / (1u64 << 53) as f64
    }
}
