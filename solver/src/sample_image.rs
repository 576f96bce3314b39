//! A view's samples as an image: the samples' bounding box, values scattered into it and gathered back, and
//! the filters run over it (a Gaussian blur normalised by the samples' coverage, a square running maximum).
//!
//! The cues of the specular are per sample, but what they ask of their neighbours ("how much of the
//! neighbourhood is a highlight", "the brightest diffuse within a few pixels") is a question about the image
//! the samples tile. Samples are kept in pixel order ([`crate::samples`]), so a row's samples are found by
//! binary search and a row is walked without a division per pixel. This module never decides what a value
//! means; the robust rounds ([`crate::robust`]) and the evidence test ([`crate::specular::evidence`]) do.

use rayon::prelude::*;

use crate::samples::ViewSamples;

/// The taps of a Gaussian of standard deviation `sigma`, unnormalised, radius `⌈3σ⌉` (index `radius` is the
/// centre).
fn gaussian_taps(sigma: f64) -> (usize, Vec<f32>) {
    let radius = (3.0 * sigma).ceil() as usize;
    let taps = (0..=2 * radius)
        .map(|i| (-0.5 * ((i as f64 - radius as f64) / sigma).powi(2)).exp() as f32)
        .collect();
    (radius, taps)
}

/// One row of the horizontal pass: `out[x] = Σ_k taps[k] src[x + k − radius]` over the taps inside the row
/// (added in tap order, so the sum is the same as tap by tap with the outside ones skipped).
///
/// The pixels whose taps all lie inside the row are summed tap by tap across the row (each output still
/// adds its taps in tap order, from 0, so the values are bit for bit those of the per-pixel sum, but the
/// loop over pixels vectorises instead of waiting on one chain of additions per pixel); the `radius`
/// pixels at each end take the per-pixel sum over their inside taps.
fn blur_row(src: &[f32], out: &mut [f32], taps: &[f32], radius: usize) {
    let n = src.len();
    let (i0, i1) = if n > 2 * radius {
        (radius, n - radius)
    } else {
        (n, n)
    };
    let edge = |x: usize| {
        let lo = x.saturating_sub(radius);
        let hi = (x + radius).min(n - 1);
        taps[lo + radius - x..]
            .iter()
            .zip(&src[lo..=hi])
            .fold(0.0, |acc, (t, s)| acc + t * s)
    };
    for x in (0..i0.min(n)).chain(i1.max(i0)..n) {
        out[x] = edge(x);
    }
    if i1 > i0 {
        for (b, block) in out[i0..i1].chunks_mut(BLUR_BLOCK).enumerate() {
            let x = i0 + b * BLUR_BLOCK;
            // Every tap on a zero (or −0) gives +0 and so does their sum, from +0: the same bits as
            // summing them. Sparse images (the support of a highlight mask) are mostly such blocks; a
            // dense one leaves at its first value.
            if src[x - radius..x + block.len() + radius]
                .iter()
                .all(|&v| v == 0.0)
            {
                block.fill(0.0);
                continue;
            }
            let rows = taps
                .iter()
                .enumerate()
                .map(|(k, &t)| (t, &src[x + k - radius..]));
            sum_rows_into(block, rows);
        }
    }
}

/// Outputs summed at once by the blur's passes: their running sums stay in registers (eight SSE registers
/// of four) while the taps go by, instead of being loaded and stored again for every tap.
const BLUR_BLOCK: usize = 32;

/// `out[l] = Σ t · row[l]` over `rows` in order, from 0 (so each output adds its terms in the order they come:
/// bit for bit the sum taken tap by tap over the whole row). `out` is at most [`BLUR_BLOCK`] long; each row
/// at least as long as `out`.
#[inline(always)]
fn sum_rows_into<'a>(out: &mut [f32], rows: impl Iterator<Item = (f32, &'a [f32])>) {
    if out.len() == BLUR_BLOCK {
        let mut acc = [0.0f32; BLUR_BLOCK];
        for (t, row) in rows {
            for (a, s) in acc.iter_mut().zip(&row[..BLUR_BLOCK]) {
                *a += t * s;
            }
        }
        out.copy_from_slice(&acc);
    } else {
        out.fill(0.0);
        for (t, row) in rows {
            for (o, s) in out.iter_mut().zip(row) {
                *o += t * s;
            }
        }
    }
}

/// [`blur_row`] as one chain of additions per pixel: the reference the tests hold it to.
#[cfg(test)]
fn blur_row_per_pixel(src: &[f32], out: &mut [f32], taps: &[f32], radius: usize) {
    let last = src.len() - 1;
    for (x, o) in out.iter_mut().enumerate() {
        let lo = x.saturating_sub(radius);
        let hi = (x + radius).min(last);
        *o = taps[lo + radius - x..]
            .iter()
            .zip(&src[lo..=hi])
            .fold(0.0, |acc, (t, s)| acc + t * s);
    }
}

/// The vertical pass: each output row is the taps' weighted sum of the source rows around it, row by row
/// (contiguous, so it vectorises; same tap order as [`blur_row`]).
fn blur_columns(src: &[f32], dst: &mut [f32], width: usize, taps: &[f32], radius: usize) {
    blur_columns_skipping(src, dst, width, taps, radius, None)
}

/// [`blur_columns`], given optionally which [`BLUR_BLOCK`]-wide blocks of each source row hold a value other
/// than zero (`nonzero[y · blocks + b]`, [`nonzero_blocks`]): an output block whose source rows are all zero
/// there is +0, as the sum gives it, without the sum.
fn blur_columns_skipping(
    src: &[f32],
    dst: &mut [f32],
    width: usize,
    taps: &[f32],
    radius: usize,
    nonzero: Option<&[bool]>,
) {
    let height = src.len() / width;
    let blocks = width.div_ceil(BLUR_BLOCK);
    dst.par_chunks_mut(width).enumerate().for_each(|(y, out)| {
        let near = y.saturating_sub(radius)..=(y + radius).min(height - 1);
        for (b, block) in out.chunks_mut(BLUR_BLOCK).enumerate() {
            let x = b * BLUR_BLOCK;
            if let Some(nz) = nonzero {
                if !near.clone().any(|yy| nz[yy * blocks + b]) {
                    block.fill(0.0);
                    continue;
                }
            }
            let rows = near.clone().map(|yy| {
                (
                    taps[yy + radius - y],
                    &src[yy * width + x..(yy + 1) * width],
                )
            });
            sum_rows_into(block, rows);
        }
    });
}

/// [`blur_columns`] row by row over whole rows: the reference the tests hold it to.
#[cfg(test)]
fn blur_columns_by_rows(src: &[f32], dst: &mut [f32], width: usize, taps: &[f32], radius: usize) {
    let height = src.len() / width;
    for (y, out) in dst.chunks_mut(width).enumerate() {
        out.fill(0.0);
        for yy in y.saturating_sub(radius)..=(y + radius).min(height - 1) {
            let t = taps[yy + radius - y];
            for (o, s) in out.iter_mut().zip(&src[yy * width..(yy + 1) * width]) {
                *o += t * s;
            }
        }
    }
}

/// A Gaussian blur of `buf` in place (separable, radius 3σ; taps outside the image are left out). In f32:
/// the values are radiances of 8- or 16-bit images, and the buffers are image-sized.
fn blur_in_place(width: usize, buf: &mut [f32], taps: &[f32], radius: usize, tmp: &mut Vec<f32>) {
    if width == 0 || buf.is_empty() {
        return;
    }
    tmp.clear();
    tmp.resize(buf.len(), 0.0);
    tmp.par_chunks_mut(width)
        .zip(buf.par_chunks(width))
        .for_each(|(out, row)| blur_row(row, out, taps, radius));
    let nonzero = nonzero_blocks(tmp, width);
    blur_columns_skipping(tmp, buf, width, taps, radius, Some(&nonzero));
}

/// Per row of `image` (`width` wide), per [`BLUR_BLOCK`] of its columns: whether the block holds a value
/// other than ±0 (the rows' blocks in order).
fn nonzero_blocks(image: &[f32], width: usize) -> Vec<bool> {
    let blocks = width.div_ceil(BLUR_BLOCK);
    let mut flags = vec![false; image.len() / width * blocks];
    flags
        .par_chunks_mut(blocks)
        .zip(image.par_chunks(width))
        .for_each(|(f, row)| {
            for (flag, block) in f.iter_mut().zip(row.chunks(BLUR_BLOCK)) {
                *flag = block.iter().any(|&v| v != 0.0);
            }
        });
    flags
}

/// A normalised Gaussian blur's two halves: `value` and `weight` each blurred by [`blur_in_place`] (the
/// normalisation, `value / weight`, is the caller's).
#[cfg(test)]
fn masked_blur(
    width: usize,
    value: &mut [f32],
    weight: &mut [f32],
    sigma: f64,
    tmp: &mut Vec<f32>,
) {
    if sigma <= 0.0 {
        return;
    }
    let (radius, taps) = gaussian_taps(sigma);
    for buf in [value, weight] {
        blur_in_place(width, buf, &taps, radius, tmp);
    }
}

/// The blurred coverage of a view's samples at one σ (the normaliser of [`blur_over_samples_into`]), kept
/// from round to round: it depends only on which pixels have a sample, so the alternation's rounds need not
/// blur it again. Nearly every sample has its whole neighbourhood covered and so the same value, `full`;
/// only the others (near the silhouette, holes and the box's edges) are listed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SampleCoverage {
    sigma: f64,
    /// The samples' bounding box (the blur's extent).
    crop: SampleBox,
    /// The blurred coverage of a sample whose every tap is inside the box and covered.
    full: f32,
    /// `(sample, index in the box, blurred coverage)` of every sample whose value is not `full`, in
    /// sample order.
    edge: Vec<(u32, u32, f32)>,
}

impl SampleCoverage {
    /// `full` as [`blur_in_place`] computes it: the same taps added in the same order, so a covered
    /// neighbourhood gives these bits exactly.
    fn full_value(taps: &[f32], radius: usize) -> f32 {
        let n = 2 * radius + 1;
        let ones = vec![1.0f32; n];
        let mut row = vec![0.0f32; n];
        blur_row(&ones, &mut row, taps, radius);
        let column = vec![row[radius]; n];
        let mut out = vec![0.0f32; n];
        blur_columns(&column, &mut out, 1, taps, radius);
        out[radius]
    }
}

/// A Gaussian blur (standard deviation `sigma` pixels) of one value per sample of `view` over the view's
/// image, normalised by the blurred coverage so that pixels without a sample neither add nor dilute
/// (`sigma ≤ 0`: the values unchanged). From `σ = 6` px on, on a coarser grid
/// ([`blurred_over_samples_coarse`]); below, exact (the robust rounds' blur is always exact:
/// [`blur_over_samples_into`]).
pub(crate) fn blurred_over_samples(view: &ViewSamples, values: Vec<f32>, sigma: f64) -> Vec<f32> {
    if sigma <= 0.0 || view.is_empty() {
        return values;
    }
    if sigma >= COARSE_SIGMA {
        return blurred_over_samples_coarse(view, &values, sigma);
    }
    let mut out = Vec::new();
    let buffers = &mut BlurBuffers::default();
    blur_over_samples_into(view, &values, sigma, buffers, &mut None, &mut out);
    out
}

/// The image-sized buffers of [`blur_over_samples_into`], kept from one view and round to the next (at
/// full resolution, allocating them afresh costs a page fault per 4 KiB each time).
#[derive(Debug, Default)]
pub(crate) struct BlurBuffers {
    value: Vec<f32>,
    weight: Vec<f32>,
    tmp: Vec<f32>,
}

/// [`blurred_over_samples`] of `values` into `out`, with its image-sized buffers in `buffers` and the
/// view's blurred coverage in `coverage` (made on the first call, or when `sigma` changed; a view's rounds
/// then blur only the values: bit for bit the same result as blurring the coverage each time).
pub(crate) fn blur_over_samples_into(
    view: &ViewSamples,
    values: &[f32],
    sigma: f64,
    buffers: &mut BlurBuffers,
    coverage: &mut Option<SampleCoverage>,
    out: &mut Vec<f32>,
) {
    if sigma <= 0.0 || view.is_empty() {
        out.clear();
        out.extend_from_slice(values);
        return;
    }
    // Blur only the samples' bounding box: the pixels outside it carry value and weight 0, so the
    // result inside is the same as over the whole image (and a face is a fraction of the frame).
    let t0 = std::time::Instant::now();
    let (radius, taps) = gaussian_taps(sigma);
    let BlurBuffers { value, weight, tmp } = buffers;
    let cov = match coverage {
        Some(c) if c.sigma == sigma => c,
        _ => coverage.insert(coverage_of(view, &taps, radius, sigma, weight, tmp)),
    };
    let crop = cov.crop;
    crop.fill_from_samples(&view.pixel, value, |s| values[s]);
    let t1 = std::time::Instant::now();
    blur_in_place(crop.width, value, &taps, radius, tmp);
    let t2 = std::time::Instant::now();
    out.clear();
    out.resize(view.len(), 0.0);
    let full = cov.full.max(1e-12);
    out.par_chunks_mut(BLUR_GATHER_CHUNK)
        .zip(view.pixel.par_chunks(BLUR_GATHER_CHUNK))
        .for_each(|(out, pixels)| {
            crop.for_each_index(pixels, |s, i| out[s] = value[i] / full);
        });
    for &(s, i, w) in &cov.edge {
        out[s as usize] = value[i as usize] / w.max(1e-12);
    }
    tracing::trace!(
        scatter_s = (t1 - t0).as_secs_f64(),
        blur_s = (t2 - t1).as_secs_f64(),
        gather_s = t2.elapsed().as_secs_f64(),
        pixels = crop.width * crop.height,
        "blur over samples"
    );
}

/// The blurred coverage of `view`'s samples in `crop` (`weight` and `tmp` are scratch buffers).
fn coverage_of(
    view: &ViewSamples,
    taps: &[f32],
    radius: usize,
    sigma: f64,
    weight: &mut Vec<f32>,
    tmp: &mut Vec<f32>,
) -> SampleCoverage {
    let crop = SampleBox::of(view);
    crop.fill_from_samples(&view.pixel, weight, |_| 1.0);
    blur_in_place(crop.width, weight, taps, radius, tmp);
    let full = SampleCoverage::full_value(taps, radius);
    let weight = &*weight;
    let edge = view
        .pixel
        .par_chunks(BLUR_GATHER_CHUNK)
        .enumerate()
        .map(|(c, pixels)| {
            let mut edge = Vec::new();
            crop.for_each_index(pixels, |k, i| {
                if weight[i].to_bits() != full.to_bits() {
                    edge.push(((c * BLUR_GATHER_CHUNK + k) as u32, i as u32, weight[i]));
                }
            });
            edge
        })
        .flatten_iter()
        .collect();
    SampleCoverage {
        sigma,
        crop,
        full,
        edge,
    }
}

/// Samples per parallel task when the blurred values are read back.
const BLUR_GATHER_CHUNK: usize = 1 << 14;

/// The bounding box of a view's samples, and the samples' indices in it (row-major, `width` wide).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SampleBox {
    /// Image width.
    image_width: u32,
    x0: u32,
    y0: u32,
    width: usize,
    height: usize,
}

impl SampleBox {
    /// The box of `view`'s samples (empty for no samples). Samples are in pixel order, so the rows are
    /// the first and last sample's; the columns take one pass.
    fn of(view: &ViewSamples) -> SampleBox {
        let w = view.width.max(1);
        let (Some(&first), Some(&last)) = (view.pixel.first(), view.pixel.last()) else {
            return SampleBox {
                image_width: w,
                x0: 0,
                y0: 0,
                width: 0,
                height: 0,
            };
        };
        let (mut x0, mut x1) = (u32::MAX, 0);
        walk_rows(&view.pixel, w, |_, x, _| {
            x0 = x0.min(x);
            x1 = x1.max(x);
        });
        let (y0, y1) = (first / w, last / w);
        SampleBox {
            image_width: w,
            x0,
            y0,
            width: (x1 + 1 - x0) as usize,
            height: (y1 + 1 - y0) as usize,
        }
    }

    /// Makes `buf` the box's image of the samples at `pixels` (increasing, inside the box): `value(k)` at the
    /// `k`-th one's pixel, 0 elsewhere. Row by row in parallel (each row finds its samples by two binary
    /// searches), so that zeroing and filling an image-sized buffer are not one thread's work.
    fn fill_from_samples(
        &self,
        pixels: &[u32],
        buf: &mut Vec<f32>,
        value: impl Fn(usize) -> f32 + Sync,
    ) {
        self.fill_from_samples_over(pixels, buf, 0.0, value);
    }

    /// [`SampleBox::fill_from_samples`] with `background` at the pixels without a sample.
    fn fill_from_samples_over(
        &self,
        pixels: &[u32],
        buf: &mut Vec<f32>,
        background: f32,
        value: impl Fn(usize) -> f32 + Sync,
    ) {
        // Every row is written whole below: no need to clear what the buffer held.
        buf.resize(self.width * self.height, background);
        if self.width == 0 {
            return;
        }
        buf.par_chunks_mut(self.width)
            .enumerate()
            .for_each(|(r, row)| {
                row.fill(background);
                let start = (self.y0 as usize + r) * self.image_width as usize + self.x0 as usize;
                let within = samples_within(pixels, start, start + self.width);
                for (s, &p) in pixels
                    .iter()
                    .enumerate()
                    .take(within.end)
                    .skip(within.start)
                {
                    row[p as usize - start] = value(s);
                }
            });
    }

    /// The value of `image` (the box's, row-major) at each of `pixels` (increasing, inside the box), in
    /// parallel over chunks of the samples.
    fn gathered(&self, pixels: &[u32], image: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; pixels.len()];
        out.par_chunks_mut(BLUR_GATHER_CHUNK)
            .zip(pixels.par_chunks(BLUR_GATHER_CHUNK))
            .for_each(|(out, pixels)| self.for_each_index(pixels, |k, i| out[k] = image[i]));
        out
    }

    /// Calls `f(k, i)` for the `k`-th of `pixels` (increasing, inside the box) with its index `i` in the box.
    fn for_each_index(&self, pixels: &[u32], mut f: impl FnMut(usize, usize)) {
        walk_rows(pixels, self.image_width, |k, x, y| {
            f(
                k,
                (y - self.y0) as usize * self.width + (x - self.x0) as usize,
            );
        });
    }
}

/// The samples whose pixel index is in `start..end`, among the increasing `pixels` (two binary searches).
fn samples_within(pixels: &[u32], start: usize, end: usize) -> std::ops::Range<usize> {
    let lo = pixels.partition_point(|&p| (p as usize) < start);
    lo..lo + pixels[lo..].partition_point(|&p| (p as usize) < end)
}

/// Calls `f(k, x, y)` for the `k`-th of the increasing pixel indices `pixels` of an image `width` wide,
/// with one division for the first and the row walked forward after it (a division per pixel is most of
/// the cost of moving samples in and out of an image).
fn walk_rows(pixels: &[u32], width: u32, mut f: impl FnMut(usize, u32, u32)) {
    let Some(&first) = pixels.first() else {
        return;
    };
    let mut y = first / width;
    let mut row_start = y * width;
    for (k, &p) in pixels.iter().enumerate() {
        while p - row_start >= width {
            y += 1;
            row_start += width;
        }
        f(k, p - row_start, y);
    }
}

/// The two buffers the doubling passes of the window maxima alternate between (kept per thread).
#[derive(Debug, Default)]
struct MaxScratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

/// Doubling passes over `a`, a run of units of `unit` values each: before the pass for `p`, each unit holds
/// the maximum over the `p` units from it on; after it, over `2p`. Stops at the largest `p ≤ k`, returned;
/// `a` then holds those maxima (its last `p − 1` units dropped). Each pass is an element-wise maximum of two
/// contiguous runs, which vectorises.
fn doubled(a: &mut Vec<f32>, b: &mut Vec<f32>, unit: usize, k: usize) -> usize {
    let mut p = 1;
    while 2 * p <= k {
        let shift = p * unit;
        let len = a.len().saturating_sub(shift);
        b.clear();
        b.extend(a[..len].iter().zip(&a[shift..]).map(|(x, y)| x.max(*y)));
        std::mem::swap(a, b);
        p *= 2;
    }
    p
}

/// The running maximum of `src` over windows of `2 radius + 1` (clipped at the ends), into `dst`.
///
/// By doubling: the row padded with −∞ by `radius` on each side, a window of `k` values is the
/// maximum of two overlapping runs of the largest power of two `p ≤ k`, so a value costs `⌊log₂ k⌋ + 1`
/// comparisons on contiguous runs (a van Herk running maximum compares three a value, but walked each image
/// column alone: at 6000 × 4000 it had been a fifth of the evidence test's time).
///
/// ```
/// use hlr_solver::sample_image::running_max;
/// let mut out = [0.0; 5];
/// running_max(&[1.0, 5.0, 2.0, 0.0, 3.0], 1, &mut out);
/// assert_eq!(out, [5.0, 5.0, 5.0, 3.0, 3.0]);
/// ```
pub fn running_max(src: &[f32], radius: usize, dst: &mut [f32]) {
    let scratch = &mut MaxScratch::default();
    fill_padded(&mut scratch.a, src, radius, 1);
    window_max_from_padded(scratch, src.len().min(dst.len()), radius, 1, dst);
}

/// `a` made `src` with `radius` units of `unit` values of −∞ before and after it.
fn fill_padded(a: &mut Vec<f32>, src: &[f32], radius: usize, unit: usize) {
    a.clear();
    a.resize(src.len() + 2 * radius * unit, f32::NEG_INFINITY);
    a[radius * unit..radius * unit + src.len()].copy_from_slice(src);
}

/// The window maxima of `units` units of `unit` values into `dst`, from `scratch.a` filled by [`fill_padded`].
fn window_max_from_padded(
    scratch: &mut MaxScratch,
    units: usize,
    radius: usize,
    unit: usize,
    dst: &mut [f32],
) {
    let k = 2 * radius + 1;
    let MaxScratch { a, b } = scratch;
    let p = doubled(a, b, unit, k);
    let n = units * unit;
    let second = (k - p) * unit;
    for ((d, x), y) in dst[..n].iter_mut().zip(&a[..n]).zip(&a[second..second + n]) {
        *d = x.max(*y);
    }
}

/// Rows a band of the columns' pass of [`square_max`] makes at once: its scratch, `(band + 2r)` rows, stays
/// within a few MiB at 6000 px wide.
const MAX_BAND_ROWS: usize = 128;

/// The maximum of a row-major `width`-wide image over `(2r + 1)²` squares clipped at its edges, in place:
/// the rows' running maxima, then the columns', the columns taken as whole rows at a time in bands (so that
/// every pass runs along contiguous memory).
fn square_max(image: &mut Vec<f32>, width: usize, radius: usize) {
    if width == 0 || image.is_empty() {
        return;
    }
    let height = image.len() / width;
    image
        .par_chunks_mut(width)
        .for_each_init(MaxScratch::default, |scratch, row| {
            fill_padded(&mut scratch.a, row, radius, 1);
            window_max_from_padded(scratch, row.len(), radius, 1, row);
        });
    let source = &*image;
    let mut out = vec![0.0f32; source.len()];
    out.par_chunks_mut(MAX_BAND_ROWS * width)
        .enumerate()
        .for_each_init(MaxScratch::default, |scratch, (band, dst)| {
            let y0 = band * MAX_BAND_ROWS;
            let rows = dst.len() / width;
            // The band's rows and `radius` rows either side of it, −∞ outside the image.
            let lo = y0.saturating_sub(radius);
            let hi = (y0 + rows + radius).min(height);
            let a = &mut scratch.a;
            a.clear();
            a.resize((rows + 2 * radius) * width, f32::NEG_INFINITY);
            let at = (lo + radius - y0) * width;
            a[at..at + (hi - lo) * width].copy_from_slice(&source[lo * width..hi * width]);
            window_max_from_padded(scratch, rows, radius, width, dst);
        });
    *image = out;
}

/// The maximum of `values` (one per sample of `view`) over the `(2r + 1)²` pixels around each sample; the
/// pixels without a sample do not count.
pub(crate) fn square_max_over_samples(
    view: &ViewSamples,
    values: &[f32],
    radius: usize,
) -> Vec<f32> {
    let crop = SampleBox::of(view);
    let mut map = Vec::new();
    crop.fill_from_samples_over(&view.pixel, &mut map, f32::NEG_INFINITY, |s| values[s]);
    square_max(&mut map, crop.width, radius);
    crop.gathered(&view.pixel, &map)
}

/// [`square_max_over_samples`] where the `(2r + 1)²` pixels around a sample all hold a sample (it sees its
/// whole neighbourhood), `f32::INFINITY` where they do not (near the silhouette, a hole or the samples'
/// bounding box): one map, whose pixels without a sample hold the infinity that marks them.
pub(crate) fn square_max_where_whole(
    view: &ViewSamples,
    values: &[f32],
    radius: usize,
) -> Vec<f32> {
    let crop = SampleBox::of(view);
    let mut map = Vec::new();
    crop.fill_from_samples_over(&view.pixel, &mut map, f32::INFINITY, |s| values[s]);
    square_max(&mut map, crop.width, radius);
    let mut out = crop.gathered(&view.pixel, &map);
    let w = crop.image_width.max(1);
    let r = radius as u32;
    let (x1, y1) = (crop.x0 + crop.width as u32, crop.y0 + crop.height as u32);
    out.par_iter_mut()
        .zip(view.pixel.par_iter())
        .with_min_len(4096)
        .for_each(|(m, &p)| {
            let (x, y) = (p % w, p / w);
            if !(x >= crop.x0 + r && y >= crop.y0 + r && x + r < x1 && y + r < y1) {
                *m = f32::INFINITY;
            }
        });
    out
}

/// From this standard deviation (pixels) on, [`blurred_over_samples`] blurs a coarser grid.
const COARSE_SIGMA: f64 = 6.0;

/// A Gaussian blur (standard deviation `sigma` pixels) of one value per sample of `view`, normalised by the
/// samples' blurred coverage as [`blur_over_samples_into`], on a grid of nodes `f = ⌊σ / 3⌋` pixels apart:
/// each sample's value and coverage splatted bilinearly onto the four nodes around it (which keeps their
/// centroid where the samples are, at a silhouette too), the grid blurred at `σ_g = √(σ² − f²/3) / f` nodes,
/// and read back bilinearly (the splat and the read each add `f²/6` to the variance, so the whole is the
/// Gaussian of `σ`). For wide blurs only: at σ = 18 px (the evidence's spread at 6000 × 4000) the exact
/// blur's 109 taps a pixel and a pass had been a third of the evidence test's time; the grid has `1/f²` of
/// the pixels and 19 taps. Within a few thousandths of the exact blur of values in `[0, 1]` (tested below).
fn blurred_over_samples_coarse(view: &ViewSamples, values: &[f32], sigma: f64) -> Vec<f32> {
    let crop = SampleBox::of(view);
    let f = ((sigma / 3.0).floor() as usize).max(1);
    // Node (i, j) at the box's pixel (i f, j f): every pixel has nodes on both sides.
    let (gw, gh) = ((crop.width - 1) / f + 2, (crop.height - 1) / f + 2);
    let mut value = vec![0.0f32; gw * gh];
    let mut weight = vec![0.0f32; gw * gh];
    let image_width = crop.image_width as usize;
    let pixels = &view.pixel;
    let fs = f as f32;
    // A pixel's place among the nodes: the node before it and the share of the next one.
    let at = |local: usize| (local / f, (local % f) as f32 / fs);
    value
        .par_chunks_mut(gw)
        .zip(weight.par_chunks_mut(gw))
        .enumerate()
        .for_each(|(j, (value, weight))| {
            // The box's rows within f of node row j splat onto it.
            let y_lo = crop.y0 as usize + (j * f).saturating_sub(f - 1);
            let y_hi = (crop.y0 as usize + j * f + f).min(crop.y0 as usize + crop.height);
            if y_lo >= y_hi {
                return;
            }
            let within = samples_within(pixels, y_lo * image_width, y_hi * image_width);
            let lo = within.start;
            walk_rows(&pixels[within], crop.image_width, |k, x, y| {
                let dy = ((y - crop.y0) as usize).abs_diff(j * f) as f32;
                let wy = 1.0 - dy / fs;
                let (i, tx) = at((x - crop.x0) as usize);
                let v = values[lo + k];
                value[i] += (1.0 - tx) * wy * v;
                value[i + 1] += tx * wy * v;
                weight[i] += (1.0 - tx) * wy;
                weight[i + 1] += tx * wy;
            });
        });
    let fd = f as f64;
    let nodes = ((sigma * sigma - fd * fd / 3.0).max(0.0)).sqrt() / fd;
    let (radius, taps) = gaussian_taps(nodes);
    let tmp = &mut Vec::new();
    blur_in_place(gw, &mut value, &taps, radius, tmp);
    blur_in_place(gw, &mut weight, &taps, radius, tmp);
    let mut out = vec![0.0f32; pixels.len()];
    out.par_chunks_mut(BLUR_GATHER_CHUNK)
        .zip(pixels.par_chunks(BLUR_GATHER_CHUNK))
        .for_each(|(out, pixels)| {
            walk_rows(pixels, crop.image_width, |k, x, y| {
                let (i, tx) = at((x - crop.x0) as usize);
                let (j, ty) = at((y - crop.y0) as usize);
                let bilinear = |g: &[f32]| {
                    let top = g[j * gw + i] * (1.0 - tx) + g[j * gw + i + 1] * tx;
                    let bottom = g[(j + 1) * gw + i] * (1.0 - tx) + g[(j + 1) * gw + i + 1] * tx;
                    top * (1.0 - ty) + bottom * ty
                };
                out[k] = bilinear(&value) / bilinear(&weight).max(1e-12);
            });
        });
    out
}

/// The mean of `values` over the 3 × 3 blocks of side `block` pixels around each sample (the sample's own
/// block and its eight neighbours), and how many samples that mean is over.
///
/// Block sums instead of a Gaussian blur: the blur's cost grows with its width, and at 6000 × 4000 a
/// region is a hundred pixels across; the sums cost one pass over the samples whatever the block. The
/// block rows are summed in parallel, each cell's samples in their order (the sums are those of one pass).
pub fn block_means(view: &ViewSamples, values: &[f32], block: usize) -> Vec<(f32, u32)> {
    let width = view.width.max(1);
    let block = block.max(1);
    let gw = (width as usize).div_ceil(block).max(1);
    let gh = (view.height as usize).div_ceil(block).max(1);
    let pixels = &view.pixel;
    let mut sum = vec![0.0f64; gw * gh];
    let mut count = vec![0u32; gw * gh];
    sum.par_chunks_mut(gw)
        .zip(count.par_chunks_mut(gw))
        .enumerate()
        .for_each(|(by, (sum, count))| {
            let first = by * block * width as usize;
            let end = (by + 1) * block * width as usize;
            let within = samples_within(pixels, first, end);
            let lo = within.start;
            walk_rows(&pixels[within], width, |k, x, _| {
                let c = x as usize / block;
                sum[c] += f64::from(values[lo + k]);
                count[c] += 1;
            });
        });
    // The 3 × 3 neighbourhood of each block.
    let near: Vec<(f32, u32)> = (0..gw * gh)
        .into_par_iter()
        .map(|c| {
            let (bx, by) = (c % gw, c / gw);
            let (mut s, mut n) = (0.0f64, 0u32);
            for y in by.saturating_sub(1)..(by + 2).min(gh) {
                for x in bx.saturating_sub(1)..(bx + 2).min(gw) {
                    s += sum[y * gw + x];
                    n += count[y * gw + x];
                }
            }
            let mean = if n > 0 {
                (s / f64::from(n)) as f32
            } else {
                0.0
            };
            (mean, n)
        })
        .collect();
    let mut out = vec![(0.0f32, 0u32); pixels.len()];
    out.par_chunks_mut(BLUR_GATHER_CHUNK)
        .zip(pixels.par_chunks(BLUR_GATHER_CHUNK))
        .for_each(|(out, pixels)| {
            walk_rows(pixels, width, |k, x, y| {
                out[k] = near[(y as usize / block) * gw + x as usize / block];
            });
        });
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn the_separable_blur_is_the_two_dimensional_gaussian() {
        let (w, h, sigma) = (13usize, 9usize, 1.3);
        let value: Vec<f32> = (0..w * h).map(|i| ((i * 37 % 11) as f32) - 4.0).collect();
        let weight: Vec<f32> = (0..w * h)
            .map(|i| f32::from(u8::from(i % 3 != 0)))
            .collect();
        let (mut v, mut m) = (value.clone(), weight.clone());
        masked_blur(w, &mut v, &mut m, sigma, &mut Vec::new());
        let radius = (3.0 * sigma).ceil() as isize;
        let gauss = |d: isize, sigma: f64| (-0.5 * (d as f64 / sigma).powi(2)).exp();
        let g = |d: isize| gauss(d, sigma);
        for y in 0..h as isize {
            for x in 0..w as isize {
                let (mut sv, mut sm) = (0.0, 0.0);
                for yy in (y - radius).max(0)..=(y + radius).min(h as isize - 1) {
                    for xx in (x - radius).max(0)..=(x + radius).min(w as isize - 1) {
                        let k = g(xx - x) * g(yy - y);
                        let i = (yy * w as isize + xx) as usize;
                        sv += k * f64::from(value[i]);
                        sm += k * f64::from(weight[i]);
                    }
                }
                let i = (y * w as isize + x) as usize;
                assert!(
                    (f64::from(v[i]) - sv).abs() < 1e-5,
                    "value at ({x}, {y}): {} vs {sv}",
                    v[i]
                );
                assert!(
                    (f64::from(m[i]) - sm).abs() < 1e-5,
                    "weight at ({x}, {y}): {} vs {sm}",
                    m[i]
                );
            }
        }
        // A single row and a single column blur along their one dimension only.
        let mut row = vec![0.0, 0.0, 1.0, 0.0, 0.0];
        let mut ones = vec![1.0; 5];
        masked_blur(5, &mut row, &mut ones, 1.0, &mut Vec::new());
        let g1 = |d: isize| gauss(d, 1.0);
        assert!((row[2] - 1.0).abs() < 1e-6 && (f64::from(row[1]) - g1(1)).abs() < 1e-6);
        assert!((f64::from(ones[0]) - (1.0 + g1(1) + g1(2) + g1(3))).abs() < 1e-6);
    }

    /// The blur over samples as it was made before the coverage was kept: value and coverage both
    /// blurred on every call.
    fn blurred_with_coverage_each_time(view: &ViewSamples, values: &[f32], sigma: f64) -> Vec<f32> {
        let crop = SampleBox::of(view);
        let mut value = vec![0.0f32; crop.width * crop.height];
        let mut weight = value.clone();
        crop.for_each_index(&view.pixel, |s, i| {
            value[i] = values[s];
            weight[i] = 1.0;
        });
        masked_blur(crop.width, &mut value, &mut weight, sigma, &mut Vec::new());
        let mut out = vec![0.0f32; view.len()];
        crop.for_each_index(&view.pixel, |s, i| out[s] = value[i] / weight[i].max(1e-12));
        out
    }

    #[test]
    fn the_kept_coverage_gives_the_blur_bit_for_bit() {
        let problem = crate::test_scene::problem_with_random_images(3, 2, 2, 200);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for view in &problem.views {
            let n = view.len();
            assert!(n > 100, "{n} samples");
            let first: Vec<f32> = (0..n)
                .map(|s| (s * 7919 % 263) as f32 / 97.0 - 1.2)
                .collect();
            let second: Vec<f32> = (0..n).map(|s| (s * 104_729 % 97) as f32 / 31.0).collect();
            let (mut buffers, mut coverage, mut out) = (BlurBuffers::default(), None, Vec::new());
            for sigma in [1.5, 4.0] {
                for values in [&first, &second] {
                    blur_over_samples_into(
                        view,
                        values,
                        sigma,
                        &mut buffers,
                        &mut coverage,
                        &mut out,
                    );
                    let want = blurred_with_coverage_each_time(view, values, sigma);
                    assert_eq!(bits(&out), bits(&want), "sigma {sigma}");
                }
                let kept = coverage.as_ref().unwrap();
                assert_eq!(kept.sigma, sigma);
                // Most samples have their whole neighbourhood covered; the silhouette's do not.
                assert!(
                    !kept.edge.is_empty() && kept.edge.len() < n * 3 / 4,
                    "{} of {n}",
                    kept.edge.len()
                );
            }
        }
    }

    #[test]
    fn the_vectorised_row_blur_is_the_per_pixel_sum_bit_for_bit() {
        for sigma in [0.6, 1.5, 2.2] {
            let (radius, taps) = gaussian_taps(sigma);
            for n in [
                1usize,
                2,
                5,
                2 * radius,
                2 * radius + 1,
                2 * radius + 2,
                37,
                2 * radius + BLUR_BLOCK,
                2 * radius + BLUR_BLOCK + 1,
                300,
            ] {
                let dense: Vec<f32> = (0..n)
                    .map(|i| {
                        ((i * 7919 % 263) as f32 / 97.0 - 1.2)
                            * if i % 5 == 0 { -1e-3 } else { 1.0 }
                    })
                    .collect();
                // And sparse: runs of +0 and −0 between short runs of values, so that whole blocks are
                // skipped beside blocks that are summed.
                let sparse: Vec<f32> = dense
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| match i % 97 {
                        0..=3 => v,
                        4..=40 => -0.0,
                        _ => 0.0,
                    })
                    .collect();
                for src in [dense, sparse] {
                    let (mut fast, mut slow) = (vec![f32::NAN; n], vec![f32::NAN; n]);
                    blur_row(&src, &mut fast, &taps, radius);
                    blur_row_per_pixel(&src, &mut slow, &taps, radius);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&fast), bits(&slow), "sigma {sigma}, {n} pixels");
                }
            }
        }
    }

    #[test]
    fn the_blocked_column_blur_is_the_row_by_row_sum_bit_for_bit() {
        for sigma in [0.6, 1.5, 4.0] {
            let (radius, taps) = gaussian_taps(sigma);
            for (width, height) in [
                (1usize, 1usize),
                (5, 3),
                (31, 40),
                (32, 7),
                (33, 29),
                (100, 2 * radius + 3),
            ] {
                let dense: Vec<f32> = (0..width * height)
                    .map(|i| (i * 7919 % 263) as f32 / 97.0 - 1.2)
                    .collect();
                // Sparse: a few rows hold values in their first columns, the rest are ±0.
                let sparse: Vec<f32> = dense
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| {
                        let (x, y) = (i % width, i / width);
                        if y % 23 == 5 && x < 40 {
                            v
                        } else if (x + y) % 3 == 0 {
                            -0.0
                        } else {
                            0.0
                        }
                    })
                    .collect();
                for src in [dense, sparse] {
                    let (mut fast, mut slow) =
                        (vec![f32::NAN; src.len()], vec![f32::NAN; src.len()]);
                    let mut skipped = vec![f32::NAN; src.len()];
                    blur_columns(&src, &mut fast, width, &taps, radius);
                    let nonzero = nonzero_blocks(&src, width);
                    blur_columns_skipping(&src, &mut skipped, width, &taps, radius, Some(&nonzero));
                    blur_columns_by_rows(&src, &mut slow, width, &taps, radius);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&fast), bits(&slow), "sigma {sigma}, {width}×{height}");
                    assert_eq!(
                        bits(&skipped),
                        bits(&slow),
                        "sigma {sigma}, {width}×{height}"
                    );
                }
            }
        }
    }

    #[test]
    fn rows_walked_give_each_pixel_its_column_and_row() {
        let width = 7u32;
        let pixels: Vec<u32> = vec![3, 4, 6, 7, 20, 21, 22, 48, 49, 62];
        let mut seen = Vec::new();
        walk_rows(&pixels, width, |k, x, y| seen.push((k, x, y)));
        let want: Vec<(usize, u32, u32)> = pixels
            .iter()
            .enumerate()
            .map(|(k, &p)| (k, p % width, p / width))
            .collect();
        assert_eq!(seen, want);
        // From any starting sample, as the parallel read-back starts.
        let mut tail = Vec::new();
        walk_rows(&pixels[5..], width, |k, x, y| tail.push((k + 5, x, y)));
        assert_eq!(tail, want[5..]);
        walk_rows(&[], width, |_, _, _| panic!("no pixels, no calls"));
    }

    use proptest::prelude::*;

    proptest! {
        #[test]
        fn running_max_is_the_window_maximum(
            values in proptest::collection::vec(-10.0f32..10.0, 1..80),
            radius in 0usize..40,
        ) {
            let mut out = vec![0.0; values.len()];
            running_max(&values, radius, &mut out);
            for i in 0..values.len() {
                let lo = i.saturating_sub(radius);
                let hi = (i + radius).min(values.len() - 1);
                let want = values[lo..=hi].iter().copied().fold(f32::NEG_INFINITY, f32::max);
                prop_assert_eq!(out[i], want);
            }
        }

        #[test]
        fn square_max_is_the_clipped_square_maximum(
            width in 1usize..40,
            height in 1usize..300,
            radius in 0usize..20,
            seed in 0u64..1000,
        ) {
            let mut rng = crate::test_scene::Rng::new(seed);
            let image: Vec<f32> = (0..width * height).map(|_| rng.range(-1.0, 1.0) as f32).collect();
            let mut fast = image.clone();
            square_max(&mut fast, width, radius);
            for y in 0..height {
                for x in 0..width {
                    let mut want = f32::NEG_INFINITY;
                    for yy in y.saturating_sub(radius)..(y + radius + 1).min(height) {
                        for xx in x.saturating_sub(radius)..(x + radius + 1).min(width) {
                            want = want.max(image[yy * width + xx]);
                        }
                    }
                    prop_assert_eq!(fast[y * width + x], want, "({}, {})", x, y);
                }
            }
        }
    }

    #[test]
    fn square_max_spreads_a_peak_over_its_square() {
        let (w, h) = (9, 7);
        let mut img = vec![0.0f32; w * h];
        img[3 * w + 4] = 1.0;
        square_max(&mut img, w, 2);
        for y in 0..h {
            for x in 0..w {
                let inside = (2..=6).contains(&x) && (1..=5).contains(&y);
                assert_eq!(img[y * w + x], f32::from(u8::from(inside)), "({x}, {y})");
            }
        }
    }

    #[test]
    fn the_square_max_over_samples_counts_only_samples() {
        let problem = crate::test_scene::problem_with_random_images(5, 2, 1, 64);
        let view = &problem.views[0];
        let width = view.width as usize;
        // Negative values everywhere: a pixel without a sample (0 if it counted) would raise the maximum.
        let values: Vec<f32> = (0..view.len()).map(|s| -1.0 - (s % 7) as f32).collect();
        let at: std::collections::HashMap<u32, f32> = view
            .pixel
            .iter()
            .copied()
            .zip(values.iter().copied())
            .collect();
        let radius = 3;
        let max = square_max_over_samples(view, &values, radius);
        for (s, &p) in view.pixel.iter().enumerate() {
            let (x, y) = (p as usize % width, p as usize / width);
            let mut want = f32::NEG_INFINITY;
            for yy in y.saturating_sub(radius)..=y + radius {
                for xx in x.saturating_sub(radius)..=(x + radius).min(width - 1) {
                    if let Some(&v) = at.get(&((yy * width + xx) as u32)) {
                        want = want.max(v);
                    }
                }
            }
            assert_eq!(max[s], want, "sample {s}");
        }
    }

    #[test]
    fn the_square_max_where_whole_marks_every_window_with_a_pixel_without_a_sample() {
        let problem = crate::test_scene::problem_with_random_images(5, 2, 1, 64);
        let view = &problem.views[0];
        let (width, height) = (view.width as usize, view.height as usize);
        let values: Vec<f32> = (0..view.len()).map(|s| (s % 7) as f32).collect();
        let at: std::collections::HashMap<u32, f32> = view
            .pixel
            .iter()
            .copied()
            .zip(values.iter().copied())
            .collect();
        let radius = 3;
        let max = square_max_where_whole(view, &values, radius);
        let (mut whole, mut open) = (0, 0);
        for (s, &p) in view.pixel.iter().enumerate() {
            let (x, y) = (p as usize % width, p as usize / width);
            let mut want = f32::NEG_INFINITY;
            for yy in y as i64 - radius as i64..=(y + radius) as i64 {
                for xx in x as i64 - radius as i64..=(x + radius) as i64 {
                    let inside =
                        (0..width as i64).contains(&xx) && (0..height as i64).contains(&yy);
                    match at
                        .get(&((yy * width as i64 + xx) as u32))
                        .filter(|_| inside)
                    {
                        Some(&v) => want = want.max(v),
                        None => want = f32::INFINITY,
                    }
                }
            }
            assert_eq!(max[s], want, "sample {s}");
            if want.is_finite() {
                whole += 1;
            } else {
                open += 1;
            }
        }
        assert!(whole > 100 && open > 100, "{whole} whole, {open} open");
    }

    #[test]
    fn the_coarse_blur_is_within_a_few_thousandths_of_the_exact_one() {
        let problem = crate::test_scene::problem_with_random_images(9, 3, 1, 240);
        let view = &problem.views[0];
        let width = view.width as usize;
        // Seeds as the evidence's spread sees them: clusters of ones on a zero ground, and a few lone ones.
        let mut rng = crate::test_scene::Rng::new(3);
        let centres: Vec<(f64, f64, f64)> = (0..6)
            .map(|_| {
                (
                    rng.range(40.0, 200.0),
                    rng.range(40.0, 200.0),
                    rng.range(4.0, 25.0),
                )
            })
            .collect();
        let values: Vec<f32> = view
            .pixel
            .iter()
            .map(|&p| {
                let (x, y) = ((p as usize % width) as f64, (p as usize / width) as f64);
                let inside = centres
                    .iter()
                    .any(|&(cx, cy, r)| (x - cx).powi(2) + (y - cy).powi(2) < r * r);
                f32::from(u8::from(inside || rng.range(0.0, 1.0) < 0.002))
            })
            .collect();
        for sigma in [6.0, 9.0, 13.5, 18.0] {
            let coarse = blurred_over_samples(view, values.clone(), sigma);
            let mut exact = Vec::new();
            blur_over_samples_into(
                view,
                &values,
                sigma,
                &mut BlurBuffers::default(),
                &mut None,
                &mut exact,
            );
            let (mut worst, mut sum) = (0.0f32, 0.0f64);
            for (c, e) in coarse.iter().zip(&exact) {
                worst = worst.max((c - e).abs());
                sum += f64::from((c - e).abs());
            }
            let mean = sum / exact.len() as f64;
            let peak = exact.iter().copied().fold(0.0f32, f32::max);
            assert!(peak > 0.3, "sigma {sigma}: the seeds blur to {peak}");
            assert!(
                worst < 0.01 && mean < 0.001,
                "sigma {sigma}: worst {worst}, mean {mean}"
            );
        }
    }

    #[test]
    fn block_means_average_the_three_by_three_blocks_around_a_sample() {
        let problem = crate::test_scene::problem_with_random_images(7, 3, 1, 96);
        let view = &problem.views[0];
        // A value equal to the sample's column: the neighbourhood's mean is its middle block's centre column.
        let values: Vec<f32> = view.pixel.iter().map(|&p| (p % 96) as f32).collect();
        let means = block_means(view, &values, 4);
        for (s, &(mean, n)) in means.iter().enumerate() {
            let (x, y) = ((view.pixel[s] % 96) as usize, (view.pixel[s] / 96) as usize);
            // Only where the 3 × 3 blocks are wholly inside the image and covered.
            let (bx, by) = (x / 4, y / 4);
            if n == 144 && bx >= 1 && by >= 1 && bx <= 22 && by <= 22 {
                let centre = (4 * bx) as f32 + 1.5;
                assert!(
                    (mean - centre).abs() < 1e-3,
                    "{mean} against {centre} at ({x}, {y})"
                );
            }
            assert!(n >= 1 && n <= 144);
        }
        assert!(means.iter().any(|&(_, n)| n == 144));
    }
}
