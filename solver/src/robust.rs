//! The default variant's stage 2 (DESIGN.md, "Where the paper's method breaks"): the dichromatic model
//! `I_j(x) = D_j(x) + g_j(x) C` with the diffuse given per vertex of a mesh fine enough that one vertex covers
//! about one pixel, and a prior that makes the least specular consistent with all views the answer.
//!
//! Objective (each term a mean over the samples, as the paper's energies):
//! `E = mean ρ(I − D − g C) + 2μ · mean g`, `g ≥ 0`, with `ρ` the Huber loss of the residual's length.
//! The `2μ g` term is an L1 prior on the specular: it is what the paper's stage 2 lacks. Without it the
//! objective is flat along "lower a vertex's diffuse along C, raise g in every pixel that sees it"; with it the
//! least specular wins, so the diffuse along C rises until the views that do not see a highlight there are
//! fitted, and only residuals that stand clear of the noise along C become specular.
//!
//! It is solved by alternating closed forms, which makes it fast and free of learning rates:
//! - given `D`, each pixel's `g = max(0, ⟨I − D, C⟩ − μ)` (‖C‖ = 1): the soft threshold that minimises
//!   `(⟨I − D, C⟩ − g)² + 2μ g` over `g ≥ 0` ([`specular_from_residual`](crate::robust::specular_from_residual));
//! - given `g`, each vertex's diffuse is the barycentric-weighted mean of `I − g C` over all its
//!   observations, every observation weighted by the Huber weight of its residual (one IRLS step), so that
//!   pixels the mesh maps to the wrong surface point (misregistration, silhouettes, dents) count less.
//!
//! With the soft threshold the problem is convex (quadratic plus a linear term under a sign constraint).
//! What the rounds run is not exactly that: `g` is thresholded on the residual smoothed within each view and
//! debiased by the garrote (see `view_round`), so they do not settle at its minimum, and the objective they
//! report rises a little from round to round. Started from the mean of all observations, above the answer,
//! they bring the diffuse down to it in a few rounds, then keep lowering the vertices that every view sees
//! specular; their count, not a tolerance, ends them
//! ([`DEFAULT_ROUNDS`](crate::robust::DEFAULT_ROUNDS)). Every round after a pass's first is over-relaxed
//! ([`DEFAULT_RELAXATION`](crate::robust::DEFAULT_RELAXATION)): the diffuse moves 1.8 times the plain step,
//! which reaches in 4 rounds what plain rounds reach in 7.
//!
//! The light's chromaticity `C` is estimated before, from the cross-view differences of every fine vertex
//! ([`chroma_from_cross_view`](crate::robust::chroma_from_cross_view)): a surface point seen with and without its highlight differs by `g C` alone,
//! so the largest such differences point along `C`, whatever the surface's own colour.

use rayon::prelude::*;

use crate::energy::{EnergyTerms, Problem};
use crate::model::render3;
use crate::model::widen;
use crate::reduce::{add_chunk_weighted, scatter_to_vertices, VertexSum};
use crate::sample_image::{blur_over_samples_into, BlurBuffers, SampleCoverage};
use crate::samples::{view_direction, weights_from_bary, SampleColours, ViewSamples, SAMPLE_CHUNK};

/// The least cosine between a vertex's normal and its direction to the camera for a view to enter the
/// chromaticity estimate (60° off the normal at most).
const MIN_FACING: f64 = 0.5;

/// The default of [`RobustSettings::iterations`]: the alternation's rounds of the first pass. Over-relaxed
/// by [`DEFAULT_RELAXATION`], 4 rounds go where 7 plain ones do, and score better on the synthetic faces than
/// the 6 plain rounds of before (EVALUATION.md, "The robust alternation's rounds").
pub const DEFAULT_ROUNDS: u32 = 4;

/// The default of [`RobustSettings::relaxation`]: each round after a pass's first moves the diffuse 1.8
/// times the plain alternation's step, `D ← D + β (T(D) − D)`.
///
/// Why: started from the mean of all observations, above the answer, the plain rounds lower the diffuse of
/// the highlights' vertices by a shrinking fraction of what is left, so most of the rounds' time goes into
/// small steps in one direction. They are also a stopping rule: where every view's residual along `C`
/// clears the prior, the garrote's debiasing leaves `g` nearly the whole residual and the diffuse keeps
/// sinking a little each round, so the synthetic faces' RMSE is best after about 8-12 plain rounds and worse
/// after 24 (EVALUATION.md). A longer step reaches the same place in fewer passes over the samples: 4
/// rounds at 1.8 land about an eighth as far from plain 7 rounds' diffuse as plain 4 rounds do (a unit
/// test holds it to a quarter), for 5 passes instead of 8. Below 2 the step still shrinks the modes that one plain round settles
/// (for them the factor is `1 − β`, here −0.8). The first round of a pass takes the plain step: from the
/// mean of all observations it is the large fall of the highlights' vertices, which lengthened would
/// undershoot far.
pub const DEFAULT_RELAXATION: f64 = 1.8;

/// The settings of [`robust_separation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustSettings {
    /// `μ`, the weight of the L1 prior on `g` (linear radiance units along the unit `C`).
    pub prior: f64,
    /// Alternation rounds.
    pub iterations: usize,
    /// Over-relaxation `β` of the rounds after the first: the diffuse moves `β` times the plain step
    /// (1: the plain alternation; see [`DEFAULT_RELAXATION`]).
    pub relaxation: f64,
    /// Huber threshold `δ` of the residual length (linear units).
    pub huber: f64,
    /// Standard deviation in pixels of the Gaussian that smooths the residual along `C` within each view
    /// before the threshold (0: none). Highlights are smooth lobes; sensor noise and the texture the mesh
    /// misregisters by a pixel or two are not, and would otherwise become specular.
    pub smoothing: f64,
    /// Weight `w` of the intensity-ratio cue in the output's specular, `g = (1 − w) g_cross + w g_ratio'`,
    /// with `g_ratio'` the ratio cue capped at a few times `g_cross` ([`crate::specular::ratio`]; 0: the
    /// cross-view cue alone).
    pub ratio_weight: f64,
}

impl Default for RobustSettings {
    fn default() -> Self {
        RobustSettings {
            // About twice the sensor noise of a mid-tone pixel along C (≈ 0.006 linear for 8-bit sRGB
            // input): smaller lets noise become specular, larger leaves faint highlights in.
            prior: 0.01,
            iterations: DEFAULT_ROUNDS as usize,
            relaxation: DEFAULT_RELAXATION,
            huber: 0.03,
            smoothing: 1.5,
            ratio_weight: crate::specular::ratio::DEFAULT_RATIO_WEIGHT,
        }
    }
}

/// What [`robust_separation`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustResult {
    /// Diffuse radiance per (fine) vertex, RGB (f32: at 24 Mpixel the fine mesh has tens of millions of
    /// vertices, and the outputs are 8- or 16-bit).
    pub diffuse: Vec<[f32; 3]>,
    /// Specular intensity per sample of every view.
    pub g: Vec<Vec<f32>>,
    /// The objective before every round and at the end: `data` the mean Huber residual, `nn` the L1 prior
    /// `2μ mean g`, `osp` 0; `total` their sum.
    pub history: Vec<EnergyTerms>,
    /// The mean of every observation (the diffuse of vertices no sample sees): a [`RobustStart`] passes it on.
    pub global: [f64; 3],
}

/// The `g ≥ 0` minimising `(⟨r, C⟩ − g)² + 2μ g` for a unit `C`: the residual along `C` soft-thresholded by
/// `μ`. The separation decides the support this way (on the smoothed residual) and then debiases the values
/// with the garrote (see `view_specular`).
pub fn specular_from_residual(r: [f64; 3], chroma: [f64; 3], prior: f64) -> f64 {
    let along = r[0] * chroma[0] + r[1] * chroma[1] + r[2] * chroma[2];
    (along - prior).max(0.0)
}

fn huber_weight(len: f64, delta: f64) -> f64 {
    if len <= delta {
        1.0
    } else {
        delta / len
    }
}

fn huber_loss(len: f64, delta: f64) -> f64 {
    if len <= delta {
        len * len
    } else {
        delta * (2.0 * len - delta)
    }
}

/// Per vertex, the barycentric-weighted sum of `f(view, sample)` over every view's samples (RGB and
/// weight); `weight(view, sample)` scales each sample's barycentric weights.
fn vertex_means(
    problem: &Problem,
    value: impl Fn(usize, &ViewSamples, usize) -> ([f64; 3], f64) + Sync,
) -> Vec<[f32; 4]> {
    let mut acc = vec![[0.0f32; 4]; problem.vertex_count()];
    let mut scratch = Vec::new();
    for (j, view) in problem.views.iter().enumerate() {
        add_view_to_vertices(view, &mut scratch, &mut acc, |s| value(j, view, s));
    }
    acc
}

/// Adds one view's share of [`vertex_means`] into `acc`: `value(sample)` is the sample's RGB and weight.
fn add_view_to_vertices(
    view: &ViewSamples,
    scratch: &mut Vec<[f64; 4]>,
    acc: &mut [impl VertexSum],
    value: impl Fn(usize) -> ([f64; 3], f64) + Sync,
) {
    scatter_to_vertices(
        view,
        scratch,
        None,
        acc,
        |c, local, _| add_chunk_weighted(view, c, local, &value),
        |()| {},
    );
}

/// `out[v]` = the mean of vertex `v`'s sums (`fallback` where its weight is nothing), in place: the diffuse of
/// a round replaces the previous one without a second copy of the fine mesh's diffuse.
fn normalise_into(sum: &[[f32; 4]], fallback: [f64; 3], out: &mut [[f32; 3]]) {
    relax_into(sum, fallback, 1.0, out)
}

/// `out[v] ← out[v] + β (mean − out[v])`, with `mean` as in [`normalise_into`] (which is `β` = 1), in place
/// and clamped at 0 (a radiance): the over-relaxed round of [`DEFAULT_RELAXATION`].
fn relax_into(sum: &[[f32; 4]], fallback: [f64; 3], beta: f64, out: &mut [[f32; 3]]) {
    out.par_iter_mut().zip(sum).for_each(|(o, a)| {
        let a = a.map(f64::from);
        let mean = if a[3] > 1e-9 {
            [a[0] / a[3], a[1] / a[3], a[2] / a[3]]
        } else {
            fallback
        };
        *o = relaxed(o.map(f64::from), mean, beta).map(|x| x as f32);
    });
}

/// The over-relaxed step from `old` towards `plain` (the alternation's own next value): `old + β (plain −
/// old)`, clamped at 0; exactly `plain` at `β` = 1.
///
/// ```
/// use hlr_solver::robust::relaxed;
/// // From 0.5 the plain round goes to 0.4; 1.8 times its step goes to 0.32.
/// let d = relaxed([0.5, 0.3, 0.1], [0.4, 0.3, 0.05], 1.8);
/// assert!((d[0] - 0.32).abs() < 1e-12 && d[1] == 0.3);
/// // A radiance stays non-negative: 0.02 + 1.8 × (0 − 0.02) is below 0.
/// assert_eq!(relaxed([0.0, 0.0, 0.02], [0.0, 0.0, 0.0], 1.8)[2], 0.0);
/// assert_eq!(relaxed([0.5, 0.3, 0.1], [0.4, 0.3, 0.05], 1.0), [0.4, 0.3, 0.05]);
/// ```
pub fn relaxed(old: [f64; 3], plain: [f64; 3], beta: f64) -> [f64; 3] {
    if beta == 1.0 {
        return plain;
    }
    [0, 1, 2].map(|k| (old[k] + beta * (plain[k] - old[k])).max(0.0))
}

/// The light's chromaticity from cross-view differences: for every vertex seen (with enough weight) by two
/// or more views, the difference between its brightest and its darkest view's mean observation; the
/// normalised sum of the largest `fraction` of these differences (by their sum over channels), negative
/// channels clamped to 0. `None` when no vertex is seen twice or the differences sum to nothing.
pub fn chroma_from_cross_view(problem: &Problem, fraction: f64) -> Option<[f64; 3]> {
    let n = problem.vertex_count();
    // Each vertex's darkest and brightest view mean, as f32 (12 bytes each instead of 32: at 24 Mpixel the
    // subdivided mesh has tens of millions of vertices); brightness is the sum of the channels.
    let lum = |m: &[f32; 3]| f64::from(m[0]) + f64::from(m[1]) + f64::from(m[2]);
    let mut lo = vec![[f32::INFINITY; 3]; n];
    let mut hi = vec![[f32::NEG_INFINITY; 3]; n];
    // Each view's sums, f32 (16 bytes a vertex instead of 32; the chunks sum in f64).
    let mut acc = vec![[0.0f32; 4]; n];
    let mut scratch = Vec::new();
    for view in &problem.views {
        // `acc` is zero here: the scatter writes only the view's seen vertices, and the update below
        // clears them again after use, so a view costs its own vertices, not the whole mesh.
        add_view_to_vertices(view, &mut scratch, &mut acc, |s| {
            (view.rgb(s).map(f64::from), 1.0)
        });
        let (positions, normals) = (&problem.positions, &problem.normals);
        lo.par_chunks_mut(64)
            .zip(hi.par_chunks_mut(64))
            .zip(acc.par_chunks_mut(64))
            .zip(view.seen.par_iter())
            .enumerate()
            .filter(|(_, (_, &bits))| bits != 0)
            .for_each(|(word, (((lo, hi), acc), &bits))| {
                for (i, ((l, h), a)) in lo.iter_mut().zip(hi).zip(acc).enumerate() {
                    if bits >> i & 1 == 0 {
                        continue;
                    }
                    let v = 64 * word + i;
                    // Half a pixel's weight at least (a vertex at the edge of a view's coverage is too
                    // noisy), and facing the camera: near the silhouette the mesh's error maps the backdrop
                    // or another part of the surface onto the vertex, and those differences are not along C.
                    let o = view_direction(widen(positions[v]), view.centre);
                    let n = widen(normals[v]);
                    let facing = o[0] * n[0] + o[1] * n[1] + o[2] * n[2];
                    if a[3] >= 0.5 && facing >= MIN_FACING {
                        let m = [0, 1, 2].map(|k| a[k] / a[3]);
                        let bright = lum(&m);
                        if bright < lum(l) {
                            *l = m;
                        }
                        if bright > lum(h) {
                            *h = m;
                        }
                    }
                    *a = [0.0; 4];
                }
            });
    }
    drop(acc);
    // In parallel, in vertex order (rayon's collect keeps it): the selection and the sum below see the
    // differences as a serial pass would give them.
    let mut diffs: Vec<[f64; 4]> = lo
        .par_iter()
        .zip(&hi)
        .filter(|(l, h)| lum(l).is_finite() && lum(h) > lum(l))
        .map(|(l, h)| {
            let d = [0, 1, 2].map(|k| f64::from(h[k]) - f64::from(l[k]));
            [d[0], d[1], d[2], d[0] + d[1] + d[2]]
        })
        .collect();
    drop((lo, hi));
    if diffs.is_empty() {
        return None;
    }
    let keep = ((diffs.len() as f64 * fraction).ceil() as usize).clamp(1, diffs.len());
    diffs.select_nth_unstable_by(keep - 1, |a, b| b[3].total_cmp(&a[3]));
    let mut sum = [0.0f64; 3];
    for d in &diffs[..keep] {
        for k in 0..3 {
            sum[k] += d[k];
        }
    }
    let sum = sum.map(|x| x.max(0.0));
    let len = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt();
    (len > 0.0 && len.is_finite()).then(|| sum.map(|x| x / len))
}

/// One view's half of a round at a per-vertex diffuse, in buffers kept from view to view and round to
/// round: each sample's `g` and Huber weight. f32 throughout: they are per-sample arrays of the largest
/// view (tens of millions at 24 Mpixel), the values are radiances of 8- or 16-bit images, and the sums
/// taken from them are f64.
#[derive(Debug, Default)]
struct RoundBuffers {
    /// The residual `I − D` per sample.
    residual: Vec<[f32; 3]>,
    /// The residual along `C` per sample.
    along: Vec<f32>,
    /// `g` per sample: the residual along `C`, smoothed within the view, through the garrote of `μ`.
    g: Vec<f32>,
    blur: BlurBuffers,
    /// Each view's blurred coverage (by view index), made in its first round.
    coverage: Vec<Option<SampleCoverage>>,
    /// Seconds spent in each step of the rounds, over every view and round (debug-level timings).
    seconds: StepSeconds,
}

/// Seconds spent in each step of the rounds (logged at debug level).
#[derive(Debug, Default, Clone, Copy)]
struct StepSeconds {
    residual: f64,
    blur: f64,
    weights: f64,
    sums: f64,
}

/// Samples per chunk of the view's sums of the loss and of `g`: fixed, so that they are added in the
/// same order whatever the number of threads, and those of the scatter ([`SAMPLE_CHUNK`]), so that a pass
/// whose weights go straight into the sums for the next diffuse adds its loss as one that only scores.
const SHARE_CHUNK: usize = SAMPLE_CHUNK;

/// One pass of the alternation over every view at a diffuse (see `robust_separation`).
struct Pass {
    /// Per vertex, the Huber-weighted sums of `I − g C` and of the weights (empty when not asked for).
    sums: Vec<[f32; 4]>,
    /// Sum over all samples of the Huber loss.
    loss: f64,
    /// Sum over all samples of `g`.
    g_sum: f64,
    /// Every view's `g` (only in the last pass).
    g: Vec<Vec<f32>>,
}

/// The view's share of the objective: sums over its samples of the Huber loss and of `g`.
struct ViewShare {
    loss: f64,
    g_sum: f64,
}

/// Each sample's residual `I − D` (as [`render3`] renders `D`) and its component along `chroma`, chunk by
/// chunk: a chunk first gathers the diffuse of the vertices in its table (sorted ids, so the reads of the
/// fine mesh's diffuse run forward through memory instead of jumping three times a sample), then its
/// samples read their corners from that small copy. The values are those of [`render3`] bit for bit.
fn residuals_into(
    view: &ViewSamples,
    diffuse: &[[f32; 3]],
    chroma: [f64; 3],
    residual: &mut Vec<[f32; 3]>,
    along: &mut Vec<f32>,
) {
    residual.resize(view.len(), [0.0; 3]);
    along.resize(view.len(), 0.0);
    residual
        .par_chunks_mut(SAMPLE_CHUNK)
        .zip(along.par_chunks_mut(SAMPLE_CHUNK))
        .enumerate()
        .for_each_init(Vec::new, |local: &mut Vec<[f32; 3]>, (c, (res, alo))| {
            local.clear();
            local.extend(view.chunk_table(c).iter().map(|&v| diffuse[v as usize]));
            let range = view.chunk_range(c);
            let chunk = ResidualChunk {
                corner: &view.corner[range.clone()],
                bary: &view.bary[range.clone()],
                diffuse: local,
                chroma,
            };
            // The colours' storage is matched once per chunk, not once per sample.
            match &view.colours {
                SampleColours::Linear(v) => chunk.residuals(&v[range], |c| *c, res, alo),
                SampleColours::Codes8(codes, t) => {
                    chunk.residuals(&codes[range], |c| c.map(|k| t[usize::from(k)]), res, alo)
                }
                SampleColours::Codes16(codes, t) => {
                    chunk.residuals(&codes[range], |c| c.map(|k| t[usize::from(k)]), res, alo)
                }
            }
        });
}

/// One chunk's samples for [`residuals_into`]: their corners (into `diffuse`, the chunk's copy of its
/// vertices' diffuse) and barycentric weights.
struct ResidualChunk<'a> {
    corner: &'a [[u16; 3]],
    bary: &'a [[f32; 2]],
    diffuse: &'a [[f32; 3]],
    chroma: [f64; 3],
}

impl ResidualChunk<'_> {
    /// The residual `I − D` and its component along `chroma` of each sample, `rgb` giving its linear colour
    /// from its stored one (the arithmetic of [`render3`], in the same order).
    #[inline(always)]
    fn residuals<T>(
        &self,
        colours: &[T],
        rgb: impl Fn(&T) -> [f32; 3],
        res: &mut [[f32; 3]],
        alo: &mut [f32],
    ) {
        let samples = colours.iter().zip(self.corner).zip(self.bary);
        for ((r, a), ((colour, corner), &bary)) in res.iter_mut().zip(alo.iter_mut()).zip(samples) {
            let i = rgb(colour).map(f64::from);
            let w = weights_from_bary(bary);
            let mut dd = [0.0f64; 3];
            for (t, &l) in corner.iter().enumerate() {
                let d = self.diffuse[l as usize];
                for k in 0..3 {
                    dd[k] += w[t] * f64::from(d[k]);
                }
            }
            *r = [0, 1, 2].map(|k| (i[k] - dd[k]) as f32);
            *a = (0..3)
                .map(|k| f64::from(r[k]) * self.chroma[k])
                .sum::<f64>() as f32;
        }
    }
}

/// One round of `view` at `diffuse` into `buf` (`g`), and its share of the objective: the residual `I − D` is
/// rendered once and gives `g`, the Huber weights and the loss. With `sums` the weights go straight into the
/// per-vertex sums for the next diffuse, which then needs no rendering: it averages `I − g C` (the weights are
/// made in the scatter's chunks, not stored per sample and read back).
fn view_round(
    (j, view): (usize, &ViewSamples),
    diffuse: &[[f32; 3]],
    chroma: [f64; 3],
    settings: &RobustSettings,
    buf: &mut RoundBuffers,
    sums: Option<(&mut Vec<[f64; 4]>, &mut [[f32; 4]])>,
) -> ViewShare {
    let t0 = std::time::Instant::now();
    residuals_into(view, diffuse, chroma, &mut buf.residual, &mut buf.along);
    let t1 = std::time::Instant::now();
    if buf.coverage.len() <= j {
        buf.coverage.resize(j + 1, None);
    }
    blur_over_samples_into(
        view,
        &buf.along,
        settings.smoothing,
        &mut buf.blur,
        &mut buf.coverage[j],
        &mut buf.g,
    );
    // The non-negative garrote of the L1 prior's support: zero below μ like the soft threshold, but
    // `a − μ²/a` above it, so a clear highlight is removed whole instead of being shrunk by μ everywhere.
    let t2 = std::time::Instant::now();
    let mu = settings.prior;
    buf.g.par_iter_mut().with_min_len(4096).for_each(|a| {
        let x = f64::from(*a);
        *a = if x > mu {
            (x - mu * mu / x) as f32
        } else {
            0.0
        };
    });
    let delta = settings.huber;
    // Sample `s`'s Huber weight, added into `share` with its loss and its `g`.
    let (residual, g) = (&buf.residual, &buf.g);
    let weigh = |s: usize, share: &mut [f64; 2]| -> f64 {
        let gs = f64::from(g[s]);
        let r = residual[s];
        let e = [0, 1, 2].map(|k| f64::from(r[k]) - gs * chroma[k]);
        let len = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
        share[0] += huber_loss(len, delta);
        share[1] += gs;
        // The weight as the sums always took it: stored as f32.
        f64::from(huber_weight(len, delta) as f32)
    };
    let mut shares: Vec<[f64; 2]> = Vec::new();
    match sums {
        Some((scratch, sums)) => {
            scatter_to_vertices(
                view,
                scratch,
                None,
                sums,
                |c, local, _| {
                    let mut share = [0.0f64; 2];
                    add_chunk_weighted(view, c, local, |s| {
                        let w = weigh(s, &mut share);
                        let i = view.rgb(s).map(f64::from);
                        let gs = f64::from(g[s]);
                        ([0, 1, 2].map(|k| i[k] - gs * chroma[k]), w)
                    });
                    share
                },
                |share| shares.push(share),
            );
            buf.seconds.sums += t2.elapsed().as_secs_f64();
        }
        None => {
            shares = (0..view.len().div_ceil(SHARE_CHUNK))
                .into_par_iter()
                .map(|c| {
                    let mut share = [0.0f64; 2];
                    for s in c * SHARE_CHUNK..((c + 1) * SHARE_CHUNK).min(view.len()) {
                        weigh(s, &mut share);
                    }
                    share
                })
                .collect();
            buf.seconds.weights += t2.elapsed().as_secs_f64();
        }
    }
    let (loss, g_sum) = shares
        .iter()
        .fold((0.0, 0.0), |(l, g), s| (l + s[0], g + s[1]));
    buf.seconds.residual += (t1 - t0).as_secs_f64();
    buf.seconds.blur += (t2 - t1).as_secs_f64();
    ViewShare { loss, g_sum }
}

/// The light's chromaticity re-estimated from a separation: the normalised sum of the residuals
/// `I − G_j ⊙ D` of the samples with the largest `fraction` of `g` (negative channels clamped to 0), with
/// `gains[j]` the view's exposure and white-balance gain per channel `G_j`
/// ([`crate::specular::evidence::view_gains`]; 1 where a view has none). `D` is the mean of the views that
/// see no highlight, not their darkest one, so unlike [`chroma_from_cross_view`] the texture's noise does
/// not bias the direction towards the surface's colour; and with the gains, a view photographed brighter
/// does not add its surface's colour (`(G_j − 1) ⊙ D`) to its highlights' residuals. `None` when no sample
/// is specular.
pub fn chroma_from_residuals(
    problem: &Problem,
    diffuse: &[[f32; 3]],
    g: &[Vec<f32>],
    gains: &[[f32; 3]],
    fraction: f64,
) -> Option<[f64; 3]> {
    // The positive g of every sample, and then the samples at or above the threshold, found in parallel in
    // sample order (rayon's collect keeps it): the residuals are summed in the order of a serial pass.
    let mut all: Vec<f32> = g
        .par_iter()
        .flat_map_iter(|g| g.iter().copied().filter(|&x| x > 0.0))
        .collect();
    if all.is_empty() {
        return None;
    }
    let keep = ((all.len() as f64 * fraction).ceil() as usize).clamp(1, all.len());
    let (_, &mut threshold, _) = all.select_nth_unstable_by(keep - 1, |a, b| b.total_cmp(a));
    drop(all);
    let mut sum = [0.0f64; 3];
    for (j, (view, g)) in problem.views.iter().zip(g).enumerate() {
        let gain = gains.get(j).copied().unwrap_or([1.0; 3]);
        let specular: Vec<usize> = g
            .par_iter()
            .enumerate()
            .filter(|&(_, &gs)| gs >= threshold)
            .map(|(s, _)| s)
            .collect();
        for s in specular {
            let dd = render3(view, s, diffuse);
            for k in 0..3 {
                sum[k] += f64::from(view.rgb(s)[k]) - f64::from(gain[k]) * dd[k];
            }
        }
    }
    let sum = sum.map(|x| x.max(0.0));
    let len = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt();
    (len > 0.0 && len.is_finite()).then(|| sum.map(|x| x / len))
}

/// Where a [`robust_separation`] starts again from an earlier one's end (a pass under a corrected
/// chromaticity): its diffuse, and the mean of every observation, which does not depend on the pass.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustStart {
    /// Diffuse radiance per (fine) vertex.
    pub diffuse: Vec<[f32; 3]>,
    /// [`RobustResult::global`] of the earlier pass.
    pub global: [f64; 3],
}

/// Runs the alternation (see the module documentation) for a unit chromaticity `chroma`, from the mean of
/// every vertex's observations or from `start` (a diffuse per vertex and the observations' mean).
pub fn robust_separation(
    problem: &Problem,
    chroma: [f64; 3],
    settings: &RobustSettings,
    start: Option<RobustStart>,
    on_round: &mut dyn FnMut(usize, &EnergyTerms),
) -> RobustResult {
    let mu = settings.prior;
    let total = problem.usable().max(1) as f64;
    // The mean of all observations gives the fallback of unseen vertices and, without `start`, the first
    // diffuse; its sums (four f64 per fine vertex) go before the rounds. A start holds both: the sums are
    // a scatter of every sample (a second or more at 12 views of 24 Mpixel) and would give the same again.
    let (global, mut diffuse) = match start {
        Some(RobustStart { diffuse, global }) if diffuse.len() == problem.vertex_count() => {
            (global, diffuse)
        }
        _ => {
            let all = vertex_means(problem, |_, v, s| (v.rgb(s).map(f64::from), 1.0));
            let s = all.iter().fold([0.0f64; 4], |mut a, b| {
                for k in 0..4 {
                    a[k] += f64::from(b[k]);
                }
                a
            });
            let global = [0, 1, 2].map(|k| s[k] / s[3].max(1e-9));
            let mut d = vec![[0.0; 3]; problem.vertex_count()];
            normalise_into(&all, global, &mut d);
            (global, d)
        }
    };
    let mut history = Vec::with_capacity(settings.iterations + 1);

    // A pass at a diffuse, view after view: its g and Huber weights give its share of the objective and of
    // the sums for the next diffuse (when `next`), then are dropped, so one view's round buffers live at a
    // time; the last pass keeps g (as f32) for the output. The sums are the same, added in the same order, as
    // a pass over all views' g and weights would give.
    // `sums` is the previous pass's buffer, reused (zeroed) so that two never live at once.
    let mut buf = RoundBuffers::default();
    let mut pass_at =
        |diffuse: &[[f32; 3]], mut sums: Vec<[f32; 4]>, next: bool, keep_g: bool| -> Pass {
            sums.clear();
            if next {
                sums.resize(problem.vertex_count(), [0.0f32; 4]);
            } else {
                sums.shrink_to_fit();
            }
            let mut pass = Pass {
                sums,
                loss: 0.0,
                g_sum: 0.0,
                g: Vec::new(),
            };
            let mut scratch = Vec::new();
            for (j, view) in problem.views.iter().enumerate() {
                let sums = next.then_some((&mut scratch, &mut pass.sums[..]));
                let share = view_round((j, view), diffuse, chroma, settings, &mut buf, sums);
                pass.loss += share.loss;
                pass.g_sum += share.g_sum;
                if keep_g {
                    pass.g.push(buf.g.clone());
                }
            }
            pass
        };
    let terms_of = |pass: &Pass| -> EnergyTerms {
        let data = pass.loss / total;
        let nn = 2.0 * mu * pass.g_sum / total;
        EnergyTerms {
            total: data + nn,
            data,
            nn,
            osp: 0.0,
        }
    };

    let rounds = settings.iterations;
    let mut pass = pass_at(&diffuse, Vec::new(), rounds > 0, rounds == 0);
    for round in 0..rounds {
        let terms = terms_of(&pass);
        on_round(round, &terms);
        history.push(terms);
        let beta = if round == 0 { 1.0 } else { settings.relaxation };
        relax_into(&pass.sums, global, beta, &mut diffuse);
        let sums = std::mem::take(&mut pass.sums);
        pass = pass_at(&diffuse, sums, round + 1 < rounds, round + 1 == rounds);
    }
    let terms = terms_of(&pass);
    on_round(rounds, &terms);
    history.push(terms);
    tracing::debug!(
        residual_s = buf.seconds.residual,
        blur_s = buf.seconds.blur,
        weights_s = buf.seconds.weights,
        sums_s = buf.seconds.sums,
        "robust rounds' steps"
    );
    let g = pass.g;
    RobustResult {
        diffuse,
        g,
        history,
        global,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::SampleColours;
    use crate::test_scene::problem_with_random_images;

    #[test]
    fn a_view_photographed_brighter_does_not_tint_the_light_colour() {
        // A skin-coloured diffuse everywhere; view 0 photographed 1.6 times brighter (red a little more),
        // and every view's highlight along a cool light colour at every sample whose index is a multiple of
        // 50.
        let mut problem = problem_with_random_images(5, 2, 3, 32);
        let skin = [0.5f32, 0.3, 0.2];
        let light = {
            let c = [0.5f64, 0.6, 0.8];
            let l = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            c.map(|x| x / l)
        };
        let gains = [[1.7f32, 1.6, 1.5], [1.0; 3], [1.0; 3]];
        let diffuse = vec![skin; problem.vertex_count()];
        let mut g = Vec::new();
        for (j, view) in problem.views.iter_mut().enumerate() {
            let gv: Vec<f32> = (0..view.len())
                .map(|s| if s % 50 == 0 { 0.3 } else { 0.0 })
                .collect();
            let colours = (0..view.len())
                .map(|s| [0, 1, 2].map(|c| gains[j][c] * skin[c] + gv[s] * light[c] as f32))
                .collect();
            view.colours = SampleColours::Linear(colours);
            g.push(gv);
        }
        let angle = |c: [f64; 3]| {
            let d: f64 = (0..3).map(|k| c[k] * light[k]).sum();
            d.min(1.0).acos().to_degrees()
        };
        let unit = vec![[1.0f32; 3]; 3];
        let without = chroma_from_residuals(&problem, &diffuse, &g, &unit, 0.02).unwrap();
        let with = chroma_from_residuals(&problem, &diffuse, &g, &gains, 0.02).unwrap();
        assert!(angle(with) < 0.01, "{} degrees", angle(with));
        assert!(angle(without) > 5.0, "{} degrees", angle(without));
        // Fewer gains than views: the others count as 1.
        let short = chroma_from_residuals(&problem, &diffuse, &g, &gains[..1], 0.02).unwrap();
        assert!(angle(short) < 0.01);
    }

    #[test]
    fn residuals_below_the_prior_along_c_are_not_specular() {
        let c = [0.6, 0.64, 0.48];
        assert_eq!(specular_from_residual([0.005, 0.005, 0.005], c, 0.01), 0.0);
        assert_eq!(specular_from_residual([-0.2, 0.1, 0.0], c, 0.01), 0.0);
        let g = specular_from_residual([0.06, 0.064, 0.048], c, 0.01);
        assert!((g - 0.09).abs() < 1e-12, "{g}");
        // Perpendicular residuals do not enter g.
        let g = specular_from_residual([0.64, -0.6, 0.0], c, 0.0);
        assert!(g.abs() < 1e-12);
    }

    #[test]
    fn a_warm_start_carries_the_observations_mean_it_would_recompute() {
        let problem = crate::test_scene::problem_with_random_images(5, 2, 3, 64);
        let settings = RobustSettings {
            iterations: 2,
            ..RobustSettings::default()
        };
        let c1 = [0.6f64, 0.6, 0.52];
        let n1 = (c1[0] * c1[0] + c1[1] * c1[1] + c1[2] * c1[2]).sqrt();
        let c1 = c1.map(|x| x / n1);
        let cold = robust_separation(&problem, c1, &settings, None, &mut |_, _| {});
        // The mean of every observation: each sample's weights sum to one, so it is the samples' mean.
        let (mut sum, mut n) = ([0.0f64; 3], 0.0);
        for view in &problem.views {
            for s in 0..view.len() {
                for (acc, v) in sum.iter_mut().zip(view.rgb(s)) {
                    *acc += f64::from(v);
                }
                n += 1.0;
            }
        }
        for (g, acc) in cold.global.iter().zip(sum) {
            assert!((g - acc / n).abs() < 1e-5, "{:?}", cold.global);
        }
        // It depends on no pass: a run under another chromaticity finds it bit for bit.
        let other = robust_separation(
            &problem,
            [1.0 / 3f64.sqrt(); 3],
            &settings,
            None,
            &mut |_, _| {},
        );
        assert_eq!(other.global, cold.global);
        // A warm start passes it on, and one of the wrong size starts cold.
        let start = RobustStart {
            diffuse: cold.diffuse.clone(),
            global: cold.global,
        };
        let warm = robust_separation(&problem, c1, &settings, Some(start), &mut |_, _| {});
        assert_eq!(warm.global, cold.global);
        let wrong = RobustStart {
            diffuse: vec![[0.5; 3]; 3],
            global: [9.0; 3],
        };
        let again = robust_separation(&problem, c1, &settings, Some(wrong), &mut |_, _| {});
        assert_eq!(again, cold);
    }

    #[test]
    fn four_relaxed_rounds_go_where_seven_plain_ones_do() {
        let problem = crate::test_scene::problem_with_random_images(7, 2, 3, 64);
        let chroma = [0.6f64, 0.6, 0.52];
        let n = chroma.iter().map(|x| x * x).sum::<f64>().sqrt();
        let chroma = chroma.map(|x| x / n);
        let run = |iterations: usize, relaxation: f64| {
            let settings = RobustSettings {
                iterations,
                relaxation,
                ..RobustSettings::default()
            };
            robust_separation(&problem, chroma, &settings, None, &mut |_, _| {}).diffuse
        };
        let distance = |a: &[[f32; 3]], b: &[[f32; 3]]| {
            let s: f64 = a
                .iter()
                .zip(b)
                .flat_map(|(x, y)| (0..3).map(move |k| f64::from(x[k] - y[k]).powi(2)))
                .sum();
            (s / a.len() as f64).sqrt()
        };
        let (plain4, plain7) = (run(4, 1.0), run(7, 1.0));
        let relaxed4 = run(4, DEFAULT_RELAXATION);
        let (near, plain_gap) = (distance(&relaxed4, &plain7), distance(&plain4, &plain7));
        assert!(plain_gap > 1e-3, "the rounds move the diffuse: {plain_gap}");
        assert!(
            near < 0.25 * plain_gap,
            "relaxed 4 from plain 7: {near}; plain 4: {plain_gap}"
        );
        // The first round is the plain one whatever β; β = 1 is the plain alternation bit for bit.
        assert_eq!(run(1, DEFAULT_RELAXATION), run(1, 1.0));
        let settings = RobustSettings {
            iterations: 4,
            ..RobustSettings::default()
        };
        let default = robust_separation(&problem, chroma, &settings, None, &mut |_, _| {});
        assert_eq!(default.diffuse, relaxed4);
    }

    #[test]
    fn huber_weight_and_loss_agree() {
        assert_eq!(huber_weight(0.01, 0.03), 1.0);
        assert!((huber_weight(0.06, 0.03) - 0.5).abs() < 1e-12);
        assert!((huber_loss(0.02, 0.03) - 0.0004).abs() < 1e-12);
        assert!((huber_loss(0.06, 0.03) - 0.03 * 0.09).abs() < 1e-12);
    }
}
