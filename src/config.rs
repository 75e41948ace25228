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
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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
    /// Largest random turn of a child direction, degrees. Default 45, not
    /// SPEC 3's 30: at 30 the five fixed directions show through as a
    /// pyramid with a peak (see README); 45 reads as a rounded cumulus.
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
            jitter_deg: 45.0,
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
    /// Columns per band of the fast algorithm (speed only, image
    /// unchanged); null = by the image's height
    /// ([`crate::fast::band_width_for`]).
    pub band_width: Option<u32>,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            algorithm: Algorithm::Fast,
            min_transmittance: 0.2,
            threads: 0,
            lod_pixel_fraction: None,
            band_width: None,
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
    /// EXR compression: `zip` (small, slowest), `rle` (3x faster, 3x larger), `piz`, `none`.
    pub exr_compression: ExrCompression,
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
            exr_compression: ExrCompression::Zip,
            codec: "libx264".to_string(),
            crf: 18,
        }
    }
}

/// `output.exr_compression`: how EXR frames are compressed (all lossless).
/// Measured on the default 800×600 frame, one core: zip 46 ms / 0.44 MB,
/// rle 17 ms / 1.45 MB, piz 61 ms / 0.57 MB, none 15 ms / 5.8 MB.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ExrCompression {
    /// ZIP, 16 scan lines a block: the smallest files (the default).
    #[default]
    Zip,
    /// Run-length, scan lines: about 3× faster to write than zip, 3× larger.
    Rle,
    /// PIZ (wavelet), 256² tiles.
    Piz,
    /// Uncompressed scan lines.
    None,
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

// ---------------------------------------------------------------------------
// Loading, `--set` overrides, validation and conversion.
// ---------------------------------------------------------------------------

use crate::camera::{CameraPose, Projection};
use crate::model::{CloudSpec, MAX_LEVEL};
use crate::scene::{RenderOptions, Scene, Shading};
use glam::DVec3;
use serde_norway::Value;
use std::fmt;
use std::path::{Path, PathBuf};

/// Where a config value came from, for error messages: a line of the YAML
/// file, a `--set` argument, or unknown (e.g. flow style the line scanner
/// does not follow).
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum Origin {
    /// Not known.
    #[default]
    Unknown,
    /// 1-based line of the config text.
    Line(usize),
    /// Given on the command line with `--set`.
    Set,
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::Unknown => Ok(()),
            Origin::Line(l) => write!(f, " (line {l})"),
            Origin::Set => f.write_str(" (from --set)"),
        }
    }
}

/// Why a config could not be loaded. Every variant about a field names its
/// path (`cloud.levels`, `path.keyframes[3].t`), where it came from
/// ([`Origin`]), the value and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file `{}`", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid YAML.
    #[error("YAML syntax error in {file}{}: {message}", match (line, column) {
        (Some(l), Some(c)) => format!(" at line {l} column {c}"),
        (Some(l), None) => format!(" at line {l}"),
        _ => String::new(),
    })]
    Syntax {
        /// The file name, or `the built-in default`, or `--set ARG`.
        file: String,
        /// 1-based line.
        line: Option<usize>,
        /// 1-based column.
        column: Option<usize>,
        /// The parser's message.
        message: String,
    },
    /// A `--set PATH=VALUE` argument is malformed or cannot be applied.
    #[error("bad --set `{arg}`: {reason}")]
    BadSet {
        /// The argument as given.
        arg: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A field that the config does not have.
    #[error("unknown field `{path}`{origin}: expected one of {expected}")]
    UnknownField {
        /// Full path of the unknown field.
        path: String,
        /// Where it came from.
        origin: Origin,
        /// The allowed field names, comma separated.
        expected: String,
    },
    /// A value of the wrong type (a string where a number belongs, ...).
    #[error("{path} = {value}{origin}: expected {expected}")]
    WrongType {
        /// Field path.
        path: String,
        /// The value found, YAML-like.
        value: String,
        /// Where it came from.
        origin: Origin,
        /// What the field takes.
        expected: String,
    },
    /// A value of the right type outside its allowed range.
    #[error("{path} = {value}{origin}: {rule}")]
    Invalid {
        /// Field path.
        path: String,
        /// The value found.
        value: String,
        /// Where it came from.
        origin: Origin,
        /// What is allowed, e.g. `allowed 0..=12`.
        rule: String,
    },
    /// A rule about a whole section (e.g. a keyframe without an orientation).
    #[error("{path}{origin}: {rule}")]
    Rule {
        /// Path of the section.
        path: String,
        /// Where it came from.
        origin: Origin,
        /// What is required.
        rule: String,
    },
    /// Any other deserialization error, with the field path serde gave.
    #[error("{path}{origin}: {message}")]
    Other {
        /// Field path (`.` for the top level).
        path: String,
        /// Where it came from.
        origin: Origin,
        /// serde's message.
        message: String,
    },
}

impl ConfigError {
    /// The field path the error is about, if any.
    pub fn path(&self) -> Option<&str> {
        match self {
            ConfigError::UnknownField { path, .. }
            | ConfigError::WrongType { path, .. }
            | ConfigError::Invalid { path, .. }
            | ConfigError::Rule { path, .. }
            | ConfigError::Other { path, .. } => Some(path),
            _ => None,
        }
    }

    fn origin_mut(&mut self) -> Option<&mut Origin> {
        match self {
            ConfigError::UnknownField { origin, .. }
            | ConfigError::WrongType { origin, .. }
            | ConfigError::Invalid { origin, .. }
            | ConfigError::Rule { origin, .. }
            | ConfigError::Other { origin, .. } => Some(origin),
            _ => None,
        }
    }
}

/// A loaded, validated config with where it came from.
#[derive(Clone, Debug)]
pub struct LoadedConfig {
    /// The config, `--set` overrides applied, validated.
    pub config: Config,
    /// The config file's stem; `default` for the built-in config.
    pub name: String,
    /// The file, or `None` for the built-in config.
    pub source: Option<PathBuf>,
    /// The file's text as read (before `--set`).
    pub text: String,
}

impl LoadedConfig {
    /// The config as it was used (file, defaults and `--set` overrides
    /// resolved) as YAML, e.g. to store beside a render's outputs.
    pub fn effective_yaml(&self) -> String {
        serde_norway::to_string(&self.config)
            .unwrap_or_else(|e| format!("# cannot serialise the config: {e}\n"))
    }
}

/// Loads a config: the file at `path` (the built-in [`DEFAULT_YAML`] when
/// `None`), each `--set PATH=VALUE` of `sets` applied in order to the YAML
/// tree (VALUE parsed as YAML, missing mappings created), then deserialized
/// with unknown fields rejected, then [`Config::validate`]d.
pub fn load(path: Option<&Path>, sets: &[String]) -> Result<LoadedConfig, ConfigError> {
    let (text, name, file_label) = match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                path: p.to_path_buf(),
                source,
            })?;
            let name = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "config".to_string());
            (text, name, format!("`{}`", p.display()))
        }
        None => (
            DEFAULT_YAML.to_string(),
            "default".to_string(),
            "the built-in default config".to_string(),
        ),
    };
    let config = parse(&text, &file_label, sets)?;
    Ok(LoadedConfig {
        config,
        name,
        source: path.map(Path::to_path_buf),
        text,
    })
}

/// Parses config text (see [`load`]); `file_label` names the text in
/// syntax errors.
pub fn parse(text: &str, file_label: &str, sets: &[String]) -> Result<Config, ConfigError> {
    let mut tree: Value = if text.trim().is_empty() {
        Value::Mapping(Default::default())
    } else {
        check_flow_depth(text, file_label)?;
        serde_norway::from_str(text).map_err(|e| syntax_error(&e, file_label))?
    };
    if tree.is_null() {
        tree = Value::Mapping(Default::default());
    }
    let mut set_paths = Vec::new();
    for arg in sets {
        let (segments, value) = parse_set(arg)?;
        apply_set(&mut tree, &segments, value).map_err(|reason| ConfigError::BadSet {
            arg: arg.clone(),
            reason,
        })?;
        set_paths.push(segments);
    }
    let locate = |mut err: ConfigError| -> ConfigError {
        let path = err.path().map(parse_path);
        if let (Some(Ok(path)), Some(origin)) = (path, err.origin_mut()) {
            *origin = if set_paths.iter().any(|s| path.starts_with(s)) {
                Origin::Set
            } else {
                find_line(text, &path).map_or(Origin::Unknown, Origin::Line)
            };
        }
        err
    };
    // Deserialize from text so that serde_norway tracks the field path.
    let effective = serde_norway::to_string(&tree).map_err(|e| ConfigError::Other {
        path: ".".into(),
        origin: Origin::Unknown,
        message: e.to_string(),
    })?;
    let config: Config =
        serde_norway::from_str(&effective).map_err(|e| locate(deser_error(&e, &tree)))?;
    config.validate().map_err(locate)?;
    Ok(config)
}

/// Deepest nesting of flow collections (`[` and `{`) a config or a
/// `--set` value may have; a config needs 3 (`keyframes: [{position: [..]}]`).
pub const MAX_FLOW_DEPTH: usize = 64;

/// Rejects text whose flow collections nest deeper than
/// [`MAX_FLOW_DEPTH`], naming the line and column where it goes too deep.
///
/// The YAML parser rejects such nesting itself, past its recursion limit,
/// but only after scanning the whole text in time quadratic in the depth:
/// a 400 kB line of `[` took two minutes to be refused. Brackets inside
/// quoted scalars and comments are not counted; one inside a plain scalar
/// is, which can only turn a text with 64 unclosed brackets in a string
/// into this error.
fn check_flow_depth(text: &str, file: &str) -> Result<(), ConfigError> {
    let (mut depth, mut line, mut column) = (0usize, 1usize, 0usize);
    let mut quote: Option<char> = None;
    let mut comment = false;
    let mut previous = '\n';
    let mut chars = text.chars().peekable();
    while let Some(ch) = chars.next() {
        column += 1;
        match (quote, ch) {
            (_, '\n') => {
                (line, column, comment) = (line + 1, 0, false);
            }
            _ if comment => {}
            // Inside "...": a backslash escapes the next character.
            (Some('"'), '\\') => {
                chars.next();
                column += 1;
            }
            // Inside '...': '' is a quote, a lone ' ends the scalar.
            (Some('\''), '\'') if chars.peek() == Some(&'\'') => {
                chars.next();
                column += 1;
            }
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            // A quote opens a scalar only where a token starts (`it's`
            // is a plain scalar).
            (None, '"' | '\'') if previous.is_whitespace() || "[{,:-?".contains(previous) => {
                quote = Some(ch)
            }
            (None, '#') if previous.is_whitespace() => comment = true,
            (None, '[' | '{') => {
                depth += 1;
                if depth > MAX_FLOW_DEPTH {
                    return Err(ConfigError::Syntax {
                        file: file.to_string(),
                        line: Some(line),
                        column: Some(column),
                        message: format!(
                            "flow collections ([ ] and {{ }}) nested deeper than {MAX_FLOW_DEPTH}"
                        ),
                    });
                }
            }
            (None, ']' | '}') => depth = depth.saturating_sub(1),
            _ => {}
        }
        previous = ch;
    }
    Ok(())
}

fn syntax_error(e: &serde_norway::Error, file: &str) -> ConfigError {
    let loc = e.location();
    let mut message = e.to_string();
    if let Some(l) = &loc {
        // libyaml puts the mark inside its message; we report it once.
        message = message.replace(&format!(" at line {} column {}", l.line(), l.column()), "");
    }
    if let Some(i) = message.rfind(" at line ") {
        message.truncate(i);
    }
    ConfigError::Syntax {
        file: file.to_string(),
        line: loc.as_ref().map(|l| l.line()),
        column: loc.as_ref().map(|l| l.column()),
        message,
    }
}

/// One step of a field path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Segment {
    /// A mapping key.
    Key(String),
    /// A sequence index.
    Index(usize),
}

/// Parses a field path like `path.keyframes[3].t` into segments.
pub fn parse_path(path: &str) -> Result<Vec<Segment>, String> {
    let mut out = Vec::new();
    if path == "." {
        return Ok(out);
    }
    for part in path.split('.') {
        let (key, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if key.is_empty() && (out.is_empty() || rest.is_empty()) {
            return Err(format!("empty field name in `{path}`"));
        }
        if !key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(format!("bad field name `{key}` in `{path}`"));
        }
        if !key.is_empty() {
            out.push(Segment::Key(key.to_string()));
        }
        while !rest.is_empty() {
            let close = rest
                .find(']')
                .ok_or_else(|| format!("missing `]` in `{path}`"))?;
            let n: usize = rest[1..close]
                .parse()
                .map_err(|_| format!("bad index `{}` in `{path}`", &rest[1..close]))?;
            out.push(Segment::Index(n));
            rest = &rest[close + 1..];
            if !rest.is_empty() && !rest.starts_with('[') {
                return Err(format!("bad field path `{path}`"));
            }
        }
    }
    Ok(out)
}

fn path_string(segments: &[Segment]) -> String {
    let mut s = String::new();
    for seg in segments {
        match seg {
            Segment::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Segment::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// Parses one `--set PATH=VALUE` argument; VALUE is YAML (empty = null).
pub fn parse_set(arg: &str) -> Result<(Vec<Segment>, Value), ConfigError> {
    let bad = |reason: String| ConfigError::BadSet {
        arg: arg.to_string(),
        reason,
    };
    let (path, value) = arg
        .split_once('=')
        .ok_or_else(|| bad("expected PATH=VALUE, e.g. cloud.levels=6".into()))?;
    let path = path.trim();
    if path.is_empty() {
        return Err(bad("empty PATH before `=`".into()));
    }
    let segments = parse_path(path).map_err(bad)?;
    if !matches!(segments.first(), Some(Segment::Key(_))) {
        return Err(bad("PATH must start with a field name".into()));
    }
    check_flow_depth(value, "VALUE").map_err(|e| bad(format!("VALUE is not valid YAML: {e}")))?;
    let value: Value = serde_norway::from_str(value).map_err(|e| {
        let msg = e.to_string();
        bad(format!("VALUE is not valid YAML: {msg}"))
    })?;
    Ok((segments, value))
}

/// Sets `value` at `segments` in `tree`, creating missing mappings (and
/// appending a mapping for an index equal to a sequence's length).
pub fn apply_set(tree: &mut Value, segments: &[Segment], value: Value) -> Result<(), String> {
    let mut node = tree;
    for (n, seg) in segments.iter().enumerate() {
        let here = match path_string(&segments[..n]) {
            s if s.is_empty() => "the config (top level)".to_string(),
            s => s,
        };
        let last = n + 1 == segments.len();
        if node.is_null() {
            *node = match seg {
                Segment::Key(_) => Value::Mapping(Default::default()),
                Segment::Index(_) => Value::Sequence(Vec::new()),
            };
        }
        node = match seg {
            Segment::Key(k) => {
                let map = node
                    .as_mapping_mut()
                    .ok_or_else(|| format!("`{here}` is not a mapping"))?;
                map.entry(Value::String(k.clone())).or_insert(Value::Null)
            }
            Segment::Index(i) => {
                let seq = node
                    .as_sequence_mut()
                    .ok_or_else(|| format!("`{here}` is not a list"))?;
                if *i == seq.len() {
                    seq.push(Value::Null);
                } else if *i > seq.len() {
                    return Err(format!(
                        "`{here}` has {} items; index {i} is past its end",
                        seq.len()
                    ));
                }
                &mut seq[*i]
            }
        };
        if last {
            *node = value;
            return Ok(());
        }
    }
    Err("empty PATH".into())
}

/// The 1-based line of the key at `segments` in block-style YAML `text`,
/// found by indentation; for a path that cannot be followed to the end, the
/// line of the deepest ancestor found; `None` if not even the first key is
/// found.
pub fn find_line(text: &str, segments: &[Segment]) -> Option<usize> {
    // Content lines: (line number, indent, content without indent).
    let mut lines: Vec<(usize, usize, String)> = text
        .lines()
        .enumerate()
        .filter_map(|(n, l)| {
            let content = l.trim_start_matches(' ');
            if content.is_empty() || content.starts_with('#') || content.starts_with("---") {
                None
            } else {
                Some((n + 1, l.len() - content.len(), content.to_string()))
            }
        })
        .collect();
    let mut range = 0..lines.len();
    let mut found = None;
    for seg in segments {
        let first = range.clone().next()?;
        let indent = lines[first].1;
        let hit = match seg {
            Segment::Key(k) => range.clone().find(|&i| {
                lines[i].1 == indent && {
                    let c = &lines[i].2;
                    let c = c.trim_start_matches(['"', '\'']);
                    c.strip_prefix(k.as_str()).is_some_and(|r| {
                        let r = r.trim_start_matches(['"', '\'']);
                        r.starts_with(':')
                    })
                }
            }),
            Segment::Index(n) => range
                .clone()
                .filter(|&i| {
                    lines[i].1 == indent && (lines[i].2 == "-" || lines[i].2.starts_with("- "))
                })
                .nth(*n),
        };
        let Some(i) = hit else {
            return found;
        };
        found = Some(lines[i].0);
        let end = (i + 1..range.end)
            .find(|&m| {
                lines[m].1 < indent
                    || (lines[m].1 == indent
                        && match seg {
                            Segment::Key(_) => !lines[m].2.starts_with('-'),
                            Segment::Index(_) => true,
                        })
            })
            .unwrap_or(range.end);
        match seg {
            Segment::Key(_) => range = i + 1..end,
            Segment::Index(_) => {
                // The item's first line `- key: v` holds a key at indent + 2.
                let rest = lines[i].2[1..].trim_start_matches(' ').to_string();
                let shift = lines[i].2.len() - rest.len();
                if rest.is_empty() {
                    range = i + 1..end;
                } else {
                    lines[i].1 += shift;
                    lines[i].2 = rest;
                    range = i..end;
                }
            }
        }
        if range.is_empty() {
            // Inline value (flow style): the key's line is the best we know.
            // Any deeper segment stays on this line.
            return found;
        }
    }
    found
}

/// A YAML-like one-line rendering of a value for messages.
fn show_value(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => n.to_string(),
        Value::String(s) => format!("{s:?}"),
        Value::Sequence(seq) => format!(
            "[{}]",
            seq.iter().map(show_value).collect::<Vec<_>>().join(", ")
        ),
        Value::Mapping(m) => format!(
            "{{{}}}",
            m.iter()
                .map(|(k, v)| format!("{}: {}", show_value(k).trim_matches('"'), show_value(v)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Value::Tagged(t) => format!("{} {}", t.tag, show_value(&t.value)),
    }
}

fn lookup<'a>(tree: &'a Value, segments: &[Segment]) -> Option<&'a Value> {
    let mut node = tree;
    for seg in segments {
        node = match seg {
            Segment::Key(k) => node.as_mapping()?.get(k.as_str())?,
            Segment::Index(i) => node.as_sequence()?.get(*i)?,
        };
    }
    Some(node)
}

/// Human words for serde's type names.
fn expected_words(e: &str) -> String {
    let e = e.trim();
    match e {
        "f64" | "f32" => "a number".into(),
        "u32" => "a whole number 0..=4294967295".into(),
        "u64" => "a whole number 0..=18446744073709551615".into(),
        "usize" => "a whole number >= 0".into(),
        "a boolean" => "true or false".into(),
        _ if e.starts_with("struct ") => "a mapping of fields (`key: value` lines)".into(),
        _ => e.replace("an array of length 3", "a list of 3 numbers [x, y, z]"),
    }
}

/// Turns a serde_norway deserialization error into a typed error with the
/// field path (origin filled in later by the caller).
fn deser_error(e: &serde_norway::Error, tree: &Value) -> ConfigError {
    let mut full = e.to_string();
    if let Some(i) = full.rfind(" at line ") {
        full.truncate(i);
    }
    // serde_norway writes `path: message` (no prefix at the top level).
    let (path, msg) = match full.split_once(": ") {
        Some((p, m)) if parse_path(p).is_ok() && !p.contains(' ') => (p.to_string(), m.to_string()),
        _ => (".".to_string(), full.clone()),
    };
    let join = |parent: &str, field: &str| {
        if parent == "." {
            field.to_string()
        } else {
            format!("{parent}.{field}")
        }
    };
    if let Some(rest) = msg.strip_prefix("unknown field `") {
        if let Some((field, tail)) = rest.split_once('`') {
            let expected = tail
                .trim_start_matches(", ")
                .trim_start_matches("expected one of ")
                .trim_start_matches("expected ")
                .replace('`', "");
            let expected = if tail.contains("there are no fields") {
                "no fields".to_string()
            } else {
                expected
            };
            return ConfigError::UnknownField {
                path: join(&path, field),
                origin: Origin::Unknown,
                expected,
            };
        }
    }
    if let Some(rest) = msg.strip_prefix("missing field `") {
        let field = rest.split('`').next().unwrap_or(rest);
        return ConfigError::Rule {
            path: join(&path, field),
            origin: Origin::Unknown,
            rule: "this field is required".into(),
        };
    }
    for prefix in ["invalid type: ", "invalid value: ", "invalid length "] {
        if let Some(rest) = msg.strip_prefix(prefix) {
            if let Some((_, expected)) = rest.rsplit_once(", expected ") {
                let path = if path == "." {
                    "the config (top level)".to_string()
                } else {
                    path
                };
                let value = parse_path(&path)
                    .ok()
                    .and_then(|p| lookup(tree, &p).map(show_value))
                    .unwrap_or_else(|| rest.split(", expected").next().unwrap_or("").to_string());
                return ConfigError::WrongType {
                    path,
                    value,
                    origin: Origin::Unknown,
                    expected: expected_words(expected),
                };
            }
        }
    }
    if let Some(rest) = msg.strip_prefix("unknown variant `") {
        let (variant, tail) = rest.split_once('`').unwrap_or((rest, ""));
        return ConfigError::WrongType {
            path,
            value: format!("{variant:?}"),
            origin: Origin::Unknown,
            expected: tail
                .trim_start_matches(", expected ")
                .trim_start_matches("one of ")
                .replace('`', ""),
        };
    }
    ConfigError::Other {
        path,
        origin: Origin::Unknown,
        message: msg,
    }
}

// --- validation -------------------------------------------------------------

/// Most pixels a frame may have ([`Config::validate`]): 8192 × 8192.
pub const MAX_PIXELS: u64 = 1 << 26;

/// Largest magnitude of a length a config may give, metres: each
/// coordinate of a position (`camera.position`, `cloud.center`, a
/// keyframe's `position` and `look_at`), `cloud.radius`,
/// `cloud.visibility`, and each component of `cloud.wind` (m/s).
///
/// SPEC section 3 says only "> 0" or "finite". Past some size the
/// arithmetic breaks: the tree's child offsets are `f32` (largest
/// 3.4·10³⁸), and at `cloud.radius` 10³⁹ the fast renderer drew other
/// spheres than the classic one; squares of lengths overflow `f64` past
/// 10¹⁵⁴. 10¹² m (seven times the Sun's distance) leaves every product
/// the renderers form (squares, and squares of squares in the chord's
/// discriminants) far inside `f64`, and is beyond any scene a flight
/// simulator draws. `tests/scale.rs` renders a scene at both edges.
pub const MAX_LENGTH: f64 = 1e12;

/// Smallest `cloud.radius` and `cloud.visibility`, metres (see
/// [`MAX_LENGTH`]): a micrometre. Below about 10⁻³⁰⁸ the extinction
/// `σ = −ln 0.02 / S_m` would be infinite, and `σ · 0` at a grazing hit not
/// a number.
pub const MIN_LENGTH: f64 = 1e-6;

/// Largest magnitude of a scene time, seconds (`path.keyframes[i].t`,
/// `--time`): about 32 years. With [`MAX_LENGTH`] it bounds how far the
/// wind carries a cloud (`wind · t` ≤ 10²¹ m), so that its camera-space
/// centre stays finite.
pub const MAX_TIME: f64 = 1e9;

/// `v` normalised, or `None` for the zero vector. Any finite non-zero
/// vector has a direction: one whose squares overflow (`[1e200, 0, 0]`)
/// or underflow (`[1e-200, 0, 0]`) is scaled by its largest component
/// first, where `normalize` alone would give the zero vector or call it
/// zero. Vectors of ordinary size take `normalize`'s bits.
pub fn unit_direction(v: [f64; 3]) -> Option<DVec3> {
    let v = DVec3::from_array(v);
    let largest = v.abs().max_element();
    if largest == 0.0 || !largest.is_finite() {
        return None;
    }
    if (1e-100..=1e100).contains(&largest) {
        Some(v.normalize())
    } else {
        Some((v / largest).normalize())
    }
}

/// Checks a scene time given outside the config (`--time`, named `what`)
/// as [`Config::validate`] checks a keyframe's: finite, within
/// ±[`MAX_TIME`].
pub fn check_time(what: &str, t: f64) -> Result<(), ConfigError> {
    let mut c = Check(None);
    c.time(what, t);
    c.0.map_or(Ok(()), Err)
}

/// What a position's or the wind's components may be ([`MAX_LENGTH`]),
/// as the messages say it.
pub const ALLOWED_COORD: &str = "allowed [-1e12, 1e12] (metres)";
/// What a radius or a visibility may be ([`MIN_LENGTH`], [`MAX_LENGTH`]),
/// as the messages say it.
pub const ALLOWED_LENGTH: &str = "allowed [1e-6, 1e12] (metres)";
/// What a scene time may be ([`MAX_TIME`]), as the messages say it.
pub const ALLOWED_TIME: &str = "allowed [-1e9, 1e9] (seconds)";

/// Collects the first rule violation while walking the config.
struct Check(Option<ConfigError>);

impl Check {
    fn fail(&mut self, path: &str, value: impl fmt::Display, rule: impl Into<String>) {
        if self.0.is_none() {
            self.0 = Some(ConfigError::Invalid {
                path: path.to_string(),
                value: value.to_string(),
                origin: Origin::Unknown,
                rule: rule.into(),
            });
        }
    }

    fn rule(&mut self, path: &str, rule: impl Into<String>) {
        if self.0.is_none() {
            self.0 = Some(ConfigError::Rule {
                path: path.to_string(),
                origin: Origin::Unknown,
                rule: rule.into(),
            });
        }
    }

    /// Finite, and if so `ok(v)`; `allowed` describes the range.
    fn float(&mut self, path: &str, v: f64, allowed: &str, ok: impl Fn(f64) -> bool) {
        if !v.is_finite() {
            self.fail(path, v, format!("must be a finite number, {allowed}"));
        } else if !ok(v) {
            self.fail(path, v, allowed);
        }
    }

    fn finite(&mut self, path: &str, v: f64) {
        self.float(path, v, "any finite value allowed", |_| true);
    }

    fn vec3(&mut self, path: &str, v: [f64; 3]) {
        for (k, x) in v.iter().enumerate() {
            if !x.is_finite() {
                self.fail(
                    &format!("{path}[{k}]"),
                    x,
                    "must be a finite number (NaN and infinity are not allowed)",
                );
            }
        }
    }

    /// A position or velocity: each component finite and within
    /// ±[`MAX_LENGTH`].
    fn coords(&mut self, path: &str, v: [f64; 3]) {
        for (k, x) in v.iter().enumerate() {
            self.float(&format!("{path}[{k}]"), *x, ALLOWED_COORD, |x| {
                x.abs() <= MAX_LENGTH
            });
        }
    }

    /// A length: within [[`MIN_LENGTH`], [`MAX_LENGTH`]].
    fn length(&mut self, path: &str, v: f64) {
        self.float(path, v, ALLOWED_LENGTH, |x| {
            (MIN_LENGTH..=MAX_LENGTH).contains(&x)
        });
    }

    /// A scene time: within ±[`MAX_TIME`].
    fn time(&mut self, path: &str, v: f64) {
        self.float(path, v, ALLOWED_TIME, |x| x.abs() <= MAX_TIME);
    }

    fn color(&mut self, path: &str, v: [f64; 3]) {
        for (k, x) in v.iter().enumerate() {
            self.float(&format!("{path}[{k}]"), *x, "allowed >= 0", |x| x >= 0.0);
        }
    }

    fn int<T: PartialOrd + fmt::Display>(&mut self, path: &str, v: T, lo: T, hi: T) {
        if v < lo || v > hi {
            let rule = format!("allowed {lo}..={hi}");
            self.fail(path, v, rule);
        }
    }
}

fn check_cloud(c: &mut Check, p: &str, cloud: &CloudConfig) {
    c.coords(&format!("{p}.center"), cloud.center);
    c.length(&format!("{p}.radius"), cloud.radius);
    c.int(&format!("{p}.levels"), cloud.levels, 0, MAX_LEVEL);
    c.float(
        &format!("{p}.child_scale"),
        cloud.child_scale,
        "allowed (0, 1), exclusive",
        |x| x > 0.0 && x < 1.0,
    );
    c.float(
        &format!("{p}.jitter_deg"),
        cloud.jitter_deg,
        "allowed [0, 90]",
        |x| (0.0..=90.0).contains(&x),
    );
    c.float(
        &format!("{p}.flatten"),
        cloud.flatten,
        "allowed [0, 1]",
        |x| (0.0..=1.0).contains(&x),
    );
    c.length(&format!("{p}.visibility"), cloud.visibility);
    c.coords(&format!("{p}.wind"), cloud.wind);
    c.finite(&format!("{p}.evolution"), cloud.evolution);
}

impl Config {
    /// Checks every field against its allowed range (see the "Config
    /// reference" of README.md) and returns the first violation, naming the
    /// field path, the value and what is allowed. [`load`] adds the line.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut c = Check(None);
        c.int("image.width", self.image.width, 1, 16384);
        c.int("image.height", self.image.height, 1, 16384);
        // Both sides may reach 16384, not both at once: a frame holds about
        // 60 bytes a pixel (frame buffer, ray tables, slice directions), so
        // 16384² would be 16 GB before any rendering.
        let pixels = self.image.width as u64 * self.image.height as u64;
        if pixels > MAX_PIXELS {
            c.fail(
                "image.height",
                format!(
                    "{} (image.width {} × image.height {} = {pixels} pixels)",
                    self.image.height, self.image.width, self.image.height
                ),
                format!(
                    "allowed image.width × image.height up to {MAX_PIXELS} pixels (8192 × 8192)"
                ),
            );
        }

        let cam = &self.camera;
        let (max, allowed) = match cam.projection {
            ProjectionKind::Pinhole => (180.0, "allowed (0, 180) for a pinhole camera"),
            ProjectionKind::Angular => (360.0, "allowed (0, 360] for an angular camera"),
        };
        let in_fov = |x: f64| match cam.projection {
            ProjectionKind::Pinhole => x > 0.0 && x < max,
            ProjectionKind::Angular => x > 0.0 && x <= max,
        };
        c.float("camera.fov_x_deg", cam.fov_x_deg, allowed, in_fov);
        // Rows are rays of one β-slice at slopes tan α: every row must look
        // forward within its slice, so the vertical field stays below 180°
        // for both projections (an angular image may be 360° wide, not tall).
        let allowed_y = "allowed (0, 180)";
        match cam.fov_y_deg {
            Some(fy) => c.float("camera.fov_y_deg", fy, allowed_y, |x| x > 0.0 && x < 180.0),
            None if cam.projection == ProjectionKind::Angular && c.0.is_none() => {
                let fy = cam.fov_x_deg * self.image.height as f64 / self.image.width.max(1) as f64;
                if fy >= 180.0 {
                    c.fail(
                        "camera.fov_y_deg",
                        format!("null (from the aspect ratio: {fy})"),
                        "allowed (0, 180); set it explicitly",
                    );
                }
            }
            None => {}
        }
        c.coords("camera.position", cam.position);
        c.finite("camera.heading_deg", cam.heading_deg);
        c.finite("camera.pitch_deg", cam.pitch_deg);
        c.finite("camera.roll_deg", cam.roll_deg);

        check_cloud(&mut c, "cloud", &self.cloud);
        for (i, cloud) in self.extra_clouds.iter().enumerate() {
            check_cloud(&mut c, &format!("extra_clouds[{i}]"), cloud);
        }

        let sh = &self.shading;
        c.vec3("shading.sun_direction", sh.sun_direction);
        if c.0.is_none() && unit_direction(sh.sun_direction).is_none() {
            c.fail(
                "shading.sun_direction",
                show_vec(sh.sun_direction),
                "must be non-zero",
            );
        }
        c.color("shading.sun_color", sh.sun_color);
        c.color("shading.ambient_color", sh.ambient_color);
        c.color("shading.albedo", sh.albedo);
        c.color("shading.sky_color", sh.sky_color);

        let r = &self.render;
        c.float(
            "render.min_transmittance",
            r.min_transmittance,
            "allowed [0, 1)",
            |x| (0.0..1.0).contains(&x),
        );
        c.int("render.threads", r.threads, 0, 1024);
        if let Some(f) = r.lod_pixel_fraction {
            c.float(
                "render.lod_pixel_fraction",
                f,
                "allowed > 0 (or null = off)",
                |x| x > 0.0,
            );
        }
        if let Some(bw) = r.band_width {
            c.int("render.band_width", bw, 1, 4096);
        }

        let p = &self.path;
        c.float("path.fps", p.fps, "allowed (0, 1000]", |x| {
            x > 0.0 && x <= 1000.0
        });
        let mut prev: Option<f64> = None;
        for (i, k) in p.keyframes.iter().enumerate() {
            let kp = format!("path.keyframes[{i}]");
            c.time(&format!("{kp}.t"), k.t);
            if let Some(pt) = prev {
                if k.t.is_finite() && k.t <= pt {
                    c.fail(
                        &format!("{kp}.t"),
                        k.t,
                        format!("keyframe times must be strictly increasing (previous t = {pt})"),
                    );
                }
            }
            prev = Some(k.t);
            c.coords(&format!("{kp}.position"), k.position);
            for (name, v) in [
                ("heading_deg", k.heading_deg),
                ("pitch_deg", k.pitch_deg),
                ("roll_deg", k.roll_deg),
            ] {
                if let Some(v) = v {
                    c.finite(&format!("{kp}.{name}"), v);
                }
            }
            match k.look_at {
                Some(l) => {
                    c.coords(&format!("{kp}.look_at"), l);
                    if c.0.is_none() && crate::path::look_at_too_close(k.position, l) {
                        c.fail(
                            &format!("{kp}.look_at"),
                            show_vec(l),
                            format!(
                                "must lie farther from the keyframe's position {} than 1e-9 × (1 + |position|)",
                                show_vec(k.position)
                            ),
                        );
                    }
                }
                None => {
                    if k.heading_deg.is_none() || k.pitch_deg.is_none() {
                        c.rule(
                            &kp,
                            "a keyframe needs either look_at or both heading_deg and pitch_deg (roll_deg optional)",
                        );
                    }
                }
            }
        }

        let o = &self.output;
        if let Some(name) = &o.name {
            // Also the default folder's name (out/NAME): `..` would be
            // the working folder.
            if name.is_empty() || name.contains('/') || name == "." || name == ".." {
                c.fail(
                    "output.name",
                    format!("{name:?}"),
                    "must be non-empty, contain no '/' and be neither '.' nor '..'",
                );
            }
        }
        if let Some(video) = &o.video {
            let ext = Path::new(video)
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase());
            if video.contains('/') {
                // Written into output.dir: a sub-folder that did not exist
                // failed only once every frame was rendered, and `..`
                // wrote outside the folder.
                c.fail(
                    "output.video",
                    format!("{video:?}"),
                    "must be a file name, without '/' (the video is written in output.dir)",
                );
            } else if !matches!(ext.as_deref(), Some("mp4" | "mov" | "mkv")) {
                c.fail(
                    "output.video",
                    format!("{video:?}"),
                    "the extension must be one of mp4, mov, mkv",
                );
            }
        }
        c.int("output.padding", o.padding, 1, 9);
        c.int("output.crf", o.crf, 0, 51);
        if o.codec.trim().is_empty() {
            c.fail(
                "output.codec",
                format!("{:?}", o.codec),
                "must be non-empty",
            );
        }
        c.float(
            "timing.budget_ms",
            self.timing.budget_ms,
            "allowed > 0",
            |x| x > 0.0,
        );
        c.int(
            "pipeline.channel_capacity",
            self.pipeline.channel_capacity,
            1,
            1024,
        );
        match c.0 {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// The image geometry (SPEC section 2) of `image` and `camera`.
    pub fn projection(&self) -> Projection {
        Projection::new(
            self.camera.projection,
            self.image.width,
            self.image.height,
            self.camera.fov_x_deg,
            self.camera.fov_y_deg,
        )
    }

    /// A digest of everything that decides a rendered frame's pixels and
    /// which frame a file number is: the image, camera (its pose only
    /// without keyframes), clouds, shading,
    /// the algorithm, the early exit, level of detail, the flight path,
    /// `output.start_number` and the crate version (FNV-1a over their
    /// JSON, 64 bits). Not in it, because no pixel depends on them: the
    /// thread count and band width (the frames are the same bit for bit,
    /// tested), the outputs' other fields, `timing` and `pipeline`.
    ///
    /// Written into every frame file (EXR `comments`, a PNG `tEXt`
    /// chunk), so that `--resume` skips only frames this config made.
    pub fn frames_digest(&self) -> u64 {
        let r = &self.render;
        let mut camera = serde_json::json!(self.camera);
        if !self.path.keyframes.is_empty() {
            // The flight path places the camera; its static pose is unused.
            for unused in ["position", "heading_deg", "pitch_deg", "roll_deg"] {
                camera.as_object_mut().map(|c| c.remove(unused));
            }
        }
        let recipe = serde_json::json!({
            "version": env!("CARGO_PKG_VERSION"),
            "image": self.image,
            "camera": camera,
            "cloud": self.cloud,
            "extra_clouds": self.extra_clouds,
            "shading": self.shading,
            "algorithm": r.algorithm,
            "min_transmittance": r.min_transmittance,
            "lod_pixel_fraction": r.lod_pixel_fraction,
            "path": self.path,
            "start_number": self.output.start_number,
        });
        // serde_json writes object keys sorted and floats in their
        // shortest round-trip form: the same config gives the same text.
        let text = serde_json::to_vec(&recipe).expect("a config serialises");
        text.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
            (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
        })
    }

    /// The scene of this config: projection, the clouds (`cloud` then
    /// `extra_clouds`, SPEC section 3), shading with the sun direction
    /// normalised (SPEC 4 step 5) and the render options (SPEC 4 step 7).
    pub fn scene(&self) -> Scene {
        let sh = &self.shading;
        let shading = Shading {
            sun_direction: unit_direction(sh.sun_direction)
                .unwrap_or(Shading::default().sun_direction),
            sun_color: sh.sun_color,
            ambient_color: sh.ambient_color,
            albedo: sh.albedo,
            sky_color: sh.sky_color,
        };
        let options = RenderOptions {
            min_transmittance: self.render.min_transmittance,
            lod_pixel_fraction: self.render.lod_pixel_fraction,
        };
        Scene::new(self.projection(), self.cloud_specs(), shading, options)
    }

    /// The static camera `camera.*` as a pose (SPEC section 1).
    pub fn camera_pose(&self) -> CameraPose {
        let c = &self.camera;
        CameraPose::from_attitude(
            DVec3::from_array(c.position),
            c.heading_deg,
            c.pitch_deg,
            c.roll_deg,
        )
    }

    /// The clouds of the scene: `cloud` followed by `extra_clouds`.
    pub fn cloud_specs(&self) -> Vec<CloudSpec> {
        std::iter::once(&self.cloud)
            .chain(&self.extra_clouds)
            .map(CloudConfig::spec)
            .collect()
    }
}

impl CloudConfig {
    /// This section as the model's parameters (SPEC section 3).
    pub fn spec(&self) -> CloudSpec {
        CloudSpec {
            center: DVec3::from_array(self.center),
            radius: self.radius,
            levels: self.levels,
            child_scale: self.child_scale,
            jitter_deg: self.jitter_deg,
            flatten: self.flatten,
            seed: self.seed,
            visibility: self.visibility,
            wind: DVec3::from_array(self.wind),
            evolution: self.evolution,
        }
    }
}

fn show_vec(v: [f64; 3]) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str, sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        match parse(text, "test.yaml", &sets) {
            Ok(_) => panic!("expected an error for {text:?} {sets:?}"),
            Err(e) => e.to_string(),
        }
    }

    fn has(msg: &str, parts: &[&str]) {
        for p in parts {
            assert!(msg.contains(p), "{msg:?} lacks {p:?}");
        }
    }

    #[test]
    fn default_and_table1_load() {
        let c = load(None, &[]).unwrap();
        assert_eq!(c.name, "default");
        // The built-in file spells out the defaults, plus the default flight
        // (path, animated cloud, video).
        let d = Config::default();
        assert_eq!(
            (
                &c.config.image,
                &c.config.camera,
                &c.config.render,
                &c.config.shading
            ),
            (&d.image, &d.camera, &d.render, &d.shading)
        );
        assert_eq!(c.config.cloud.levels, d.cloud.levels);
        assert!(c.config.path.keyframes.len() >= 2);
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/table1.yaml");
        let t = load(Some(&root), &[]).unwrap();
        assert_eq!(t.name, "table1");
        assert_eq!(t.config.cloud.levels, 8);
    }

    #[test]
    fn effective_yaml_reloads_to_the_same_config() {
        let sets = ["cloud.levels=5", "extra_clouds[0].seed=7"].map(String::from);
        let c = load(None, &sets).unwrap();
        let again = parse(&c.effective_yaml(), "effective", &[]).unwrap();
        assert_eq!(again, c.config);
    }

    #[test]
    fn every_shipped_config_loads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let mut n = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "yaml") {
                let c =
                    load(Some(&path), &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert!(!c.config.cloud_specs().is_empty());
                n += 1;
            }
        }
        assert!(n >= 2);
    }

    #[test]
    fn set_parsing() {
        let (p, v) = parse_set("camera.position=[0,200,-300]").unwrap();
        assert_eq!(
            p,
            vec![
                Segment::Key("camera".into()),
                Segment::Key("position".into())
            ]
        );
        assert_eq!(v.as_sequence().unwrap().len(), 3);
        let (p, _) = parse_set("path.keyframes[3].t=1").unwrap();
        assert_eq!(p[2], Segment::Index(3));
        let (_, v) = parse_set("output.video=").unwrap();
        assert!(v.is_null());
        for bad in [
            "cloud.levels",
            "=3",
            "cloud..levels=3",
            "a[x]=1",
            "[0]=1",
            "a=[1",
        ] {
            assert!(
                matches!(parse_set(bad), Err(ConfigError::BadSet { .. })),
                "{bad}"
            );
        }
    }

    #[test]
    fn set_application() {
        let sets: Vec<String> = [
            "cloud.levels=6",
            "camera.position=[0,200,-300]",
            "render.lod_pixel_fraction=0.5",
            "extra_clouds[0].radius=300",
            "path.keyframes=[{t: 0, position: [0,0,0], look_at: [0,0,1]}]",
            "path.keyframes[0].t=0.5",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let c = parse(DEFAULT_YAML, "default", &sets).unwrap();
        assert_eq!(c.cloud.levels, 6);
        assert_eq!(c.camera.position, [0.0, 200.0, -300.0]);
        assert_eq!(c.render.lod_pixel_fraction, Some(0.5));
        assert_eq!(c.extra_clouds.len(), 1);
        assert_eq!(c.extra_clouds[0].radius, 300.0);
        assert_eq!(c.path.keyframes[0].t, 0.5);
        assert_eq!(c.cloud_specs().len(), 2);
        // Through a scalar: an error, not a panic.
        has(
            &err(DEFAULT_YAML, &["cloud.levels.x=1"]),
            &["not a mapping"],
        );
        has(
            &err(DEFAULT_YAML, &["extra_clouds[3].radius=1"]),
            &["past its end"],
        );
    }

    #[test]
    fn line_lookup() {
        let text = "# c\nimage:\n  width: 8\n  height: 6\ncloud:\n  radius: 5\n\n  levels: 7\npath:\n  keyframes:\n  - t: 0\n    position: [0, 0, 0]\n  - t: 1\n    position: [1, 0, 0]\n    look_at: [0, 0, 0]\n";
        let l = |p: &str| find_line(text, &parse_path(p).unwrap());
        assert_eq!(l("image.width"), Some(3));
        assert_eq!(l("cloud.levels"), Some(8));
        assert_eq!(l("cloud"), Some(5));
        assert_eq!(l("path.keyframes[1].t"), Some(13));
        assert_eq!(l("path.keyframes[1].look_at"), Some(15));
        assert_eq!(l("path.keyframes[0].position"), Some(12));
        assert_eq!(l("nothing.here"), None);
        // Not found below a found ancestor: the ancestor's line.
        assert_eq!(l("cloud.seed"), Some(5));
        let indented = "path:\n  keyframes:\n    - t: 0\n      position: [0, 0, 0]\n    - t: 2\n";
        assert_eq!(
            find_line(indented, &parse_path("path.keyframes[1].t").unwrap()),
            Some(5)
        );
    }

    #[test]
    fn unknown_field_named_with_line() {
        let text = "cloud:\n  radius: 5\n  levles: 3\n";
        has(
            &err(text, &[]),
            &[
                "unknown field `cloud.levles` (line 3)",
                "expected one of",
                "levels",
            ],
        );
        has(
            &err("colud:\n  radius: 5\n", &[]),
            &["unknown field `colud` (line 1)"],
        );
        has(
            &err(DEFAULT_YAML, &["cloud.levles=3"]),
            &["cloud.levles", "from --set"],
        );
    }

    #[test]
    fn wrong_type_named() {
        let text = "image:\n  width: 8\ncloud:\n  center: [0, 0, 0]\n  radius: big\n";
        has(
            &err(text, &[]),
            &["cloud.radius = \"big\" (line 5): expected a number"],
        );
        has(
            &err(text, &["image.width=-3"]),
            &["image.width", "from --set"],
        );
        has(
            &err("camera:\n  projection: fisheye\n", &[]),
            &["camera.projection", "fisheye", "pinhole"],
        );
        has(
            &err("camera:\n  position: [1, 2]\n", &[]),
            &["camera.position", "line 2"],
        );
    }

    #[test]
    fn syntax_error_has_line_and_column() {
        let e = err("cloud:\n  radius: [1, 2\nimage: {\n", &[]);
        has(&e, &["YAML syntax error in test.yaml at line", "column"]);
    }

    /// The messages state the limits the checks apply.
    #[test]
    fn allowed_ranges_name_the_limits() {
        let (lo, hi, t) = (
            format!("{MIN_LENGTH:e}"),
            format!("{MAX_LENGTH:e}"),
            format!("{MAX_TIME:e}"),
        );
        assert_eq!(ALLOWED_COORD, format!("allowed [-{hi}, {hi}] (metres)"));
        assert_eq!(ALLOWED_LENGTH, format!("allowed [{lo}, {hi}] (metres)"));
        assert_eq!(ALLOWED_TIME, format!("allowed [-{t}, {t}] (seconds)"));
    }

    /// Deep flow nesting is refused before the parser's quadratic scan,
    /// where it goes too deep; brackets in quotes and comments are not
    /// nesting.
    #[test]
    fn deep_flow_nesting_is_refused_where_it_goes_too_deep() {
        let deep = format!("image: {}{}\n", "[".repeat(200_000), "]".repeat(200_000));
        let e = err(&format!("cloud:\n  levels: 3\n{deep}"), &[]);
        has(
            &e,
            &[
                "YAML syntax error in test.yaml at line 3 column 72",
                "deeper than 64",
            ],
        );
        let set = format!("cloud.center={}", "[".repeat(100_000));
        let e = err("", &[&set]);
        has(
            &e,
            &[
                "bad --set `cloud.center=[[[",
                "line 1 column 65",
                "deeper than 64",
            ],
        );
        let e = err("output:\n  name: {a: [{b: [[[[", &[]);
        assert!(!e.contains("deeper"), "{e}");
        let brackets = "[".repeat(100);
        let text = format!(
            "output:\n  name: \"{brackets}\\\"{brackets}\"  # {brackets}\n  dir: '{brackets}''{brackets}'\n"
        );
        let cfg = parse(&text, "test.yaml", &[]).unwrap();
        assert_eq!(cfg.output.name.unwrap(), format!("{brackets}\"{brackets}"));
        assert_eq!(cfg.output.dir.unwrap(), format!("{brackets}'{brackets}"));
        // An apostrophe inside a plain scalar opens no quote.
        let text = format!("output:\n  codec: it's\n  dir: '{brackets}'\n");
        assert!(parse(&text, "test.yaml", &[]).is_ok());
    }

    /// The frames digest follows what decides the pixels and nothing else.
    #[test]
    fn frames_digest_follows_the_pixels() {
        let digest = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            parse(DEFAULT_YAML, "d", &sets).unwrap().frames_digest()
        };
        let base = digest(&[]);
        assert_eq!(base, digest(&[]), "the same config, the same digest");
        for same in [
            "render.threads=1",
            "render.band_width=8",
            "output.video=other.mkv",
            "output.png=true",
            "output.crf=30",
            "output.exr_compression=rle",
            "output.dir=/elsewhere",
            "timing.budget_ms=40",
            "pipeline.channel_capacity=2",
            // The default config flies a path: the static pose is unused.
            "camera.position=[0, 0, -100]",
            "camera.heading_deg=10",
        ] {
            assert_eq!(digest(&[same]), base, "{same}");
        }
        let fixed = digest(&["path.keyframes=[]"]);
        assert_ne!(fixed, base);
        assert_ne!(
            digest(&["path.keyframes=[]", "camera.position=[0, 0, -100]"]),
            fixed
        );
        assert_ne!(digest(&["path.keyframes=[]", "camera.roll_deg=3"]), fixed);
        for other in [
            "image.width=801",
            "camera.fov_x_deg=61",
            "cloud.levels=7",
            "cloud.seed=2",
            "extra_clouds[0].radius=300",
            "shading.albedo=[0.8, 0.9, 0.9]",
            "render.algorithm=classic",
            "render.min_transmittance=0.1",
            "render.lod_pixel_fraction=4",
            "path.fps=24",
            "path.keyframes[1].t=2.5",
            "output.start_number=0",
        ] {
            assert_ne!(digest(&[other]), base, "{other}");
        }
    }

    /// Every finite non-zero sun direction has its direction, however
    /// large or small its components; ordinary ones keep `normalize`'s bits.
    #[test]
    fn sun_directions_of_any_size_normalise() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        for (v, want) in [
            ([1e200, 0.0, 0.0], DVec3::X),
            ([0.0, -1e-200, 0.0], DVec3::NEG_Y),
            ([1e-300, 0.0, 1e-300], DVec3::new(h, 0.0, h)),
            ([3e250, 0.0, -3e250], DVec3::new(h, 0.0, -h)),
        ] {
            let got = unit_direction(v).unwrap();
            assert!((got - want).length() < 1e-15, "{v:?}: {got}");
        }
        let v = [-0.45, 0.75, -0.5];
        assert_eq!(unit_direction(v), Some(DVec3::from_array(v).normalize()));
        assert_eq!(unit_direction([0.0; 3]), None);
        let cfg = parse(
            DEFAULT_YAML,
            "d",
            &["shading.sun_direction=[1e200, 0, 0]".into()],
        );
        assert_eq!(cfg.unwrap().scene().shading.sun_direction, DVec3::X);
    }

    /// Each side within its range, but not both at their largest.
    #[test]
    fn too_many_pixels_names_both_sides() {
        let text = "cloud:\n  radius: 10\n";
        let e = err(text, &["image.width=16384", "image.height=8193"]);
        has(
            &e,
            &[
                "image.height = 8193 (image.width 16384 × image.height 8193 = 134234112 pixels)",
                "up to 67108864 pixels (8192 × 8192)",
            ],
        );
        let cfg = parse(
            text,
            "test.yaml",
            &["image.width=8192".into(), "image.height=8192".into()],
        );
        assert!(cfg.is_ok(), "8192 × 8192 is allowed");
    }

    #[test]
    fn each_rule_has_its_message() {
        let cases: &[(&str, &[&str])] = &[
            ("image.width=0", &["image.width = 0", "1..=16384"]),
            ("image.height=20000", &["image.height = 20000", "1..=16384"]),
            (
                "camera.fov_x_deg=180",
                &["camera.fov_x_deg = 180", "(0, 180)"],
            ),
            ("camera.fov_y_deg=0", &["camera.fov_y_deg = 0", "(0, 180)"]),
            (
                "camera.heading_deg=.inf",
                &["camera.heading_deg = inf", "finite"],
            ),
            (
                "camera.position=[0, .nan, 0]",
                &["camera.position[1] = NaN", "finite"],
            ),
            ("cloud.radius=.nan", &["cloud.radius = NaN", "finite"]),
            ("cloud.radius=0", &["cloud.radius = 0", "[1e-6, 1e12]"]),
            (
                "cloud.radius=1e39",
                &[
                    "cloud.radius = 1000000000000000000000000000000000000000",
                    "[1e-6, 1e12] (metres)",
                ],
            ),
            (
                "camera.position=[0, 0, -2e12]",
                &["camera.position[2] = -2000000000000", "[-1e12, 1e12]"],
            ),
            (
                "cloud.center=[1e13, 0, 0]",
                &["cloud.center[0] = 10000000000000", "[-1e12, 1e12]"],
            ),
            (
                "path.keyframes[1].t=2e9",
                &["path.keyframes[1].t = 2000000000", "[-1e9, 1e9] (seconds)"],
            ),
            (
                "path.keyframes=[{t: 0, position: [1e12, 0, 0], look_at: [1e12, 0, 1e-4]}]",
                &[
                    "path.keyframes[0].look_at = [1000000000000, 0, 0.0001]",
                    "farther from the keyframe's position",
                ],
            ),
            (
                "path.keyframes[2].position=[0, 0, 1e300]",
                &["path.keyframes[2].position[2]", "[-1e12, 1e12]"],
            ),
            ("cloud.levels=14", &["cloud.levels = 14", "0..=12"]),
            ("cloud.child_scale=1", &["cloud.child_scale = 1", "(0, 1)"]),
            ("cloud.jitter_deg=91", &["cloud.jitter_deg = 91", "[0, 90]"]),
            ("cloud.flatten=-0.1", &["cloud.flatten = -0.1", "[0, 1]"]),
            (
                "cloud.visibility=0",
                &["cloud.visibility = 0", "[1e-6, 1e12]"],
            ),
            ("cloud.wind=[0, 0, .inf]", &["cloud.wind[2] = inf"]),
            (
                "cloud.wind=[0, -2e12, 0]",
                &["cloud.wind[1] = -2000000000000", "[-1e12, 1e12]"],
            ),
            ("cloud.evolution=.nan", &["cloud.evolution = NaN"]),
            (
                "extra_clouds=[{levels: 13}]",
                &["extra_clouds[0].levels = 13", "0..=12"],
            ),
            (
                "shading.sun_direction=[0, 0, 0]",
                &["shading.sun_direction", "non-zero"],
            ),
            (
                "shading.albedo=[1, -1, 1]",
                &["shading.albedo[1] = -1", ">= 0"],
            ),
            (
                "shading.sky_color=[1, 1, .nan]",
                &["shading.sky_color[2] = NaN"],
            ),
            (
                "render.min_transmittance=1",
                &["render.min_transmittance = 1", "[0, 1)"],
            ),
            (
                "render.threads=2000",
                &["render.threads = 2000", "0..=1024"],
            ),
            (
                "render.lod_pixel_fraction=0",
                &["render.lod_pixel_fraction = 0", "> 0"],
            ),
            (
                "render.band_width=0",
                &["render.band_width = 0", "1..=4096"],
            ),
            ("path.fps=0", &["path.fps = 0", "(0, 1000]"]),
            ("path.fps=1001", &["path.fps = 1001"]),
            ("output.padding=10", &["output.padding = 10", "1..=9"]),
            ("output.crf=52", &["output.crf = 52", "0..=51"]),
            ("output.video=out.avi", &["output.video", "mp4, mov, mkv"]),
            (
                "output.video=../up.mp4",
                &["output.video = \"../up.mp4\"", "without '/'"],
            ),
            ("output.name=a/b", &["output.name", "'/'"]),
            ("output.name=''", &["output.name", "non-empty"]),
            (
                "output.name=..",
                &["output.name = \"..\"", "neither '.' nor '..'"],
            ),
            ("timing.budget_ms=0", &["timing.budget_ms = 0", "> 0"]),
            (
                "pipeline.channel_capacity=0",
                &["pipeline.channel_capacity = 0", "1..=1024"],
            ),
        ];
        for (set, parts) in cases {
            let e = err(DEFAULT_YAML, &[set]);
            has(&e, parts);
            has(&e, &["from --set"]);
        }
        // Angular allows up to 360 across, and below 180 up and down.
        let ok = [
            "camera.projection=angular",
            "camera.fov_x_deg=360",
            "camera.fov_y_deg=120",
        ]
        .map(String::from);
        parse(DEFAULT_YAML, "d", &ok).unwrap();
        // The edges of the lengths and times are allowed.
        let edges = [
            "cloud.radius=1e-6",
            "cloud.visibility=1e12",
            "camera.position=[-1e12, 1e12, 0]",
            "path.keyframes[4].t=1e9",
        ]
        .map(String::from);
        parse(DEFAULT_YAML, "d", &edges).unwrap();
        let tall = ["camera.projection=angular", "camera.fov_x_deg=360"].map(String::from);
        let e = parse(DEFAULT_YAML, "d", &tall).unwrap_err().to_string();
        has(&e, &["camera.fov_y_deg", "(0, 180)"]);
        let bad = ["camera.projection=angular", "camera.fov_x_deg=361"].map(String::from);
        let e = parse(DEFAULT_YAML, "d", &bad).unwrap_err().to_string();
        has(&e, &["camera.fov_x_deg = 361", "(0, 360]"]);
    }

    #[test]
    fn value_from_file_gets_its_line() {
        let text = "image:\n  width: 64\ncloud:\n  radius: 10\n  levels: 14\n";
        has(
            &err(text, &[]),
            &["cloud.levels = 14 (line 5): allowed 0..=12"],
        );
    }

    #[test]
    fn keyframes() {
        let text = "path:\n  keyframes:\n    - t: 0\n      position: [0, 0, 0]\n      heading_deg: 0\n      pitch_deg: 0\n    - t: 1\n      position: [0, 0, 1]\n      look_at: [0, 0, 5]\n    - t: 2\n      position: [0, 0, 2]\n      look_at: [0, 0, 5]\n    - t: 2\n      position: [0, 0, 3]\n      look_at: [0, 0, 5]\n";
        has(
            &err(text, &[]),
            &["path.keyframes[3].t = 2 (line 13)", "strictly increasing"],
        );
        let text =
            "path:\n  keyframes:\n    - t: 0\n      position: [0, 0, 0]\n      heading_deg: 0\n";
        has(
            &err(text, &[]),
            &[
                "path.keyframes[0] (line 3)",
                "look_at",
                "heading_deg and pitch_deg",
            ],
        );
        let text = "path:\n  keyframes:\n    - position: [0, 0, 0]\n";
        has(&err(text, &[]), &["path.keyframes[0].t", "required"]);
        has(
            &err(
                DEFAULT_YAML,
                &["path.keyframes=[{t: .nan, position: [0,0,0], look_at: [1,0,0]}]"],
            ),
            &["path.keyframes[0].t = NaN", "finite"],
        );
    }

    #[test]
    fn scene_conversion() {
        let sets = [
            "shading.sun_direction=[0, 2, 0]",
            "image.width=64",
            "image.height=48",
        ]
        .map(String::from);
        let c = parse(DEFAULT_YAML, "d", &sets).unwrap();
        let s = c.scene();
        assert_eq!(s.shading.sun_direction, DVec3::Y);
        assert_eq!(s.projection.width, 64);
        assert_eq!(s.clouds.len(), 1);
        assert_eq!(s.options.min_transmittance, 0.2);
        let pose = c.camera_pose();
        assert_eq!(pose.eye, DVec3::new(0.0, 0.0, -2800.0));
    }

    #[test]
    fn empty_and_hostile_inputs_do_not_panic() {
        parse("", "e", &[]).unwrap();
        parse("# only a comment\n", "e", &[]).unwrap();
        for text in [
            "[1, 2]",
            "42",
            "cloud: 3",
            "cloud: [1]",
            "a: &a [*a]",
            "extra_clouds: {x: 1}",
            "\t- x",
        ] {
            let _ = parse(text, "e", &[]);
        }
    }

    mod props {
        use super::super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

            /// Arbitrary YAML-ish text and --set arguments give Ok or a
            /// typed error, never a panic.
            #[test]
            fn parse_never_panics(
                text in "[a-z_:\\-\\[\\]{}, 0-9.\n#&*!'\"]{0,200}",
                set in "[a-z_.\\[\\]0-9]{0,24}=[ -~]{0,24}",
            ) {
                let _ = parse(&text, "prop", &[]);
                let _ = parse(DEFAULT_YAML, "prop", &[set]);
            }

            /// Any in-range level set with --set comes back as set.
            #[test]
            fn set_levels_round_trip(k in 0u32..=12, r in 1.0f64..1e6) {
                let sets = [format!("cloud.levels={k}"), format!("cloud.radius={r}")];
                let c = parse(DEFAULT_YAML, "prop", &sets).unwrap();
                prop_assert_eq!(c.cloud.levels, k);
                prop_assert_eq!(c.cloud.radius, r);
            }

            /// The line scanner finds every key of a generated block config.
            #[test]
            fn line_lookup_finds_generated_keys(n in 1usize..6, pad in 0usize..3) {
                let mut text = String::from("# header\n");
                for i in 0..n {
                    text.push_str(&format!("s{i}:\n"));
                    for _ in 0..pad { text.push('\n'); }
                    for j in 0..3 {
                        text.push_str(&format!("  k{j}: {j}\n"));
                    }
                }
                for i in 0..n {
                    for j in 0..3 {
                        let path = parse_path(&format!("s{i}.k{j}")).unwrap();
                        let want = 2 + i * (4 + pad) + pad + 1 + j;
                        prop_assert_eq!(find_line(&text, &path), Some(want));
                    }
                }
            }
        }
    }
}
