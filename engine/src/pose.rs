//! Planar grasp + aligned depth + pinhole intrinsics → a 3-D gripper pose.
//!
//! Conventions (`docs/reference.md`, "Depth to pose"): the depth image is aligned to the colour
//! image and uses the colour intrinsics; `Z = depth_u16 × depth_scale` (m);
//! `X = (u − ppx)·Z/fx`, `Y = (v − ppy)·Z/fy` in the optical frame (x right,
//! y down, z forward). The depth at the grasp is the median of the non-zero
//! depths in a `window`×`window` square centred on the grasp's centre pixel
//! `(floor(cx), floor(cy))` (clipped to the image; the mean of the two
//! middle values for an even count); no non-zero depth there is
//! [`EngineError::MissingDepth`]. The back-projected point uses the
//! continuous centre `(cx, cy)`.
//!
//! Gripper frame for a top-down grasp: x = jaw axis `(cosθ, sinθ, 0)`,
//! z = approach `(0, 0, 1)` (into the scene), y = z × x; the quaternion
//! `(x, y, z, w)` is that rotation (camera ← gripper). The jaw width in
//! metres is the distance between the two jaw endpoints `centre ± (w/2)·(cosθ, sinθ)`
//! back-projected at the same depth.

use serde::{Deserialize, Serialize};

use crate::error::{EngineError, Result};
use crate::types::Grasp;

/// Pinhole intrinsics of the colour camera (pixels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point column.
    pub ppx: f64,
    /// Principal point row.
    pub ppy: f64,
}

/// A 16-bit depth image and its scale (metres per unit).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major raw depths; 0 = no measurement.
    pub data: Vec<u16>,
    /// Metres per raw unit (RealSense D400 default 0.001).
    pub scale_m: f64,
}

impl DepthMap {
    /// Wraps raw depths; fails when the buffer does not match the size or the scale is not positive.
    pub fn new(width: usize, height: usize, data: Vec<u16>, scale_m: f64) -> Result<Self> {
        if width.checked_mul(height) != Some(data.len()) {
            return Err(EngineError::Input(format!(
                "depth buffer holds {} values, {width}x{height} needs {}",
                data.len(),
                width.saturating_mul(height)
            )));
        }
        if !(scale_m.is_finite() && scale_m > 0.0) {
            return Err(EngineError::Input(format!(
                "depth scale must be positive, got {scale_m}"
            )));
        }
        Ok(DepthMap {
            width,
            height,
            data,
            scale_m,
        })
    }

    /// Median of the non-zero depths (metres) in a `window`-sided square at
    /// `(x, y)`, with the number of valid pixels; see the module docs.
    pub fn robust_depth(&self, x: usize, y: usize, window: usize) -> Result<(f64, usize)> {
        let r = window.max(1) / 2;
        let (x0, y0) = (x.saturating_sub(r), y.saturating_sub(r));
        let (x1, y1) = ((x + r + 1).min(self.width), (y + r + 1).min(self.height));
        let mut v: Vec<u16> = (y0..y1)
            .flat_map(|yy| (x0..x1).map(move |xx| (xx, yy)))
            .map(|(xx, yy)| self.data[yy * self.width + xx])
            .filter(|d| *d != 0)
            .collect();
        if v.is_empty() {
            return Err(EngineError::MissingDepth {
                x,
                y,
                window: 2 * r + 1,
            });
        }
        v.sort_unstable();
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2] as f64
        } else {
            (v[n / 2 - 1] as f64 + v[n / 2] as f64) / 2.0
        };
        Ok((median * self.scale_m, n))
    }
}

/// A pose in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Gripper centre (metres).
    pub position_m: [f64; 3],
    /// Orientation frame ← gripper as a unit quaternion `(x, y, z, w)`.
    pub quaternion_xyzw: [f64; 4],
    /// Approach direction (gripper z).
    pub approach: [f64; 3],
    /// Jaw axis (gripper x).
    pub jaw_axis: [f64; 3],
}

/// The 3-D grasp: camera-frame pose, optional base-frame pose, jaw width.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspPose {
    /// Pose in the camera optical frame.
    pub camera: Pose,
    /// Pose in the robot base frame (when a base ← camera transform was given).
    pub base: Option<Pose>,
    /// Jaw opening in metres.
    pub width_m: f64,
    /// The robust depth used (metres).
    pub depth_m: f64,
    /// Non-zero depth pixels in the window.
    pub depth_samples: usize,
    /// The grasp it came from.
    pub grasp: Grasp,
}

/// Quaternion `(x, y, z, w)` of a rotation matrix (row-major), w ≥ 0.
pub fn quaternion_from_matrix(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
            s / 4.0,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            s / 4.0,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[2][1] - r[1][2]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][1] + r[1][0]) / s,
            s / 4.0,
            (r[1][2] + r[2][1]) / s,
            (r[0][2] - r[2][0]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            s / 4.0,
            (r[1][0] - r[0][1]) / s,
        ]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| sign * v / n)
}

fn mat_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

fn pose_from_axes(position_m: [f64; 3], jaw: [f64; 3], approach: [f64; 3]) -> Pose {
    let y = [
        approach[1] * jaw[2] - approach[2] * jaw[1],
        approach[2] * jaw[0] - approach[0] * jaw[2],
        approach[0] * jaw[1] - approach[1] * jaw[0],
    ];
    let r = [
        [jaw[0], y[0], approach[0]],
        [jaw[1], y[1], approach[1]],
        [jaw[2], y[2], approach[2]],
    ];
    Pose {
        position_m,
        quaternion_xyzw: quaternion_from_matrix(&r),
        approach,
        jaw_axis: jaw,
    }
}

/// Checks that a 4×4 row-major matrix is a rigid transform (tolerance 1e-3).
pub fn check_rigid(t: &[[f64; 4]; 4]) -> Result<()> {
    let bad = |m: String| Err(EngineError::Input(format!("base_from_camera: {m}")));
    if t.iter().flatten().any(|v| !v.is_finite()) {
        return bad("has a non-finite entry".into());
    }
    if t[3]
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > 1e-9)
    {
        return bad(format!("last row must be [0, 0, 0, 1], got {:?}", t[3]));
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| t[k][i] * t[k][j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-3 {
                return bad("rotation part is not orthonormal".into());
            }
        }
    }
    let det = t[0][0] * (t[1][1] * t[2][2] - t[1][2] * t[2][1])
        - t[0][1] * (t[1][0] * t[2][2] - t[1][2] * t[2][0])
        + t[0][2] * (t[1][0] * t[2][1] - t[1][1] * t[2][0]);
    if det < 0.0 {
        return bad("rotation part is a reflection (determinant < 0)".into());
    }
    Ok(())
}

/// Converts a planar grasp to a 3-D pose; see the module docs.
///
/// Errors: the centre outside the depth image, no valid depth in the
/// window, non-positive focal lengths, or a base ← camera matrix that is
/// not a rigid transform.
pub fn grasp_pose(
    grasp: &Grasp,
    depth: &DepthMap,
    k: &Intrinsics,
    base_from_camera: Option<&[[f64; 4]; 4]>,
    window: usize,
) -> Result<GraspPose> {
    if !(k.fx > 0.0 && k.fy > 0.0 && k.ppx.is_finite() && k.ppy.is_finite()) {
        return Err(EngineError::Input(format!(
            "intrinsics need positive fx, fy; got {k:?}"
        )));
    }
    let fields = [grasp.cx, grasp.cy, grasp.w, grasp.h, grasp.theta_rad];
    if fields.iter().any(|v| !v.is_finite()) || grasp.w < 0.0 {
        return Err(EngineError::Input(format!(
            "grasp needs finite fields and w >= 0: {grasp:?}"
        )));
    }
    let (x, y) = grasp
        .centre_pixel(depth.width, depth.height)
        .ok_or_else(|| {
            EngineError::Input(format!(
                "grasp centre ({}, {}) is outside the {}x{} depth image",
                grasp.cx, grasp.cy, depth.width, depth.height
            ))
        })?;
    let (z, depth_samples) = depth.robust_depth(x, y, window)?;
    let position_m = [
        (grasp.cx - k.ppx) * z / k.fx,
        (grasp.cy - k.ppy) * z / k.fy,
        z,
    ];
    let (s, c) = grasp.theta_rad.sin_cos();
    let (du, dv) = (grasp.w * c, grasp.w * s);
    let width_m = ((du * z / k.fx).powi(2) + (dv * z / k.fy).powi(2)).sqrt();
    let camera = pose_from_axes(position_m, [c, s, 0.0], [0.0, 0.0, 1.0]);
    let base = match base_from_camera {
        None => None,
        Some(t) => {
            check_rigid(t)?;
            let r = [
                [t[0][0], t[0][1], t[0][2]],
                [t[1][0], t[1][1], t[1][2]],
                [t[2][0], t[2][1], t[2][2]],
            ];
            let p = mat_vec(&r, position_m);
            let p = [p[0] + t[0][3], p[1] + t[1][3], p[2] + t[2][3]];
            Some(pose_from_axes(
                p,
                mat_vec(&r, camera.jaw_axis),
                mat_vec(&r, camera.approach),
            ))
        }
    };
    Ok(GraspPose {
        camera,
        base,
        width_m,
        depth_m: z,
        depth_samples,
        grasp: *grasp,
    })
}
