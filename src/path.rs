//! The flight path (issue 3): keyframed camera poses, sampled at
//! `t0 + i/fps` for the i-th frame.
//!
//! Position follows a centripetal Catmull-Rom spline through the keyframes
//! (knots spaced by the square root of the chord length, which never forms
//! cusps or self-intersections inside a segment); the end segments use
//! phantom points mirrored through the end keyframes (`P₋₁ = 2P₀ − P₁`), so
//! the path leaves the first keyframe and reaches the last one heading
//! straight at its neighbour instead of stopping. Orientation is slerped
//! between keyframe quaternions (glam `DQuat`) built from the camera basis
//! right/up/forward as the columns of a rotation (the conventions of
//! [`CameraPose::from_attitude`]); consecutive quaternions are put in the
//! same hemisphere so that a slerp never takes the long way round (no gimbal
//! flips: heading 170° → −170° turns 20°, not 340°).
//!
//! The camera of frame i is a pure function of i and the config: nothing is
//! carried from frame to frame, so any subset of frames renders the same
//! anywhere. At a keyframe's exact time the keyframe's own pose is returned
//! unchanged. Before the first keyframe and after the last the pose holds.

use crate::camera::CameraPose;
use crate::config::{CameraConfig, KeyframeConfig, PathConfig};
use glam::{DMat3, DQuat, DVec3};

/// Why a flight path is invalid. Each message names the config field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PathError {
    /// `path.fps` is not a positive finite number.
    #[error("path.fps is {0}; it must be a positive finite number of frames per second")]
    Fps(f64),
    /// A keyframe field is NaN or infinite.
    #[error("path.keyframes[{index}].{field} is {value}; it must be a finite number")]
    NotFinite {
        /// Keyframe index.
        index: usize,
        /// Field name.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A `camera` field is NaN or infinite (static camera, no keyframes).
    #[error("camera.{field} is {value}; it must be a finite number")]
    CameraNotFinite {
        /// Field name.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// Keyframe times must increase strictly.
    #[error(
        "path.keyframes[{index}].t is {t}, not after path.keyframes[{}].t = {prev}; keyframe times must increase strictly",
        index - 1
    )]
    TimesNotIncreasing {
        /// Keyframe index.
        index: usize,
        /// Its time.
        t: f64,
        /// The previous keyframe's time.
        prev: f64,
    },
    /// `look_at` together with heading or pitch.
    #[error("path.keyframes[{0}] gives look_at and heading_deg/pitch_deg; give one or the other (roll_deg may go with look_at)")]
    LookAtAndAngles(usize),
    /// `look_at` equals the position.
    #[error("path.keyframes[{0}].look_at is at the keyframe's own position (within 1e-9 × (1 + |position|)); the view direction is undefined")]
    LookAtSelf(usize),
}

/// One keyframe, resolved to a pose.
#[derive(Clone, Debug)]
struct Key {
    t: f64,
    pose: CameraPose,
    q: DQuat,
}

/// A sampled flight path: a pure function from time (or frame index) to a
/// [`CameraPose`].
#[derive(Clone, Debug)]
pub struct FlightPath {
    fps: f64,
    keys: Vec<Key>,
}

/// The rotation whose columns are the camera's right, up and forward axes.
pub fn pose_quat(pose: &CameraPose) -> DQuat {
    DQuat::from_mat3(&DMat3::from_cols(pose.right, pose.up, pose.forward)).normalize()
}

/// A pose from an eye and the rotation of [`pose_quat`].
pub fn pose_from_quat(eye: DVec3, q: DQuat) -> CameraPose {
    let m = DMat3::from_quat(q.normalize());
    CameraPose::from_axes(eye, m.x_axis, m.y_axis, m.z_axis)
}

/// Heading and pitch (degrees) of a view direction (SPEC section 1):
/// `forward = (sinψ cosθ, sinθ, cosψ cosθ)`.
pub fn attitude_of(forward: DVec3) -> (f64, f64) {
    let f = forward.normalize();
    let heading = f.x.atan2(f.z).to_degrees();
    let pitch = f.y.clamp(-1.0, 1.0).asin().to_degrees();
    (heading, pitch)
}

/// Whether `look_at` lies too close to `position` to give a view
/// direction: within 10⁻⁹ of `1 + |position|` (metres), where the
/// difference of the two keeps too few bits of either to point anywhere
/// in particular. [`crate::config::Config::validate`] applies the same
/// rule, so a config it accepts always gives a path.
pub fn look_at_too_close(position: [f64; 3], look_at: [f64; 3]) -> bool {
    let eye = DVec3::from_array(position);
    (DVec3::from_array(look_at) - eye).length() <= LOOK_AT_MIN_RELATIVE * (1.0 + eye.length())
}

/// The relative distance of [`look_at_too_close`].
pub const LOOK_AT_MIN_RELATIVE: f64 = 1e-9;

fn finite(index: usize, field: &'static str, value: f64) -> Result<f64, PathError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(PathError::NotFinite {
            index,
            field,
            value,
        })
    }
}

fn key_pose(index: usize, k: &KeyframeConfig) -> Result<CameraPose, PathError> {
    finite(index, "t", k.t)?;
    for (c, name) in k
        .position
        .iter()
        .zip(["position[0]", "position[1]", "position[2]"])
    {
        finite(index, name, *c)?;
    }
    let eye = DVec3::from_array(k.position);
    let roll = finite(index, "roll_deg", k.roll_deg.unwrap_or(0.0))?;
    match k.look_at {
        Some(target) => {
            if k.heading_deg.is_some() || k.pitch_deg.is_some() {
                return Err(PathError::LookAtAndAngles(index));
            }
            for (c, name) in target
                .iter()
                .zip(["look_at[0]", "look_at[1]", "look_at[2]"])
            {
                finite(index, name, *c)?;
            }
            if look_at_too_close(k.position, target) {
                return Err(PathError::LookAtSelf(index));
            }
            let (h, p) = attitude_of(DVec3::from_array(target) - eye);
            Ok(CameraPose::from_attitude(eye, h, p, roll))
        }
        None => {
            let h = finite(index, "heading_deg", k.heading_deg.unwrap_or(0.0))?;
            let p = finite(index, "pitch_deg", k.pitch_deg.unwrap_or(0.0))?;
            Ok(CameraPose::from_attitude(eye, h, p, roll))
        }
    }
}

impl FlightPath {
    /// Builds the path of `path`; with no keyframes the camera is `camera`
    /// (static) from t = 0.
    pub fn new(path: &PathConfig, camera: &CameraConfig) -> Result<Self, PathError> {
        if !(path.fps.is_finite() && path.fps > 0.0) {
            return Err(PathError::Fps(path.fps));
        }
        let mut keys: Vec<Key> = Vec::with_capacity(path.keyframes.len().max(1));
        if path.keyframes.is_empty() {
            let k = KeyframeConfig {
                t: 0.0,
                position: camera.position,
                heading_deg: Some(camera.heading_deg),
                pitch_deg: Some(camera.pitch_deg),
                roll_deg: Some(camera.roll_deg),
                look_at: None,
            };
            let pose = key_pose(0, &k).map_err(|e| match e {
                // Name the field the user wrote.
                PathError::NotFinite { field, value, .. } => {
                    PathError::CameraNotFinite { field, value }
                }
                e => e,
            })?;
            keys.push(Key {
                t: 0.0,
                q: pose_quat(&pose),
                pose,
            });
        }
        for (index, k) in path.keyframes.iter().enumerate() {
            let pose = key_pose(index, k)?;
            if let Some(prev) = keys.last() {
                if k.t <= prev.t {
                    return Err(PathError::TimesNotIncreasing {
                        index,
                        t: k.t,
                        prev: prev.t,
                    });
                }
            }
            let mut q = pose_quat(&pose);
            // Same hemisphere as the previous key: slerp takes the short arc.
            if let Some(prev) = keys.last() {
                if prev.q.dot(q) < 0.0 {
                    q = -q;
                }
            }
            keys.push(Key { t: k.t, pose, q });
        }
        Ok(FlightPath {
            fps: path.fps,
            keys,
        })
    }

    /// Frames per second.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Time of the first keyframe, `t0` (0 without keyframes).
    pub fn start_time(&self) -> f64 {
        self.keys[0].t
    }

    /// Time of the last keyframe.
    pub fn end_time(&self) -> f64 {
        self.keys[self.keys.len() - 1].t
    }

    /// Number of frames from the first keyframe to the last inclusive, at
    /// `fps` (1 for a static camera).
    pub fn frame_count(&self) -> u64 {
        let span = (self.end_time() - self.start_time()) * self.fps;
        // A hair of tolerance so that 3 s at 60 fps gives 181, not 180.
        (span + 1e-9).floor() as u64 + 1
    }

    /// Time of frame index `i` (0-based): `t0 + i/fps`.
    pub fn time_of(&self, i: u64) -> f64 {
        self.start_time() + i as f64 / self.fps
    }

    /// The camera at time `t`.
    pub fn pose_at(&self, t: f64) -> CameraPose {
        let n = self.keys.len();
        if n == 1 || t <= self.keys[0].t || t.is_nan() {
            return self.keys[0].pose;
        }
        if t >= self.keys[n - 1].t {
            return self.keys[n - 1].pose;
        }
        // Segment s: keys[s] .. keys[s + 1], with keys[s].t < t < keys[s+1].t
        // or t equal to keys[s].t.
        let s = self.keys.partition_point(|k| k.t <= t) - 1;
        let (k1, k2) = (&self.keys[s], &self.keys[s + 1]);
        if t == k1.t {
            return k1.pose;
        }
        let u = ((t - k1.t) / (k2.t - k1.t)).clamp(0.0, 1.0);
        let p1 = k1.pose.eye;
        let p2 = k2.pose.eye;
        let p0 = if s == 0 {
            2.0 * p1 - p2
        } else {
            self.keys[s - 1].pose.eye
        };
        let p3 = if s + 2 < n {
            self.keys[s + 2].pose.eye
        } else {
            2.0 * p2 - p1
        };
        let eye = centripetal_catmull_rom(p0, p1, p2, p3, u);
        let q = k1.q.slerp(k2.q, u);
        pose_from_quat(eye, q)
    }

    /// The camera of frame index `i` (0-based).
    pub fn pose_of(&self, i: u64) -> CameraPose {
        self.pose_at(self.time_of(i))
    }
}

/// A point on the centripetal Catmull-Rom segment from `p1` (u = 0) to `p2`
/// (u = 1), by the Barry–Goldman pyramid with knots spaced by
/// `|P_{k+1} − P_k|^½`.
pub fn centripetal_catmull_rom(p0: DVec3, p1: DVec3, p2: DVec3, p3: DVec3, u: f64) -> DVec3 {
    if p1 == p2 {
        return p1;
    }
    // Coincident neighbours would make a knot interval vanish; give them a
    // tiny positive one (the curve then simply starts straight).
    let knot = |a: DVec3, b: DVec3, min: f64| (a - b).length().sqrt().max(min);
    let d12 = knot(p1, p2, 0.0);
    let min = d12 * 1e-6;
    let t0 = 0.0;
    let t1 = t0 + knot(p0, p1, min);
    let t2 = t1 + d12;
    let t3 = t2 + knot(p2, p3, min);
    let t = t1 + (t2 - t1) * u;
    let lerp = |a: DVec3, b: DVec3, ta: f64, tb: f64| {
        a * ((tb - t) / (tb - ta)) + b * ((t - ta) / (tb - ta))
    };
    let a1 = lerp(p0, p1, t0, t1);
    let a2 = lerp(p1, p2, t1, t2);
    let a3 = lerp(p2, p3, t2, t3);
    let b1 = lerp(a1, a2, t0, t2);
    let b2 = lerp(a2, a3, t1, t3);
    lerp(b1, b2, t1, t2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(t: f64, p: [f64; 3], h: f64, pitch: f64, r: f64) -> KeyframeConfig {
        KeyframeConfig {
            t,
            position: p,
            heading_deg: Some(h),
            pitch_deg: Some(pitch),
            roll_deg: Some(r),
            look_at: None,
        }
    }

    fn path(keys: Vec<KeyframeConfig>) -> Result<FlightPath, PathError> {
        FlightPath::new(
            &PathConfig {
                fps: 30.0,
                keyframes: keys,
            },
            &CameraConfig::default(),
        )
    }

    fn angle(a: &CameraPose, b: &CameraPose) -> f64 {
        pose_quat(a).angle_between(pose_quat(b))
    }

    #[test]
    fn keyframes_reproduced_exactly() {
        let keys = vec![
            key(0.0, [0.0, 0.0, -3000.0], 0.0, 0.0, 0.0),
            key(1.5, [100.0, 50.0, -1500.0], 20.0, 5.0, 10.0),
            key(3.0, [0.0, 200.0, 0.0], -30.0, -10.0, -20.0),
            key(4.0, [-300.0, 200.0, 1500.0], 170.0, 0.0, 0.0),
        ];
        let p = path(keys.clone()).unwrap();
        for k in &keys {
            let want = CameraPose::from_attitude(
                DVec3::from_array(k.position),
                k.heading_deg.unwrap(),
                k.pitch_deg.unwrap(),
                k.roll_deg.unwrap(),
            );
            assert_eq!(p.pose_at(k.t), want, "t = {}", k.t);
        }
        assert_eq!(p.frame_count(), 121);
        assert_eq!(p.time_of(45), 1.5);
        assert_eq!(p.pose_of(45), p.pose_at(1.5));
    }

    #[test]
    fn smooth_between_consecutive_frames() {
        let keys = vec![
            key(0.0, [0.0, 0.0, -3000.0], 0.0, 0.0, 0.0),
            key(1.0, [100.0, 50.0, -2000.0], 20.0, 5.0, 10.0),
            key(2.0, [0.0, 200.0, -1000.0], -30.0, -10.0, -20.0),
            key(3.0, [-300.0, 200.0, 0.0], 10.0, 0.0, 0.0),
        ];
        let p = path(keys).unwrap();
        let n = p.frame_count();
        let mut max_step = 0.0f64;
        let mut max_turn = 0.0f64;
        let mut max_accel = 0.0f64;
        for i in 1..n {
            let a = p.pose_of(i - 1);
            let b = p.pose_of(i);
            max_step = max_step.max((b.eye - a.eye).length());
            max_turn = max_turn.max(angle(&a, &b));
            if i + 1 < n {
                let c = p.pose_of(i + 1);
                // Second difference: velocity changes gently frame to frame.
                max_accel = max_accel.max(((c.eye - b.eye) - (b.eye - a.eye)).length());
            }
            // Axes stay orthonormal.
            assert!((b.right.length() - 1.0).abs() < 1e-12);
            assert!(b.right.dot(b.forward).abs() < 1e-12);
            assert!((b.up - b.forward.cross(b.right)).length() < 1e-12);
        }
        // About 1000 m/s at 30 fps ≈ 33 m a frame: no jumps.
        assert!(max_step < 60.0, "step {max_step}");
        assert!(max_turn < 3f64.to_radians(), "turn {max_turn}");
        assert!(max_accel < 5.0, "accel {max_accel}");
    }

    #[test]
    fn slerp_takes_the_short_way() {
        let p = path(vec![
            key(0.0, [0.0; 3], 170.0, 0.0, 0.0),
            key(1.0, [0.0, 0.0, 10.0], -170.0, 0.0, 0.0),
        ])
        .unwrap();
        let mid = p.pose_at(0.5);
        let (h, pitch) = attitude_of(mid.forward);
        assert!((h.abs() - 180.0).abs() < 1e-6, "heading {h}");
        assert!(pitch.abs() < 1e-9);
        for i in 1..p.frame_count() {
            assert!(angle(&p.pose_of(i - 1), &p.pose_of(i)) < 1f64.to_radians());
        }
        // Through the vertical: pitch 80 → 100 (over the top) stays smooth.
        let p = path(vec![
            key(0.0, [0.0; 3], 0.0, 80.0, 0.0),
            key(1.0, [0.0, 0.0, 10.0], 180.0, 80.0, 180.0),
        ])
        .unwrap();
        for i in 1..p.frame_count() {
            assert!(angle(&p.pose_of(i - 1), &p.pose_of(i)) < 1f64.to_radians());
        }
    }

    #[test]
    fn static_cases() {
        let p = path(vec![]).unwrap();
        let cam = CameraConfig::default();
        let want = CameraPose::from_attitude(DVec3::from_array(cam.position), 0.0, 0.0, 0.0);
        assert_eq!(p.frame_count(), 1);
        assert_eq!(p.pose_of(0), want);
        assert_eq!(p.pose_of(17), want);
        let one = path(vec![key(2.0, [1.0, 2.0, 3.0], 40.0, 0.0, 0.0)]).unwrap();
        assert_eq!(one.start_time(), 2.0);
        assert_eq!(one.pose_of(5), one.pose_of(0));
    }

    #[test]
    fn look_at_points_the_camera() {
        let mut k = key(0.0, [0.0, 0.0, -1000.0], 0.0, 0.0, 0.0);
        k.heading_deg = None;
        k.pitch_deg = None;
        k.look_at = Some([1000.0, 0.0, 0.0]);
        let p = path(vec![k.clone()]).unwrap();
        let f = p.pose_of(0).forward;
        assert!((f - DVec3::new(1.0, 0.0, 1.0).normalize()).length() < 1e-12);
        k.look_at = Some([0.0, 0.0, -1000.0]);
        assert_eq!(path(vec![k.clone()]).unwrap_err(), PathError::LookAtSelf(0));
        k.look_at = Some([1.0, 0.0, 0.0]);
        k.pitch_deg = Some(3.0);
        assert_eq!(path(vec![k]).unwrap_err(), PathError::LookAtAndAngles(0));
    }

    #[test]
    fn bad_paths_name_the_field() {
        let e = path(vec![
            key(1.0, [0.0; 3], 0.0, 0.0, 0.0),
            key(1.0, [1.0; 3], 0.0, 0.0, 0.0),
        ])
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("path.keyframes[1].t") && e.contains("increase"),
            "{e}"
        );
        let e = path(vec![key(0.0, [0.0, f64::NAN, 0.0], 0.0, 0.0, 0.0)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("path.keyframes[0].position[1]") && e.contains("NaN"),
            "{e}"
        );
        let e = path(vec![key(0.0, [0.0; 3], f64::INFINITY, 0.0, 0.0)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("heading_deg") && e.contains("inf"), "{e}");
        let e = FlightPath::new(
            &PathConfig {
                fps: 0.0,
                keyframes: vec![],
            },
            &CameraConfig::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("path.fps"), "{e}");
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        /// A keyframe at `t`: heading, pitch and roll anywhere (up to ±10⁴°),
        /// or a look_at point any distance away in any direction.
        fn keyframe(t: f64) -> impl Strategy<Value = KeyframeConfig> {
            let coord = prop_oneof![-1e4f64..1e4, -1e12f64..1e12];
            let angle = -1e4f64..1e4;
            (
                prop::array::uniform3(coord),
                prop::option::of((angle.clone(), angle.clone())),
                prop::option::of(angle),
                (prop::array::uniform3(-1.0f64..1.0), -3.0f64..6.0),
            )
                .prop_filter_map(
                    "a look_at off the position",
                    move |(p, hp, roll, (dir, lg))| {
                        let look_at = match hp {
                            Some(_) => None,
                            None => {
                                let d = DVec3::from_array(dir);
                                let target = DVec3::from_array(p) + d * 10f64.powf(lg);
                                (d.length() > 1e-3 && target != DVec3::from_array(p))
                                    .then_some(target.to_array())?
                                    .into()
                            }
                        };
                        Some(KeyframeConfig {
                            t,
                            position: p,
                            heading_deg: hp.map(|x| x.0),
                            pitch_deg: hp.map(|x| x.1),
                            roll_deg: roll,
                            look_at,
                        })
                    },
                )
        }

        /// One to six keyframes, from any start, apart by a microsecond to
        /// a hundred seconds.
        fn keyframes() -> impl Strategy<Value = Vec<KeyframeConfig>> {
            (
                -1e6f64..1e6,
                prop::collection::vec(prop_oneof![1e-6f64..1e-3, 1e-2f64..100.0], 0..6),
            )
                .prop_flat_map(|(t0, gaps)| {
                    let times: Vec<f64> = std::iter::once(t0)
                        .chain(gaps.iter().scan(t0, |t, g| {
                            *t += g;
                            Some(*t)
                        }))
                        .collect();
                    times.into_iter().map(keyframe).collect::<Vec<_>>()
                })
                .prop_filter("strictly increasing times", |ks| {
                    ks.windows(2).all(|w| w[0].t < w[1].t)
                })
        }

        fn orthonormal(p: &CameraPose) -> bool {
            let axes = [p.right, p.up, p.forward];
            let unit = axes.iter().all(|a| (a.length() - 1.0).abs() < 1e-9);
            let square = p.right.dot(p.up).abs() < 1e-9
                && p.up.dot(p.forward).abs() < 1e-9
                && p.forward.dot(p.right).abs() < 1e-9;
            // Right-handed as SPEC section 1's axes: right × up = forward.
            let handed = (p.right.cross(p.up) - p.forward).length() < 1e-9;
            unit && square && handed
        }

        proptest! {
            #![proptest_config(ProptestConfig {
                cases: 512,
                failure_persistence: None,
                rng_seed: proptest::test_runner::RngSeed::Fixed(20261224),
                ..ProptestConfig::default()
            })]

            /// Any keyframes `validate` allows give a path whose every pose
            /// is finite and a rotation, which passes through each keyframe
            /// exactly, and whose eye between two keyframes stays near them.
            #[test]
            fn any_valid_path_gives_rotations_through_its_keyframes(
                keys in keyframes(),
                fps in prop_oneof![Just(30.0), 1e-3f64..1000.0],
                probes in prop::collection::vec(-0.2f64..1.2, 8),
            ) {
                let path = PathConfig { fps, keyframes: keys.clone() };
                let cfg = crate::config::Config { path: path.clone(), ..Default::default() };
                prop_assume!(cfg.validate().is_ok());
                let p = FlightPath::new(&path, &cfg.camera).unwrap();
                for (i, k) in keys.iter().enumerate() {
                    let got = p.pose_at(k.t);
                    prop_assert_eq!(got, key_pose(i, k).unwrap(), "keyframe {}", i);
                }
                let (t0, t1) = (p.start_time(), p.end_time());
                let frames = p.frame_count();
                let samples = probes.iter().map(|u| t0 + (t1 - t0) * u)
                    .chain([0, 1, frames / 2, frames.saturating_sub(1)].map(|i| p.time_of(i)));
                for t in samples {
                    let pose = p.pose_at(t);
                    prop_assert!(pose.eye.is_finite(), "t {}: eye {}", t, pose.eye);
                    prop_assert!(orthonormal(&pose), "t {}: {:?}", t, pose);
                    // Between keys s and s + 1 the centripetal curve keeps
                    // within its four points' reach.
                    let s = keys.partition_point(|k| k.t <= t).clamp(1, keys.len()) - 1;
                    let at = |i: usize| DVec3::from_array(keys[i.min(keys.len() - 1)].position);
                    let p1 = at(s);
                    let reach = [s.saturating_sub(1), s + 1, s + 2]
                        .map(|i| (at(i) - p1).length())
                        .into_iter()
                        .fold(0.0, f64::max);
                    prop_assert!(
                        (pose.eye - p1).length() <= 2.0 * reach * (1.0 + 1e-12) + 1e-9 * p1.length(),
                        "t {}: eye {} is {} from key {} (reach {})", t, pose.eye, (pose.eye - p1).length(), s, reach
                    );
                }
            }
        }
    }
}
