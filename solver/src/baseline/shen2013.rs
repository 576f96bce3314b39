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
        let mean_min = mean_minimum(pixels.len(), |i| pixels[i], MeanOver::Every);
        let pseudo = pixels
            .par_iter()
            .map(|&p| pseudo_chromaticity(p, mean_min))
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

    /// Step 5: the median intensity ratio of each cluster's pixels with `I_range > ū` (`None`: no sample).
    fn cluster_ratios(&self, labels: &[Option<u32>], clusters: usize) -> Vec<Option<f32>> {
        median_ratios(self.pixels.len(), clusters, self.mean_min, |i| {
            labels[i].map(|k| (k, self.pixels[i]))
        })
    }
}

/// Step 5 over `n` pixels: `labelled(i)` is pixel `i`'s cluster (in `0..clusters`) and cleaned value, `None`
/// outside the mask; the median ratio `I_max / (I_range + ε)` of each cluster's pixels with `I_range > ū`
/// (`None`: no sample).
fn median_ratios(
    n: usize,
    clusters: usize,
    mean_min: f32,
    labelled: impl Fn(usize) -> Option<(u32, [f32; 3])> + Sync,
) -> Vec<Option<f32>> {
    // Gathered in parallel, chunk by chunk: the order of a cluster's samples changes, not the value at a
    // rank of their sorted order (`total_cmp` is a total order), so the ratios are those of a scan.
    let gathered = (0..n.div_ceil(super::PIXEL_CHUNK))
        .into_par_iter()
        .fold(
            || vec![Vec::new(); clusters],
            |mut samples: Vec<Vec<f32>>, chunk| {
                let start = chunk * super::PIXEL_CHUNK;
                for i in start..(start + super::PIXEL_CHUNK).min(n) {
                    if let Some((k, p)) = labelled(i) {
                        let (min, max) = (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2]));
                        let range = max - min;
                        if range > mean_min {
                            samples[k as usize].push(max / (range + 1e-10));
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
#[inline]
fn l1(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).abs() + (a[1] - b[1]).abs()
}

/// The pixels step 1's mean minimum `ū` is taken over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum MeanOver {
    /// Every pixel, as the method is published.
    Every,
    /// The pixels whose minimum channel is at most this share of their maximum: the light-coloured ones
    /// (grey once balanced by the light) left out. A white or grey surface over much of the frame raises
    /// `ū` above the minimum of a coloured surface's sheen, which step 2 then never separates.
    Coloured(f32),
}

/// Step 1's `ū`: the mean over the `n` pixels `pixel(i)` (those `over` keeps) of their minimum channel,
/// summed in fixed chunks whose sums add in order (the same value whatever the thread count).
fn mean_minimum(n: usize, pixel: impl Fn(usize) -> [f32; 3] + Sync, over: MeanOver) -> f32 {
    let sums: Vec<[f64; 2]> = (0..n.div_ceil(super::PIXEL_CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let start = chunk * super::PIXEL_CHUNK;
            (start..(start + super::PIXEL_CHUNK).min(n))
                .map(|i| {
                    let p = pixel(i);
                    let (min, max) = (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2]));
                    match over {
                        MeanOver::Coloured(share) if max > 0.0 && min > share * max => [0.0, 0.0],
                        _ => [f64::from(min), 1.0],
                    }
                })
                .fold([0.0, 0.0], |a, b| [a[0] + b[0], a[1] + b[1]])
        })
        .collect();
    let [sum, count] = sums
        .iter()
        .fold([0.0, 0.0], |a, b| [a[0] + b[0], a[1] + b[1]]);
    (sum / count.max(1.0)) as f32
}

/// Steps 2-3 for one cleaned pixel: `None` unless `I_min > ū`, else the minimum and maximum of the
/// chromaticity of `I − I_min + ū`.
#[inline]
fn pseudo_chromaticity(p: [f32; 3], mean_min: f32) -> Option<[f32; 2]> {
    let min = p[0].min(p[1]).min(p[2]);
    if min <= mean_min {
        return None;
    }
    let max = p[0].max(p[1]).max(p[2]);
    let f = p.map(|v| v - min + mean_min);
    let sum = f[0] + f[1] + f[2];
    // Division by `sum > 0` keeps the order of the components, so the chromaticity's extremes are the
    // extremes of `f` divided, `(I_min − I_min) + ū = ū` and `(I_max − I_min) + ū`: the same values as
    // dividing all three, with two divisions instead of three.
    Some([mean_min / sum, (max - min + mean_min) / sum])
}

/// Shen 2013's clusters and ratios of an image, found in passes over its pixels without holding their
/// pseudo-chromaticities or labels: each pixel's label follows from its own value and the seeds (or the
/// cluster means), so only the pixels whose specular is asked for need one. At 24 Mpixel that is about
/// 0.6 GB less than pixels, pseudo-chromaticities and labels held side by side.
///
/// The labels are those of step 4's greedy scan exactly: a pixel is labelled by the first seed, in the
/// scan's order, within the threshold among those at or before it, and the next seed is the first pixel
/// of the mask that no earlier seed is within the threshold of. The means add each cluster's pixels in
/// fixed chunks whose sums add in order.
pub(crate) struct RatioClusters {
    mean_min: f32,
    /// Seed values and pixel indices, in the scan's order.
    seeds: Vec<([f32; 2], usize)>,
    /// The cluster means of the reassignment (`None` with no cluster or more than [`SHEN_MAX_CLUSTERS`]).
    means: Option<Vec<[f32; 2]>>,
    ratio: Vec<Option<f32>>,
}

impl RatioClusters {
    /// Steps 1-5 on the `n` cleaned pixels `pixel(i)`.
    pub fn from_pixels(n: usize, pixel: impl Fn(usize) -> [f32; 3] + Sync) -> RatioClusters {
        RatioClusters::from_pixels_over(n, pixel, MeanOver::Every)
    }

    /// Steps 1-5 with `ū` taken over the pixels `over` keeps.
    pub fn from_pixels_over(
        n: usize,
        pixel: impl Fn(usize) -> [f32; 3] + Sync,
        over: MeanOver,
    ) -> RatioClusters {
        let t = std::time::Instant::now();
        let mean_min = mean_minimum(n, &pixel, over);
        let mean_s = t.elapsed().as_secs_f64();
        let pseudo = |i: usize| pseudo_chromaticity(pixel(i), mean_min);
        let mut seeds: Vec<([f32; 2], usize)> = Vec::new();
        let mut from = 0;
        while from < n {
            // The first pixel from `from` that no seed is near: chunks of pixels in parallel, each scanned
            // in order (a per-pixel parallel search costs more in its bookkeeping than in the test).
            let far = |i: usize| {
                pseudo(i).filter(|&c| {
                    seeds
                        .iter()
                        .all(|(s, _)| l1(*s, c) >= SHEN_CHROMA_THRESHOLD)
                })
            };
            let next = (from / super::PIXEL_CHUNK..n.div_ceil(super::PIXEL_CHUNK))
                .into_par_iter()
                .find_map_first(|chunk| {
                    let start = (chunk * super::PIXEL_CHUNK).max(from);
                    (start..((chunk + 1) * super::PIXEL_CHUNK).min(n))
                        .find_map(|i| far(i).map(|c| (c, i)))
                });
            let Some((c, i)) = next else { break };
            seeds.push((c, i));
            from = i + 1;
        }
        let seeds_s = t.elapsed().as_secs_f64() - mean_s;
        let mut clusters = RatioClusters {
            mean_min,
            seeds,
            means: None,
            ratio: Vec::new(),
        };
        let count = clusters.seeds.len();
        if count > 0 && count <= SHEN_MAX_CLUSTERS {
            let chunk_sums: Vec<Vec<[f64; 3]>> = (0..n.div_ceil(super::PIXEL_CHUNK))
                .into_par_iter()
                .map(|chunk| {
                    let mut sums = vec![[0.0f64; 3]; count];
                    let start = chunk * super::PIXEL_CHUNK;
                    for i in start..(start + super::PIXEL_CHUNK).min(n) {
                        if let Some(c) = pseudo(i) {
                            if let Some(k) = clusters.greedy_label(i, c) {
                                let s = &mut sums[k as usize];
                                s[0] += f64::from(c[0]);
                                s[1] += f64::from(c[1]);
                                s[2] += 1.0;
                            }
                        }
                    }
                    sums
                })
                .collect();
            let mut sums = vec![[0.0f64; 3]; count];
            for part in &chunk_sums {
                for (s, p) in sums.iter_mut().zip(part) {
                    for t in 0..3 {
                        s[t] += p[t];
                    }
                }
            }
            clusters.means = Some(
                sums.iter()
                    .map(|s| [(s[0] / s[2]) as f32, (s[1] / s[2]) as f32])
                    .collect(),
            );
        }
        let means_s = t.elapsed().as_secs_f64() - mean_s - seeds_s;
        clusters.ratio = median_ratios(n, count, mean_min, |i| {
            let p = pixel(i);
            clusters.label(i, p).map(|k| (k, p))
        });
        tracing::trace!(
            mean_s,
            seeds_s,
            means_s,
            ratios_s = t.elapsed().as_secs_f64() - mean_s - seeds_s - means_s,
            "intensity-ratio clusters"
        );
        clusters
    }

    /// How many clusters the greedy scan opened.
    pub fn count(&self) -> usize {
        self.seeds.len()
    }

    /// Step 4's greedy label of pixel `i` of pseudo-chromaticity `c`.
    #[inline]
    fn greedy_label(&self, i: usize, c: [f32; 2]) -> Option<u32> {
        self.seeds
            .iter()
            .take_while(|(_, at)| *at <= i)
            .position(|(s, _)| l1(*s, c) < SHEN_CHROMA_THRESHOLD)
            .map(|k| k as u32)
    }

    /// The cluster of pixel `i` of cleaned value `p` (`None` outside the mask): its nearest mean after the
    /// reassignment, or its greedy label where there is none.
    #[inline]
    pub fn label(&self, i: usize, p: [f32; 3]) -> Option<u32> {
        let c = pseudo_chromaticity(p, self.mean_min)?;
        match &self.means {
            Some(means) => {
                let mut best = (0u32, f32::MAX);
                for (k, m) in means.iter().enumerate() {
                    let d = l1(c, *m);
                    if d < best.1 {
                        best = (k as u32, d);
                    }
                }
                Some(best.0)
            }
            None => self.greedy_label(i, c),
        }
    }

    /// Step 6: the grey specular of pixel `i` of cleaned value `p`, before the clamp to `[0, I_min]`.
    #[inline]
    pub fn grey(&self, i: usize, p: [f32; 3]) -> f32 {
        grey_of_ratio(p, self.label(i, p).and_then(|k| self.ratio[k as usize]))
    }
}

/// Shen and Zheng 2013 on a white-illuminant linear RGB image: diffuse and (grey) specular parts.
pub fn shen2013(image: ImageRef<'_>) -> Result<Separated, BaselineError> {
    check_image(image)?;
    let pixels = clean_pixels(image);
    let clusters = RatioClusters::from_pixels(pixels.len(), |i| pixels[i]);
    Ok(separated_from_grey_specular(image.data, |i, p| {
        clusters.grey(i, p)
    }))
}

/// [`shen2013`]'s grey specular at the pixels `at` of the `n` white-balanced pixels `pixel(i)`, already
/// through [`super::clean`] (clamped to `[0, I_min]`), with `ū` taken over the pixels `over` keeps: with
/// [`MeanOver::Every`] the specular part [`shen2013`] would return there is this value in every channel.
pub(crate) fn shen2013_grey_specular_at(
    n: usize,
    pixel: impl Fn(usize) -> [f32; 3] + Sync,
    at: &[u32],
    over: MeanOver,
) -> Vec<f32> {
    let t = std::time::Instant::now();
    let clusters = RatioClusters::from_pixels_over(n, &pixel, over);
    let clusters_s = t.elapsed().as_secs_f64();
    let grey = at
        .par_iter()
        .with_min_len(super::PIXEL_CHUNK)
        .map(|&i| {
            let p = pixel(i as usize);
            grey_clamped(p, clusters.grey(i as usize, p))
        })
        .collect();
    tracing::debug!(
        clusters = clusters.count(),
        clusters_s,
        grey_s = t.elapsed().as_secs_f64() - clusters_s,
        "intensity ratio"
    );
    grey
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn a_grey_surface_over_most_of_the_frame_does_not_hide_a_coloured_sheen() {
        // Most of the frame a pale grey wall; the rest a skin-like patch in shadow, lit, and lit with a
        // faint grey sheen of 0.05.
        let (w, h) = (42, 10);
        let pixels: Vec<[f32; 3]> = (0..w * h)
            .map(|i| match i % w {
                x if x < 30 => [0.6, 0.6, 0.6],
                x if x < 33 => [0.25, 0.15, 0.1],
                x if x < 39 => [0.5, 0.3, 0.2],
                _ => [0.55, 0.35, 0.25],
            })
            .collect();
        let over_every = mean_minimum(pixels.len(), |i| pixels[i], MeanOver::Every);
        let coloured = mean_minimum(pixels.len(), |i| pixels[i], MeanOver::Coloured(0.85));
        assert!(
            (over_every - (30.0 * 0.6 + 3.0 * 0.1 + 6.0 * 0.2 + 3.0 * 0.25) / 42.0).abs() < 1e-5
        );
        assert!((coloured - 0.1875).abs() < 1e-5, "{coloured}");
        let sheen_at = |over| {
            let clusters = RatioClusters::from_pixels_over(pixels.len(), |i| pixels[i], over);
            let i = 40;
            grey_clamped(pixels[i], clusters.grey(i, pixels[i]))
        };
        // Every pixel's mean minimum is over the patch's minimum channel: nothing there is separated.
        assert_eq!(sheen_at(MeanOver::Every), 0.0);
        // Without the wall the sheen is found (the cluster's median ratio is the lit skin's).
        let found = sheen_at(MeanOver::Coloured(0.85));
        assert!((found - 0.05).abs() < 0.01, "{found}");
        // A frame without grey pixels gets the same mean either way.
        let skin: Vec<[f32; 3]> = pixels[30..w].to_vec();
        assert_eq!(
            mean_minimum(skin.len(), |i| skin[i], MeanOver::Every),
            mean_minimum(skin.len(), |i| skin[i], MeanOver::Coloured(0.85))
        );
    }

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
        let pixels: Vec<[f32; 3]> = data.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        let clusters = RatioClusters::from_pixels(pixels.len(), |i| pixels[i]);
        let label = |i: usize| clusters.label(i, pixels[i]);
        assert_eq!(clusters.count(), 2);
        assert_eq!(label(0), None);
        assert!(label(12).is_some());
        assert_ne!(label(12), label(17));
        assert_eq!(label(12), label(w + 13));
        assert_eq!(label(17), label(5 * w + 19));
    }

    /// Step 4 as the module documentation states it, one pass per seed over the labels: the reference the
    /// streaming [`RatioClusters`] must agree with.
    fn labels_by_greedy_scan(pseudo: &[Option<[f32; 2]>]) -> (Vec<Option<u32>>, usize) {
        let mut labels: Vec<Option<u32>> = vec![None; pseudo.len()];
        let mut count = 0u32;
        for i in 0..pseudo.len() {
            let Some(seed) = pseudo[i] else { continue };
            if labels[i].is_some() {
                continue;
            }
            for j in i..pseudo.len() {
                if let (None, Some(c)) = (labels[j], pseudo[j]) {
                    if l1(seed, c) < SHEN_CHROMA_THRESHOLD {
                        labels[j] = Some(count);
                    }
                }
            }
            count += 1;
        }
        let count = count as usize;
        if count == 0 || count > SHEN_MAX_CLUSTERS {
            return (labels, count);
        }
        let mut sums = vec![[0.0f64; 3]; count];
        for (l, c) in labels.iter().zip(pseudo) {
            if let (Some(k), Some(c)) = (l, c) {
                let s = &mut sums[*k as usize];
                s[0] += f64::from(c[0]);
                s[1] += f64::from(c[1]);
                s[2] += 1.0;
            }
        }
        let means: Vec<[f32; 2]> = sums
            .iter()
            .map(|s| [(s[0] / s[2]) as f32, (s[1] / s[2]) as f32])
            .collect();
        for (l, c) in labels.iter_mut().zip(pseudo) {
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
        }
        (labels, count)
    }

    /// Pixels of `levels` saturations of random hues (each pixel at a random brightness, with a little
    /// noise) on a dark backdrop: the pseudo-chromaticity plane only sees saturation.
    fn many_coloured(n: usize, levels: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32) / (1u64 << 24) as f32
        };
        (0..n)
            .map(|_| {
                if next() < 0.6 {
                    return [0.01, 0.012, 0.011];
                }
                let sat = (next() * levels as f32).floor() / (levels - 1).max(1) as f32;
                let mut c = [1.0 - 0.8 * sat; 3];
                c[(next() * 3.0) as usize % 3] = 1.0;
                let b = 0.2 + next();
                c.map(|v| v * b + 0.02 * next())
            })
            .collect()
    }

    proptest::proptest! {
        #[test]
        fn pseudo_chromaticity_is_the_extremes_of_all_three_divided(
            p in proptest::array::uniform3(0.0f32..4.0),
            mean_min in 0.0f32..1.0,
        ) {
            let min = p[0].min(p[1]).min(p[2]);
            let expected = (min > mean_min).then(|| {
                let f = p.map(|v| v - min + mean_min);
                let sum = f[0] + f[1] + f[2];
                let c = f.map(|v| v / sum);
                [c[0].min(c[1]).min(c[2]), c[0].max(c[1]).max(c[2])]
            });
            let got = pseudo_chromaticity(p, mean_min);
            proptest::prop_assert_eq!(got.map(|c| c.map(f32::to_bits)), expected.map(|c| c.map(f32::to_bits)));
        }
    }

    #[test]
    fn streaming_clusters_label_as_the_greedy_scan_and_its_reassignment() {
        // More than 100 clusters cannot happen: seeds 0.3 apart in L1 fill the (min, max) plane with
        // about 16, so the reassignment always runs.
        for (levels, seed) in [(2, 1), (4, 2), (9, 3)] {
            let pixels = many_coloured(40_000, levels, seed);
            let inputs = RatioInputs::from_clean_pixels(pixels.clone());
            let (reference, count) = labels_by_greedy_scan(&inputs.pseudo);
            let clusters = RatioClusters::from_pixels(pixels.len(), |i| pixels[i]);
            assert_eq!(clusters.count(), count, "{levels} saturations");
            assert!(count > 1, "{count} clusters of {levels} saturations");
            for (i, p) in pixels.iter().enumerate() {
                assert_eq!(clusters.label(i, *p), reference[i], "pixel {i}");
            }
            // And the ratios, hence the specular, are those of the labels.
            let separated = inputs.separate(&reference, count);
            for (i, p) in pixels.iter().enumerate() {
                let v = grey_clamped(*p, clusters.grey(i, *p));
                assert_eq!(
                    v.to_bits(),
                    separated.specular[3 * i].to_bits(),
                    "pixel {i}"
                );
            }
        }
    }
}
