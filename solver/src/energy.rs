//! The objective of the paper's eq. (14), `E0 + λ_NN E_NN + λ_OSP E_OSP`, and its analytic gradient.
//!
//! Each term is a mean over its elements, so the weights mean the same at any image size (DESIGN.md):
//! - `E0` (eq. 15 for the mirror model, eq. 16 for the dichromatic one): mean over all views, pixels of Ω_j
//!   and channels of `(D_j + H_j − I_j)²`.
//! - `E_NN` (eq. 17-19): mean over sphere directions of `min(0, L(ω))² + min(0, s(ω))²` (all directions,
//!   not only the mesh's normals), plus the mean over vertices of `Σ_c min(0, a_vc)² + min(0, k_v)²`
//!   (mirror), or of `Σ_c min(0, a_vc)²` plus the mean over pixels of `min(0, g)²` (dichromatic).
//! - `E_OSP` (eq. 20-22): mean over views and pixels of `‖P (I_j − D_j)‖²`, `P = Id − C Cᵀ / ‖C‖²`.
//!
//! Every term is a sum of squares of expressions that are polynomial in each block of parameters, so the
//! gradient is written out by hand (chain rule through `D = R(a ⊙ C s)`, `H = R(k L(ω)) C` or `g C`) and
//! checked against central differences in the tests. All sums go through [`crate::reduce`]: the result is
//! bit-identical for any thread count.

use rayon::prelude::*;

use crate::model::{
    diffuse_from_params, dot9, shading_from_basis, vertex_mirror_direction, widen, ReflectionModel,
};
use crate::reduce::{add_into, scatter_to_vertices, sum_over_chunks, VERTEX_CHUNK};
use crate::samples::ViewSamples;
use crate::sh::{fibonacci_sphere, sh_basis, shading_factors, SH_COUNT};

/// The unknowns of one stage, and (same shape) their gradient or Adam moments.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// SH lighting coefficients `L_lm` (eq. 2), flat index `l² + l + m`.
    pub light: [f64; SH_COUNT],
    /// Light chromaticity `C` (kept at `‖C‖ = 1`, `C ≥ 0` by the optimiser).
    pub chroma: [f64; 3],
    /// Diffuse albedo `a_v` per vertex (eq. 5).
    pub albedo: Vec<[f64; 3]>,
    /// Mirror specular coefficient `k_v` per vertex (eq. 8); empty in the dichromatic stage.
    pub k: Vec<f64>,
    /// Specular intensity `g_j(x)` per view and sample of Ω_j (eq. 10); empty in the mirror stage.
    pub g: Vec<Vec<f32>>,
}

impl Params {
    /// The same shape, all zeros.
    pub fn zeros_like(&self) -> Params {
        Params {
            light: [0.0; SH_COUNT],
            chroma: [0.0; 3],
            albedo: vec![[0.0; 3]; self.albedo.len()],
            k: vec![0.0; self.k.len()],
            g: self.g.iter().map(|g| vec![0.0; g.len()]).collect(),
        }
    }
}

/// The weights of the three terms (`data` is 1 in the objective; the others are `λ_NN`, `λ_OSP`, or 0 when a
/// term is switched off).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    /// Weight of `E0`.
    pub data: f64,
    /// `λ_NN`.
    pub nn: f64,
    /// `λ_OSP`.
    pub osp: f64,
}

/// The terms of the objective at one point (unweighted), and the weighted total.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EnergyTerms {
    /// `data · E0 + λ_NN · E_NN + λ_OSP · E_OSP`.
    pub total: f64,
    /// `E0`.
    pub data: f64,
    /// `E_NN`.
    pub nn: f64,
    /// `E_OSP`.
    pub osp: f64,
}

/// Everything fixed during the optimisation: geometry, observations and the sphere directions of `E_NN`.
#[derive(Debug, Clone)]
pub struct Problem {
    /// Mesh vertex positions (world frame).
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals.
    pub normals: Vec<[f32; 3]>,
    /// The usable samples of every view.
    pub views: Vec<ViewSamples>,
    /// SH basis at the Fibonacci directions of `E_NN` (eq. 17).
    pub sphere_basis: Vec<[f64; SH_COUNT]>,
    /// Number of vertices (kept when [`Problem::release_geometry`] frees the positions and normals).
    vertices: usize,
    /// Usable samples handed over by [`Problem::take_views`], still counted by [`Problem::usable`].
    taken: usize,
}

impl Problem {
    /// A problem with `sphere_directions` Fibonacci directions for the non-negativity of `L` and `s`.
    pub fn new(
        positions: Vec<[f32; 3]>,
        normals: Vec<[f32; 3]>,
        views: Vec<ViewSamples>,
        sphere_directions: usize,
    ) -> Problem {
        let sphere_basis = fibonacci_sphere(sphere_directions)
            .into_iter()
            .map(sh_basis)
            .collect();
        Problem {
            vertices: positions.len(),
            taken: 0,
            positions,
            normals,
            views,
            sphere_basis,
        }
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.vertices
    }

    /// Frees the positions and normals, keeping the vertex count: for the robust stage, whose rounds need
    /// only the samples (at 24 Mpixel the subdivided mesh's geometry is 0.8 GB). The energies of
    /// [`crate::energy`] need the geometry and must not be evaluated afterwards.
    pub fn release_geometry(&mut self) {
        self.positions = Vec::new();
        self.normals = Vec::new();
    }

    /// `Σ_j |Ω_j|`, the number of pixels in the data terms (those handed over by [`Problem::take_views`]
    /// included).
    pub fn usable(&self) -> usize {
        self.taken + self.views.iter().map(|v| v.len()).sum::<usize>()
    }

    /// Hands every view's samples over, keeping their count in [`Problem::usable`]: once stage 1's moments
    /// are gathered ([`crate::moments::Moments::from_problem`]), its fast optimiser needs only the geometry
    /// and that count, and the samples can become the robust stage's fine problem while it runs. The
    /// per-pixel energies of [`crate::energy`] must not be evaluated afterwards.
    pub fn take_views(&mut self) -> Vec<ViewSamples> {
        let views = std::mem::take(&mut self.views);
        self.taken += views.iter().map(|v| v.len()).sum::<usize>();
        views
    }
}

/// Buffers reused by every evaluation (no per-iteration allocation of per-vertex or per-pixel arrays).
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    /// `s(n_v)` per vertex.
    pub shading: Vec<f64>,
    /// `d_v` per vertex.
    pub diffuse: Vec<[f64; 3]>,
    /// `σ_vj = k_v L(ω_vj)` per vertex, for the view in hand.
    pub sigma: Vec<f64>,
    /// Per vertex, for the view in hand: `∂/∂d_v` (3) and `∂/∂σ_vj`.
    acc: Vec<[f64; 4]>,
    /// `∂/∂d_v` summed over views.
    grad_d: Vec<[f64; 3]>,
    /// Chunk buffers of the ordered scatter.
    partials: Vec<[f64; 4]>,
    /// Per view, the SH basis at the mirror direction of every vertex it sees (mirror stage; built on the
    /// first evaluation: the geometry is fixed during a stage, so eq. 9's directions are too).
    mirror: Vec<MirrorBasis>,
}

/// `Y(ω_vj)` for the vertices one view sees (eq. 9), in vertex order, found by the rank of `v` in the
/// view's seen-bitset.
#[derive(Debug, Clone, Default)]
struct MirrorBasis {
    /// Seen vertices before each 64-bit word of the bitset.
    rank: Vec<u32>,
    /// The basis of each seen vertex, in increasing vertex order.
    basis: Vec<[f64; SH_COUNT]>,
}

impl MirrorBasis {
    fn for_view(problem: &Problem, view: &ViewSamples) -> MirrorBasis {
        let mut rank = Vec::with_capacity(view.seen.len());
        let mut ids = Vec::new();
        for (w, &word) in view.seen.iter().enumerate() {
            rank.push(ids.len() as u32);
            let mut bits = word;
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                ids.push(w * 64 + b);
                bits &= bits - 1;
            }
        }
        let basis = ids
            .par_iter()
            .with_min_len(1024)
            .map(|&v| {
                sh_basis(vertex_mirror_direction(
                    problem.positions[v],
                    problem.normals[v],
                    view.centre,
                ))
            })
            .collect();
        MirrorBasis { rank, basis }
    }

    /// The basis of vertex `v`, which the view must see.
    fn get(&self, seen: &[u64], v: usize) -> &[f64; SH_COUNT] {
        let (w, b) = (v / 64, v % 64);
        let below = (seen[w] & ((1u64 << b) - 1)).count_ones();
        &self.basis[(self.rank[w] + below) as usize]
    }
}

impl Scratch {
    /// Buffers sized for `problem`.
    pub fn new(problem: &Problem) -> Scratch {
        let v = problem.vertex_count();
        Scratch {
            shading: vec![0.0; v],
            diffuse: vec![[0.0; 3]; v],
            sigma: vec![0.0; v],
            acc: vec![[0.0; 4]; v],
            grad_d: vec![[0.0; 3]; v],
            partials: Vec::new(),
            mirror: Vec::new(),
        }
    }
}

/// Per vertex the shading `s(n_v)` and the diffuse radiance `d_v = a_v ⊙ C s(n_v)` (eq. 5, 7).
pub(crate) fn diffuse_radiance(problem: &Problem, params: &Params) -> (Vec<f64>, Vec<[f64; 3]>) {
    let v = problem.vertex_count();
    let (mut shading, mut diffuse) = (vec![0.0; v], vec![[0.0; 3]; v]);
    diffuse_from_params(
        &problem.normals,
        &params.light,
        &params.chroma,
        &params.albedo,
        &mut shading,
        &mut diffuse,
    );
    (shading, diffuse)
}

/// `⟨a, b⟩` of two RGB triples.
pub(crate) use crate::vec3::dot as dot3;

/// The objective's terms at `params`, and its gradient written into `grad` (which must have the shape of
/// `params`: `k` per vertex for [`ReflectionModel::Mirror`], `g` per sample for
/// [`ReflectionModel::Dichromatic`]).
pub fn energy_and_gradient(
    problem: &Problem,
    model: ReflectionModel,
    params: &Params,
    weights: Weights,
    scratch: &mut Scratch,
    grad: &mut Params,
) -> EnergyTerms {
    let mirror = model == ReflectionModel::Mirror;
    if mirror && scratch.mirror.len() != problem.views.len() {
        scratch.mirror = problem
            .views
            .iter()
            .map(|view| MirrorBasis::for_view(problem, view))
            .collect();
    }
    let Scratch {
        shading,
        diffuse,
        sigma,
        acc,
        grad_d,
        partials,
        mirror: mirror_basis,
    } = scratch;
    diffuse_from_params(
        &problem.normals,
        &params.light,
        &params.chroma,
        &params.albedo,
        shading,
        diffuse,
    );
    grad_d.par_iter_mut().for_each(|x| *x = [0.0; 3]);
    grad.k.par_iter_mut().for_each(|x| *x = 0.0);

    let usable = problem.usable();
    let inv_n = if usable > 0 { 1.0 / usable as f64 } else { 0.0 };
    let chroma = params.chroma;
    let cc = dot3(chroma, chroma);
    // ∂E0/∂D = a0 r, ∂E0/∂G = a0 ⟨r, C⟩; ∂E_OSP/∂D = −b0 q.
    let a0 = weights.data * 2.0 * inv_n / 3.0;
    let b0 = weights.osp * 2.0 * inv_n;
    let osp_c = weights.osp * inv_n;
    let g_nn = weights.nn * 2.0 * inv_n;

    // [E0 sum, E_OSP sum, Σ min(0,g)², ∂/∂C (3)] over pixels; ∂/∂L from the mirror specular.
    let mut pixel_sums = [0.0f64; 6];
    let mut dlight = [0.0f64; SH_COUNT];
    for (j, view) in problem.views.iter().enumerate() {
        if view.is_empty() {
            continue;
        }
        if mirror {
            // σ_vj = k_v L(ω_vj) (eq. 8), 0 for the vertices the view does not see.
            let basis = &mirror_basis[j];
            let (light, k) = (&params.light, &params.k);
            sigma.par_iter_mut().enumerate().for_each(|(v, o)| {
                *o = if view.is_seen(v) {
                    k[v] * dot9(light, basis.get(&view.seen, v))
                } else {
                    0.0
                };
            });
        }
        acc.par_iter_mut().for_each(|x| *x = [0.0; 4]);
        let g_in: &[f32] = if mirror { &[] } else { &params.g[j] };
        let per_sample = if mirror {
            None
        } else {
            Some(grad.g[j].as_mut_slice())
        };
        let diffuse: &[[f64; 3]] = diffuse;
        let sigma: &[f64] = sigma;
        scatter_to_vertices(
            view,
            partials,
            per_sample,
            acc,
            |c, local, mut out| {
                let table = view.chunk_table(c);
                let mut e = [0.0f64; 6];
                for (i, s) in view.chunk_range(c).enumerate() {
                    let corner = view.corner[s];
                    let w = view.weights(s);
                    let ids = corner.map(|l| table[l as usize] as usize);
                    let mut d = [0.0; 3];
                    for t in 0..3 {
                        let dv = diffuse[ids[t]];
                        for ch in 0..3 {
                            d[ch] += w[t] * dv[ch];
                        }
                    }
                    let g = if mirror {
                        w[0] * sigma[ids[0]] + w[1] * sigma[ids[1]] + w[2] * sigma[ids[2]]
                    } else {
                        f64::from(g_in[s])
                    };
                    let obs = widen(view.rgb(s));
                    let r = [0, 1, 2].map(|ch| d[ch] + g * chroma[ch] - obs[ch]);
                    let u = [0, 1, 2].map(|ch| obs[ch] - d[ch]);
                    let cu = dot3(chroma, u);
                    let q = if cc > 0.0 {
                        [0, 1, 2].map(|ch| u[ch] - chroma[ch] * cu / cc)
                    } else {
                        u
                    };
                    e[0] += dot3(r, r);
                    e[1] += dot3(q, q);
                    let gd = [0, 1, 2].map(|ch| a0 * r[ch] - b0 * q[ch]);
                    let gg = a0 * dot3(r, chroma);
                    for ch in 0..3 {
                        e[3 + ch] += a0 * g * r[ch];
                        if cc > 0.0 {
                            e[3 + ch] += osp_c
                                * (-2.0 * cu * u[ch] / cc + 2.0 * cu * cu * chroma[ch] / (cc * cc));
                        }
                    }
                    for t in 0..3 {
                        let slot = &mut local[corner[t] as usize];
                        for ch in 0..3 {
                            slot[ch] += w[t] * gd[ch];
                        }
                        slot[3] += w[t] * gg;
                    }
                    if let Some(out) = out.as_deref_mut() {
                        let neg = g.min(0.0);
                        e[2] += neg * neg;
                        out[i] = (gg + g_nn * neg) as f32;
                    }
                }
                e
            },
            |e| add_into(&mut pixel_sums, &e),
        );

        // Fold this view's ∂/∂d_v into the total, and take ∂/∂σ_vj back to k_v and L (eq. 8).
        let light = &params.light;
        let k = &params.k;
        let acc: &[[f64; 4]] = acc;
        if mirror {
            let parts: Vec<[f64; SH_COUNT]> = grad_d
                .par_chunks_mut(VERTEX_CHUNK)
                .zip(grad.k.par_chunks_mut(VERTEX_CHUNK))
                .zip(acc.par_chunks(VERTEX_CHUNK))
                .enumerate()
                .map(|(b, ((gd, gk), ac))| {
                    let mut dl = [0.0; SH_COUNT];
                    for i in 0..gd.len() {
                        let v = b * VERTEX_CHUNK + i;
                        for ch in 0..3 {
                            gd[i][ch] += ac[i][ch];
                        }
                        let ds = ac[i][3];
                        if ds != 0.0 && view.is_seen(v) {
                            let y = mirror_basis[j].get(&view.seen, v);
                            gk[i] += ds * dot9(light, y);
                            for m in 0..SH_COUNT {
                                dl[m] += ds * k[v] * y[m];
                            }
                        }
                    }
                    dl
                })
                .collect();
            for p in &parts {
                add_into(&mut dlight, p);
            }
        } else {
            grad_d
                .par_iter_mut()
                .zip(acc.par_iter())
                .for_each(|(gd, ac)| {
                    for ch in 0..3 {
                        gd[ch] += ac[ch];
                    }
                });
        }
    }

    let sums = PixelSums {
        e0: pixel_sums[0],
        osp: pixel_sums[1],
        g_nn: pixel_sums[2],
        dchroma: [pixel_sums[3], pixel_sums[4], pixel_sums[5]],
        dlight,
    };
    let shading: &[f64] = shading;
    let grad_d: &[[f64; 3]] = grad_d;
    vertex_terms(
        problem, model, params, weights, shading, grad_d, &sums, grad,
    )
}

/// What the per-pixel part of an evaluation gathered (sums over every view and sample of Ω_j), for
/// [`vertex_terms`]: the raw sums of `‖r‖²` (E0) and `‖P(I − D)‖²` (E_OSP) and of `min(0, g)²`, and the
/// weighted gradient parts for `C` and `L` that do not go through `d_v`.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PixelSums {
    pub e0: f64,
    pub osp: f64,
    pub g_nn: f64,
    pub dchroma: [f64; 3],
    pub dlight: [f64; SH_COUNT],
}

/// The part of an evaluation that no longer needs the pixels: `∂/∂d_v` (in `grad_d`, summed over views)
/// taken back to `a`, `C` and `L` through `d_v = a_v ⊙ C s(n_v)` (eq. 5, 7), the non-negativity terms of
/// `a`, `k` and of `L` and `s` on the sphere (eq. 17-19), and the weighted total. `grad.k` already holds
/// the data part of `∂/∂k`. Shared by the per-pixel evaluation and the one from moments.
#[allow(clippy::too_many_arguments)]
pub(crate) fn vertex_terms(
    problem: &Problem,
    model: ReflectionModel,
    params: &Params,
    weights: Weights,
    shading: &[f64],
    grad_d: &[[f64; 3]],
    sums: &PixelSums,
    grad: &mut Params,
) -> EnergyTerms {
    let mirror = model == ReflectionModel::Mirror;
    let vertex_count = problem.vertex_count();
    let usable = problem.usable();
    let inv_n = if usable > 0 { 1.0 / usable as f64 } else { 0.0 };
    let inv_v = if vertex_count > 0 {
        1.0 / vertex_count as f64
    } else {
        0.0
    };
    let chroma = params.chroma;
    let dlight = sums.dlight;
    let pixel_sums = [
        sums.e0,
        sums.osp,
        sums.g_nn,
        sums.dchroma[0],
        sums.dchroma[1],
        sums.dchroma[2],
    ];
    // Per vertex: d_v = a_v ⊙ C s(n_v) back to a, C and L; the non-negativity of a.
    let a_nn = weights.nn * 2.0 * inv_v;
    let factors = shading_factors();
    let parts: Vec<[f64; SH_COUNT + 4]> = grad
        .albedo
        .par_chunks_mut(VERTEX_CHUNK)
        .zip(grad_d.par_chunks(VERTEX_CHUNK))
        .enumerate()
        .map(|(b, (ga, gd))| {
            let mut out = [0.0; SH_COUNT + 4];
            for i in 0..ga.len() {
                let v = b * VERTEX_CHUNK + i;
                let a = params.albedo[v];
                let s = shading[v];
                let mut ds = 0.0;
                for ch in 0..3 {
                    let neg = a[ch].min(0.0);
                    ga[i][ch] = gd[i][ch] * chroma[ch] * s + a_nn * neg;
                    out[SH_COUNT + ch] += gd[i][ch] * a[ch] * s;
                    out[SH_COUNT + 3] += neg * neg;
                    ds += gd[i][ch] * a[ch] * chroma[ch];
                }
                if ds != 0.0 {
                    let y = sh_basis(widen(problem.normals[v]));
                    for m in 0..SH_COUNT {
                        out[m] += ds * factors[m] * y[m];
                    }
                }
            }
            out
        })
        .collect();
    let mut vertex_sums = [0.0; SH_COUNT + 4];
    for p in &parts {
        add_into(&mut vertex_sums, p);
    }

    // The non-negativity of k (mirror stage).
    let k_parts: Vec<f64> = grad
        .k
        .par_chunks_mut(VERTEX_CHUNK)
        .zip(params.k.par_chunks(VERTEX_CHUNK))
        .map(|(gk, k)| {
            let mut e = 0.0;
            for (g, &kv) in gk.iter_mut().zip(k) {
                let neg = kv.min(0.0);
                *g += a_nn * neg;
                e += neg * neg;
            }
            e
        })
        .collect();
    let k_nn: f64 = k_parts.iter().sum();

    // The non-negativity of L and s over the whole sphere (eq. 17).
    let dirs = problem.sphere_basis.len();
    let light = &params.light;
    let sphere = sum_over_chunks(dirs, VERTEX_CHUNK, |range| {
        let mut out = [0.0; SH_COUNT + 2];
        for y in &problem.sphere_basis[range] {
            let l = dot9(light, y).min(0.0);
            let s = shading_from_basis(light, y).min(0.0);
            out[SH_COUNT] += l * l;
            out[SH_COUNT + 1] += s * s;
            for m in 0..SH_COUNT {
                out[m] += (l + s * factors[m]) * y[m];
            }
        }
        out
    });
    let inv_m = if dirs > 0 { 1.0 / dirs as f64 } else { 0.0 };

    for m in 0..SH_COUNT {
        grad.light[m] = dlight[m] + vertex_sums[m] + weights.nn * 2.0 * inv_m * sphere[m];
    }
    for ch in 0..3 {
        grad.chroma[ch] = pixel_sums[3 + ch] + vertex_sums[SH_COUNT + ch];
    }

    let data = pixel_sums[0] * inv_n / 3.0;
    let osp = pixel_sums[1] * inv_n;
    let mut nn = (sphere[SH_COUNT] + sphere[SH_COUNT + 1]) * inv_m
        + (vertex_sums[SH_COUNT + 3] + k_nn) * inv_v;
    if !mirror {
        nn += pixel_sums[2] * inv_n;
    }
    EnergyTerms {
        total: weights.data * data + weights.nn * nn + weights.osp * osp,
        data,
        nn,
        osp,
    }
}

/// The objective's terms at `params` (the gradient is computed and dropped; for tests and reports).
pub fn energy(
    problem: &Problem,
    model: ReflectionModel,
    params: &Params,
    weights: Weights,
    scratch: &mut Scratch,
) -> EnergyTerms {
    let mut grad = params.zeros_like();
    energy_and_gradient(problem, model, params, weights, scratch, &mut grad)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::test_scene::{random_light, small_problem, Rng};

    fn random_params(problem: &Problem, model: ReflectionModel, rng: &mut Rng) -> Params {
        let v = problem.vertex_count();
        let light = random_light(rng, 0.8);
        Params {
            light,
            chroma: [
                rng.range(0.3, 1.0),
                rng.range(0.3, 1.0),
                rng.range(0.3, 1.0),
            ],
            albedo: (0..v)
                .map(|_| {
                    [
                        rng.range(-0.3, 1.0),
                        rng.range(-0.3, 1.0),
                        rng.range(-0.3, 1.0),
                    ]
                })
                .collect(),
            k: match model {
                ReflectionModel::Mirror => (0..v).map(|_| rng.range(-0.3, 1.0)).collect(),
                ReflectionModel::Dichromatic => Vec::new(),
            },
            g: match model {
                ReflectionModel::Mirror => Vec::new(),
                // Multiples of 2^-8, so g ± 2^-12 is exact in f32.
                ReflectionModel::Dichromatic => problem
                    .views
                    .iter()
                    .map(|view| {
                        (0..view.len())
                            .map(|_| (rng.range(-64.0, 256.0).round() / 256.0) as f32)
                            .collect()
                    })
                    .collect(),
            },
        }
    }

    /// Which scalar of the parameter vector a check perturbs.
    #[derive(Debug, Clone, Copy)]
    enum Coord {
        Light(usize),
        Chroma(usize),
        Albedo(usize, usize),
        K(usize),
        G(usize, usize),
    }

    fn get(p: &Params, c: Coord) -> f64 {
        match c {
            Coord::Light(i) => p.light[i],
            Coord::Chroma(i) => p.chroma[i],
            Coord::Albedo(v, ch) => p.albedo[v][ch],
            Coord::K(v) => p.k[v],
            Coord::G(j, s) => f64::from(p.g[j][s]),
        }
    }

    fn set(p: &mut Params, c: Coord, x: f64) {
        match c {
            Coord::Light(i) => p.light[i] = x,
            Coord::Chroma(i) => p.chroma[i] = x,
            Coord::Albedo(v, ch) => p.albedo[v][ch] = x,
            Coord::K(v) => p.k[v] = x,
            Coord::G(j, s) => p.g[j][s] = x as f32,
        }
    }

    fn check_gradient(model: ReflectionModel, weights: Weights, seed: u64) {
        let problem = small_problem(seed);
        let mut rng = Rng::new(seed ^ 0x5eed);
        let params = random_params(&problem, model, &mut rng);
        let mut scratch = Scratch::new(&problem);
        let mut grad = params.zeros_like();
        energy_and_gradient(&problem, model, &params, weights, &mut scratch, &mut grad);

        let v = problem.vertex_count();
        let mut coords: Vec<Coord> = (0..SH_COUNT).map(Coord::Light).collect();
        coords.extend((0..3).map(Coord::Chroma));
        // Vertices seen by the first view (so the data terms reach them), and one it may not see.
        let seen: Vec<usize> = (0..v).filter(|&i| problem.views[0].is_seen(i)).collect();
        assert!(seen.len() > 10);
        for &i in seen
            .iter()
            .step_by(seen.len() / 6)
            .take(6)
            .chain([&(v - 1)])
        {
            coords.extend((0..3).map(|ch| Coord::Albedo(i, ch)));
            if model == ReflectionModel::Mirror {
                coords.push(Coord::K(i));
            }
        }
        if model == ReflectionModel::Dichromatic {
            for (j, view) in problem.views.iter().enumerate() {
                for s in (0..view.len()).step_by(view.len() / 5 + 1) {
                    coords.push(Coord::G(j, s));
                }
            }
        }
        let mut worst = 0.0f64;
        for c in coords {
            let x = get(&params, c);
            let h = match c {
                Coord::G(..) => 1.0 / 4096.0,
                _ => 1e-6,
            };
            let mut p = params.clone();
            set(&mut p, c, x + h);
            let ep = energy(&problem, model, &p, weights, &mut scratch).total;
            set(&mut p, c, x - h);
            let em = energy(&problem, model, &p, weights, &mut scratch).total;
            let fd = (ep - em) / (2.0 * h);
            let an = get(&grad, c);
            // Relative error, with a floor far below any gradient that matters at these sizes.
            let scale = an.abs().max(fd.abs()).max(1e-7);
            let rel = (an - fd).abs() / scale;
            worst = worst.max(rel);
            assert!(
                rel < 1e-4,
                "{model:?} {weights:?} {c:?}: analytic {an:e}, central difference {fd:e} (rel {rel:e})"
            );
        }
        assert!(worst < 1e-4);
    }

    const TERMS: [Weights; 4] = [
        Weights {
            data: 1.0,
            nn: 0.0,
            osp: 0.0,
        },
        Weights {
            data: 0.0,
            nn: 1.0,
            osp: 0.0,
        },
        Weights {
            data: 0.0,
            nn: 0.0,
            osp: 1.0,
        },
        Weights {
            data: 1.0,
            nn: 10.0,
            osp: 1.0,
        },
    ];

    #[test]
    fn mirror_gradient_matches_central_differences() {
        for (i, w) in TERMS.iter().enumerate() {
            check_gradient(ReflectionModel::Mirror, *w, 11 + i as u64);
        }
    }

    #[test]
    fn dichromatic_gradient_matches_central_differences() {
        for (i, w) in TERMS.iter().enumerate() {
            check_gradient(ReflectionModel::Dichromatic, *w, 23 + i as u64);
        }
    }

    #[test]
    fn energies_match_a_direct_evaluation() {
        let problem = small_problem(5);
        let mut rng = Rng::new(99);
        let params = random_params(&problem, ReflectionModel::Mirror, &mut rng);
        let w = Weights {
            data: 1.0,
            nn: 10.0,
            osp: 1.0,
        };
        let mut scratch = Scratch::new(&problem);
        let e = energy(&problem, ReflectionModel::Mirror, &params, w, &mut scratch);

        // Straight from the definitions, one pixel at a time.
        let c = params.chroma;
        let cc = dot3(c, c);
        let (mut e0, mut eo, mut n) = (0.0, 0.0, 0usize);
        for view in &problem.views {
            for s in 0..view.len() {
                let ids = view.vertex_ids(s);
                let wts = view.weights(s);
                let mut d = [0.0; 3];
                let mut g = 0.0;
                for t in 0..3 {
                    let v = ids[t] as usize;
                    let nv = widen(problem.normals[v]);
                    let sv = crate::sh::shading(&params.light, nv);
                    let omega = vertex_mirror_direction(
                        problem.positions[v],
                        problem.normals[v],
                        view.centre,
                    );
                    g += wts[t] * params.k[v] * crate::sh::radiance(&params.light, omega);
                    for ch in 0..3 {
                        d[ch] += wts[t] * params.albedo[v][ch] * c[ch] * sv;
                    }
                }
                let obs = widen(view.rgb(s));
                for ch in 0..3 {
                    e0 += (d[ch] + g * c[ch] - obs[ch]).powi(2);
                }
                let u = [0, 1, 2].map(|ch| obs[ch] - d[ch]);
                let cu = dot3(c, u);
                eo += (0..3)
                    .map(|ch| (u[ch] - c[ch] * cu / cc).powi(2))
                    .sum::<f64>();
                n += 1;
            }
        }
        let e0 = e0 / (3 * n) as f64;
        let eo = eo / n as f64;
        let m = problem.sphere_basis.len() as f64;
        let sphere: f64 = problem
            .sphere_basis
            .iter()
            .map(|y| {
                dot9(&params.light, y).min(0.0).powi(2)
                    + shading_from_basis(&params.light, y).min(0.0).powi(2)
            })
            .sum::<f64>()
            / m;
        let vert: f64 = (0..problem.vertex_count())
            .map(|v| {
                params.albedo[v]
                    .iter()
                    .map(|a| a.min(0.0).powi(2))
                    .sum::<f64>()
                    + params.k[v].min(0.0).powi(2)
            })
            .sum::<f64>()
            / problem.vertex_count() as f64;
        assert!((e.data - e0).abs() < 1e-12 * e0.max(1.0));
        assert!((e.osp - eo).abs() < 1e-12 * eo.max(1.0));
        assert!((e.nn - (sphere + vert)).abs() < 1e-12);
        assert!((e.total - (e0 + 10.0 * (sphere + vert) + eo)).abs() < 1e-11);
        assert!(e.nn > 0.0 && e.data > 0.0 && e.osp > 0.0);
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let problem = small_problem(7);
        for model in [ReflectionModel::Mirror, ReflectionModel::Dichromatic] {
            let mut rng = Rng::new(3);
            let params = random_params(&problem, model, &mut rng);
            let w = Weights {
                data: 1.0,
                nn: 10.0,
                osp: 1.0,
            };
            let run = |threads: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| {
                        let mut scratch = Scratch::new(&problem);
                        let mut grad = params.zeros_like();
                        let e = energy_and_gradient(
                            &problem,
                            model,
                            &params,
                            w,
                            &mut scratch,
                            &mut grad,
                        );
                        (e, grad)
                    })
            };
            let (e1, g1) = run(1);
            let (e4, g4) = run(4);
            assert_eq!(e1.total.to_bits(), e4.total.to_bits());
            assert_eq!(g1, g4, "{model:?}");
        }
    }
}
