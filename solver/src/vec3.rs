//! The 3-vector arithmetic of the geometry (mesh normals, camera frames, the icosphere), on `[f64; 3]`.

/// `⟨a, b⟩`.
///
/// ```
/// use hlr_solver::vec3::{cross, dot, unit};
/// assert_eq!(dot([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]), 32.0);
/// assert_eq!(cross([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
/// assert_eq!(unit([0.0, 3.0, 4.0]), [0.0, 0.6, 0.8]);
/// ```
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a × b`.
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// `p / ‖p‖` (not finite for the zero vector).
pub fn unit(p: [f64; 3]) -> [f64; 3] {
    let n = dot(p, p).sqrt();
    p.map(|a| a / n)
}
