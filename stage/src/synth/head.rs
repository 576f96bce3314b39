//! A procedural head: an ellipsoid displaced by smooth bumps and dents (nose, brows, eye sockets, cheeks,
//! lips, chin, ears), meshed as a geodesic sphere; and a coarser, smoothed, perturbed, dented copy that
//! stands in for a Poisson reconstruction made from highlight-contaminated images.
//!
//! # Head frame
//! Right-handed, metres, origin at the centre of the head ellipsoid (about eye level, mid-depth):
//! +x to the viewer's right (the subject's left), +y up, +z out of the face (the face looks along +z).
//! Semi-axes about 0.08 × 0.115 × 0.10 m (0.16 m wide, 0.23 m tall, 0.20 m deep), seed-jittered by a
//! few per cent; the nose tip reaches z ≈ 0.12. This frame is the synthetic model's world frame.
//!
//! Faces wind counter-clockwise seen from outside, so `(v1 − v0) × (v2 − v0)` points outward.

use std::collections::HashMap;

use super::noise::{fbm, FBM3_RMS};
use super::rng::{derive_seed, SplitMix64};
use super::vec3::{add, cross, dot, from_f32, norm, normalize_or, scale, sub, to_f32};

/// Triangle count the ground-truth head aims for by default (a geodesic sphere of frequency 55: 60 500).
pub const DEFAULT_TRIANGLES: usize = 60_000;

/// A triangle mesh with per-vertex normals (f32 like COLMAP's PLY files).
#[derive(Debug, Clone, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, head frame, metres.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// Unit vertex normals (area-weighted face normals), outward.
    pub normals: Vec<[f32; 3]>,
}

/// An anisotropic Gaussian bump: `amp · exp(−½ Σ ((p − centre)ᵢ / sigmaᵢ)²)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centre, head frame.
    pub centre: [f64; 3],
    /// Standard deviation along x, y, z.
    pub sigma: [f64; 3],
    /// Peak value (metres of displacement for shape blobs, a weight for regions).
    pub amp: f64,
}

impl Blob {
    /// The blob's value at `p`.
    pub fn at(&self, p: [f64; 3]) -> f64 {
        let e: f64 = (0..3)
            .map(|i| ((p[i] - self.centre[i]) / self.sigma[i]).powi(2))
            .sum();
        if e > 60.0 {
            0.0
        } else {
            self.amp * (-0.5 * e).exp()
        }
    }
}

/// Where the facial features sit (head frame), for the texture and the material maps as well as the shape.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceLayout {
    /// Ellipsoid semi-axes.
    pub radii: [f64; 3],
    /// Eye centres (left in the image first: −x, then +x), on the ellipsoid front.
    pub eyes: [[f64; 3]; 2],
    /// Brow centres (same order).
    pub brows: [[f64; 3]; 2],
    /// Nose tip, before displacement.
    pub nose_tip: [f64; 3],
    /// Centre of the mouth.
    pub mouth: [f64; 3],
    /// Chin.
    pub chin: [f64; 3],
    /// Cheek centres.
    pub cheeks: [[f64; 3]; 2],
    /// Centre of the forehead.
    pub forehead: [f64; 3],
}

/// Region weight in the face's (x, y) plane, faded out towards the sides and back (z below 0.03 m).
fn front_region(p: [f64; 3], c: [f64; 3], sx: f64, sy: f64) -> f64 {
    let (dx, dy) = ((p[0] - c[0]) / sx, (p[1] - c[1]) / sy);
    let e = 0.5 * (dx * dx + dy * dy);
    if e > 30.0 {
        return 0.0;
    }
    (-e).exp() * super::noise::smoothstep(0.02, 0.05, p[2])
}

impl FaceLayout {
    /// The ellipsoid's front surface point above (x, y) (the side, z = 0, where (x, y) lies outside).
    pub fn front_point(radii: [f64; 3], x: f64, y: f64) -> [f64; 3] {
        let q = 1.0 - (x / radii[0]).powi(2) - (y / radii[1]).powi(2);
        [x, y, radii[2] * q.max(0.0).sqrt()]
    }

    /// Weight (0..1) of the lips.
    pub fn lips_weight(&self, p: [f64; 3]) -> f64 {
        // Upper and lower lip, a thin line apart.
        let up = front_region(p, add(self.mouth, [0.0, 0.0045, 0.0]), 0.017, 0.0035);
        let lo = front_region(p, add(self.mouth, [0.0, -0.0055, 0.0]), 0.015, 0.0042);
        up.max(lo)
    }

    /// Weight (0..1) of the eyebrows (arched: higher in the middle of each brow).
    pub fn brow_weight(&self, p: [f64; 3]) -> f64 {
        let mut w = 0.0f64;
        for b in &self.brows {
            let dx = (p[0] - b[0]) / 0.02;
            let arch = [b[0], b[1] - 0.004 * dx * dx, b[2]];
            w = w.max(front_region(p, arch, 0.019, 0.0035));
        }
        w
    }

    /// Weight (0..1) of the oily T-zone: forehead and nose.
    pub fn t_zone_weight(&self, p: [f64; 3]) -> f64 {
        let forehead = front_region(p, self.forehead, 0.04, 0.025);
        let ridge = front_region(p, add(self.nose_tip, [0.0, 0.02, 0.0]), 0.011, 0.025);
        let tip = front_region(p, self.nose_tip, 0.014, 0.012);
        forehead.max(ridge).max(tip)
    }

    /// Weight (0..1) of the cheeks.
    pub fn cheek_weight(&self, p: [f64; 3]) -> f64 {
        let l = front_region(p, self.cheeks[0], 0.02, 0.02);
        let r = front_region(p, self.cheeks[1], 0.02, 0.02);
        l.max(r)
    }
}

/// The analytic head: ellipsoid plus displacement blobs, for a seed.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadShape {
    /// The seed it was made from.
    pub seed: u64,
    /// Where the features are.
    pub layout: FaceLayout,
    /// Displacement blobs along the ellipsoid normal (metres).
    pub blobs: Vec<Blob>,
}

impl HeadShape {
    /// A head for `seed`: proportions and feature sizes jittered a little, always face-like.
    pub fn from_seed(seed: u64) -> Self {
        let mut rng = SplitMix64::new(derive_seed(seed, 0x4845_4144));
        let mut j = |spread: f64| 1.0 + spread * (2.0 * rng.next_f64() - 1.0);
        let radii = [0.080 * j(0.04), 0.115 * j(0.04), 0.100 * j(0.04)];
        let fp = |x: f64, y: f64| FaceLayout::front_point(radii, x, y);
        let eye_x = 0.032 * j(0.06);
        let eye_y = 0.012 * j(0.2);
        let nose_y = -0.022 * j(0.1);
        let mouth_y = -0.050 * j(0.06);
        let layout = FaceLayout {
            radii,
            eyes: [fp(-eye_x, eye_y), fp(eye_x, eye_y)],
            brows: [fp(-eye_x, eye_y + 0.019), fp(eye_x, eye_y + 0.019)],
            nose_tip: fp(0.0, nose_y),
            mouth: fp(0.0, mouth_y),
            chin: fp(0.0, -0.082 * j(0.05)),
            cheeks: [fp(-0.042, -0.018), fp(0.042, -0.018)],
            forehead: fp(0.0, 0.055),
        };
        let mut blobs = Vec::new();
        let mut push = |c: [f64; 3], sx: f64, sy: f64, sz: f64, amp: f64| {
            blobs.push(Blob {
                centre: c,
                sigma: [sx, sy, sz],
                amp,
            })
        };
        let nose = 0.020 * j(0.15);
        let l = &layout;
        // Nose: bridge ridge from the brows down, tip, wings.
        push(fp(0.0, nose_y + 0.022), 0.0075, 0.022, 0.03, 0.55 * nose);
        push(l.nose_tip, 0.010, 0.010, 0.03, nose);
        for s in [-1.0, 1.0] {
            push(
                fp(s * 0.013, nose_y - 0.004),
                0.006,
                0.005,
                0.03,
                0.3 * nose,
            );
        }
        for (i, s) in [-1.0f64, 1.0].into_iter().enumerate() {
            // Eye sockets, with the eyeball and lids partly filling them.
            push(l.eyes[i], 0.015, 0.010, 0.03, -0.011 * j(0.1));
            push(l.eyes[i], 0.010, 0.0055, 0.03, 0.005);
            // Brow ridge.
            push(l.brows[i], 0.020, 0.007, 0.03, 0.005 * j(0.2));
            // Cheeks and cheekbones.
            push(l.cheeks[i], 0.018, 0.018, 0.03, 0.006 * j(0.2));
            push(fp(s * 0.052, 0.0), 0.012, 0.010, 0.03, 0.003);
            // Temples.
            push(fp(s * 0.068, 0.035), 0.012, 0.02, 0.03, -0.003);
            // Ears: on the sides of the ellipsoid.
            push(
                [s * radii[0], 0.002, -0.005],
                0.008,
                0.026,
                0.014,
                0.011 * j(0.2),
            );
        }
        // Lips, the line between them, chin.
        push(add(l.mouth, [0.0, 0.0045, 0.0]), 0.016, 0.0045, 0.03, 0.006);
        push(add(l.mouth, [0.0, -0.0055, 0.0]), 0.014, 0.005, 0.03, 0.006);
        push(l.mouth, 0.02, 0.0013, 0.03, -0.0018);
        push(l.chin, 0.016, 0.012, 0.03, 0.008 * j(0.2));
        Self {
            seed,
            layout,
            blobs,
        }
    }

    /// Displacement (metres, along the ellipsoid normal) at an undisplaced ellipsoid point.
    pub fn displacement(&self, p0: [f64; 3]) -> f64 {
        self.blobs.iter().map(|b| b.at(p0)).sum()
    }

    /// The head surface in the direction `dir` (unit vector) from the centre.
    pub fn surface_point(&self, dir: [f64; 3]) -> [f64; 3] {
        let r = self.layout.radii;
        let p0 = [r[0] * dir[0], r[1] * dir[1], r[2] * dir[2]];
        let n0 = normalize_or(
            [
                p0[0] / (r[0] * r[0]),
                p0[1] / (r[1] * r[1]),
                p0[2] / (r[2] * r[2]),
            ],
            dir,
        );
        add(p0, scale(n0, self.displacement(p0)))
    }
}

/// Frequency (edge subdivisions of the icosahedron) whose geodesic sphere has about `triangles` (20 f²).
pub fn frequency_for_triangles(triangles: usize) -> usize {
    ((triangles as f64 / 20.0).sqrt().round() as usize).max(1)
}

/// Frequency whose geodesic sphere has about `vertices` (10 f² + 2).
pub fn frequency_for_vertices(vertices: usize) -> usize {
    ((vertices.saturating_sub(2) as f64 / 10.0).sqrt().round() as usize).max(1)
}

/// The unit geodesic sphere of frequency `f` (class I: every icosahedron edge cut into `f` parts):
/// 10 f² + 2 vertices, 20 f² faces, outward counter-clockwise, closed and manifold.
pub fn geodesic_sphere(f: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let f = f.max(1);
    let phi = (1.0 + 5.0f64.sqrt()) / 2.0;
    let mut ico = Vec::with_capacity(12);
    for a in [-1.0, 1.0] {
        for b in [-phi, phi] {
            ico.push([a, b, 0.0]);
            ico.push([0.0, a, b]);
            ico.push([b, 0.0, a]);
        }
    }
    // The 20 faces are the triples of mutually adjacent corners (edge length 2); orient them outward.
    let adjacent = |i: usize, j: usize| (norm(sub(ico[i], ico[j])) - 2.0).abs() < 1e-9;
    let mut tris = Vec::with_capacity(20);
    for a in 0..12 {
        for b in a + 1..12 {
            for c in b + 1..12 {
                if adjacent(a, b) && adjacent(b, c) && adjacent(a, c) {
                    let n = cross(sub(ico[b], ico[a]), sub(ico[c], ico[a]));
                    if dot(n, ico[a]) > 0.0 {
                        tris.push([a, b, c]);
                    } else {
                        tris.push([a, c, b]);
                    }
                }
            }
        }
    }
    // Points on a face are integer weights (wa, wb, wc) of its corners summing to f; a point shared by
    // faces has the same nonzero (corner, weight) pairs, which makes a canonical key.
    let mut index: HashMap<[(usize, usize); 3], u32> = HashMap::new();
    let mut verts: Vec<[f64; 3]> = Vec::with_capacity(10 * f * f + 2);
    let mut faces = Vec::with_capacity(20 * f * f);
    let mut vertex = |corners: [usize; 3], w: [usize; 3]| -> u32 {
        let mut key = [(usize::MAX, 0usize); 3];
        let mut n = 0;
        for k in 0..3 {
            if w[k] > 0 {
                key[n] = (corners[k], w[k]);
                n += 1;
            }
        }
        key[..n].sort_unstable();
        *index.entry(key).or_insert_with(|| {
            let mut p = [0.0; 3];
            for k in 0..3 {
                p = add(p, scale(ico[corners[k]], w[k] as f64 / f as f64));
            }
            verts.push(normalize_or(p, [0.0, 0.0, 1.0]));
            (verts.len() - 1) as u32
        })
    };
    for t in &tris {
        let at = |i: usize, j: usize| [f - i - j, i, j];
        let grid: Vec<Vec<u32>> = (0..=f)
            .map(|i| (0..=f - i).map(|j| vertex(*t, at(i, j))).collect())
            .collect();
        for i in 0..f {
            for j in 0..f - i {
                faces.push([grid[i][j], grid[i + 1][j], grid[i][j + 1]]);
                if i + j + 1 < f {
                    faces.push([grid[i + 1][j], grid[i + 1][j + 1], grid[i][j + 1]]);
                }
            }
        }
    }
    (verts, faces)
}

/// Area-weighted vertex normals of a mesh (outward for outward-wound faces).
pub fn vertex_normals(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut acc = vec![[0.0f64; 3]; vertices.len()];
    for f in faces {
        let [a, b, c] = [f[0] as usize, f[1] as usize, f[2] as usize];
        // Twice the area times the unit normal.
        let n = cross(sub(vertices[b], vertices[a]), sub(vertices[c], vertices[a]));
        for v in [a, b, c] {
            acc[v] = add(acc[v], n);
        }
    }
    acc.iter()
        .zip(vertices)
        .map(|(n, p)| normalize_or(*n, normalize_or(*p, [0.0, 0.0, 1.0])))
        .collect()
}

fn trimesh(vertices: &[[f64; 3]], faces: Vec<[u32; 3]>) -> TriMesh {
    let normals = vertex_normals(vertices, &faces);
    TriMesh {
        vertices: vertices.iter().map(|v| to_f32(*v)).collect(),
        faces,
        normals: normals.iter().map(|n| to_f32(*n)).collect(),
    }
}

/// The ground-truth head mesh of about `triangles` triangles (30k-100k is the intended range; the
/// default [`DEFAULT_TRIANGLES`]). Deterministic for the shape's seed.
pub fn head_mesh(shape: &HeadShape, triangles: usize) -> TriMesh {
    let (dirs, faces) = geodesic_sphere(frequency_for_triangles(triangles));
    let verts: Vec<[f64; 3]> = dirs.iter().map(|d| shape.surface_point(*d)).collect();
    trimesh(&verts, faces)
}

/// A dent pressed into the rough mesh, where a reconstruction from highlight-contaminated images sinks
/// (multi-view stereo matches badly on a moving highlight and Poisson meshing smooths the gap inwards).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dent {
    /// Surface point under the highlight, head frame.
    pub centre: [f64; 3],
    /// Gaussian radius (metres).
    pub radius: f64,
    /// Depth at the centre (metres, inwards).
    pub depth: f64,
}

/// How the reconstruction-like mesh departs from the true shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoughParams {
    /// Target vertex count (the geodesic sphere's 10 f² + 2 nearest it). The design's studio case has
    /// about 12.7k (about 17 covered pixels per vertex per 600×800 view).
    pub vertices: usize,
    /// Taubin smoothing passes (each a shrink and an inflate step), taking off lips, nostrils, lids.
    pub smoothing: usize,
    /// RMS (metres) of the low-frequency perturbation along the normal.
    pub mesh_noise: f64,
    /// Feature size (metres) of that perturbation.
    pub noise_scale: f64,
    /// Seed of the perturbation.
    pub seed: u64,
}

impl Default for RoughParams {
    fn default() -> Self {
        Self {
            vertices: 12_700,
            smoothing: 10,
            mesh_noise: 0.0008,
            noise_scale: 0.03,
            seed: 1,
        }
    }
}

/// Neighbour lists of every vertex.
fn neighbours(n: usize, faces: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut nb: Vec<Vec<u32>> = vec![Vec::new(); n];
    for f in faces {
        for k in 0..3 {
            let (a, b) = (f[k] as usize, f[(k + 1) % 3]);
            nb[a].push(b);
            nb[b as usize].push(f[k]);
        }
    }
    for l in &mut nb {
        l.sort_unstable();
        l.dedup();
    }
    nb
}

/// One uniform-Laplacian step `p += factor · (mean of neighbours − p)`.
fn laplacian_step(verts: &mut [[f64; 3]], nb: &[Vec<u32>], factor: f64) {
    let old = verts.to_vec();
    for (v, list) in verts.iter_mut().zip(nb) {
        if list.is_empty() {
            continue;
        }
        let mut m = [0.0; 3];
        for &j in list {
            m = add(m, old[j as usize]);
        }
        let m = scale(m, 1.0 / list.len() as f64);
        *v = add(*v, scale(sub(m, *v), factor));
    }
}

/// A reconstruction-like mesh of the head: coarser, smoothed (Taubin λ = 0.5, μ = −0.53, which removes
/// detail without shrinking the whole), pushed in and out by low-frequency noise of RMS
/// `mesh_noise`, and dented at `dents`. Deterministic for the shape and `params.seed`.
pub fn rough_mesh(shape: &HeadShape, params: &RoughParams, dents: &[Dent]) -> TriMesh {
    let (dirs, faces) = geodesic_sphere(frequency_for_vertices(params.vertices));
    let mut verts: Vec<[f64; 3]> = dirs.iter().map(|d| shape.surface_point(*d)).collect();
    let nb = neighbours(verts.len(), &faces);
    for _ in 0..params.smoothing {
        laplacian_step(&mut verts, &nb, 0.5);
        laplacian_step(&mut verts, &nb, -0.53);
    }
    let normals = vertex_normals(&verts, &faces);
    let seed = derive_seed(params.seed, 0x524F_5547);
    for (v, n) in verts.iter_mut().zip(&normals) {
        let mut offset = params.mesh_noise / FBM3_RMS * fbm(seed, *v, params.noise_scale, 3);
        for d in dents {
            let r2 = dot(sub(*v, d.centre), sub(*v, d.centre)) / (d.radius * d.radius);
            if r2 < 30.0 {
                offset -= d.depth * (-0.5 * r2).exp();
            }
        }
        *v = add(*v, scale(*n, offset));
    }
    trimesh(&verts, faces)
}

/// Signed radial error of each vertex of `mesh`: its distance from the head centre minus the true
/// surface's along the same ray (positive outside), for tests and reports.
pub fn radial_error(shape: &HeadShape, mesh: &TriMesh) -> Vec<f64> {
    let r = shape.layout.radii;
    mesh.vertices
        .iter()
        .map(|v| {
            let p = from_f32(*v);
            let ray = normalize_or(p, [0.0, 0.0, 1.0]);
            // The sphere direction whose surface point lies on the ray: start from the ellipsoid's inverse
            // map and correct by the angular miss (the displacement is small next to the radii).
            let mut d = normalize_or([ray[0] / r[0], ray[1] / r[1], ray[2] / r[2]], ray);
            for _ in 0..30 {
                let s = normalize_or(shape.surface_point(d), ray);
                d = normalize_or(add(d, sub(ray, s)), d);
            }
            norm(p) - norm(shape.surface_point(d))
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn edge_uses(faces: &[[u32; 3]]) -> HashMap<(u32, u32), (usize, usize)> {
        let mut m: HashMap<(u32, u32), (usize, usize)> = HashMap::new();
        for f in faces {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                let e = m.entry((a.min(b), a.max(b))).or_default();
                if a < b {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        m
    }

    #[test]
    fn geodesic_sphere_counts_and_manifold() {
        for f in [1, 2, 5, 8] {
            let (v, faces) = geodesic_sphere(f);
            assert_eq!(v.len(), 10 * f * f + 2);
            assert_eq!(faces.len(), 20 * f * f);
            // Closed and consistently oriented: every edge used once in each direction.
            for (_, (ab, ba)) in edge_uses(&faces) {
                assert_eq!((ab, ba), (1, 1));
            }
            for t in &faces {
                let p = [v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]];
                let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
                assert!(dot(n, p[0]) > 0.0);
            }
        }
    }

    #[test]
    fn head_is_deterministic_and_seeded() {
        let a = head_mesh(&HeadShape::from_seed(3), 8000);
        let b = head_mesh(&HeadShape::from_seed(3), 8000);
        assert_eq!(a, b);
        let c = head_mesh(&HeadShape::from_seed(4), 8000);
        assert_ne!(a.vertices, c.vertices);
    }

    #[test]
    fn default_head_triangle_count_in_range_and_outward() {
        let shape = HeadShape::from_seed(1);
        let m = head_mesh(&shape, DEFAULT_TRIANGLES);
        assert!(
            (30_000..=100_000).contains(&m.faces.len()),
            "{}",
            m.faces.len()
        );
        let outward = m
            .vertices
            .iter()
            .zip(&m.normals)
            .filter(|(p, n)| dot(from_f32(**p), from_f32(**n)) > 0.0)
            .count();
        assert!(outward as f64 > 0.99 * m.vertices.len() as f64, "{outward}");
        let ccw = m
            .faces
            .iter()
            .filter(|f| {
                let p: Vec<[f64; 3]> = f
                    .iter()
                    .map(|&i| from_f32(m.vertices[i as usize]))
                    .collect();
                let centroid = scale(add(add(p[0], p[1]), p[2]), 1.0 / 3.0);
                dot(cross(sub(p[1], p[0]), sub(p[2], p[0])), centroid) > 0.0
            })
            .count();
        assert!(ccw as f64 > 0.99 * m.faces.len() as f64);
        // Real-scale: about 0.16 m wide, nose in front of the ellipsoid.
        let xs: Vec<f32> = m.vertices.iter().map(|v| v[0]).collect();
        let width = xs.iter().cloned().fold(f32::MIN, f32::max)
            - xs.iter().cloned().fold(f32::MAX, f32::min);
        assert!(width > 0.15 && width < 0.22, "{width}");
        let front = m.vertices.iter().map(|v| v[2]).fold(f32::MIN, f32::max);
        assert!(f64::from(front) > shape.layout.radii[2] + 0.012, "{front}");
    }

    #[test]
    fn rough_mesh_is_coarse_close_and_dented() {
        let shape = HeadShape::from_seed(2);
        let params = RoughParams::default();
        let plain = rough_mesh(&shape, &params, &[]);
        assert!((12_000..13_500).contains(&plain.vertices.len()));
        let err = radial_error(&shape, &plain);
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        assert!(rms < 0.0015 && rms > 0.0004, "{rms}");
        // A dent on the forehead.
        let centre = shape.surface_point(normalize_or([0.0, 0.5, 1.0], [0.0, 0.0, 1.0]));
        let dent = Dent {
            centre,
            radius: 0.008,
            depth: 0.004,
        };
        let dented = rough_mesh(&shape, &params, &[dent]);
        assert_eq!(dented.faces, plain.faces);
        let (i, _) = plain
            .vertices
            .iter()
            .enumerate()
            .map(|(i, v)| (i, norm(sub(from_f32(*v), centre))))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let drop = norm(from_f32(plain.vertices[i])) - norm(from_f32(dented.vertices[i]));
        assert!(drop > 0.003, "{drop}");
        assert_eq!(rough_mesh(&shape, &params, &[dent]), dented);
    }
}
