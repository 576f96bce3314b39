//! The pictures of `hlr report`: thumbnails, the error heat map, the lighting on spheres, the objective plots.
//!
//! Everything here works on display values (what a screen shows, [0, 1], sRGB-encoded) and writes 8-bit PNG
//! through `colmap_io::write_image` with the linear code mapping, so no transfer curve is applied twice.

use std::path::Path;

use anyhow::{Context, Result};
use colmap_io::image_file::{Encoding, FileFormat, ImageInfo};
use colmap_io::{write_image, RgbImage, StoredImage};
use hlr_solver::sh::{self, SH_COUNT};
use plotters::prelude::*;
use rayon::prelude::*;

/// Width of a view's thumbnails in pixels (the height keeps the aspect ratio).
pub const THUMB_WIDTH: u32 = 256;
/// Diameter of the lighting spheres in pixels.
pub const SPHERE_SIZE: u32 = 160;
/// The specular part is shown ×2, as in the paper's figures, so faint highlights are visible.
pub const SPECULAR_DISPLAY_GAIN: f32 = 2.0;
/// |pred − GT| (mean over channels, stored values on [0, 1]) at which the heat map saturates.
pub const ERROR_FULL_SCALE: f32 = 0.1;
/// Background of the sphere pictures (the page's background, display value).
const SPHERE_BACKGROUND: [f32; 3] = [1.0, 1.0, 1.0];

/// 8-bit RGB PNG, values written as given (display values).
const PNG_DISPLAY: ImageInfo = ImageInfo {
    format: FileFormat::Png,
    bit_depth: 8,
    channels: 3,
    encoding: Encoding::Linear,
};

/// Writes display values `img` as an 8-bit PNG.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    write_image(path, img, &PNG_DISPLAY).with_context(|| format!("writing {}", path.display()))
}

/// The linear light of an image read with `Encoding::Linear` (code values over full scale): integer images
/// stored sRGB-encoded are decoded through the sRGB curve; float images (EXR, float TIFF) and integer images
/// declared linear (`--input-encoding linear`) hold light already.
pub fn linear_from_stored(
    mut img: RgbImage,
    info: &ImageInfo,
    integer_is_linear: bool,
) -> RgbImage {
    let float = info.format == FileFormat::Exr || info.bit_depth == 32;
    if float || integer_is_linear {
        return img;
    }
    // An 8- or 16-bit file read this way holds `code / full scale` exactly, so the code comes back by
    // rounding and its light from the decode table (the same `linear_from_srgb` values): a `powf` per value
    // was a quarter of the report page's time at 24 Mpixel.
    let table = match info.bit_depth {
        8 => Some((colmap_io::srgb::srgb8_table(), 255.0f32)),
        16 => Some((colmap_io::srgb::srgb16_table(), 65535.0f32)),
        _ => None,
    };
    match table {
        // `+ 0.5` and truncation, not `round()`: the value is within an ulp of a whole code, so both give
        // it, and `round()` is a call into libm per value on x86-64's baseline (no SSE4.1), a third of
        // the page's time at 24 Mpixel.
        Some((table, full)) => img.data.par_iter_mut().for_each(|v| {
            let code = (v.clamp(0.0, 1.0) * full + 0.5) as usize;
            *v = table[code.min(table.len() - 1)];
        }),
        None => img.data.par_iter_mut().for_each(|v| {
            *v = colmap_io::srgb::linear_from_srgb(v.clamp(0.0, 1.0));
        }),
    }
    img
}

/// The display thumbnail of a linear-light image: [`THUMB_WIDTH`] wide, each pixel the mean light of the
/// pixels it covers, then sRGB-encoded and multiplied by `gain` (clipped to [0, 1]). Averaging light, not code
/// values, lets `hlr run` make it from the images in memory and `hlr report` from the files alike.
pub fn display_thumbnail_from_linear(img: &RgbImage, gain: f32) -> RgbImage {
    display_from_light(thumbnail_from_image(img, THUMB_WIDTH), gain)
}

/// [`display_thumbnail_from_linear`] of a stored image (its codes decoded pixel by pixel).
pub fn display_thumbnail_from_stored(img: &StoredImage, gain: f32) -> RgbImage {
    let thumb = thumbnail_from_pixels(img.width, img.height, |p| img.rgb(p), THUMB_WIDTH);
    display_from_light(thumb, gain)
}

/// Linear light as display values: sRGB-encoded, times `gain`, clipped to [0, 1].
fn display_from_light(mut t: RgbImage, gain: f32) -> RgbImage {
    for v in &mut t.data {
        *v = (colmap_io::srgb::srgb_from_linear(v.max(0.0)) * gain).clamp(0.0, 1.0);
    }
    t
}

/// `img` scaled to `width` pixels wide (aspect kept, at least one row) by averaging the source pixels each
/// output pixel covers (nearest pixel when enlarging).
pub fn thumbnail_from_image(img: &RgbImage, width: u32) -> RgbImage {
    if img.data.len() < img.pixel_count() * 3 {
        return thumbnail_from_pixels(img.width, img.height, |_| [0.0; 3], width);
    }
    thumbnail_from_pixels(
        img.width,
        img.height,
        |p| [img.data[3 * p], img.data[3 * p + 1], img.data[3 * p + 2]],
        width,
    )
}

/// Source rows and columns a thumbnail pixel reads at most: where it covers more (a 6000-pixel-wide view
/// shrunk to [`THUMB_WIDTH`] covers 23 × 23), it reads this many spread evenly over its span, so a
/// 24-Mpixel view's three thumbnails read 4 M pixels instead of 72 M (0.6 s of CPU a view at 12 × 6000×4000,
/// BENCHMARKS.md). Eight per side still catches a highlight a few pixels wide; the page only shows them.
const THUMB_TAPS: usize = 8;

/// The source positions in `lo..hi` that a thumbnail pixel reads: all of them, or [`THUMB_TAPS`] at the
/// centres of equal parts of the span.
fn thumbnail_taps(lo: usize, hi: usize) -> impl Iterator<Item = usize> {
    let n = hi - lo;
    let taps = n.min(THUMB_TAPS);
    (0..taps).map(move |k| {
        if n <= THUMB_TAPS {
            lo + k
        } else {
            lo + (2 * k + 1) * n / (2 * THUMB_TAPS)
        }
    })
}

/// The thumbnail of a `source_width × source_height` image whose pixel `p` (`row * width + column`) is
/// `pixel(p)`: `width` pixels wide (aspect kept, at least one row), each the mean of the source pixels it
/// covers (nearest pixel when enlarging), or of [`THUMB_TAPS`] × [`THUMB_TAPS`] of them spread over its
/// area where it covers more.
pub fn thumbnail_from_pixels(
    source_width: u32,
    source_height: u32,
    pixel: impl Fn(usize) -> [f32; 3] + Sync,
    width: u32,
) -> RgbImage {
    let (sw, sh) = (source_width.max(1) as usize, source_height.max(1) as usize);
    let w = width.max(1) as usize;
    let h = ((sh as f64 * w as f64 / sw as f64).round() as usize).max(1);
    let mut out = RgbImage::new(w as u32, h as u32);
    if source_width == 0 || source_height == 0 {
        return out;
    }
    // Rows in parallel: a 24-Mpixel source is a fifth of a second a thumbnail on one core.
    out.data
        .par_chunks_mut(3 * w)
        .enumerate()
        .for_each(|(y, row)| {
            let y0 = y * sh / h;
            let y1 = ((y + 1) * sh / h).max(y0 + 1).min(sh);
            for x in 0..w {
                let x0 = x * sw / w;
                let x1 = ((x + 1) * sw / w).max(x0 + 1).min(sw);
                let mut sum = [0.0f64; 3];
                let mut n = 0usize;
                for yy in thumbnail_taps(y0, y1) {
                    for xx in thumbnail_taps(x0, x1) {
                        for (s, v) in sum.iter_mut().zip(pixel(yy * sw + xx)) {
                            *s += v as f64;
                        }
                        n += 1;
                    }
                }
                let n = n as f64;
                for (d, s) in row[3 * x..3 * x + 3].iter_mut().zip(sum) {
                    *d = (s / n) as f32;
                }
            }
        });
    out
}

/// A perceptually ordered dark-to-bright colour ramp (black, purple, red, orange, pale yellow), `t` in [0, 1].
pub fn heat_colour(t: f32) -> [f32; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [0.0, 0.0, 0.02],
        [0.34, 0.06, 0.43],
        [0.73, 0.21, 0.33],
        [0.98, 0.55, 0.04],
        [0.99, 1.0, 0.64],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let s = t * (STOPS.len() - 1) as f32;
    let i = (s.floor() as usize).min(STOPS.len() - 2);
    let f = s - i as f32;
    [0, 1, 2].map(|c| STOPS[i][c] + f * (STOPS[i + 1][c] - STOPS[i][c]))
}

/// The heat colour of one pixel's error `|pred − gt|` (mean over channels of stored values), full scale at
/// [`ERROR_FULL_SCALE`].
fn error_heat(p: [f32; 3], g: [f32; 3]) -> [f32; 3] {
    let e = ((p[0] - g[0]).abs() + (p[1] - g[1]).abs() + (p[2] - g[2]).abs()) / 3.0;
    heat_colour(e / ERROR_FULL_SCALE)
}

/// The thumbnail, `width` pixels wide, of the heat map of `|pred − gt|` ([`thumbnail_from_image`] of the
/// full-size map, made without it: a 24-Mpixel map is 288 MB). `None` when the sizes differ.
pub fn error_thumbnail_from_pair(pred: &RgbImage, gt: &RgbImage, width: u32) -> Option<RgbImage> {
    if (pred.width, pred.height) != (gt.width, gt.height)
        || pred.data.len() != gt.data.len()
        || pred.data.len() < pred.pixel_count() * 3
    {
        return None;
    }
    let at = |img: &RgbImage, p: usize| [img.data[3 * p], img.data[3 * p + 1], img.data[3 * p + 2]];
    Some(thumbnail_from_pixels(
        pred.width,
        pred.height,
        |p| error_heat(at(pred, p), at(gt, p)),
        width,
    ))
}

/// The display colour of a light chromaticity: scaled so its largest channel is 1, then sRGB-encoded.
pub fn swatch_colour(chroma: [f64; 3]) -> [u8; 3] {
    let m = chroma.iter().cloned().fold(0.0f64, f64::max);
    chroma.map(|c| {
        let v = if m > 0.0 {
            (c / m).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (colmap_io::srgb::srgb_from_linear(v as f32) * 255.0).round() as u8
    })
}

/// Which half of the sphere a picture shows: the world's +z half (seen from +z, +y up, +x right) or the −z
/// half (seen from −z, +y up, +x left).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hemisphere {
    /// Seen from +z.
    Front,
    /// Seen from −z.
    Back,
}

/// The unit direction under pixel `(x, y)` of a `size`-pixel orthographic picture of the unit sphere, or
/// `None` outside the disc.
fn sphere_direction(x: u32, y: u32, size: u32, half: Hemisphere) -> Option<[f64; 3]> {
    let r = size as f64 / 2.0;
    let u = (x as f64 + 0.5 - r) / r;
    let v = (r - (y as f64 + 0.5)) / r;
    let z2 = 1.0 - u * u - v * v;
    if z2 < 0.0 {
        return None;
    }
    let z = z2.sqrt();
    Some(match half {
        Hemisphere::Front => [u, v, z],
        Hemisphere::Back => [-u, v, -z],
    })
}

/// Pictures of a function of direction on both hemispheres, times the chromaticity, normalised together so
/// the brightest value is white-ish; negative values (an SH fit may dip below zero) are drawn blue.
fn sphere_pair(f: &dyn Fn([f64; 3]) -> f64, chroma: [f64; 3], size: u32) -> [RgbImage; 2] {
    let halves = [Hemisphere::Front, Hemisphere::Back];
    let mut peak = 0.0f64;
    for half in halves {
        for y in 0..size {
            for x in 0..size {
                if let Some(d) = sphere_direction(x, y, size, half) {
                    peak = peak.max(f(d).abs());
                }
            }
        }
    }
    let cmax = chroma.iter().cloned().fold(0.0f64, f64::max);
    let tint = chroma.map(|c| if cmax > 0.0 { c / cmax } else { 1.0 });
    halves.map(|half| {
        let mut img = RgbImage::new(size, size);
        for y in 0..size {
            for x in 0..size {
                let rgb = match sphere_direction(x, y, size, half) {
                    None => SPHERE_BACKGROUND,
                    Some(d) => {
                        let v = if peak > 0.0 { f(d) / peak } else { 0.0 };
                        let lin = if v >= 0.0 {
                            tint.map(|t| t * v)
                        } else {
                            [0.0, 0.0, -v]
                        };
                        lin.map(|c| colmap_io::srgb::srgb_from_linear(c.clamp(0.0, 1.0) as f32))
                    }
                };
                img.set(x, y, rgb);
            }
        }
        img
    })
}

/// The SH environment `L(ω)` (paper eq. 2) on the sphere of directions: front and back halves.
pub fn radiance_spheres(light: &[f64; SH_COUNT], chroma: [f64; 3], size: u32) -> [RgbImage; 2] {
    sphere_pair(&|d| sh::radiance(light, d), chroma, size)
}

/// A sphere shaded by the estimated lighting `s(n)` (paper eq. 7), as the mesh's normals see it.
pub fn shading_spheres(light: &[f64; SH_COUNT], chroma: [f64; 3], size: u32) -> [RgbImage; 2] {
    sphere_pair(&|n| sh::shading(light, n), chroma, size)
}

/// One stage's objective per iteration, for the plot.
#[derive(Debug, Clone, Default)]
pub struct History {
    /// The stage's name.
    pub stage: String,
    /// `(total, E0, E_NN, E_OSP)` at each iteration.
    pub terms: Vec<[f64; 4]>,
}

/// Consecutive runs of positive finite values of `ys` as `(iteration, value)` points (a log axis has no
/// room for zeros: an E_NN that reaches 0 leaves a gap).
fn positive_runs(ys: impl Iterator<Item = f64>) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for (i, y) in ys.enumerate() {
        if y.is_finite() && y > 0.0 {
            if let Some(last) = runs.last_mut() {
                last.push((i as f64, y));
            }
        } else if runs.last().is_some_and(|r| !r.is_empty()) {
            runs.push(Vec::new());
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

/// An SVG plot (log objective against iteration) of one stage's total and its terms.
pub fn objective_plot_svg(h: &History, width: u32, height: u32) -> Result<String> {
    const NAMES: [&str; 4] = ["total", "E0 (data)", "E_NN", "E_OSP"];
    let colours = [
        BLACK,
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
    ];
    let series: Vec<Vec<Vec<(f64, f64)>>> = (0..4)
        .map(|k| positive_runs(h.terms.iter().map(|t| t[k])))
        .collect();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for p in series.iter().flatten().flatten() {
        lo = lo.min(p.1);
        hi = hi.max(p.1);
    }
    if !(lo.is_finite() && hi > 0.0) {
        (lo, hi) = (1e-6, 1.0);
    }
    let (lo, hi) = (lo / 1.5, hi * 1.5);
    let x_max = (h.terms.len().max(2) - 1) as f64;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
        let plot_err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plotting the objective: {e}");
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("stage {}: objective per iteration", h.stage),
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..x_max, (lo..hi).log_scale())
            .map_err(|e| plot_err(&e))?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .y_desc("energy")
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| plot_err(&e))?;
        for (k, runs) in series.iter().enumerate() {
            let colour = colours[k];
            for (ri, run) in runs.iter().enumerate() {
                let drawn = chart
                    .draw_series(LineSeries::new(run.iter().copied(), colour.stroke_width(2)))
                    .map_err(|e| plot_err(&e))?;
                if ri == 0 {
                    drawn.label(NAMES[k]).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
                    });
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(200, 200, 200))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| plot_err(&e))?;
        root.present().map_err(|e| plot_err(&e))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thumbnail_averages_and_keeps_the_aspect() {
        let mut img = RgbImage::new(4, 2);
        img.set(0, 0, [1.0, 1.0, 1.0]);
        let t = thumbnail_from_image(&img, 2);
        assert_eq!((t.width, t.height), (2, 1));
        assert!((t.get(0, 0)[0] - 0.25).abs() < 1e-6);
        assert_eq!(t.get(1, 0), [0.0; 3]);
        let up = thumbnail_from_image(&img, 8);
        assert_eq!((up.width, up.height), (8, 4));
        assert_eq!(up.get(1, 1), [1.0; 3]);
    }

    #[test]
    fn a_large_image_is_shrunk_from_taps_spread_over_each_pixel() {
        // 25 × 25 source pixels per thumbnail pixel: a linear ramp averages to its centre value from the
        // eight taps a side as from all of them, a flat image stays flat, and a 4-pixel-wide stripe
        // anywhere in a box is still seen.
        let (w, h) = (25 * 16u32, 25 * 4u32);
        let mut ramp = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                ramp.set(x, y, [x as f32 / w as f32, y as f32 / h as f32, 0.5]);
            }
        }
        let t = thumbnail_from_image(&ramp, 16);
        assert_eq!((t.width, t.height), (16, 4));
        for ty in 0..4 {
            for tx in 0..16 {
                let exact = [
                    (25 * tx + 12) as f32 / w as f32,
                    (25 * ty + 12) as f32 / h as f32,
                ];
                let got = t.get(tx, ty);
                assert!(
                    (got[0] - exact[0]).abs() < 0.2 / 16.0,
                    "{got:?} against {exact:?}"
                );
                assert!(
                    (got[1] - exact[1]).abs() < 0.2 / 4.0,
                    "{got:?} against {exact:?}"
                );
                assert_eq!(got[2], 0.5);
            }
        }
        for x0 in 0..22 {
            let mut stripe = RgbImage::new(25, 25);
            for y in 0..25 {
                for x in x0..x0 + 4 {
                    stripe.set(x, y, [1.0; 3]);
                }
            }
            let t = thumbnail_from_image(&stripe, 1);
            assert!(t.get(0, 0)[0] > 0.0, "a stripe at column {x0} is lost");
        }
    }

    #[test]
    fn display_thumbnail_averages_light_then_encodes() {
        // Half the pixels black, half at linear 1: the mean light is 0.5, shown as sRGB(0.5) ≈ 0.735.
        let mut img = RgbImage::new(2 * THUMB_WIDTH, 2);
        for x in (0..img.width).step_by(2) {
            img.set(x, 0, [1.0; 3]);
            img.set(x, 1, [1.0; 3]);
        }
        let t = display_thumbnail_from_linear(&img, 1.0);
        assert_eq!((t.width, t.height), (THUMB_WIDTH, 1));
        let want = colmap_io::srgb::srgb_from_linear(0.5);
        assert!(
            t.data.iter().all(|v| (v - want).abs() < 1e-5),
            "{:?}",
            &t.data[..3]
        );
        // The gain scales display values and clips.
        let bright = display_thumbnail_from_linear(&img, 2.0);
        assert!(bright.data.iter().all(|v| *v == 1.0));
    }

    #[test]
    fn linear_from_stored_decodes_only_srgb_integers() {
        let png8 = ImageInfo {
            format: FileFormat::Png,
            bit_depth: 8,
            channels: 3,
            encoding: Encoding::Srgb,
        };
        let mut img = RgbImage::new(1, 1);
        img.set(0, 0, [128.0 / 255.0, 0.0, 1.0]);
        let lin = linear_from_stored(img.clone(), &png8, false);
        assert_eq!(
            lin.get(0, 0)[0],
            colmap_io::srgb::linear_from_srgb(128.0 / 255.0)
        );
        assert_eq!(lin.get(0, 0)[2], 1.0);
        assert_eq!(
            linear_from_stored(img.clone(), &png8, true).get(0, 0),
            [128.0 / 255.0, 0.0, 1.0]
        );
        // Every 8-bit and every 16-bit code as the file reader gives them (code / full scale):
        // the light of the sRGB formula, bit for bit.
        for (depth, full, step) in [(8u8, 255u32, 1usize), (16, 65535, 1)] {
            let codes: Vec<u32> = (0..=full).step_by(step).collect();
            let mut all = RgbImage::new(codes.len() as u32, 1);
            for (x, &c) in codes.iter().enumerate() {
                let v = c as f32 / full as f32;
                all.set(x as u32, 0, [v, v, v]);
            }
            let info = ImageInfo {
                bit_depth: depth,
                ..png8
            };
            let lin = linear_from_stored(all, &info, false);
            for (x, &c) in codes.iter().enumerate() {
                let want = colmap_io::srgb::linear_from_srgb(c as f32 / full as f32);
                assert_eq!(
                    lin.get(x as u32, 0)[1].to_bits(),
                    want.to_bits(),
                    "{depth}-bit code {c}"
                );
            }
        }
        let exr = ImageInfo {
            format: FileFormat::Exr,
            bit_depth: 32,
            ..png8
        };
        assert_eq!(
            linear_from_stored(img, &exr, false).get(0, 0),
            [128.0 / 255.0, 0.0, 1.0]
        );
    }

    #[test]
    fn heat_ramp_runs_dark_to_bright_and_clamps() {
        let lum = |c: [f32; 3]| c[0] + c[1] + c[2];
        let mut prev = -1.0;
        for i in 0..=20 {
            let l = lum(heat_colour(i as f32 / 20.0));
            assert!(l > prev, "{i}");
            prev = l;
        }
        assert_eq!(heat_colour(-1.0), heat_colour(0.0));
        assert_eq!(heat_colour(5.0), heat_colour(1.0));
        assert_eq!(heat_colour(f32::NAN), heat_colour(1.0));
    }

    #[test]
    fn error_thumbnail_is_the_thumbnail_of_the_full_heat_map() {
        let (w, h) = (37u32, 23u32);
        let mut a = RgbImage::new(w, h);
        let mut b = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let v = ((x * 7 + y * 13) % 17) as f32 / 16.0;
                a.set(x, y, [v, 0.5 * v, 0.1]);
                b.set(x, y, [0.9 * v, 0.5 * v + 0.02 * (x % 3) as f32, 0.1]);
            }
        }
        let mut full = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                full.set(x, y, error_heat(a.get(x, y), b.get(x, y)));
            }
        }
        for width in [5, 10, 37, 50] {
            let want = thumbnail_from_image(&full, width);
            let got = error_thumbnail_from_pair(&a, &b, width).unwrap();
            assert_eq!((got.width, got.height), (want.width, want.height));
            assert_eq!(got.data, want.data, "width {width}");
        }
        // Equal pixels are dark, a full-scale error is the ramp's top; other sizes are refused.
        assert_eq!(error_heat([0.2; 3], [0.2; 3]), heat_colour(0.0));
        assert_eq!(error_heat([0.0; 3], [1.0; 3]), heat_colour(1.0));
        assert!(error_thumbnail_from_pair(&a, &RgbImage::new(2, 3), 5).is_none());
    }

    #[test]
    fn swatch_is_the_chromaticity_at_full_brightness() {
        assert_eq!(swatch_colour([0.5, 0.5, 0.5]), [255, 255, 255]);
        let c = swatch_colour([0.9, 0.4, 0.2]);
        assert_eq!(c[0], 255);
        assert!(c[1] > c[2]);
        assert_eq!(swatch_colour([0.0; 3]), [0, 0, 0]);
    }

    #[test]
    fn a_light_from_above_brightens_the_top_of_both_spheres() {
        let mut l = [0.0; SH_COUNT];
        l[0] = 1.0;
        l[1] = 0.8; // Y1-1 ∝ y: light from +y
        for img in shading_spheres(&l, [1.0; 3], 32) {
            let top = img.get(16, 3)[0];
            let bottom = img.get(16, 28)[0];
            assert!(top > bottom, "{top} {bottom}");
            assert_eq!(img.get(0, 0), SPHERE_BACKGROUND);
        }
        // a lobe along +z shows on the front picture only
        let mut l = [0.0; SH_COUNT];
        l[2] = 1.0;
        let [front, back] = radiance_spheres(&l, [1.0; 3], 32);
        assert!(front.get(16, 16)[0] > 0.9);
        assert!(back.get(16, 16)[2] > 0.9 && back.get(16, 16)[0] == 0.0);
    }

    #[test]
    fn plot_is_an_svg_with_the_series_and_survives_zeros() {
        let h = History {
            stage: "mirror".into(),
            terms: (0..50)
                .map(|i| {
                    let t = 1.0 / (1.0 + i as f64);
                    [t, 0.7 * t, if i % 10 < 5 { 0.0 } else { 0.01 * t }, 0.3 * t]
                })
                .collect(),
        };
        let svg = objective_plot_svg(&h, 480, 300).unwrap();
        assert!(svg.contains("<svg") && svg.contains("</svg>"));
        assert!(svg.contains("iteration") && svg.contains("E_OSP"));
        assert!(svg.matches("<polyline").count() >= 4, "{svg}");
        let empty = History::default();
        assert!(objective_plot_svg(&empty, 480, 300).is_ok());
    }

    #[test]
    fn positive_runs_split_at_zeros() {
        let r = positive_runs([1.0, 2.0, 0.0, 0.0, 3.0, f64::NAN].into_iter());
        assert_eq!(r, vec![vec![(0.0, 1.0), (1.0, 2.0)], vec![(4.0, 3.0)]]);
    }
}
