//! A fast joint bilateral filter: the bilateral grid (Paris and Durand 2006; Chen, Paris and Durand 2007),
//! the same family of constant-time approximations as Yang, Tan and Ahuja's O(1) filter (CVPR 2009) that
//! Yang 2010 ran: a range-quantised set of linear filters, here with the spatial filter done on a
//! downsampled grid.
//!
//! `out(p) = Σ_q G_s(p − q)·G_r(g(p) − g(q))·v(q) / Σ_q G_s(p − q)·G_r(g(p) − g(q))`, with `g` the guide.
//! The grid has one cell per `sigma_s / 4` pixels spatially and per `sigma_r / 2` of guide range:
//! - splatting: each pixel adds `(v, 1)` to its spatial cell (nearest: the cell is 1/4 of σ_s, so the
//!   position error is at most σ_s/8) and to the two range cells around its guide value with linear
//!   weights. The work is split by grid rows, each owning the image rows it covers, so no reduction is
//!   needed and the result does not depend on the thread count;
//! - blurring: separable Gaussians of σ = 4 cells (x, y) and 2 cells (range), truncated at 3σ, with zero
//!   outside the grid (the normalisation by the blurred weight makes that the usual bilateral boundary);
//! - slicing: the blurred numerator and weight are interpolated trilinearly at the pixel (cell centres at
//!   `(i + 1/2)·cell`) and divided.
//!
//! Cost: `O(pixels)` for splat and slice (two range cells each), plus the tiny grid's blur, whatever σ_s is.
//! SIHR's MATLAB Yang2010 uses a bilateral grid too (Jiawen Chen's `bilateralFilter.m`, cells of one σ
//! with nearest-cell splatting); this grid is four times finer spatially and twice finer in range.

use rayon::prelude::*;

/// Grid cells per spatial σ.
const CELLS_PER_SIGMA_S: f32 = 4.0;
/// Grid cells per range σ.
const CELLS_PER_SIGMA_R: f32 = 2.0;

/// Joint bilateral filter of the single-channel image `values` (row-major, `width × height`) guided by
/// `guide` (same size), with spatial σ `sigma_s` pixels and range σ `sigma_r` guide units, by the bilateral
/// grid described in the module documentation. Non-finite guide values are read as the guide's minimum.
///
/// `values` and `guide` must hold `width * height` values; `sigma_s` and `sigma_r` must be positive (the
/// callers in this module guarantee both).
pub(crate) fn joint_bilateral_grid(
    values: &[f32],
    guide: &[f32],
    width: usize,
    height: usize,
    sigma_s: f32,
    sigma_r: f32,
) -> Vec<f32> {
    let n = width * height;
    debug_assert!(
        values.len() == n && guide.len() == n,
        "buffer size mismatch"
    );
    debug_assert!(sigma_s > 0.0 && sigma_r > 0.0, "sigmas must be positive");
    if n == 0 || values.len() != n || guide.len() != n {
        return Vec::new();
    }
    let (gmin, gmax) = guide
        .iter()
        .filter(|g| g.is_finite())
        .fold((f32::MAX, f32::MIN), |(a, b), &g| (a.min(g), b.max(g)));
    let (gmin, gmax) = if gmin <= gmax {
        (gmin, gmax)
    } else {
        (0.0, 0.0)
    };

    let cell = (sigma_s / CELLS_PER_SIGMA_S).max(1.0);
    let cell_r = sigma_r / CELLS_PER_SIGMA_R;
    let gw = (width as f32 / cell).ceil() as usize;
    let gh = (height as f32 / cell).ceil() as usize;
    let gd = ((gmax - gmin) / cell_r).floor() as usize + 2;
    let inv_cell_r = 1.0 / cell_r;
    let z_of = |g: f32| -> (usize, f32) {
        let g = if g.is_finite() { g } else { gmin };
        let z = ((g - gmin) * inv_cell_r).max(0.0);
        let z0 = (z as usize).min(gd - 2);
        (z0, (z - z0 as f32).min(1.0))
    };
    // Spatial cell of every column and row (nearest).
    let cell_x: Vec<usize> = (0..width)
        .map(|x| ((x as f32 / cell) as usize).min(gw - 1))
        .collect();
    let row_range = |gy: usize| -> (usize, usize) {
        let lo = (0..height)
            .find(|&y| ((y as f32 / cell) as usize).min(gh - 1) >= gy)
            .unwrap_or(height);
        let hi = (lo..height)
            .find(|&y| ((y as f32 / cell) as usize).min(gh - 1) > gy)
            .unwrap_or(height);
        (lo, hi)
    };

    // Splat: grid[(gy·gw + gx)·gd + z] = (Σ w·v, Σ w).
    let slab = gw * gd;
    let mut grid = vec![[0.0f64; 2]; gh * slab];
    grid.par_chunks_mut(slab).enumerate().for_each(|(gy, out)| {
        let (lo, hi) = row_range(gy);
        for y in lo..hi {
            let row = y * width;
            for x in 0..width {
                let v = f64::from(values[row + x]);
                let (z0, t) = z_of(guide[row + x]);
                let t = f64::from(t);
                let base = cell_x[x] * gd + z0;
                let a = &mut out[base];
                a[0] += (1.0 - t) * v;
                a[1] += 1.0 - t;
                let b = &mut out[base + 1];
                b[0] += t * v;
                b[1] += t;
            }
        }
    });

    // Blur along z, x, y.
    let kernel_s = gaussian_kernel(sigma_s / cell);
    let kernel_r = gaussian_kernel(CELLS_PER_SIGMA_R);
    blur_axis(&mut grid, gd, 1, gw * gh, &kernel_r);
    for gy in 0..gh {
        blur_axis(&mut grid[gy * slab..(gy + 1) * slab], gw, gd, gd, &kernel_s);
    }
    blur_axis_outer(&mut grid, gh, slab, &kernel_s);
    let grid: Vec<[f32; 2]> = grid.iter().map(|a| [a[0] as f32, a[1] as f32]).collect();

    // Slice: per row, interpolate the grid in y once; per pixel, bilinear in (x, z).
    let centre = |i: usize, cells: usize| -> (usize, usize, f32) {
        let f = ((i as f32 + 0.5) / cell - 0.5).clamp(0.0, (cells - 1) as f32);
        let i0 = (f as usize).min(cells - 1);
        let i1 = (i0 + 1).min(cells - 1);
        (i0, i1, f - i0 as f32)
    };
    let cols: Vec<(usize, usize, f32)> = (0..width).map(|x| centre(x, gw)).collect();
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(width).enumerate().for_each_init(
        || vec![[0.0f32; 2]; slab],
        |rowgrid, (y, out_row)| {
            let (y0, y1, wy) = centre(y, gh);
            let (a, b) = (
                &grid[y0 * slab..(y0 + 1) * slab],
                &grid[y1 * slab..(y1 + 1) * slab],
            );
            for ((r, p), q) in rowgrid.iter_mut().zip(a).zip(b) {
                r[0] = p[0] + wy * (q[0] - p[0]);
                r[1] = p[1] + wy * (q[1] - p[1]);
            }
            let row = y * width;
            for (x, o) in out_row.iter_mut().enumerate() {
                let (x0, x1, wx) = cols[x];
                let (z0, t) = z_of(guide[row + x]);
                let c00 = rowgrid[x0 * gd + z0];
                let c01 = rowgrid[x0 * gd + z0 + 1];
                let c10 = rowgrid[x1 * gd + z0];
                let c11 = rowgrid[x1 * gd + z0 + 1];
                let mut acc = [0.0f32; 2];
                for k in 0..2 {
                    let lo = c00[k] + t * (c01[k] - c00[k]);
                    let hi = c10[k] + t * (c11[k] - c10[k]);
                    acc[k] = lo + wx * (hi - lo);
                }
                *o = if acc[1] > 1e-20 {
                    acc[0] / acc[1]
                } else {
                    values[row + x]
                };
            }
        },
    );
    out
}

/// A normalised Gaussian of σ `sigma` (in cells), truncated at 3σ (at least one tap each side).
fn gaussian_kernel(sigma: f32) -> Vec<f64> {
    let sigma = f64::from(sigma.max(1e-3));
    let radius = (3.0 * sigma).ceil().max(1.0) as usize;
    let k: Vec<f64> = (0..=2 * radius)
        .map(|i| {
            let d = i as f64 - radius as f64;
            (-0.5 * d * d / (sigma * sigma)).exp()
        })
        .collect();
    let s: f64 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

/// Convolves, with zero outside, `lines` lines of `len` elements `stride` apart: for `stride == 1` the lines
/// are consecutive blocks of `len`; otherwise line `l` starts at element `l` (interleaved lines).
fn blur_axis(data: &mut [[f64; 2]], len: usize, stride: usize, lines: usize, kernel: &[f64]) {
    let radius = kernel.len() / 2;
    let mut line = vec![[0.0f64; 2]; len];
    for l in 0..lines {
        let start = if stride == 1 { l * len } else { l };
        for (i, v) in line.iter_mut().enumerate() {
            *v = data[start + i * stride];
        }
        for i in 0..len {
            let mut acc = [0.0f64; 2];
            let lo = i.saturating_sub(radius);
            let hi = (i + radius).min(len - 1);
            for (j, v) in line.iter().enumerate().take(hi + 1).skip(lo) {
                let w = kernel[j + radius - i];
                acc[0] += w * v[0];
                acc[1] += w * v[1];
            }
            data[start + i * stride] = acc;
        }
    }
}

/// Convolves along the outermost axis (`count` slabs of `slab` elements), zero outside.
fn blur_axis_outer(data: &mut [[f64; 2]], count: usize, slab: usize, kernel: &[f64]) {
    let radius = kernel.len() / 2;
    let src = data.to_vec();
    data.par_chunks_mut(slab).enumerate().for_each(|(i, out)| {
        let lo = i.saturating_sub(radius);
        let hi = (i + radius).min(count - 1);
        for (e, o) in out.iter_mut().enumerate() {
            let mut acc = [0.0f64; 2];
            for j in lo..=hi {
                let w = kernel[j + radius - i];
                let v = src[j * slab + e];
                acc[0] += w * v[0];
                acc[1] += w * v[1];
            }
            *o = acc;
        }
    });
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
pub(crate) mod tests {
    use super::*;

    /// The exact joint bilateral filter, for comparison on small images.
    pub(crate) fn brute_force(
        v: &[f32],
        g: &[f32],
        w: usize,
        h: usize,
        ss: f32,
        sr: f32,
    ) -> Vec<f32> {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let (mut num, mut den) = (0.0f64, 0.0f64);
                for qy in 0..h {
                    for qx in 0..w {
                        let ds = ((x as f32 - qx as f32).powi(2) + (y as f32 - qy as f32).powi(2))
                            / (2.0 * ss * ss);
                        let dr = (g[y * w + x] - g[qy * w + qx]).powi(2) / (2.0 * sr * sr);
                        let wgt = f64::from((-ds - dr).exp());
                        num += wgt * f64::from(v[qy * w + qx]);
                        den += wgt;
                    }
                }
                out[y * w + x] = (num / den) as f32;
            }
        }
        out
    }

    #[test]
    fn baseline_bilateral_grid_matches_brute_force() {
        let (w, h) = (48, 40);
        let mut v = vec![0.0f32; w * h];
        let mut g = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let left = x < w / 2 + (y / 8);
                g[y * w + x] = if left { 0.4 } else { 0.8 } + 0.01 * ((x + y) % 3) as f32;
                v[y * w + x] = if left { 0.2 } else { 0.7 } + 0.05 * ((x * 7 + y * 3) % 5) as f32;
            }
        }
        let fast = joint_bilateral_grid(&v, &g, w, h, 10.0, 0.04);
        let exact = brute_force(&v, &g, w, h, 10.0, 0.04);
        let err = fast
            .iter()
            .zip(&exact)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 0.02, "max error {err}");
    }

    #[test]
    fn baseline_bilateral_constant_stays_constant() {
        let (w, h) = (30, 20);
        let v = vec![0.37f32; w * h];
        let g: Vec<f32> = (0..w * h).map(|i| (i % 7) as f32 * 0.1).collect();
        let out = joint_bilateral_grid(&v, &g, w, h, 5.0, 0.04);
        assert!(out.iter().all(|o| (o - 0.37).abs() < 1e-5));
    }
}
