//! The single-image peers inside `hlr run`: `--method yang2010|shen2013|souza2018` on every view, and
//! `--off-mesh` for the pixels the mesh does not cover in a multi-view run.
//!
//! The three methods assume white light, so they run on the image divided by the illuminant's chromaticity
//! (`hlr_solver::baseline::Baseline::separate`). The illuminant is, in order: `--light-chroma R,G,B`; the
//! multi-view solver's estimate (`--light-chroma multiview`, and always for `--off-mesh`); otherwise one
//! estimate for the whole capture, the normalised mean of the per-image inverse-intensity-chromaticity
//! estimates (a studio capture has one light; one illuminant keeps the views consistent). Their specular part
//! is grey in the balanced image, so it is the illuminant's colour times a scalar: it is stored as the scalar
//! `g` along the unit chromaticity, like the multi-view result.

use anyhow::{bail, Context, Result};
use hlr_solver::baseline::{estimate_illuminant_iic, Baseline};
use hlr_solver::pipeline::{Separation, ViewSeparation};
use hlr_solver::samples::ImageRef;
use rayon::prelude::*;

/// `--light-chroma`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightChroma {
    /// Estimated from the images (IIC), one for the capture.
    Estimate,
    /// The multi-view solver's estimate.
    Multiview,
    /// Given by the user.
    Given([f64; 3]),
}

/// Parses `--light-chroma`: `estimate`, `multiview`, or `R,G,B` (positive, any scale).
pub fn light_chroma_from_arg(s: &str) -> Result<LightChroma> {
    match s {
        "estimate" => return Ok(LightChroma::Estimate),
        "multiview" => return Ok(LightChroma::Multiview),
        _ => {}
    }
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("--light-chroma {s:?}: expected estimate, multiview or R,G,B"))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite() || *x <= 0.0) {
        bail!("--light-chroma {s:?}: expected three positive numbers R,G,B");
    }
    Ok(LightChroma::Given(unit([v[0], v[1], v[2]])))
}

fn unit(c: [f64; 3]) -> [f64; 3] {
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    c.map(|x| x / n)
}

/// One illuminant for the capture: the normalised mean of the per-image IIC estimates.
pub fn capture_illuminant_iic(images: &[ImageRef<'_>]) -> Result<[f64; 3]> {
    let estimates = images
        .par_iter()
        .map(|im| estimate_illuminant_iic(*im).map(unit))
        .collect::<std::result::Result<Vec<_>, _>>()
        .context("estimating the illuminant (inverse-intensity chromaticity)")?;
    let mut sum = [0.0; 3];
    for e in &estimates {
        for c in 0..3 {
            sum[c] += e[c];
        }
    }
    Ok(unit(sum))
}

/// The scalar `g = ⟨s, C⟩` of an RGB specular `s` along the unit chromaticity `C`.
fn scalar_along(s: &[f32], c: [f64; 3]) -> f32 {
    (f64::from(s[0]) * c[0] + f64::from(s[1]) * c[1] + f64::from(s[2]) * c[2]).max(0.0) as f32
}

/// Runs `method` on every view under the unit chromaticity `chroma`; the result has the multi-view result's
/// shape (every pixel decided, no lighting or albedo).
pub fn separation_from_single_image(
    method: Baseline,
    images: &[ImageRef<'_>],
    chroma: [f64; 3],
) -> Result<Separation> {
    let views = images
        .par_iter()
        .map(|im| {
            let (diffuse, specular, _) = method
                .separate(im.data, im.width, im.height, Some(chroma))
                .with_context(|| {
                    format!("{} on a {}x{} image", method.name(), im.width, im.height)
                })?;
            let pixels = (im.width * im.height) as usize;
            Ok(ViewSeparation {
                width: im.width,
                height: im.height,
                specular: specular
                    .chunks_exact(3)
                    .map(|s| scalar_along(s, chroma))
                    .collect(),
                highlight_free: diffuse.clone(),
                diffuse,
                on_mesh: vec![true; pixels],
                confidence: Vec::new(),
                evidence: None,
                covered: pixels,
                usable: pixels,
                saturated: 0,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut light = [0.0; 9];
    light[0] = 1.0;
    Ok(Separation {
        light,
        chroma,
        albedo: Vec::new(),
        k: Vec::new(),
        views,
        stages: Vec::new(),
        shares: None,
    })
}

/// `--off-mesh METHOD`: the pixels of each view the mesh does not cover get `method`'s result under the
/// multi-view estimate of the light's chromaticity (instead of the input unchanged).
pub fn fill_off_mesh(
    view: &mut ViewSeparation,
    method: Baseline,
    image: &ImageRef<'_>,
    chroma: [f64; 3],
) -> Result<()> {
    if view.on_mesh.iter().all(|m| *m) {
        return Ok(());
    }
    let chroma = unit(chroma);
    let (diffuse, specular, _) = method
        .separate(image.data, image.width, image.height, Some(chroma))
        .with_context(|| format!("{} off the mesh", method.name()))?;
    for (p, on) in view.on_mesh.iter().enumerate() {
        if !on {
            view.highlight_free[3 * p..3 * p + 3].copy_from_slice(&diffuse[3 * p..3 * p + 3]);
            view.specular[p] = scalar_along(&specular[3 * p..3 * p + 3], chroma);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn light_chroma_parses() {
        assert_eq!(
            light_chroma_from_arg("estimate").unwrap(),
            LightChroma::Estimate
        );
        assert_eq!(
            light_chroma_from_arg("multiview").unwrap(),
            LightChroma::Multiview
        );
        let LightChroma::Given(c) = light_chroma_from_arg("2,2,1").unwrap() else {
            panic!()
        };
        assert!((c[0] - 2.0 / 3.0).abs() < 1e-12 && (c[2] - 1.0 / 3.0).abs() < 1e-12);
        assert!(light_chroma_from_arg("1,0,1").is_err());
        assert!(light_chroma_from_arg("1,2").is_err());
        assert!(light_chroma_from_arg("warm").is_err());
    }

    #[test]
    fn off_mesh_pixels_get_the_single_image_result_and_on_mesh_ones_stay() {
        // A grey patch with a white blob on the right half; the "mesh" covers the left half.
        let (w, h) = (32u32, 16u32);
        let mut img = vec![0.0f32; (w * h * 3) as usize];
        for y in 0..h {
            for x in 0..w {
                let blob =
                    (-(((x as f32 - 24.0).powi(2) + (y as f32 - 8.0).powi(2)) / 8.0)).exp() * 0.4;
                let p = 3 * (y * w + x) as usize;
                img[p..p + 3].copy_from_slice(&[0.3 + blob, 0.2 + blob, 0.1 + blob]);
            }
        }
        let on: Vec<bool> = (0..w * h).map(|p| p % w < w / 2).collect();
        let mut v = ViewSeparation {
            width: w,
            height: h,
            specular: vec![0.0; (w * h) as usize],
            highlight_free: img.clone(),
            diffuse: vec![0.0; img.len()],
            on_mesh: on.clone(),
            confidence: Vec::new(),
            evidence: None,
            covered: on.iter().filter(|x| **x).count(),
            usable: 0,
            saturated: 0,
        };
        let image = ImageRef {
            width: w,
            height: h,
            data: &img,
        };
        fill_off_mesh(&mut v, Baseline::Shen2013, &image, [1.0, 1.0, 1.0]).unwrap();
        let peak = 3 * (8 * w + 24) as usize;
        assert!(
            v.highlight_free[peak] < img[peak] - 0.2,
            "the blob off the mesh is removed"
        );
        assert!(v.specular[(8 * w + 24) as usize] > 0.2);
        let left = 3 * (8 * w + 4) as usize;
        assert_eq!(
            v.highlight_free[left..left + 3],
            img[left..left + 3],
            "on-mesh pixels untouched"
        );
    }
}
