//! The YAML configuration: every number of SPEC.md is a field here.
//!
//! Structure only (serde types and defaults). Loading with `--set`
//! overrides, validation with field/line/value/allowed messages, and the
//! conversion into a [`crate::scene::Scene`] are implemented below the types.
//! Unknown fields are rejected everywhere (`deny_unknown_fields`).

use crate::camera::ProjectionKind;
use crate::scene::Algorithm;
use serde::{Deserialize, Serialize};

/// The built-in default config (`configs/default.yaml`), embedded in the binary.
pub const DEFAULT_YAML: &str = include_str!("../configs/default.yaml");

/// A whole config file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Image size.
    pub image: ImageConfig,
    /// The static camera (a flight path, when present, overrides it).
    pub camera: CameraConfig,
    /// The cloud (SPEC section 3).
    pub cloud: CloudConfig,
    /// More clouds, each a full cloud section (the scene holds a list).
    pub extra_clouds: Vec<CloudConfig>,
    /// Light and colours (SPEC section 4 step 5).
    pub shading: ShadingConfig,
    /// Algorithm and its options.
    pub render: RenderConfig,
    /// Flight path (issue 3).
    pub path: PathConfig,
    /// Outputs of `cloudslice render`.
    pub output: OutputConfig,
    /// Real-time budget.
    pub timing: TimingConfig,
    /// Streaming pipeline.
    pub pipeline: PipelineConfig,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            image: ImageConfig::default(),
            camera: CameraConfig::default(),
            cloud: CloudConfig::default(),
            extra_clouds: Vec::new(),
            shading: ShadingConfig::default(),
            render: RenderConfig::default(),
            path: PathConfig::default(),
            output: OutputConfig::default(),
            timing: TimingConfig::default(),
            pipeline: PipelineConfig::default(),
        }
    }
}

/// `image.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageConfig {
    /// Columns W.
    pub width: u32,
    /// Rows H.
    pub height: u32,
}

impl Default for ImageConfig {
    fn default() -> Self {
        ImageConfig {
            width: 800,
            height: 600,
        }
    }
}

/// `camera.*` (SPEC sections 1–2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// `pinhole` or `angular`.
    pub projection: ProjectionKind,
    /// Horizontal field of view, degrees.
    pub fov_x_deg: f64,
    /// Vertical field of view, degrees; null = from the aspect ratio.
    pub fov_y_deg: Option<f64>,
    /// Eye position, world metres.
    pub position: [f64; 3],
    /// Heading ψ, degrees clockwise from north.
    pub heading_deg: f64,
    /// Pitch θ, degrees, nose up positive.
    pub pitch_deg: f64,
    /// Roll φ, degrees, right wing down positive.
    pub roll_deg: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            projection: ProjectionKind::Pinhole,
            fov_x_deg: 60.0,
            fov_y_deg: None,
            position: [0.0, 0.0, -2800.0],
            heading_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        }
    }
}

/// `cloud.*` (SPEC section 3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CloudConfig {
    /// Base sphere centre at t = 0, world metres.
    pub center: [f64; 3],
    /// Base sphere radius, metres.
    pub radius: f64,
    /// Rendered level K.
    pub levels: u32,
    /// Child radius / parent radius.
    pub child_scale: f64,
    /// Largest random turn of a child direction, degrees.
    pub jitter_deg: f64,
    /// Shortening of downward direction components, 0..1.
    pub flatten: f64,
    /// Random seed.
    pub seed: u64,
    /// Meteorological visibility S_m, metres.
    pub visibility: f64,
    /// Drift, m/s.
    pub wind: [f64; 3],
    /// Offset turn rate about the vertical, rad/s.
    pub evolution: f64,
}

impl Default for CloudConfig {
    fn default() -> Self {
        CloudConfig {
            center: [0.0, 0.0, 0.0],
            radius: 1000.0,
            levels: 8,
            child_scale: 0.58,
            jitter_deg: 30.0,
            flatten: 0.5,
            seed: 1,
            visibility: 100.0,
            wind: [0.0, 0.0, 0.0],
            evolution: 0.0,
        }
    }
}

/// `shading.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShadingConfig {
    /// Direction towards the sun, world (normalised on load).
    pub sun_direction: [f64; 3],
    /// Sun radiance, linear RGB.
    pub sun_color: [f64; 3],
    /// Ambient sky light on the cloud, linear RGB.
    pub ambient_color: [f64; 3],
    /// Albedo, linear RGB.
    pub albedo: [f64; 3],
    /// Sky behind the cloud (PNG and video), linear RGB.
    pub sky_color: [f64; 3],
}

impl Default for ShadingConfig {
    fn default() -> Self {
        let s = crate::scene::Shading::default();
        ShadingConfig {
            sun_direction: s.sun_direction.to_array(),
            sun_color: s.sun_color,
            ambient_color: s.ambient_color,
            albedo: s.albedo,
            sky_color: s.sky_color,
        }
    }
}

/// `render.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// `fast` or `classic`.
    pub algorithm: Algorithm,
    /// Early exit threshold (SPEC 4 step 7); 0 = exact sum.
    pub min_transmittance: f64,
    /// Render threads, 0 = all cores.
    pub threads: usize,
    /// Level of detail: fraction of a pixel's angular size; null = off.
    pub lod_pixel_fraction: Option<f64>,
    /// Columns per band of the fast algorithm (speed only, image unchanged).
    pub band_width: u32,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            algorithm: Algorithm::Fast,
            min_transmittance: 0.2,
            threads: 0,
            lod_pixel_fraction: None,
            band_width: 16,
        }
    }
}

/// One flight-path keyframe: a time, a position and either the three
/// angles or a point to look at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeConfig {
    /// Time, seconds.
    pub t: f64,
    /// Eye position, world metres.
    pub position: [f64; 3],
    /// Heading, degrees (ignored when `look_at` is given).
    #[serde(default)]
    pub heading_deg: Option<f64>,
    /// Pitch, degrees.
    #[serde(default)]
    pub pitch_deg: Option<f64>,
    /// Roll, degrees.
    #[serde(default)]
    pub roll_deg: Option<f64>,
    /// A world point the camera looks at, in place of heading and pitch.
    #[serde(default)]
    pub look_at: Option<[f64; 3]>,
}

/// `path.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathConfig {
    /// Frames per second.
    pub fps: f64,
    /// Keyframes in increasing time; empty = the static `camera`.
    pub keyframes: Vec<KeyframeConfig>,
}

impl Default for PathConfig {
    fn default() -> Self {
        PathConfig {
            fps: 60.0,
            keyframes: Vec::new(),
        }
    }
}

/// `output.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Output folder; null = `out/NAME`.
    pub dir: Option<String>,
    /// Base name; null = the config file's stem (`default` for the built-in).
    pub name: Option<String>,
    /// Write the EXR sequence.
    pub exr: bool,
    /// Video file name (`.mp4`, `.mov`, `.mkv`) in `dir`, or null.
    pub video: Option<String>,
    /// Write a PNG sequence for quick looks.
    pub png: bool,
    /// Number of the first frame in file names.
    pub start_number: u32,
    /// Digits of the frame number in file names.
    pub padding: u32,
    /// ffmpeg video codec.
    pub codec: String,
    /// ffmpeg constant rate factor (quality; lower is better).
    pub crf: u32,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            dir: None,
            name: None,
            exr: true,
            video: None,
            png: false,
            start_number: 1,
            padding: 4,
            codec: "libx264".to_string(),
            crf: 18,
        }
    }
}

/// `timing.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingConfig {
    /// Real-time budget per frame, milliseconds.
    pub budget_ms: f64,
}

impl Default for TimingConfig {
    fn default() -> Self {
        TimingConfig {
            budget_ms: 1000.0 / 60.0,
        }
    }
}

/// `pipeline.*`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Capacity of each bounded channel between stages.
    pub channel_capacity: usize,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            channel_capacity: 4,
        }
    }
}
