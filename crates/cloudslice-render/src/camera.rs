//! Frames of reference and projection (SPEC sections 1 and 2).
//!
//! The world is metres with x east, y up, z north; the camera has x right,
//! y up, z forward. [`CameraPose`] is the seed's matrix `M` (step 1,
//! `p_i = M p_i^0`): a rigid world→camera map. [`Projection`] turns pixel
//! (column i, row j) into a ray and, for the fast algorithm, into the β-slice
//! of its column and its slope inside that slice.

use glam::{DMat3, DMat4, DVec3};
use serde::{Deserialize, Serialize};

/// The camera's position and orientation: the seed's world→camera map `M`
/// (SPEC section 1). All three axes are unit vectors in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// Eye position, world metres.
    pub eye: DVec3,
    /// Camera x axis (right), world.
    pub right: DVec3,
    /// Camera y axis (up), world.
    pub up: DVec3,
    /// Camera z axis (forward, the viewing direction), world.
    pub forward: DVec3,
}

impl CameraPose {
    /// Builds the pose from heading ψ (degrees clockwise from north), pitch θ
    /// (nose up positive) and roll φ (right wing down positive), applied in
    /// that order (SPEC section 1).
    pub fn from_attitude(eye: DVec3, heading_deg: f64, pitch_deg: f64, roll_deg: f64) -> Self {
        let (sh, ch) = heading_deg.to_radians().sin_cos();
        let (sp, cp) = pitch_deg.to_radians().sin_cos();
        let (sr, cr) = roll_deg.to_radians().sin_cos();
        let forward = DVec3::new(sh * cp, sp, ch * cp);
        let right = DVec3::new(ch, 0.0, -sh);
        let up = DVec3::new(-sh * sp, cp, -ch * sp);
        // Roll turns right and up about forward; right wing down is positive.
        let right_rolled = right * cr - up * sr;
        let up_rolled = up * cr + right * sr;
        CameraPose {
            eye,
            right: right_rolled,
            up: up_rolled,
            forward,
        }
    }

    /// Builds a pose from three orthonormal axes (used by the flight path,
    /// whose orientation comes from a quaternion).
    pub fn from_axes(eye: DVec3, right: DVec3, up: DVec3, forward: DVec3) -> Self {
        CameraPose {
            eye,
            right,
            up,
            forward,
        }
    }

    /// The rotation part of `M`: rows are right, up, forward.
    pub fn rotation(&self) -> DMat3 {
        DMat3::from_cols(self.right, self.up, self.forward).transpose()
    }

    /// `M p`: a world point in camera coordinates (SPEC section 1).
    #[inline]
    pub fn world_to_camera(&self, p: DVec3) -> DVec3 {
        let q = p - self.eye;
        DVec3::new(q.dot(self.right), q.dot(self.up), q.dot(self.forward))
    }

    /// A world direction (or offset) in camera coordinates: `M` without the
    /// translation. Lengths are unchanged, so radii are too.
    #[inline]
    pub fn rotate_to_camera(&self, v: DVec3) -> DVec3 {
        DVec3::new(v.dot(self.right), v.dot(self.up), v.dot(self.forward))
    }

    /// `M` as a 4×4 matrix acting on column vectors (for the EXR
    /// `worldToCamera` attribute and for anyone rebuilding our rays).
    pub fn world_to_camera_matrix(&self) -> DMat4 {
        let r = self.rotation();
        let t = -(r * self.eye);
        DMat4::from_cols(
            r.x_axis.extend(0.0),
            r.y_axis.extend(0.0),
            r.z_axis.extend(0.0),
            t.extend(1.0),
        )
    }
}

/// How pixels map to ray directions (SPEC section 2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProjectionKind {
    /// Flat image plane, square pixels by default; what a simulator channel uses.
    Pinhole,
    /// The seed's own image: equal angles per column (β) and per row (α).
    Angular,
}

/// The fixed geometry of one image column: its β-slice (SPEC section 2).
#[derive(Clone, Copy, Debug)]
pub struct ColumnSlice {
    /// cos β_i.
    pub cos_beta: f64,
    /// sin β_i.
    pub sin_beta: f64,
}

impl ColumnSlice {
    /// Signed distance of a camera-space point from the slice plane,
    /// `x cosβ − z sinβ` (seed eqs. 1 and 3; the normal has unit length).
    #[inline]
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        p.x * self.cos_beta - p.z * self.sin_beta
    }

    /// Coordinate of a camera-space point along the slice's forward line,
    /// `a = z cosβ + x sinβ` (seed step 4).
    #[inline]
    pub fn forward_coordinate(&self, p: DVec3) -> f64 {
        p.z * self.cos_beta + p.x * self.sin_beta
    }
}

/// Rows the fast renderer computes together (one SIMD-friendly run; the
/// padding of [`Projection::column_lanes`]).
pub const ROW_LANES: usize = 8;

/// The run of [`ROW_LANES`] rows from row `j` of a column's
/// [`Projection::column_lanes`] `(cos γ, sin γ)`.
#[inline]
pub fn lane_run<'a>(
    (cos_col, sin_col): (&'a [f64], &'a [f64]),
    j: usize,
) -> (&'a [f64; ROW_LANES], &'a [f64; ROW_LANES]) {
    let run = j..j + ROW_LANES;
    (
        cos_col[run.clone()].try_into().unwrap(),
        sin_col[run].try_into().unwrap(),
    )
}

/// Pixel→ray geometry of one image size and field of view, with the
/// per-column and per-row tables of seed step 6 precomputed.
#[derive(Clone, Debug)]
pub struct Projection {
    /// Pinhole or angular.
    pub kind: ProjectionKind,
    /// Image width W in pixels (columns).
    pub width: u32,
    /// Image height H in pixels (rows).
    pub height: u32,
    /// Horizontal field of view, radians.
    pub fov_x: f64,
    /// Vertical field of view, radians.
    pub fov_y: f64,
    columns: Vec<ColumnSlice>,
    /// Pinhole: `1/sqrt(1+u_i²)` per column. Angular: 1.
    column_inv_s: Vec<f64>,
    /// Pinhole: `v_j`. Angular: `tan α_j`. Per row.
    row_v: Vec<f64>,
    /// Unit ray direction inside its slice, `(cos γ, sin γ)`, column-major
    /// (`i * H + j`), γ being the ray's angle above the slice's forward line.
    slice_dir: Vec<[f64; 2]>,
    /// The same directions as structure of arrays, `cos γ` then `sin γ`,
    /// each column padded with [`ROW_LANES`] zeros (stride `H + ROW_LANES`)
    /// so that a run of rows can be loaded whole from any row.
    lane_cos: Vec<f64>,
    lane_sin: Vec<f64>,
    tan_half_x: f64,
    tan_half_y: f64,
    rect: RectConstants,
}

/// The constants of [`Projection::screen_rect`]'s pinhole formula: pixel
/// coordinate `x0 + kx·u` of the slope `u`, `y0 − ky·v` of `v`, and the
/// image size as floats.
#[derive(Clone, Copy, Debug, PartialEq)]
struct RectConstants {
    kx: f64,
    ky: f64,
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
}

impl Projection {
    /// Builds the projection. `fov_y_deg` of `None` means: from the aspect
    /// ratio with square pixels (pinhole) or equal angles per pixel (angular).
    pub fn new(
        kind: ProjectionKind,
        width: u32,
        height: u32,
        fov_x_deg: f64,
        fov_y_deg: Option<f64>,
    ) -> Self {
        let fov_x = fov_x_deg.to_radians();
        let w = width as f64;
        let h = height as f64;
        let fov_y = match (fov_y_deg, kind) {
            (Some(f), _) => f.to_radians(),
            (None, ProjectionKind::Pinhole) => 2.0 * ((fov_x / 2.0).tan() * h / w).atan(),
            (None, ProjectionKind::Angular) => fov_x * h / w,
        };
        let tan_half_x = (fov_x / 2.0).tan();
        let tan_half_y = (fov_y / 2.0).tan();
        let mut columns = Vec::with_capacity(width as usize);
        let mut column_inv_s = Vec::with_capacity(width as usize);
        for i in 0..width {
            let (beta, inv_s) = match kind {
                ProjectionKind::Pinhole => {
                    let u = tan_half_x * (2.0 * (i as f64 + 0.5) / w - 1.0);
                    (u.atan(), 1.0 / (1.0 + u * u).sqrt())
                }
                ProjectionKind::Angular => (fov_x * ((i as f64 + 0.5) / w - 0.5), 1.0),
            };
            let (sin_beta, cos_beta) = beta.sin_cos();
            columns.push(ColumnSlice { cos_beta, sin_beta });
            column_inv_s.push(inv_s);
        }
        let row_v: Vec<f64> = (0..height)
            .map(|j| match kind {
                ProjectionKind::Pinhole => tan_half_y * (1.0 - 2.0 * (j as f64 + 0.5) / h),
                ProjectionKind::Angular => (fov_y * (0.5 - (j as f64 + 0.5) / h)).tan(),
            })
            .collect();
        let mut slice_dir = Vec::with_capacity(width as usize * height as usize);
        for inv_s in &column_inv_s {
            for v in &row_v {
                let b = v * inv_s;
                let n = 1.0 / (1.0 + b * b).sqrt();
                slice_dir.push([n, b * n]);
            }
        }
        let stride = height as usize + ROW_LANES;
        let mut lane_cos = vec![0.0; width as usize * stride];
        let mut lane_sin = vec![0.0; width as usize * stride];
        for (k, [cg, sg]) in slice_dir.iter().enumerate() {
            let (i, j) = (k / height as usize, k % height as usize);
            lane_cos[i * stride + j] = *cg;
            lane_sin[i * stride + j] = *sg;
        }
        Projection {
            kind,
            width,
            height,
            fov_x,
            fov_y,
            columns,
            column_inv_s,
            row_v,
            slice_dir,
            lane_cos,
            lane_sin,
            tan_half_x,
            tan_half_y,
            rect: RectConstants {
                kx: 0.5 * w / tan_half_x,
                ky: 0.5 * h / tan_half_y,
                x0: 0.5 * w - 0.5,
                y0: 0.5 * h - 0.5,
                w,
                h,
            },
        }
    }

    /// The β-slice of column `i`.
    #[inline]
    pub fn column(&self, i: u32) -> ColumnSlice {
        self.columns[i as usize]
    }

    /// All columns' slices, left to right.
    pub fn columns(&self) -> &[ColumnSlice] {
        &self.columns
    }

    /// Slope `B_ij` of the ray of pixel (i, j) inside its slice (SPEC section 2).
    #[inline]
    pub fn slope(&self, i: u32, j: u32) -> f64 {
        self.row_v[j as usize] * self.column_inv_s[i as usize]
    }

    /// Unit direction `(cos γ, sin γ)` of pixel (i, j)'s ray in its slice's
    /// (forward, up) coordinates; `tan γ = B_ij`.
    #[inline]
    pub fn slice_direction(&self, i: u32, j: u32) -> [f64; 2] {
        self.slice_dir[i as usize * self.height as usize + j as usize]
    }

    /// The slice directions of column `i`, rows top to bottom.
    #[inline]
    pub fn column_slice_directions(&self, i: u32) -> &[[f64; 2]] {
        let h = self.height as usize;
        &self.slice_dir[i as usize * h..(i as usize + 1) * h]
    }

    /// Column `i`'s slice directions as `(cos γ, sin γ)` arrays of
    /// `H + ROW_LANES` rows, the last [`ROW_LANES`] zero: any [`ROW_LANES`]
    /// consecutive rows from a real row can be read as one run.
    #[inline]
    pub fn column_lanes(&self, i: u32) -> (&[f64], &[f64]) {
        let stride = self.height as usize + ROW_LANES;
        let range = i as usize * stride..(i as usize + 1) * stride;
        (&self.lane_cos[range.clone()], &self.lane_sin[range])
    }

    /// The run of [`ROW_LANES`] rows from row `j` of column `i`'s
    /// [`Self::column_lanes`]: `(cos γ, sin γ)` per row.
    #[inline]
    pub fn run_lanes(&self, i: u32, j: usize) -> (&[f64; ROW_LANES], &[f64; ROW_LANES]) {
        lane_run(self.column_lanes(i), j)
    }

    /// Unit ray direction of pixel (i, j) in camera coordinates, built from
    /// the slice geometry so that both renderers use the very same ray.
    #[inline]
    pub fn ray_direction(&self, i: u32, j: u32) -> DVec3 {
        let c = self.columns[i as usize];
        let [cg, sg] = self.slice_direction(i, j);
        DVec3::new(cg * c.sin_beta, sg, cg * c.cos_beta)
    }

    /// The un-normalised direction SPEC section 2 gives for pixel (i, j):
    /// `(u_i, v_j, 1)` for pinhole, `(cosα sinβ, sinα, cosα cosβ)` for angular.
    pub fn spec_direction(&self, i: u32, j: u32) -> DVec3 {
        let w = self.width as f64;
        let h = self.height as f64;
        match self.kind {
            ProjectionKind::Pinhole => DVec3::new(
                self.tan_half_x * (2.0 * (i as f64 + 0.5) / w - 1.0),
                self.tan_half_y * (1.0 - 2.0 * (j as f64 + 0.5) / h),
                1.0,
            ),
            ProjectionKind::Angular => {
                let beta = self.fov_x * ((i as f64 + 0.5) / w - 0.5);
                let alpha = self.fov_y * (0.5 - (j as f64 + 0.5) / h);
                DVec3::new(
                    alpha.cos() * beta.sin(),
                    alpha.sin(),
                    alpha.cos() * beta.cos(),
                )
            }
        }
    }

    /// The most adjacent columns whose first and last β-slices are at most
    /// a quarter turn apart: the widest band of columns the fast renderer
    /// may descend the tree for at once, as its slice test of a band
    /// ([`crate::fast::band_meets`]) holds only for bands narrower than a
    /// half turn. A pinhole image is narrower than a half turn whole; an
    /// angular one may be up to a whole turn wide (`camera.fov_x_deg` ≤
    /// 360), and one band across it missed every sphere that its edge
    /// planes passed on the same side (found by `tests/random_agreement.rs`:
    /// 207°, 28 columns in one band, 18% of the hits lost).
    pub fn max_band_columns(&self) -> u32 {
        match self.kind {
            ProjectionKind::Pinhole => self.width,
            ProjectionKind::Angular => {
                // Edge slices (n − 1) column steps apart: (n − 1)·Δβ ≤ π/2.
                let step = self.fov_x / self.width as f64;
                let n = (std::f64::consts::FRAC_PI_2 / step).floor() + 1.0;
                n.clamp(1.0, self.width as f64) as u32
            }
        }
    }

    /// Angular size of one pixel at the image centre, radians (for level of
    /// detail).
    pub fn pixel_angle(&self) -> f64 {
        match self.kind {
            ProjectionKind::Pinhole => 2.0 * self.tan_half_x / self.width as f64,
            ProjectionKind::Angular => self.fov_x / self.width as f64,
        }
    }

    /// Rows of column `i` whose slope lies in `[b_lo, b_hi]` (either end may
    /// be infinite), widened by one row each side so that rounding never
    /// drops a ray: the per-ray test decides the edge rows. Returns an
    /// inclusive range, or `None` when empty.
    pub fn rows_for_slopes(&self, i: u32, b_lo: f64, b_hi: f64) -> Option<(u32, u32)> {
        let h = self.height as f64;
        // Row coordinate (continuous, row centres at integers) of a slope; rows
        // go top to bottom, so a larger slope is a smaller row.
        let row_of = |b: f64| -> f64 {
            match self.kind {
                ProjectionKind::Pinhole => {
                    let v = b / self.column_inv_s[i as usize];
                    0.5 * h * (1.0 - v / self.tan_half_y) - 0.5
                }
                ProjectionKind::Angular => h * (0.5 - b.atan() / self.fov_y) - 0.5,
            }
        };
        let top = if b_hi == f64::INFINITY {
            0.0
        } else {
            (ceil_fast(row_of(b_hi)) - 1.0).max(0.0)
        };
        let bottom = if b_lo == f64::NEG_INFINITY {
            h - 1.0
        } else {
            (floor_fast(row_of(b_lo)) + 1.0).min(h - 1.0)
        };
        // NaN compares false, so a NaN bound gives the empty range.
        if top <= bottom {
            Some((top as u32, bottom as u32))
        } else {
            None
        }
    }

    /// Columns whose β-slice can meet the sphere of camera-space centre `c`
    /// and radius `r`, widened by one column each side (the per-column slice
    /// test decides the edges); inclusive, `None` when empty. The slices
    /// tangent to the sphere have `tan β = (xz ± r√(x² + z² − r²))/(z² − r²)`,
    /// the seed's α formula turned on its side; when the sphere reaches the
    /// eye's side plane (z ≤ r) every column is returned.
    pub fn columns_for_sphere(&self, c: DVec3, r: f64) -> Option<(u32, u32)> {
        let all = Some((0, self.width - 1));
        let (x, z) = (c.x, c.z);
        let r2 = r * r;
        let big_a = x * x + z * z - r2;
        if big_a <= 0.0 || z <= r {
            return all;
        }
        if self.kind == ProjectionKind::Angular && self.fov_x >= std::f64::consts::PI {
            // tan β is not monotone over such a view.
            return all;
        }
        let s = r * big_a.sqrt();
        let den = z * z - r2;
        let (u1, u2) = ((x * z - s) / den, (x * z + s) / den);
        let w = self.width as f64;
        let col_of = |u: f64| -> f64 {
            match self.kind {
                ProjectionKind::Pinhole => 0.5 * w * (u / self.tan_half_x + 1.0) - 0.5,
                ProjectionKind::Angular => w * (u.atan() / self.fov_x + 0.5) - 0.5,
            }
        };
        let lo = (ceil_fast(col_of(u1)) - 1.0).max(0.0);
        let hi = (floor_fast(col_of(u2)) + 1.0).min(w - 1.0);
        if lo <= hi {
            Some((lo as u32, hi as u32))
        } else {
            None
        }
    }

    /// The sphere's bounding rectangle on the image: `(columns, rows)`,
    /// inclusive, conservative (every pixel whose ray meets the sphere is
    /// inside). For a pinhole sphere wholly in front (the common case): the
    /// pixel centres between its tangent planes, with one shared reciprocal;
    /// otherwise [`Projection::columns_for_sphere`] and
    /// [`Projection::rows_for_sphere`], widened by a pixel.
    ///
    /// `round_instructions`: the caller's build has SSE4.1's `roundsd` (or
    /// is not x86-64), so `floor` and `ceil` are one instruction each;
    /// otherwise they are formed from truncations (`ceil_small`), which
    /// beat the libm call that baseline x86-64 makes of them. Both give
    /// the same integers. In the fast renderer's x86-64-v3 build, the
    /// instructions made table1 level 10 exact 0.986 / 0.992, LOD 0.987,
    /// level 8 0.993 and 1920×1080 0.993 (`bench --trial-pairs 150`,
    /// session 20; level 6 even); written so, the four roundings become
    /// two `vroundpd` (interleaved against the truncations, 9 rounds:
    /// level 10 0.91–0.93, LOD 0.94–0.95, 1920×1080 0.94–0.97, on a
    /// noisy host).
    #[inline(always)]
    pub fn screen_rect(
        &self,
        c: DVec3,
        r: f64,
        round_instructions: bool,
    ) -> Option<((u32, u32), (u32, u32))> {
        // Pinhole rays all run towards +z: a sphere wholly behind the
        // image plane's parallel through the eye is never met.
        if self.kind == ProjectionKind::Pinhole && c.z <= -r {
            return None;
        }
        let r2 = r * r;
        let zz = c.z * c.z - r2;
        let au = c.x * c.x + zz;
        let av = c.y * c.y + zz;
        if self.kind != ProjectionKind::Pinhole || c.z <= r || au <= 0.0 || av <= 0.0 {
            return Some((self.columns_for_sphere(c, r)?, self.rows_for_sphere(c, r)?));
        }
        let inv = 1.0 / zz;
        let su = r * au.sqrt();
        let sv = r * av.sqrt();
        let k = &self.rect;
        // Column 0.5w(u/tanX + 1) − 0.5, row 0.5h(1 − v/tanY) − 0.5.
        let col_lo = ((c.x * c.z - su) * inv) * k.kx + k.x0;
        let col_hi = ((c.x * c.z + su) * inv) * k.kx + k.x0;
        let row_lo = k.y0 - ((c.y * c.z + sv) * inv) * k.ky;
        let row_hi = k.y0 - ((c.y * c.z - sv) * inv) * k.ky;
        // The pixel centres inside [lo, hi], clipped: the tangent planes are
        // exact, so only rounding needs a margin (RECT_MARGIN, far above
        // the ~1e-11 px error of these few operations). Not the other
        // paths' one-pixel widening: at level 8 a 7-row sphere would take
        // 9 rows, two runs of ROW_LANES instead of one. The bounds are
        // clamped to [−1, size] first, so that the integer conversions
        // below cannot overflow.
        let ceil = |x: f64| {
            if round_instructions {
                x.ceil() as i32
            } else {
                ceil_small(x)
            }
        };
        let floor = |x: f64| {
            if round_instructions {
                x.floor() as i32
            } else {
                floor_small(x)
            }
        };
        let i0 = ceil((col_lo - RECT_MARGIN).max(-1.0).min(k.w));
        let i1 = floor((col_hi + RECT_MARGIN).max(-1.0).min(k.w));
        let j0 = ceil((row_lo - RECT_MARGIN).max(-1.0).min(k.h));
        let j1 = floor((row_hi + RECT_MARGIN).max(-1.0).min(k.h));
        let (i0, i1) = (i0.max(0), i1.min(self.width as i32 - 1));
        let (j0, j1) = (j0.max(0), j1.min(self.height as i32 - 1));
        if i0 <= i1 && j0 <= j1 {
            Some(((i0 as u32, i1 as u32), (j0 as u32, j1 as u32)))
        } else {
            None
        }
    }

    /// Rows whose rays, in any column, can meet the sphere of camera-space
    /// centre `c` and radius `r`, widened by one row each side; inclusive,
    /// `None` when empty. With [`Projection::columns_for_sphere`] this is the
    /// sphere's bounding rectangle on the image: conservative, cheap, for
    /// culling. Pinhole: the planes through the x axis tangent to the sphere,
    /// `v = (yz ± r√(y² + z² − r²))/(z² − r²)`; angular: the elevation cone
    /// `asin(y/|c|) ± asin(r/|c|)`.
    pub fn rows_for_sphere(&self, c: DVec3, r: f64) -> Option<(u32, u32)> {
        let all = Some((0, self.height - 1));
        let r2 = r * r;
        let h = self.height as f64;
        let (top, bottom) = match self.kind {
            ProjectionKind::Pinhole => {
                let (y, z) = (c.y, c.z);
                let big_a = y * y + z * z - r2;
                if big_a <= 0.0 || z <= r {
                    return all;
                }
                let s = r * big_a.sqrt();
                let den = z * z - r2;
                let (v_lo, v_hi) = ((y * z - s) / den, (y * z + s) / den);
                let row_of = |v: f64| 0.5 * h * (1.0 - v / self.tan_half_y) - 0.5;
                (row_of(v_hi), row_of(v_lo))
            }
            ProjectionKind::Angular => {
                let len2 = c.length_squared();
                if len2 <= r2 {
                    return all;
                }
                let len = len2.sqrt();
                let centre = (c.y / len).asin();
                let half = (r / len).asin();
                let row_of = |alpha: f64| h * (0.5 - alpha / self.fov_y) - 0.5;
                (row_of(centre + half), row_of(centre - half))
            }
        };
        let top = (ceil_fast(top) - 1.0).max(0.0);
        let bottom = (floor_fast(bottom) + 1.0).min(h - 1.0);
        if top <= bottom {
            Some((top as u32, bottom as u32))
        } else {
            None
        }
    }

    /// Rows of column `i` whose rays can meet the circle of centre (a, b)
    /// and radius ρ in the column's slice (SPEC section 5 step 4): all rows
    /// when the eye is inside the circle, else the tangent cone, computed by
    /// the seed's closed form when the circle lies wholly in front of the eye
    /// and by angles when it straddles the eye's plane.
    pub fn rows_for_circle(&self, i: u32, a: f64, b: f64, rho: f64) -> Option<(u32, u32)> {
        let rho2 = rho * rho;
        let big_a = a * a + b * b - rho2;
        if big_a <= 0.0 {
            // Eye inside (or on) the circle: every ray of the slice meets it.
            return Some((0, self.height - 1));
        }
        if a > rho {
            // Wholly in front: the seed's tangent slopes (ab ± ρ√A)/(a² − ρ²).
            let s = rho * big_a.sqrt();
            let den = a * a - rho2;
            let b1 = (a * b - s) / den;
            let b2 = (a * b + s) / den;
            return self.rows_for_slopes(i, b1, b2);
        }
        // Straddles or lies behind the eye's plane: angles, clipped to the
        // half-plane a > 0 that rays can reach.
        let centre = b.atan2(a);
        let half = (rho / (a * a + b * b).sqrt()).asin();
        let lo = centre - half;
        let hi = centre + half;
        let quarter = std::f64::consts::FRAC_PI_2;
        if hi <= -quarter || lo >= quarter {
            return None;
        }
        let b_lo = if lo <= -quarter {
            f64::NEG_INFINITY
        } else {
            lo.tan()
        };
        let b_hi = if hi >= quarter {
            f64::INFINITY
        } else {
            hi.tan()
        };
        self.rows_for_slopes(i, b_lo, b_hi)
    }
}

/// Margin, in pixels, of [`Projection::screen_rect`]'s exact rectangle.
const RECT_MARGIN: f64 = 1e-6;

/// `x.floor()` for the pixel-index range, without the libm call that
/// baseline x86-64 needs (no SSE4.1 `roundsd`). Values far outside the
/// image saturate, which the callers clamp anyway; NaN stays NaN.
#[inline]
fn floor_fast(x: f64) -> f64 {
    // Beyond 2^52 every f64 is an integer already (and NaN stays NaN).
    if x.is_nan() || x.abs() >= 1e15 {
        return x;
    }
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// `ceil(x)` for `x` in [−1, 2³¹): truncation towards zero, plus one
/// where that fell below `x`.
#[inline]
fn ceil_small(x: f64) -> i32 {
    let t = x as i32;
    t + ((t as f64) < x) as i32
}

/// `floor(x)` for `x` in [−1, 2³¹), as [`ceil_small`].
#[inline]
fn floor_small(x: f64) -> i32 {
    let t = x as i32;
    t - ((t as f64) > x) as i32
}

/// `x.ceil()`, as [`floor_fast`].
#[inline]
fn ceil_fast(x: f64) -> f64 {
    -floor_fast(-x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded uniform [0, 1) generator (64-bit LCG) for the property tests.
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn fast_floor_and_ceil() {
        for x in [
            -3.5,
            -3.0,
            -0.2,
            0.0,
            0.7,
            2.0,
            1e14 + 0.5,
            -1e16,
            1e300,
            f64::INFINITY,
        ] {
            assert_eq!(super::floor_fast(x), x.floor(), "{x}");
            assert_eq!(super::ceil_fast(x), x.ceil(), "{x}");
        }
        assert!(super::floor_fast(f64::NAN).is_nan());
        // Integer forms, over their whole domain [−1, 2³¹).
        for x in [
            -1.0,
            -0.75,
            -0.0,
            0.0,
            0.5,
            2.0,
            2.25,
            799.0,
            799.5,
            1e9,
            2147483646.5,
        ] {
            assert_eq!(super::ceil_small(x) as f64, x.ceil(), "{x}");
            assert_eq!(super::floor_small(x) as f64, x.floor(), "{x}");
        }
    }

    fn close(a: DVec3, b: DVec3) -> bool {
        (a - b).length() < 1e-12
    }

    #[test]
    fn attitude_matches_spec_formulas() {
        let pose = CameraPose::from_attitude(DVec3::ZERO, 30.0, 20.0, 0.0);
        let (sh, ch) = 30f64.to_radians().sin_cos();
        let (sp, cp) = 20f64.to_radians().sin_cos();
        assert!(close(pose.forward, DVec3::new(sh * cp, sp, ch * cp)));
        assert!(close(pose.right, DVec3::new(ch, 0.0, -sh)));
        assert!(close(pose.up, DVec3::new(-sh * sp, cp, -ch * sp)));
        // up = forward × right in this left-handed convention.
        assert!(close(pose.up, pose.forward.cross(pose.right)));
    }

    #[test]
    fn roll_right_wing_down() {
        let pose = CameraPose::from_attitude(DVec3::ZERO, 0.0, 0.0, 90.0);
        // Rolled 90° right wing down: the camera's right points to the ground.
        assert!(close(pose.right, DVec3::new(0.0, -1.0, 0.0)));
        assert!(close(pose.up, DVec3::new(1.0, 0.0, 0.0)));
    }

    #[test]
    fn world_to_camera_is_rigid_and_matches_matrix() {
        let pose = CameraPose::from_attitude(DVec3::new(3.0, -2.0, 5.0), 47.0, -13.0, 121.0);
        let m = pose.world_to_camera_matrix();
        let p = DVec3::new(10.0, 20.0, -7.0);
        let q = pose.world_to_camera(p);
        assert!(close(m.transform_point3(p), q));
        assert!(((p - pose.eye).length() - q.length()).abs() < 1e-9);
        assert!(close(
            pose.world_to_camera(pose.eye + pose.forward),
            DVec3::Z
        ));
    }

    #[test]
    fn ray_directions_match_spec() {
        for kind in [ProjectionKind::Pinhole, ProjectionKind::Angular] {
            let p = Projection::new(kind, 37, 23, 60.0, None);
            for i in [0, 5, 18, 36] {
                for j in [0, 11, 22] {
                    let spec = p.spec_direction(i, j).normalize();
                    assert!(close(p.ray_direction(i, j), spec), "{kind:?} {i} {j}");
                    // The ray lies in its column's slice.
                    assert!(p.column(i).signed_distance(spec).abs() < 1e-12);
                    let slope = spec.y / p.column(i).forward_coordinate(spec);
                    assert!((slope - p.slope(i, j)).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn square_pixels_by_default() {
        let p = Projection::new(ProjectionKind::Pinhole, 800, 600, 60.0, None);
        let d0 = p.spec_direction(400, 300) - p.spec_direction(399, 300);
        let d1 = p.spec_direction(400, 300) - p.spec_direction(400, 299);
        assert!((d0.x.abs() - d1.y.abs()).abs() < 1e-12);
    }

    /// The column range never misses a column whose slice meets the sphere.
    #[test]
    fn sphere_columns_are_conservative() {
        let mut rnd = uniform(99);
        for (kind, fov) in [
            (ProjectionKind::Pinhole, 70.0),
            (ProjectionKind::Angular, 100.0),
        ] {
            let p = Projection::new(kind, 64, 8, fov, None);
            for _ in 0..5000 {
                let c = DVec3::new((rnd() - 0.5) * 60.0, 0.0, (rnd() - 0.2) * 60.0);
                let r = rnd() * 10.0;
                let range = p.columns_for_sphere(c, r);
                for i in 0..64 {
                    if p.column(i).signed_distance(c).abs() < r {
                        let (lo, hi) = range.expect("meets a slice but empty range");
                        assert!(lo <= i && i <= hi, "{kind:?} c={c} r={r} i={i}");
                    }
                }
            }
        }
    }

    /// The bounding rectangle holds every pixel whose ray meets the sphere.
    #[test]
    fn sphere_rectangle_is_conservative() {
        let mut rnd = uniform(7);
        for kind in [ProjectionKind::Pinhole, ProjectionKind::Angular] {
            let p = Projection::new(kind, 24, 20, 80.0, None);
            for _ in 0..3000 {
                let c = DVec3::new(
                    (rnd() - 0.5) * 50.0,
                    (rnd() - 0.5) * 50.0,
                    (rnd() - 0.2) * 50.0,
                );
                let r = rnd() * 12.0;
                let rows = p.rows_for_sphere(c, r);
                let cols = p.columns_for_sphere(c, r);
                let rect = p.screen_rect(c, r, false);
                // The round instructions give the same rectangle.
                assert_eq!(p.screen_rect(c, r, true), rect, "{kind:?} c={c} r={r}");
                for i in 0..24 {
                    for j in 0..20 {
                        let d = p.ray_direction(i, j);
                        let t = c.dot(d);
                        if (c - d * t).length() < r && (t > 0.0 || c.length() < r) {
                            let (j0, j1) = rows.expect("rows");
                            let (i0, i1) = cols.expect("cols");
                            assert!(
                                j0 <= j && j <= j1 && i0 <= i && i <= i1,
                                "{kind:?} c={c} r={r} ({i},{j})"
                            );
                            let ((i0, i1), (j0, j1)) = rect.expect("rect");
                            assert!(
                                j0 <= j && j <= j1 && i0 <= i && i <= i1,
                                "rect {kind:?} c={c} r={r} ({i},{j})"
                            );
                        }
                    }
                }
            }
        }
    }

    /// A band's edge slices are at most a quarter turn apart: a pinhole
    /// image is one band at most, an angular one wider than that is cut.
    #[test]
    fn bands_span_at_most_a_quarter_turn() {
        let pinhole = Projection::new(ProjectionKind::Pinhole, 800, 600, 170.0, None);
        assert_eq!(pinhole.max_band_columns(), 800);
        let narrow = Projection::new(ProjectionKind::Angular, 28, 4, 60.0, None);
        assert_eq!(narrow.max_band_columns(), 28);
        // 207.2° over 28 columns: 7.4° a column, 12 steps ≤ 90° < 13.
        let wide = Projection::new(ProjectionKind::Angular, 28, 4, 207.2, None);
        assert_eq!(wide.max_band_columns(), 13);
        for (w, fov) in [(1, 360.0), (2, 360.0), (5, 360.0), (4096, 360.0), (3, 91.0)] {
            let p = Projection::new(ProjectionKind::Angular, w, 1, fov, Some(30.0));
            let n = p.max_band_columns();
            assert!((1..=w).contains(&n), "{w} columns of {fov}°: {n}");
            let (first, last) = (p.column(0), p.column(n - 1));
            let apart = last.sin_beta.atan2(last.cos_beta) - first.sin_beta.atan2(first.cos_beta);
            assert!(
                apart <= std::f64::consts::FRAC_PI_2 + 1e-12,
                "{w} columns of {fov}°: {apart}"
            );
        }
    }

    /// A sphere wholly behind a pinhole eye has no rectangle (its subtree is
    /// culled at once); one reaching across the eye's plane still has one.
    #[test]
    fn sphere_behind_pinhole_has_no_rectangle() {
        let p = Projection::new(ProjectionKind::Pinhole, 24, 20, 80.0, None);
        assert_eq!(
            p.screen_rect(DVec3::new(0.0, 0.0, -30.0), 10.0, false),
            None
        );
        assert_eq!(
            p.screen_rect(DVec3::new(5.0, 1.0, -10.0), 10.0, false),
            None
        );
        assert!(p
            .screen_rect(DVec3::new(0.0, 0.0, -9.0), 10.0, false)
            .is_some());
        // An all-round angular camera does see behind the eye.
        let a = Projection::new(ProjectionKind::Angular, 48, 20, 360.0, None);
        assert!(a
            .screen_rect(DVec3::new(0.0, 0.0, -30.0), 10.0, false)
            .is_some());
    }

    /// The row range never misses a row whose ray meets the circle.
    #[test]
    fn circle_rows_are_conservative() {
        let mut rnd = uniform(12345);
        for kind in [ProjectionKind::Pinhole, ProjectionKind::Angular] {
            let p = Projection::new(kind, 16, 64, 70.0, Some(120.0));
            for _ in 0..3000 {
                let a = (rnd() - 0.3) * 40.0;
                let b = (rnd() - 0.5) * 40.0;
                let rho = rnd() * 15.0;
                let i = (rnd() * 16.0) as u32;
                let range = p.rows_for_circle(i, a, b, rho);
                for j in 0..64 {
                    let [cg, sg] = p.slice_direction(i, j);
                    let proj = a * cg + b * sg;
                    let perp = a * sg - b * cg;
                    let hits = perp.abs() < rho && proj + (rho * rho - perp * perp).sqrt() > 0.0;
                    if hits {
                        let (lo, hi) = range.expect("hit but empty range");
                        assert!(lo <= j && j <= hi, "{kind:?} a={a} b={b} rho={rho} j={j}");
                    }
                }
            }
        }
    }
}
