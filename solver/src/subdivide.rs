//! Midpoint subdivision of a triangle mesh, so that the diffuse can be resolved at image resolution where the
//! mesh is coarser than the pixels (DESIGN.md, "Where the paper's method breaks": a per-vertex albedo cannot
//! carry texture finer than the mesh).
//!
//! One level splits every triangle into four through its edge midpoints. The surface does not move (the new
//! vertices lie on the old flat triangles), so every view's raster sees the same surface and only the
//! vertex ids and barycentric weights change; the old vertices keep their ids (`0..n`) and the new ones follow,
//! so a per-vertex result on the fine mesh restricts to the coarse mesh by truncation. An edge shared by two
//! triangles gets one midpoint, so a watertight mesh stays watertight.

use rayon::prelude::*;

use crate::raster::{Raster, NO_HIT};

/// A mesh with optional per-vertex normals and colours (the solver's view of `colmap_io::Mesh`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SubdividedMesh {
    /// Vertex positions: the input's first, then one per edge.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles, four per input triangle, with the input's orientation.
    pub faces: Vec<[u32; 3]>,
    /// Unit normals (the normalised mean of the edge ends' for new vertices), when the input had them.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Colours (the mean of the edge ends'), when the input had them.
    pub colors: Option<Vec<[f32; 3]>>,
}

fn mid(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|k| 0.5 * (a[k] + b[k]))
}

fn unit_or(n: [f32; 3], fallback: [f32; 3]) -> [f32; 3] {
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if len > 0.0 && len.is_finite() {
        n.map(|c| c / len)
    } else {
        fallback
    }
}

/// One level of midpoint subdivision. Faces must name existing vertices (the caller checks); the result
/// has `n + edges` vertices and `4 × faces` triangles. Fails when the vertex count would overflow `u32`.
pub fn subdivided_once(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    normals: Option<&[[f32; 3]]>,
    colors: Option<&[[f32; 3]]>,
) -> Result<SubdividedMesh, String> {
    let mut out_v = vertices.to_vec();
    let mut out_n = normals.map(|n| n.to_vec());
    let mut out_c = colors.map(|c| c.to_vec());
    let mut edges = EdgeTable::of(vertices.len(), faces);
    let mut out_f = Vec::with_capacity(4 * faces.len());
    for f in faces {
        let mut m = [0u32; 3];
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            m[e] = match edges.find(a, b) {
                Some(id) => id,
                None => {
                    let id = u32::try_from(out_v.len())
                        .map_err(|_| "subdivision exceeds 2^32 vertices".to_string())?;
                    let (pa, pb) = (vertices[a as usize], vertices[b as usize]);
                    out_v.push(mid(pa, pb));
                    if let (Some(o), Some(n)) = (out_n.as_mut(), normals) {
                        let na = n[a as usize];
                        o.push(unit_or(
                            mid(na, n[b as usize]),
                            unit_or(na, [0.0, 0.0, 1.0]),
                        ));
                    }
                    if let (Some(o), Some(c)) = (out_c.as_mut(), colors) {
                        o.push(mid(c[a as usize], c[b as usize]));
                    }
                    edges.insert(a, b, id);
                    id
                }
            };
        }
        // m[0] on edge (f0, f1), m[1] on (f1, f2), m[2] on (f2, f0); all four keep the input's orientation.
        out_f.push([f[0], m[0], m[2]]);
        out_f.push([m[0], f[1], m[1]]);
        out_f.push([m[2], m[1], f[2]]);
        out_f.push([m[0], m[1], m[2]]);
    }
    Ok(SubdividedMesh {
        vertices: out_v,
        faces: out_f,
        normals: out_n,
        colors: out_c,
    })
}

/// The midpoints made so far, by edge: each edge is filed under its smaller end, in a slot range sized by
/// that vertex's count of face edges, so a lookup scans the few edges of one vertex instead of hashing.
///
/// Why not a hash map: the subdivision runs on one thread (a new vertex's id is the order in which the faces
/// first meet its edge), and at 12 × 24 Mpixel it makes 6 M midpoints in the second level; a `HashMap` of
/// edge keys spent 1.4 s of the run there, most of it hashing and missing the cache (BENCHMARKS.md).
struct EdgeTable {
    /// Where vertex `v`'s slots begin (`v`'s count of face edges whose smaller end it is, summed before it).
    start: Vec<u32>,
    /// How many of vertex `v`'s slots are filled.
    filled: Vec<u32>,
    /// Per slot, the edge's larger end and its midpoint's id.
    slots: Vec<(u32, u32)>,
}

impl EdgeTable {
    /// An empty table with room for every edge of `faces` on `vertex_count` vertices.
    fn of(vertex_count: usize, faces: &[[u32; 3]]) -> EdgeTable {
        let mut start = vec![0u32; vertex_count + 1];
        for f in faces {
            for e in 0..3 {
                start[f[e].min(f[(e + 1) % 3]) as usize + 1] += 1;
            }
        }
        for v in 0..vertex_count {
            start[v + 1] += start[v];
        }
        EdgeTable {
            slots: vec![(0, 0); start[vertex_count] as usize],
            filled: vec![0; vertex_count],
            start,
        }
    }

    /// The slots holding edge `(a, b)`'s smaller end's edges so far, and that end's index.
    fn filed(&self, a: u32, b: u32) -> (usize, u32) {
        let lo = a.min(b) as usize;
        (lo, self.start[lo])
    }

    /// The midpoint of edge `(a, b)` (either orientation), if made.
    fn find(&self, a: u32, b: u32) -> Option<u32> {
        let (lo, base) = self.filed(a, b);
        let hi = a.max(b);
        let base = base as usize;
        self.slots[base..base + self.filled[lo] as usize]
            .iter()
            .find(|s| s.0 == hi)
            .map(|s| s.1)
    }

    /// Files midpoint `id` of edge `(a, b)`, not yet filed (each face edge has its slot, so there is room).
    fn insert(&mut self, a: u32, b: u32, id: u32) {
        let (lo, base) = self.filed(a, b);
        self.slots[base as usize + self.filled[lo] as usize] = (a.max(b), id);
        self.filled[lo] += 1;
    }
}

/// `levels` levels of midpoint subdivision (0 returns the input unchanged).
pub fn subdivided(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    normals: Option<&[[f32; 3]]>,
    colors: Option<&[[f32; 3]]>,
    levels: u32,
) -> Result<SubdividedMesh, String> {
    let mut mesh = SubdividedMesh {
        vertices: vertices.to_vec(),
        faces: faces.to_vec(),
        normals: normals.map(|n| n.to_vec()),
        colors: colors.map(|c| c.to_vec()),
    };
    for _ in 0..levels {
        mesh = subdivided_once(
            &mesh.vertices,
            &mesh.faces,
            mesh.normals.as_deref(),
            mesh.colors.as_deref(),
        )?;
    }
    Ok(mesh)
}

/// Which of the four triangles of one level of [`subdivided_once`] holds the point with weights
/// `(1 − w1 − w2, w1, w2)` in the input triangle, and its weights there (vertices 1 and 2, as [`Raster`]
/// stores them). Face `t` becomes faces `4t..4t + 4`: the corners at vertices 0, 1, 2, then the centre.
///
/// Exact, not a resampling: the four triangles tile the input triangle's plane, and the map between
/// barycentric weights is affine, so perspective-correct weights stay perspective-correct.
///
/// ```
/// use hlr_solver::subdivide::fine_triangle_from_coarse;
/// // The centroid lies in the centre triangle, at its centroid.
/// let (t, w) = fine_triangle_from_coarse(5, [1.0 / 3.0, 1.0 / 3.0]);
/// assert_eq!(t, 23);
/// assert!((w[0] - 1.0 / 3.0).abs() < 1e-6 && (w[1] - 1.0 / 3.0).abs() < 1e-6);
/// ```
pub fn fine_triangle_from_coarse(tri: u32, bary: [f32; 2]) -> (u32, [f32; 2]) {
    let [w1, w2] = bary;
    let w0 = 1.0 - w1 - w2;
    let base = 4 * tri;
    if w0 >= 0.5 {
        (base, [2.0 * w1, 2.0 * w2])
    } else if w1 >= 0.5 {
        (base + 1, [2.0 * w1 - 1.0, 2.0 * w2])
    } else if w2 >= 0.5 {
        (base + 2, [2.0 * w1, 2.0 * w2 - 1.0])
    } else {
        (base + 3, [1.0 - 2.0 * w0, 1.0 - 2.0 * w1])
    }
}

/// The raster of the mesh subdivided `levels` times, from the raster of the input mesh: every covered
/// pixel moves to the fine triangle that holds its point ([`fine_triangle_from_coarse`], once per level).
/// Subdivision does not move the surface, so visibility and depth are the input's; this costs a pass over
/// the pixels instead of rasterizing `4^levels` times as many triangles.
pub fn raster_of_subdivided(mut raster: Raster, levels: u32) -> Raster {
    raster
        .tri
        .par_iter_mut()
        .zip(raster.bary.par_iter_mut())
        .for_each(|(t, w)| {
            if *t == NO_HIT {
                return;
            }
            for _ in 0..levels {
                (*t, *w) = fine_triangle_from_coarse(*t, *w);
            }
        });
    raster
}

/// The number of subdivision levels that brings `pixels_per_vertex` covered pixels per vertex closest to one
/// (each level multiplies the vertex count by about four), capped at `max_levels`.
pub fn levels_for_pixels_per_vertex(pixels_per_vertex: f64, max_levels: u32) -> u32 {
    if !(pixels_per_vertex.is_finite() && pixels_per_vertex > 1.0) {
        return 0;
    }
    let exact = pixels_per_vertex.ln() / 4.0f64.ln();
    (exact.round().max(0.0) as u32).min(max_levels)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::test_scene::icosphere;
    use proptest::prelude::*;
    use std::collections::HashMap;

    /// The midpoints' ids by a hash map of edges, in the order the faces first meet them: what the edge
    /// table must give.
    fn midpoint_ids_by_hashing(faces: &[[u32; 3]], vertex_count: usize) -> Vec<[u32; 3]> {
        let mut ids: HashMap<(u32, u32), u32> = HashMap::new();
        faces
            .iter()
            .map(|f| {
                [0, 1, 2].map(|e| {
                    let (a, b) = (f[e], f[(e + 1) % 3]);
                    let next = (vertex_count + ids.len()) as u32;
                    *ids.entry((a.min(b), a.max(b))).or_insert(next)
                })
            })
            .collect()
    }

    /// Every undirected edge of a closed manifold mesh is used by exactly two faces, once in each direction.
    fn is_watertight(faces: &[[u32; 3]]) -> bool {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for f in faces {
            for e in 0..3 {
                *directed.entry((f[e], f[(e + 1) % 3])).or_default() += 1;
            }
        }
        directed
            .iter()
            .all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    #[test]
    fn a_closed_mesh_stays_closed_and_counts_follow_euler() {
        let (v, f) = icosphere(1);
        assert!(is_watertight(&f));
        let edges = 3 * f.len() / 2;
        let s = subdivided_once(&v, &f, None, None).unwrap();
        assert_eq!(s.vertices.len(), v.len() + edges);
        assert_eq!(s.faces.len(), 4 * f.len());
        assert!(is_watertight(&s.faces));
        assert_eq!(&s.vertices[..v.len()], &v[..]);
        let s2 = subdivided(&v, &f, None, None, 2).unwrap();
        // Euler characteristic 2 for a sphere: V − E + F = 2.
        let (nv, nf) = (s2.vertices.len() as i64, s2.faces.len() as i64);
        assert_eq!(nv - 3 * nf / 2 + nf, 2);
        assert!(is_watertight(&s2.faces));
    }

    #[test]
    fn attributes_are_interpolated_and_orientation_kept() {
        let v = vec![[0.0f32, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
        let f = vec![[0u32, 1, 2]];
        let n = vec![[0.0f32, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let c = vec![[0.0f32, 0.2, 0.4], [1.0, 0.2, 0.0], [0.5, 0.5, 0.5]];
        let s = subdivided_once(&v, &f, Some(&n), Some(&c)).unwrap();
        assert_eq!(s.vertices.len(), 6);
        assert_eq!(s.vertices[3], [1.0, 0.0, 0.0]);
        assert_eq!(s.colors.as_ref().unwrap()[3], [0.5, 0.2, 0.2]);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let n3 = s.normals.as_ref().unwrap()[3];
        assert!((n3[0] - h).abs() < 1e-6 && n3[1].abs() < 1e-6 && (n3[2] - h).abs() < 1e-6);
        let normal = |t: [u32; 3]| {
            let p = t.map(|i| s.vertices[i as usize]);
            let e1 = [0, 1, 2].map(|k| p[1][k] - p[0][k]);
            let e2 = [0, 1, 2].map(|k| p[2][k] - p[0][k]);
            e1[0] * e2[1] - e1[1] * e2[0]
        };
        assert!(s.faces.iter().all(|&t| normal(t) > 0.0));
        let area: f32 = s.faces.iter().map(|&t| 0.5 * normal(t)).sum();
        assert!((area - 2.0).abs() < 1e-6);
    }

    #[test]
    fn levels_bring_the_pixels_per_vertex_near_one() {
        assert_eq!(levels_for_pixels_per_vertex(17.0, 4), 2);
        assert_eq!(levels_for_pixels_per_vertex(4.2, 4), 1);
        assert_eq!(levels_for_pixels_per_vertex(0.5, 4), 0);
        assert_eq!(levels_for_pixels_per_vertex(f64::NAN, 4), 0);
        assert_eq!(levels_for_pixels_per_vertex(1e9, 3), 3);
    }

    #[test]
    fn the_derived_raster_is_the_raster_of_the_subdivided_mesh() {
        use crate::raster::{raster_from_mesh, RasterOptions};
        use crate::test_scene::{look_at, pinhole};
        let (v, f) = icosphere(2);
        let camera = pinhole(1, 96, 120.0);
        let pose = look_at([0.3, -0.4, 3.2], [0.0; 3]);
        let raster = |v: &[[f32; 3]], f: &[[u32; 3]]| {
            raster_from_mesh(
                &camera,
                &pose.rotation_matrix(),
                &pose.translation,
                v,
                f,
                &RasterOptions::default(),
            )
            .unwrap()
        };
        let coarse = raster(&v, &f);
        for levels in 1..=2 {
            let fine_mesh = subdivided(&v, &f, None, None, levels).unwrap();
            let direct = raster(&fine_mesh.vertices, &fine_mesh.faces);
            let derived = raster_of_subdivided(coarse.clone(), levels);
            assert_eq!(derived.depth, coarse.depth);
            assert_eq!(derived.coverage(), coarse.coverage());
            let (mut same, mut covered) = (0, 0);
            for p in 0..derived.tri.len() {
                if derived.tri[p] == NO_HIT {
                    continue;
                }
                covered += 1;
                // The derived weights reproduce the pixel's surface point on the fine triangle.
                let point = |mesh: &[[f32; 3]], face: [u32; 3], w: [f32; 2]| {
                    let w = [1.0 - w[0] - w[1], w[0], w[1]];
                    [0, 1, 2].map(|k| {
                        (0..3)
                            .map(|t| w[t] * mesh[face[t] as usize][k])
                            .sum::<f32>()
                    })
                };
                let fine = point(
                    &fine_mesh.vertices,
                    fine_mesh.faces[derived.tri[p] as usize],
                    derived.bary[p],
                );
                let orig = point(&v, f[coarse.tri[p] as usize], coarse.bary[p]);
                for k in 0..3 {
                    assert!(
                        (fine[k] - orig[k]).abs() < 1e-5,
                        "pixel {p}: {fine:?} vs {orig:?}"
                    );
                }
                let w = derived.bary[p];
                assert!(
                    w[0] >= -1e-5 && w[1] >= -1e-5 && w[0] + w[1] <= 1.0 + 1e-5,
                    "{w:?}"
                );
                // The rasterizer run on the fine mesh picks the same triangle but on shared edges, where
                // either of two is right.
                if direct.tri[p] == derived.tri[p] {
                    same += 1;
                }
            }
            assert!(covered > 1000);
            assert!(
                same as f64 > 0.97 * covered as f64,
                "{same} of {covered} at {levels} levels"
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn subdivision_keeps_the_surface_and_closedness(level in 0u32..3, scale in 0.1f32..10.0) {
            let (v, f) = icosphere(level);
            let v: Vec<[f32; 3]> = v.iter().map(|p| p.map(|c| c * scale)).collect();
            let s = subdivided(&v, &f, None, None, 1).unwrap();
            prop_assert!(is_watertight(&s.faces));
            // New vertices lie on segments between old ones: inside the old sphere's radius.
            for p in &s.vertices {
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                prop_assert!(r <= scale * 1.0001);
            }
        }

        #[test]
        fn the_edge_table_numbers_midpoints_as_a_hash_map_would(
            faces in prop::collection::vec(prop::array::uniform3(0u32..12), 0..60),
        ) {
            // Any faces on 12 vertices: shared, repeated and degenerate edges, and both orientations.
            let v: Vec<[f32; 3]> = (0..12).map(|i| [i as f32, (i * i) as f32, 1.0]).collect();
            let s = subdivided_once(&v, &faces, None, None).unwrap();
            let ids = midpoint_ids_by_hashing(&faces, v.len());
            let distinct = ids.iter().flatten().collect::<std::collections::HashSet<_>>().len();
            prop_assert_eq!(s.vertices.len(), v.len() + distinct);
            for (t, m) in ids.iter().enumerate() {
                let f = faces[t];
                prop_assert_eq!(&s.faces[4 * t..4 * t + 4], &[
                    [f[0], m[0], m[2]],
                    [m[0], f[1], m[1]],
                    [m[2], m[1], f[2]],
                    [m[0], m[1], m[2]],
                ]);
                // Each midpoint is that of the edge's ends, in the orientation the faces first met it.
                for e in 0..3 {
                    let (a, b) = (v[f[e] as usize], v[f[(e + 1) % 3] as usize]);
                    prop_assert_eq!(s.vertices[m[e] as usize], mid(a, b));
                }
            }
        }
    }
}
