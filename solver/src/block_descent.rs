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

use rayon::prelude::*;

use crate::adam::{project_chroma, StageReport};
use crate::energy::{diffuse_radiance, dot3, EnergyTerms, Params, Problem, Weights};
use crate::error::SolverError;
use crate::linalg::{inverse_spd, leading_eigenvector, solve_spd};
use crate::model::{dot9, ReflectionModel};
use crate::moments::{mirror_energy_and_gradient, project_off, stacked_model_and_diffuse, Moments};
use crate::reduce::{sum_over_chunks, VERTEX_CHUNK};
use crate::sh::{shading_factors, SH_COUNT};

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

fn evaluate(
    problem: &Problem,
    moments: &Moments,
    params: &Params,
    weights: Weights,
    grad: &mut Params,
) -> Result<EnergyTerms, SolverError> {
    let terms = mirror_energy_and_gradient(problem, moments, params, weights, grad);
    if terms.total.is_finite() {
        Ok(terms)
    } else {
        Err(SolverError::Diverged {
            stage: ReflectionModel::Mirror.name(),
            iteration: 0,
        })
    }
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
    let mut grad = params.zeros_like();
    let terms = evaluate(problem, moments, params, weights, &mut grad)?;
    on_iteration(ReflectionModel::Mirror, 0, &terms);
    let mut history = vec![terms];
    let mut seconds = vec![started.elapsed().as_secs_f64()];
    let scales = Scales::new(problem, weights);
    let mut point = Point {
        params: std::mem::replace(params, Params::zeros_like(params)),
        terms,
        grad,
    };
    let mut converged = false;
    let mut sweeps = 0;
    while sweeps < settings.max_sweeps {
        let start = point.terms.total;
        albedo_specular_step(problem, moments, &mut point, weights, scales, settings)?;
        if let Some(candidate) = chroma_step(problem, moments, &point.params, weights) {
            point.try_replace(problem, moments, candidate, weights)?;
        }
        if let Some(candidate) = light_step(problem, moments, &point.params, weights) {
            point.try_replace(problem, moments, candidate, weights)?;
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

/// The current iterate with its objective and gradient.
struct Point {
    params: Params,
    terms: EnergyTerms,
    grad: Params,
}

impl Point {
    /// Moves to `candidate` if its objective is lower; says whether it did.
    fn try_replace(
        &mut self,
        problem: &Problem,
        moments: &Moments,
        candidate: Params,
        weights: Weights,
    ) -> Result<bool, SolverError> {
        let mut grad = candidate.zeros_like();
        let terms = evaluate(problem, moments, &candidate, weights, &mut grad)?;
        if terms.total < self.terms.total {
            *self = Point {
                params: candidate,
                terms,
                grad,
            };
            Ok(true)
        } else {
            Ok(false)
        }
    }
}

/// Per vertex `A_v = C s(n_v)` (the diffuse's factor of `a_v`, per channel), and per view and local vertex
/// `L(ω_lj)`.
fn linear_factors(
    problem: &Problem,
    moments: &Moments,
    params: &Params,
) -> (Vec<[f64; 3]>, Vec<Vec<f64>>) {
    let c = params.chroma;
    let light = &params.light;
    let (shading, _) = diffuse_radiance(problem, params);
    let a: Vec<[f64; 3]> = shading.iter().map(|&s| c.map(|x| x * s)).collect();
    let l = moments
        .views
        .iter()
        .map(|vm| vm.mirror_basis.iter().map(|y| dot9(light, y)).collect())
        .collect();
    (a, l)
}

/// `H x` for the data terms' Hessian in `(a_v, k_v)` (4 per vertex) at fixed `L, C`.
fn hessian_product(
    moments: &Moments,
    factor: &[[f64; 3]],
    mirror: &[Vec<f64>],
    chroma: [f64; 3],
    scales: Scales,
    x: &[[f64; 4]],
) -> Vec<[f64; 4]> {
    let shares: Vec<Vec<[f64; 4]>> = moments
        .views
        .par_iter()
        .zip(mirror.par_iter())
        .map(|(vm, lj)| {
            let n = vm.vertices.len();
            // [δm | δd] per seen vertex, then G applied to both in one pass.
            let dmd: Vec<[f64; 6]> = vm
                .vertices
                .iter()
                .zip(lj)
                .map(|(&v, &lv)| {
                    let (xv, av) = (x[v as usize], factor[v as usize]);
                    let d = [0, 1, 2].map(|c| av[c] * xv[c]);
                    stacked_model_and_diffuse(d, xv[3] * lv, chroma)
                })
                .collect();
            let mut g = vec![[0.0; 6]; n];
            vm.apply(&dmd, &mut g);
            (0..n)
                .map(|l| {
                    let av = factor[vm.vertices[l] as usize];
                    let gm = [g[l][0], g[l][1], g[l][2]];
                    let pd = project_off(chroma, [g[l][3], g[l][4], g[l][5]]);
                    let mut o = [0.0; 4];
                    for c in 0..3 {
                        o[c] = av[c] * (scales.a0 * gm[c] + scales.b0 * pd[c]);
                    }
                    o[3] = scales.a0 * lj[l] * dot3(gm, chroma);
                    o
                })
                .collect()
        })
        .collect();
    let mut out = vec![[0.0; 4]; x.len()];
    for (vm, share) in moments.views.iter().zip(&shares) {
        for (&v, o) in vm.vertices.iter().zip(share) {
            for k in 0..4 {
                out[v as usize][k] += o[k];
            }
        }
    }
    out
}

/// The exact 4×4 diagonal block of the data Hessian of every vertex.
fn hessian_blocks(
    moments: &Moments,
    factor: &[[f64; 3]],
    mirror: &[Vec<f64>],
    chroma: [f64; 3],
    scales: Scales,
    vertex_count: usize,
) -> Vec<[[f64; 4]; 4]> {
    let cc = dot3(chroma, chroma);
    let p = [0, 1, 2].map(|r| {
        [0, 1, 2].map(|c| {
            f64::from(u8::from(r == c))
                - if cc > 0.0 {
                    chroma[r] * chroma[c] / cc
                } else {
                    0.0
                }
        })
    });
    let mut blocks = vec![[[0.0; 4]; 4]; vertex_count];
    for (vm, lj) in moments.views.iter().zip(mirror) {
        for (l, &v) in vm.vertices.iter().enumerate() {
            let row = vm.row_start[l]..vm.row_start[l + 1];
            let g = row
                .clone()
                .find(|&e| vm.col[e] as usize == l)
                .map_or(0.0, |e| vm.pair[e]);
            let av = factor[v as usize];
            let b = &mut blocks[v as usize];
            for r in 0..3 {
                for c in 0..3 {
                    let data = if r == c { scales.a0 } else { 0.0 };
                    b[r][c] += g * av[r] * av[c] * (data + scales.b0 * p[r][c]);
                }
                let ak = g * scales.a0 * av[r] * chroma[r] * lj[l];
                b[r][3] += ak;
                b[3][r] += ak;
            }
            b[3][3] += g * scales.a0 * lj[l] * lj[l] * cc;
        }
    }
    blocks
}

/// Block 1: `(a, k)` by projected Newton: the entries at zero whose gradient pushes them below stay there,
/// the others take a Newton step (block-preconditioned CG on the free entries), and the step is projected
/// onto `a, k ≥ 0` and halved until the exact objective goes down.
///
/// The iterates stay non-negative, so the `min(0, ·)²` terms of `a` and `k` are zero throughout; their
/// weight is 10⁴ times the data's curvature per vertex, so their own minimiser is within rounding of the
/// bound anyway, and treating them as the bound they nearly are is what keeps Newton from thrashing
/// between active sets (a semi-smooth Newton on the penalty does).
fn albedo_specular_step(
    problem: &Problem,
    moments: &Moments,
    point: &mut Point,
    weights: Weights,
    scales: Scales,
    settings: FastSettings,
) -> Result<(), SolverError> {
    let vcount = problem.vertex_count();
    let (factor, mirror) = linear_factors(problem, moments, &point.params);
    let chroma = point.params.chroma;
    let blocks = hessian_blocks(moments, &factor, &mirror, chroma, scales, vcount);
    let product = |y: &[[f64; 4]]| hessian_product(moments, &factor, &mirror, chroma, scales, y);
    let unpack = |params: &Params| -> Vec<[f64; 4]> {
        (0..vcount)
            .map(|v| {
                let a = params.albedo[v];
                [a[0], a[1], a[2], params.k[v]]
            })
            .collect()
    };
    for _ in 0..settings.newton_rounds {
        let x = unpack(&point.params);
        let g = unpack(&point.grad);
        // Bertsekas' ε-active set: an entry near the bound whose gradient pushes it down is held there, so
        // that a Newton step does not carry it far below and lose the step to the projection.
        let eps = (0..vcount)
            .map(|v| {
                (0..4)
                    .map(|k| {
                        let d = blocks[v][k][k].max(1e-300);
                        (x[v][k] - (x[v][k] - g[v][k] / d).max(0.0)).abs()
                    })
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
            .min(1e-3);
        let free: Vec<[bool; 4]> = (0..vcount)
            .map(|v| [0, 1, 2, 3].map(|k| x[v][k] > eps || g[v][k] < 0.0))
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
        let restrict = |y: &mut [[f64; 4]]| {
            for (yv, fv) in y.iter_mut().zip(&free) {
                for k in 0..4 {
                    if !fv[k] {
                        yv[k] = 0.0;
                    }
                }
            }
        };
        let system = |y: &[[f64; 4]]| -> Vec<[f64; 4]> {
            let mut h = product(y);
            for (v, hv) in h.iter_mut().enumerate() {
                for k in 0..4 {
                    hv[k] += damping(v, k) * y[v][k];
                }
            }
            restrict(&mut h);
            h
        };
        let mut rhs: Vec<[f64; 4]> = g.iter().map(|gv| gv.map(|e| -e)).collect();
        restrict(&mut rhs);
        let delta = conjugate_gradients(&system, &precondition, &rhs, settings.cg_iterations);
        let mut improved = false;
        for t in [1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625] {
            let mut candidate = point.params.clone();
            for v in 0..vcount {
                let y = [0, 1, 2, 3].map(|k| (x[v][k] + t * delta[v][k]).max(0.0));
                candidate.albedo[v] = [y[0], y[1], y[2]];
                candidate.k[v] = y[3];
            }
            if point.try_replace(problem, moments, candidate, weights)? {
                improved = true;
                break;
            }
        }
        if !improved {
            break;
        }
    }
    Ok(())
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
    moments: &Moments,
    params: &Params,
    weights: Weights,
) -> Option<Params> {
    let n = problem.usable().max(1) as f64;
    let chroma = params.chroma;
    let light = &params.light;
    let (shading, diffuse) = diffuse_radiance(problem, params);
    // Per view: β = Σ σ (G d − b), α = Σ σ (G σ), U = Σ_x (I − D)(I − D)ᵀ.
    let parts: Vec<([f64; 3], f64, [[f64; 3]; 3])> = moments
        .views
        .par_iter()
        .map(|vm| {
            let m = vm.vertices.len();
            let d: Vec<[f64; 3]> = vm.vertices.iter().map(|&v| diffuse[v as usize]).collect();
            let sigma: Vec<[f64; 1]> = vm
                .vertices
                .iter()
                .zip(&vm.mirror_basis)
                .map(|(&v, y)| [params.k[v as usize] * dot9(light, y)])
                .collect();
            let mut gd = vec![[0.0; 3]; m];
            let mut gs = vec![[0.0; 1]; m];
            vm.apply(&d, &mut gd);
            vm.apply(&sigma, &mut gs);
            let (mut beta, mut alpha) = ([0.0; 3], 0.0);
            for l in 0..m {
                let b = vm.b[l];
                for c in 0..3 {
                    beta[c] += sigma[l][0] * (gd[l][c] - b[c]);
                }
                alpha += sigma[l][0] * gs[l][0];
            }
            (beta, alpha, vm.residual_second_moment(&d, &gd))
        })
        .collect();
    let (mut beta, mut alpha, mut u) = ([0.0; 3], 0.0, [[0.0; 3]; 3]);
    for (b, a, uu) in &parts {
        for r in 0..3 {
            beta[r] += b[r];
            for c in 0..3 {
                u[r][c] += uu[r][c];
            }
        }
        alpha += a;
    }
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
