//! Illuminant chromaticity: normalising a given illuminant, and estimating it from one image with the
//! inverse-intensity chromaticity space of Tan, Nishino and Ikeuchi 2004 ("Color constancy through
//! inverse-intensity chromaticity space", JOSA A 21(3)).
//!
//! The dichromatic model `I = m_d·D + m_s·Γ` (Γ the illuminant chromaticity, summing to 1) gives, per
//! channel `c`, `σ_c = I_c / ΣI = Γ_c + p_c / ΣI` with `p_c = m_d·(D_c − Γ_c·ΣD)`: pixels of one surface
//! colour whose diffuse factor `m_d` is about constant while the specular factor `m_s` varies (the inside of
//! a highlight) lie on a line in the plane (1/ΣI, σ_c) that meets the σ axis at Γ_c, whatever the surface
//! colour. Tan et al. find the common intercept with a Hough transform over (Γ_c, p_c); so does this file.
//!
//! Choices where the paper leaves room (documented because they change results):
//! - candidate pixels are the ones whose minimum channel is above the image's mean minimum (the "brighter
//!   than the mean minimum" rule of Shen and Zheng 2013, a cheap stand-in for Tan's highlight
//!   segmentation); pixels with a channel at the image's maximum value (clipped) are left out; at most
//!   [`IIC_MAX_POINTS`] of them, taken at a regular stride;
//! - Γ_c is voted in [`IIC_GAMMA_BINS`] bins over [0, 1], p_c in [`IIC_P_BINS`] bins over the data's range;
//!   the score of a Γ_c bin is the sum over p of the squared votes (a line maps to one (Γ, p) cell, so
//!   squaring rewards cells where a whole line meets; diffuse-only pixels, one point per surface, spread
//!   evenly over every Γ and do not bias the peak); the best bin is refined by a parabola through its
//!   neighbours' scores;
//! - each channel is estimated on its own and the three are normalised to sum 1; with no usable pixels
//!   (a flat or black image) the estimate is white.

use crate::samples::ImageRef;

use super::{check_image, clean_pixels, BaselineError};

/// The white illuminant's chromaticity.
pub const WHITE: [f64; 3] = [1.0 / 3.0; 3];

/// At most this many candidate pixels vote in the Hough transform.
pub const IIC_MAX_POINTS: usize = 60_000;
/// Bins of the illuminant-chromaticity axis over [0, 1].
pub const IIC_GAMMA_BINS: usize = 400;
/// Bins of the slope axis.
pub const IIC_P_BINS: usize = 400;

/// The chromaticity (summing to 1) of an illuminant given at any positive scale.
pub(crate) fn chromaticity_of_illuminant(light: [f64; 3]) -> Result<[f64; 3], BaselineError> {
    let sum: f64 = light.iter().sum();
    if light.iter().any(|v| !v.is_finite() || *v <= 0.0) || !sum.is_finite() {
        return Err(BaselineError::BadIlluminant(light));
    }
    Ok(light.map(|v| v / sum))
}

/// Estimates the illuminant chromaticity (summing to 1) of a linear RGB image by the inverse-intensity
/// chromaticity Hough transform of Tan, Nishino and Ikeuchi 2004 (see the module documentation for the
/// choices made). Returns [`WHITE`] when no pixel carries evidence.
pub fn estimate_illuminant_iic(image: ImageRef<'_>) -> Result<[f64; 3], BaselineError> {
    check_image(image)?;
    let pixels = clean_pixels(image);
    let clip = pixels
        .iter()
        .flat_map(|p| p.iter().copied())
        .fold(0.0f32, f32::max);
    if clip <= 0.0 {
        return Ok(WHITE);
    }
    let mean_min = pixels
        .iter()
        .map(|p| f64::from(p[0].min(p[1]).min(p[2])))
        .sum::<f64>()
        / pixels.len() as f64;
    let candidates: Vec<[f32; 3]> = pixels
        .iter()
        .filter(|p| {
            let min = p[0].min(p[1]).min(p[2]);
            let max = p[0].max(p[1]).max(p[2]);
            f64::from(min) > mean_min && max < clip
        })
        .copied()
        .collect();
    if candidates.len() < 3 {
        return Ok(WHITE);
    }
    let stride = candidates.len().div_ceil(IIC_MAX_POINTS);
    let points: Vec<[f32; 3]> = candidates.iter().step_by(stride).copied().collect();
    let mut gamma = [0.0f64; 3];
    for (c, g) in gamma.iter_mut().enumerate() {
        *g = intercept_by_hough(&points, c);
    }
    let sum: f64 = gamma.iter().sum();
    if !sum.is_finite() || gamma.iter().any(|g| *g <= 0.0) {
        return Ok(WHITE);
    }
    Ok(gamma.map(|g| g / sum))
}

/// The common intercept Γ_c of the lines `σ_c = Γ_c + p / ΣI` through the points, by a Hough vote.
fn intercept_by_hough(points: &[[f32; 3]], c: usize) -> f64 {
    use rayon::prelude::*;
    // (ΣI, σ_c) per point; p = (σ_c − Γ)·ΣI lies within ±max ΣI.
    let data: Vec<(f64, f64)> = points
        .iter()
        .map(|p| {
            let s = f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2]);
            (s, f64::from(p[c]) / s)
        })
        .collect();
    let p_max = data.iter().map(|d| d.0).fold(0.0, f64::max);
    let p_scale = IIC_P_BINS as f64 / (2.0 * p_max);
    let scores: Vec<f64> = (0..IIC_GAMMA_BINS)
        .into_par_iter()
        .map(|k| {
            let g = (k as f64 + 0.5) / IIC_GAMMA_BINS as f64;
            let mut votes = vec![0u32; IIC_P_BINS];
            for &(s, sigma) in &data {
                let p = (sigma - g) * s;
                let bin = ((p + p_max) * p_scale) as usize;
                votes[bin.min(IIC_P_BINS - 1)] += 1;
            }
            votes.iter().map(|&v| f64::from(v) * f64::from(v)).sum()
        })
        .collect();
    let (best, _) =
        scores.iter().enumerate().fold(
            (0, f64::MIN),
            |acc, (i, &s)| if s > acc.1 { (i, s) } else { acc },
        );
    let mut offset = 0.0;
    if best > 0 && best + 1 < IIC_GAMMA_BINS {
        let (a, b, c) = (scores[best - 1], scores[best], scores[best + 1]);
        let den = a - 2.0 * b + c;
        if den < 0.0 {
            offset = (0.5 * (a - c) / den).clamp(-0.5, 0.5);
        }
    }
    (best as f64 + 0.5 + offset) / IIC_GAMMA_BINS as f64
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
        let dot: f64 = (0..3).map(|i| a[i] * b[i]).sum();
        let na = a.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        (dot / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// Four surface colours in vertical bands, each with constant diffuse factor and a few specular blobs of
    /// different strengths, under the illuminant `light`: the dichromatic model exactly.
    fn dichromatic_bands(light: [f64; 3], width: usize, height: usize) -> Vec<f32> {
        let colours = [
            [0.6, 0.2, 0.1],
            [0.1, 0.5, 0.2],
            [0.15, 0.2, 0.6],
            [0.5, 0.45, 0.1],
        ];
        let sum: f64 = light.iter().sum();
        let gamma = light.map(|v| v / sum);
        let band = width / colours.len();
        let mut image = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                let k = (x / band).min(colours.len() - 1);
                let md = 0.5 + 0.1 * k as f64;
                // Two blobs per band.
                let cx = (k as f64 + 0.5) * band as f64;
                let mut ms = 0.0;
                for (cy, peak) in [(height as f64 * 0.3, 0.9), (height as f64 * 0.7, 0.5)] {
                    let r2 = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2))
                        / (0.3 * band as f64).powi(2);
                    ms += peak * (-r2).exp();
                }
                for c in 0..3 {
                    image.push((md * colours[k][c] * light[c] + ms * gamma[c]) as f32);
                }
            }
        }
        image
    }

    #[test]
    fn baseline_iic_recovers_tinted_illuminant() {
        for light in [[1.0, 0.8, 0.55], [0.7, 0.85, 1.0], [1.0, 1.0, 1.0]] {
            let (w, h) = (200, 120);
            let data = dichromatic_bands(light, w, h);
            let est = estimate_illuminant_iic(ImageRef {
                width: w as u32,
                height: h as u32,
                data: &data,
            })
            .unwrap();
            let err = angle_deg(est, light);
            eprintln!("iic: light {light:?}, estimate {est:?}, {err:.3}°");
            assert!(err < 2.0, "light {light:?}: estimate {est:?}, {err:.2}°");
        }
    }

    #[test]
    fn baseline_iic_flat_image_is_white() {
        let data = vec![0.2f32; 10 * 10 * 3];
        let est = estimate_illuminant_iic(ImageRef {
            width: 10,
            height: 10,
            data: &data,
        })
        .unwrap();
        assert_eq!(est, WHITE);
    }

    #[test]
    fn baseline_illuminant_normalised() {
        let g = chromaticity_of_illuminant([2.0, 1.0, 1.0]).unwrap();
        assert_eq!(g, [0.5, 0.25, 0.25]);
        assert!(chromaticity_of_illuminant([f64::NAN, 1.0, 1.0]).is_err());
        assert!(chromaticity_of_illuminant([0.0, 1.0, 1.0]).is_err());
    }
}
