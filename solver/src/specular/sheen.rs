//! The robust variant's third cue of the specular: the common sheen, the part of a broad lobe that every
//! view holds, which the cross-view cue cannot see at all and the intensity-ratio cue sees only near the
//! highlights the cross-view cue keeps.
//!
//! The model: the specular of a sample is `k_R · p`, a strength `k_R` per region of the surface times a
//! predicted lobe `p = max(r · l, 0)^`[`LOBE_EXPONENT`], where `r` is the viewing direction mirrored about
//! the sample's normal and `l` the dominant light's direction. The paper's mirror model (eq. 4) looks the
//! specular up in the SH light at `r`; order-2 SH blurs a small source over a hemisphere, so the lobe is
//! taken about one direction instead. `l` is the squared-`g`-weighted mean of `r` over the cross-view
//! cue's samples (a highlight's peak is where the mirror direction meets the light). `k_R` is the least
//! squares fit, through the origin, of the fused specular of the two other cues ([`super::fusion`]) by
//! `p` over every sample of every view in the region. Where the cues see a highlight in the views near
//! the mirror direction, the fitted lobe carries it into the views where the cross-view cue saw nothing
//! because every view holds part of it. The removed specular is `max(g_fused, clamp(g_ratio, k_R p, `
//! [`RATIO_REACH`]` k_R p))` with the view's intensity-ratio cue `g_ratio` ([`super::ratio`]), or
//! `max(g_fused, k_R p)` without it: the model only adds.
//!
//! Why these choices (measured on the suite's `sheen`, `studio` and `matte` captures against their true
//! specular, EVALUATION.md "The common sheen"):
//! - The fit is of the fused cues, not of the raw residual `I − D` (which on a matte capture correlates with
//!   the lobe through misregistration and exposure: its removed specular's error was eight times the two
//!   cues') nor of the gated cross-view `g` alone (which holds a twentieth of a broad sheen: the fit then adds
//!   next to nothing).
//! - `cos⁴` about the mirror direction fitted the renders' GGX lobes (roughness 0.3-0.5, Schlick Fresnel)
//!   better than GGX itself at one roughness once the light's size and the strength's variation over the
//!   face are in: correlation 0.82 against 0.78 at α = 0.3 with the true light.
//! - Regions of [`REGION_SHARE`] of the mesh's bounding-box diagonal: from 3 % to 12 % the error moved by
//!   under 2 %; smaller regions fit noise.
//!
//! Memory: the fine mesh's geometry is released before the rounds ([`crate::pipeline`]), so the model keeps
//! per fine vertex a normal in three bytes, a region in two and its place in the region's cell in three
//! ([`SheenGeometry`]); the viewing direction
//! comes from the pixel's ray (focal lengths and principal point: the lens distortion moves it by under a
//! degree, far inside the lobe's width).

use rayon::prelude::*;

use crate::samples::ViewSamples;

/// The exponent of the predicted lobe `max(r · l, 0)^n`.
pub const LOBE_EXPONENT: i32 = 4;
/// The side of a region (a cell of a grid over the mesh's bounding box), as a share of its diagonal.
pub const REGION_SHARE: f64 = 0.08;
/// Regions with fewer samples over all views than this get no sheen (their fit is noise).
pub const MIN_REGION_SAMPLES: f64 = 64.0;
/// A region's strength is scaled by how much of its cues' specular the lobe explains,
/// `R² = (Σ p g)² / (Σ p² Σ g²)`: 0 up to the first value, whole from the second, linear between. Texture or
/// misregistration that leaks into the cues does not follow the lobe (a matte capture's regions hold
/// `R²` ≈ 0.04 on average, a sheen's 0.18, with the most sheen where it is highest).
pub const EXPLAINED: [f64; 2] = [0.1, 0.4];
/// The model's strength is scaled by the concentration `|Σ g² r| / Σ g²` of the cross-view cue's mirrored
/// directions: 0 up to the first value, whole from the second. Highlights of a light gather about its
/// direction (0.7-0.9 on the suite's glossy faces); what a matte capture leaks into the cue scatters (0.37).
pub const CONCENTRATION: [f64; 2] = [0.45, 0.6];

/// How far above the fitted lobe `k_R p` the intensity-ratio cue is let through where the model holds a
/// sheen. The cues that the strength is fitted to hold only the part of a broad lobe near its peak, so
/// `k_R` is low (a third to a fifth of the true strength on the suite's sheen captures); the ratio cue sees
/// the sheen of every view but also texture and misregistered colour, so it is trusted only between the lobe
/// and this many times it. On the suite 1.5, 2, 2.5, 3 and 4 gave the sheen family 53.7, 57.2, 58.9, 59.2
/// and 57.4 % of its removable error removed, and moved the other families by under a point
/// (EVALUATION.md, "The ratio cue under the lobe").
pub const RATIO_REACH: f32 = 2.5;

/// The fit reads the views' images once more than the outputs do: above this many pixels over all views it
/// reads an evenly spaced subset of them within it ([`fit_views`]). The fit's sums are statistics: on the
/// suite's captures two or three views spread over the arc fitted within 1-5 % of all ten.
pub const FIT_PIXELS: u64 = 48_000_000;
/// The dominant light is found from one sample in this many.
pub const LIGHT_STRIDE: usize = 7;

/// The views the fit reads, given each view's pixels: all of them where they total at most `budget`, else as
/// many as fit in it (at least two), evenly spaced over the input's order.
///
/// ```
/// use hlr_solver::specular::sheen::fit_views;
/// assert_eq!(fit_views(&[100; 4], 1000), vec![0, 1, 2, 3]);
/// assert_eq!(fit_views(&[100; 12], 300), vec![0, 6, 11]);
/// assert_eq!(fit_views(&[24_000_000; 12], 48_000_000), vec![0, 11]);
/// assert_eq!(fit_views(&[500], 100), vec![0]);
/// ```
pub fn fit_views(pixels: &[u64], budget: u64) -> Vec<usize> {
    let n = pixels.len();
    if pixels.iter().sum::<u64>() <= budget || n <= 2 {
        return (0..n).collect();
    }
    let mean = (pixels.iter().sum::<u64>() / n as u64).max(1);
    let k = ((budget / mean) as usize).clamp(2, n);
    (0..k)
        .map(|i| (i * (n - 1) + (k - 1) / 2) / (k - 1))
        .collect()
}

/// The ramp from 0 at `r[0]` to 1 at `r[1]`.
fn ramp(x: f64, r: [f64; 2]) -> f64 {
    ((x - r[0]) / (r[1] - r[0])).clamp(0.0, 1.0)
}

/// What the model keeps of the fine mesh once its geometry is released.
#[derive(Debug, Clone, PartialEq)]
pub struct SheenGeometry {
    /// Each vertex's unit normal, quantised to `round(127 n)`.
    normals: Vec<[i8; 3]>,
    /// Each vertex's region.
    region: Vec<u16>,
    /// Each vertex's place within its region's cell, per axis in 256ths of the side (the strength is
    /// interpolated between the cells' centres from it, [`SheenModel::strength_at`]).
    within: Vec<[u8; 3]>,
    /// The grid's cells per axis (their product is the number of regions).
    dims: [usize; 3],
}

impl SheenGeometry {
    /// The geometry of a mesh of `positions` and unit `normals` (one a vertex), cut into regions of
    /// `share` of its bounding-box diagonal (at most `u16::MAX` of them: larger cells where that binds).
    pub fn from_mesh(positions: &[[f32; 3]], normals: &[[f32; 3]], share: f64) -> SheenGeometry {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in positions {
            for a in 0..3 {
                lo[a] = lo[a].min(f64::from(p[a]));
                hi[a] = hi[a].max(f64::from(p[a]));
            }
        }
        let ext = [0, 1, 2].map(|a| (hi[a] - lo[a]).max(0.0));
        let diag = (ext[0] * ext[0] + ext[1] * ext[1] + ext[2] * ext[2]).sqrt();
        let mut side = (share * diag).max(1e-9);
        let dims = |side: f64| ext.map(|e| ((e / side).floor() as usize + 1).max(1));
        while dims(side).iter().product::<usize>() > usize::from(u16::MAX) {
            side *= 1.25;
        }
        let d = dims(side);
        let (region, within): (Vec<u16>, Vec<[u8; 3]>) = positions
            .par_iter()
            .map(|p| {
                let place = [0, 1, 2].map(|a| {
                    let u = (f64::from(p[a]) - lo[a]) / side;
                    if !u.is_finite() {
                        return (0, 0);
                    }
                    let c = (u.floor().max(0.0) as usize).min(d[a] - 1);
                    let f = ((u - c as f64) * 256.0).floor().clamp(0.0, 255.0) as u8;
                    (c, f)
                });
                let cell = place.map(|(c, _)| c);
                (
                    (cell[0] + d[0] * (cell[1] + d[1] * cell[2])) as u16,
                    place.map(|(_, f)| f),
                )
            })
            .unzip();
        let normals = normals
            .par_iter()
            .map(|n| n.map(|c| (c.clamp(-1.0, 1.0) * 127.0).round() as i8))
            .collect();
        SheenGeometry {
            normals,
            region,
            within,
            dims: d,
        }
    }

    /// The number of regions.
    pub fn regions(&self) -> usize {
        self.dims.iter().product()
    }

    /// The region of a sample whose triangle has the vertices `ids` (its first vertex's).
    fn region_of(&self, ids: [u32; 3]) -> usize {
        usize::from(self.region[ids[0] as usize])
    }

    /// The unit normal at barycentric weights `w` of the triangle `ids` (its vertices' normals blended,
    /// renormalised).
    fn normal_at(&self, ids: [u32; 3], w: [f64; 3]) -> [f64; 3] {
        let mut n = [0.0; 3];
        for t in 0..3 {
            let q = self.normals[ids[t] as usize];
            for a in 0..3 {
                n[a] += w[t] * f64::from(q[a]);
            }
        }
        unit(n)
    }
}

fn add_sums(a: &mut [[f64; 4]], b: &[[f64; 4]]) {
    for (x, y) in a.iter_mut().zip(b) {
        for k in 0..4 {
            x[k] += y[k];
        }
    }
}

fn unit(v: [f64; 3]) -> [f64; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if l > 1e-12 {
        v.map(|x| x / l)
    } else {
        [0.0, 0.0, 1.0]
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The rays of one view's pixels, as far as the lobe needs them: a pinhole of the camera's focal lengths and
/// principal point, turned into the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewRays {
    /// `world_from_cam`'s rotation (the transpose of `cam_from_world`'s), row-major.
    pub rotation: [[f64; 3]; 3],
    /// Focal lengths in pixels.
    pub focal: [f64; 2],
    /// Principal point in pixels.
    pub principal: [f64; 2],
    /// Image width (to turn a pixel index into its column and row).
    pub width: u32,
}

impl ViewRays {
    /// The unit direction from the surface to the camera at pixel index `pixel` (pixel centres at `+0.5`,
    /// as COLMAP's).
    pub fn to_camera(&self, pixel: u32) -> [f64; 3] {
        let x = f64::from(pixel % self.width) + 0.5;
        let y = f64::from(pixel / self.width) + 0.5;
        let c = [
            (x - self.principal[0]) / self.focal[0],
            (y - self.principal[1]) / self.focal[1],
            1.0,
        ];
        let r = self.rotation;
        unit([0, 1, 2].map(|a| -(r[a][0] * c[0] + r[a][1] * c[1] + r[a][2] * c[2])))
    }
}

/// The viewing direction `o` mirrored about the unit normal `n`: `2 (n · o) n − o`.
///
/// ```
/// use hlr_solver::specular::sheen::mirrored;
/// let r = mirrored([0.0, 0.0, 1.0], [0.6, 0.0, 0.8]);
/// assert!((r[0] + 0.6).abs() < 1e-12 && r[1].abs() < 1e-12 && (r[2] - 0.8).abs() < 1e-12);
/// ```
pub fn mirrored(n: [f64; 3], o: [f64; 3]) -> [f64; 3] {
    let no = dot(n, o);
    [0, 1, 2].map(|a| 2.0 * no * n[a] - o[a])
}

/// The predicted lobe `max(r · l, 0)^`[`LOBE_EXPONENT`] at the mirrored direction `r` for the light `l`.
///
/// ```
/// use hlr_solver::specular::sheen::lobe;
/// assert_eq!(lobe([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]), 1.0);
/// assert_eq!(lobe([0.0, 0.0, -1.0], [0.0, 0.0, 1.0]), 0.0);
/// assert!((lobe([0.6, 0.0, 0.8], [0.0, 0.0, 1.0]) - 0.8f64.powi(4)).abs() < 1e-12);
/// ```
pub fn lobe(r: [f64; 3], l: [f64; 3]) -> f64 {
    dot(r, l).max(0.0).powi(LOBE_EXPONENT)
}

/// Sample `s`'s mirrored direction, given its triangle's vertices `ids`.
fn reflection_at(
    geometry: &SheenGeometry,
    view: &ViewSamples,
    rays: &ViewRays,
    s: usize,
    ids: [u32; 3],
) -> [f64; 3] {
    let n = geometry.normal_at(ids, view.weights(s));
    mirrored(n, rays.to_camera(view.pixel[s]))
}

/// Each sample's mirrored direction and region, in parallel.
fn reflections<'a>(
    geometry: &'a SheenGeometry,
    view: &'a ViewSamples,
    rays: &'a ViewRays,
) -> impl IndexedParallelIterator<Item = ([f64; 3], usize)> + 'a {
    (0..view.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(move |s| {
            let ids = view.vertex_ids(s);
            (
                reflection_at(geometry, view, rays, s, ids),
                geometry.region_of(ids),
            )
        })
}

/// The sums that give the dominant light: `Σ g² r` over one sample in `stride` of a view (add the views'
/// together).
pub fn light_sums(
    geometry: &SheenGeometry,
    view: &ViewSamples,
    rays: &ViewRays,
    g: &[f32],
    stride: usize,
) -> [f64; 4] {
    (0..view.len())
        .into_par_iter()
        .step_by(stride.max(1))
        .with_min_len(1024)
        .map(|s| {
            let w = f64::from(g[s].max(0.0)).powi(2);
            if w == 0.0 {
                return [0.0; 4];
            }
            let r = reflection_at(geometry, view, rays, s, view.vertex_ids(s));
            [w * r[0], w * r[1], w * r[2], w]
        })
        .reduce(|| [0.0; 4], |a, b| [0, 1, 2, 3].map(|k| a[k] + b[k]))
}

/// The dominant light's direction from the summed [`light_sums`], with the concentration of the mirrored
/// directions about it (`|Σ g² r| / Σ g²`, 1 where they all agree); `None` where no sample holds a specular.
pub fn light_from_sums(sums: [f64; 4]) -> Option<([f64; 3], f64)> {
    let v = [sums[0], sums[1], sums[2]];
    let l = dot(v, v).sqrt();
    (sums[3] > 0.0 && l > 1e-12 * sums[3]).then(|| (v.map(|x| x / l), l / sums[3]))
}

/// The fit's sums per region, `(Σ p g, Σ p², Σ g², samples)`, over the views added so far.
#[derive(Debug, Clone, PartialEq)]
pub struct SheenFit {
    light: [f64; 3],
    concentration: f64,
    sums: Vec<[f64; 4]>,
}

impl SheenFit {
    /// An empty fit for the light `light`, whose concentration is `concentration` ([`light_from_sums`]),
    /// over the regions of `geometry`.
    pub fn new(geometry: &SheenGeometry, (light, concentration): ([f64; 3], f64)) -> SheenFit {
        SheenFit {
            light,
            concentration,
            sums: vec![[0.0; 4]; geometry.regions()],
        }
    }

    /// Adds one view's fused specular `g` (one a sample).
    pub fn add_view(
        &mut self,
        geometry: &SheenGeometry,
        view: &ViewSamples,
        rays: &ViewRays,
        g: &[f32],
    ) {
        let regions = self.sums.len();
        let light = self.light;
        let view_sums = reflections(geometry, view, rays)
            .zip(g.par_iter())
            .fold(
                || vec![[0.0; 4]; regions],
                |mut acc, ((r, region), &g)| {
                    let p = lobe(r, light);
                    let g = f64::from(g.max(0.0));
                    let a = &mut acc[region];
                    a[0] += p * g;
                    a[1] += p * p;
                    a[2] += g * g;
                    a[3] += 1.0;
                    acc
                },
            )
            .reduce(
                || vec![[0.0; 4]; regions],
                |mut a, b| {
                    add_sums(&mut a, &b);
                    a
                },
            );
        add_sums(&mut self.sums, &view_sums);
    }

    /// The fitted model: each region's strength `k_R = Σ p g / Σ p²`, scaled by the ramps of its `R²`
    /// ([`EXPLAINED`]) and of the light's concentration ([`CONCENTRATION`]); 0 where it has fewer than
    /// [`MIN_REGION_SAMPLES`] samples or no lobe.
    pub fn model(&self) -> SheenModel {
        let trust = ramp(self.concentration, CONCENTRATION);
        let strength = self
            .sums
            .iter()
            .map(|&[pg, pp, gg, n]| {
                if n >= MIN_REGION_SAMPLES && pp > 1e-12 && gg > 0.0 {
                    let explained = pg * pg / (pp * gg);
                    (trust * ramp(explained, EXPLAINED) * (pg / pp).max(0.0)) as f32
                } else {
                    0.0
                }
            })
            .collect();
        SheenModel {
            light: self.light,
            strength,
        }
    }
}

/// The fitted common sheen: the light's direction and each region's strength.
#[derive(Debug, Clone, PartialEq)]
pub struct SheenModel {
    /// The dominant light's unit direction (world frame, towards the light).
    pub light: [f64; 3],
    /// Each region's `k_R`.
    pub strength: Vec<f32>,
}

impl SheenModel {
    /// The strength at vertex `v`: the regions' `k_R` interpolated trilinearly between the centres of
    /// their cells (clamped at the grid's faces), and never above the vertex's own region's, so that the
    /// removed sheen steps down smoothly where a region meets a weaker one instead of at the cell's face.
    /// A region without a sheen (`k_R = 0`: too few samples, or a specular the lobe does not explain)
    /// keeps none, and counts for nothing in its neighbours' interpolation.
    ///
    /// Why the cap: uncapped, the strength of the regions at a sharp highlight's peak reached into their
    /// neighbours, where the wide cos⁴ lobe then over-predicts (on `tests/test_quality.py`'s resized
    /// capture at 4 px a vertex three views went from RMSE×100 0.89-1.03 to 1.67-2.00); capped, the suite's
    /// five families with something to remove went from a summed RMSE×100 of 5.763 to 5.671 and the SSIM
    /// rose on 17 of their 20 captures (EVALUATION.md, "The strength between the regions").
    pub fn strength_at(&self, geometry: &SheenGeometry, v: usize) -> f32 {
        let d = geometry.dims;
        let region = usize::from(geometry.region[v]);
        let cell = [
            region % d[0],
            (region / d[0]) % d[1],
            region / (d[0] * d[1]),
        ];
        let within = geometry.within[v];
        // Per axis the two cells whose centres bracket the vertex and the weight of the second: in the
        // upper half of its cell, the cell and the next; in the lower half, the one before and the cell.
        let axes = [0, 1, 2].map(|a| {
            let (c, w) = (cell[a], f32::from(within[a]) + 0.5);
            if w >= 128.0 {
                (c, (c + 1).min(d[a] - 1), (w - 128.0) / 256.0)
            } else {
                (c.saturating_sub(1), c, (w + 128.0) / 256.0)
            }
        });
        if self.strength[region] <= 0.0 {
            return 0.0;
        }
        let (mut k, mut weight) = (0.0, 0.0);
        for corner in 0..8 {
            let pick = |a: usize| {
                let (lo, hi, f) = axes[a];
                if corner >> a & 1 == 1 {
                    (hi, f)
                } else {
                    (lo, 1.0 - f)
                }
            };
            let ((x, wx), (y, wy), (z, wz)) = (pick(0), pick(1), pick(2));
            let w = wx * wy * wz;
            let corner_k = self.strength[x + d[0] * (y + d[1] * z)];
            if w > 0.0 && corner_k > 0.0 {
                k += w * corner_k;
                weight += w;
            }
        }
        (k / weight).min(self.strength[region])
    }

    /// Raises each sample's specular `g` to the model's reach where that is more: `k_R p`, or with the
    /// view's intensity-ratio cue `ratio`, that cue up to [`RATIO_REACH`] times `k_R p`. Returns how much it
    /// added, summed over the samples.
    pub fn raise(
        &self,
        geometry: &SheenGeometry,
        view: &ViewSamples,
        rays: &ViewRays,
        ratio: Option<&[f32]>,
        g: &mut [f32],
    ) -> f64 {
        g.par_iter_mut()
            .enumerate()
            .with_min_len(4096)
            .map(|(s, g)| {
                let ids = view.vertex_ids(s);
                let k = self.strength_at(geometry, ids[0] as usize);
                if k <= 0.0 {
                    return 0.0;
                }
                let r = reflection_at(geometry, view, rays, s, ids);
                let m = (f64::from(k) * lobe(r, self.light)) as f32;
                let m = ratio.map_or(m, |ratio| ratio[s].clamp(m, RATIO_REACH * m));
                if m > *g {
                    let added = f64::from(m - g.max(0.0));
                    *g = m;
                    added
                } else {
                    0.0
                }
            })
            .sum()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::test_scene::problem_with_random_images;

    /// A sphere seen by one view, its mesh one region.
    fn one_region() -> (crate::energy::Problem, SheenGeometry) {
        let problem = problem_with_random_images(3, 2, 1, 48);
        let geometry = SheenGeometry::from_mesh(&problem.positions, &problem.normals, 10.0);
        (problem, geometry)
    }

    /// The view's rays and each sample's mirrored direction.
    fn rays_and_mirrored(
        geometry: &SheenGeometry,
        view: &ViewSamples,
    ) -> (ViewRays, Vec<[f64; 3]>) {
        let rays = rays_of(view);
        let refl = reflections(geometry, view, &rays).map(|(r, _)| r).collect();
        (rays, refl)
    }

    fn rays_of(view: &ViewSamples) -> ViewRays {
        ViewRays {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            focal: [50.0, 50.0],
            principal: [f64::from(view.width) / 2.0, f64::from(view.height) / 2.0],
            width: view.width,
        }
    }

    #[test]
    fn the_centre_pixel_looks_back_along_the_optical_axis() {
        let rays = ViewRays {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            focal: [100.0, 100.0],
            principal: [10.5, 5.5],
            width: 21,
        };
        let o = rays.to_camera(5 * 21 + 10);
        assert!(o[0].abs() < 1e-12 && o[1].abs() < 1e-12 && (o[2] + 1.0).abs() < 1e-12);
        // A pixel to the right sees a ray to +x: the direction back to the camera leans to −x.
        assert!(rays.to_camera(5 * 21 + 20)[0] < 0.0);
    }

    #[test]
    fn regions_cut_the_bounding_box_and_normals_survive_quantisation() {
        let positions: Vec<[f32; 3]> = (0..1000)
            .map(|i| [(i % 10) as f32, ((i / 10) % 10) as f32, (i / 100) as f32])
            .collect();
        let normals: Vec<[f32; 3]> = (0..1000).map(|_| [0.6, 0.0, 0.8]).collect();
        let g = SheenGeometry::from_mesh(&positions, &normals, 0.25);
        // Diagonal 9√3 ≈ 15.6, cells of 3.9: 3 a side.
        assert_eq!(g.regions(), 27);
        assert_eq!(g.region[0], 0);
        assert_eq!(usize::from(g.region[999]), 26);
        assert_ne!(g.region[0], g.region[999]);
        let n = g.normals[0].map(|c| f64::from(c) / 127.0);
        assert!((n[0] - 0.6).abs() < 0.005 && (n[2] - 0.8).abs() < 0.005);
        // However small the share, the regions stay within u16.
        let fine = SheenGeometry::from_mesh(&positions, &normals, 1e-6);
        assert!(fine.regions() <= usize::from(u16::MAX));
    }

    #[test]
    fn the_strength_runs_smoothly_between_the_regions_centres() {
        // A row of vertices along x from 0 to 9.9, cut into two cells of 5.05: the strength is 0.5 in the
        // first and 1 in the second; between their centres it runs linearly from one to the other, capped
        // at the vertex's own region's.
        let positions: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        let normals = vec![[0.0, 0.0, 1.0]; positions.len()];
        let geometry = SheenGeometry::from_mesh(&positions, &normals, 0.51);
        assert_eq!(geometry.regions(), 2);
        let side = 0.51 * 9.9;
        let model = |strength: Vec<f32>| SheenModel {
            light: [0.0, 0.0, 1.0],
            strength,
        };
        // Towards the weaker region the stronger one steps down; the weaker one is not raised.
        let smooth = model(vec![0.5, 1.0]);
        for (v, p) in positions.iter().enumerate() {
            let linear = 0.5 + 0.5 * (f64::from(p[0]) / side - 0.5).clamp(0.0, 1.0);
            let expected = if f64::from(p[0]) < side { 0.5 } else { linear };
            let k = f64::from(smooth.strength_at(&geometry, v));
            assert!(
                (k - expected).abs() <= 0.5 / 256.0 + 1e-6,
                "x {}: {k} against {expected}",
                p[0]
            );
        }
        // A region without a sheen stays without one, and lends no 0 to its neighbour's edge.
        let beside_none = model(vec![0.0, 1.0]);
        for (v, p) in positions.iter().enumerate() {
            let expected = if f64::from(p[0]) < side { 0.0 } else { 1.0 };
            assert_eq!(f64::from(beside_none.strength_at(&geometry, v)), expected);
        }
        // One region: its strength everywhere.
        let one = SheenGeometry::from_mesh(&positions, &normals, 10.0);
        let uniform = SheenModel {
            light: [0.0, 0.0, 1.0],
            strength: vec![0.3],
        };
        assert!((0..positions.len()).all(|v| (uniform.strength_at(&one, v) - 0.3).abs() < 1e-6));
    }

    #[test]
    fn a_lobe_seen_in_some_views_is_fitted_and_carried_into_all() {
        let (problem, geometry) = one_region();
        assert_eq!(geometry.regions(), 1);
        let view = &problem.views[0];
        let (rays, refl) = rays_and_mirrored(&geometry, view);
        // The light straight along the mean mirrored direction: every sample sees some of its lobe.
        let mut mean = [0.0; 3];
        for r in &refl {
            for a in 0..3 {
                mean[a] += r[a];
            }
        }
        let light = unit(mean);
        let truth: Vec<f32> = refl
            .iter()
            .map(|&r| (0.3 * lobe(r, light)) as f32)
            .collect();
        // The cues see the lobe only where it is over half its peak.
        let peak = truth.iter().cloned().fold(0.0f32, f32::max);
        let seen: Vec<f32> = truth
            .iter()
            .map(|&t| if t > 0.5 * peak { t } else { 0.0 })
            .collect();
        let sums = light_sums(&geometry, view, &rays, &seen, 1);
        // One sample in seven finds nearly the same light.
        let (sparse, _) = light_from_sums(light_sums(&geometry, view, &rays, &seen, 7)).unwrap();
        assert!(dot(sparse, light) > 0.9);
        let (found, concentration) = light_from_sums(sums).unwrap();
        assert!(dot(found, light) > 0.9, "{found:?} against {light:?}");
        assert!(concentration > CONCENTRATION[1], "{concentration}");
        let mut fit = SheenFit::new(&geometry, (light, concentration));
        fit.add_view(&geometry, view, &rays, &seen);
        let model = fit.model();
        assert!(
            model.strength[0] > 0.1 && model.strength[0] <= 0.3,
            "{:?}",
            model.strength
        );
        let mut g = seen.clone();
        let added = model.raise(&geometry, view, &rays, None, &mut g);
        assert!(added > 0.0);
        for ((&before, &after), &t) in seen.iter().zip(&g).zip(&truth) {
            // The model only adds, and where the cues saw nothing it now holds part of the lobe.
            assert!(after >= before);
            assert!(after <= t.max(before) + 1e-6);
        }
        let missed_before: f32 = truth.iter().zip(&seen).map(|(t, s)| t - s).sum();
        let missed_after: f32 = truth.iter().zip(&g).map(|(t, s)| (t - s).abs()).sum();
        assert!(
            missed_after < 0.6 * missed_before,
            "{missed_after} against {missed_before}"
        );
        // No specular seen: no lobe fitted, nothing added.
        let mut none = SheenFit::new(&geometry, (light, 1.0));
        none.add_view(&geometry, view, &rays, &vec![0.0; view.len()]);
        let mut g0 = vec![0.0; view.len()];
        assert_eq!(
            none.model().raise(&geometry, view, &rays, None, &mut g0),
            0.0
        );
        assert!(g0.iter().all(|&x| x == 0.0));
        assert_eq!(light_from_sums([0.0; 4]), None);
        // Mirrored directions that scatter: no trust in the light, no sheen.
        let mut scattered = SheenFit::new(&geometry, (light, 0.3));
        scattered.add_view(&geometry, view, &rays, &seen);
        assert!(scattered.model().strength.iter().all(|&k| k == 0.0));
    }

    #[test]
    fn the_ratio_cue_is_let_through_between_the_lobe_and_its_reach() {
        let (problem, geometry) = one_region();
        let view = &problem.views[0];
        let (rays, refl) = rays_and_mirrored(&geometry, view);
        let light = unit(refl[view.len() / 2]);
        let model = SheenModel {
            light,
            strength: vec![0.2],
        };
        let predicted: Vec<f32> = refl
            .iter()
            .map(|&r| (0.2 * lobe(r, light)) as f32)
            .collect();
        // A ratio cue of 0, of 1.5 times the lobe and of 10 times it, sample by sample in turn.
        let ratio: Vec<f32> = predicted
            .iter()
            .enumerate()
            .map(|(s, &m)| [0.0, 1.5 * m, 10.0 * m][s % 3])
            .collect();
        let mut with_ratio = vec![0.0; view.len()];
        let added = model.raise(&geometry, view, &rays, Some(&ratio), &mut with_ratio);
        let mut without = vec![0.0; view.len()];
        model.raise(&geometry, view, &rays, None, &mut without);
        for s in 0..view.len() {
            let m = predicted[s];
            let tol = 1e-6 * (1.0 + m);
            assert!((without[s] - m).abs() <= tol, "{} against {m}", without[s]);
            let expected = [m, 1.5 * m, RATIO_REACH * m][s % 3];
            assert!(
                (with_ratio[s] - expected).abs() <= tol,
                "sample {s}: {} against {expected}",
                with_ratio[s]
            );
        }
        let sum: f64 = with_ratio.iter().map(|&g| f64::from(g)).sum();
        assert!((added - sum).abs() <= 1e-6 * sum.max(1.0));
        // What the cues already hold is kept where it is more than the model's reach.
        let mut high = vec![1.0; view.len()];
        assert_eq!(
            model.raise(&geometry, view, &rays, Some(&ratio), &mut high),
            0.0
        );
        assert!(high.iter().all(|&g| g == 1.0));
    }

    #[test]
    fn a_specular_the_lobe_does_not_explain_gets_no_strength() {
        let (problem, geometry) = one_region();
        let view = &problem.views[0];
        let (rays, refl) = rays_and_mirrored(&geometry, view);
        let light = unit(refl[0]);
        // Speckle: every seventh sample, wherever the lobe is.
        let speckle: Vec<f32> = (0..view.len())
            .map(|s| if s % 7 == 0 { 0.2 } else { 0.0 })
            .collect();
        let mut fit = SheenFit::new(&geometry, (light, 1.0));
        fit.add_view(&geometry, view, &rays, &speckle);
        let [pg, pp, gg, _] = fit.sums[0];
        assert!(
            pg * pg / (pp * gg) < EXPLAINED[0],
            "R² {}",
            pg * pg / (pp * gg)
        );
        assert!(fit.model().strength.iter().all(|&k| k == 0.0));
    }
}
