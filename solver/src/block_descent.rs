//! The fast optimiser of the mirror stage (stage 1, eq. 14 with eq. 15, 17-19, 22): exact block
//! minimisation on the per-view moments of [`crate::moments`], instead of the paper's Adam on the pixels.
//!
//! The objective's data terms are quadratic in each block of parameters when the others are held
//! (DESIGN.md, "The method, as built"), and the non-negativity terms are one-sided squares, so every block
//! has a minimiser that a few Newton steps find. A sweep takes, in order:
//! 1. `(a, k)` given `L, C`: a sparse least-squares problem of 4 unknowns per vertex, coupled only along mesh
//!    edges, under `a, k ≥ 0`. Projected Newton: each system solved by a few conjugate-gradient iterations
//!    with the exact 4×4 block of every vertex as preconditioner (the blocks carry the near-collinearity of
//!    a vertex's diffuse and specular, so CG only sees the mild coupling of neighbours), the step projected
//!    on the bound and halved until the objective goes down. The paper's `E_NN` weight on `a` and `k` is
//!    10⁴ times the data's curvature per vertex: it is the stiffness that makes Adam and L-BFGS crawl
//!    (docs/method.md), and treating it as the bound it nearly is removes it.
//! 2. `C` given the diffuse radiance `d` and `σ = k L(ω)`: with `C = t Ĉ`, `‖Ĉ‖ = 1`, E0 is a quadratic in
//!    `t` and E_OSP a Rayleigh quotient in `Ĉ`, so after eliminating `t` the best `Ĉ` is the leading
//!    eigenvector of a 3×3 matrix; `k` takes the factor `t` and `a = d / (Ĉ s)` keeps `d`.
//! 3. `L` given `d`, `k` and `C`: the mirror term's 9-unknown quadratic plus the sphere's `min(0, ·)²`
//!    terms, by Newton with the exact Hessian; `a = d / (C s)` follows the new shading.
//!
//! Each block step is kept only if the objective (evaluated exactly from the moments) went down, so the
//! objective never rises. The sweeps stop when one lowers it by less than `tolerance` (relative).
//!
//! Blocks 1 and 2 and every evaluation work on the moments summed over the views at the current `L`
//! ([`crate::summed`]): the mesh's edges once instead of once per view that sees them. Only block 3 reads
//! the views, and a new `L` sums them again. In block 1 the data terms are exactly quadratic, so its line
//! search and its end point's objective come from Hessian products; that point is evaluated only where the
//! chromaticity step from it is not kept.

use rayon::prelude::*;

use crate::adam::{project_chroma, StageReport};
use crate::energy::{
    diffuse_radiance, dot3, vertex_terms, EnergyTerms, Params, PixelSums, Problem, Weights,
};
use crate::error::SolverError;
use crate::linalg::{inverse_spd, leading_eigenvector, solve_spd};
use crate::model::{dot9, ReflectionModel};
use crate::moments::Moments;
use crate::reduce::{sum_over_chunks, VERTEX_CHUNK};
use crate::sh::{shading_factors, SH_COUNT};
use crate::summed::{ChromaSums, SummedMoments};

/// The fast optimiser's settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FastSettings {
    /// Most sweeps over the three blocks.
    pub max_sweeps: usize,
    /// Stop when a sweep lowers the objective by less than this fraction.
    pub tolerance: f64,
    /// Most conjugate-gradient iterations per Newton system of `(a, k)`.
    pub cg_iterations: usize,
    /// Semi-smooth Newton rounds of `(a, k)` per sweep.
    pub newton_rounds: usize,
}

impl Default for FastSettings {
    fn default() -> Self {
        FastSettings {
            max_sweeps: 30,
            // A sweep costs about as much as ten Adam steps (a dozen passes over the moments), and the
            // paper's rule stops Adam when ten steps lower the objective by less than 1 %: the same 1 % per
            // sweep. At the paper size that stops after 7 sweeps, below where Adam stops (BENCHMARKS.md).
            tolerance: 1e-2,
            // Few CG iterations per system: the vertex blocks carry the stiff part, and the next sweep
            // refines what one system leaves (measured: 3 × 2 reaches Adam's objective soonest).
            cg_iterations: 3,
            newton_rounds: 2,
        }
    }
}

/// Levenberg-Marquardt damping of the `(a, k)` Newton systems, relative to each entry's own data curvature.
///
/// The objective is flat along "a vertex's albedo along C down, its k up" (a vertex seen by one view only,
/// or whose mirror radiance is the same in all its views, cannot tell them apart): undamped Newton follows
/// that valley as far as the objective keeps falling, and ends lower than Adam but with more of the diffuse
/// in the specular (paper size: RMSE×100 4.38 against Adam's 2.67). Damping as strong as the curvature
/// halves every step along such directions, which keeps the solution near where it started along the
/// valley, as Adam's small steps from `k = 0` do: measured at paper size (BENCHMARKS.md), 1 reaches Adam's
/// objective 5× sooner and ends below it with a better RMSE and SSIM than Adam's (2.59 / 0.911 against
/// 2.67 / 0.907); 0.1 is faster but worse than Adam on RMSE, 3 better on RMSE but slower.
const DAMPING: f64 = 1.0;

/// The constant factors of the objective's data terms: `a0 = 2/(3N)` (E0), `b0 = 2 λ_OSP / N`, each times
/// its weight.
#[derive(Debug, Clone, Copy)]
struct Scales {
    a0: f64,
    b0: f64,
}

impl Scales {
    fn new(problem: &Problem, weights: Weights) -> Scales {
        let n = problem.usable().max(1) as f64;
        Scales {
            a0: weights.data * 2.0 / (3.0 * n),
            b0: weights.osp * 2.0 / n,
        }
    }
}

/// The objective at `params` from the moments summed at its lighting, and its gradient in `(a, k)` (4 per
/// vertex): the same values as [`crate::moments::mirror_energy_and_gradient`] up to rounding. Fails if the
/// objective is not finite.
fn evaluate(
    problem: &Problem,
    summed: &SummedMoments<'_>,
    params: &Params,
    weights: Weights,
) -> Result<(EnergyTerms, Vec<[f64; 4]>), SolverError> {
    let scales = Scales::new(problem, weights);
    let (shading, diffuse) = diffuse_radiance(problem, params);
    let data = summed.data_terms(&diffuse, &params.k, params.chroma, scales.a0, scales.b0);
    let sums = PixelSums {
        e0: data.e0,
        osp: data.osp,
        ..PixelSums::default()
    };
    let mut grad = params.zeros_like();
    grad.k = data.grad_k;
    // The L and C parts of `grad` stay incomplete (their data shares are not summed): only a and k are used.
    let terms = vertex_terms(
        problem,
        ReflectionModel::Mirror,
        params,
        weights,
        &shading,
        &data.grad_d,
        &sums,
        &mut grad,
    );
    if !terms.total.is_finite() {
        return Err(SolverError::Diverged {
            stage: ReflectionModel::Mirror.name(),
            iteration: 0,
        });
    }
    let ak = grad
        .albedo
        .iter()
        .zip(&grad.k)
        .map(|(a, &k)| [a[0], a[1], a[2], k])
        .collect();
    Ok((terms, ak))
}

/// `ℓ_lj = L(ω_lj)` for every view `j` and seen vertex `l`.
fn mirror_radiances(moments: &Moments, light: &[f64; SH_COUNT]) -> Vec<Vec<f64>> {
    moments
        .views
        .par_iter()
        .map(|vm| vm.mirror_basis.iter().map(|y| dot9(light, y)).collect())
        .collect()
}

/// Minimises the mirror stage's objective from `params` (changed in place) by block descent on `moments`
/// (made from `problem`); `on_iteration` sees the objective after every sweep. Fails if it stops being
/// finite.
pub fn minimise_mirror(
    problem: &Problem,
    moments: &Moments,
    params: &mut Params,
    weights: Weights,
    settings: FastSettings,
    on_iteration: &mut dyn FnMut(ReflectionModel, usize, &EnergyTerms),
) -> Result<StageReport, SolverError> {
    let started = std::time::Instant::now();
    let initial = std::mem::replace(params, Params::zeros_like(params));
    let summed = SummedMoments::from_moments(moments, &mirror_radiances(moments, &initial.light));
    let (terms, grad) = evaluate(problem, &summed, &initial, weights)?;
    on_iteration(ReflectionModel::Mirror, 0, &terms);
    let mut history = vec![terms];
    let mut seconds = vec![started.elapsed().as_secs_f64()];
    let scales = Scales::new(problem, weights);
    let mut point = Point {
        params: initial,
        terms,
        grad,
        summed,
    };
    let mut converged = false;
    let mut sweeps = 0;
    while sweeps < settings.max_sweeps {
        let start = point.terms.total;
        // The (a, k) point's objective is known exactly from its quadratic, so it is evaluated only if the
        // chromaticity step from it does not go lower still.
        let moved = albedo_specular_step(problem, &point, weights, scales, settings);
        let (base, bound) = match &moved {
            Some((params, objective)) => (params, *objective),
            None => (&point.params, point.terms.total),
        };
        let kept = match chroma_step(problem, &point.summed, base, weights) {
            Some(candidate) => point.try_replace_below(problem, candidate, weights, bound)?,
            None => false,
        };
        if let (false, Some((params, _))) = (kept, moved) {
            point.try_replace(problem, params, weights)?;
        }
        if let Some(candidate) = light_step(problem, moments, &point.params, weights) {
            // A new lighting changes every ℓ: the views are summed again, at the candidate's.
            let summed =
                SummedMoments::from_moments(moments, &mirror_radiances(moments, &candidate.light));
            let (terms, grad) = evaluate(problem, &summed, &candidate, weights)?;
            if terms.total < point.terms.total {
                point = Point {
                    params: candidate,
                    terms,
                    grad,
                    summed,
                };
            }
        }
        sweeps += 1;
        on_iteration(ReflectionModel::Mirror, sweeps, &point.terms);
        history.push(point.terms);
        seconds.push(started.elapsed().as_secs_f64());
        if start - point.terms.total <= settings.tolerance * start.abs() {
            converged = true;
            break;
        }
    }
    *params = point.params;
    Ok(StageReport {
        model: ReflectionModel::Mirror,
        optimizer: "block descent",
        history,
        seconds,
        iterations: sweeps,
        converged,
    })
}

/// The current iterate with its objective, its gradient in `(a, k)` and the moments summed at its
/// lighting.
struct Point<'m> {
    params: Params,
    terms: EnergyTerms,
    grad: Vec<[f64; 4]>,
    summed: SummedMoments<'m>,
}

impl Point<'_> {
    /// Moves to `candidate` (at the same lighting) if its objective is lower; says whether it did.
    fn try_replace(
        &mut self,
        problem: &Problem,
        candidate: Params,
        weights: Weights,
    ) -> Result<bool, SolverError> {
        let bound = self.terms.total;
        self.try_replace_below(problem, candidate, weights, bound)
    }

    /// Moves to `candidate` (at the same lighting) if its objective is below `bound` and the current one;
    /// says whether it did.
    fn try_replace_below(
        &mut self,
        problem: &Problem,
        candidate: Params,
        weights: Weights,
        bound: f64,
    ) -> Result<bool, SolverError> {
        let (terms, grad) = evaluate(problem, &self.summed, &candidate, weights)?;
        if terms.total < bound.min(self.terms.total) {
            self.params = candidate;
            self.terms = terms;
            self.grad = grad;
            Ok(true)
        } else {
            Ok(false)
        }
    }
}

/// Per vertex `A_v = C s(n_v)`, the diffuse's factor of `a_v` per channel.
fn albedo_factors(problem: &Problem, params: &Params) -> Vec<[f64; 3]> {
    let c = params.chroma;
    let (shading, _) = diffuse_radiance(problem, params);
    shading.iter().map(|&s| c.map(|x| x * s)).collect()
}

/// Block 1: `(a, k)` by projected Newton: the entries at zero whose gradient pushes them below stay there,
/// the others take a Newton step (block-preconditioned CG on the free entries), and the step is projected
/// onto `a, k ≥ 0` and halved until the objective goes down.
///
/// The iterates stay non-negative, so the `min(0, ·)²` terms of `a` and `k` are zero after a step; their
/// weight is 10⁴ times the data's curvature per vertex, so their own minimiser is within rounding of the
/// bound anyway, and treating them as the bound they nearly are is what keeps Newton from thrashing
/// between active sets (a semi-smooth Newton on the penalty does).
///
/// With `L` and `C` held the data terms are exactly quadratic in `(a, k)`, so every candidate of the line
/// search and the next round's gradient come from one product with the summed Hessian
/// ([`AlbedoSpecularHessian`]) instead of an evaluation on every view's moments. Returns the block's end
/// point and its objective so computed (exact up to rounding) where it moved; the caller evaluates it on
/// the moments before keeping it.
fn albedo_specular_step(
    problem: &Problem,
    point: &Point<'_>,
    weights: Weights,
    scales: Scales,
    settings: FastSettings,
) -> Option<(Params, f64)> {
    let vcount = problem.vertex_count();
    let factor = albedo_factors(problem, &point.params);
    let hessian = point
        .summed
        .hessian(&factor, point.params.chroma, scales.a0, scales.b0);
    let blocks = hessian.diagonal_blocks();
    // The non-negativity terms of `a` and `k` (eq. 17-19): weight per entry and gradient factor.
    let inv_v = 1.0 / vcount.max(1) as f64;
    let nn_value = weights.nn * inv_v;
    let nn_slope = 2.0 * nn_value;
    let mut x: Vec<[f64; 4]> = point
        .params
        .albedo
        .par_iter()
        .zip(point.params.k.par_iter())
        .map(|(a, &k)| [a[0], a[1], a[2], k])
        .collect();
    let mut g = point.grad.clone();
    let mut total = point.terms.total;
    let mut moved = false;
    for _ in 0..settings.newton_rounds {
        // Bertsekas' ε-active set: an entry near the bound whose gradient pushes it down is held there, so
        // that a Newton step does not carry it far below and lose the step to the projection.
        let eps = (0..vcount)
            .into_par_iter()
            .with_min_len(VERTEX_CHUNK)
            .map(|v| {
                (0..4)
                    .map(|k| {
                        let d = blocks[v][k][k].max(1e-300);
                        (x[v][k] - (x[v][k] - g[v][k] / d).max(0.0)).abs()
                    })
                    .fold(0.0, f64::max)
            })
            .reduce(|| 0.0, f64::max)
            .min(1e-3);
        let free: Vec<[bool; 4]> = x
            .par_iter()
            .zip(g.par_iter())
            .with_min_len(VERTEX_CHUNK)
            .map(|(xv, gv)| [0, 1, 2, 3].map(|k| xv[k] > eps || gv[k] < 0.0))
            .collect();
        // Levenberg-Marquardt damping of `DAMPING` times each entry's own curvature (see `DAMPING`).
        let damping = |v: usize, k: usize| DAMPING * blocks[v][k][k];
        // Preconditioner: the inverse of each vertex's block restricted to its free entries.
        let inverse: Vec<Option<[[f64; 4]; 4]>> = (0..vcount)
            .into_par_iter()
            .map(|v| {
                let mut b = blocks[v];
                let ridge = 1e-9 * (b[0][0] + b[1][1] + b[2][2] + b[3][3]) / 4.0;
                for r in 0..4 {
                    for c in 0..4 {
                        if !(free[v][r] && free[v][c]) {
                            b[r][c] = f64::from(u8::from(r == c));
                        }
                    }
                    if free[v][r] {
                        b[r][r] += damping(v, r) + ridge;
                    }
                }
                inverse_spd(b).map(|m| {
                    [0, 1, 2, 3].map(|r| {
                        [0, 1, 2, 3].map(|c| {
                            if free[v][r] && free[v][c] {
                                m[r][c]
                            } else {
                                0.0
                            }
                        })
                    })
                })
            })
            .collect();
        let precondition = |r: &[[f64; 4]]| -> Vec<[f64; 4]> {
            r.par_iter()
                .zip(inverse.par_iter())
                .map(|(r, m)| match m {
                    Some(m) => [0, 1, 2, 3].map(|i| (0..4).map(|j| m[i][j] * r[j]).sum()),
                    None => [0.0; 4],
                })
                .collect()
        };
        let system = |y: &[[f64; 4]]| -> Vec<[f64; 4]> {
            let mut h = hessian.product(y);
            h.par_iter_mut()
                .enumerate()
                .with_min_len(VERTEX_CHUNK)
                .for_each(|(v, hv)| {
                    for k in 0..4 {
                        hv[k] = if free[v][k] {
                            hv[k] + damping(v, k) * y[v][k]
                        } else {
                            0.0
                        };
                    }
                });
            h
        };
        let rhs: Vec<[f64; 4]> = g
            .par_iter()
            .zip(free.par_iter())
            .with_min_len(VERTEX_CHUNK)
            .map(|(gv, fv)| [0, 1, 2, 3].map(|k| if fv[k] { -gv[k] } else { 0.0 }))
            .collect();
        let delta = conjugate_gradients(&system, &precondition, &rhs, settings.cg_iterations);
        // The data part of the objective and gradient at `x`: the non-negativity terms taken out.
        let nn_x = nn_value
            * sum_over_chunks(vcount, VERTEX_CHUNK, |range| {
                [x[range]
                    .iter()
                    .flatten()
                    .map(|e| e.min(0.0).powi(2))
                    .sum::<f64>()]
            })[0];
        let g_data: Vec<[f64; 4]> = x
            .par_iter()
            .zip(g.par_iter())
            .with_min_len(VERTEX_CHUNK)
            .map(|(xv, gv)| [0, 1, 2, 3].map(|k| gv[k] - nn_slope * xv[k].min(0.0)))
            .collect();
        let mut improved = false;
        for t in [1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625] {
            let step: Vec<[f64; 4]> = x
                .par_iter()
                .zip(delta.par_iter())
                .with_min_len(VERTEX_CHUNK)
                .map(|(xv, dv)| [0, 1, 2, 3].map(|k| (xv[k] + t * dv[k]).max(0.0) - xv[k]))
                .collect();
            let h_step = hessian.product(&step);
            // Exact for a quadratic; the candidate is non-negative, so its own non-negativity terms are 0.
            let candidate = total - nn_x + dot4(&g_data, &step) + 0.5 * dot4(&step, &h_step);
            if candidate < total {
                x.par_iter_mut()
                    .zip(g.par_iter_mut())
                    .enumerate()
                    .with_min_len(VERTEX_CHUNK)
                    .for_each(|(v, (xv, gv))| {
                        for k in 0..4 {
                            xv[k] += step[v][k];
                            gv[k] = g_data[v][k] + h_step[v][k];
                        }
                    });
                total = candidate;
                improved = true;
                moved = true;
                break;
            }
        }
        if !improved {
            break;
        }
    }
    if !moved {
        return None;
    }
    let mut candidate = point.params.clone();
    for (v, xv) in x.iter().enumerate() {
        candidate.albedo[v] = [xv[0], xv[1], xv[2]];
        candidate.k[v] = xv[3];
    }
    Some((candidate, total))
}

/// `Σ ⟨a_i, b_i⟩`, summed in fixed chunks (bit-identical for any thread count).
fn dot4(a: &[[f64; 4]], b: &[[f64; 4]]) -> f64 {
    sum_over_chunks(a.len(), VERTEX_CHUNK, |range| {
        let mut s = 0.0;
        for i in range {
            let (x, y) = (a[i], b[i]);
            s += x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3];
        }
        [s]
    })[0]
}

/// A linear map on the `(a, k)` vectors (4 entries per vertex).
type LinearMap<'a> = dyn Fn(&[[f64; 4]]) -> Vec<[f64; 4]> + 'a;

/// Preconditioned conjugate gradients for `system(δ) = rhs` from `δ = 0`, until the preconditioned residual
/// falls by 10⁻⁴ or after `iterations`.
fn conjugate_gradients(
    system: &LinearMap<'_>,
    precondition: &LinearMap<'_>,
    rhs: &[[f64; 4]],
    iterations: usize,
) -> Vec<[f64; 4]> {
    let mut x = vec![[0.0; 4]; rhs.len()];
    let mut r = rhs.to_vec();
    let mut z = precondition(&r);
    let mut p = z.clone();
    let mut rz = dot4(&r, &z);
    let rz0 = rz;
    for _ in 0..iterations {
        if rz.is_nan() || rz <= 1e-8 * rz0 || rz0 == 0.0 {
            break;
        }
        let ap = system(&p);
        let pap = dot4(&p, &ap);
        if pap.is_nan() || pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        x.par_iter_mut()
            .zip(r.par_iter_mut())
            .zip(p.par_iter().zip(ap.par_iter()))
            .with_min_len(4096)
            .for_each(|((xi, ri), (pi, api))| {
                for k in 0..4 {
                    xi[k] += alpha * pi[k];
                    ri[k] -= alpha * api[k];
                }
            });
        z = precondition(&r);
        let rz_new = dot4(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        p.par_iter_mut()
            .zip(z.par_iter())
            .with_min_len(4096)
            .for_each(|(pi, zi)| {
                for k in 0..4 {
                    pi[k] = zi[k] + beta * pi[k];
                }
            });
    }
    x
}

/// Sets the albedo so that `params` (with its new `C` or `L`, whose shading is `shading`) keeps the diffuse
/// radiance `diffuse`: `a = d / (C s)`, where `C s` is positive; elsewhere the albedo stays.
fn keep_diffuse(params: &mut Params, diffuse: &[[f64; 3]], shading: &[f64]) {
    let chroma = params.chroma;
    for (v, a) in params.albedo.iter_mut().enumerate() {
        for c in 0..3 {
            let den = chroma[c] * shading[v];
            if den > 1e-12 {
                a[c] = diffuse[v][c] / den;
            }
        }
    }
}

/// Block 2: the chromaticity with the diffuse radiance held (see the module documentation).
fn chroma_step(
    problem: &Problem,
    summed: &SummedMoments<'_>,
    params: &Params,
    weights: Weights,
) -> Option<Params> {
    let n = problem.usable().max(1) as f64;
    let chroma = params.chroma;
    let (shading, diffuse) = diffuse_radiance(problem, params);
    // β = Σ σ (G d − b), α = Σ σ (G σ), U = Σ_x (I − D)(I − D)ᵀ over the views.
    let ChromaSums {
        beta,
        alpha,
        residual: u,
    } = summed.chroma_sums(&diffuse, &params.k);
    let w0 = weights.data / (3.0 * n);
    let wo = weights.osp / n;
    let specular = alpha > 1e-300 && w0 > 0.0;
    let m = [0, 1, 2].map(|r| {
        [0, 1, 2].map(|c| {
            let e = if specular {
                w0 * beta[r] * beta[c] / alpha
            } else {
                0.0
            };
            e + wo * u[r][c]
        })
    });
    let c_hat = project_chroma(leading_eigenvector(m, chroma)?);
    let t = if specular {
        -dot3(c_hat, beta) / alpha
    } else {
        1.0
    };
    if !(t > 0.0 && t.is_finite()) {
        return None;
    }
    let mut out = params.clone();
    out.chroma = c_hat;
    keep_diffuse(&mut out, &diffuse, &shading);
    if specular {
        out.k.iter_mut().for_each(|k| *k *= t);
    }
    Some(out)
}

/// The sphere's non-negativity terms of eq. (17) (weighted): value, gradient and Gauss-Newton Hessian in `L`.
fn sphere_terms(
    problem: &Problem,
    light: &[f64; SH_COUNT],
    weight: f64,
) -> (f64, [f64; SH_COUNT], [[f64; SH_COUNT]; SH_COUNT]) {
    let f = shading_factors();
    let m = problem.sphere_basis.len().max(1) as f64;
    let (mut value, mut g, mut h) = (0.0, [0.0; SH_COUNT], [[0.0; SH_COUNT]; SH_COUNT]);
    for y in &problem.sphere_basis {
        let l = dot9(light, y);
        let fy: [f64; SH_COUNT] = std::array::from_fn(|i| f[i] * y[i]);
        let s = dot9(light, &fy);
        for (t, basis) in [(l, y), (s, &fy)] {
            if t < 0.0 {
                value += t * t;
                for i in 0..SH_COUNT {
                    g[i] += 2.0 * t * basis[i];
                    for j in 0..SH_COUNT {
                        h[i][j] += 2.0 * basis[i] * basis[j];
                    }
                }
            }
        }
    }
    let k = weight / m;
    (value * k, g.map(|x| x * k), h.map(|r| r.map(|x| x * k)))
}

/// Block 3: the SH lighting with the diffuse radiance `d`, `k` and `C` held (`a = d / (C s)` follows the
/// new shading), by Newton on the mirror term's quadratic in `L` plus the sphere's one-sided squares.
///
/// Holding `d` rather than `a` matters: any diffuse radiance is `a ⊙ C s` for some albedo while `s > 0`, so
/// with `a` held a change of `L` would also move every vertex's diffuse, which the next `(a, k)` block then
/// undoes: the two blocks would zig-zag along that valley.
fn light_step(
    problem: &Problem,
    moments: &Moments,
    params: &Params,
    weights: Weights,
) -> Option<Params> {
    let scales = Scales::new(problem, weights);
    let chroma = params.chroma;
    let light = &params.light;
    let (_, diffuse) = diffuse_radiance(problem, params);
    // Per view: the Hessian a0 Σ ⟨e_i, G e_j⟩ and gradient a0 Σ ⟨G m − b, e_i⟩ with e_li = k Y_i(ω_l) C.
    let parts: Vec<([[f64; SH_COUNT]; SH_COUNT], [f64; SH_COUNT])> = moments
        .views
        .par_iter()
        .map(|vm| {
            let m = vm.vertices.len();
            let ks: Vec<[f64; SH_COUNT]> = vm
                .vertices
                .iter()
                .zip(&vm.mirror_basis)
                .map(|(&v, y)| y.map(|x| x * params.k[v as usize]))
                .collect();
            let model: Vec<[f64; 3]> = vm
                .vertices
                .iter()
                .zip(&ks)
                .map(|(&v, ky)| {
                    let sigma = dot9(light, ky);
                    let d = diffuse[v as usize];
                    [0, 1, 2].map(|c| d[c] + sigma * chroma[c])
                })
                .collect();
            let mut gk = vec![[0.0; SH_COUNT]; m];
            let mut gm = vec![[0.0; 3]; m];
            vm.apply(&ks, &mut gk);
            vm.apply(&model, &mut gm);
            let cc = dot3(chroma, chroma);
            let mut h = [[0.0; SH_COUNT]; SH_COUNT];
            let mut g = [0.0; SH_COUNT];
            for l in 0..m {
                let r = dot3([0, 1, 2].map(|c| gm[l][c] - vm.b[l][c]), chroma);
                for i in 0..SH_COUNT {
                    g[i] += scales.a0 * r * ks[l][i];
                    for j in 0..SH_COUNT {
                        h[i][j] += scales.a0 * cc * ks[l][i] * gk[l][j];
                    }
                }
            }
            (h, g)
        })
        .collect();
    let mut h = [[0.0; SH_COUNT]; SH_COUNT];
    let mut g_data = [0.0; SH_COUNT];
    for (ph, pg) in &parts {
        for i in 0..SH_COUNT {
            g_data[i] += pg[i];
            for j in 0..SH_COUNT {
                h[i][j] += ph[i][j];
            }
        }
    }
    let l0 = params.light;
    let trace: f64 = (0..SH_COUNT).map(|i| h[i][i]).sum();
    let mut light = l0;
    for _ in 0..8 {
        let (_, gs, hs) = sphere_terms(problem, &light, weights.nn);
        let step: [f64; SH_COUNT] = std::array::from_fn(|i| light[i] - l0[i]);
        let gq: [f64; SH_COUNT] = std::array::from_fn(|i| {
            g_data[i] + (0..SH_COUNT).map(|j| h[i][j] * step[j]).sum::<f64>() + gs[i]
        });
        let mut hq = h;
        for i in 0..SH_COUNT {
            for j in 0..SH_COUNT {
                hq[i][j] += hs[i][j];
            }
            hq[i][i] += 1e-9 * trace.max(1e-300);
        }
        let delta = solve_spd(hq, gq.map(|x| -x))?;
        let size: f64 = delta.iter().map(|x| x * x).sum::<f64>().sqrt();
        for i in 0..SH_COUNT {
            light[i] += delta[i];
        }
        if size < 1e-12 {
            break;
        }
    }
    let mut out = params.clone();
    out.light = light;
    let (new_shading, _) = diffuse_radiance(problem, &out);
    keep_diffuse(&mut out, &diffuse, &new_shading);
    Some(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::adam::{minimise, AdamSettings, StopRule};
    use crate::icosphere::icosphere;
    use crate::test_scene::problem_with_random_images;

    fn start(problem: &Problem) -> Params {
        let v = problem.vertex_count();
        let mut light = [0.0; SH_COUNT];
        light[0] = 1.0;
        Params {
            light,
            chroma: [1.0 / 3.0_f64.sqrt(); 3],
            albedo: vec![[0.5; 3]; v],
            k: vec![0.0; v],
            g: Vec::new(),
        }
    }

    #[test]
    fn block_descent_reaches_adams_objective_and_never_rises() {
        let levels = 2;
        let problem = problem_with_random_images(3, levels, 4, 32);
        let (_, faces) = icosphere(levels);
        let moments = Moments::from_problem(&problem, &faces);
        let weights = Weights {
            data: 1.0,
            nn: 10.0,
            osp: 1.0,
        };
        let mut adam_params = start(&problem);
        let adam = minimise(
            &problem,
            ReflectionModel::Mirror,
            &mut adam_params,
            weights,
            AdamSettings::default(),
            StopRule::default(),
            &mut |_, _, _| {},
        )
        .unwrap();
        let mut fast_params = start(&problem);
        let fast = minimise_mirror(
            &problem,
            &moments,
            &mut fast_params,
            weights,
            FastSettings::default(),
            &mut |_, _, _| {},
        )
        .unwrap();
        let adam_final = adam.history.last().unwrap().total;
        let fast_final = fast.history.last().unwrap().total;
        assert!(
            fast_final <= adam_final,
            "fast {fast_final} adam {adam_final}"
        );
        assert!(fast.history.windows(2).all(|w| w[1].total <= w[0].total));
        assert!(
            fast.iterations * 5 < adam.iterations,
            "{} sweeps, {} Adam steps",
            fast.iterations,
            adam.iterations
        );
        let c = fast_params.chroma;
        assert!((dot3(c, c) - 1.0).abs() < 1e-9 && c.iter().all(|&x| x >= 0.0));
    }
}
