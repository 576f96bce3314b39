//! Souza, Macedo, Nascimento and Oliveira 2018, "Real-time high-quality specular highlight removal using
//! efficient pixel clustering" (SIBGRAPI 2018).
//!
//! Shen and Zheng's intensity-ratio separation ([`super::shen2013`]: mask `I_min > ū`, pseudo-chromaticity,
//! median ratio per cluster, `s = max(I_max − Q·I_range, 0)`), with the greedy clustering replaced by a
//! fixed, parallel-friendly one: three clusters in the (min, max) pseudo-chromaticity plane, seeded at
//! 1. the masked pixel of smallest minimum pseudo-chromaticity,
//! 2. the masked pixel of largest maximum pseudo-chromaticity,
//! 3. the masked pixel of largest minimum pseudo-chromaticity,
//!
//! every masked pixel assigned to the nearest seed (squared Euclidean distance), the three centres moved to
//! their members' means, and every pixel assigned once more to the nearest centre (one refinement round).
//!
//! Public implementation facts this agrees with (the authors' C++, MarcioCerqueira/
//! RealTimeSpecularHighlightRemoval, `SpecularHighlightRemoval.cpp`): the three seeds above, found over the
//! masked pixels; squared Euclidean distance; ties go to the lower cluster; one recentring and
//! reassignment; the median ratio (their default `useSort = true`, `thPercent = 0.5`, index
//! `round(0.5·n)`) over members with `I_range > ū`, ε = 1e-10.
//!
//! Choices where the paper leaves room:
//! - the first pixel (row-major) wins when several share the extreme seed value;
//! - a cluster left empty after the first assignment keeps its seed as centre (the C++ divides by zero);
//! - a cluster with no ratio sample gets no separation, and `s` is clamped to `I_min`, as in
//!   [`super::shen2013`]; values are linear floats, no 8-bit rounding.

use rayon::prelude::*;

use crate::samples::ImageRef;

use super::shen2013::RatioInputs;
use super::{BaselineError, Separated};

/// Squared Euclidean distance in the pseudo-chromaticity plane (the authors' `estimateDistance`).
fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// Index of the nearest centre, the lower index on ties.
fn nearest(c: [f32; 2], centres: &[[f32; 2]; 3]) -> u32 {
    let mut best = (0, dist2(c, centres[0]));
    for (k, m) in (1u32..).zip(&centres[1..]) {
        let d = dist2(c, *m);
        if d < best.1 {
            best = (k, d);
        }
    }
    best.0
}

/// The three seeded clusters with one refinement round; `None` outside the mask.
fn clusters_by_three_seeds(pseudo: &[Option<[f32; 2]>]) -> Vec<Option<u32>> {
    let mut seeds: Option<[[f32; 2]; 3]> = None;
    for c in pseudo.iter().flatten() {
        let s = seeds.get_or_insert([*c; 3]);
        if c[0] < s[0][0] {
            s[0] = *c;
        }
        if c[1] > s[1][1] {
            s[1] = *c;
        }
        if c[0] > s[2][0] {
            s[2] = *c;
        }
    }
    let Some(mut centres) = seeds else {
        return vec![None; pseudo.len()];
    };
    let assign = |centres: &[[f32; 2]; 3]| -> Vec<Option<u32>> {
        pseudo
            .par_iter()
            .map(|c| c.map(|c| nearest(c, centres)))
            .collect()
    };
    let first = assign(&centres);
    let mut sums = [[0.0f64; 3]; 3];
    for (l, c) in first.iter().zip(pseudo) {
        if let (Some(k), Some(c)) = (l, c) {
            let k = *k as usize;
            sums[k][0] += f64::from(c[0]);
            sums[k][1] += f64::from(c[1]);
            sums[k][2] += 1.0;
        }
    }
    for (centre, s) in centres.iter_mut().zip(&sums) {
        if s[2] > 0.0 {
            *centre = [(s[0] / s[2]) as f32, (s[1] / s[2]) as f32];
        }
    }
    assign(&centres)
}

/// Souza et al. 2018 on a white-illuminant linear RGB image: diffuse and (grey) specular parts.
pub fn souza2018(image: ImageRef<'_>) -> Result<Separated, BaselineError> {
    let inputs = RatioInputs::new(image)?;
    let labels = clusters_by_three_seeds(&inputs.pseudo);
    Ok(inputs.separate(&labels, 3))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn baseline_souza2018_three_seeds_split_three_groups() {
        let pseudo = vec![
            None,
            Some([0.05, 0.80]), // smallest minimum: seed 1
            Some([0.10, 0.92]), // largest maximum: seed 2
            Some([0.30, 0.36]), // largest minimum: seed 3
            Some([0.06, 0.79]),
            Some([0.11, 0.91]),
            Some([0.29, 0.37]),
        ];
        let labels = clusters_by_three_seeds(&pseudo);
        assert_eq!(&labels[..4], &[None, Some(0), Some(1), Some(2)]);
        assert_eq!(&labels[4..], &[Some(0), Some(1), Some(2)]);
        assert!(labels.iter().flatten().all(|k| *k < 3));
    }

    #[test]
    fn baseline_souza2018_empty_mask() {
        let labels = clusters_by_three_seeds(&[None, None]);
        assert_eq!(labels, vec![None, None]);
    }
}
