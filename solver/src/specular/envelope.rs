//! The tolerant envelope: the cross-view comparison made at the scale the mesh supports.
//!
//! The cross-view cue compares a pixel with the diffuse that all views agree on at its surface point. Where
//! the mesh misregisters the images by more than the evidence's radius (a mesh from the sparse points; the
//! silhouette of a head before a white panel), a point's views see different surfaces, and the least of
//! them is the darker one: a white cord before a dark shelf is then "brighter than every other view" in each
//! view in turn. The evidence test's own guard looks for a brighter diffuse near the pixel in the same view,
//! which the envelope has already darkened there.
//!
//! This test looks in the other views' photographs instead: for each vertex the least, over the views that
//! see it, of the brightest observation (along the light's colour, gain-corrected) within `radius` pixels of
//! where that view sees it. A highlight is view-dependent: in some other view the neighbourhood of the same
//! surface point holds no highlight, and the pixel stands above it. Texture shifted by the mesh is within the
//! neighbourhood in every view, so no view is darker there. A vertex that only one view sees has its own
//! view's neighbourhood as its envelope, so it has no cross-view evidence, as it should.
//!
//! Visibility comes with the samples: a view adds to a vertex only through the samples it sees it in, and
//! only where it sees the whole neighbourhood (near its silhouette the surface beside the point is hidden
//! behind it, so its neighbourhood would hold only the near side). A vertex no view sees whole has no
//! envelope, and the evidence test stands as it is there. Per vertex one `f32`; per view the values of its
//! samples, made and dropped in turn.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use crate::sample_image::{blurred_over_samples, square_max_where_whole};
use crate::samples::ViewSamples;

/// The standard deviation (pixels) of the light blur before the neighbourhood's maximum: the maximum of
/// a few dozen noisy pixels stands about 2 σ above their mean; after a blur of 1 px, about a third of it.
const PRE_BLUR: f64 = 1.0;

/// A view's gain along the light's colour: `Σ_c G_c C_c²`, the gain of a light-coloured residual.
pub fn gain_along(gains: [f32; 3], chroma: [f64; 3]) -> f32 {
    (0..3)
        .map(|c| gains[c] * (chroma[c] * chroma[c]) as f32)
        .sum()
}

/// The tolerant envelope of each of `vertex_count` vertices (module doc) from the samples of `views`, each
/// with its per-channel `gains`, under the unit light colour `chroma`, over the neighbourhood of
/// `radius(view)` pixels. Vertices no view sees with its whole neighbourhood hold `f32::INFINITY`.
pub fn tolerant_envelope(
    views: &[ViewSamples],
    gains: &[[f32; 3]],
    chroma: [f64; 3],
    radius: impl Fn(&ViewSamples) -> usize,
    vertex_count: usize,
) -> Vec<f32> {
    let least: Vec<AtomicU32> = (0..vertex_count)
        .map(|_| AtomicU32::new(f32::INFINITY.to_bits()))
        .collect();
    let c = chroma.map(|x| x as f32);
    for (view, g) in views.iter().zip(gains) {
        let gamma = gain_along(*g, chroma).max(f32::MIN_POSITIVE);
        let along: Vec<f32> = (0..view.len())
            .into_par_iter()
            .with_min_len(4096)
            .map(|s| {
                let i = view.rgb(s);
                ((i[0] * c[0] + i[1] * c[1] + i[2] * c[2]) / gamma).max(0.0)
            })
            .collect();
        let along = blurred_over_samples(view, along, PRE_BLUR);
        let brightest = square_max_where_whole(view, &along, radius(view));
        drop(along);
        // Non-negative floats order as their bits do, so the least is an atomic minimum of the bits.
        brightest
            .par_iter()
            .enumerate()
            .with_min_len(4096)
            .filter(|&(_, m)| m.is_finite())
            .for_each(|(s, &m)| {
                let bits = m.max(0.0).to_bits();
                for v in view.vertex_ids(s) {
                    if let Some(slot) = least.get(v as usize) {
                        slot.fetch_min(bits, Ordering::Relaxed);
                    }
                }
            });
    }
    least
        .into_iter()
        .map(|a| f32::from_bits(a.into_inner()))
        .collect()
}

/// How much of a sample's confidence the envelope leaves: `above` is how far the pixel stands over the
/// envelope (along the light's colour, in the view's own exposure) and `tau` the view's threshold. None at
/// or under the envelope, all from one threshold over it, linear between.
///
/// ```
/// use hlr_solver::specular::envelope::veto_of;
/// assert_eq!(veto_of(-0.01, 0.02), 0.0);
/// assert_eq!(veto_of(0.01, 0.02), 0.5);
/// assert_eq!(veto_of(0.05, 0.02), 1.0);
/// ```
pub fn veto_of(above: f32, tau: f32) -> f32 {
    (above / tau.max(f32::MIN_POSITIVE)).clamp(0.0, 1.0)
}

/// The envelope at sample `s` of `view`: its vertices' values, weighted by the sample's barycentric weights
/// (over the vertices that have one; infinite where none has).
pub fn envelope_at(view: &ViewSamples, envelope: &[f32], s: usize) -> f32 {
    let ids = view.vertex_ids(s);
    let w = view.weights(s);
    let mut sum = 0.0f64;
    let mut weight = 0.0f64;
    for (v, w) in ids.iter().zip(w) {
        if let Some(&e) = envelope.get(*v as usize) {
            if e.is_finite() {
                sum += w * f64::from(e);
                weight += w;
            }
        }
    }
    if weight > 0.0 {
        (sum / weight) as f32
    } else {
        f32::INFINITY
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::energy::Problem;
    use crate::model::render3_at;
    use crate::samples::SampleColours;
    use crate::test_scene::problem_with_random_images;

    const WHITE: [f64; 3] = [0.577_350_3; 3];

    /// `views` views of 96 × 96 px of the unit sphere on a ring, each sample coloured
    /// `colour(view, point, pixel)` at its surface point.
    fn sphere_views(views: usize, colour: impl Fn(usize, [f64; 3], u32) -> [f32; 3]) -> Problem {
        let mut problem = problem_with_random_images(5, 4, views, 96);
        let positions = problem.positions.clone();
        for (j, view) in problem.views.iter_mut().enumerate() {
            let colours = (0..view.len())
                .map(|s| {
                    colour(
                        j,
                        render3_at(view.vertex_ids(s), view.bary[s], &positions),
                        view.pixel[s],
                    )
                })
                .collect();
            view.colours = SampleColours::Linear(colours);
        }
        problem
    }

    fn along(i: [f32; 3]) -> f32 {
        (0..3).map(|c| i[c] * WHITE[c] as f32).sum()
    }

    #[test]
    fn a_highlight_in_one_view_stands_over_the_envelope_and_the_matte_rest_does_not() {
        let skin = [0.5f32, 0.3, 0.2];
        // View 0's highlight: a disc of 6 px about its image's centre, which views 1 and 7 see 45° away.
        let in_disc = |p: u32| {
            let (x, y) = ((p % 96) as f32 - 48.0, (p / 96) as f32 - 48.0);
            x * x + y * y < 36.0
        };
        let in_core = |p: u32| {
            let (x, y) = ((p % 96) as f32 - 48.0, (p / 96) as f32 - 48.0);
            x * x + y * y < 9.0
        };
        let problem = sphere_views(8, |j, _, p| {
            let g = if j == 0 && in_disc(p) { 0.3 } else { 0.0 };
            [0, 1, 2].map(|c| skin[c] + g * WHITE[c] as f32)
        });
        let gains = vec![[1.0f32; 3]; problem.views.len()];
        let env = tolerant_envelope(&problem.views, &gains, WHITE, |_| 2, problem.vertex_count());
        let view = &problem.views[0];
        let (mut lit, mut lit_sum, mut matte) = (0, 0.0, 0);
        for s in 0..view.len() {
            let above = along(view.rgb(s)) - envelope_at(view, &env, s);
            if in_core(view.pixel[s]) {
                // A vertex that the neighbouring views see with too few pixels has only view 0's value.
                assert!(
                    above > 0.1,
                    "the highlight stands only {above} over the envelope"
                );
                lit += 1;
                lit_sum += above;
            } else if !in_disc(view.pixel[s]) {
                assert!(
                    above < 1e-5,
                    "a matte sample stands {above} over the envelope"
                );
                matte += 1;
            }
        }
        assert!(lit > 20 && matte > 1000, "{lit} lit, {matte} matte");
        let mean = lit_sum / lit as f32;
        assert!(
            mean > 0.25,
            "the highlight stands {mean} over the envelope on average"
        );
        let mean = lit_sum / lit as f32;
        assert!(
            mean > 0.25,
            "the highlight stands {mean} over the envelope on average"
        );
    }

    #[test]
    fn texture_misregistered_within_the_radius_is_under_the_envelope() {
        // A white half (y > 0) beside a dark one; view 0 sees the surface 2 px off (0.056 on the sphere at
        // 3.5 with a focal length of 1.3 · 96 px), as a rough mesh would map it.
        let texture = |y: f64| if y > 0.0 { [0.8f32; 3] } else { [0.1f32; 3] };
        let shift = 2.0 * 3.5 / (1.3 * 96.0);
        let problem = sphere_views(8, |j, x, _| {
            texture(if j == 0 { x[1] + shift } else { x[1] })
        });
        let gains = vec![[1.0f32; 3]; problem.views.len()];
        let positions = problem.positions.clone();
        let view = &problem.views[0];
        let strip: Vec<usize> = (0..view.len())
            .filter(|&s| {
                // Where view 0 and its neighbours face the surface (near a view's silhouette the white
                // side is hidden behind it).
                let (x, y) = (
                    (view.pixel[s] % 96) as f32 - 48.0,
                    (view.pixel[s] / 96) as f32 - 48.0,
                );
                let py = render3_at(view.vertex_ids(s), view.bary[s], &positions)[1];
                x.abs() < 20.0 && y.abs() < 20.0 && py < -0.2 * shift && py > -0.8 * shift
            })
            .collect();
        assert!(strip.len() > 10, "{} samples in the strip", strip.len());
        let above = |radius: usize| {
            let env = tolerant_envelope(
                &problem.views,
                &gains,
                WHITE,
                |_| radius,
                problem.vertex_count(),
            );
            strip
                .iter()
                .map(|&s| along(view.rgb(s)) - envelope_at(view, &env, s))
                .fold(f32::NEG_INFINITY, f32::max)
        };
        // Compared pixel for pixel, the strip is far brighter than every other view holds there; within
        // 6 px of where they see it (the shift, and the fan of triangles about each vertex), some view
        // holds as much.
        let exact = above(0);
        assert!(exact > 0.5, "{exact}");
        let tolerant = above(6);
        assert!(tolerant < 0.02, "{tolerant}");
    }

    #[test]
    fn a_vertex_only_one_view_sees_has_no_evidence_over_its_envelope() {
        let problem = sphere_views(2, |j, _, _| if j == 0 { [0.9f32; 3] } else { [0.2f32; 3] });
        let gains = vec![[1.0f32; 3]; problem.views.len()];
        let env = tolerant_envelope(&problem.views, &gains, WHITE, |_| 1, problem.vertex_count());
        let view = &problem.views[0];
        let seen_by_others: Vec<bool> = (0..problem.vertex_count())
            .map(|v| problem.views[1..].iter().any(|o| o.is_seen(v)))
            .collect();
        let mut alone = 0;
        for s in 0..view.len() {
            if view
                .vertex_ids(s)
                .iter()
                .all(|&v| !seen_by_others[v as usize])
            {
                let above = along(view.rgb(s)) - envelope_at(view, &env, s);
                assert!(above <= 1e-5, "{above}");
                alone += 1;
            }
        }
        assert!(alone > 10, "{alone} samples only view 0 sees");
    }
}
