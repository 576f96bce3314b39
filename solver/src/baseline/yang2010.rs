//! Yang, Wang and Ahuja 2010, "Real-time specular highlight removal using bilateral filtering" (ECCV 2010).
//!
//! Under a white illuminant a pixel is `I = D + s·(1, 1, 1)`. With the chromaticity `σ_c = I_c / ΣI` and
//! `σ_min = min_c σ_c`, the approximate diffuse chromaticity
//! `λ_c = (σ_c − σ_min) / (1 − 3·σ_min)` does not depend on `s` (it is the chromaticity of `I − min_c I_c`),
//! so pixels of one surface colour share `λ_max = max_c λ_c` whether highlighted or not, while their
//! maximum chromaticity `σ_max` is lowered by the highlight. The method raises `σ_max` towards the diffuse
//! value of its colour by joint bilateral filtering guided by `λ_max`:
//! `σ_max ← max(σ_max, JBF(σ_max; λ_max))`, repeated until no pixel would rise by more than
//! [`YANG_THRESHOLD`] (the last filtered image is not applied, as in the paper's loop). Then the specular
//! part per channel is `s = (I_max − σ_max·ΣI) / (1 − 3·σ_max)` (paper eq. 4 solved for `s`).
//!
//! Public implementation facts this agrees with (vitorsr/SIHR `Yang2010/Yang2010.m`, which states it
//! matches the author's `qx_highlight_removal_bf.cpp`): range σ 0.04, threshold 0.03, spatial σ a quarter
//! of the image's smaller side (`0.25·min(height, width)`), `λ = 1/3` where it is undefined, and a
//! bilateral grid as the fast filter. The older SIHR port (`qx.m`) used σ_s = 3, σ_r = 0.1; not used here.
//!
//! Choices where the paper leaves room:
//! - black pixels (`ΣI` = 0) get `σ = 0` and `λ = 0` (SIHR's NaN→0), and achromatic ones (`σ_min` within
//!   1e-4 of 1/3) `λ = 1/3`; where the final `σ_max` is within 1e-4 of 1/3 no separation is possible and the
//!   specular part is 0 (the author's code leaves such pixels unchanged);
//! - the specular value is clamped to `[0, min_c I_c]`, so the diffuse part is non-negative and the parts
//!   add up to the input (SIHR clips the diffuse to [0, 1] instead, which breaks that sum on HDR data);
//! - the loop stops after at most [`YANG_MAX_ITERATIONS`] rounds (it converges in a handful);
//! - the bilateral filter is the grid of [`super::bilateral`] (cells of σ_s/4 and σ_r/2), not Yang's
//!   PBFIC O(1) filter; both are constant-time approximations of the same filter.
//!
//! Speed (the ignored test `baseline_yang2010_timing_6000x4000`, release, 2 threads): a 6000×4000 image
//! takes about 1.5 CPU-seconds in all; 1.53 s wall (median of 5, load average 3.5 from other jobs) on the
//! 2-core build machine, one grid pass 0.4 s (BENCHMARKS.md).

use rayon::prelude::*;

use crate::samples::ImageRef;

use super::bilateral::joint_bilateral_grid;
use super::{check_image, clean, separated_from_grey_specular, BaselineError, Separated};

/// Range σ of the joint bilateral filter, in chromaticity units (paper and SIHR).
pub const YANG_SIGMA_RANGE: f32 = 0.04;
/// Spatial σ as a fraction of the image's smaller side (SIHR's `0.25 * min(size)`).
pub const YANG_SIGMA_SPATIAL_FRACTION: f32 = 0.25;
/// The loop stops when no pixel's σ_max would rise by more than this.
pub const YANG_THRESHOLD: f32 = 0.03;
/// Upper bound on the filtering rounds.
pub const YANG_MAX_ITERATIONS: usize = 50;
/// Tolerance around 1/3 for achromatic chromaticities (the author's `qx.TOL`).
const TOL: f32 = 1e-4;

/// Yang, Wang, Ahuja 2010 on a white-illuminant linear RGB image: diffuse and (grey) specular parts.
pub fn yang2010(image: ImageRef<'_>) -> Result<Separated, BaselineError> {
    yang2010_with_filter(image, &joint_bilateral_grid)
}

/// A joint bilateral filter: `(values, guide, width, height, sigma_s, sigma_r) -> filtered`.
type JointFilter = dyn Fn(&[f32], &[f32], usize, usize, f32, f32) -> Vec<f32> + Sync;

/// [`yang2010`] with the joint bilateral filter given (the tests compare the grid with the exact filter).
fn yang2010_with_filter(
    image: ImageRef<'_>,
    filter: &JointFilter,
) -> Result<Separated, BaselineError> {
    check_image(image)?;
    let (width, height) = (image.width as usize, image.height as usize);
    // σ_max and λ_max per pixel.
    let (mut sigma_max, lambda_max): (Vec<f32>, Vec<f32>) = image
        .data
        .par_chunks_exact(3)
        .map(|p| {
            let p = [clean(p[0]), clean(p[1]), clean(p[2])];
            let total = p[0] + p[1] + p[2];
            if total <= 0.0 {
                return (0.0, 0.0);
            }
            let s = p.map(|v| v / total);
            let smin = s[0].min(s[1]).min(s[2]);
            let smax = s[0].max(s[1]).max(s[2]);
            let lmax = if (smin - 1.0 / 3.0).abs() <= TOL {
                1.0 / 3.0
            } else {
                (smax - smin) / (1.0 - 3.0 * smin)
            };
            (smax, lmax)
        })
        .unzip();

    let sigma_s = (YANG_SIGMA_SPATIAL_FRACTION * width.min(height) as f32).max(0.5);
    for _ in 0..YANG_MAX_ITERATIONS {
        let filtered = filter(
            &sigma_max,
            &lambda_max,
            width,
            height,
            sigma_s,
            YANG_SIGMA_RANGE,
        );
        let rose = sigma_max
            .par_iter()
            .zip(&filtered)
            .any(|(s, f)| f - s > YANG_THRESHOLD);
        if !rose {
            break;
        }
        sigma_max
            .par_iter_mut()
            .zip(&filtered)
            .for_each(|(s, f)| *s = s.max(*f));
    }

    Ok(separated_from_grey_specular(image.data, |i, p| {
        let smax = sigma_max[i];
        if smax <= 1.0 / 3.0 + TOL {
            return 0.0;
        }
        let total = p[0] + p[1] + p[2];
        let imax = p[0].max(p[1]).max(p[2]);
        (imax - smax * total) / (1.0 - 3.0 * smax)
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    fn normalize(v: [f64; 3]) -> [f64; 3] {
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.map(|x| x / n)
    }

    /// A sphere of radius 0.42·min(w, h) on black, two diffuse colours in a checker of longitude ×
    /// latitude (corners meeting at the highlight's peak), Lambertian + Blinn-Phong under one white directional light with ambient. Returns the image,
    /// the true diffuse part, the true specular part (grey), the sphere mask and each pixel's colour index.
    #[allow(clippy::type_complexity)]
    fn textured_sphere(
        w: usize,
        h: usize,
        exponent: f64,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>, Vec<usize>) {
        let colours = [[0.75f64, 0.12, 0.08], [0.12, 0.3, 0.6]];
        let light = normalize([-0.4, 0.5, 1.0]);
        let half = normalize([light[0], light[1], light[2] + 1.0]);
        let (lon_h, lat_h) = (half[0].atan2(half[2]), half[1].asin());
        let (cx, cy, r) = (w as f64 / 2.0, h as f64 / 2.0, 0.42 * w.min(h) as f64);
        let mut image = vec![0.0f32; w * h * 3];
        let mut diffuse = image.clone();
        let mut specular = image.clone();
        let mut mask = vec![false; w * h];
        let mut colour = vec![0usize; w * h];
        for y in 0..h {
            for x in 0..w {
                let nx = (x as f64 + 0.5 - cx) / r;
                let ny = -(y as f64 + 0.5 - cy) / r;
                let q = 1.0 - nx * nx - ny * ny;
                if q <= 0.0 {
                    continue;
                }
                let n = [nx, ny, q.sqrt()];
                let lon = n[0].atan2(n[2]);
                let lat = n[1].asin();
                // Checker corners meet at the highlight's peak, so both colours share it.
                let k = ((((lon - lon_h) / 0.5).floor() + ((lat - lat_h) / 0.5).floor()) as i64)
                    .rem_euclid(2) as usize;
                let ndotl = (n[0] * light[0] + n[1] * light[1] + n[2] * light[2]).max(0.0);
                let shade = 0.15 + 0.85 * ndotl;
                let ndoth = (n[0] * half[0] + n[1] * half[1] + n[2] * half[2]).max(0.0);
                let s = if ndotl > 0.0 {
                    0.6 * ndoth.powf(exponent)
                } else {
                    0.0
                };
                let i = y * w + x;
                mask[i] = true;
                colour[i] = k;
                for c in 0..3 {
                    let d = colours[k][c] * shade;
                    diffuse[i * 3 + c] = d as f32;
                    specular[i * 3 + c] = s as f32;
                    image[i * 3 + c] = (d + s) as f32;
                }
            }
        }
        (image, diffuse, specular, mask, colour)
    }

    /// What the sphere test measures.
    #[derive(Debug)]
    pub(crate) struct SphereNumbers {
        /// Peak of the true specular part.
        pub peak: f32,
        /// Largest grey part left in the diffuse output above the truth.
        pub max_residual: f32,
        /// Share of the true specular energy removed.
        pub removed: f64,
        /// Largest per-channel error of the diffuse output.
        pub max_error: f32,
        /// Share of sphere pixels off by more than 2/255 in some channel.
        pub share_off: f64,
        /// Per colour, the angle (degrees) between the mean output and the mean true diffuse over the
        /// highlight (true specular above 0.05).
        pub hue_error_deg: [f64; 2],
    }

    pub(crate) fn sphere_numbers(w: usize, h: usize, exponent: f64) -> SphereNumbers {
        let (image, truth_d, truth_s, mask, colour) = textured_sphere(w, h, exponent);
        let out = yang2010(ImageRef {
            width: w as u32,
            height: h as u32,
            data: &image,
        })
        .unwrap();
        let (mut peak, mut max_residual, mut max_error) = (0.0f32, 0.0f32, 0.0f32);
        let (mut spec_sum, mut resid_sum, mut off, mut count) = (0.0f64, 0.0f64, 0usize, 0usize);
        let mut sums = [[[0.0f64; 3]; 2]; 2];
        for i in (0..w * h).filter(|&i| mask[i]) {
            count += 1;
            let d = &out.diffuse[i * 3..i * 3 + 3];
            let t = &truth_d[i * 3..i * 3 + 3];
            let s = truth_s[i * 3];
            let resid = (0..3).map(|c| d[c] - t[c]).fold(f32::MAX, f32::min);
            max_residual = max_residual.max(resid);
            spec_sum += f64::from(s);
            resid_sum += f64::from(resid.clamp(0.0, s));
            let err = (0..3).map(|c| (d[c] - t[c]).abs()).fold(0.0, f32::max);
            max_error = max_error.max(err);
            off += usize::from(err > 2.0 / 255.0);
            peak = peak.max(s);
            if s > 0.05 {
                for c in 0..3 {
                    sums[colour[i]][0][c] += f64::from(d[c]);
                    sums[colour[i]][1][c] += f64::from(t[c]);
                }
            }
        }
        let hue_error_deg = [0, 1].map(|k| angle_deg(sums[k][0], sums[k][1]));
        SphereNumbers {
            peak,
            max_residual,
            removed: 1.0 - resid_sum / spec_sum,
            max_error,
            share_off: off as f64 / count as f64,
            hue_error_deg,
        }
    }

    fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
        let (a, b) = (normalize(a), normalize(b));
        (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    #[test]
    fn baseline_yang2010_textured_sphere_loses_highlight_keeps_colours() {
        for exponent in [60.0, 200.0] {
            let n = sphere_numbers(160, 160, exponent);
            eprintln!("yang2010 sphere 160x160, Blinn exponent {exponent}: {n:?}");
            assert!(n.peak > 0.5);
            assert!(n.removed > 0.8, "{n:?}");
            assert!(n.max_residual < 0.1 * n.peak, "{n:?}");
            assert!(n.max_error < 0.1 * n.peak, "{n:?}");
            assert!(n.share_off < 0.2, "{n:?}");
            assert!(n.hue_error_deg.iter().all(|e| *e < 3.0), "{n:?}");
        }
    }

    #[test]
    fn baseline_yang2010_grid_close_to_exact_filter() {
        let (w, h) = (64, 64);
        let (image, ..) = textured_sphere(w, h, 60.0);
        let image = ImageRef {
            width: w as u32,
            height: h as u32,
            data: &image,
        };
        let fast = yang2010(image).unwrap();
        let exact =
            yang2010_with_filter(image, &super::super::bilateral::tests::brute_force).unwrap();
        let err = fast
            .diffuse
            .iter()
            .zip(&exact.diffuse)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        eprintln!("yang2010 64x64 sphere: grid vs exact filter, max diffuse difference {err:.5}");
        assert!(err < 2.0 / 255.0, "{err}");
    }

    #[test]
    #[ignore = "timing: run with --release -- --ignored"]
    fn baseline_yang2010_timing_6000x4000() {
        let (w, h) = (6000usize, 4000usize);
        let (image, ..) = textured_sphere(w, h, 60.0);
        // CPU seconds of this process (utime + stime, /proc/self/stat fields 14-15, 100 ticks/s): on a
        // shared machine the wall time depends on the other load, the CPU time much less.
        let cpu = || -> f64 {
            let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
            let after = stat.rsplit(')').next().unwrap_or("");
            let f: Vec<f64> = after
                .split_whitespace()
                .map(|v| v.parse().unwrap_or(0.0))
                .collect();
            (f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0)) / 100.0
        };
        let cpu0 = cpu();
        let start = std::time::Instant::now();
        let out = yang2010(ImageRef {
            width: w as u32,
            height: h as u32,
            data: &image,
        })
        .unwrap();
        let secs = start.elapsed().as_secs_f64();
        let cpu_secs = cpu() - cpu0;
        eprintln!(
            "yang2010 6000x4000: {secs:.3} s wall, {cpu_secs:.2} s CPU, on {} threads",
            rayon::current_num_threads()
        );
        assert_eq!(out.diffuse.len(), image.len());
        // One filtering round alone, for the report.
        let guide: Vec<f32> = image
            .chunks_exact(3)
            .map(|p| p[0] / (p[0] + p[1] + p[2] + 1e-6))
            .collect();
        let start = std::time::Instant::now();
        let f = joint_bilateral_grid(&guide, &guide, w, h, 1000.0, YANG_SIGMA_RANGE);
        eprintln!(
            "one joint bilateral grid pass 6000x4000: {:.3} s",
            start.elapsed().as_secs_f64()
        );
        assert_eq!(f.len(), w * h);
    }
}
