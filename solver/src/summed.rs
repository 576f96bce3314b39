//! The mirror stage's moments summed over the views at a fixed lighting `L`, on the mesh's adjacency: what
//! the fast optimiser ([`crate::block_descent`]) needs for every block but the lighting's.
//!
//! In stage 1 a vertex's model radiance in view `j` is `m_vj = d_v + k_v ℓ_vj C` (eq. 5, 8, 11) with
//! `ℓ_vj = L(ω_vj)`. Expanding the per-view moments ([`crate::moments`]) of eq. (15) + (22), the views only
//! enter through `ℓ_vj`, so at fixed `L` they sum into, per adjacency entry `(v, u)`,
//!
//! `S0_vu = Σ_j G^j_vu`, `S1_vu = Σ_j G^j_vu ℓ_uj`, `T1_vu = Σ_j G^j_vu ℓ_vj`, `S2_vu = Σ_j G^j_vu ℓ_vj ℓ_uj`,
//!
//! and per vertex `B0_v = Σ_j b_vj`, `B1_v = Σ_j ℓ_vj b_vj`, with `S = Σ_j S_j`. Then
//!
//! `Σ_x ‖r‖² = Σ_v ⟨d_v, gm_v − 2 B0_v⟩ + k_v (gk_v − 2 ⟨C, B1_v⟩) + tr S`,
//! `gm_v = Σ_u S0_vu d_u + S1_vu k_u C`, `gk_v = Σ_u T1_vu ⟨C, d_u⟩ + ‖C‖² S2_vu k_u`,
//!
//! with `∂/∂d_v = 2 (gm_v − B0_v)` and `∂/∂k_v = 2 (gk_v − ⟨C, B1_v⟩)`; E_OSP's
//! `U = S − Σ_v (B0_v d_vᵀ + d_v B0_vᵀ) + Σ_vu S0_vu d_v d_uᵀ`. So the objective, its gradient in
//! `(a, k)`, the `(a, k)` Hessian and the chromaticity's sums cost the mesh's edges once, not once per view
//! that sees them (at the paper size about five times fewer entries, and no gather and scatter through each
//! view's numbering). Only a change of `L` needs the views again: [`SummedMoments::from_moments`](crate::summed::SummedMoments::from_moments).

use rayon::prelude::*;

use crate::energy::dot3;
use crate::moments::{project_off, Moments};
use crate::reduce::{sum_over_chunks, VERTEX_CHUNK};

/// A block of vertices from its first, with its adjacency entries' sums and its `B0`, `B1`.
type VertexBlock<'s> = (
    usize,
    &'s mut [[f64; 4]],
    &'s mut [[f64; 3]],
    &'s mut [[f64; 3]],
);

/// The views' moments summed at one lighting.
#[derive(Debug, Clone)]
pub struct SummedMoments<'a> {
    row_start: &'a [usize],
    col: &'a [u32],
    /// `[S0, S1, T1, S2]` per adjacency entry.
    sums: Vec<[f64; 4]>,
    /// `B0_v`, per vertex.
    b0: Vec<[f64; 3]>,
    /// `B1_v`, per vertex.
    b1: Vec<[f64; 3]>,
    /// `S = Σ_j S_j`.
    second: [[f64; 3]; 3],
}

/// The raw data sums of an evaluation and their gradients.
#[derive(Debug, Clone)]
pub struct DataTerms {
    /// `Σ_x ‖r‖²` over the usable pixels of all views (E0 before its `1 / 3N`).
    pub e0: f64,
    /// `Σ_x ‖P (I − D)‖²` (E_OSP before its `1 / N`).
    pub osp: f64,
    /// `∂/∂d_v` of `a0/2 · e0 + b0/2 · osp`, per vertex.
    pub grad_d: Vec<[f64; 3]>,
    /// `∂/∂k_v` of `a0/2 · e0`, per vertex.
    pub grad_k: Vec<f64>,
}

/// What the chromaticity block needs ([`crate::block_descent`]): `β = Σ σ (G d − b)`, `α = Σ σ (G σ)` and
/// `U = Σ_x (I − D)(I − D)ᵀ`, summed over the views.
#[derive(Debug, Clone, Copy)]
pub struct ChromaSums {
    /// `β`.
    pub beta: [f64; 3],
    /// `α`.
    pub alpha: f64,
    /// `U`.
    pub residual: [[f64; 3]; 3],
}

impl<'a> SummedMoments<'a> {
    /// Sums `moments` at the per-view mirror radiances `mirror[j][l] = ℓ_lj` (local order of each view), in
    /// parallel over blocks of vertices; every entry adds its views in view order, so the sums do not
    /// depend on the number of threads.
    pub fn from_moments(moments: &'a Moments, mirror: &[Vec<f64>]) -> SummedMoments<'a> {
        let row_start = &moments.row_start[..];
        let vertex_count = row_start.len().saturating_sub(1);
        let mut sums = vec![[0.0; 4]; moments.col.len()];
        let mut b0 = vec![[0.0; 3]; vertex_count];
        let mut b1 = vec![[0.0; 3]; vertex_count];
        let mut blocks: Vec<VertexBlock<'_>> = Vec::new();
        let (mut rest, mut rest0, mut rest1) = (&mut sums[..], &mut b0[..], &mut b1[..]);
        for v0 in (0..vertex_count).step_by(VERTEX_CHUNK) {
            let v1 = (v0 + VERTEX_CHUNK).min(vertex_count);
            let (block, tail) = rest.split_at_mut(row_start[v1] - row_start[v0]);
            let (block0, tail0) = rest0.split_at_mut(v1 - v0);
            let (block1, tail1) = rest1.split_at_mut(v1 - v0);
            blocks.push((v0, block, block0, block1));
            (rest, rest0, rest1) = (tail, tail0, tail1);
        }
        blocks
            .into_par_iter()
            .for_each(|(v0, block, block0, block1)| {
                let v1 = (v0 + VERTEX_CHUNK).min(vertex_count);
                let offset = row_start[v0];
                for (vm, lj) in moments.views.iter().zip(mirror) {
                    let lo = vm.vertices.partition_point(|&v| (v as usize) < v0);
                    let hi = vm.vertices.partition_point(|&v| (v as usize) < v1);
                    for l in lo..hi {
                        let ll = lj[l];
                        let v = vm.vertices[l] as usize - v0;
                        for c in 0..3 {
                            block0[v][c] += vm.b[l][c];
                            block1[v][c] += ll * vm.b[l][c];
                        }
                        for e in vm.row_start[l]..vm.row_start[l + 1] {
                            let g = vm.pair[e];
                            let lu = lj[vm.col[e] as usize];
                            let s = &mut block[vm.global[e] as usize - offset];
                            s[0] += g;
                            s[1] += g * lu;
                            s[2] += g * ll;
                            s[3] += g * ll * lu;
                        }
                    }
                }
            });
        let mut second = [[0.0; 3]; 3];
        for vm in &moments.views {
            for (row, view_row) in second.iter_mut().zip(&vm.second) {
                for (x, y) in row.iter_mut().zip(view_row) {
                    *x += y;
                }
            }
        }
        SummedMoments {
            row_start,
            col: &moments.col,
            sums,
            b0,
            b1,
            second,
        }
    }

    fn vertex_count(&self) -> usize {
        self.row_start.len().saturating_sub(1)
    }

    /// The data terms at the diffuse radiance `d`, specular weights `k` and chromaticity `C`, with their
    /// gradients weighted by E0's `a0 = 2 w / 3N` and E_OSP's `b0 = 2 λ_OSP / N`.
    pub fn data_terms(
        &self,
        d: &[[f64; 3]],
        k: &[f64],
        chroma: [f64; 3],
        a0: f64,
        b0: f64,
    ) -> DataTerms {
        let cc = dot3(chroma, chroma);
        // Per vertex: gm (3), gk, G d (3), and the vertex's shares of e0 and of U.
        let per_vertex: Vec<([f64; 3], f64, [f64; 3])> = (0..self.vertex_count())
            .into_par_iter()
            .with_min_len(VERTEX_CHUNK)
            .map(|v| {
                let (mut gd, mut s1k, mut gk) = ([0.0; 3], 0.0, 0.0);
                for e in self.row_start[v]..self.row_start[v + 1] {
                    let [s0, s1, t1, s2] = self.sums[e];
                    let u = self.col[e] as usize;
                    let du = d[u];
                    for c in 0..3 {
                        gd[c] += s0 * du[c];
                    }
                    s1k += s1 * k[u];
                    gk += t1 * dot3(chroma, du) + cc * s2 * k[u];
                }
                let gm = [0, 1, 2].map(|c| gd[c] + s1k * chroma[c]);
                (gm, gk, gd)
            })
            .collect();
        let n = self.vertex_count();
        let parts = sum_over_chunks(n, VERTEX_CHUNK, |range| {
            let mut out = [0.0; 10];
            for v in range {
                let (gm, gk, gd) = &per_vertex[v];
                let (dv, b0v) = (d[v], self.b0[v]);
                out[0] += dot3(dv, [0, 1, 2].map(|c| gm[c] - 2.0 * b0v[c]))
                    + k[v] * (gk - 2.0 * dot3(chroma, self.b1[v]));
                for r in 0..3 {
                    for c in 0..3 {
                        out[1 + 3 * r + c] += -b0v[r] * dv[c] - dv[r] * b0v[c] + dv[r] * gd[c];
                    }
                }
            }
            out
        });
        let e0 = parts[0] + self.second[0][0] + self.second[1][1] + self.second[2][2];
        let u: [[f64; 3]; 3] = std::array::from_fn(|r| {
            std::array::from_fn(|c| self.second[r][c] + parts[1 + 3 * r + c])
        });
        let (grad_d, grad_k) = per_vertex
            .par_iter()
            .enumerate()
            .with_min_len(VERTEX_CHUNK)
            .map(|(v, (gm, gk, gd))| {
                let b0v = self.b0[v];
                let rd = project_off(chroma, [0, 1, 2].map(|c| gd[c] - b0v[c]));
                let grad = [0, 1, 2].map(|c| a0 * (gm[c] - b0v[c]) + b0 * rd[c]);
                (grad, a0 * (gk - dot3(chroma, self.b1[v])))
            })
            .unzip();
        DataTerms {
            e0,
            osp: osp_from_residual(&u, chroma),
            grad_d,
            grad_k,
        }
    }

    /// The chromaticity block's sums at `d`, `k` (see [`ChromaSums`]).
    pub fn chroma_sums(&self, d: &[[f64; 3]], k: &[f64]) -> ChromaSums {
        let parts = sum_over_chunks(self.vertex_count(), VERTEX_CHUNK, |range| {
            let mut out = [0.0; 13];
            for v in range {
                let (mut gd, mut td, mut s2k) = ([0.0; 3], [0.0; 3], 0.0);
                for e in self.row_start[v]..self.row_start[v + 1] {
                    let [s0, _, t1, s2] = self.sums[e];
                    let u = self.col[e] as usize;
                    for c in 0..3 {
                        gd[c] += s0 * d[u][c];
                        td[c] += t1 * d[u][c];
                    }
                    s2k += s2 * k[u];
                }
                let (dv, b0v, b1v) = (d[v], self.b0[v], self.b1[v]);
                for c in 0..3 {
                    out[c] += k[v] * (td[c] - b1v[c]);
                }
                out[3] += k[v] * s2k;
                for r in 0..3 {
                    for c in 0..3 {
                        out[4 + 3 * r + c] += -b0v[r] * dv[c] - dv[r] * b0v[c] + dv[r] * gd[c];
                    }
                }
            }
            out
        });
        ChromaSums {
            beta: [parts[0], parts[1], parts[2]],
            alpha: parts[3],
            residual: std::array::from_fn(|r| {
                std::array::from_fn(|c| self.second[r][c] + parts[4 + 3 * r + c])
            }),
        }
    }

    /// The data terms' Hessian in `(a, k)` at the chromaticity `chroma` with `A_v = C s(n_v)` in `factor`.
    pub fn hessian<'s>(
        &'s self,
        factor: &'s [[f64; 3]],
        chroma: [f64; 3],
        a0: f64,
        b0: f64,
    ) -> AlbedoSpecularHessian<'s> {
        let cc = dot3(chroma, chroma);
        let project = std::array::from_fn(|r| {
            std::array::from_fn(|c| {
                f64::from(u8::from(r == c))
                    - if cc > 0.0 {
                        chroma[r] * chroma[c] / cc
                    } else {
                        0.0
                    }
            })
        });
        AlbedoSpecularHessian {
            summed: self,
            factor,
            chroma,
            project,
            a0,
            b0,
        }
    }
}

/// `Σ‖P(I − D)‖² = tr U − Cᵀ U C / ‖C‖²` (eq. 22 before its `1 / N`).
pub(crate) fn osp_from_residual(u: &[[f64; 3]; 3], chroma: [f64; 3]) -> f64 {
    let cc = dot3(chroma, chroma);
    let tr = u[0][0] + u[1][1] + u[2][2];
    if cc > 0.0 {
        let uc = [0, 1, 2].map(|r| dot3(u[r], chroma));
        tr - dot3(chroma, uc) / cc
    } else {
        tr
    }
}

/// The summed Hessian of the data terms in `(a, k)` (4 unknowns per vertex, `a` first) at fixed `L, C`.
///
/// With `δd_u = A_u ⊙ δa_u`: `(H δ)_v[c] = A_v[c] Σ_u (S0_vu (a0 δd_u + b0 P δd_u)[c] + a0 C[c] S1_vu δk_u)`
/// and `(H δ)_v[k] = a0 Σ_u (T1_vu ⟨δd_u, C⟩ + ‖C‖² S2_vu δk_u)` (`P C = 0` removes `δk` from E_OSP).
/// The data terms are exactly quadratic in `(a, k)`, so the same product also gives the objective and
/// the gradient of any step exactly (up to rounding).
#[derive(Debug, Clone)]
pub struct AlbedoSpecularHessian<'a> {
    summed: &'a SummedMoments<'a>,
    /// `A_v = C s(n_v)` per vertex.
    factor: &'a [[f64; 3]],
    chroma: [f64; 3],
    /// `P = Id − C Cᵀ / ‖C‖²`.
    project: [[f64; 3]; 3],
    a0: f64,
    b0: f64,
}

impl AlbedoSpecularHessian<'_> {
    /// The exact 4×4 diagonal block of every vertex (the entries of `H` between a vertex's own unknowns).
    pub fn diagonal_blocks(&self) -> Vec<[[f64; 4]; 4]> {
        let cc = dot3(self.chroma, self.chroma);
        (0..self.summed.row_start.len().saturating_sub(1))
            .into_par_iter()
            .with_min_len(VERTEX_CHUNK)
            .map(|v| {
                let row = self.summed.row_start[v]..self.summed.row_start[v + 1];
                let Some(e) = row.clone().find(|&e| self.summed.col[e] as usize == v) else {
                    return [[0.0; 4]; 4];
                };
                let [s0, s1, _, s2] = self.summed.sums[e];
                let av = self.factor[v];
                let mut b = [[0.0; 4]; 4];
                for r in 0..3 {
                    for c in 0..3 {
                        let data = if r == c { self.a0 } else { 0.0 };
                        b[r][c] = s0 * av[r] * av[c] * (data + self.b0 * self.project[r][c]);
                    }
                    let ak = s1 * self.a0 * av[r] * self.chroma[r];
                    b[r][3] = ak;
                    b[3][r] = ak;
                }
                b[3][3] = s2 * self.a0 * cc;
                b
            })
            .collect()
    }

    /// `H x`.
    pub fn product(&self, x: &[[f64; 4]]) -> Vec<[f64; 4]> {
        let (a0, b0, chroma, p) = (self.a0, self.b0, self.chroma, self.project);
        // Per vertex: a0 δd + b0 P δd, ⟨δd, C⟩ and δk.
        let parts: Vec<[f64; 5]> = x
            .par_iter()
            .zip(self.factor.par_iter())
            .with_min_len(VERTEX_CHUNK)
            .map(|(xu, au)| {
                let d = [0, 1, 2].map(|c| au[c] * xu[c]);
                let pd = [0, 1, 2].map(|r| dot3(p[r], d));
                [
                    a0 * d[0] + b0 * pd[0],
                    a0 * d[1] + b0 * pd[1],
                    a0 * d[2] + b0 * pd[2],
                    dot3(d, chroma),
                    xu[3],
                ]
            })
            .collect();
        let cc = dot3(chroma, chroma);
        (0..x.len())
            .into_par_iter()
            .with_min_len(VERTEX_CHUNK)
            .map(|v| {
                let mut acc = [0.0; 5];
                for e in self.summed.row_start[v]..self.summed.row_start[v + 1] {
                    let [s0, s1, t1, s2] = self.summed.sums[e];
                    let q = &parts[self.summed.col[e] as usize];
                    acc[0] += s0 * q[0];
                    acc[1] += s0 * q[1];
                    acc[2] += s0 * q[2];
                    acc[3] += s1 * q[4];
                    acc[4] += t1 * q[3] + cc * s2 * q[4];
                }
                let av = self.factor[v];
                [
                    av[0] * (acc[0] + a0 * chroma[0] * acc[3]),
                    av[1] * (acc[1] + a0 * chroma[1] * acc[3]),
                    av[2] * (acc[2] + a0 * chroma[2] * acc[3]),
                    a0 * acc[4],
                ]
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::energy::{diffuse_radiance, Params, Problem, Weights};
    use crate::icosphere::icosphere;
    use crate::model::dot9;
    use crate::moments::mirror_energy_and_gradient;
    use crate::test_scene::{problem_with_random_images, random_mirror_params, Rng};

    const WEIGHTS: Weights = Weights {
        data: 1.0,
        nn: 10.0,
        osp: 1.0,
    };

    /// A problem, its moments and parameters with `a, k > 0` (so that `a` and `k`'s non-negativity terms
    /// are flat there).
    fn scene() -> (Problem, Moments, Params) {
        let levels = 2;
        let problem = problem_with_random_images(7, levels, 4, 24);
        let (_, faces) = icosphere(levels);
        let moments = Moments::from_problem(&problem, &faces);
        let params = random_mirror_params(
            &problem,
            &mut Rng::new(3),
            0.5,
            [0.7, 0.55, 0.45],
            (0.2, 1.0),
            (0.2, 0.8),
        );
        (problem, moments, params)
    }

    fn factors(
        problem: &Problem,
        moments: &Moments,
        params: &Params,
    ) -> (Vec<[f64; 3]>, Vec<Vec<f64>>) {
        let (shading, _) = diffuse_radiance(problem, params);
        let factor = shading
            .iter()
            .map(|&s| params.chroma.map(|c| c * s))
            .collect();
        let mirror = moments
            .views
            .iter()
            .map(|vm| {
                vm.mirror_basis
                    .iter()
                    .map(|y| dot9(&params.light, y))
                    .collect()
            })
            .collect();
        (factor, mirror)
    }

    fn scales(problem: &Problem) -> (f64, f64) {
        let n = problem.usable() as f64;
        (WEIGHTS.data * 2.0 / (3.0 * n), WEIGHTS.osp * 2.0 / n)
    }

    /// `∇E` in `(a, k)` at `params` moved by `t δ`.
    fn gradient_at(
        problem: &Problem,
        moments: &Moments,
        params: &Params,
        delta: &[[f64; 4]],
        t: f64,
    ) -> Vec<[f64; 4]> {
        let mut p = params.clone();
        for ((a, k), d) in p.albedo.iter_mut().zip(p.k.iter_mut()).zip(delta) {
            for (x, dx) in a.iter_mut().zip(d) {
                *x += t * dx;
            }
            *k += t * d[3];
        }
        let mut grad = p.zeros_like();
        mirror_energy_and_gradient(problem, moments, &p, WEIGHTS, &mut grad);
        (0..delta.len())
            .map(|v| {
                let a = grad.albedo[v];
                [a[0], a[1], a[2], grad.k[v]]
            })
            .collect()
    }

    #[test]
    fn the_summed_hessian_is_the_derivative_of_the_moment_gradient() {
        let (problem, moments, params) = scene();
        let (factor, mirror) = factors(&problem, &moments, &params);
        let (a0, b0) = scales(&problem);
        let summed = SummedMoments::from_moments(&moments, &mirror);
        let hessian = summed.hessian(&factor, params.chroma, a0, b0);
        let mut rng = Rng::new(11);
        let delta: Vec<[f64; 4]> = (0..problem.vertex_count())
            .map(|_| [0, 1, 2, 3].map(|_| rng.range(-1.0, 1.0)))
            .collect();
        // The data terms are quadratic in (a, k), so the central difference of the gradient is exact up
        // to rounding; the step keeps a and k positive, where nothing else depends on them.
        let eps = 1e-3;
        let plus = gradient_at(&problem, &moments, &params, &delta, eps);
        let minus = gradient_at(&problem, &moments, &params, &delta, -eps);
        let product = hessian.product(&delta);
        let scale = product
            .iter()
            .flat_map(|p| p.iter())
            .fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 0.0);
        for v in 0..delta.len() {
            for k in 0..4 {
                let fd = (plus[v][k] - minus[v][k]) / (2.0 * eps);
                assert!(
                    (fd - product[v][k]).abs() <= 1e-7 * scale,
                    "vertex {v} entry {k}: difference {fd} product {}",
                    product[v][k]
                );
            }
        }
    }

    #[test]
    fn diagonal_blocks_are_the_products_with_a_vertexs_own_unit_vectors() {
        let (problem, moments, params) = scene();
        let (factor, mirror) = factors(&problem, &moments, &params);
        let (a0, b0) = scales(&problem);
        let summed = SummedMoments::from_moments(&moments, &mirror);
        let hessian = summed.hessian(&factor, params.chroma, a0, b0);
        let blocks = hessian.diagonal_blocks();
        let n = problem.vertex_count();
        for v in [0, n / 3, n - 1] {
            for c in 0..4 {
                let mut unit = vec![[0.0; 4]; n];
                unit[v][c] = 1.0;
                let column = hessian.product(&unit);
                for r in 0..4 {
                    let (got, want) = (blocks[v][r][c], column[v][r]);
                    assert!(
                        (got - want).abs() <= 1e-12 * want.abs().max(1e-30),
                        "vertex {v} ({r}, {c}): block {got} product {want}"
                    );
                }
            }
        }
        // A vertex's block is symmetric and positive semi-definite on its diagonal.
        for b in &blocks {
            for r in 0..4 {
                assert!(b[r][r] >= 0.0);
                for c in 0..4 {
                    assert!((b[r][c] - b[c][r]).abs() <= 1e-12 * (b[r][r] + b[c][c]).max(1e-300));
                }
            }
        }
    }

    #[test]
    fn summed_data_terms_are_the_per_view_moments_evaluation() {
        let (problem, moments, params) = scene();
        let (_, mirror) = factors(&problem, &moments, &params);
        let (a0, b0) = scales(&problem);
        let summed = SummedMoments::from_moments(&moments, &mirror);
        let (shading, diffuse) = diffuse_radiance(&problem, &params);
        let data = summed.data_terms(&diffuse, &params.k, params.chroma, a0, b0);
        let mut grad = params.zeros_like();
        let terms = mirror_energy_and_gradient(&problem, &moments, &params, WEIGHTS, &mut grad);
        let n = problem.usable() as f64;
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-9 * (a.abs() + b.abs()) + 1e-13,
                "{what}: per view {a} summed {b}"
            );
        };
        close(terms.data * 3.0 * n, data.e0, "E0");
        close(terms.osp * n, data.osp, "E_OSP");
        for (v, &s) in shading.iter().enumerate() {
            // a, k > 0: their non-negativity terms add nothing to the gradient.
            close(grad.k[v], data.grad_k[v], "dk");
            for c in 0..3 {
                let da = data.grad_d[v][c] * params.chroma[c] * s;
                close(grad.albedo[v][c], da, "da");
            }
        }
    }

    #[test]
    fn chroma_sums_are_the_per_view_sums() {
        let (problem, moments, params) = scene();
        let (_, mirror) = factors(&problem, &moments, &params);
        let summed = SummedMoments::from_moments(&moments, &mirror);
        let (_, diffuse) = diffuse_radiance(&problem, &params);
        let sums = summed.chroma_sums(&diffuse, &params.k);
        // Per view: β = Σ σ (G d − b), α = Σ σ (G σ), U = S − Σ b dᵀ − Σ d bᵀ + Σ d (G d)ᵀ.
        let (mut beta, mut alpha, mut u) = ([0.0; 3], 0.0, [[0.0; 3]; 3]);
        for (vm, lj) in moments.views.iter().zip(&mirror) {
            let d: Vec<[f64; 3]> = vm.vertices.iter().map(|&v| diffuse[v as usize]).collect();
            let sigma: Vec<[f64; 1]> = vm
                .vertices
                .iter()
                .zip(lj)
                .map(|(&v, l)| [params.k[v as usize] * l])
                .collect();
            let mut gd = vec![[0.0; 3]; d.len()];
            let mut gs = vec![[0.0; 1]; d.len()];
            vm.apply(&d, &mut gd);
            vm.apply(&sigma, &mut gs);
            for l in 0..d.len() {
                for c in 0..3 {
                    beta[c] += sigma[l][0] * (gd[l][c] - vm.b[l][c]);
                }
                alpha += sigma[l][0] * gs[l][0];
            }
            let uj = vm.residual_second_moment(&d, &gd);
            for r in 0..3 {
                for c in 0..3 {
                    u[r][c] += uj[r][c];
                }
            }
        }
        let close = |a: f64, b: f64, scale: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-10 * scale,
                "{what}: per view {a} summed {b}"
            );
        };
        let bs = beta.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let us = (0..3).map(|r| u[r][r].abs()).fold(0.0f64, f64::max);
        assert!(alpha > 0.0 && bs > 0.0 && us > 0.0);
        close(alpha, sums.alpha, alpha, "alpha");
        for r in 0..3 {
            close(beta[r], sums.beta[r], bs, "beta");
            for (&a, &b) in u[r].iter().zip(&sums.residual[r]) {
                close(a, b, us, "U");
            }
        }
    }
}
