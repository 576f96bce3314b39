//! The specular removed from a view: the cross-view cue limited by the evidence ([`super::evidence`]), then
//! the intensity-ratio cue ([`super::ratio`]) fused in near the highlights the gated cross-view cue keeps.
//!
//! Order matters: the ratio cue's support comes from the gated cue, so a highlight the evidence rejects does
//! not open a neighbourhood where the ratio cue may add its floor; and the ratio cue is trusted only where the
//! surface's colour is not the light's own ([`super::evidence::chroma_trust`]).

use rayon::prelude::*;

use super::evidence::{chroma_trust, evidence_from_view, EvidenceSettings, ViewEvidence};
use super::ratio::{ratio_capped_by_cross, ratio_specular_from_image};
use crate::sample_image::blurred_over_samples;
use crate::samples::{ViewImage, ViewSamples};

/// One view's cues of its specular, as [`view_specular`] makes them.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewCues {
    /// The removed specular before the common sheen: the gated cross-view cue fused with the ratio cue.
    pub fused: Vec<f32>,
    /// The intensity-ratio cue itself, uncapped and ungated, scaled by the trust of its sample's colour
    /// ([`chroma_trust`]); `None` where it was not made. The common sheen lets it through up to its lobe's
    /// prediction ([`super::sheen`]).
    pub ratio: Option<Vec<f32>>,
    /// The evidence found (`None` where it did not run).
    pub evidence: Option<ViewEvidence>,
}

/// What the evidence test of a view needs besides the view: its settings, and the capture's tolerant
/// envelope per vertex ([`super::envelope`]) where it was made.
#[derive(Debug, Clone, Copy)]
pub struct EvidenceInput<'a> {
    /// How the test runs.
    pub settings: &'a EvidenceSettings,
    /// The tolerant envelope per vertex, or `None`.
    pub envelope: Option<&'a [f32]>,
}

/// One view's removed specular: the cross-view `g`, gated by the evidence where it runs, fused with the
/// intensity-ratio cue where `ratio_weight > 0`; with the ratio cue and the evidence found.
///
/// The ratio cue is skipped, with a warning, where it cannot be made (the output then keeps the gated
/// cross-view `g`).
pub fn view_specular(
    view: &ViewSamples,
    image: ViewImage<'_>,
    diffuse: &[[f32; 3]],
    cross: &[f32],
    chroma: [f64; 3],
    ratio_weight: f64,
    evidence: EvidenceInput<'_>,
) -> ViewCues {
    let started = std::time::Instant::now();
    let found = evidence
        .settings
        .enabled
        .then(|| evidence_from_view(view, diffuse, chroma, evidence.settings, evidence.envelope));
    let gated = found.as_ref().map(|e| e.gated(cross));
    let cross = gated.as_deref().unwrap_or(cross);
    let without_ratio = |found| ViewCues {
        fused: cross.to_vec(),
        ratio: None,
        evidence: found,
    };
    if ratio_weight <= 0.0 {
        return without_ratio(found);
    }
    let evidence_s = started.elapsed().as_secs_f64();
    let ratio = match ratio_specular_from_image(view, image, chroma) {
        Ok(ratio) => ratio,
        Err(e) => {
            tracing::warn!(error = %e, "the intensity-ratio cue is skipped");
            return without_ratio(found);
        }
    };
    let ratio_s = started.elapsed().as_secs_f64() - evidence_s;
    let trust: Option<Vec<f32>> = found.as_ref().map(|e| {
        e.diffuse
            .par_iter()
            .with_min_len(4096)
            .map(|d| chroma_trust(d.map(f64::from), chroma))
            .collect()
    });
    let g = fused_specular(view, cross, &ratio, ratio_weight, trust.as_deref());
    let mut ratio = ratio;
    if let Some(t) = trust {
        ratio.par_iter_mut().zip(t).for_each(|(r, t)| *r *= t);
    }
    tracing::trace!(
        evidence_s,
        ratio_s,
        fused_s = started.elapsed().as_secs_f64() - evidence_s - ratio_s,
        "view's specular"
    );
    ViewCues {
        fused: g,
        ratio: Some(ratio),
        evidence: found,
    }
}

/// Standard deviation (pixels) of the blur that spreads the cross-view support (`g_cross > 0`) around it:
/// the ratio cue counts within a few of these of a pixel the cross-view cue calls specular.
pub const SUPPORT_SIGMA: f64 = 4.0;
/// Blurred support at or above which the ratio cue has its full weight (linearly less below).
pub const SUPPORT_FULL: f64 = 0.05;

/// The fused specular of one view: `(1 − w_x) · cross + w_x · min(ratio, k · cross + b)`
/// ([`ratio_capped_by_cross`]), sample by sample, with `w_x = w · t_x` near the cross-view cue's highlights and
/// falling to 0 away from them (`w` clamped to `[0, 1]`; `t_x` the sample's `trust` of the ratio cue, 1 without).
///
/// Why the gate: the ratio method separates every pixel by its colour alone, so on a surface of many
/// colours (its clusters then mix chromaticities) it calls half of each cluster specular, highlights or
/// not. The cross-view cue is never fooled that way; it may miss how much of a highlight every view shares,
/// but not where highlights are. So the ratio cue only refines the amount near where the cross-view cue
/// finds some (within about `2·SUPPORT_SIGMA` pixels): a broad sheen is seen stronger in some views than
/// in others, so its support is found even where every view holds part of it.
pub fn fused_specular(
    view: &ViewSamples,
    cross: &[f32],
    ratio: &[f32],
    weight: f64,
    trust: Option<&[f32]>,
) -> Vec<f32> {
    let w = weight.clamp(0.0, 1.0);
    // Sample by sample in parallel (each value depends on its own sample only; 7 M a 24-Mpixel view).
    let support: Vec<f32> = cross
        .par_iter()
        .map(|&g| f32::from(u8::from(g > 0.0)))
        .collect();
    let near = blurred_over_samples(view, support, SUPPORT_SIGMA);
    cross
        .par_iter()
        .zip(ratio)
        .zip(near)
        .map(|((&c, &r), n)| (c, r, (w * (f64::from(n) / SUPPORT_FULL).min(1.0)) as f32))
        .enumerate()
        .map(|(s, (c, r, wx))| {
            let wx = wx * trust.map_or(1.0, |t| t[s]);
            (1.0 - wx) * c + wx * ratio_capped_by_cross(r, c)
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::test_scene::problem_with_random_images;

    #[test]
    fn the_ratio_cue_counts_only_near_the_cross_view_highlights() {
        let problem = problem_with_random_images(3, 2, 1, 64);
        let view = &problem.views[0];
        let width = view.width as usize;
        let xy = |s: usize| {
            (
                view.pixel[s] as usize % width,
                view.pixel[s] as usize / width,
            )
        };
        // One cross-view highlight: the samples within 2 px of the first sample's pixel.
        let (hx, hy) = xy(0);
        let cross: Vec<f32> = (0..view.len())
            .map(|s| {
                let (x, y) = xy(s);
                if x.abs_diff(hx) <= 2 && y.abs_diff(hy) <= 2 {
                    0.2
                } else {
                    0.0
                }
            })
            .collect();
        let ratio = vec![0.1f32; view.len()];
        // Weight 0 is the cross-view cue, whatever the ratio cue says.
        assert_eq!(fused_specular(view, &cross, &ratio, 0.0, None), cross);
        let fused = fused_specular(view, &cross, &ratio, 0.5, None);
        let (mut near, mut far) = (0, 0);
        for (s, &f) in fused.iter().enumerate() {
            let (x, y) = xy(s);
            let d = x.abs_diff(hx).max(y.abs_diff(hy));
            if d <= 2 {
                // Inside the support the weight is whole: the mean of the two cues.
                assert!((f - 0.15).abs() < 1e-6, "{f} at {d}");
                near += 1;
            } else if d >= 30 {
                // Far from it the ratio cue does not count.
                assert_eq!(f, 0.0, "at {d}");
                far += 1;
            }
            assert!((0.0..=0.2).contains(&f));
        }
        assert!(near > 0 && far > 0, "{near} near, {far} far");
        // A ratio cue far above the cross-view one is capped at 3 · 0.2 + 0.05 = 0.65 before the mean.
        let loud = vec![1.0f32; view.len()];
        let fused = fused_specular(view, &cross, &loud, 0.5, None);
        assert!((fused[0] - 0.425).abs() < 1e-6, "{}", fused[0]);
    }
}
