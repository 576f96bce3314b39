//! Matte achromatic objects beside the head (`hlr synth --matte-props N`): what real captures hold around
//! their subject (a white collar or cloth, paper, a grey box, a wall). Lambertian, no specular at all, white
//! or grey albedo with a faint weave (so a misregistered mesh misplaces some texture on them too), so under
//! the light their colour is the light's own: the case where the dichromatic split has no colour cue.
//!
//! Fixed slots, in order (positions and sizes jittered by the seed by a few millimetres, head frame in
//! metres, see `head`): 0 a white collar (a wide cylinder under the chin, in every view's bottom strip),
//! 1 a grey sphere at the lower left, 2 a white box at the lower right, 3 a grey panel behind the head (the
//! backdrop of the frontal views), 4 a white upright cylinder at the upper left, 5 a white sphere at the
//! upper right. None of them touches the head but the collar, whose top the chin dips into.

use super::head::{geodesic_sphere, vertex_normals, TriMesh};
use super::noise::{fbm, gradient_noise, FBM3_RMS};
use super::rng::{derive_seed, SplitMix64};
use super::vec3::{add, cross, dot, normalize_or, scale, sub, to_f32};

/// The most props `--matte-props` takes.
pub const MAX_PROPS: usize = 6;

/// The shape of a prop (all convex, so outward is away from the centre).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PropShape {
    /// A sphere.
    Sphere {
        /// Radius (metres).
        radius: f64,
    },
    /// A closed cylinder with its axis along +y.
    Cylinder {
        /// Radius (metres).
        radius: f64,
        /// Height (metres).
        height: f64,
    },
    /// A box turned about +y.
    Box {
        /// Edge lengths along its own x, y, z (metres).
        size: [f64; 3],
        /// Turn about +y (radians).
        yaw: f64,
    },
}

/// One matte prop.
#[derive(Debug, Clone, PartialEq)]
pub struct MatteProp {
    /// What it stands for (`collar`, `sphere`, `box`, `panel`, `cylinder`).
    pub name: &'static str,
    /// Its shape.
    pub shape: PropShape,
    /// Its centre, head frame.
    pub centre: [f64; 3],
    /// Achromatic albedo before the weave (0-1).
    pub level: f64,
    seed: u64,
}

/// The first `count` props of the slots (see the module doc) for `seed`; `count` is capped at
/// [`MAX_PROPS`].
pub fn matte_props(seed: u64, count: usize) -> Vec<MatteProp> {
    let mut rng = SplitMix64::new(derive_seed(seed, 0x5052_4F50));
    let mut j = |s: f64| rng.uniform(-s, s);
    let white = |x: f64| 0.78 + x;
    let grey = |x: f64| 0.35 + x;
    let slots = [
        (
            "collar",
            PropShape::Cylinder {
                radius: 0.082 + j(0.004),
                height: 0.05,
            },
            [j(0.004), -0.135 + j(0.003), -0.01 + j(0.004)],
            white(j(0.05)),
        ),
        (
            "sphere",
            PropShape::Sphere {
                radius: 0.028 + j(0.003),
            },
            [-0.102 + j(0.004), -0.098 + j(0.004), 0.035 + j(0.01)],
            grey(j(0.08)),
        ),
        (
            "box",
            PropShape::Box {
                size: [0.05 + j(0.005), 0.045 + j(0.005), 0.05 + j(0.005)],
                yaw: 0.5 + j(0.4),
            },
            [0.102 + j(0.004), -0.1 + j(0.004), 0.03 + j(0.01)],
            white(j(0.05)),
        ),
        (
            "panel",
            PropShape::Box {
                size: [0.36, 0.32, 0.01],
                yaw: j(0.1),
            },
            [j(0.01), j(0.01), -0.145 + j(0.005)],
            0.55 + j(0.05),
        ),
        (
            "cylinder",
            PropShape::Cylinder {
                radius: 0.02 + j(0.003),
                height: 0.06 + j(0.01),
            },
            [-0.1 + j(0.004), 0.092 + j(0.004), 0.0 + j(0.01)],
            white(j(0.05)),
        ),
        (
            "sphere",
            PropShape::Sphere {
                radius: 0.024 + j(0.003),
            },
            [0.1 + j(0.004), 0.1 + j(0.004), -0.02 + j(0.01)],
            white(j(0.05)),
        ),
    ];
    slots
        .into_iter()
        .take(count.min(MAX_PROPS))
        .enumerate()
        .map(|(i, (name, shape, centre, level))| MatteProp {
            name,
            shape,
            centre,
            level,
            seed: derive_seed(seed, 0x5052_0000 + i as u64),
        })
        .collect()
}

impl MatteProp {
    /// Linear RGB albedo at head-frame point `p`: the level times a faint weave (a few per cent at
    /// 8 mm and 0.6 mm), equal in every channel.
    pub fn albedo(&self, p: [f64; 3]) -> [f64; 3] {
        let weave = 0.05 * fbm(self.seed, p, 0.008, 3) / FBM3_RMS
            + 0.04 * gradient_noise(derive_seed(self.seed, 1), scale(p, 1.0 / 0.0006));
        [(self.level * (1.0 + weave)).clamp(0.0, 1.0); 3]
    }

    /// The prop as a closed triangle mesh with edges of about `edge` metres, outward counter-clockwise,
    /// its vertices moved along the direction from the centre by `offset(p)` metres (the rough mesh's
    /// perturbation; the same for coincident vertices, so seams stay closed).
    pub fn mesh(&self, edge: f64, offset: &dyn Fn([f64; 3]) -> f64) -> TriMesh {
        let edge = edge.max(1e-4);
        let (mut verts, faces) = match self.shape {
            PropShape::Sphere { radius } => {
                let f = ((1.05 * radius / edge).ceil() as usize).clamp(2, 64);
                let (dirs, faces) = geodesic_sphere(f);
                (dirs.iter().map(|d| scale(*d, radius)).collect(), faces)
            }
            PropShape::Cylinder { radius, height } => cylinder(radius, height, edge),
            PropShape::Box { size, yaw } => {
                let (v, f) = cuboid(size, edge);
                let (s, c) = yaw.sin_cos();
                (
                    v.iter()
                        .map(|p| [c * p[0] + s * p[2], p[1], -s * p[0] + c * p[2]])
                        .collect(),
                    f,
                )
            }
        };
        for v in &mut verts {
            let world = add(*v, self.centre);
            let d = normalize_or(*v, [0.0, 1.0, 0.0]);
            *v = add(world, scale(d, offset(world)));
        }
        // Convex: a face whose normal points at the centre is flipped.
        let faces: Vec<[u32; 3]> = faces
            .into_iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| verts[i as usize]);
                let n = cross(sub(b, a), sub(c, a));
                let mid = scale(add(add(a, b), c), 1.0 / 3.0);
                if dot(n, sub(mid, self.centre)) < 0.0 {
                    [f[0], f[2], f[1]]
                } else {
                    f
                }
            })
            .collect();
        let normals = vertex_normals(&verts, &faces);
        TriMesh {
            vertices: verts.iter().map(|v| to_f32(*v)).collect(),
            faces,
            normals: normals.iter().map(|n| to_f32(*n)).collect(),
        }
    }
}

/// A closed cylinder about +y centred on the origin: a welded side (smooth normals) and flat caps of
/// concentric rings with their own vertices (a crease at the rims).
fn cylinder(radius: f64, height: f64, edge: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let n = ((std::f64::consts::TAU * radius / edge).ceil() as usize).clamp(8, 512);
    let rows = ((height / edge).ceil() as usize).clamp(1, 512);
    let rings = ((radius / edge).ceil() as usize).clamp(1, 256);
    let ring = |r: f64, y: f64, k: usize| {
        let a = std::f64::consts::TAU * k as f64 / n as f64;
        [r * a.cos(), y, r * a.sin()]
    };
    let mut v = Vec::new();
    let mut f = Vec::new();
    for row in 0..=rows {
        let y = -height / 2.0 + height * row as f64 / rows as f64;
        for k in 0..n {
            v.push(ring(radius, y, k));
        }
    }
    for row in 0..rows {
        for k in 0..n {
            let (a, b) = ((row * n + k) as u32, (row * n + (k + 1) % n) as u32);
            let (c, d) = (a + n as u32, b + n as u32);
            f.push([a, c, b]);
            f.push([b, c, d]);
        }
    }
    for y in [-height / 2.0, height / 2.0] {
        let centre = v.len() as u32;
        v.push([0.0, y, 0.0]);
        let first = v.len() as u32;
        for j in 1..=rings {
            for k in 0..n {
                v.push(ring(radius * j as f64 / rings as f64, y, k));
            }
        }
        let at = |j: usize, k: usize| first + ((j - 1) * n + k % n) as u32;
        for k in 0..n {
            f.push([centre, at(1, k), at(1, k + 1)]);
        }
        for j in 1..rings {
            for k in 0..n {
                f.push([at(j, k), at(j + 1, k), at(j, k + 1)]);
                f.push([at(j, k + 1), at(j + 1, k), at(j + 1, k + 1)]);
            }
        }
    }
    (v, f)
}

/// A box of edge lengths `size` centred on the origin, each side a grid of its own vertices (flat normals,
/// a crease at the edges).
fn cuboid(size: [f64; 3], edge: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let h = scale(size, 0.5);
    let mut v = Vec::new();
    let mut f = Vec::new();
    for axis in 0..3 {
        let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
        let (nu, nw) = (
            ((size[u] / edge).ceil() as usize).clamp(1, 512),
            ((size[w] / edge).ceil() as usize).clamp(1, 512),
        );
        for side in [-1.0, 1.0] {
            let first = v.len() as u32;
            for a in 0..=nu {
                for b in 0..=nw {
                    let mut p = [0.0; 3];
                    p[axis] = side * h[axis];
                    p[u] = -h[u] + size[u] * a as f64 / nu as f64;
                    p[w] = -h[w] + size[w] * b as f64 / nw as f64;
                    v.push(p);
                }
            }
            let at = |a: usize, b: usize| first + (a * (nw + 1) + b) as u32;
            for a in 0..nu {
                for b in 0..nw {
                    f.push([at(a, b), at(a + 1, b), at(a, b + 1)]);
                    f.push([at(a + 1, b), at(a + 1, b + 1), at(a, b + 1)]);
                }
            }
        }
    }
    (v, f)
}

/// `a` with `b` appended (indices of `b` shifted).
pub fn append_mesh(a: &mut TriMesh, b: &TriMesh) {
    let base = a.vertices.len() as u32;
    a.vertices.extend_from_slice(&b.vertices);
    a.normals.extend_from_slice(&b.normals);
    a.faces.extend(b.faces.iter().map(|f| f.map(|i| i + base)));
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::super::vec3::{from_f32, norm};
    use super::*;

    #[test]
    fn props_are_closed_outward_and_achromatic() {
        let props = matte_props(3, 10);
        assert_eq!(props.len(), MAX_PROPS);
        assert_eq!(matte_props(3, 2), props[..2].to_vec());
        for p in &props {
            let m = p.mesh(0.004, &|_: [f64; 3]| 0.0);
            assert!(m.faces.len() >= 20, "{}", p.name);
            // Outward: every face normal points away from the centre, and the enclosed volume is positive.
            let mut volume = 0.0;
            for f in &m.faces {
                let [a, b, c] = f.map(|i| sub(from_f32(m.vertices[i as usize]), p.centre));
                let n = cross(sub(b, a), sub(c, a));
                assert!(dot(n, add(add(a, b), c)) >= -1e-12, "{}", p.name);
                volume += dot(a, cross(b, c)) / 6.0;
            }
            let want = match p.shape {
                PropShape::Sphere { radius } => 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3),
                PropShape::Cylinder { radius, height } => {
                    std::f64::consts::PI * radius * radius * height
                }
                PropShape::Box { size, .. } => size[0] * size[1] * size[2],
            };
            assert!(
                (volume / want - 1.0).abs() < 0.05,
                "{} {volume} {want}",
                p.name
            );
            for v in &m.normals {
                assert!((norm(from_f32(*v)) - 1.0).abs() < 1e-4);
            }
            let a = p.albedo(p.centre);
            assert!(a[0] == a[1] && a[1] == a[2] && a[0] > 0.2 && a[0] < 0.95);
        }
        // An offset moves coincident vertices alike: the mesh stays closed (same volume shift everywhere).
        let m = props[2].mesh(0.01, &|_: [f64; 3]| 0.001);
        let n = props[2].mesh(0.01, &|_: [f64; 3]| 0.0);
        for (a, b) in m.vertices.iter().zip(&n.vertices) {
            let d = norm(sub(from_f32(*a), from_f32(*b)));
            assert!((d - 0.001).abs() < 1e-6);
        }
        let mut both = n.clone();
        append_mesh(&mut both, &m);
        assert_eq!(both.vertices.len(), 2 * n.vertices.len());
        assert_eq!(
            both.faces[n.faces.len()][0],
            n.faces[0][0] + n.vertices.len() as u32
        );
    }
}
