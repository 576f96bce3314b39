//! Shen and Zheng 2013, "Real-time highlight removal using intensity ratio" (Applied Optics 52(19)).
//!
//! Under a white illuminant a pixel is `I = D + s·(1, 1, 1)`, so its range `I_max − I_min = D_max − D_min`
//! does not see the highlight while its maximum does. For pixels of one diffuse chromaticity the intensity
//! ratio `I_max / I_range` of the diffuse ones is one constant `Q`, and the specular part follows as
//! `s = max(I_max − Q·I_range, 0)`. The method:
//! 1. per pixel `I_min`, `I_max`, `I_range`; `ū` = the mean of `I_min` over the image;
//! 2. only pixels with `I_min > ū` are separated (the others keep `s = 0`);
//! 3. their pseudo-chromaticity: the chromaticity of `I − I_min + ū` (specular-free up to the offset),
//!    summarised by its minimum and maximum component;
//! 4. clustering in that plane: scan the pixels in order, each unlabelled one opens a cluster holding every
//!    later unlabelled pixel within L1 distance 0.3 of it; then (when there are at most 100 clusters) every
//!    pixel moves to the nearest cluster mean (L1);
//! 5. per cluster, `Q` is the median of `I_max / (I_range + ε)` over its pixels with `I_range > ū`
//!    (highlights are the minority, so the median is a diffuse ratio);
//! 6. `s = max(I_max − Q·I_range, 0)`, diffuse `I − s`.
//!
//! Public implementation facts this agrees with (vitorsr/SIHR `Shen2013/Shen2013.m`, which states it
//! matches the author's `sp_removal.cpp`): the mean-minimum mask, the offset `ū` in the pseudo-chromaticity,
//! the greedy L1 clustering with threshold 0.3 and at most 100 clusters before the reassignment, the ratio
//! samples restricted to `I_range > ū`, ε = 1e-10, the median taken as the sorted sample at
//! `round(0.5·n)` (0-based, clamped to the last).
//!
//! Choices where the paper leaves room:
//! - a cluster with no ratio sample gets no separation (SIHR would use ratio 0 there, i.e. `s = I_max`);
//! - the reassignment compares against every cluster mean (SIHR's loop starts its minimum at cluster 2);
//! - `s` is also clamped to `I_min` so the diffuse part is non-negative and the parts add up to the input;
//! - values are linear floats, not 8-bit, so no rounding.

use rayon::prelude::*;

use crate::samples::ImageRef;

use super::{
    check_image, clean_pixels, grey_clamped, separated_from_grey_specular, BaselineError, Separated,
};

/// L1 distance that closes a cluster in the greedy pass (the author's `th_chroma`).
pub const SHEN_CHROMA_THRESHOLD: f32 = 0.3;
/// Above this many clusters the reassignment to cluster means is skipped (the author's `MAX_NUM_CLUST`).
pub const SHEN_MAX_CLUSTERS: usize = 100;
/// Position of the ratio estimate in the sorted ratios (the author's `th_percent`: the median).
pub const SHEN_PERCENTILE: f64 = 0.5;

/// What the intensity-ratio methods share: per-pixel extremes and the pseudo-chromaticity of the mask.
pub(crate) struct RatioInputs {
    /// Cleaned pixels.
    pub pixels: Vec<[f32; 3]>,
    /// Mean of the per-pixel minimum (`ū`).
    pub mean_min: f32,
    /// `(min, max)` pseudo-chromaticity of every pixel with `I_min > ū`, `None` elsewhere.
    pub pseudo: Vec<Option<[f32; 2]>>,
}

impl RatioInputs {
    /// Steps 1-3 of the module documentation.
    pub fn new(image: ImageRef<'_>) -> Result<RatioInputs, BaselineError> {
        check_image(image)?;
        Ok(RatioInputs::from_clean_pixels(clean_pixels(image)))
    }

    /// Steps 1-3 on pixels already through [`super::clean`] (taken over: no copy).
    pub fn from_clean_pixels(pixels: Vec<[f32; 3]>) -> RatioInputs {
        let mean_min = (pixels
            .par_iter()
            .map(|p| f64::from(p[0].min(p[1]).min(p[2])))
            .sum::<f64>()
            / pixels.len() as f64) as f32;
        let pseudo = pixels
            .par_iter()
            .map(|p| {
                let min = p[0].min(p[1]).min(p[2]);
                if min <= mean_min {
                    return None;
                }
                let f = p.map(|v| v - min + mean_min);
                let sum = f[0] + f[1] + f[2];
                let c = f.map(|v| v / sum);
                Some([c[0].min(c[1]).min(c[2]), c[0].max(c[1]).max(c[2])])
            })
            .collect();
        RatioInputs {
            pixels,
            mean_min,
            pseudo,
        }
    }

    /// Steps 5-6: the median ratio per cluster (`labels[i]` in `0..clusters`, `None` outside the mask) and
    /// the separation.
    pub fn separate(&self, labels: &[Option<u32>], clusters: usize) -> Separated {
        let ratio = self.cluster_ratios(labels, clusters);
        separated_from_grey_specular(self.pixels.as_flattened(), |i, p| {
            grey_of_ratio(p, labels[i].and_then(|k| ratio[k as usize]))
        })
    }

    /// Steps 5-6 without the two parts: each pixel's grey specular (clamped as
    /// [`separated_from_grey_specular`] clamps it), one value a pixel instead of two RGB images.
    pub fn grey_specular(&self, labels: &[Option<u32>], clusters: usize) -> Vec<f32> {
        let ratio = self.cluster_ratios(labels, clusters);
        self.pixels
            .par_iter()
            .zip(labels)
            .with_min_len(super::PIXEL_CHUNK)
            .map(|(&p, l)| grey_clamped(p, grey_of_ratio(p, l.and_then(|k| ratio[k as usize]))))
            .collect()
    }

    /// Step 5: the median intensity ratio of each cluster's pixels with `I_range > ū` (`None`: no sample).
    fn cluster_ratios(&self, labels: &[Option<u32>], clusters: usize) -> Vec<Option<f32>> {
        // Gathered in parallel, chunk by chunk: the order of a cluster's samples changes, not the value at
        // a rank of their sorted order (`total_cmp` is a total order), so the ratios are those of a scan.
        let gathered = self
            .pixels
            .par_chunks(super::PIXEL_CHUNK)
            .zip(labels.par_chunks(super::PIXEL_CHUNK))
            .fold(
                || vec![Vec::new(); clusters],
                |mut samples: Vec<Vec<f32>>, (pixels, labels)| {
                    for (p, l) in pixels.iter().zip(labels) {
                        if let Some(k) = l.map(|k| k as usize) {
                            let (min, max) = (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2]));
                            let range = max - min;
                            if range > self.mean_min {
                                samples[k].push(max / (range + 1e-10));
                            }
                        }
                    }
                    samples
                },
            )
            .reduce(
                || vec![Vec::new(); clusters],
                |mut a, b| {
                    for (x, mut y) in a.iter_mut().zip(b) {
                        if x.len() < y.len() {
                            std::mem::swap(x, &mut y);
                        }
                        x.append(&mut y);
                    }
                    a
                },
            );
        gathered
            .into_iter()
            .map(|mut r| {
                if r.is_empty() {
                    return None;
                }
                let at = ((r.len() as f64 * SHEN_PERCENTILE).round() as usize).min(r.len() - 1);
                let (_, v, _) = r.select_nth_unstable_by(at, f32::total_cmp);
                Some(*v)
            })
            .collect()
    }
}

/// Step 6 for one pixel: `s = max(I_max − Q·I_range, 0)` under its cluster's ratio `Q` (0 without one).
fn grey_of_ratio(p: [f32; 3], ratio: Option<f32>) -> f32 {
    match ratio {
        Some(q) => {
            let (min, max) = (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2]));
            (max - q * (max - min)).max(0.0)
        }
        None => 0.0,
    }
}

/// L1 distance in the pseudo-chromaticity plane.
fn l1(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).abs() + (a[1] - b[1]).abs()
}

/// Step 4: the greedy clustering and the reassignment to the nearest mean. Returns labels and count.
fn clusters_by_greedy_scan(pseudo: &[Option<[f32; 2]>]) -> (Vec<Option<u32>>, usize) {
    // Labels as u32 (8 bytes a pixel with the option, not 16): a 24 Mpx view's are 0.2 GB less.
    let mut labels: Vec<Option<u32>> = vec![None; pseudo.len()];
    let mut seeds: Vec<[f32; 2]> = Vec::new();
    for i in 0..pseudo.len() {
        let Some(seed) = pseudo[i] else { continue };
        if labels[i].is_some() {
            continue;
        }
        let k = seeds.len() as u32;
        seeds.push(seed);
        // Every later unlabelled pixel near the seed joins (the remaining part of the scan, in parallel).
        labels[i..]
            .par_iter_mut()
            .zip(&pseudo[i..])
            .for_each(|(l, c)| {
                if let (None, Some(c)) = (*l, c) {
                    if l1(seed, *c) < SHEN_CHROMA_THRESHOLD {
                        *l = Some(k);
                    }
                }
            });
    }
    let count = seeds.len();
    if count == 0 || count > SHEN_MAX_CLUSTERS {
        return (labels, count);
    }
    let mut sums = vec![[0.0f64; 3]; count];
    for (l, c) in labels.iter().zip(pseudo) {
        if let (Some(k), Some(c)) = (l, c) {
            let k = *k as usize;
            sums[k][0] += f64::from(c[0]);
            sums[k][1] += f64::from(c[1]);
            sums[k][2] += 1.0;
        }
    }
    let means: Vec<[f32; 2]> = sums
        .iter()
        .map(|s| [(s[0] / s[2]) as f32, (s[1] / s[2]) as f32])
        .collect();
    labels.par_iter_mut().zip(pseudo).for_each(|(l, c)| {
        if let Some(c) = c {
            let mut best = (0u32, f32::MAX);
            for (k, m) in means.iter().enumerate() {
                let d = l1(*c, *m);
                if d < best.1 {
                    best = (k as u32, d);
                }
            }
            *l = Some(best.0);
        }
    });
    (labels, count)
}

/// Shen and Zheng 2013 on a white-illuminant linear RGB image: diffuse and (grey) specular parts.
pub fn shen2013(image: ImageRef<'_>) -> Result<Separated, BaselineError> {
    let inputs = RatioInputs::new(image)?;
    let (labels, count) = clusters_by_greedy_scan(&inputs.pseudo);
    Ok(inputs.separate(&labels, count))
}

/// [`shen2013`]'s grey specular per pixel of white-balanced pixels already through [`super::clean`]: the
/// specular part it would return is this value in every channel. The pseudo-chromaticities go once the
/// clusters are found, so a 24 Mpixel view costs the pixels, the labels and the result.
pub(crate) fn shen2013_grey_specular(pixels: Vec<[f32; 3]>) -> Vec<f32> {
    let t = std::time::Instant::now();
    let mut inputs = RatioInputs::from_clean_pixels(pixels);
    let inputs_s = t.elapsed().as_secs_f64();
    let (labels, count) = clusters_by_greedy_scan(&inputs.pseudo);
    let clusters_s = t.elapsed().as_secs_f64() - inputs_s;
    inputs.pseudo = Vec::new();
    let grey = inputs.grey_specular(&labels, count);
    tracing::debug!(
        clusters = count,
        inputs_s,
        clusters_s,
        grey_s = t.elapsed().as_secs_f64() - inputs_s - clusters_s,
        "intensity ratio"
    );
    grey
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn baseline_shen2013_clusters_two_saturations_apart() {
        // A dark band (keeps the mean minimum low), a pale red band and a saturated blue band: their
        // pseudo-chromaticities are 0.36 apart in L1, so they form two clusters. (The (min, max) plane
        // only sees saturation, not hue: that is all the intensity ratio depends on.)
        let (w, h) = (20, 10);
        let mut data = Vec::new();
        for _y in 0..h {
            for x in 0..w {
                let p = match x * 4 / w {
                    0 | 1 => [0.0, 0.0, 0.0],
                    2 => [0.8, 0.6, 0.5],
                    _ => [0.4, 0.4, 1.6],
                };
                data.extend(p);
            }
        }
        let inputs = RatioInputs::new(ImageRef {
            width: w as u32,
            height: h as u32,
            data: &data,
        })
        .unwrap();
        let (labels, count) = clusters_by_greedy_scan(&inputs.pseudo);
        assert_eq!(count, 2);
        assert_eq!(labels[0], None);
        assert!(labels[12].is_some());
        assert_ne!(labels[12], labels[17]);
        assert_eq!(labels[12], labels[w + 13]);
        assert_eq!(labels[17], labels[5 * w + 19]);
    }
}
