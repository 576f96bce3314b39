//! Evidence before removal: a pixel is made darker only where the data show a highlight.
//!
//! The cross-view cue of [`crate::robust`] calls "specular" whatever a view holds above the least-specular
//! diffuse that all views agree on. On real photographs three other things do that too (DESIGN.md, "Real
//! photographs: what the stage must survive"): exposure and white balance that change from photograph to
//! photograph, texture that a rough mesh misregisters by a few pixels, and noise (the least of ten noisy
//! views is about 1.5 σ low). This module tests each sample's cross-view `g` against them, view by view,
//! after the solve:
//!
//! 1. **Per-view gains.** One gain per view and channel, `G_j`, the median of `I / D` over the view's samples
//!    (the diffuse `D` as the solve left it, highlights being a minority of a view's samples), as
//!    stitching's gain compensation and texturing's exposure correction do, kept to one number a channel so
//!    that it cannot swallow a highlight. The view's own diffuse is then `G_j ⊙ D`: a highlight remover must
//!    not change a photograph's exposure.
//! 2. **Misregistration.** A highlight is brighter, along the light's colour `C`, than the diffuse of every
//!    pixel near it; texture shifted by the mesh is not brighter than the diffuse a pixel or two away. The
//!    excess is taken over the brightest gained diffuse within `radius` pixels (a separable running
//!    maximum), `a = ⟨I, C⟩ − max_{y ∈ N(x)} ⟨G ⊙ D(y), C⟩`.
//! 3. **The dichromatic line.** A highlight adds light of the light's colour, so the residual
//!    `r = I − G ⊙ D` lies along `C`. What lies off it (`‖P r‖`, `P` the projection orthogonal to `C`) is
//!    a misfit of the diffuse's own colour and counts against the evidence: `e = a − κ ‖P r‖`.
//! 4. **Noise.** `τ`, a multiple of the noise of the residual measured off the light's colour line (its
//!    median length over the view, where highlights add nothing), is the least excess that counts; the
//!    confidence rises from 0 at `e = τ` to 1 at `e = 2τ`, and spreads to the samples beside those over
//!    it (a lobe's tails lie beside its core; isolated noise has no neighbours).
//!
//! 5. **Other views, at the mesh's scale.** The confidence is vetoed where another view photographs as
//!    much near the same surface point ([`super::envelope`]): misregistration beyond the radius above.
//!
//! The removed specular is then `min(g, e⁺) · confidence`: at most what the evidence shows, and nothing where
//! it is weak, so the output is the input there. A surface whose colour is the light's own has no colour cue
//! at all; there only the cross-view excess counts (the ratio cue is not trusted there, see
//! [`chroma_trust`]).

use rayon::prelude::*;

use super::envelope::{envelope_at, gain_along, veto_of};
use crate::model::render3_at;
use crate::sample_image::{block_means, blurred_over_samples, square_max_over_samples};
use crate::samples::ViewSamples;

/// The default multiple of the view's robust residual spread below which an excess is not evidence.
pub const DEFAULT_NOISE_Z: f64 = 3.0;
/// The default weight `κ` of the residual off the light's colour line against the evidence.
pub const DEFAULT_OFF_LINE: f64 = 1.0;
/// The default misregistration radius, as a share of the image's larger side, and at least
/// [`MIN_AUTO_RADIUS`] pixels (2 px at 640 × 480, 18 px at 6000 × 4000).
pub const DEFAULT_RADIUS_SHARE: f64 = 0.003;
/// The least default misregistration radius in pixels: a mesh from the sparse points, or one shifted by
/// 2 px, misregisters silhouettes by that much whatever the image's size (on the suite's 300 × 400 matte
/// family, 1 px left 0.7 % of the frame changed by more than 8/255, 2 px 0.4 %; EVALUATION.md).
pub const MIN_AUTO_RADIUS: f64 = 2.0;
/// The default spread of the confidence, as a multiple of the misregistration radius.
pub const DEFAULT_SPREAD: f64 = 1.0;
/// The default block side of the regional evidence, as a share of the image's larger side (0: none).
pub const DEFAULT_REGION_SHARE: f64 = 0.01;
/// The least block side of the regional evidence in pixels.
const MIN_REGION_BLOCK: usize = 3;
/// The regional threshold as a share of the per-sample one: the mean over a 3 × 3 neighbourhood of blocks
/// of `b²` samples each has a much smaller noise than one sample (its bias, the off-line term's mean of
/// about 1.25 σ, is kept on purpose: matte surfaces stay below zero).
const REGION_NOISE_SHARE: f32 = 1.0 / 3.0;
/// Most samples the gains and the spread are estimated from (every k-th sample of the view).
const ESTIMATE_SAMPLES: usize = 1 << 17;
/// Gains are kept within `[1 / GAIN_BOUND, GAIN_BOUND]`.
const GAIN_BOUND: f64 = 4.0;
/// Diffuse values below this (linear) tell nothing about a gain.
const GAIN_MIN_DIFFUSE: f32 = 0.02;
/// Observed values above this (linear) may be clipped and tell nothing about a gain.
const GAIN_MAX_OBSERVED: f32 = 0.9;
/// The least noise floor (linear, along `C`): a 1/255 step of an 8-bit sRGB code at mid-grey.
const MIN_NOISE: f32 = 0.003;

/// How the evidence test runs ([`crate::pipeline::Settings::evidence`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EvidenceSettings {
    /// Whether the test runs at all (off: the cues' `g` is removed as it is, the behaviour before it).
    pub enabled: bool,
    /// The noise multiple `z` of the threshold `τ = z σ`.
    pub noise_z: f64,
    /// The weight `κ` of the residual off the light's colour line.
    pub off_line: f64,
    /// The misregistration radius in pixels; `None`: [`DEFAULT_RADIUS_SHARE`] of the larger side, at least
    /// [`MIN_AUTO_RADIUS`].
    pub radius_px: Option<f64>,
    /// The blur (standard deviation, as a multiple of the radius) that spreads the confidence of the samples
    /// over the threshold to their neighbours (0: none).
    pub spread: f64,
    /// The block side of the regional evidence, as a share of the image's larger side (0: none): a broad
    /// sheen whose excess is below the per-sample threshold everywhere is still evidence where the mean
    /// excess of the blocks around a sample is over a third of it.
    pub region: f64,
}

impl Default for EvidenceSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            noise_z: DEFAULT_NOISE_Z,
            off_line: DEFAULT_OFF_LINE,
            radius_px: None,
            spread: DEFAULT_SPREAD,
            region: DEFAULT_REGION_SHARE,
        }
    }
}

impl EvidenceSettings {
    /// The radius in whole pixels for an image of `width × height` (at least 1).
    ///
    /// ```
    /// use hlr_solver::specular::evidence::EvidenceSettings;
    /// assert_eq!(EvidenceSettings::default().radius_for(640, 480), 2);
    /// assert_eq!(EvidenceSettings { radius_px: Some(0.2), ..Default::default() }.radius_for(640, 480), 1);
    /// ```
    pub fn radius_for(&self, width: u32, height: u32) -> usize {
        let r = self
            .radius_px
            .unwrap_or((DEFAULT_RADIUS_SHARE * f64::from(width.max(height))).max(MIN_AUTO_RADIUS));
        r.round().max(1.0) as usize
    }

    /// The regional evidence's block side in pixels for an image of `width × height`; `None` where it is off.
    ///
    /// ```
    /// use hlr_solver::specular::evidence::EvidenceSettings;
    /// assert_eq!(EvidenceSettings::default().region_block(6000, 4000), Some(60));
    /// assert_eq!(EvidenceSettings::default().region_block(400, 300), Some(4));
    /// assert_eq!(EvidenceSettings { region: 0.0, ..Default::default() }.region_block(400, 300), None);
    /// ```
    pub fn region_block(&self, width: u32, height: u32) -> Option<usize> {
        (self.region > 0.0).then(|| {
            ((self.region * f64::from(width.max(height))).round() as usize).max(MIN_REGION_BLOCK)
        })
    }

    /// The standard deviation in pixels of the confidence's spread for an image of `width × height`.
    pub fn spread_px(&self, width: u32, height: u32) -> f64 {
        self.spread * self.radius_for(width, height) as f64
    }
}

/// What the test found in one view.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewEvidence {
    /// The view's gain per channel: its own diffuse is `gains ⊙ D`.
    pub gains: [f32; 3],
    /// The threshold `τ` (linear, along the unit `C`).
    pub noise: f32,
    /// The evidence `e` of each sample (linear, along the unit `C`; may be negative).
    pub excess: Vec<f32>,
    /// The confidence of each sample that it holds a highlight, in `[0, 1]`.
    pub confidence: Vec<f32>,
    /// The view's own diffuse `G ⊙ D` at each sample, rendered once here and read again by the fusion and
    /// the output pass (rendering a sample reads three vertices at random: at 12 × 6000×4000 the three
    /// renders of a sample had cost about 5 s).
    pub diffuse: Vec<[f32; 3]>,
}

/// What a view's evidence test found, in a few numbers (for `report.json` and the report page).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EvidenceSummary {
    /// The view's gain per channel.
    pub gains: [f32; 3],
    /// The threshold `τ` (linear, along the unit `C`).
    pub noise: f32,
    /// Samples whose confidence is at least one half.
    pub confident: usize,
}

impl ViewEvidence {
    /// The view's gains, threshold and count of confident samples.
    pub fn summary(&self) -> EvidenceSummary {
        EvidenceSummary {
            gains: self.gains,
            noise: self.noise,
            confident: self.confidence.iter().filter(|&&c| c >= 0.5).count(),
        }
    }

    /// The cross-view `g` of each sample limited by the evidence: `min(g, e⁺) · confidence`.
    pub fn gated(&self, g: &[f32]) -> Vec<f32> {
        g.par_iter()
            .zip(&self.excess)
            .zip(&self.confidence)
            .map(|((&g, &e), &c)| g.min(e.max(0.0)) * c)
            .collect()
    }

    /// The sum over the samples of [`ViewEvidence::gated`] (without making it).
    pub fn gated_sum(&self, g: &[f32]) -> f64 {
        g.par_iter()
            .zip(&self.excess)
            .zip(&self.confidence)
            .map(|((&g, &e), &c)| f64::from((g.min(e.max(0.0)) * c).max(0.0)))
            .sum()
    }

    /// The view's own diffuse of a diffuse value `d`: `gains ⊙ d`.
    pub fn gained(&self, d: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|c| d[c] * f64::from(self.gains[c]))
    }
}

/// The confidence of an excess `e` against the threshold `tau`: 0 up to `τ`, 1 from `2τ`, linear between.
///
/// ```
/// use hlr_solver::specular::evidence::confidence_of;
/// assert_eq!(confidence_of(0.01, 0.02), 0.0);
/// assert_eq!(confidence_of(0.03, 0.02), 0.5);
/// assert_eq!(confidence_of(0.5, 0.02), 1.0);
/// ```
pub fn confidence_of(e: f32, tau: f32) -> f32 {
    ((e - tau) / tau.max(f32::MIN_POSITIVE)).clamp(0.0, 1.0)
}

/// The median of `values` (reordered); `None` when empty.
fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

/// The stride that keeps at most [`ESTIMATE_SAMPLES`] of `n` samples.
fn estimate_stride(n: usize) -> usize {
    n.div_ceil(ESTIMATE_SAMPLES).max(1)
}

/// The view's gain per channel: the median over its samples of `I / D`, where `D` is neither too dark to
/// say anything nor `I` near clipping; 1 where no sample qualifies. Kept within a factor of 4 either way.
pub fn view_gains(view: &ViewSamples, diffuse: &[[f32; 3]]) -> [f32; 3] {
    let stride = estimate_stride(view.len());
    let mut ratios: [Vec<f32>; 3] = Default::default();
    for s in (0..view.len()).step_by(stride) {
        let d = render3_at(view.vertex_ids(s), view.bary[s], diffuse);
        let i = view.rgb(s);
        for c in 0..3 {
            let dc = d[c] as f32;
            if dc > GAIN_MIN_DIFFUSE && i[c] < GAIN_MAX_OBSERVED && i[c].is_finite() {
                ratios[c].push(i[c] / dc);
            }
        }
    }
    ratios.map(|mut r| {
        median(&mut r)
            .map(|m| f64::from(m).clamp(1.0 / GAIN_BOUND, GAIN_BOUND) as f32)
            .unwrap_or(1.0)
    })
}

/// Blurred seed confidence at or above which a sample near a seed has its full confidence.
const SPREAD_FULL: f32 = 0.1;
/// Blurred seed confidence below which the spread gives nothing: one isolated seed (noise over the
/// threshold, about one sample in a thousand) blurs to `1 / (2π σ²)`, 0.04 at σ = 2 px, and without
/// this floor lent 0.4 to a disc around it (on the suite's matte captures a third of the frame got some
/// confidence, and a code or so was taken off it).
const SPREAD_FLOOR: f32 = 0.05;

/// The seeds' confidence spread to the samples within a few `sigma` pixels of them: a lobe's tails hold
/// less than the threshold but lie beside its core, where isolated noise has no neighbours.
/// `max(seed, clamp((blur(seed) − SPREAD_FLOOR) / (SPREAD_FULL − SPREAD_FLOOR), 0, 1))`. The blur is exact
/// below σ = 6 px (by default, images under 2000 px on their larger side) and on a coarser grid from there
/// on, within a hundredth
/// ([`crate::sample_image`]): at 6000 × 4000 its σ of 18 px had cost 109 taps a pixel and a pass.
fn spread_confidence(view: &ViewSamples, seeds: Vec<f32>, sigma: f64) -> Vec<f32> {
    if sigma <= 0.0 {
        return seeds;
    }
    let near = blurred_over_samples(view, seeds.clone(), sigma);
    seeds
        .into_par_iter()
        .zip(near)
        .map(|(s, n)| s.max(((n - SPREAD_FLOOR) / (SPREAD_FULL - SPREAD_FLOOR)).clamp(0.0, 1.0)))
        .collect()
}

/// The evidence of every sample of `view` for the cross-view specular, given the solve's `diffuse` per
/// vertex and the unit light colour `chroma` (module doc); with the capture's tolerant `envelope` per vertex
/// ([`super::envelope::tolerant_envelope`]) where it was made.
pub fn evidence_from_view(
    view: &ViewSamples,
    diffuse: &[[f32; 3]],
    chroma: [f64; 3],
    settings: &EvidenceSettings,
    envelope: Option<&[f32]>,
) -> ViewEvidence {
    let started = std::time::Instant::now();
    let gains = view_gains(view, diffuse);
    let n = view.len();
    let c = chroma.map(|x| x as f32);
    let dot = |a: [f32; 3]| a[0] * c[0] + a[1] * c[1] + a[2] * c[2];
    // The gained diffuse at every sample, rendered once; the residual's parts along and off C follow from it.
    let gained: Vec<[f32; 3]> = (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|s| {
            let d = render3_at(view.vertex_ids(s), view.bary[s], diffuse);
            [0, 1, 2].map(|k| d[k] as f32 * gains[k])
        })
        .collect();
    let parts = |s: usize| {
        let dg = gained[s];
        let i = view.rgb(s);
        let r = [i[0] - dg[0], i[1] - dg[1], i[2] - dg[2]];
        let along = dot(r);
        let off = [0, 1, 2].map(|k| r[k] - along * c[k]);
        (
            along,
            (off[0] * off[0] + off[1] * off[1] + off[2] * off[2]).sqrt(),
        )
    };
    // The threshold: z times the noise of one axis of the residual, measured off the light's colour line,
    // where no highlight is (the residual along C holds the highlights themselves: on a face whose sheen
    // covers half the frame its spread is mostly signal). The length of two axes' Gaussian noise of σ
    // has its median at σ √(2 ln 2).
    let stride = estimate_stride(n);
    let mut off: Vec<f32> = (0..n).step_by(stride).map(|s| parts(s).1).collect();
    let sigma = median(&mut off).unwrap_or(0.0) / (2.0 * std::f32::consts::LN_2).sqrt();
    let noise = (settings.noise_z as f32 * sigma).max(MIN_NOISE);
    // The brightest gained diffuse near each sample: a running maximum over the samples' bounding box.
    let radius = settings.radius_for(view.width, view.height);
    let along_diffuse: Vec<f32> = gained.par_iter().map(|&dg| dot(dg)).collect();
    let brightest = square_max_over_samples(view, &along_diffuse, radius);
    drop(along_diffuse);
    let kappa = settings.off_line as f32;
    let mut excess: Vec<f32> = brightest
        .into_par_iter()
        .enumerate()
        .with_min_len(4096)
        .map(|(s, brightest)| {
            let (along, off) = parts(s);
            let i_along = dot(view.rgb(s));
            // The pixel's own diffuse is in the window: the excess is at most the residual along C.
            let a = (i_along - brightest).min(along);
            a - kappa * off
        })
        .collect();
    let excess_s = started.elapsed().as_secs_f64();
    let seeds: Vec<f32> = excess
        .par_iter()
        .map(|&e| confidence_of(e, noise))
        .collect();
    let mut confidence =
        spread_confidence(view, seeds, settings.spread_px(view.width, view.height));
    let spread_s = started.elapsed().as_secs_f64() - excess_s;
    // The regional evidence: where the blocks around a sample hold a mean excess over a third of the
    // threshold (and are at least half full), the sample's excess and confidence are at least theirs.
    if let Some(block) = settings.region_block(view.width, view.height) {
        let tau = noise * REGION_NOISE_SHARE;
        let least = (9 * block * block / 2) as u32;
        let regional = block_means(view, &excess, block);
        excess
            .par_iter_mut()
            .zip(confidence.par_iter_mut())
            .zip(regional)
            .for_each(|((e, c), (mean, n))| {
                if n >= least {
                    let rc = confidence_of(mean, tau);
                    if rc > 0.0 {
                        *e = e.max(mean);
                        *c = c.max(rc);
                    }
                }
            });
    }
    // The tolerant envelope's veto ([`super::envelope`]): no confidence where another view holds as much
    // near the same surface point.
    if let Some(envelope) = envelope {
        let gamma = gain_along(gains, chroma);
        confidence
            .par_iter_mut()
            .enumerate()
            .with_min_len(4096)
            .for_each(|(s, c)| {
                let e = envelope_at(view, envelope, s);
                if e.is_finite() {
                    *c *= veto_of(dot(view.rgb(s)) - gamma * e, noise);
                }
            });
    }
    tracing::trace!(
        excess_s,
        spread_s,
        region_s = started.elapsed().as_secs_f64() - excess_s - spread_s,
        "evidence's steps"
    );
    ViewEvidence {
        gains,
        noise,
        excess,
        confidence,
        diffuse: gained,
    }
}

/// How far the ratio cue may be trusted at a diffuse colour `d` under the unit light colour `chroma`: 0 where
/// the surface's colour is the light's own (within 3°: the intensity ratio then calls the whole pixel
/// specular, as its specular tends to the maximum channel when max − min goes to 0), 1 from 10° on.
///
/// ```
/// use hlr_solver::specular::evidence::chroma_trust;
/// let white = [1.0 / 3f64.sqrt(); 3];
/// assert_eq!(chroma_trust([0.5, 0.5, 0.5], white), 0.0);
/// assert_eq!(chroma_trust([0.6, 0.3, 0.2], white), 1.0);
/// ```
pub fn chroma_trust(d: [f64; 3], chroma: [f64; 3]) -> f32 {
    let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if norm <= 1e-9 {
        return 0.0;
    }
    let cos = ((d[0] * chroma[0] + d[1] * chroma[1] + d[2] * chroma[2]) / norm).clamp(-1.0, 1.0);
    // Most surfaces are far from the light's colour or on it: only the angles between need the arc cosine
    // (at 6000 × 4000 it had been 5 % of the outputs' time).
    if cos <= TRUST_FULL_COS {
        return 1.0;
    }
    if cos >= TRUST_NONE_COS {
        return 0.0;
    }
    let deg = cos.acos().to_degrees();
    ((deg - 3.0) / 7.0).clamp(0.0, 1.0) as f32
}

/// `cos 10°`: at this angle from the light's colour and beyond, the ratio cue has its full trust.
const TRUST_FULL_COS: f64 = 0.984_807_753_012_208;
/// `cos 3°`: at this angle and nearer, none.
const TRUST_NONE_COS: f64 = 0.998_629_534_754_573_8;

/// The lower bound of the specular at a saturated pixel: a highlight adds `g C` to every channel, so a
/// channel below `saturation` gives `g` exactly and a clipped one only a lower bound, `(sat − D) / C`. The
/// least of what the unclipped channels give, or where all are clipped the least of the bounds.
///
/// ```
/// use hlr_solver::specular::evidence::saturated_excess;
/// let white = [1.0 / 3f64.sqrt(); 3];
/// // A yellow surface clipped in red and green, its blue as the diffuse says: no highlight.
/// assert!(saturated_excess([1.0, 1.0, 0.1], [0.9, 0.85, 0.1], white, 0.96) < 0.01);
/// // A highlight clipped white on dark skin.
/// assert!(saturated_excess([1.0, 1.0, 1.0], [0.3, 0.15, 0.1], white, 0.96) > 1.0);
/// ```
pub fn saturated_excess(i: [f32; 3], d: [f64; 3], chroma: [f64; 3], saturation: f64) -> f32 {
    let per = |c: usize, value: f64| (value - d[c]) / chroma[c].max(1e-3);
    let unclipped = (0..3)
        .filter(|&c| f64::from(i[c]) < saturation)
        .map(|c| per(c, f64::from(i[c])))
        .fold(f64::INFINITY, f64::min);
    let g = if unclipped.is_finite() {
        unclipped
    } else {
        (0..3)
            .map(|c| per(c, saturation))
            .fold(f64::INFINITY, f64::min)
    };
    g as f32
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn the_trust_shortcuts_agree_with_the_angle() {
        assert!((TRUST_FULL_COS - 10f64.to_radians().cos()).abs() < 1e-15);
        assert!((TRUST_NONE_COS - 3f64.to_radians().cos()).abs() < 1e-15);
        let white = [1.0 / 3f64.sqrt(); 3];
        for i in 0..2000 {
            // Colours from the light's own out to far from it, and those at the two thresholds.
            let t = f64::from(i) / 2000.0;
            let d = [0.5 + 0.3 * t, 0.5 - 0.1 * t * t, 0.5 - 0.25 * t];
            let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let cos =
                (d.iter().zip(&white).map(|(a, b)| a * b).sum::<f64>() / norm).clamp(-1.0, 1.0);
            let exact = ((cos.acos().to_degrees() - 3.0) / 7.0).clamp(0.0, 1.0) as f32;
            assert!((chroma_trust(d, white) - exact).abs() < 1e-6, "{d:?}");
        }
    }

    use crate::samples::SampleColours;
    use crate::test_scene::{problem_with_random_images, Rng};

    /// One view of 96 × 96 px of a textured sphere: its samples with colours `colour(vertex diffuse, pixel)`,
    /// and the per-vertex diffuse (random texture, values 0.1-0.7).
    fn textured_view(colour: impl Fn([f32; 3], u32) -> [f32; 3]) -> (ViewSamples, Vec<[f32; 3]>) {
        let problem = problem_with_random_images(7, 3, 1, 96);
        let mut rng = Rng::new(11);
        let diffuse: Vec<[f32; 3]> = (0..problem.vertex_count())
            .map(|_| [0, 1, 2].map(|_| rng.range(0.1, 0.7) as f32))
            .collect();
        let mut view = problem.views[0].clone();
        let colours = (0..view.len())
            .map(|s| {
                let d = render3_at(view.vertex_ids(s), view.bary[s], &diffuse).map(|x| x as f32);
                colour(d, view.pixel[s])
            })
            .collect();
        view.colours = SampleColours::Linear(colours);
        (view, diffuse)
    }

    const WHITE: [f64; 3] = [0.577_350_3; 3];

    #[test]
    fn a_view_photographed_brighter_has_its_gains_and_no_evidence() {
        let gains = [1.5f32, 1.2, 0.8];
        let mut rng = Rng::new(3);
        let noise: Vec<f32> = (0..96 * 96 * 3)
            .map(|_| rng.range(-0.004, 0.004) as f32)
            .collect();
        let (view, diffuse) =
            textured_view(|d, p| [0, 1, 2].map(|c| d[c] * gains[c] + noise[3 * p as usize + c]));
        let found = view_gains(&view, &diffuse);
        for c in 0..3 {
            assert!((found[c] - gains[c]).abs() < 0.01 * gains[c], "{found:?}");
        }
        // The cross-view cue would call the brighter channels' excess specular: the evidence removes none.
        let cross = vec![0.2f32; view.len()];
        let ev = evidence_from_view(&view, &diffuse, WHITE, &EvidenceSettings::default(), None);
        let gated = ev.gated(&cross);
        let removed: f32 = gated.iter().sum::<f32>() / view.len() as f32;
        assert!(removed < 0.002, "mean removed {removed}");
        // Without the test the whole 0.2 would go.
        assert!(cross.iter().all(|&g| g == 0.2));
    }

    #[test]
    fn a_highlight_on_texture_is_evidence_and_texture_is_not() {
        // A highlight of 0.3 along C over a disc of 8 px radius about (48, 48).
        let in_disc = |p: u32| {
            let (x, y) = ((p % 96) as f32 - 48.0, (p / 96) as f32 - 48.0);
            x * x + y * y < 64.0
        };
        let c = WHITE.map(|x| x as f32);
        let (view, diffuse) = textured_view(|d, p| {
            let h = if in_disc(p) { 0.3 } else { 0.0 };
            [0, 1, 2].map(|k| d[k] + h * c[k])
        });
        let cross: Vec<f32> = (0..view.len())
            .map(|s| if in_disc(view.pixel[s]) { 0.3 } else { 0.05 })
            .collect();
        let ev = evidence_from_view(&view, &diffuse, WHITE, &EvidenceSettings::default(), None);
        let gated = ev.gated(&cross);
        let (mut inside, mut n_in, mut outside, mut n_out) = (0.0, 0, 0.0, 0);
        for s in 0..view.len() {
            if in_disc(view.pixel[s]) {
                inside += gated[s];
                n_in += 1;
            } else {
                outside += gated[s];
                n_out += 1;
            }
        }
        assert!(n_in > 100 && n_out > 1000, "{n_in} {n_out}");
        // Most of the highlight is kept (its rim loses to the brighter texture a pixel or two away).
        assert!(
            inside / n_in as f32 > 0.2,
            "inside {}",
            inside / n_in as f32
        );
        // The cross-view cue's 0.05 on the textured surface has no evidence and goes.
        assert!(
            outside / (n_out as f32) < 0.005,
            "outside {}",
            outside / n_out as f32
        );
    }

    #[test]
    fn texture_misregistered_by_a_pixel_is_not_a_highlight() {
        // The photograph's texture is the diffuse one pixel to the left: the mesh misregisters it.
        let (view0, diffuse) = textured_view(|d, _| d);
        let mut at = vec![None; 96 * 96];
        for s in 0..view0.len() {
            at[view0.pixel[s] as usize] = Some(view0.rgb(s));
        }
        let (view, _) = textured_view(|d, p| at[(p as usize).saturating_sub(1)].unwrap_or(d));
        let cross = vec![0.3f32; view.len()];
        let settings = EvidenceSettings {
            radius_px: Some(2.0),
            ..Default::default()
        };
        let gated = evidence_from_view(&view, &diffuse, WHITE, &settings, None).gated(&cross);
        let mean = gated.iter().sum::<f32>() / view.len() as f32;
        assert!(mean < 0.01, "mean removed {mean}");
    }

    #[test]
    fn a_broad_sheen_under_the_pixel_threshold_is_regional_evidence() {
        // A flat diffuse, noise of ±0.01 a channel (σ ≈ 0.006), and a sheen of 0.025 along C over a disc of
        // 18 px (a minority of the view's samples, so that the view's gains do not take it for exposure):
        // each pixel's excess, once the off-line residual (about 1.25 σ) is taken off, is mostly under its
        // threshold of 3 σ; the mean over the blocks around it is over a third of that.
        let problem = problem_with_random_images(7, 3, 1, 96);
        let diffuse = vec![[0.4f32, 0.3, 0.25]; problem.vertex_count()];
        let mut view = problem.views[0].clone();
        let in_disc = |p: u32| {
            let (x, y) = ((p % 96) as f32 - 48.0, (p / 96) as f32 - 48.0);
            x * x + y * y < 324.0
        };
        let c = WHITE.map(|x| x as f32);
        let mut rng = Rng::new(5);
        let colours = (0..view.len())
            .map(|s| {
                let h = if in_disc(view.pixel[s]) { 0.025 } else { 0.0 };
                let d = render3_at(view.vertex_ids(s), view.bary[s], &diffuse);
                [0, 1, 2].map(|k| d[k] as f32 + h * c[k] + rng.range(-0.01, 0.01) as f32)
            })
            .collect();
        view.colours = SampleColours::Linear(colours);
        let cross = vec![0.025f32; view.len()];
        let mean_over = |gated: &[f32], inside: bool| {
            let (mut sum, mut n) = (0.0f32, 0usize);
            for (s, &g) in gated.iter().enumerate() {
                if in_disc(view.pixel[s]) == inside {
                    sum += g;
                    n += 1;
                }
            }
            sum / n.max(1) as f32
        };
        let with = evidence_from_view(&view, &diffuse, WHITE, &EvidenceSettings::default(), None)
            .gated(&cross);
        let without = EvidenceSettings {
            region: 0.0,
            ..Default::default()
        };
        let without = evidence_from_view(&view, &diffuse, WHITE, &without, None).gated(&cross);
        let (inside, outside) = (mean_over(&with, true), mean_over(&with, false));
        // A third of the sheen or more goes (the cap is the regional mean excess, under the sheen by the
        // off-line term's mean); the per-pixel test alone keeps almost all of it.
        assert!(inside > 0.006, "inside {inside}");
        assert!(outside < 0.002, "outside {outside}");
        assert!(
            mean_over(&without, true) < 0.25 * inside,
            "per-pixel test alone {}",
            mean_over(&without, true)
        );
        assert!(mean_over(&without, false) <= outside + 1e-4);
    }

    #[test]
    fn the_median_of_an_odd_set_is_its_middle() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut []), None);
    }
}
