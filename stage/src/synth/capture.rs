//! The camera rig of the synthetic studio, after the paper's (Section 5.1.1): cameras on an arc in front of
//! a fixed head, all aimed at the head centre, portrait frames.
//!
//! Poses are COLMAP's: world-to-camera, `x_cam = R x_world + t`, camera x right, y down, z forward
//! (the viewing direction), quaternion `(qw, qx, qy, qz)` of R with qw ≥ 0; centre `−Rᵀt`. The world
//! frame is the head frame (see `head`): y up, z out of the face, so yaw 0 looks at the face head-on.

use colmap_io::pose::quaternion_from_matrix;
use colmap_io::{Camera, CameraModel};

use super::vec3::{cross, dot, normalize_or, scale, sub};

/// Lens of the synthetic camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lens {
    /// COLMAP PINHOLE: fx, fy, cx, cy (fx = fy).
    Pinhole,
    /// COLMAP SIMPLE_RADIAL: f, cx, cy, k (radial distortion `1 + k r²` on normalised coordinates).
    SimpleRadial {
        /// Radial coefficient, small (e.g. −0.05).
        k: f64,
    },
}

/// Layout of the rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigParams {
    /// Number of views.
    pub views: usize,
    /// Total yaw span of the arc (degrees), centred on the face: views from −arc/2 to +arc/2.
    pub arc_deg: f64,
    /// Pitch of the cameras, alternating +pitch, −pitch along the arc (degrees; positive looks down
    /// from above).
    pub pitch_deg: f64,
    /// Distance from the head centre to every camera centre (metres).
    pub distance: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Share of the image height the head's full height (`head_height`) spans at `distance`.
    pub fill: f64,
    /// Height of the head the framing is computed for (metres).
    pub head_height: f64,
    /// The lens model.
    pub lens: Lens,
}

impl Default for RigParams {
    fn default() -> Self {
        Self {
            views: 12,
            arc_deg: 120.0,
            pitch_deg: 4.0,
            distance: 0.8,
            width: 600,
            height: 800,
            fill: 0.8,
            head_height: 0.23,
            lens: Lens::Pinhole,
        }
    }
}

/// One camera pose of the rig.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureView {
    /// Index along the arc (0 = most negative yaw, the viewer's left).
    pub index: usize,
    /// Suggested image name stem, `cam00`, `cam01`, ...
    pub name: String,
    /// Yaw of the camera centre about +y (degrees, 0 = in front, positive towards +x).
    pub yaw_deg: f64,
    /// Pitch (degrees, positive = above the head centre looking down).
    pub pitch_deg: f64,
    /// World-to-camera rotation matrix R (rows: camera x, y, z axes in world coordinates).
    pub rotation: [[f64; 3]; 3],
    /// The same rotation as a unit quaternion (qw, qx, qy, qz), qw ≥ 0.
    pub quaternion: [f64; 4],
    /// World-to-camera translation t.
    pub translation: [f64; 3],
    /// Camera centre in world coordinates (−Rᵀt).
    pub center: [f64; 3],
}

/// The rig: one shared camera and the views.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Intrinsics shared by all views (camera id 1).
    pub camera: Camera,
    /// The poses along the arc.
    pub views: Vec<CaptureView>,
}

/// World-to-camera pose looking from `center` at `target`, world up +y: camera z towards the target,
/// x = z × up (image right), y = z × x (image down).
pub fn look_at(center: [f64; 3], target: [f64; 3]) -> ([[f64; 3]; 3], [f64; 3]) {
    let z = normalize_or(sub(target, center), [0.0, 0.0, -1.0]);
    let x = normalize_or(cross(z, [0.0, 1.0, 0.0]), [1.0, 0.0, 0.0]);
    let y = cross(z, x);
    let r = [x, y, z];
    let t = [-dot(x, center), -dot(y, center), -dot(z, center)];
    (r, t)
}

/// Focal length (pixels) that makes `head_height` at `distance` span `fill` of the image height.
pub fn focal_for_framing(p: &RigParams) -> f64 {
    p.fill * f64::from(p.height) * p.distance / p.head_height
}

/// The rig for `p`, looking at `target` (the head centre, normally the origin). Deterministic.
pub fn rig_from_params(p: &RigParams, target: [f64; 3]) -> Rig {
    let f = focal_for_framing(p);
    let (cx, cy) = (f64::from(p.width) / 2.0, f64::from(p.height) / 2.0);
    let (model, params) = match p.lens {
        Lens::Pinhole => (CameraModel::Pinhole, vec![f, f, cx, cy]),
        Lens::SimpleRadial { k } => (CameraModel::SimpleRadial, vec![f, cx, cy, k]),
    };
    let camera = Camera {
        camera_id: 1,
        model,
        width: u64::from(p.width),
        height: u64::from(p.height),
        params,
    };
    let views = (0..p.views)
        .map(|i| {
            let yaw = if p.views > 1 {
                -p.arc_deg / 2.0 + p.arc_deg * i as f64 / (p.views - 1) as f64
            } else {
                0.0
            };
            let pitch = if i % 2 == 0 {
                p.pitch_deg
            } else {
                -p.pitch_deg
            };
            let (y, e) = (yaw.to_radians(), pitch.to_radians());
            let offset = [y.sin() * e.cos(), e.sin(), y.cos() * e.cos()];
            let center = [
                target[0] + p.distance * offset[0],
                target[1] + p.distance * offset[1],
                target[2] + p.distance * offset[2],
            ];
            let (rotation, translation) = look_at(center, target);
            CaptureView {
                index: i,
                name: format!("cam{i:02}"),
                yaw_deg: yaw,
                pitch_deg: pitch,
                quaternion: quaternion_from_matrix(&rotation),
                rotation,
                translation,
                center,
            }
        })
        .collect();
    Rig { camera, views }
}

/// Pinhole projection of a world point through a view (distortion ignored; for framing checks).
#[allow(dead_code)] // used by the tests, kept as part of the generator's vocabulary
pub fn project_pinhole(view: &CaptureView, f: f64, c: [f64; 2], x: [f64; 3]) -> Option<[f64; 2]> {
    let r = &view.rotation;
    let p = [
        dot(r[0], x) + view.translation[0],
        dot(r[1], x) + view.translation[1],
        dot(r[2], x) + view.translation[2],
    ];
    if p[2] <= 0.0 {
        return None;
    }
    let q = scale(p, 1.0 / p[2]);
    Some([f * q[0] + c[0], f * q[1] + c[1]])
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn matrix_from_quaternion(q: [f64; 4]) -> [[f64; 3]; 3] {
        colmap_io::Rigid3 {
            rotation: q,
            translation: [0.0; 3],
        }
        .rotation_matrix()
    }

    #[test]
    fn every_view_centres_the_head_and_the_arc_spans_its_angle() {
        let p = RigParams::default();
        let rig = rig_from_params(&p, [0.0, 0.0, 0.0]);
        assert_eq!(rig.views.len(), 12);
        let f = rig.camera.params[0];
        for v in &rig.views {
            let px = project_pinhole(v, f, [300.0, 400.0], [0.0; 3]).unwrap();
            assert!(
                (px[0] - 300.0).abs() < 1e-6 && (px[1] - 400.0).abs() < 1e-6,
                "{px:?}"
            );
            // Centre = −Rᵀt, at the rig distance.
            let r = &v.rotation;
            let c = [0, 1, 2].map(|k| {
                -(r[0][k] * v.translation[0]
                    + r[1][k] * v.translation[1]
                    + r[2][k] * v.translation[2])
            });
            for k in 0..3 {
                assert!((c[k] - v.center[k]).abs() < 1e-12);
            }
            assert!((dot(c, c).sqrt() - p.distance).abs() < 1e-12);
            // The quaternion is the matrix.
            let m = matrix_from_quaternion(v.quaternion);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((m[i][j] - r[i][j]).abs() < 1e-12);
                }
            }
            assert!(v.quaternion[0] >= 0.0);
            // Image up (−y_cam) points to world up, roughly.
            assert!(-r[1][1] > 0.95);
        }
        let yaws: Vec<f64> = rig
            .views
            .iter()
            .map(|v| v.center[0].atan2(v.center[2]).to_degrees())
            .collect();
        let span = yaws.iter().cloned().fold(f64::MIN, f64::max)
            - yaws.iter().cloned().fold(f64::MAX, f64::min);
        assert!((span - 120.0).abs() < 1e-9, "{span}");
        // Pitch alternates.
        assert!(rig.views[0].center[1] > 0.0 && rig.views[1].center[1] < 0.0);
        assert_eq!(rig, rig_from_params(&p, [0.0; 3]));
    }

    #[test]
    fn frontal_view_is_colmap_oriented() {
        let p = RigParams {
            views: 1,
            pitch_deg: 0.0,
            ..RigParams::default()
        };
        let rig = rig_from_params(&p, [0.0; 3]);
        let v = &rig.views[0];
        let f = rig.camera.params[0];
        let c = [300.0, 400.0];
        // World +x (viewer's right) projects right of centre, world +y (up) above it.
        let right = project_pinhole(v, f, c, [0.05, 0.0, 0.0]).unwrap();
        let up = project_pinhole(v, f, c, [0.0, 0.05, 0.0]).unwrap();
        assert!(right[0] > 300.0 && (right[1] - 400.0).abs() < 1e-9);
        assert!(up[1] < 400.0);
        // The head (0.16 × 0.23 m) fills most of the frame.
        let top = project_pinhole(v, f, c, [0.0, 0.115, 0.0]).unwrap();
        let side = project_pinhole(v, f, c, [0.08, 0.0, 0.0]).unwrap();
        assert!((400.0 - top[1]) * 2.0 > 0.7 * 800.0);
        assert!((side[0] - 300.0) * 2.0 > 0.6 * 600.0);
        assert!(v.translation[2] > 0.0);
    }

    #[test]
    fn simple_radial_intrinsics() {
        let p = RigParams {
            lens: Lens::SimpleRadial { k: -0.04 },
            ..RigParams::default()
        };
        let rig = rig_from_params(&p, [0.0; 3]);
        assert_eq!(rig.camera.model, CameraModel::SimpleRadial);
        assert_eq!(rig.camera.params.len(), rig.camera.model.num_params());
        assert_eq!(rig.camera.params[3], -0.04);
        assert_eq!(rig.camera.params[1], 300.0);
    }

    #[test]
    fn quaternion_of_half_turns() {
        let r = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        let q = quaternion_from_matrix(&r);
        assert!((q[0]).abs() < 1e-12 && (q[2].abs() - 1.0).abs() < 1e-12);
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(quaternion_from_matrix(&id), [1.0, 0.0, 0.0, 0.0]);
    }
}
