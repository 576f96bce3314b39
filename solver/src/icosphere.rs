//! The unit icosphere: the closed, evenly tessellated mesh the tests and the benchmarks render (a sphere
//! is the simplest surface on which every normal direction, silhouette and mirror direction occurs).

use std::collections::HashMap;

use crate::vec3::{cross, dot, unit};

/// A unit icosphere: the icosahedron with every triangle split in four `levels` times, faces CCW outward:
/// `10 · 4^levels + 2` vertices, `20 · 4^levels` triangles (level 4: 2,562 vertices; 8: 1,310,720 triangles).
///
/// ```
/// let (v, f) = hlr_solver::icosphere::icosphere(2);
/// assert_eq!((v.len(), f.len()), (162, 320));
/// ```
pub fn icosphere(levels: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let g = (1.0 + 5.0_f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = [
        [-1.0, g, 0.0],
        [1.0, g, 0.0],
        [-1.0, -g, 0.0],
        [1.0, -g, 0.0],
        [0.0, -1.0, g],
        [0.0, 1.0, g],
        [0.0, -1.0, -g],
        [0.0, 1.0, -g],
        [g, 0.0, -1.0],
        [g, 0.0, 1.0],
        [-g, 0.0, -1.0],
        [-g, 0.0, 1.0],
    ]
    .map(unit)
    .to_vec();
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::with_capacity(faces.len() * 3 / 2);
        let mut next = Vec::with_capacity(faces.len() * 4);
        for f in &faces {
            let mut m = [0u32; 3];
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                m[k] = *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let (pa, pb) = (v[a as usize], v[b as usize]);
                    v.push(unit([0, 1, 2].map(|i| pa[i] + pb[i])));
                    (v.len() - 1) as u32
                });
            }
            next.push([f[0], m[0], m[2]]);
            next.push([f[1], m[1], m[0]]);
            next.push([f[2], m[2], m[1]]);
            next.push([m[0], m[1], m[2]]);
        }
        faces = next;
    }
    for f in faces.iter_mut() {
        let p = f.map(|i| v[i as usize]);
        let n = cross(
            [0, 1, 2].map(|k| p[1][k] - p[0][k]),
            [0, 1, 2].map(|k| p[2][k] - p[0][k]),
        );
        if dot(n, p[0]) < 0.0 {
            f.swap(1, 2);
        }
    }
    (v.iter().map(|p| p.map(|a| a as f32)).collect(), faces)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_unit_vertices_and_outward_faces() {
        for levels in 0..4 {
            let (v, f) = icosphere(levels);
            let n = 4usize.pow(levels);
            assert_eq!((v.len(), f.len()), (10 * n + 2, 20 * n));
            for p in &v {
                let r = p
                    .iter()
                    .map(|&a| f64::from(a) * f64::from(a))
                    .sum::<f64>()
                    .sqrt();
                assert!((r - 1.0).abs() < 1e-6);
            }
            for t in &f {
                let p = t.map(|i| v[i as usize].map(f64::from));
                let e = cross(
                    [0, 1, 2].map(|k| p[1][k] - p[0][k]),
                    [0, 1, 2].map(|k| p[2][k] - p[0][k]),
                );
                assert!(dot(e, p[0]) > 0.0);
            }
        }
    }
}
