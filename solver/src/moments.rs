//! The mirror stage's data terms from per-view moments instead of pixels.
//!
//! In stage 1 every pixel's model is an interpolation of per-vertex values: `D_j(x) + H_j(x) = Σ_v w_xv m_vj`
//! with `m_vj = d_v + σ_vj C` (eq. 5, 8, 11). A sum of squares of such residuals expands exactly into
//! quantities that do not depend on the parameters, gathered in one pass over the pixels:
//!
//! `Σ_x ‖Σ_v w_xv m_vj − I_x‖² = Σ_{v,u} G_vu ⟨m_vj, m_uj⟩ − 2 Σ_v ⟨m_vj, b_vj⟩ + tr S_j`,
//!
//! with `G_vu = Σ_x w_xv w_xu` (non-zero only for `v = u` and mesh edges), `b_vj = Σ_x w_xv I_x` and
//! `S_j = Σ_x I_x I_xᵀ`; E_OSP (eq. 22) expands the same way with `P = Id − C Cᵀ/‖C‖²` between the factors.
//! So an evaluation of eq. (15) + (22) and of its gradient costs the mesh's edges per view, not its pixels:
//! at full resolution a 24-Mpixel view of a mesh of 0.5M vertices has about 20 times fewer edges seen than
//! covered pixels. The per-vertex terms (E_NN) are those of [`crate::energy`].
//!
//! The same moments give the Hessian-vector products of the data terms in `(a, k)` that the fast optimiser
//! ([`crate::block_descent`]) needs.

use rayon::prelude::*;

use crate::energy::{
    diffuse_radiance, dot3, vertex_terms, EnergyTerms, Params, PixelSums, Problem, Weights,
};
use crate::model::{dot9, vertex_mirror_direction, widen, ReflectionModel};
use crate::sh::{sh_basis, SH_COUNT};

/// The moments of one view: the vertices it sees (local index `l` into [`ViewMoments::vertices`]) and,
/// for each, its row of `G`, `b`, and the SH basis at its mirror direction (eq. 9).
#[derive(Debug, Clone, Default)]
pub struct ViewMoments {
    /// Global ids of the seen vertices, increasing.
    pub vertices: Vec<u32>,
    /// Row `l` of `G` is `col[row_start[l]..row_start[l + 1]]` (local indices) with `pair` weights.
    pub row_start: Vec<usize>,
    /// Local column index of each entry.
    pub col: Vec<u32>,
    /// `G_lu = Σ_x w_xl w_xu`.
    pub pair: Vec<f64>,
    /// `b_l = Σ_x w_xl I_x`.
    pub b: Vec<[f64; 3]>,
    /// `Y(ω_lj)`, the SH basis at the vertex's mirror direction for this view.
    pub mirror_basis: Vec<[f64; SH_COUNT]>,
    /// `S_j = Σ_x I_x I_xᵀ`.
    pub second: [[f64; 3]; 3],
    /// The entry of [`Moments::col`] (the mesh's adjacency) that each local entry `col`/`pair` is: where
    /// its weight goes when the views are summed ([`crate::summed`]).
    pub global: Vec<u32>,
}

impl ViewMoments {
    /// `Σ_u G_lu x_u` for every local `l`.
    pub fn apply<const K: usize>(&self, x: &[[f64; K]], out: &mut [[f64; K]]) {
        for (l, o) in out.iter_mut().enumerate() {
            let mut acc = [0.0; K];
            for e in self.row_start[l]..self.row_start[l + 1] {
                let w = self.pair[e];
                let xu = &x[self.col[e] as usize];
                for k in 0..K {
                    acc[k] += w * xu[k];
                }
            }
            *o = acc;
        }
    }
}

impl ViewMoments {
    /// `U = Σ_x (I_x − D_x)(I_x − D_x)ᵀ = S − Σ b dᵀ − Σ d bᵀ + Σ d (G d)ᵀ` for the per-vertex diffuse
    /// radiance `d` of the seen vertices (local order) and `gd = G d`: what E_OSP needs (eq. 22).
    pub fn residual_second_moment(&self, d: &[[f64; 3]], gd: &[[f64; 3]]) -> [[f64; 3]; 3] {
        let mut u = self.second;
        for ((b, dl), gl) in self.b.iter().zip(d).zip(gd) {
            for r in 0..3 {
                for c in 0..3 {
                    u[r][c] += -b[r] * dl[c] - dl[r] * b[c] + dl[r] * gl[c];
                }
            }
        }
        u
    }
}

/// The moments of every view of a problem.
#[derive(Debug, Clone, Default)]
pub struct Moments {
    /// One per view of the problem, in order.
    pub views: Vec<ViewMoments>,
    /// The mesh's adjacency ([`adjacency_from_faces`]): row `v` is `col[row_start[v]..row_start[v + 1]]`,
    /// the sparsity of `Σ_j G_j`.
    pub row_start: Vec<usize>,
    /// Column (global vertex id) of each adjacency entry.
    pub col: Vec<u32>,
}

/// Each vertex's neighbours across the faces, itself included, sorted: the sparsity of every `G`.
pub fn adjacency_from_faces(vertex_count: usize, faces: &[[u32; 3]]) -> (Vec<usize>, Vec<u32>) {
    let mut rows: Vec<Vec<u32>> = vec![Vec::new(); vertex_count];
    for (v, row) in rows.iter_mut().enumerate() {
        row.push(v as u32);
    }
    for f in faces {
        for a in 0..3 {
            for b in 0..3 {
                if a != b && (f[a] as usize) < vertex_count && (f[b] as usize) < vertex_count {
                    rows[f[a] as usize].push(f[b]);
                }
            }
        }
    }
    let mut start = Vec::with_capacity(vertex_count + 1);
    let mut col = Vec::new();
    start.push(0);
    for mut row in rows {
        row.sort_unstable();
        row.dedup();
        col.extend_from_slice(&row);
        start.push(col.len());
    }
    (start, col)
}

/// The slot of the pair `(v, u)` in the adjacency, if `u` neighbours `v`.
fn slot(start: &[usize], col: &[u32], v: u32, u: u32) -> Option<usize> {
    let row = &col[start[v as usize]..start[v as usize + 1]];
    row.binary_search(&u).ok().map(|i| start[v as usize] + i)
}

impl Moments {
    /// The moments of every view of `problem`, whose mesh has the faces `faces` (every sample's triangle must
    /// be one of them, as the raster guarantees). One pass over the samples, in parallel over views.
    pub fn from_problem(problem: &Problem, faces: &[[u32; 3]]) -> Moments {
        let vertex_count = problem.vertex_count();
        let (start, col) = adjacency_from_faces(vertex_count, faces);
        // Dense per-vertex scratch, reused from view to view (zeroed after each): megabytes per view at the
        // paper size, whose fresh pages would otherwise be faulted in again for every view.
        let scratch = || {
            (
                vec![0.0f64; col.len()],
                vec![[0.0f64; 3]; vertex_count],
                vec![u32::MAX; vertex_count],
            )
        };
        let views = problem
            .views
            .par_iter()
            .map_init(scratch, |(pair, b, local), view| {
                let mut second = [[0.0f64; 3]; 3];
                // Neighbouring pixels mostly lie on the same triangle (samples run in pixel order): its nine
                // slots in the adjacency are looked up once per run of such pixels, not once per pixel.
                let mut run: Option<([u32; 3], [Option<usize>; 9])> = None;
                for s in 0..view.len() {
                    let ids = view.vertex_ids(s);
                    let slots = match run {
                        Some((last, slots)) if last == ids => slots,
                        _ => {
                            let slots =
                                std::array::from_fn(|e| slot(&start, &col, ids[e / 3], ids[e % 3]));
                            run = Some((ids, slots));
                            slots
                        }
                    };
                    let w = view.weights(s);
                    let i = widen(view.rgb(s));
                    for t in 0..3 {
                        for c in 0..3 {
                            b[ids[t] as usize][c] += w[t] * i[c];
                        }
                        for u in 0..3 {
                            if let Some(e) = slots[3 * t + u] {
                                pair[e] += w[t] * w[u];
                            }
                        }
                    }
                    for r in 0..3 {
                        for c in 0..3 {
                            second[r][c] += i[r] * i[c];
                        }
                    }
                }
                // Compress to the seen vertices.
                let vertices: Vec<u32> = (0..vertex_count as u32)
                    .filter(|&v| view.is_seen(v as usize))
                    .collect();
                for (l, &v) in vertices.iter().enumerate() {
                    local[v as usize] = l as u32;
                }
                let mut out = ViewMoments {
                    row_start: Vec::with_capacity(vertices.len() + 1),
                    second,
                    ..ViewMoments::default()
                };
                out.row_start.push(0);
                for &v in &vertices {
                    for e in start[v as usize]..start[v as usize + 1] {
                        let u = local[col[e] as usize];
                        if pair[e] != 0.0 && u != u32::MAX {
                            out.col.push(u);
                            out.pair.push(pair[e]);
                            out.global.push(e as u32);
                        }
                    }
                    out.row_start.push(out.col.len());
                    out.b.push(b[v as usize]);
                    out.mirror_basis.push(sh_basis(vertex_mirror_direction(
                        problem.positions[v as usize],
                        problem.normals[v as usize],
                        view.centre,
                    )));
                }
                for &v in &vertices {
                    local[v as usize] = u32::MAX;
                    b[v as usize] = [0.0; 3];
                    pair[start[v as usize]..start[v as usize + 1]].fill(0.0);
                }
                out.vertices = vertices;
                out
            })
            .collect();
        Moments {
            views,
            row_start: start,
            col,
        }
    }
}

/// `[m | d]` of a vertex for one view, `m = d + σ C` (its model radiance, eq. 5 + 8) beside its diffuse
/// radiance `d`: both go through `G` in one pass.
pub(crate) fn stacked_model_and_diffuse(d: [f64; 3], sigma: f64, chroma: [f64; 3]) -> [f64; 6] {
    [
        d[0] + sigma * chroma[0],
        d[1] + sigma * chroma[1],
        d[2] + sigma * chroma[2],
        d[0],
        d[1],
        d[2],
    ]
}

/// `P x` for `P = Id − C Cᵀ / ‖C‖²` (the identity when `C = 0`).
pub(crate) fn project_off(chroma: [f64; 3], x: [f64; 3]) -> [f64; 3] {
    let cc = dot3(chroma, chroma);
    if cc > 0.0 {
        let t = dot3(chroma, x) / cc;
        [0, 1, 2].map(|k| x[k] - t * chroma[k])
    } else {
        x
    }
}

/// One view's share of an evaluation: its raw sums, `∂/∂C` and `∂/∂L` parts, and per local vertex
/// `∂/∂d` (3) and `∂/∂k`.
struct ViewShare {
    e0: f64,
    osp: f64,
    dchroma: [f64; 3],
    dlight: [f64; SH_COUNT],
    per_vertex: Vec<[f64; 4]>,
}

/// The mirror stage's objective (eq. 14 with eq. 15, 17-19, 22) and its gradient from the moments: the same
/// values as [`crate::energy::energy_and_gradient`] with [`ReflectionModel::Mirror`] on the problem the
/// moments came from, up to rounding. `grad` must have the mirror stage's shape.
pub fn mirror_energy_and_gradient(
    problem: &Problem,
    moments: &Moments,
    params: &Params,
    weights: Weights,
    grad: &mut Params,
) -> EnergyTerms {
    let vertex_count = problem.vertex_count();
    let (shading, diffuse) = diffuse_radiance(problem, params);
    let usable = problem.usable();
    let inv_n = if usable > 0 { 1.0 / usable as f64 } else { 0.0 };
    let a0 = weights.data * 2.0 * inv_n / 3.0;
    let b0 = weights.osp * 2.0 * inv_n;
    let osp_c = weights.osp * inv_n;
    let chroma = params.chroma;
    let cc = dot3(chroma, chroma);
    let (light, k) = (&params.light, &params.k);
    let diffuse_ref = &diffuse;

    let shares: Vec<ViewShare> = moments
        .views
        .par_iter()
        .map(|vm| {
            let n = vm.vertices.len();
            let d: Vec<[f64; 3]> = vm
                .vertices
                .iter()
                .map(|&v| diffuse_ref[v as usize])
                .collect();
            let basis_l: Vec<f64> = vm.mirror_basis.iter().map(|y| dot9(light, y)).collect();
            let sigma: Vec<f64> = vm
                .vertices
                .iter()
                .zip(&basis_l)
                .map(|(&v, l)| k[v as usize] * l)
                .collect();
            // [m | d] in one pass over G.
            let md: Vec<[f64; 6]> = d
                .iter()
                .zip(&sigma)
                .map(|(d, s)| stacked_model_and_diffuse(*d, *s, chroma))
                .collect();
            let mut gmd = vec![[0.0; 6]; n];
            vm.apply(&md, &mut gmd);
            let m: Vec<[f64; 3]> = md.iter().map(|x| [x[0], x[1], x[2]]).collect();
            let gm: Vec<[f64; 3]> = gmd.iter().map(|x| [x[0], x[1], x[2]]).collect();
            let gd: Vec<[f64; 3]> = gmd.iter().map(|x| [x[3], x[4], x[5]]).collect();
            let s = vm.second;
            let mut e0 = s[0][0] + s[1][1] + s[2][2];
            let u = vm.residual_second_moment(&d, &gd);
            let mut dchroma = [0.0; 3];
            let mut dlight = [0.0; SH_COUNT];
            let mut per_vertex = vec![[0.0; 4]; n];
            for l in 0..n {
                let (bl, ml) = (vm.b[l], m[l]);
                e0 += dot3(ml, gm[l]) - 2.0 * dot3(ml, bl);
                let rm = [0, 1, 2].map(|c| gm[l][c] - bl[c]);
                let rd = project_off(chroma, [0, 1, 2].map(|c| gd[l][c] - bl[c]));
                let gs = a0 * dot3(rm, chroma);
                for c in 0..3 {
                    per_vertex[l][c] = a0 * rm[c] - b0 * (-rd[c]);
                    dchroma[c] += a0 * sigma[l] * rm[c];
                }
                // ∂/∂σ back to k (per vertex) and L (eq. 8).
                let v = vm.vertices[l] as usize;
                per_vertex[l][3] = gs * basis_l[l];
                if gs != 0.0 {
                    for (dm, y) in dlight.iter_mut().zip(&vm.mirror_basis[l]) {
                        *dm += gs * k[v] * y;
                    }
                }
            }
            // Σ‖P(I − D)‖² = tr U − Cᵀ U C / ‖C‖², and its derivative in C through P.
            let tr = u[0][0] + u[1][1] + u[2][2];
            let uc = [0, 1, 2].map(|r| dot3(u[r], chroma));
            let cuc = dot3(chroma, uc);
            let osp = if cc > 0.0 { tr - cuc / cc } else { tr };
            if cc > 0.0 {
                for c in 0..3 {
                    dchroma[c] += osp_c * (-2.0 * uc[c] / cc + 2.0 * cuc * chroma[c] / (cc * cc));
                }
            }
            ViewShare {
                e0,
                osp,
                dchroma,
                dlight,
                per_vertex,
            }
        })
        .collect();

    let mut grad_d = vec![[0.0; 3]; vertex_count];
    grad.k.iter_mut().for_each(|x| *x = 0.0);
    let mut sums = PixelSums::default();
    for (vm, share) in moments.views.iter().zip(&shares) {
        sums.e0 += share.e0;
        sums.osp += share.osp;
        for c in 0..3 {
            sums.dchroma[c] += share.dchroma[c];
        }
        for (a, b) in sums.dlight.iter_mut().zip(&share.dlight) {
            *a += b;
        }
        for (&v, p) in vm.vertices.iter().zip(&share.per_vertex) {
            let gd = &mut grad_d[v as usize];
            for c in 0..3 {
                gd[c] += p[c];
            }
            grad.k[v as usize] += p[3];
        }
    }
    vertex_terms(
        problem,
        ReflectionModel::Mirror,
        params,
        weights,
        &shading,
        &grad_d,
        &sums,
        grad,
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::energy::{energy_and_gradient, Scratch};
    use crate::icosphere::icosphere;
    use crate::test_scene::{problem_with_random_images, random_mirror_params, Rng};

    #[test]
    fn adjacency_is_symmetric_and_holds_the_diagonal() {
        let (_, faces) = icosphere(1);
        let (start, col) = adjacency_from_faces(42, &faces);
        for v in 0..42u32 {
            let row = &col[start[v as usize]..start[v as usize + 1]];
            assert!(row.contains(&v));
            // An icosphere vertex has 5 or 6 neighbours.
            assert!((6..=7).contains(&row.len()), "{}", row.len());
            for &u in row {
                assert!(slot(&start, &col, u, v).is_some());
            }
        }
    }

    #[test]
    fn moments_give_the_pixel_energy_and_gradient() {
        let levels = 2;
        let problem = problem_with_random_images(11, levels, 3, 24);
        let (_, faces) = icosphere(levels);
        let moments = Moments::from_problem(&problem, &faces);
        let params = random_mirror_params(
            &problem,
            &mut Rng::new(5),
            0.6,
            [0.8, 0.5, 0.3],
            (-0.2, 1.0),
            (-0.2, 0.8),
        );
        let v = problem.vertex_count();
        let weights = Weights {
            data: 1.0,
            nn: 10.0,
            osp: 1.0,
        };
        let mut g_pixels = params.zeros_like();
        let mut scratch = Scratch::new(&problem);
        let by_pixels = energy_and_gradient(
            &problem,
            ReflectionModel::Mirror,
            &params,
            weights,
            &mut scratch,
            &mut g_pixels,
        );
        let mut g_moments = params.zeros_like();
        let by_moments =
            mirror_energy_and_gradient(&problem, &moments, &params, weights, &mut g_moments);
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-9 * (a.abs() + b.abs()) + 1e-13,
                "{what}: pixels {a} moments {b}"
            );
        };
        close(by_pixels.data, by_moments.data, "E0");
        close(by_pixels.osp, by_moments.osp, "E_OSP");
        close(by_pixels.nn, by_moments.nn, "E_NN");
        close(by_pixels.total, by_moments.total, "total");
        for m in 0..SH_COUNT {
            close(g_pixels.light[m], g_moments.light[m], "dL");
        }
        for c in 0..3 {
            close(g_pixels.chroma[c], g_moments.chroma[c], "dC");
        }
        for i in 0..v {
            close(g_pixels.k[i], g_moments.k[i], "dk");
            for c in 0..3 {
                close(g_pixels.albedo[i][c], g_moments.albedo[i][c], "da");
            }
        }
    }
}
