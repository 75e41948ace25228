//! cloudslice: fast backward ray tracing of clouds built from a hierarchy of
//! spheres, by β/α-slice ray classification (Ostroushko & Belous), streamed
//! as frame sequences. `SPEC.md` sections are cited throughout.
//!
//! The renderers are the crate `cloudslice-render`, re-exported here under
//! their module names: [`model`] (the cloud), [`camera`] (frames of
//! reference and projection), [`scene`] (what a frame renders), [`fast`]
//! and [`classic`] (the two algorithms: classification and intersection),
//! [`composite`] (hits and compositing), [`render`] (one interface over
//! both), [`lanes`] (the fast renderer's per-run SIMD tests). This crate
//! adds what turns frames into sequences: [`config`], [`path`] (the flight
//! path), [`pipeline`], [`output`], [`timing`], [`mod@bench`] and the [`cli`].
#![warn(missing_docs)]

pub use cloudslice_render::{camera, classic, composite, fast, lanes, model, render, scene};

pub mod bench;
pub mod cli;
pub mod config;
pub mod cpu;
pub mod frames;
pub mod output;
pub mod path;
pub mod pipeline;
pub mod stdout;
pub mod timing;
