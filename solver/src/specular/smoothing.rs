//! The removed specular smoothed where it is weak: a sheen's specular varies slowly over the surface, and
//! what the cues hold of it from pixel to pixel is the camera's noise (the cross-view cue's `I − D` has the
//! pixel's noise whole; the ratio cue's chromaticity, more). A highlight's core is left as the cues found it:
//! its edge is sharper than any blur that would help the sheen.
//!
//! `g' = w g + (1 − w) blur(g)` with `w = min(1, max(g, blur(g)) / strong)`, and `g' = 0` where `g = 0`, so
//! the smoothing never reaches a pixel the cues leave alone (do no harm: on `shared/real/bundler_et` a blur
//! into those pixels took the frame changed by more than 8/255 from 2.1 % to 2.5 %).
//!
//! Chosen on the suite (EVALUATION.md, "The tolerant envelope, and the smoothing where the specular is
//! weak"): σ of 1.5 and 2.5 px and `strong` of 0.05 to 0.4 (0.4 left 5 of the 24 captures with an SSIM
//! below the input's, 0.2 seven, none 11); a plain blur of the whole `g` helped the sheen family as much
//! but cost the studio's sharp highlights four points of the removable error.

use rayon::prelude::*;

use crate::sample_image::blurred_over_samples;
use crate::samples::ViewSamples;

/// The blur's standard deviation in pixels: the noise is a pixel's, whatever the image's size.
pub const SMOOTHING_SIGMA: f64 = 1.5;
/// The specular (linear, along the unit light colour) from which a sample keeps its own value whole: a
/// highlight's core.
pub const SMOOTHING_STRONG: f32 = 0.4;

/// `g` of `view`'s samples smoothed where it is weak (module doc), blurring over `sigma` pixels and keeping
/// whole what is `strong` or more.
pub fn smoothed_where_weak(view: &ViewSamples, g: Vec<f32>, sigma: f64, strong: f32) -> Vec<f32> {
    if sigma <= 0.0 || strong <= 0.0 {
        return g;
    }
    let blurred = blurred_over_samples(view, g.clone(), sigma);
    g.into_par_iter()
        .zip(blurred)
        .with_min_len(4096)
        .map(|(own, near)| blend(own, near, strong))
        .collect()
}

/// One sample's smoothed value from its own `own` and its blurred `near`.
///
/// ```
/// use hlr_solver::specular::smoothing::blend;
/// assert_eq!(blend(0.0, 0.05, 0.2), 0.0); // a pixel the cues leave alone stays alone
/// assert_eq!(blend(0.3, 0.1, 0.2), 0.3); // a highlight's core is kept
/// assert!((blend(0.02, 0.04, 0.2) - 0.036).abs() < 1e-6); // a weak sheen takes most of its neighbours'
/// ```
pub fn blend(own: f32, near: f32, strong: f32) -> f32 {
    if own <= 0.0 {
        return 0.0;
    }
    let w = (own.max(near) / strong).clamp(0.0, 1.0);
    (w * own + (1.0 - w) * near).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_scene::{problem_with_random_images, Rng};

    #[test]
    fn a_noisy_sheen_is_smoothed_a_highlight_kept_and_untouched_pixels_left_alone() {
        let problem = problem_with_random_images(3, 3, 1, 96);
        let view = &problem.views[0];
        let mut rng = Rng::new(4);
        // A sheen of 0.04 with noise of 0.01 on the left, a strong highlight in a small square, nothing on
        // the right.
        let at = |s: usize| (view.pixel[s] % 96, view.pixel[s] / 96);
        let g: Vec<f32> = (0..view.len())
            .map(|s| {
                let (x, y) = at(s);
                if (44..48).contains(&x) && (44..48).contains(&y) {
                    2.0 * SMOOTHING_STRONG
                } else if x < 40 {
                    (0.04 + 0.01 * (rng.unit() * 2.0 - 1.0) * 3f64.sqrt()) as f32
                } else {
                    0.0
                }
            })
            .collect();
        let out = smoothed_where_weak(view, g.clone(), SMOOTHING_SIGMA, SMOOTHING_STRONG);
        let spread = |v: &[f32]| {
            let inner: Vec<f32> = (0..view.len())
                .filter(|&s| at(s).0 > 4 && at(s).0 < 36)
                .map(|s| v[s])
                .collect();
            let mean = inner.iter().sum::<f32>() / inner.len() as f32;
            (inner.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / inner.len() as f32).sqrt()
        };
        assert!(
            spread(&out) < 0.5 * spread(&g),
            "{} against {}",
            spread(&out),
            spread(&g)
        );
        for s in 0..view.len() {
            if g[s] == 0.0 {
                assert_eq!(out[s], 0.0);
            }
            if g[s] >= SMOOTHING_STRONG {
                assert_eq!(out[s], g[s]);
            }
        }
    }
}
