//! Rigid transforms as COLMAP stores them (`Rigid3d` in `geometry/rigid3.h`): a unit quaternion
//! `(qw, qx, qy, qz)` and a translation, mapping `x_to = R(q) x_from + t`.
//!
//! The struct keeps exactly the numbers that were read, unnormalised, so that writing a model back gives the
//! same bytes; every method that turns the quaternion into a rotation normalises it first, as COLMAP's
//! Eigen quaternions do when they build a matrix from file values.

use serde::Serialize;

/// A rigid transform `x_to = R(rotation) x_from + translation`, named `<to>_from_<from>` where it is stored
/// (e.g. an image's `cam_from_world`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rigid3 {
    /// Quaternion `(qw, qx, qy, qz)`, Hamilton convention, as read (not necessarily of unit norm).
    pub rotation: [f64; 4],
    /// Translation `(tx, ty, tz)`.
    pub translation: [f64; 3],
}

impl Default for Rigid3 {
    fn default() -> Self {
        Self::identity()
    }
}

/// `a · b` for quaternions `(w, x, y, z)` (Hamilton product): the rotation `b` followed by `a`.
fn quaternion_product(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// `q / |q|`; a zero or non-finite quaternion has no direction and comes back as NaNs.
fn normalized(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if n > 0.0 && n.is_finite() {
        q.map(|c| c / n)
    } else {
        [f64::NAN; 4]
    }
}

impl Rigid3 {
    /// The transform that changes nothing.
    pub fn identity() -> Self {
        Rigid3 {
            rotation: [1.0, 0.0, 0.0, 0.0],
            translation: [0.0; 3],
        }
    }

    /// The rotation as a row-major 3×3 matrix, from the normalised quaternion (a zero quaternion, which
    /// describes no rotation, gives NaN entries rather than a silent identity).
    pub fn rotation_matrix(&self) -> [[f64; 3]; 3] {
        let [w, x, y, z] = normalized(self.rotation);
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - w * z),
                2.0 * (x * z + w * y),
            ],
            [
                2.0 * (x * y + w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - w * x),
            ],
            [
                2.0 * (x * z - w * y),
                2.0 * (y * z + w * x),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    /// `R p + t`.
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotation_matrix();
        let t = self.translation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// The inverse transform (`from_to` for a `to_from`): rotation `q̄`, translation `-Rᵀt`. For an image's
    /// `cam_from_world` its translation is the camera centre in world coordinates.
    pub fn inverse(&self) -> Self {
        let [w, x, y, z] = normalized(self.rotation);
        let r = self.rotation_matrix();
        let t = self.translation;
        let translation = [
            -(r[0][0] * t[0] + r[1][0] * t[1] + r[2][0] * t[2]),
            -(r[0][1] * t[0] + r[1][1] * t[1] + r[2][1] * t[2]),
            -(r[0][2] * t[0] + r[1][2] * t[1] + r[2][2] * t[2]),
        ];
        Rigid3 {
            rotation: [w, -x, -y, -z],
            translation,
        }
    }

    /// `self ∘ other`: first `other`, then `self` (so `cam_from_rig.compose(&rig_from_world)` is
    /// `cam_from_world`). The result's quaternion is normalised.
    pub fn compose(&self, other: &Rigid3) -> Self {
        let rotation = normalized(quaternion_product(
            normalized(self.rotation),
            normalized(other.rotation),
        ));
        let rotated = self.transform_point(other.translation);
        Rigid3 {
            rotation,
            translation: rotated,
        }
    }
}

/// Unit quaternion (qw, qx, qy, qz), qw ≥ 0, of a rotation matrix (Shepperd's method: pivot on the
/// largest of the trace and the diagonal, so it stays accurate near 180°).
pub fn quaternion_from_matrix(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > r[0][0].max(r[1][1]).max(r[2][2]) {
        let s = 2.0 * (1.0 + tr).sqrt();
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] >= r[1][1] && r[0][0] >= r[2][2] {
        let s = 2.0 * (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt();
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] >= r[2][2] {
        let s = 2.0 * (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt();
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt();
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    };
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    [
        q[0] * sign / n,
        q[1] * sign / n,
        q[2] * sign / n,
        q[3] * sign / n,
    ]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= tol * (1.0 + y.abs()))
    }

    /// Quaternions away from zero (any scale: the methods must normalise) and moderate translations.
    fn rigid() -> impl Strategy<Value = Rigid3> {
        (
            prop::array::uniform4(-1.0f64..1.0),
            0.2f64..5.0,
            prop::array::uniform3(-100.0f64..100.0),
        )
            .prop_filter("quaternion too close to zero", |(q, _, _)| {
                q.iter().map(|c| c * c).sum::<f64>() > 0.01
            })
            .prop_map(|(q, scale, t)| Rigid3 {
                rotation: q.map(|c| c * scale),
                translation: t,
            })
    }

    fn point() -> impl Strategy<Value = [f64; 3]> {
        prop::array::uniform3(-100.0f64..100.0)
    }

    #[test]
    fn identity_and_quarter_turn() {
        let p = [1.0, 2.0, 3.0];
        assert_eq!(Rigid3::identity().transform_point(p), p);
        // 90° about z: qw = qz = 1/√2 (unnormalised [1, 0, 0, 1] must give the same).
        let rz = Rigid3 {
            rotation: [1.0, 0.0, 0.0, 1.0],
            translation: [0.0, 0.0, 1.0],
        };
        assert!(close(
            rz.transform_point([1.0, 0.0, 0.0]),
            [0.0, 1.0, 1.0],
            1e-12
        ));
        // Camera centre of cam_from_world is -Rᵀt.
        assert!(close(rz.inverse().translation, [0.0, 0.0, -1.0], 1e-12));
    }

    #[test]
    fn zero_quaternion_is_not_silently_identity() {
        let r = Rigid3 {
            rotation: [0.0; 4],
            translation: [0.0; 3],
        }
        .rotation_matrix();
        assert!(r[0][0].is_nan());
    }

    proptest! {
        #[test]
        fn inverse_undoes_the_transform(a in rigid(), p in point()) {
            let back = a.inverse().transform_point(a.transform_point(p));
            prop_assert!(close(back, p, 1e-9), "{back:?} vs {p:?}");
            let composed = a.inverse().compose(&a).transform_point(p);
            prop_assert!(close(composed, p, 1e-9), "{composed:?} vs {p:?}");
            let composed = a.compose(&a.inverse()).transform_point(p);
            prop_assert!(close(composed, p, 1e-9), "{composed:?} vs {p:?}");
        }

        #[test]
        fn compose_applies_right_then_left(a in rigid(), b in rigid(), p in point()) {
            let lhs = a.compose(&b).transform_point(p);
            let rhs = a.transform_point(b.transform_point(p));
            prop_assert!(close(lhs, rhs, 1e-9), "{lhs:?} vs {rhs:?}");
        }

        #[test]
        fn rotation_matrix_is_orthonormal(a in rigid()) {
            let r = a.rotation_matrix();
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    prop_assert!((dot - want).abs() < 1e-12, "row {i}·row {j} = {dot}");
                }
            }
            let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
                - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
                + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
            prop_assert!((det - 1.0).abs() < 1e-12, "det = {det}");
        }
    }
}
