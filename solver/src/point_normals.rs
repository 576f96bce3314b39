//! Oriented normals of a point cloud (the sparse model's points) for a surface reconstruction such as Poisson's.
//!
//! Each point's normal is the smallest principal axis of its `k` nearest points (itself included): the
//! direction in which the neighbourhood is thinnest, the normal of the plane fitted to it in the least-squares
//! sense (Hoppe et al. 1992). Its sign is free; it is turned towards a point the surface is seen from (for SfM
//! points, the mean of the centres of the cameras whose track holds the point), since a surface faces the
//! cameras that see it. The nearest neighbours come from a k-d tree, exact, in `O(n log n)` per query set.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use rayon::prelude::*;

use crate::vec3::{dot, unit};

/// The eigenvalues of a symmetric 3×3 matrix in ascending order and their unit eigenvectors (`vectors[i]`
/// belongs to `values[i]`), by cyclic Jacobi rotations. `None` where an entry is not finite.
///
/// ```
/// use hlr_solver::point_normals::symmetric_eigen;
/// let (values, vectors) = symmetric_eigen([[2.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
/// assert_eq!(values, [1.0, 2.0, 5.0]);
/// assert_eq!(vectors[0].map(f64::abs), [0.0, 0.0, 1.0]);
/// ```
pub fn symmetric_eigen(m: [[f64; 3]; 3]) -> Option<([f64; 3], [[f64; 3]; 3])> {
    if m.iter().flatten().any(|x| !x.is_finite()) {
        return None;
    }
    let mut a = m;
    // v's columns are the eigenvectors: a = v diag vᵀ at the end.
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..64 {
        let off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        let diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
        if off <= 1e-30 * diag || off == 0.0 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            // The rotation that zeroes a[p][q] (Golub & Van Loan, the symmetric Schur decomposition).
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let values = order.map(|i| a[i][i]);
    let vectors = order.map(|i| [v[0][i], v[1][i], v[2][i]]);
    Some((values, vectors))
}

/// The unit direction in which `points` spread least (the eigenvector of their covariance's smallest
/// eigenvalue), or `None` for fewer than three points or non-finite coordinates.
pub fn smallest_principal_axis(points: &[[f64; 3]]) -> Option<[f64; 3]> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut mean = [0.0; 3];
    for p in points {
        for c in 0..3 {
            mean[c] += p[c] / n;
        }
    }
    let mut cov = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]];
        for r in 0..3 {
            for c in 0..3 {
                cov[r][c] += d[r] * d[c];
            }
        }
    }
    let (_, vectors) = symmetric_eigen(cov)?;
    let axis = unit(vectors[0]);
    axis.iter().all(|x| x.is_finite()).then_some(axis)
}

/// An exact k-nearest-neighbour index over 3-D points: a k-d tree stored as a permutation of the points,
/// each subtree a contiguous range split at its median along its widest axis.
#[derive(Debug, Clone)]
pub struct KdTree<'a> {
    points: &'a [[f64; 3]],
    /// Point indices; the range `[lo, hi)` of a node holds its subtree, its median at `(lo + hi) / 2`.
    order: Vec<usize>,
    /// The split axis of the node whose median sits at each position of `order`.
    axis: Vec<u8>,
}

/// A candidate neighbour: squared distance, then index, so that ties are broken the same way every time.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate(f64, usize);

impl Eq for Candidate {}

impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Candidate {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

impl<'a> KdTree<'a> {
    /// Builds the tree over `points` (coordinates must be finite for the answers to mean anything).
    pub fn new(points: &'a [[f64; 3]]) -> KdTree<'a> {
        let mut order: Vec<usize> = (0..points.len()).collect();
        let mut axis = vec![0u8; points.len()];
        build(points, &mut order, &mut axis, 0);
        KdTree {
            points,
            order,
            axis,
        }
    }

    /// The indices of the `k` points nearest to `q` (all points where there are fewer), nearest first; equal
    /// distances in index order.
    pub fn nearest(&self, q: [f64; 3], k: usize) -> Vec<usize> {
        if k == 0 || self.points.is_empty() {
            return Vec::new();
        }
        let mut heap = BinaryHeap::with_capacity(k + 1);
        self.search(q, k, 0, self.order.len(), &mut heap);
        let mut found = heap.into_vec();
        found.sort();
        found.into_iter().map(|c| c.1).collect()
    }

    fn search(
        &self,
        q: [f64; 3],
        k: usize,
        lo: usize,
        hi: usize,
        heap: &mut BinaryHeap<Candidate>,
    ) {
        if lo >= hi {
            return;
        }
        let mid = (lo + hi) / 2;
        let i = self.order[mid];
        let p = self.points[i];
        let d2 = (0..3).map(|c| (p[c] - q[c]) * (p[c] - q[c])).sum::<f64>();
        let cand = Candidate(d2, i);
        if heap.len() < k {
            heap.push(cand);
        } else if heap.peek().is_some_and(|worst| cand < *worst) {
            heap.pop();
            heap.push(cand);
        }
        let a = self.axis[mid] as usize;
        let diff = q[a] - p[a];
        let (near, far) = if diff < 0.0 {
            ((lo, mid), (mid + 1, hi))
        } else {
            ((mid + 1, hi), (lo, mid))
        };
        self.search(q, k, near.0, near.1, heap);
        // The far side can hold a point at least |diff| away; equal distances may still win on the index.
        let worst = heap.peek().map_or(f64::INFINITY, |w| w.0);
        if heap.len() < k || diff * diff <= worst {
            self.search(q, k, far.0, far.1, heap);
        }
    }
}

fn build(points: &[[f64; 3]], order: &mut [usize], axis: &mut [u8], depth: usize) {
    if order.len() <= 1 {
        return;
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for &i in order.iter() {
        for c in 0..3 {
            lo[c] = lo[c].min(points[i][c]);
            hi[c] = hi[c].max(points[i][c]);
        }
    }
    let a = (0..3)
        .max_by(|&x, &y| (hi[x] - lo[x]).total_cmp(&(hi[y] - lo[y])))
        .unwrap_or(depth % 3);
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&i, &j| points[i][a].total_cmp(&points[j][a]));
    axis[mid] = a as u8;
    let (left, right) = order.split_at_mut(mid);
    let (left_axis, right_axis) = axis.split_at_mut(mid);
    build(points, left, left_axis, depth + 1);
    build(points, &mut right[1..], &mut right_axis[1..], depth + 1);
}

/// One unit normal per point: the smallest principal axis of its `k` nearest points (itself included; all
/// points where there are fewer than `k`), turned so that it points towards `towards[i]` (the side the
/// point is seen from). Where the neighbourhood gives no axis (fewer than three points in all) or the axis
/// is perpendicular to the viewing direction, the normal is the unit direction to `towards[i]` itself.
///
/// # Panics
/// If `towards` and `points` differ in length.
pub fn oriented_normals(points: &[[f64; 3]], towards: &[[f64; 3]], k: usize) -> Vec<[f64; 3]> {
    assert_eq!(points.len(), towards.len(), "one viewing point per point");
    let tree = KdTree::new(points);
    points
        .par_iter()
        .zip(towards.par_iter())
        .map(|(&p, &t)| {
            let view = [t[0] - p[0], t[1] - p[1], t[2] - p[2]];
            let neighbourhood: Vec<[f64; 3]> = tree
                .nearest(p, k.max(3))
                .into_iter()
                .map(|i| points[i])
                .collect();
            match smallest_principal_axis(&neighbourhood) {
                Some(n) if dot(n, view) != 0.0 => {
                    if dot(n, view) < 0.0 {
                        n.map(|x| -x)
                    } else {
                        n
                    }
                }
                _ => unit(view),
            }
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::vec3::cross;
    use proptest::prelude::*;

    fn brute_force(points: &[[f64; 3]], q: [f64; 3], k: usize) -> Vec<usize> {
        let mut c: Vec<Candidate> = points
            .iter()
            .enumerate()
            .map(|(i, p)| Candidate((0..3).map(|a| (p[a] - q[a]).powi(2)).sum(), i))
            .collect();
        c.sort();
        c.into_iter().take(k).map(|c| c.1).collect()
    }

    fn coords() -> impl Strategy<Value = [f64; 3]> {
        // Coarse values so that equal distances (ties) occur and are tested.
        [-4i32..4, -4i32..4, -4i32..4].prop_map(|v| v.map(|x| f64::from(x) * 0.5))
    }

    proptest! {
        #[test]
        fn kd_tree_finds_what_brute_force_finds(
            points in prop::collection::vec(coords(), 0..120),
            q in coords(),
            k in 0usize..25,
        ) {
            let tree = KdTree::new(&points);
            prop_assert_eq!(tree.nearest(q, k), brute_force(&points, q, k));
        }

        #[test]
        fn normals_of_a_noisy_plane_are_its_normal_facing_the_viewer(
            normal in [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0]
                .prop_filter("a direction", |n| dot(*n, *n) > 0.05),
            seed in 0u64..1000,
        ) {
            // 200 points on the plane through the origin with this normal, with noise 1 % of their spread.
            let n = unit(normal);
            let helper = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
            let u = unit(cross(n, helper));
            let v = cross(n, u);
            let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut rnd = || {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            };
            let points: Vec<[f64; 3]> = (0..200)
                .map(|_| {
                    let (a, b, e) = (rnd(), rnd(), 0.01 * rnd());
                    [0, 1, 2].map(|c| a * u[c] + b * v[c] + e * n[c])
                })
                .collect();
            // Seen from the negative side of the plane: every normal must point there.
            let viewer = n.map(|x| -5.0 * x);
            let towards = vec![viewer; points.len()];
            for m in oriented_normals(&points, &towards, 20) {
                prop_assert!((dot(m, m) - 1.0).abs() < 1e-9);
                prop_assert!(dot(m, n) < -0.95, "normal {:?} against {:?}", m, n);
            }
        }

        #[test]
        fn eigen_decomposition_rebuilds_the_matrix(
            e in [-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0],
        ) {
            let m = [[e[0], e[3], e[4]], [e[3], e[1], e[5]], [e[4], e[5], e[2]]];
            let (values, vectors) = symmetric_eigen(m).unwrap();
            prop_assert!(values[0] <= values[1] && values[1] <= values[2]);
            for r in 0..3 {
                for c in 0..3 {
                    let rebuilt: f64 = (0..3).map(|i| values[i] * vectors[i][r] * vectors[i][c]).sum();
                    prop_assert!((rebuilt - m[r][c]).abs() < 1e-9, "{} vs {}", rebuilt, m[r][c]);
                }
                for s in 0..3 {
                    let expected = if r == s { 1.0 } else { 0.0 };
                    prop_assert!((dot(vectors[r], vectors[s]) - expected).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn too_few_points_fall_back_to_the_viewing_direction() {
        let points = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let towards = [[0.0, 0.0, 2.0], [1.0, 3.0, 0.0]];
        assert_eq!(smallest_principal_axis(&points), None);
        let n = oriented_normals(&points, &towards, 20);
        assert_eq!(n, vec![[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]);
    }

    #[test]
    fn a_line_of_points_has_an_axis_across_it() {
        let line: Vec<[f64; 3]> = (0..10).map(|i| [f64::from(i), 0.0, 0.0]).collect();
        let axis = smallest_principal_axis(&line).unwrap();
        assert!(axis[0].abs() < 1e-9);
        assert_eq!(
            symmetric_eigen([[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]]),
            None
        );
    }
}
