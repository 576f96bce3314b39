//! The robust variant's second cue of the specular: the single-image intensity ratio (Shen and Zheng 2013,
//! [`crate::baseline::shen2013()`]) run under the multi-view estimate of the light's colour, fused with the
//! cross-view `g` of [`crate::robust`].
//!
//! Why two cues: the cross-view cue sees what changes between views, so a broad sheen present in every view
//! (a rough lobe over a ±60° arc) stays in its view-independent diffuse, and texture the rough mesh
//! misregisters by a pixel or two leaks into its `g`. The intensity ratio sees colour instead: under a known
//! light colour a pixel's specular is what its maximum channel holds above the ratio of its chromaticity
//! cluster, so it finds the common sheen and ignores brightness changes of the surface's own colour; but it
//! misjudges pixels whose colour is off their cluster's. The two err on different pixels: on the synthetic
//! faces the correlation of their errors is 0.24-0.42, and their mean has about a fifth less squared error
//! than the better of the two (EVALUATION.md, "Two cues of the specular"). The fusion is a weighted mean,
//! `g = (1 − w) g_cross + w min(g_ratio, k g_cross + b)`, with the ratio cue capped at `k = 3` times the
//! cross-view cue plus `b = 0.05` and a weight `w = 0.8` by default.
//!
//! Why the cap: where the surface's own colour varies (texture, or the random colours of `pipeline/mod.rs`'s
//! test scene) the ratio method calls part of the texture specular, far above anything the views disagree
//! on; a highlight the cross-view cue sees at `c` is rarely more than a few times `c` once the sheen every
//! view shares is added. Capped, the ratio cue can be trusted more: without the cap the measured optimum
//! over `w` was flat at 0.4-0.5 and weights above 0.65 made a many-coloured scene worse than its input;
//! with it, 0.8 is better on every synthetic face and on that scene (EVALUATION.md, "Two cues of the
//! specular"). The floor `b` lets the ratio cue add a faint sheen where the cross-view cue finds almost
//! none; without it the faces keep the sheen that every view shares.
//!
//! The ratio method runs on the whole view (its statistics, the mean minimum and the clusters, are those of
//! the image, as the method is published); only the covered pixels' `g` is fused.

use rayon::prelude::*;

use crate::baseline::{shen2013_grey_specular_under, BaselineError, MeanOver};
use crate::samples::{ViewImage, ViewSamples};

/// The default weight of the ratio cue in the fused specular.
pub const DEFAULT_RATIO_WEIGHT: f64 = 0.8;

/// The ratio cue is capped at `RATIO_CAP_FACTOR · g_cross + RATIO_CAP_FLOOR` before the fusion.
pub const RATIO_CAP_FACTOR: f32 = 3.0;
/// The floor of that cap (linear, along the unit light colour): the sheen the ratio cue may add where the
/// cross-view cue finds none.
pub const RATIO_CAP_FLOOR: f32 = 0.05;

/// The ratio cue `ratio` capped by the cross-view cue `cross` of the same pixel: `min(ratio, k·cross + b)`.
///
/// ```
/// use hlr_solver::specular::ratio::ratio_capped_by_cross;
/// assert_eq!(ratio_capped_by_cross(0.02, 0.0), 0.02); // below the floor: kept
/// assert!((ratio_capped_by_cross(0.5, 0.1) - 0.35).abs() < 1e-6); // capped at 3 · 0.1 + 0.05
/// ```
pub fn ratio_capped_by_cross(ratio: f32, cross: f32) -> f32 {
    ratio.min(RATIO_CAP_FACTOR * cross + RATIO_CAP_FLOOR)
}

/// The method's mean minimum `ū` (its step 1, which decides the pixels it separates) leaves out the pixels
/// whose balanced minimum channel is over this share of their maximum: surfaces of the light's own colour.
///
/// Why: `ū` is a mean over the image, and a white collar, a grey backdrop or white paper over much of the
/// frame raises it above the minimum channel of a face's sheen, which is then never separated. On the
/// suite the matte-props family (the studio's heads among white and grey props) kept 48 % of its
/// removable error removed against the studio's 73 %; leaving out the pixels over 0.9, 0.85 and 0.8 of
/// their maximum gave 60.0, 62.9 and 62.8 %, the matte family's RMSE×100 0.810, 0.813 and 0.885 (0.809
/// with every pixel), the other families within 0.3 points (EVALUATION.md, "The ratio cue's mean
/// minimum").
pub const RATIO_MEAN_GREY: f32 = 0.85;

/// The intensity-ratio specular of every sample of `view`, along the unit `chroma`: Shen 2013 on the view's
/// linear image balanced by `chroma`, its (light-coloured) specular projected on `chroma`, with the
/// method's mean minimum taken over the pixels that are not of the light's colour ([`RATIO_MEAN_GREY`]).
pub fn ratio_specular_from_image(
    view: &ViewSamples,
    image: ViewImage<'_>,
    chroma: [f64; 3],
) -> Result<Vec<f32>, BaselineError> {
    let over = MeanOver::Coloured(RATIO_MEAN_GREY);
    let (grey, scale) = shen2013_grey_specular_under(image, chroma, &view.pixel, over)?;
    Ok(grey
        .par_iter()
        .map(|&v| {
            let along: f64 = (0..3).map(|k| f64::from(v * scale[k]) * chroma[k]).sum();
            along.max(0.0) as f32
        })
        .collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn the_cap_keeps_the_ratio_cue_within_a_few_times_the_cross_view_one() {
        for &c in &[0.0f32, 0.01, 0.1, 0.5] {
            for &r in &[0.0f32, 0.03, 0.2, 1.0, 5.0] {
                let capped = ratio_capped_by_cross(r, c);
                assert!(capped <= r, "{capped} > {r}");
                assert!(capped <= 3.0 * c + 0.05 + 1e-7, "{capped} at c {c}");
                // Below the cap the ratio cue is untouched.
                if r <= 3.0 * c + 0.05 {
                    assert_eq!(capped, r);
                }
            }
        }
    }
}
