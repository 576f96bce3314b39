//! Small 3-vector helpers on `[f64; 3]` for the synthetic scene (no linear-algebra crate needed for this);
//! dot and cross are `hlr_solver::vec3`'s.

/// Component-wise sum.
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// Component-wise difference `a − b`.
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `a · s`.
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Component-wise product.
#[allow(dead_code)] // used by the tests, kept as part of the generator's vocabulary
pub fn mul(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

/// Dot and cross product: the solver's.
pub use hlr_solver::vec3::{cross, dot};

/// Euclidean length.
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// `a / |a|`, or `fallback` for a (near) zero vector.
pub fn normalize_or(a: [f64; 3], fallback: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    if n > 1e-300 {
        scale(a, 1.0 / n)
    } else {
        fallback
    }
}

/// `a + t (b − a)`.
pub fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    add(a, scale(sub(b, a), t))
}

/// `[f32; 3]` → `[f64; 3]`.
pub fn from_f32(a: [f32; 3]) -> [f64; 3] {
    [f64::from(a[0]), f64::from(a[1]), f64::from(a[2])]
}

/// `[f64; 3]` → `[f32; 3]` (rounded).
pub fn to_f32(a: [f64; 3]) -> [f32; 3] {
    [a[0] as f32, a[1] as f32, a[2] as f32]
}
