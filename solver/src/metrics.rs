//! Evaluation metrics of the paper's Section 5: per-view RMSE and SSIM inside a mask's bounding box, their
//! spread across views (Table 2's SD and RSD), and a specular-leak score for the ground-truth highlights.
//!
//! Images come in as plain slices: linear or encoded RGB (whatever the caller compares), `f32`, interleaved
//! `[r, g, b, r, g, b, ...]`, row-major, top row first, `width * height * 3` values, on a [0, 1] scale
//! (the data range is 1). Nothing here clamps: a caller comparing clamped outputs clamps them first.
//!
//! SSIM follows Wang et al. 2004 exactly as scikit-image's
//! `structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1,
//! channel_axis=-1)` computes it (checked against scikit-image 0.26 in the tests):
//! - the window is a Gaussian of σ = 1.5 truncated at 3.5σ, radius `int(3.5 * 1.5 + 0.5)` = 5, so 11×11,
//!   normalised to sum 1 (scipy's `gaussian_filter` kernel), applied separably;
//! - moments are population ones (`cov_norm = 1`): `σx² = G*(x²) − (G*x)²`, and so on;
//! - C1 = (0.01·L)², C2 = (0.03·L)², L = 1;
//! - with no `padding_mode`, scikit-image filters with its default border mode and then crops
//!   `pad = (win_size − 1) / 2` = 5 pixels from every side of the SSIM map before taking its mean. Every
//!   pixel that survives the crop has its whole window inside the image, so the border mode never matters;
//!   this module computes the cropped ("valid") map directly and never pads;
//! - each channel's mean SSIM is taken separately and the three are averaged (equal pixel counts, so the
//!   same as the mean over all of them).

use rayon::prelude::*;

/// Half-width of the SSIM window: scikit-image's `int(truncate * sigma + 0.5)` with truncate 3.5, σ 1.5.
pub const SSIM_RADIUS: usize = 5;
/// Side of the SSIM window (11), the smallest box SSIM accepts.
pub const SSIM_WINDOW: usize = 2 * SSIM_RADIUS + 1;
/// Standard deviation of the SSIM window, in pixels (Wang et al. 2004).
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM's K1 (Wang et al. 2004).
pub const SSIM_K1: f64 = 0.01;
/// SSIM's K2 (Wang et al. 2004).
pub const SSIM_K2: f64 = 0.03;
/// Share of the in-mask pixels, strongest ground-truth specular first, that [`specular_leak`] looks at.
pub const SPECULAR_LEAK_FRACTION: f64 = 0.05;

/// What is wrong with a metric's inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// A buffer does not have the length its image size implies.
    #[error("{what} holds {got} values but a {width}x{height} image needs {expected}")]
    SizeMismatch {
        /// Which buffer.
        what: &'static str,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// Values the size implies.
        expected: usize,
        /// Values the buffer holds.
        got: usize,
    },
    /// A value is NaN or infinite.
    #[error("{what} holds a non-finite value at index {index}")]
    NonFinite {
        /// Which buffer.
        what: &'static str,
        /// Index of the first such value.
        index: usize,
    },
    /// The box leaves the image or is empty.
    #[error("box {bbox:?} is empty or not inside the {width}x{height} image")]
    BadBox {
        /// The box.
        bbox: BoundingBox,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// The box is smaller than the SSIM window (scikit-image refuses such images as well).
    #[error("a {box_width}x{box_height} region is smaller than the {SSIM_WINDOW}x{SSIM_WINDOW} SSIM window")]
    TooSmall {
        /// Box width.
        box_width: usize,
        /// Box height.
        box_height: usize,
    },
    /// The mask selects no pixel.
    #[error("the mask selects no pixel")]
    EmptyMask,
}

/// A pixel rectangle, half-open: columns `x0..x1`, rows `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BoundingBox {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// One past the last column.
    pub x1: usize,
    /// One past the last row.
    pub y1: usize,
}

impl BoundingBox {
    /// The whole image.
    pub fn full(width: usize, height: usize) -> Self {
        Self {
            x0: 0,
            y0: 0,
            x1: width,
            y1: height,
        }
    }

    /// Columns in the box.
    pub fn width(&self) -> usize {
        self.x1.saturating_sub(self.x0)
    }

    /// Rows in the box.
    pub fn height(&self) -> usize {
        self.y1.saturating_sub(self.y0)
    }

    fn check(&self, width: usize, height: usize) -> Result<(), MetricsError> {
        if self.x0 >= self.x1 || self.y0 >= self.y1 || self.x1 > width || self.y1 > height {
            return Err(MetricsError::BadBox {
                bbox: *self,
                width,
                height,
            });
        }
        Ok(())
    }
}

/// Per-view scores, as the paper's Table 1 lists them (RMSE on the [0, 1] scale: report ×100).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewMetrics {
    /// RMSE over every pixel and channel of the box.
    pub rmse: f64,
    /// Mean SSIM of the box (channels averaged).
    pub ssim: f64,
    /// The box both were computed in.
    pub bbox: BoundingBox,
}

/// Spread of one score across views (the paper's Tables 1 and 2).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Number of values.
    pub count: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Population standard deviation (divides by n), see [`summary_from_values`].
    pub sd: f64,
    /// Relative standard deviation `sd / mean × 100`; NaN when the mean is 0.
    pub rsd: f64,
}

fn check_image(
    what: &'static str,
    data: &[f32],
    width: usize,
    height: usize,
) -> Result<(), MetricsError> {
    let expected = width.saturating_mul(height).saturating_mul(3);
    if data.len() != expected {
        return Err(MetricsError::SizeMismatch {
            what,
            width,
            height,
            expected,
            got: data.len(),
        });
    }
    if let Some(index) = data.iter().position(|v| !v.is_finite()) {
        return Err(MetricsError::NonFinite { what, index });
    }
    Ok(())
}

fn check_mask(mask: &[bool], width: usize, height: usize) -> Result<(), MetricsError> {
    let expected = width.saturating_mul(height);
    if mask.len() != expected {
        return Err(MetricsError::SizeMismatch {
            what: "mask",
            width,
            height,
            expected,
            got: mask.len(),
        });
    }
    Ok(())
}

/// The smallest box holding every `true` pixel of `mask` (`width * height` values, row-major);
/// `None` when the mask is empty.
pub fn bbox_from_mask(
    mask: &[bool],
    width: usize,
    height: usize,
) -> Result<Option<BoundingBox>, MetricsError> {
    check_mask(mask, width, height)?;
    let mut found: Option<BoundingBox> = None;
    for (y, row) in mask.chunks_exact(width.max(1)).enumerate() {
        let Some(first) = row.iter().position(|&m| m) else {
            continue;
        };
        let last = row.iter().rposition(|&m| m).unwrap_or(first);
        found = Some(match found {
            None => BoundingBox {
                x0: first,
                y0: y,
                x1: last + 1,
                y1: y + 1,
            },
            Some(b) => BoundingBox {
                x0: b.x0.min(first),
                y0: b.y0,
                x1: b.x1.max(last + 1),
                y1: y + 1,
            },
        });
    }
    Ok(found)
}

/// RMSE over every pixel and channel inside `bbox`.
pub fn rmse_in_box(
    pred: &[f32],
    gt: &[f32],
    width: usize,
    height: usize,
    bbox: BoundingBox,
) -> Result<f64, MetricsError> {
    check_image("prediction", pred, width, height)?;
    check_image("ground truth", gt, width, height)?;
    bbox.check(width, height)?;
    let mut sum = 0.0f64;
    for y in bbox.y0..bbox.y1 {
        let range = (y * width + bbox.x0) * 3..(y * width + bbox.x1) * 3;
        for (p, g) in pred[range.clone()].iter().zip(&gt[range]) {
            let d = f64::from(*p) - f64::from(*g);
            sum += d * d;
        }
    }
    Ok((sum / (bbox.width() * bbox.height() * 3) as f64).sqrt())
}

/// RMSE over every channel of the pixels the mask selects (a stricter region than its bounding box).
pub fn rmse_in_mask(
    pred: &[f32],
    gt: &[f32],
    width: usize,
    height: usize,
    mask: &[bool],
) -> Result<f64, MetricsError> {
    check_image("prediction", pred, width, height)?;
    check_image("ground truth", gt, width, height)?;
    check_mask(mask, width, height)?;
    let mut sum = 0.0f64;
    let mut count = 0usize;
    for ((p, g), _) in pred
        .chunks_exact(3)
        .zip(gt.chunks_exact(3))
        .zip(mask)
        .filter(|(_, &m)| m)
    {
        for c in 0..3 {
            let d = f64::from(p[c]) - f64::from(g[c]);
            sum += d * d;
        }
        count += 3;
    }
    if count == 0 {
        return Err(MetricsError::EmptyMask);
    }
    Ok((sum / count as f64).sqrt())
}

/// The 11 taps of scipy's Gaussian kernel for σ = 1.5, radius 5: `exp(−x²/2σ²)` normalised to sum 1.
pub fn ssim_kernel() -> [f64; SSIM_WINDOW] {
    let mut k = [0.0; SSIM_WINDOW];
    for (i, w) in k.iter_mut().enumerate() {
        let x = i as f64 - SSIM_RADIUS as f64;
        *w = (-0.5 * x * x / (SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|w| *w /= sum);
    k
}

/// Output rows of the SSIM map one parallel task computes (it filters `BAND_ROWS + 10` input rows).
const BAND_ROWS: usize = 48;

/// Mean SSIM inside `bbox` (see the module doc for the exact definition); the box must be at least 11×11.
///
/// Runs in bands of rows in parallel, each holding only its own horizontally filtered rows, so a 6000×4000
/// image needs a few tens of MB and no full-size intermediate maps (about 3 s on two cores, dev profile).
pub fn ssim_in_box(
    pred: &[f32],
    gt: &[f32],
    width: usize,
    height: usize,
    bbox: BoundingBox,
) -> Result<f64, MetricsError> {
    check_image("prediction", pred, width, height)?;
    check_image("ground truth", gt, width, height)?;
    bbox.check(width, height)?;
    if bbox.width() < SSIM_WINDOW || bbox.height() < SSIM_WINDOW {
        return Err(MetricsError::TooSmall {
            box_width: bbox.width(),
            box_height: bbox.height(),
        });
    }
    let kernel = ssim_kernel();
    let out_w = bbox.width() - 2 * SSIM_RADIUS;
    let out_h = bbox.height() - 2 * SSIM_RADIUS;
    let bands = out_h.div_ceil(BAND_ROWS);
    let sums = (0..bands)
        .into_par_iter()
        .map(|band| {
            let r0 = band * BAND_ROWS;
            let r1 = (r0 + BAND_ROWS).min(out_h);
            ssim_band_sums(pred, gt, width, bbox, r0, r1, &kernel)
        })
        .reduce(|| [0.0; 3], |a, b| [a[0] + b[0], a[1] + b[1], a[2] + b[2]]);
    let n = (out_w * out_h) as f64;
    Ok((sums[0] / n + sums[1] / n + sums[2] / n) / 3.0)
}

/// Output columns of the SSIM map one tile of a band covers: the tile's horizontally filtered moments
/// (5 × (`BAND_ROWS` + 10) rows × 64 columns of f64, 230 KB) stay in a core's L2 cache while the vertical
/// pass reads each of their rows 11 times. A band as wide as the box (a 4000-pixel face box: 9 MB) does
/// not, and the vertical pass then waits on the shared cache.
const STRIP_COLS: usize = 64;

/// `Σ_k kernel[k] · line(k)` for the symmetric 11-tap kernel, pairing the taps that share a weight
/// (`kernel[k] = kernel[10 − k]`): six products instead of eleven, into `out` (`line(k)` the source shifted
/// by `k`, as long as `out`).
#[inline(always)]
fn symmetric_taps_into<'a>(
    out: &mut [f64],
    kernel: &[f64; SSIM_WINDOW],
    line: impl Fn(usize) -> &'a [f64],
) {
    let centre = line(SSIM_RADIUS);
    for (o, &c) in out.iter_mut().zip(centre) {
        *o = kernel[SSIM_RADIUS] * c;
    }
    for (k, &w) in kernel.iter().enumerate().take(SSIM_RADIUS) {
        let (a, b) = (line(k), line(2 * SSIM_RADIUS - k));
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o += w * (x + y);
        }
    }
}

/// Sum of the SSIM map per channel over output rows `r0..r1` (relative to the cropped map), in tiles of
/// [`STRIP_COLS`] columns; the Gaussian's symmetric taps are paired (see [`symmetric_taps_into`]).
fn ssim_band_sums(
    pred: &[f32],
    gt: &[f32],
    width: usize,
    bbox: BoundingBox,
    r0: usize,
    r1: usize,
    kernel: &[f64; SSIM_WINDOW],
) -> [f64; 3] {
    let c1 = (SSIM_K1 * 1.0f64).powi(2);
    let c2 = (SSIM_K2 * 1.0f64).powi(2);
    let out_w = bbox.width() - 2 * SSIM_RADIUS;
    let in_rows = r1 - r0 + 2 * SSIM_RADIUS;
    // Horizontally filtered moments of the tile's input rows: x, y, xx, yy, xy, `STRIP_COLS` a row.
    let mut h: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; in_rows * STRIP_COLS]);
    // One input row of the tile and its products: x, y, xx, yy, xy.
    let mut lines: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; STRIP_COLS + 2 * SSIM_RADIUS]);
    let mut acc: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; STRIP_COLS]);
    let mut sums = [0.0f64; 3];
    for (c, sum) in sums.iter_mut().enumerate() {
        for s0 in (0..out_w).step_by(STRIP_COLS) {
            let sw = STRIP_COLS.min(out_w - s0);
            let span = sw + 2 * SSIM_RADIUS;
            for r in 0..in_rows {
                let y = bbox.y0 + r0 + r;
                let base = y * width + bbox.x0 + s0;
                let [lx, ly, lxx, lyy, lxy] = &mut lines;
                for i in 0..span {
                    let (a, b) = (
                        f64::from(pred[(base + i) * 3 + c]),
                        f64::from(gt[(base + i) * 3 + c]),
                    );
                    lx[i] = a;
                    ly[i] = b;
                    lxx[i] = a * a;
                    lyy[i] = b * b;
                    lxy[i] = a * b;
                }
                let row = r * STRIP_COLS..r * STRIP_COLS + sw;
                for (hm, line) in h.iter_mut().zip(&lines) {
                    symmetric_taps_into(&mut hm[row.clone()], kernel, |k| &line[k..k + sw]);
                }
            }
            for r in 0..(r1 - r0) {
                for (a, hm) in acc.iter_mut().zip(&h) {
                    symmetric_taps_into(&mut a[..sw], kernel, |k| {
                        &hm[(r + k) * STRIP_COLS..(r + k) * STRIP_COLS + sw]
                    });
                }
                let [ux, uy, uxx, uyy, uxy] = &acc;
                for i in 0..sw {
                    let (mx, my) = (ux[i], uy[i]);
                    let vx = uxx[i] - mx * mx;
                    let vy = uyy[i] - my * my;
                    let vxy = uxy[i] - mx * my;
                    let num = (2.0 * mx * my + c1) * (2.0 * vxy + c2);
                    let den = (mx * mx + my * my + c1) * (vx + vy + c2);
                    *sum += num / den;
                }
            }
        }
    }
    sums
}

/// RMSE and SSIM of one view inside the bounding box of `mask` (the whole image without a mask), as
/// `hlr eval` reports them.
pub fn view_metrics(
    pred: &[f32],
    gt: &[f32],
    width: usize,
    height: usize,
    mask: Option<&[bool]>,
) -> Result<ViewMetrics, MetricsError> {
    let bbox = match mask {
        Some(m) => bbox_from_mask(m, width, height)?.ok_or(MetricsError::EmptyMask)?,
        None => BoundingBox::full(width, height),
    };
    Ok(ViewMetrics {
        rmse: rmse_in_box(pred, gt, width, height, bbox)?,
        ssim: ssim_in_box(pred, gt, width, height, bbox)?,
        bbox,
    })
}

/// How much highlight a prediction keeps where the ground truth's highlights are strongest: the mean over
/// the [`SPECULAR_LEAK_FRACTION`] (5 %) of in-mask pixels with the largest ground-truth specular (mean of
/// its channels), at least one pixel, and over channels, of `max(0, pred − gt_diffuse)`.
///
/// RMSE over a whole face hides a highlight left in place, since highlights cover few pixels; this score
/// looks only there, and counts only excess (a prediction darker than the truth is not a leak).
pub fn specular_leak(
    pred: &[f32],
    gt_diffuse: &[f32],
    gt_specular: &[f32],
    width: usize,
    height: usize,
    mask: Option<&[bool]>,
) -> Result<f64, MetricsError> {
    check_image("prediction", pred, width, height)?;
    check_image("ground-truth diffuse", gt_diffuse, width, height)?;
    check_image("ground-truth specular", gt_specular, width, height)?;
    if let Some(m) = mask {
        check_mask(m, width, height)?;
    }
    let strength = |p: usize| {
        let s = &gt_specular[p * 3..p * 3 + 3];
        (s[0] + s[1] + s[2]) / 3.0
    };
    let inside = |p: &usize| mask.is_none_or(|m| m[*p]);
    let mut values: Vec<f32> = (0..width * height)
        .into_par_iter()
        .filter(inside)
        .map(strength)
        .collect();
    if values.is_empty() {
        return Err(MetricsError::EmptyMask);
    }
    let take =
        ((values.len() as f64 * SPECULAR_LEAK_FRACTION).ceil() as usize).clamp(1, values.len());
    // The `take`-th strongest value: every pixel above it is taken, and of those equal to it the first in
    // pixel order, as many as make `take`. Values are finite (checked), so total_cmp is the plain order.
    let (_, &mut threshold, _) = values.select_nth_unstable_by(take - 1, |a, b| b.total_cmp(a));
    drop(values);
    let excess = |p: usize| -> f64 {
        (0..3)
            .map(|c| (f64::from(pred[p * 3 + c]) - f64::from(gt_diffuse[p * 3 + c])).max(0.0))
            .sum()
    };
    let (above, above_sum) = (0..width * height)
        .into_par_iter()
        .filter(inside)
        .filter(|&p| strength(p) > threshold)
        .map(|p| (1usize, excess(p)))
        .reduce(|| (0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    let ties_sum: f64 = (0..width * height)
        .filter(inside)
        .filter(|&p| strength(p) == threshold)
        .take(take - above)
        .map(excess)
        .sum();
    Ok((above_sum + ties_sum) / (take * 3) as f64)
}

/// Mean, median, SD and RSD of per-view scores; `None` for no values.
///
/// The SD is the population one (divides by n, numpy's `np.std` default). The paper's Table 2 cannot tell
/// the two apart: its RSDs equal its SDs over Table 1's means (e.g. RMSE of \[29\]: 0.0668 / 4.4932 × 100 =
/// 1.487 ≈ 1.4864), whichever divisor was used. Note that its SSIM SD column is scaled ×100 as well
/// (0.016285 printed as 1.6285, RSD 1.7534 = 0.016285 / 0.9287 × 100); callers scale for display.
pub fn summary_from_values(values: &[f64]) -> Option<Summary> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let sd = var.sqrt();
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    let median = if sorted.len() % 2 == 1 {
        sorted[mid]
    } else {
        0.5 * (sorted[mid - 1] + sorted[mid])
    };
    let rsd = if mean != 0.0 {
        sd / mean * 100.0
    } else {
        f64::NAN
    };
    Some(Summary {
        count: values.len(),
        mean,
        median,
        sd,
        rsd,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A reproducible test image: integer hash → multiples of 1/1000, rounded to f32 from f64 exactly as
    /// numpy's `(k / 1000.0).astype(np.float32)` does, so the scikit-image reference values apply.
    fn hashed_image(width: usize, height: usize, salt: usize) -> Vec<f32> {
        let mut v = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    let k = (x * 7919 + y * 104729 + c * 1299709 + salt * 15485863) % 1000;
                    v.push((k as f64 / 1000.0) as f32);
                }
            }
        }
        v
    }

    /// The second reference image: a blend of the first with another hash, so the two correlate.
    fn blended_image(a: &[f32], width: usize, height: usize) -> Vec<f32> {
        let mut v = Vec::with_capacity(a.len());
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    let k = (x * 31 + y * 17 + c * 7) % 13;
                    let i = (y * width + x) * 3 + c;
                    v.push((0.7 * f64::from(a[i]) + 0.02 * k as f64) as f32);
                }
            }
        }
        v
    }

    /// Direct (non-separable) SSIM, the textbook double loop, to check the banded separable one.
    fn ssim_naive(a: &[f32], b: &[f32], width: usize, bbox: BoundingBox) -> f64 {
        let k = ssim_kernel();
        let (c1, c2) = (1e-4, 9e-4);
        let mut total = 0.0;
        for c in 0..3 {
            let mut sum = 0.0;
            let mut n = 0.0;
            for y in bbox.y0 + 5..bbox.y1 - 5 {
                for x in bbox.x0 + 5..bbox.x1 - 5 {
                    let (mut mx, mut my, mut mxx, mut myy, mut mxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                    for dy in 0..11 {
                        for dx in 0..11 {
                            let w = k[dy] * k[dx];
                            let i = ((y + dy - 5) * width + (x + dx - 5)) * 3 + c;
                            let (p, q) = (f64::from(a[i]), f64::from(b[i]));
                            mx += w * p;
                            my += w * q;
                            mxx += w * p * p;
                            myy += w * q * q;
                            mxy += w * p * q;
                        }
                    }
                    let (vx, vy, vxy) = (mxx - mx * mx, myy - my * my, mxy - mx * my);
                    sum += (2.0 * mx * my + c1) * (2.0 * vxy + c2)
                        / ((mx * mx + my * my + c1) * (vx + vy + c2));
                    n += 1.0;
                }
            }
            total += sum / n;
        }
        total / 3.0
    }

    #[test]
    fn kernel_matches_scipy_taps() {
        // scipy.ndimage._filters._gaussian_kernel1d(1.5, 0, 5), printed by numpy.
        let k = ssim_kernel();
        assert!((k[5] - 0.266_011_724_862).abs() < 1e-11, "{}", k[5]);
        assert!((k[0] - 0.001_028_380_084).abs() < 1e-11, "{}", k[0]);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn identical_images_score_perfectly() {
        let a = hashed_image(40, 30, 1);
        let full = BoundingBox::full(40, 30);
        assert!((ssim_in_box(&a, &a, 40, 30, full).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(rmse_in_box(&a, &a, 40, 30, full).unwrap(), 0.0);
    }

    #[test]
    fn constant_images_hand_checked() {
        // Both images flat: variances and covariance vanish, so the contrast-structure factor is
        // C2 / C2 = 1 and SSIM is the luminance term (2·0.5·0.25 + 1e-4) / (0.25 + 0.0625 + 1e-4).
        let a = vec![0.5f32; 11 * 11 * 3];
        let b = vec![0.25f32; 11 * 11 * 3];
        let s = ssim_in_box(&a, &b, 11, 11, BoundingBox::full(11, 11)).unwrap();
        assert!((s - 0.2501 / 0.3126).abs() < 1e-12, "{s}");
        let r = rmse_in_box(&a, &b, 11, 11, BoundingBox::full(11, 11)).unwrap();
        assert!((r - 0.25).abs() < 1e-12);
    }

    #[test]
    fn matches_scikit_image() {
        // Reference values from scikit-image 0.26.0 on float64 copies of these exact f32 images:
        // structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
        // data_range=1, channel_axis=-1), for the whole image and for a[5:29, 3:40] (rows, cols).
        let (w, h) = (47, 33);
        let a = hashed_image(w, h, 3);
        let b = blended_image(&a, w, h);
        let s = ssim_in_box(&a, &b, w, h, BoundingBox::full(w, h)).unwrap();
        assert!((s - SKIMAGE_FULL).abs() < 1e-10, "{s}");
        let bbox = BoundingBox {
            x0: 3,
            y0: 5,
            x1: 40,
            y1: 29,
        };
        let s = ssim_in_box(&a, &b, w, h, bbox).unwrap();
        assert!((s - SKIMAGE_BOX).abs() < 1e-10, "{s}");
    }
    const SKIMAGE_FULL: f64 = 0.897_750_850_441_049_1;
    const SKIMAGE_BOX: f64 = 0.895_613_160_133_145_3;

    #[test]
    fn banded_and_tiled_match_naive() {
        // A box taller than one band (band seams), and one wider than two tiles and not a multiple of one
        // (tile seams and a narrow last tile: 150 − 10 = 140 output columns, 64 + 64 + 12).
        let cases = [
            ((23, 130), (5, 6), (2, 1, 21, 127)),
            ((157, 70), (9, 10), (4, 3, 154, 66)),
        ];
        for ((w, h), (salt_a, salt_b), (x0, y0, x1, y1)) in cases {
            let a = hashed_image(w, h, salt_a);
            let b = blended_image(&hashed_image(w, h, salt_b), w, h);
            let bbox = BoundingBox { x0, y0, x1, y1 };
            let fast = ssim_in_box(&a, &b, w, h, bbox).unwrap();
            let slow = ssim_naive(&a, &b, w, bbox);
            assert!((fast - slow).abs() < 1e-12, "{w}x{h}: {fast} vs {slow}");
        }
    }

    #[test]
    fn symmetric_and_decreasing_with_noise() {
        let (w, h) = (32, 32);
        let a = hashed_image(w, h, 7);
        let full = BoundingBox::full(w, h);
        let noise = hashed_image(w, h, 8);
        let mut last = 1.0;
        for amp in [0.02f32, 0.05, 0.1, 0.2] {
            let b: Vec<f32> = a
                .iter()
                .zip(&noise)
                .map(|(x, n)| x + amp * (n - 0.5))
                .collect();
            let ab = ssim_in_box(&a, &b, w, h, full).unwrap();
            let ba = ssim_in_box(&b, &a, w, h, full).unwrap();
            assert!((ab - ba).abs() < 1e-12);
            assert!(ab < last, "{ab} !< {last}");
            last = ab;
            let r1 = rmse_in_box(&a, &b, w, h, full).unwrap();
            let r2 = rmse_in_box(&b, &a, w, h, full).unwrap();
            assert_eq!(r1, r2);
        }
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let a = vec![0.0f32; 12 * 12 * 3];
        let full = BoundingBox::full(12, 12);
        assert!(matches!(
            ssim_in_box(&a, &a[1..], 12, 12, full),
            Err(MetricsError::SizeMismatch { .. })
        ));
        assert!(matches!(
            ssim_in_box(&a[..300], &a[..300], 10, 10, BoundingBox::full(10, 10)),
            Err(MetricsError::TooSmall { .. })
        ));
        let outside = BoundingBox {
            x0: 0,
            y0: 0,
            x1: 13,
            y1: 12,
        };
        assert!(matches!(
            rmse_in_box(&a, &a, 12, 12, outside),
            Err(MetricsError::BadBox { .. })
        ));
        let mut n = a.clone();
        n[7] = f32::NAN;
        assert!(matches!(
            rmse_in_box(&a, &n, 12, 12, full),
            Err(MetricsError::NonFinite { index: 7, .. })
        ));
        assert!(matches!(
            view_metrics(&a, &a, 12, 12, Some(&[false; 144])),
            Err(MetricsError::EmptyMask)
        ));
        // Absurd sizes do not overflow.
        assert!(rmse_in_box(&a, &a, usize::MAX, 3, full).is_err());
    }

    #[test]
    fn bbox_of_mask() {
        let (w, h) = (6, 5);
        let mut m = vec![false; w * h];
        assert_eq!(bbox_from_mask(&m, w, h).unwrap(), None);
        m[w + 2] = true;
        m[3 * w + 4] = true;
        m[2 * w + 1] = true;
        assert_eq!(
            bbox_from_mask(&m, w, h).unwrap(),
            Some(BoundingBox {
                x0: 1,
                y0: 1,
                x1: 5,
                y1: 4
            })
        );
    }

    #[test]
    fn mask_rmse_counts_only_masked_pixels() {
        let a = vec![0.0f32; 4 * 3];
        let mut b = vec![0.0f32; 4 * 3];
        b[..3].copy_from_slice(&[0.3, 0.3, 0.3]);
        b[3..6].copy_from_slice(&[1.0, 1.0, 1.0]);
        let mask = [true, false, true, true];
        let r = rmse_in_mask(&a, &b, 2, 2, &mask).unwrap();
        assert!((r - (0.09f64 * 3.0 / 9.0).sqrt()).abs() < 1e-7);
    }

    #[test]
    fn leak_looks_at_strongest_highlights_only() {
        // 100 pixels; pixel 42 has the strongest GT highlight, pixels 10..=14 the next.
        let (w, h) = (10, 10);
        let diffuse = vec![0.2f32; w * h * 3];
        let mut spec = vec![0.0f32; w * h * 3];
        for p in 10..15 {
            spec[p * 3..p * 3 + 3].fill(0.3);
        }
        spec[42 * 3..42 * 3 + 3].fill(0.9);
        // Perfect removal: no leak.
        assert_eq!(
            specular_leak(&diffuse, &diffuse, &spec, w, h, None).unwrap(),
            0.0
        );
        // The input itself (diffuse + specular): top 5 = pixel 42 and four of 10..=14.
        let input: Vec<f32> = diffuse.iter().zip(&spec).map(|(d, s)| d + s).collect();
        let leak = specular_leak(&input, &diffuse, &spec, w, h, None).unwrap();
        assert!((leak - (0.9 + 4.0 * 0.3) / 5.0).abs() < 1e-6, "{leak}");
        // Of the pixels tied at the threshold, the first in pixel order count: pixel 14's extra does not.
        let mut late = input.clone();
        late[14 * 3..14 * 3 + 3].fill(5.0);
        let leak = specular_leak(&late, &diffuse, &spec, w, h, None).unwrap();
        assert!((leak - (0.9 + 4.0 * 0.3) / 5.0).abs() < 1e-6, "{leak}");
        let mut early = input.clone();
        early[10 * 3..10 * 3 + 3].fill(5.0);
        let leak = specular_leak(&early, &diffuse, &spec, w, h, None).unwrap();
        assert!(
            (leak - (0.9 + 3.0 * 0.3 + 4.8) / 5.0).abs() < 1e-6,
            "{leak}"
        );
        // Darker than the truth is not a leak.
        let dark = vec![0.0f32; w * h * 3];
        assert_eq!(
            specular_leak(&dark, &diffuse, &spec, w, h, None).unwrap(),
            0.0
        );
        // A mask leaving out pixel 42.
        let mut mask = vec![true; w * h];
        mask[42] = false;
        let leak = specular_leak(&input, &diffuse, &spec, w, h, Some(&mask)).unwrap();
        assert!((leak - 0.3).abs() < 1e-6, "{leak}");
    }

    #[test]
    fn summary_population_sd() {
        let s = summary_from_values(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(s.count, 8);
        assert!((s.mean - 5.0).abs() < 1e-12);
        assert!((s.median - 4.5).abs() < 1e-12);
        assert!((s.sd - 2.0).abs() < 1e-12);
        assert!((s.rsd - 40.0).abs() < 1e-12);
        assert_eq!(summary_from_values(&[3.0, 1.0, 2.0]).unwrap().median, 2.0);
        assert!(summary_from_values(&[]).is_none());
        assert!(summary_from_values(&[0.0, 0.0]).unwrap().rsd.is_nan());
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod speed {
    use super::*;

    #[test]
    #[ignore = "timing only: cargo test -p hlr-solver ssim_speed -- --ignored --nocapture"]
    fn ssim_speed_6000x4000() {
        let (w, h) = (6000, 4000);
        let a: Vec<f32> = (0..w * h * 3)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .collect();
        let b: Vec<f32> = a.iter().map(|v| 0.9 * v + 0.05).collect();
        let t = std::time::Instant::now();
        let s = ssim_in_box(&a, &b, w, h, BoundingBox::full(w, h)).unwrap();
        println!("ssim {s} in {:?}", t.elapsed());
    }
}
