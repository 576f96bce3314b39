//! Single-image highlight removal, the baselines the multi-view method is compared against: Yang, Wang and
//! Ahuja 2010 ([`yang2010()`](crate::baseline::yang2010())), Shen and Zheng 2013 ([`shen2013()`](crate::baseline::shen2013())) and Souza et al. 2018 ([`souza2018()`](crate::baseline::souza2018())).
//!
//! Every method here takes one linear RGB image (`f32`, interleaved `[r, g, b, ...]`, row-major, top row
//! first, the layout of [`ImageRef`]) and returns its diffuse (highlight-free) and specular parts, both in the
//! same layout, with `diffuse + specular == input` for every valid pixel. All three assume a white
//! illuminant (the specular part is grey); [`Baseline::separate`](crate::baseline::Baseline::separate) lifts that assumption the usual way: it
//! divides the image by the illuminant chromaticity (given, or estimated with
//! [`estimate_illuminant_iic`](crate::baseline::estimate_illuminant_iic)), runs the method, and multiplies both parts back.
//!
//! Input values that are negative or not finite are read as 0 (a pixel with such a value contributes to no
//! statistic), so the methods never panic on odd data; the returned parts hold the cleaned values.

mod bilateral;
mod chroma;
mod shen2013;
mod souza2018;
mod yang2010;

pub use chroma::{estimate_illuminant_iic, WHITE};
pub use shen2013::shen2013;
pub(crate) use shen2013::MeanOver;
pub use souza2018::souza2018;
pub use yang2010::yang2010;

use crate::samples::ImageRef;

/// Why a baseline cannot run on an image.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BaselineError {
    /// The pixel buffer does not hold `width * height * 3` values.
    #[error(
        "the image buffer holds {got} values but a {width}x{height} RGB image needs {expected}"
    )]
    SizeMismatch {
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
        /// Values the size implies.
        expected: usize,
        /// Values the buffer holds.
        got: usize,
    },
    /// The image has no pixels.
    #[error("the image is empty ({width}x{height})")]
    Empty {
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
    /// The given illuminant is not three finite positive values.
    #[error("the illuminant {0:?} is not three finite positive values")]
    BadIlluminant([f64; 3]),
}

/// The two parts of a separated image, each interleaved linear RGB of the input's size.
#[derive(Debug, Clone, PartialEq)]
pub struct Separated {
    /// The highlight-free image.
    pub diffuse: Vec<f32>,
    /// The highlight alone (grey for the white-illuminant methods).
    pub specular: Vec<f32>,
}

/// What [`Baseline::separate`] returns: diffuse, specular, and the illuminant chromaticity it divided by
/// (summing to 1).
pub type BaselineOutput = (Vec<f32>, Vec<f32>, [f64; 3]);

/// The single-image methods, as the command line names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Baseline {
    /// Yang, Wang, Ahuja 2010: maximum chromaticity raised by joint bilateral filtering.
    Yang2010,
    /// Shen and Zheng 2013: per-cluster intensity ratio.
    Shen2013,
    /// Souza et al. 2018: Shen's intensity ratio with three seeded clusters.
    Souza2018,
}

impl Baseline {
    /// Every method, in publication order.
    pub const ALL: [Baseline; 3] = [Baseline::Yang2010, Baseline::Shen2013, Baseline::Souza2018];

    /// The method's command-line name (`yang2010`, `shen2013`, `souza2018`).
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Yang2010 => "yang2010",
            Baseline::Shen2013 => "shen2013",
            Baseline::Souza2018 => "souza2018",
        }
    }

    /// The method a command-line name means (case-insensitive), if any.
    pub fn from_name(name: &str) -> Option<Baseline> {
        Baseline::ALL
            .into_iter()
            .find(|b| b.name().eq_ignore_ascii_case(name))
    }

    /// Runs the method on a white-illuminant image (no illuminant handling).
    pub fn separate_white(self, image: ImageRef<'_>) -> Result<Separated, BaselineError> {
        match self {
            Baseline::Yang2010 => yang2010(image),
            Baseline::Shen2013 => shen2013(image),
            Baseline::Souza2018 => souza2018(image),
        }
    }

    /// Separates `image` (interleaved linear RGB, `width * height * 3` values) under the illuminant
    /// `illuminant` (any positive scale; `None`: estimated with [`estimate_illuminant_iic`]): divides each
    /// channel by `3·Γ_c` (Γ the chromaticity, so a white illuminant changes nothing), runs the method, and
    /// multiplies both parts back. Returns `(diffuse, specular, Γ)`.
    pub fn separate(
        self,
        image: &[f32],
        width: u32,
        height: u32,
        illuminant: Option<[f64; 3]>,
    ) -> Result<BaselineOutput, BaselineError> {
        check_image(ImageRef {
            width,
            height,
            data: image,
        })?;
        self.separate_owned(image.to_vec(), width, height, illuminant)
    }

    /// [`Baseline::separate`] of an image the caller hands over: it is balanced in place, so a
    /// full-resolution view costs one image buffer less.
    pub fn separate_owned(
        self,
        mut image: Vec<f32>,
        width: u32,
        height: u32,
        illuminant: Option<[f64; 3]>,
    ) -> Result<BaselineOutput, BaselineError> {
        let view = ImageRef {
            width,
            height,
            data: &image,
        };
        check_image(view)?;
        let gamma = match illuminant {
            Some(given) => chroma::chromaticity_of_illuminant(given)?,
            None => estimate_illuminant_iic(view)?,
        };
        let scale = gamma.map(|g| (3.0 * g) as f32);
        for p in image.chunks_exact_mut(3) {
            for c in 0..3 {
                p[c] /= scale[c];
            }
        }
        let balanced = image;
        let mut out = self.separate_white(ImageRef {
            width,
            height,
            data: &balanced,
        })?;
        for part in [&mut out.diffuse, &mut out.specular] {
            for p in part.chunks_exact_mut(3) {
                for c in 0..3 {
                    p[c] *= scale[c];
                }
            }
        }
        Ok((out.diffuse, out.specular, gamma))
    }
}

/// Refuses an empty image or a buffer whose length is not `width * height * 3`.
pub(crate) fn check_image(image: ImageRef<'_>) -> Result<(), BaselineError> {
    if image.width == 0 || image.height == 0 {
        return Err(BaselineError::Empty {
            width: image.width,
            height: image.height,
        });
    }
    let expected = (image.width as usize)
        .checked_mul(image.height as usize)
        .and_then(|n| n.checked_mul(3));
    if expected != Some(image.data.len()) {
        return Err(BaselineError::SizeMismatch {
            width: image.width,
            height: image.height,
            expected: expected.unwrap_or(usize::MAX),
            got: image.data.len(),
        });
    }
    Ok(())
}

/// A channel value as the methods read it: negative or non-finite values become 0.
#[inline]
pub(crate) fn clean(v: f32) -> f32 {
    if v.is_finite() && v > 0.0 {
        v
    } else {
        0.0
    }
}

/// The image's pixels with [`clean`] applied.
pub(crate) fn clean_pixels(image: ImageRef<'_>) -> Vec<[f32; 3]> {
    use rayon::prelude::*;
    image
        .data
        .par_chunks_exact(3)
        .map(|p| [clean(p[0]), clean(p[1]), clean(p[2])])
        .collect()
}

/// Pixels per parallel work item of the per-pixel passes.
pub(crate) const PIXEL_CHUNK: usize = 16_384;

/// A cleaned pixel's grey specular `v` as the parts take it: clamped to `[0, min channel]` (0 when not finite).
#[inline]
pub(crate) fn grey_clamped(p: [f32; 3], v: f32) -> f32 {
    let min = p[0].min(p[1]).min(p[2]);
    if v.is_finite() {
        v.clamp(0.0, min)
    } else {
        0.0
    }
}

/// Shen 2013's specular of `image` under the light `illuminant` at the pixels `at`, as one grey value per
/// pixel and the balance scale `3·Γ` it divided by: the specular part [`Baseline::separate_owned`] returns
/// for Shen 2013 is `v · scale[c]` in channel `c`, bit for bit. The multi-view ratio cue needs only that at
/// the samples, and this way a 24 Mpixel view costs the result alone: the balanced pixels are read from
/// the image each time (for a stored image through a table per channel, the same division of every code
/// value done once), and the method's statistics are gathered without holding per-pixel buffers.
pub(crate) fn shen2013_grey_specular_under(
    image: crate::samples::ViewImage<'_>,
    illuminant: [f64; 3],
    at: &[u32],
    over: shen2013::MeanOver,
) -> Result<(Vec<f32>, [f32; 3]), BaselineError> {
    let (width, height) = (image.width(), image.height());
    match image {
        crate::samples::ViewImage::Linear(i) => check_image(i)?,
        // A stored image always holds its pixels; only its size can be refused.
        crate::samples::ViewImage::Stored(_) if width == 0 || height == 0 => {
            return Err(BaselineError::Empty { width, height })
        }
        crate::samples::ViewImage::Stored(_) => {}
    }
    let pixels = width as usize * height as usize;
    let gamma = chroma::chromaticity_of_illuminant(illuminant)?;
    let scale = gamma.map(|g| (3.0 * g) as f32);
    let balance = |v: [f32; 3]| [0, 1, 2].map(|c| clean(v[c] / scale[c]));
    let grey = match image {
        crate::samples::ViewImage::Stored(stored) => {
            if let Some((codes, table)) = stored.codes8() {
                grey_from_codes::<u8, 256>(codes, table, scale, at, over)
            } else if let Some((codes, table)) = stored.codes16() {
                grey_from_codes::<u16, 65536>(codes, table, scale, at, over)
            } else {
                shen2013::shen2013_grey_specular_at(pixels, |p| balance(stored.rgb(p)), at, over)
            }
        }
        crate::samples::ViewImage::Linear(i) => shen2013::shen2013_grey_specular_at(
            pixels,
            |p| balance([i.data[3 * p], i.data[3 * p + 1], i.data[3 * p + 2]]),
            at,
            over,
        ),
    };
    Ok((grey, scale))
}

/// [`shen2013::shen2013_grey_specular_at`] on an image of interleaved RGB `codes` whose linear light is
/// `table[code]`, balanced by `scale`: per channel a table of `clean(table[code] / scale[c])`, the same
/// values as balancing each decoded pixel. `N` is the number of codes (256 or 65536): a table of that
/// size indexed by a code needs no bounds check.
fn grey_from_codes<T: Copy + Into<usize> + Sync, const N: usize>(
    codes: &[T],
    table: &[f32],
    scale: [f32; 3],
    at: &[u32],
    over: shen2013::MeanOver,
) -> Vec<f32> {
    let balanced: [Box<[f32; N]>; 3] = [0, 1, 2].map(|c| {
        let mut t = Box::new([0.0f32; N]);
        for (b, &v) in t.iter_mut().zip(table) {
            *b = clean(v / scale[c]);
        }
        t
    });
    shen2013::shen2013_grey_specular_at(
        codes.len() / 3,
        #[inline(always)]
        |p| {
            let px = &codes[3 * p..3 * p + 3];
            [
                balanced[0][px[0].into() % N],
                balanced[1][px[1].into() % N],
                balanced[2][px[2].into() % N],
            ]
        },
        at,
        over,
    )
}

/// Builds the two parts from the image and a grey specular value per pixel (`specular_of(index, cleaned
/// pixel)`), clamped to `[0, min channel]` so the diffuse part stays non-negative and the parts add up to
/// the cleaned input.
pub(crate) fn separated_from_grey_specular(
    data: &[f32],
    specular_of: impl Fn(usize, [f32; 3]) -> f32 + Sync,
) -> Separated {
    use rayon::prelude::*;
    let mut diffuse = vec![0.0f32; data.len()];
    let mut spec = vec![0.0f32; data.len()];
    diffuse
        .par_chunks_mut(3 * PIXEL_CHUNK)
        .zip(spec.par_chunks_mut(3 * PIXEL_CHUNK))
        .enumerate()
        .for_each(|(chunk, (d, s))| {
            let start = chunk * PIXEL_CHUNK;
            let src = &data[3 * start..3 * start + d.len()];
            for (i, ((dp, sp), p)) in d
                .chunks_exact_mut(3)
                .zip(s.chunks_exact_mut(3))
                .zip(src.chunks_exact(3))
                .enumerate()
            {
                let p = [clean(p[0]), clean(p[1]), clean(p[2])];
                let v = grey_clamped(p, specular_of(start + i, p));
                for c in 0..3 {
                    dp[c] = p[c] - v;
                    sp[c] = v;
                }
            }
        });
    Separated {
        diffuse,
        specular: spec,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
pub(crate) mod tests {
    use super::*;

    /// A `width × height` image of a uniformly coloured patch `colour` under a shading ramp (1 at the left,
    /// 0.4 at the right) with a white specular blob of peak `peak` and radius `radius` centred at
    /// `(cx, cy)`, multiplied channel-wise by `light`. Returns the image and its true diffuse part.
    pub(crate) fn patch_with_blob(
        width: usize,
        height: usize,
        colour: [f32; 3],
        blob: (f32, f32, f32, f32),
        light: [f32; 3],
    ) -> (Vec<f32>, Vec<f32>) {
        let (cx, cy, radius, peak) = blob;
        let mut image = Vec::with_capacity(width * height * 3);
        let mut diffuse = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                let shade = 1.0 - 0.6 * x as f32 / (width - 1) as f32;
                let r2 = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)) / (radius * radius);
                let s = if r2 < 1.0 {
                    peak * (1.0 - r2).powi(2)
                } else {
                    0.0
                };
                for c in 0..3 {
                    let d = colour[c] * shade * light[c];
                    diffuse.push(d);
                    image.push(d + s * light[c]);
                }
            }
        }
        (image, diffuse)
    }

    /// Largest absolute difference between two buffers.
    pub(crate) fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn the_grey_specular_is_shen2013s_specular_part_bit_for_bit() {
        // Two patches (two clusters) with coloured blobs under a warm light, one pixel negative and one
        // not finite (cleaned to 0), as linear floats and as 8- and 16-bit codes.
        let (w, h) = (48usize, 20usize);
        let light = [1.2f32, 1.0, 0.7];
        let (mut image, _) = patch_with_blob(w, h, [0.6, 0.35, 0.25], (12.0, 9.0, 6.0, 0.5), light);
        let (other, _) = patch_with_blob(w, h, [0.2, 0.3, 0.5], (36.0, 11.0, 5.0, 0.4), light);
        for y in 0..h {
            for x in w / 2..w {
                for c in 0..3 {
                    image[3 * (y * w + x) + c] = other[3 * (y * w + x) + c];
                }
            }
        }
        image[7] = -0.2;
        image[40] = f32::NAN;
        let illuminant = light.map(f64::from);
        // The sRGB codes of the image (a value that is not finite stored as 0).
        let encoded = |encode: fn(f32) -> u16| -> Vec<u16> {
            image
                .iter()
                .map(|&v| encode(if v.is_finite() { v } else { 0.0 }))
                .collect()
        };
        let (w32, h32, srgb) = (w as u32, h as u32, colmap_io::Encoding::Srgb);
        let codes8 = encoded(|v| u16::from(colmap_io::srgb::srgb8_from_linear(v)));
        let codes8 = codes8.iter().map(|&c| c as u8).collect();
        let stored = colmap_io::StoredImage::from_codes8(w32, h32, codes8, srgb).unwrap();
        let decoded = stored.linear().data;
        let codes16 = encoded(colmap_io::srgb::srgb16_from_linear);
        let stored16 = colmap_io::StoredImage::from_codes16(w32, h32, codes16, srgb).unwrap();
        let decoded16 = stored16.linear().data;
        let lent = ImageRef {
            width: w as u32,
            height: h as u32,
            data: &image,
        };
        let every: Vec<u32> = (0..(w * h) as u32).collect();
        for (view, floats) in [
            (crate::samples::ViewImage::Linear(lent), &image),
            (crate::samples::ViewImage::Stored(&stored), &decoded),
            (crate::samples::ViewImage::Stored(&stored16), &decoded16),
        ] {
            let (grey, scale) =
                shen2013_grey_specular_under(view, illuminant, &every, MeanOver::Every).unwrap();
            let (_, specular, _) = Baseline::Shen2013
                .separate(floats, w as u32, h as u32, Some(illuminant))
                .unwrap();
            assert_eq!(grey.len(), w * h);
            assert!(
                grey.iter().filter(|&&v| v > 0.0).count() > 20,
                "the blobs are found"
            );
            for (p, &v) in grey.iter().enumerate() {
                for c in 0..3 {
                    assert_eq!(
                        (v * scale[c]).to_bits(),
                        specular[3 * p + c].to_bits(),
                        "pixel {p}"
                    );
                }
            }
        }
        // At a subset of the pixels, the same values as at every pixel.
        let some: Vec<u32> = every.iter().copied().filter(|p| p % 7 == 3).collect();
        let (all, _) =
            shen2013_grey_specular_under(lent.into(), illuminant, &every, MeanOver::Every).unwrap();
        let (part, _) =
            shen2013_grey_specular_under(lent.into(), illuminant, &some, MeanOver::Every).unwrap();
        assert_eq!(part.len(), some.len());
        for (&p, v) in some.iter().zip(&part) {
            assert_eq!(v.to_bits(), all[p as usize].to_bits(), "pixel {p}");
        }
        let short = ImageRef {
            width: 4,
            height: 4,
            data: &image[..30],
        };
        assert!(matches!(
            shen2013_grey_specular_under(short.into(), illuminant, &[0], MeanOver::Every),
            Err(BaselineError::SizeMismatch {
                expected: 48,
                got: 30,
                ..
            })
        ));
    }

    #[test]
    fn baseline_refuses_bad_sizes() {
        let data = vec![0.5f32; 10];
        for b in Baseline::ALL {
            assert!(matches!(
                b.separate(&data, 2, 2, None),
                Err(BaselineError::SizeMismatch { expected: 12, .. })
            ));
            assert!(matches!(
                b.separate(&[], 0, 5, Some([1.0; 3])),
                Err(BaselineError::Empty { .. })
            ));
            assert!(matches!(
                b.separate(&[0.5; 12], 2, 2, Some([1.0, -1.0, 1.0])),
                Err(BaselineError::BadIlluminant(_))
            ));
            // Huge claimed sizes fail on the length check, not an allocation.
            assert!(b.separate(&data, u32::MAX, u32::MAX, None).is_err());
        }
    }

    #[test]
    fn baseline_names_round_trip() {
        for b in Baseline::ALL {
            assert_eq!(Baseline::from_name(b.name()), Some(b));
        }
        assert_eq!(Baseline::from_name("YANG2010"), Some(Baseline::Yang2010));
        assert_eq!(Baseline::from_name("tan2005"), None);
    }

    #[test]
    fn baseline_odd_values_do_not_panic() {
        let mut data = vec![0.3f32; 8 * 8 * 3];
        data[0] = f32::NAN;
        data[5] = f32::INFINITY;
        data[7] = -2.0;
        for b in Baseline::ALL {
            let (d, s, g) = b.separate(&data, 8, 8, None).unwrap();
            assert!(d.iter().chain(&s).all(|v| v.is_finite() && *v >= 0.0));
            assert!(g.iter().all(|v| v.is_finite() && *v > 0.0));
        }
    }

    /// The blob (radius 8 px, peak 0.5) is small against Yang 2010's spatial σ (a quarter of the smaller
    /// side, 24 px here), as that method needs: its error grows with the highlight's share of the filter
    /// window (measured: 1.3/255 at radius 8, 2.1/255 at 10, 4.1/255 at 14 for this patch), while the
    /// intensity-ratio methods are exact here at any size.
    #[test]
    fn baseline_patch_under_white_blob_gives_patch_colour() {
        let (w, h) = (128, 96);
        let colour = [0.6, 0.3, 0.1];
        let (image, truth) = patch_with_blob(w, h, colour, (40.0, 48.0, 8.0, 0.5), [1.0; 3]);
        for b in Baseline::ALL {
            let (d, s, _) = b.separate(&image, w as u32, h as u32, Some(WHITE)).unwrap();
            let err = max_abs_diff(&d, &truth);
            assert!(err < 2.0 / 255.0, "{}: max diffuse error {err}", b.name());
            let sum: Vec<f32> = d.iter().zip(&s).map(|(a, b)| a + b).collect();
            assert!(max_abs_diff(&sum, &image) < 1e-6);
        }
    }

    #[test]
    fn baseline_tinted_patch_with_known_illuminant() {
        let (w, h) = (128, 96);
        let light = [1.2, 1.0, 0.7];
        let (image, truth) = patch_with_blob(w, h, [0.3, 0.6, 0.15], (40.0, 48.0, 8.0, 0.4), light);
        for b in Baseline::ALL {
            let (d, _, g) = b
                .separate(&image, w as u32, h as u32, Some(light.map(f64::from)))
                .unwrap();
            assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let err = max_abs_diff(&d, &truth);
            assert!(err < 2.0 / 255.0, "{}: max diffuse error {err}", b.name());
        }
    }

    #[test]
    fn baseline_image_without_specular_is_nearly_unchanged() {
        // Three diffuse colours under smooth shading, no highlight at all.
        let (w, h) = (120, 90);
        let colours = [[0.7, 0.2, 0.1], [0.1, 0.5, 0.3], [0.2, 0.25, 0.7]];
        let mut image = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let shade = 0.3 + 0.7 * ((x as f32 / w as f32) * (1.0 - 0.5 * y as f32 / h as f32));
                let c = colours[(x * 3 / w + y / 45) % 3];
                image.extend(c.iter().map(|v| v * shade));
            }
        }
        for b in Baseline::ALL {
            let (d, s, _) = b.separate(&image, w as u32, h as u32, Some(WHITE)).unwrap();
            let err = max_abs_diff(&d, &image);
            let max_s = s.iter().fold(0.0f32, |a, v| a.max(*v));
            assert!(err < 2.0 / 255.0, "{}: changed by {err}", b.name());
            assert!(max_s < 2.0 / 255.0, "{}: specular {max_s}", b.name());
        }
    }
}
