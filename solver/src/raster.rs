//! The rasterizer `R_j` of DESIGN.md: for every pixel of one view, the visible triangle of the mesh, the
//! perspective-correct barycentric weights of the pixel centre in it, and its depth.
//!
//! How it works, and the decisions behind it:
//! - Vertices go to camera coordinates (`x_cam = R x_world + t`, COLMAP's world-to-camera pose) and through
//!   the camera's full model with distortion ([`Camera::project`](colmap_io::Camera::project)). Triangle edges are then drawn straight
//!   in the distorted pixel space. That is exact for PINHOLE / SIMPLE_PINHOLE (the undistorted dense
//!   workspace) and an approximation for distorted models: the true image of an edge is a curve, and the
//!   deviation is second order in the triangle's pixel size times the distortion's curvature, far below a
//!   pixel for any mesh whose triangles span a few pixels.
//! - A vertex that does not project (behind the camera, outside a model's domain) or lies at a depth
//!   `<= near` drops every triangle that uses it; triangles are not clipped against the near plane. This
//!   only matters for a mesh that passes through the camera, which a photogrammetry mesh seen from its own
//!   cameras does not. For distorted models a vertex also has to survive the round trip
//!   `unproject(project(p)) == p`: beyond the radius where a polynomial distortion folds back, COLMAP's
//!   formula would place far-off-axis points inside the image, and such ghost triangles are dropped.
//! - Depth is the camera-frame z (COLMAP's depth-map convention) for every model but EQUIRECTANGULAR, whose
//!   depth is the range `|x_cam|` (it images the whole sphere). Triangles of an EQUIRECTANGULAR view that
//!   straddle the ±180° seam (wider than half the image) are dropped.
//! - Coverage is decided in exact integer arithmetic on vertices snapped to 1/4096 px, with the top-left
//!   fill rule (pixel centres on an edge belong to the triangle for which that edge is a top or a left
//!   edge), so on a closed mesh each pixel centre inside the silhouette is covered by exactly one
//!   front face: no cracks, no double coverage.
//! - Barycentrics come from the same integer edge functions (so they are never negative at a covered pixel)
//!   and are made perspective-correct by weighting each with the inverse depth of its vertex.
//! - Back faces: a triangle is front-facing when its vertices appear counter-clockwise in the image as a
//!   person looks at it (x right, y down), i.e. when they are counter-clockwise seen from the camera. With
//!   COLMAP's camera frame (x right, y down, z forward, right-handed) that is exactly a triangle whose
//!   right-hand normal `(v1 - v0) × (v2 - v0)` points towards the camera: an outward-facing CCW triangle of
//!   a closed mesh seen from outside. Culling them is optional.
//! - Parallel over bands of rows with rayon; each pixel keeps the candidate of smallest (depth, triangle id),
//!   a total order, so the result does not depend on the number of threads or the processing order.

use std::ops::{Add, Mul, Sub};

use colmap_io::{Camera, CameraModel};
use rayon::prelude::*;

/// The triangle id of a pixel that sees no triangle.
pub const NO_HIT: u32 = u32::MAX;

/// Sub-pixel bits of the snapped vertex coordinates (1/4096 px): a snapped vertex is within 1.2e-4 px of the
/// projection, which keeps the reprojection of interpolated points within 1e-3 px.
const SUBPIXEL_BITS: u32 = 12;
/// One pixel in snapped units.
const SUBPIXEL: i64 = 1 << SUBPIXEL_BITS;
/// Half a pixel in snapped units (pixel centres sit at `i + 0.5`).
const HALF_PIXEL: i64 = SUBPIXEL / 2;
/// Triangles whose snapped vertices all lie within this many pixels of the origin use 64-bit edge
/// functions: with images of at most `MAX_IMAGE_SIDE` pixels every coordinate difference is below 2^30
/// units, every product below 2^60, so nothing overflows. Others use 128 bits.
const FAST_LIMIT_PX: i64 = 1 << 17;
/// Vertices projecting further than this from the origin are treated as not projectable (they are within
/// a hair of the camera plane); the 128-bit path stays exact up to here.
const MAX_COORD_PX: f64 = (1u64 << 40) as f64;
/// Largest image side the rasterizer accepts.
pub const MAX_IMAGE_SIDE: u64 = 1 << 17;
/// Largest image the rasterizer accepts, in pixels (its buffers take 16 bytes a pixel).
pub const MAX_IMAGE_PIXELS: u64 = 1 << 30;
/// Rows per band: the unit of parallel work and of triangle binning.
const BAND_ROWS: usize = 16;

/// What can be wrong with the rasterizer's input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RasterError {
    /// The camera fails [`Camera::validate`].
    #[error("{0}")]
    Camera(String),
    /// The image is larger than the rasterizer's buffers allow.
    #[error(
        "camera {camera_id}: image size {width}x{height} exceeds the rasterizer's limit of {MAX_IMAGE_SIDE} px a side and {MAX_IMAGE_PIXELS} pixels"
    )]
    ImageSize {
        /// The camera.
        camera_id: u32,
        /// Its width.
        width: u64,
        /// Its height.
        height: u64,
    },
    /// A face names a vertex the mesh (or attribute list) does not have.
    #[error("face {face} refers to vertex {index}, but there are only {count} vertices")]
    FaceIndex {
        /// The face's index.
        face: usize,
        /// The vertex index it names.
        index: u32,
        /// How many vertices (or attribute values) there are.
        count: usize,
    },
    /// A pixel names a triangle the face list does not have (the raster was made from another mesh).
    #[error("the raster refers to triangle {tri}, but the face list has only {count} faces")]
    TriangleIndex {
        /// The triangle id stored in the raster.
        tri: u32,
        /// How many faces were given.
        count: usize,
    },
}

/// Settings of [`raster_from_mesh`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RasterOptions {
    /// Triangles with a vertex at depth `<= near` (scene units) are dropped, not clipped. The default 0
    /// keeps everything strictly in front of the camera.
    pub near: f64,
    /// Skip triangles whose right-hand normal points away from the camera. Off by default: an open mesh
    /// seen from behind still hides what lies beyond it.
    pub cull_back_faces: bool,
}

impl Default for RasterOptions {
    fn default() -> Self {
        RasterOptions {
            near: 0.0,
            cull_back_faces: false,
        }
    }
}

/// Per-pixel visibility of one view, row-major, top row first; pixel `(i, j)` (column, row) is at index
/// `j * width + i` and its centre at `(i + 0.5, j + 0.5)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The visible triangle (index into the face list), [`NO_HIT`] where no triangle is seen.
    pub tri: Vec<u32>,
    /// Perspective-correct weights of the triangle's vertices 1 and 2 at the pixel centre; vertex 0 has
    /// `1 - w1 - w2`. `[0, 0]` where no triangle is seen.
    pub bary: Vec<[f32; 2]>,
    /// Depth of the visible point (camera z; range for EQUIRECTANGULAR), `+inf` where no triangle is seen.
    pub depth: Vec<f32>,
}

impl Raster {
    /// The mask Ω of pixels that see the mesh.
    pub fn coverage(&self) -> Vec<bool> {
        self.tri.iter().map(|&t| t != NO_HIT).collect()
    }

    /// How many pixels see the mesh.
    pub fn covered_count(&self) -> usize {
        self.tri.iter().filter(|&&t| t != NO_HIT).count()
    }

    /// The visible triangle and the weights `[w0, w1, w2]` of its vertices at a pixel index, `None` where no
    /// triangle is seen or the index is outside the image.
    pub fn weights_at(&self, pixel: usize) -> Option<(u32, [f32; 3])> {
        let tri = *self.tri.get(pixel)?;
        if tri == NO_HIT {
            return None;
        }
        let [w1, w2] = *self.bary.get(pixel)?;
        Some((tri, [1.0 - w1 - w2, w1, w2]))
    }

    /// `Σ_v w_v attr_v` at one pixel index; `None` where no triangle is seen or an index does not fit
    /// `faces` / `attr`.
    pub fn interpolate_at(
        &self,
        pixel: usize,
        attr: &[[f32; 3]],
        faces: &[[u32; 3]],
    ) -> Option<[f32; 3]> {
        let (tri, w) = self.weights_at(pixel)?;
        let face = faces.get(tri as usize)?;
        let mut out = [0.0f32; 3];
        for (wk, &vk) in w.iter().zip(face) {
            let a = attr.get(vk as usize)?;
            for c in 0..3 {
                out[c] += wk * a[c];
            }
        }
        Some(out)
    }

    /// The image `R(attr)` of a per-vertex attribute: `Σ_v w_v attr_v` at every pixel, `[0, 0, 0]` where no
    /// triangle is seen (use [`Raster::coverage`] to tell those apart). `faces` must be the face list the
    /// raster was made from and `attr` hold one value per vertex.
    pub fn interpolate(
        &self,
        attr: &[[f32; 3]],
        faces: &[[u32; 3]],
    ) -> Result<Vec<[f32; 3]>, RasterError> {
        check_faces(faces, attr.len())?;
        if let Some(&tri) = self
            .tri
            .par_iter()
            .find_any(|&&t| t != NO_HIT && t as usize >= faces.len())
        {
            return Err(RasterError::TriangleIndex {
                tri,
                count: faces.len(),
            });
        }
        Ok((0..self.tri.len())
            .into_par_iter()
            .map(|p| self.interpolate_at(p, attr, faces).unwrap_or([0.0; 3]))
            .collect())
    }
}

/// Rasterizes a triangle mesh into one view.
///
/// `camera` is the view's camera (any COLMAP model, distortion included); `rotation` and `translation` its
/// `cam_from_world` pose (`x_cam = rotation · x_world + translation`); `faces` index `vertices`. Errors on an
/// invalid camera, an image beyond [`MAX_IMAGE_SIDE`] / [`MAX_IMAGE_PIXELS`], or a face naming a vertex that
/// does not exist; triangles that cannot be drawn (see the module documentation) are skipped.
pub fn raster_from_mesh(
    camera: &Camera,
    rotation: &[[f64; 3]; 3],
    translation: &[f64; 3],
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    options: &RasterOptions,
) -> Result<Raster, RasterError> {
    camera.validate().map_err(RasterError::Camera)?;
    let (width, height) = (camera.width, camera.height);
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE || width * height > MAX_IMAGE_PIXELS {
        return Err(RasterError::ImageSize {
            camera_id: camera.camera_id,
            width,
            height,
        });
    }
    check_faces(faces, vertices.len())?;

    let range_depth = camera.model == CameraModel::Equirectangular;
    // Models whose projection is a plain linear map of x/z cannot fold; the others get the round trip.
    let check_round_trip = !matches!(
        camera.model,
        CameraModel::SimplePinhole | CameraModel::Pinhole | CameraModel::Equirectangular
    );
    let screen: Vec<ScreenVertex> = vertices
        .par_iter()
        .map(|v| {
            screen_vertex(
                camera,
                rotation,
                translation,
                *v,
                options.near,
                range_depth,
                check_round_trip,
            )
            .unwrap_or(ScreenVertex::INVALID)
        })
        .collect();

    let frame = Frame {
        width: width as i64,
        height: height as i64,
        cull_back_faces: options.cull_back_faces,
        seam_width: range_depth.then_some(width as i64 * SUBPIXEL / 2),
    };
    Ok(raster_from_screen(&frame, &screen, faces))
}

/// Errors on the first face naming a vertex `>= count`.
fn check_faces(faces: &[[u32; 3]], count: usize) -> Result<(), RasterError> {
    let bad = faces
        .par_iter()
        .position_first(|f| f.iter().any(|&i| i as usize >= count));
    match bad {
        None => Ok(()),
        Some(face) => {
            let index = faces[face]
                .iter()
                .copied()
                .find(|&i| i as usize >= count)
                .unwrap_or(u32::MAX);
            Err(RasterError::FaceIndex { face, index, count })
        }
    }
}

/// A vertex in the image: snapped pixel coordinates (units of 1/4096 px) and depth; `depth` is NaN for a
/// vertex that cannot be drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ScreenVertex {
    x: i64,
    y: i64,
    depth: f64,
}

impl ScreenVertex {
    const INVALID: ScreenVertex = ScreenVertex {
        x: 0,
        y: 0,
        depth: f64::NAN,
    };

    fn is_valid(&self) -> bool {
        !self.depth.is_nan()
    }
}

/// Camera coordinates, depth test, projection and snapping of one vertex; `None` when it cannot be drawn.
fn screen_vertex(
    camera: &Camera,
    r: &[[f64; 3]; 3],
    t: &[f64; 3],
    v: [f32; 3],
    near: f64,
    range_depth: bool,
    check_round_trip: bool,
) -> Option<ScreenVertex> {
    let w = [v[0] as f64, v[1] as f64, v[2] as f64];
    let c: [f64; 3] =
        std::array::from_fn(|i| r[i][0] * w[0] + r[i][1] * w[1] + r[i][2] * w[2] + t[i]);
    let depth = if range_depth {
        (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
    } else {
        c[2]
    };
    // Written so that a NaN depth fails too.
    if !(depth > near && depth.is_finite()) {
        return None;
    }
    let px = camera.project(c)?;
    if !(px[0].abs() <= MAX_COORD_PX && px[1].abs() <= MAX_COORD_PX) {
        return None;
    }
    if check_round_trip {
        let ray = camera.unproject(px)?;
        let m = [c[0] / c[2], c[1] / c[2]];
        let tol = 1e-6 * (1.0 + m[0].hypot(m[1]));
        // Written so that a NaN miss fails too.
        let round_trips = (ray[0] - m[0]).hypot(ray[1] - m[1]) <= tol;
        if !round_trips {
            return None;
        }
    }
    let s = SUBPIXEL as f64;
    Some(ScreenVertex {
        x: (px[0] * s).round() as i64,
        y: (px[1] * s).round() as i64,
        depth,
    })
}

/// The image a triangle list is drawn into.
#[derive(Debug, Clone, Copy)]
struct Frame {
    width: i64,
    height: i64,
    cull_back_faces: bool,
    /// For EQUIRECTANGULAR: triangles wider than this (snapped units) straddle the seam and are dropped.
    seam_width: Option<i64>,
}

/// One triangle ready to draw: vertices reordered so that the edge functions are positive inside.
#[derive(Debug, Clone, Copy)]
struct TriSetup {
    /// Snapped vertices, in the drawing order.
    v: [[i64; 2]; 3],
    /// `corner[k]`: which corner of the face (0, 1, 2) drawing vertex `k` is.
    corner: [usize; 3],
    /// `1 / (2·area · depth_k)` per drawing vertex: turns an edge value into `λ_k / z_k`.
    inv_area_depth: [f64; 3],
    /// Pixel columns whose centre may be inside, inclusive, clipped to the image.
    cols: (i64, i64),
    /// Pixel rows whose centre may be inside, inclusive, clipped to the image.
    rows: (i64, i64),
    /// Needs 128-bit edge functions.
    wide: bool,
}

/// The first pixel index whose centre is at or after snapped coordinate `lo`, and the last whose centre
/// is at or before `hi`.
fn pixel_span(lo: i64, hi: i64) -> (i64, i64) {
    // Centre of pixel i: i·S + S/2. First i with centre >= lo: ceil((lo - S/2) / S).
    let first = (lo - HALF_PIXEL + SUBPIXEL - 1).div_euclid(SUBPIXEL);
    let last = (hi - HALF_PIXEL).div_euclid(SUBPIXEL);
    (first, last)
}

/// Culling, orientation and bounding box of face `face`; `None` when nothing of it is drawn.
fn tri_setup(face: &[u32; 3], screen: &[ScreenVertex], frame: &Frame) -> Option<TriSetup> {
    let s = [
        *screen.get(face[0] as usize)?,
        *screen.get(face[1] as usize)?,
        *screen.get(face[2] as usize)?,
    ];
    if !s.iter().all(ScreenVertex::is_valid) {
        return None;
    }
    let p = s.map(|v| [v.x, v.y]);
    // Twice the signed area in pixel coordinates (x right, y down): negative for a triangle that appears
    // counter-clockwise to a viewer of the image, i.e. a front face (module documentation).
    let area = (p[1][0] - p[0][0]) as i128 * (p[2][1] - p[0][1]) as i128
        - (p[1][1] - p[0][1]) as i128 * (p[2][0] - p[0][0]) as i128;
    if area == 0 || (frame.cull_back_faces && area > 0) {
        return None;
    }
    let corner = if area > 0 { [0, 1, 2] } else { [0, 2, 1] };
    let area = area.abs() as f64;
    let v = corner.map(|k| p[k]);
    let xmin = v.iter().map(|q| q[0]).min()?;
    let xmax = v.iter().map(|q| q[0]).max()?;
    let ymin = v.iter().map(|q| q[1]).min()?;
    let ymax = v.iter().map(|q| q[1]).max()?;
    if let Some(seam) = frame.seam_width {
        if xmax - xmin > seam {
            return None;
        }
    }
    let (c0, c1) = pixel_span(xmin, xmax);
    let (r0, r1) = pixel_span(ymin, ymax);
    let cols = (c0.max(0), c1.min(frame.width - 1));
    let rows = (r0.max(0), r1.min(frame.height - 1));
    if cols.0 > cols.1 || rows.0 > rows.1 {
        return None;
    }
    let limit = FAST_LIMIT_PX * SUBPIXEL;
    let wide = v.iter().any(|q| q[0].abs() > limit || q[1].abs() > limit);
    Some(TriSetup {
        v,
        corner,
        inv_area_depth: corner.map(|k| 1.0 / (area * s[k].depth)),
        cols,
        rows,
        wide,
    })
}

/// The integer type of the edge functions: `i64` for ordinary triangles, `i128` for huge ones.
trait EdgeInt:
    Copy + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self>
{
    fn from_i64(v: i64) -> Self;
    fn to_f64(self) -> f64;
}

impl EdgeInt for i64 {
    fn from_i64(v: i64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl EdgeInt for i128 {
    fn from_i64(v: i64) -> Self {
        v as i128
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
}

/// Calls `f(column, row, [e0, e1, e2])` for every pixel of rows `row_lo..=row_hi` whose centre the triangle
/// covers under the top-left rule; `e_k` is the edge function opposite drawing vertex `k`, proportional to
/// its screen-space barycentric weight (`e0 + e1 + e2 = 2·area`).
fn for_each_covered<T: EdgeInt>(
    s: &TriSetup,
    row_lo: i64,
    row_hi: i64,
    mut f: impl FnMut(i64, i64, [f64; 3]),
) {
    let t = T::from_i64;
    let px0 = s.cols.0 * SUBPIXEL + HALF_PIXEL;
    let py0 = row_lo * SUBPIXEL + HALF_PIXEL;
    let mut row_start = [t(0); 3];
    let mut step_x = [t(0); 3];
    let mut step_y = [t(0); 3];
    let mut bias = [t(0); 3];
    for k in 0..3 {
        let a = s.v[(k + 1) % 3];
        let b = s.v[(k + 2) % 3];
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        // e(p) = (b - a) × (p - a): positive on the inside of a positively oriented triangle.
        row_start[k] = t(dx) * (t(py0) - t(a[1])) - t(dy) * (t(px0) - t(a[0]));
        step_x[k] = t(0) - t(dy) * t(SUBPIXEL);
        step_y[k] = t(dx) * t(SUBPIXEL);
        // Top-left rule: a centre exactly on the edge counts only for a top edge (horizontal, interior
        // below: dx > 0) or a left edge (interior to the right: dy < 0). It is the same as pushing the
        // centre an infinitesimal step down and a smaller one right, so for any two triangles sharing the
        // edge, and any fan around a shared vertex, exactly one triangle takes the centre.
        let top_left = dx > 0 || (dx == 0 && dy < 0);
        bias[k] = if top_left { t(0) } else { t(-1) };
    }
    let zero = t(0);
    for row in row_lo..=row_hi {
        let mut e = row_start;
        let mut entered = false;
        for col in s.cols.0..=s.cols.1 {
            if e[0] + bias[0] >= zero && e[1] + bias[1] >= zero && e[2] + bias[2] >= zero {
                entered = true;
                f(col, row, [e[0].to_f64(), e[1].to_f64(), e[2].to_f64()]);
            } else if entered {
                // A triangle is convex: its covered centres in a row are contiguous.
                break;
            }
            for k in 0..3 {
                e[k] = e[k] + step_x[k];
            }
        }
        for k in 0..3 {
            row_start[k] = row_start[k] + step_y[k];
        }
    }
}

/// Both integer paths behind one call.
fn covered_pixels(s: &TriSetup, row_lo: i64, row_hi: i64, f: impl FnMut(i64, i64, [f64; 3])) {
    if s.wide {
        for_each_covered::<i128>(s, row_lo, row_hi, f);
    } else {
        for_each_covered::<i64>(s, row_lo, row_hi, f);
    }
}

/// Bins the drawable triangles to bands of rows and draws the bands in parallel.
fn raster_from_screen(frame: &Frame, screen: &[ScreenVertex], faces: &[[u32; 3]]) -> Raster {
    let width = frame.width as usize;
    let height = frame.height as usize;
    let n_bands = height.div_ceil(BAND_ROWS);

    // Row range of every drawable triangle, as band indices (empty when not drawn).
    let band_spans: Vec<(u32, u32)> = faces
        .par_iter()
        .map(|f| match tri_setup(f, screen, frame) {
            Some(s) => (
                (s.rows.0 as usize / BAND_ROWS) as u32,
                (s.rows.1 as usize / BAND_ROWS) as u32 + 1,
            ),
            None => (0, 0),
        })
        .collect();
    // Counting sort into bins, triangle ids ascending within each.
    let mut offsets = vec![0usize; n_bands + 1];
    for &(b0, b1) in &band_spans {
        for b in b0..b1 {
            offsets[b as usize + 1] += 1;
        }
    }
    for b in 0..n_bands {
        offsets[b + 1] += offsets[b];
    }
    let mut fill = offsets.clone();
    let mut binned = vec![0u32; offsets[n_bands]];
    for (id, &(b0, b1)) in band_spans.iter().enumerate() {
        for b in b0..b1 {
            binned[fill[b as usize]] = id as u32;
            fill[b as usize] += 1;
        }
    }
    drop(band_spans);

    let mut tri = vec![NO_HIT; width * height];
    let mut bary = vec![[0.0f32; 2]; width * height];
    let mut depth = vec![f32::INFINITY; width * height];
    let chunk = BAND_ROWS * width;
    tri.par_chunks_mut(chunk)
        .zip(bary.par_chunks_mut(chunk))
        .zip(depth.par_chunks_mut(chunk))
        .enumerate()
        .for_each(|(band, ((tri, bary), depth))| {
            let y0 = (band * BAND_ROWS) as i64;
            let y1 = y0 + (tri.len() / width) as i64 - 1;
            for &id in &binned[offsets[band]..offsets[band + 1]] {
                let Some(s) = tri_setup(&faces[id as usize], screen, frame) else {
                    continue;
                };
                let (lo, hi) = (s.rows.0.max(y0), s.rows.1.min(y1));
                covered_pixels(&s, lo, hi, |col, row, e| {
                    let q = [
                        e[0] * s.inv_area_depth[0],
                        e[1] * s.inv_area_depth[1],
                        e[2] * s.inv_area_depth[2],
                    ];
                    let inv_depth = q[0] + q[1] + q[2];
                    let d = (1.0 / inv_depth) as f32;
                    let idx = (row - y0) as usize * width + col as usize;
                    if d < depth[idx] || (d == depth[idx] && id < tri[idx]) {
                        depth[idx] = d;
                        tri[idx] = id;
                        let mut w = [0.0f64; 3];
                        for k in 0..3 {
                            w[s.corner[k]] = q[k] / inv_depth;
                        }
                        bary[idx] = [w[1] as f32, w[2] as f32];
                    }
                });
            }
        });
    Raster {
        width: width as u32,
        height: height as u32,
        tri,
        bary,
        depth,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use proptest::prelude::*;

    const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    fn pinhole(width: u64, height: u64, f: f64) -> Camera {
        Camera {
            camera_id: 1,
            model: CameraModel::Pinhole,
            width,
            height,
            params: vec![
                f,
                f * 1.01,
                width as f64 / 2.0 + 0.3,
                height as f64 / 2.0 - 0.2,
            ],
        }
    }

    fn opencv(width: u64, height: u64, f: f64) -> Camera {
        Camera {
            camera_id: 2,
            model: CameraModel::OpenCv,
            width,
            height,
            params: vec![
                f,
                f,
                width as f64 / 2.0,
                height as f64 / 2.0,
                -0.08,
                0.01,
                0.001,
                -0.0005,
            ],
        }
    }

    /// The camera-frame point at depth `z` that projects to `pixel` (pinhole only).
    fn point_at_pixel(cam: &Camera, pixel: [f64; 2], z: f64) -> [f32; 3] {
        let p = &cam.params;
        [
            ((pixel[0] - p[2]) / p[0] * z) as f32,
            ((pixel[1] - p[3]) / p[1] * z) as f32,
            z as f32,
        ]
    }

    fn rotation_about(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let [x, y, z] = axis.map(|a| a / n);
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    }

    fn apply(r: &[[f64; 3]; 3], t: &[f64; 3], v: [f32; 3]) -> [f64; 3] {
        let w = v.map(|a| a as f64);
        std::array::from_fn(|i| r[i][0] * w[0] + r[i][1] * w[1] + r[i][2] * w[2] + t[i])
    }

    fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }

    fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    /// Reorders every face of a mesh that is star-shaped about the origin so that its right-hand normal
    /// points outwards (CCW seen from outside).
    fn orient_outwards(v: &[[f32; 3]], faces: &mut [[u32; 3]]) {
        for f in faces.iter_mut() {
            let p = f.map(|i| v[i as usize].map(|a| a as f64));
            let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let c = [0, 1, 2].map(|k| p[0][k] + p[1][k] + p[2][k]);
            if dot(n, c) < 0.0 {
                f.swap(1, 2);
            }
        }
    }

    use crate::test_scene::icosphere;

    /// The cube [-1, 1]^3 as 12 triangles, outward CCW.
    fn cube() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let v: Vec<[f32; 3]> = (0..8)
            .map(|i| {
                [
                    (i & 1) as f32 * 2.0 - 1.0,
                    ((i >> 1) & 1) as f32 * 2.0 - 1.0,
                    ((i >> 2) & 1) as f32 * 2.0 - 1.0,
                ]
            })
            .collect();
        let quads = [
            [0, 1, 3, 2],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 3, 7, 6],
            [0, 2, 6, 4],
            [1, 3, 7, 5],
        ];
        let mut faces = Vec::new();
        for q in quads {
            faces.push([q[0], q[1], q[2]]);
            faces.push([q[0], q[2], q[3]]);
        }
        orient_outwards(&v, &mut faces);
        (v, faces)
    }

    fn screen_of(
        cam: &Camera,
        r: &[[f64; 3]; 3],
        t: &[f64; 3],
        v: &[[f32; 3]],
        near: f64,
    ) -> Vec<ScreenVertex> {
        let range = cam.model == CameraModel::Equirectangular;
        let check = !matches!(cam.model, CameraModel::Pinhole | CameraModel::SimplePinhole);
        v.iter()
            .map(|&p| {
                screen_vertex(cam, r, t, p, near, range, check && !range)
                    .unwrap_or(ScreenVertex::INVALID)
            })
            .collect()
    }

    fn frame_of(cam: &Camera, cull: bool) -> Frame {
        Frame {
            width: cam.width as i64,
            height: cam.height as i64,
            cull_back_faces: cull,
            seam_width: None,
        }
    }

    /// For every pixel, how many triangles' coverage test takes its centre.
    fn coverage_counts(frame: &Frame, screen: &[ScreenVertex], faces: &[[u32; 3]]) -> Vec<u32> {
        let mut counts = vec![0u32; (frame.width * frame.height) as usize];
        for f in faces {
            if let Some(s) = tri_setup(f, screen, frame) {
                covered_pixels(&s, s.rows.0, s.rows.1, |c, r, _| {
                    counts[(r * frame.width + c) as usize] += 1;
                });
            }
        }
        counts
    }

    /// Convex hull by monotone chain, interior to the left of each edge.
    fn convex_hull(mut p: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
        p.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let turn = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
            (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        };
        let mut hull: Vec<[f64; 2]> = Vec::new();
        for pass in 0..2 {
            let start = hull.len();
            let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
                Box::new(p.iter())
            } else {
                Box::new(p.iter().rev())
            };
            for &q in iter {
                while hull.len() >= start + 2
                    && turn(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
                {
                    hull.pop();
                }
                hull.push(q);
            }
            hull.pop();
        }
        hull
    }

    /// Signed distance of `q` to the boundary of a convex polygon from `convex_hull` (positive inside).
    fn hull_distance(hull: &[[f64; 2]], q: [f64; 2]) -> f64 {
        let mut d = f64::INFINITY;
        for k in 0..hull.len() {
            let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len = ex.hypot(ey);
            d = d.min((ex * (q[1] - a[1]) - ey * (q[0] - a[0])) / len);
        }
        d
    }

    /// Renders a convex closed mesh and checks, pixel by pixel against the exact silhouette (the convex
    /// hull of the projected vertices), that front faces cover every centre inside exactly once, none
    /// outside, and that the raster agrees.
    fn check_closed_convex(
        cam: &Camera,
        r: &[[f64; 3]; 3],
        t: &[f64; 3],
        v: &[[f32; 3]],
        faces: &[[u32; 3]],
    ) {
        let screen = screen_of(cam, r, t, v, 0.0);
        let frame = frame_of(cam, true);
        let counts = coverage_counts(&frame, &screen, faces);
        let hull = convex_hull(
            v.iter()
                .map(|&p| cam.project(apply(r, t, p)).unwrap())
                .collect(),
        );
        let mut inside = 0;
        for (idx, &n) in counts.iter().enumerate() {
            let (col, row) = (idx as i64 % frame.width, idx as i64 / frame.width);
            let d = hull_distance(&hull, [col as f64 + 0.5, row as f64 + 0.5]);
            assert!(n <= 1, "pixel ({col}, {row}) covered {n} times");
            if d > 1e-3 {
                inside += 1;
                assert_eq!(
                    n, 1,
                    "hole at pixel ({col}, {row}), {d} px inside the silhouette"
                );
            } else if d < -1e-3 {
                assert_eq!(
                    n, 0,
                    "pixel ({col}, {row}) outside the silhouette is covered"
                );
            }
        }
        assert!(
            inside > 100,
            "the silhouette should cover many pixels, got {inside}"
        );
        for cull in [true, false] {
            let opts = RasterOptions {
                near: 0.0,
                cull_back_faces: cull,
            };
            let raster = raster_from_mesh(cam, r, t, v, faces, &opts).unwrap();
            for (idx, &n) in counts.iter().enumerate() {
                assert_eq!(
                    raster.tri[idx] != NO_HIT,
                    n == 1,
                    "raster and coverage differ at {idx} (cull {cull})"
                );
            }
            // Whatever the culling, the visible triangle is a front face.
            for &id in raster.tri.iter().filter(|&&id| id != NO_HIT) {
                let p = faces[id as usize].map(|i| apply(r, t, v[i as usize]));
                let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
                assert!(dot(n, p[0]) < 0.0, "triangle {id} seen from behind");
            }
        }
    }

    #[test]
    fn closed_meshes_are_covered_exactly_once() {
        let cam = pinhole(160, 120, 150.0);
        let (v, faces) = icosphere(3);
        for (axis, angle, t) in [
            ([0.0, 1.0, 0.0], 0.0, [0.0, 0.0, 4.0]),
            ([1.0, 2.0, 0.5], 0.7, [0.3, -0.2, 3.5]),
            ([0.2, -1.0, 0.3], 2.1, [-0.9, 0.4, 5.0]),
        ] {
            check_closed_convex(&cam, &rotation_about(axis, angle), &t, &v, &faces);
        }
        let (v, faces) = cube();
        for (axis, angle, t) in [
            ([0.0, 1.0, 0.0], 0.0, [0.0, 0.0, 5.0]),
            ([1.0, 1.0, 0.0], 0.6, [0.2, 0.1, 5.0]),
            ([0.3, 1.0, -0.4], 1.3, [-1.0, 0.5, 6.0]),
        ] {
            check_closed_convex(&cam, &rotation_about(axis, angle), &t, &v, &faces);
        }
    }

    #[test]
    fn closed_mesh_through_distortion_has_no_cracks_or_overlaps() {
        // Straight edges in distorted pixel space still share their snapped endpoints, so the fill rule
        // holds whatever the model. The silhouette is no longer a known polygon: check counts only, and
        // that no pixel inside the covered region is left empty (holes would show as empty pixels whose
        // four neighbours are covered).
        let cam = opencv(160, 120, 150.0);
        let (v, faces) = icosphere(3);
        let r = rotation_about([1.0, 0.5, 0.2], 0.9);
        let t = [0.2, 0.1, 3.0];
        let screen = screen_of(&cam, &r, &t, &v, 0.0);
        let frame = frame_of(&cam, true);
        let counts = coverage_counts(&frame, &screen, &faces);
        assert!(counts.iter().all(|&n| n <= 1));
        let w = frame.width as usize;
        let mut covered = 0;
        for row in 1..frame.height as usize - 1 {
            for col in 1..w - 1 {
                let i = row * w + col;
                covered += counts[i];
                let neighbours = [i - 1, i + 1, i - w, i + w]
                    .iter()
                    .filter(|&&j| counts[j] == 1)
                    .count();
                assert!(
                    !(counts[i] == 0 && neighbours == 4),
                    "hole at ({col}, {row})"
                );
            }
        }
        assert!(covered > 3000);
    }

    #[test]
    fn split_square_through_pixel_centres_is_covered_once() {
        // Corners and the diagonal run exactly through pixel centres: the worst case for the edge rule.
        let cam = pinhole(16, 16, 20.0);
        let corners = [[2.5, 2.5], [10.5, 2.5], [10.5, 10.5], [2.5, 10.5]];
        let v: Vec<[f32; 3]> = corners
            .iter()
            .map(|&c| point_at_pixel(&cam, c, 2.0))
            .collect();
        for faces in [
            vec![[0, 1, 2], [0, 2, 3]],
            vec![[0, 1, 3], [1, 2, 3]],
            vec![[0, 2, 1], [0, 3, 2]],
        ] {
            let screen = screen_of(&cam, &IDENTITY, &[0.0; 3], &v, 0.0);
            let frame = frame_of(&cam, false);
            let counts = coverage_counts(&frame, &screen, &faces);
            for row in 0..16 {
                for col in 0..16 {
                    // Top-left rule: the top and left sides are in, the bottom and right sides out.
                    let expect = u32::from((2..10).contains(&col) && (2..10).contains(&row));
                    assert_eq!(
                        counts[row * 16 + col],
                        expect,
                        "pixel ({col}, {row}) for faces {faces:?}"
                    );
                }
            }
        }
        // A 2x2 grid of such squares sharing edges and a centre vertex: every centre in [2.5, 12.5)² once.
        let mut v = Vec::new();
        for j in 0..3 {
            for i in 0..3 {
                v.push(point_at_pixel(
                    &cam,
                    [2.5 + 5.0 * i as f64, 2.5 + 5.0 * j as f64],
                    2.0,
                ));
            }
        }
        let mut faces = Vec::new();
        for j in 0..2u32 {
            for i in 0..2u32 {
                let a = j * 3 + i;
                if (i + j) % 2 == 0 {
                    faces.extend([[a, a + 1, a + 4], [a, a + 4, a + 3]]);
                } else {
                    faces.extend([[a, a + 1, a + 3], [a + 1, a + 4, a + 3]]);
                }
            }
        }
        let screen = screen_of(&cam, &IDENTITY, &[0.0; 3], &v, 0.0);
        let counts = coverage_counts(&frame_of(&cam, false), &screen, &faces);
        for row in 0..16 {
            for col in 0..16 {
                let expect = u32::from((2..12).contains(&col) && (2..12).contains(&row));
                assert_eq!(counts[row * 16 + col], expect, "grid pixel ({col}, {row})");
            }
        }
    }

    fn triangle_in_view(cam: &Camera, px: [[f64; 2]; 3], z: [f64; 3]) -> Vec<[f32; 3]> {
        (0..3).map(|k| point_at_pixel(cam, px[k], z[k])).collect()
    }

    /// Whether some pixel centre `(i + 0.5, j + 0.5)` of a `size`×`size` image lies at least `margin`
    /// pixels inside every edge of the triangle `px`.
    fn holds_a_pixel_centre(px: [[f64; 2]; 3], size: u32, margin: f64) -> bool {
        let inside = |c: [f64; 2]| {
            let area2 = (px[1][0] - px[0][0]) * (px[2][1] - px[0][1])
                - (px[1][1] - px[0][1]) * (px[2][0] - px[0][0]);
            (0..3).all(|e| {
                let (a, b) = (px[e], px[(e + 1) % 3]);
                let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
                let side = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
                len > 0.0 && side * area2.signum() / len >= margin
            })
        };
        (0..size * size).any(|idx| inside([(idx % size) as f64 + 0.5, (idx / size) as f64 + 0.5]))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Covered centres are exactly those inside the projected triangle (up to the snapping, 1.2e-4 px),
        /// and the count matches the analytic area within the perimeter.
        #[test]
        fn single_triangle_coverage_matches_the_triangle(
            px in proptest::array::uniform3(proptest::array::uniform2(-10.0f64..90.0)),
            z in proptest::array::uniform3(1.0f64..5.0),
        ) {
            let cam = pinhole(80, 64, 70.0);
            let area2 = (px[1][0] - px[0][0]) * (px[2][1] - px[0][1]) - (px[1][1] - px[0][1]) * (px[2][0] - px[0][0]);
            prop_assume!(area2.abs() > 1.0);
            let v = triangle_in_view(&cam, px, z);
            let faces = [[0u32, 1, 2]];
            let raster = raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &v, &faces, &RasterOptions::default()).unwrap();
            // The exact projections of the f32 vertices.
            let q: Vec<[f64; 2]> = v.iter().map(|&p| cam.project(p.map(|a| a as f64)).unwrap()).collect();
            let hull = convex_hull(q.clone());
            let mut count = 0usize;
            for (idx, &t) in raster.tri.iter().enumerate() {
                let c = [(idx % 80) as f64 + 0.5, (idx / 80) as f64 + 0.5];
                let d = hull_distance(&hull, c);
                if d > 1e-3 { prop_assert_eq!(t, 0); }
                if d < -1e-3 { prop_assert_eq!(t, NO_HIT); }
                count += usize::from(t == 0);
            }
            // Area clipped to the image is awkward; compare only when the triangle lies inside it.
            let inside_image = q.iter().all(|p| p[0] >= 0.0 && p[0] <= 80.0 && p[1] >= 0.0 && p[1] <= 64.0);
            if inside_image {
                let area = 0.5 * ((q[1][0] - q[0][0]) * (q[2][1] - q[0][1]) - (q[1][1] - q[0][1]) * (q[2][0] - q[0][0])).abs();
                let perimeter: f64 = (0..3).map(|k| (q[(k + 1) % 3][0] - q[k][0]).hypot(q[(k + 1) % 3][1] - q[k][1])).sum();
                prop_assert!((count as f64 - area).abs() <= perimeter / 2.0 + 2.0, "count {} area {}", count, area);
            }
        }

        /// The perspective-correct weights put the interpolated world point on the pixel centre's ray.
        #[test]
        fn barycentrics_reproduce_the_point(
            px in proptest::array::uniform3(proptest::array::uniform2(0.0f64..64.0)),
            z in proptest::array::uniform3(0.5f64..8.0),
            angle in -3.0f64..3.0,
        ) {
            let cam = pinhole(64, 64, 60.0);
            let area2 = (px[1][0] - px[0][0]) * (px[2][1] - px[0][1]) - (px[1][1] - px[0][1]) * (px[2][0] - px[0][0]);
            prop_assume!(area2.abs() > 4.0);
            // A sliver of that area can still miss every pixel centre: only triangles that hold one (a
            // hundredth of a pixel inside every edge) must cover a pixel.
            prop_assume!(holds_a_pixel_centre(px, 64, 0.01));
            // Build the triangle in camera coordinates, then move it to a world frame with a real pose.
            let r = rotation_about([0.3, -0.4, 1.0], angle);
            let t = [0.5, -1.0, 2.0];
            let cam_pts = triangle_in_view(&cam, px, z);
            // world = Rᵀ (cam - t)
            let world: Vec<[f32; 3]> = cam_pts
                .iter()
                .map(|p| {
                    let d = [p[0] as f64 - t[0], p[1] as f64 - t[1], p[2] as f64 - t[2]];
                    std::array::from_fn(|i| (r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2]) as f32)
                })
                .collect();
            let faces = [[0u32, 1, 2]];
            let raster = raster_from_mesh(&cam, &r, &t, &world, &faces, &RasterOptions::default()).unwrap();
            prop_assert!(raster.covered_count() > 0);
            let mut worst = 0.0f64;
            for idx in 0..raster.tri.len() {
                let Some((_, w)) = raster.weights_at(idx) else { continue };
                prop_assert!(w.iter().all(|&x| (-1e-6..=1.0 + 1e-6).contains(&x)), "weights {:?}", w);
                let p: [f64; 3] = std::array::from_fn(|i| (0..3).map(|k| w[k] as f64 * world[k][i] as f64).sum());
                // The f64 point, not one rounded to f32.
                let c: [f64; 3] = std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i]);
                let q = cam.project(c).unwrap();
                let centre = [(idx % 64) as f64 + 0.5, (idx / 64) as f64 + 0.5];
                worst = worst.max((q[0] - centre[0]).hypot(q[1] - centre[1]));
                prop_assert!((raster.depth[idx] as f64 - c[2]).abs() < 1e-5 * c[2], "depth {} vs {}", raster.depth[idx], c[2]);
            }
            prop_assert!(worst < 1e-3, "reprojection error {} px", worst);
        }
    }

    #[test]
    fn huge_triangles_take_the_wide_path_and_agree() {
        let cam = pinhole(40, 30, 30.0);
        let frame = frame_of(&cam, false);
        // Far beyond the 64-bit limit (2^17 px): the whole image is inside.
        let v = triangle_in_view(
            &cam,
            [[-3.0e5, -3.0e5], [4.0e6, 5.0], [5.0, 4.0e6]],
            [2.0; 3],
        );
        let screen = screen_of(&cam, &IDENTITY, &[0.0; 3], &v, 0.0);
        let s = tri_setup(&[0, 1, 2], &screen, &frame).unwrap();
        assert!(s.wide);
        let raster = raster_from_mesh(
            &cam,
            &IDENTITY,
            &[0.0; 3],
            &v,
            &[[0, 1, 2]],
            &RasterOptions::default(),
        )
        .unwrap();
        assert_eq!(raster.covered_count(), 40 * 30);
        assert!(raster.depth.iter().all(|&d| (d - 2.0).abs() < 1e-5));
        // On an ordinary triangle both integer widths give the same pixels and edge values.
        let v = triangle_in_view(
            &cam,
            [[1.5, 2.5], [37.25, 9.0], [8.0, 28.5]],
            [1.0, 2.0, 3.0],
        );
        let screen = screen_of(&cam, &IDENTITY, &[0.0; 3], &v, 0.0);
        let s = tri_setup(&[0, 1, 2], &screen, &frame).unwrap();
        assert!(!s.wide);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for_each_covered::<i64>(&s, s.rows.0, s.rows.1, |c, r, e| a.push((c, r, e)));
        for_each_covered::<i128>(&s, s.rows.0, s.rows.1, |c, r, e| b.push((c, r, e)));
        assert!(a.len() > 100);
        assert_eq!(a, b);
    }

    #[test]
    fn near_triangle_hides_far_one() {
        let cam = pinhole(64, 48, 50.0);
        let far = triangle_in_view(&cam, [[2.0, 2.0], [62.0, 2.0], [2.0, 46.0]], [6.0; 3]);
        let near = triangle_in_view(
            &cam,
            [[10.0, 10.0], [40.0, 10.0], [10.0, 40.0]],
            [3.0, 3.5, 4.0],
        );
        let v: Vec<[f32; 3]> = far.iter().chain(near.iter()).copied().collect();
        // Far first, then near, and the other way round: the answer must not depend on the order.
        for faces in [vec![[0u32, 1, 2], [3, 4, 5]], vec![[3, 4, 5], [0, 1, 2]]] {
            let near_id = faces.iter().position(|f| f[0] == 3).unwrap() as u32;
            let raster = raster_from_mesh(
                &cam,
                &IDENTITY,
                &[0.0; 3],
                &v,
                &faces,
                &RasterOptions::default(),
            )
            .unwrap();
            let at = |c: usize, r: usize| r * 64 + c;
            assert_eq!(raster.tri[at(15, 15)], near_id);
            assert!(raster.depth[at(15, 15)] < 4.0);
            assert_eq!(raster.tri[at(50, 5)], 1 - near_id);
            assert!((raster.depth[at(50, 5)] - 6.0).abs() < 1e-5);
            assert_eq!(raster.tri[at(60, 45)], NO_HIT);
            assert_eq!(raster.depth[at(60, 45)], f32::INFINITY);
            // Every pixel the near triangle covers on its own shows it.
            let alone = raster_from_mesh(
                &cam,
                &IDENTITY,
                &[0.0; 3],
                &near,
                &[[0, 1, 2]],
                &RasterOptions::default(),
            )
            .unwrap();
            for i in 0..alone.tri.len() {
                if alone.tri[i] == 0 {
                    assert_eq!(raster.tri[i], near_id);
                }
            }
        }
    }

    #[test]
    fn back_faces_are_culled_only_on_request() {
        let cam = pinhole(32, 32, 30.0);
        // Counter-clockwise on screen (x right, y down, as a person sees it): top-left, bottom-left, top-right.
        let ccw = triangle_in_view(&cam, [[4.0, 4.0], [4.0, 28.0], [28.0, 4.0]], [2.0; 3]);
        // Its right-hand normal points at the camera: a front face by the COLMAP-frame definition.
        let p = ccw.iter().map(|q| q.map(|a| a as f64)).collect::<Vec<_>>();
        assert!(dot(cross(sub(p[1], p[0]), sub(p[2], p[0])), p[0]) < 0.0);
        let cull = RasterOptions {
            near: 0.0,
            cull_back_faces: true,
        };
        let front =
            raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &ccw, &[[0, 1, 2]], &cull).unwrap();
        assert!(front.covered_count() > 200);
        let back = raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &ccw, &[[0, 2, 1]], &cull).unwrap();
        assert_eq!(back.covered_count(), 0);
        let back_drawn = raster_from_mesh(
            &cam,
            &IDENTITY,
            &[0.0; 3],
            &ccw,
            &[[0, 2, 1]],
            &RasterOptions::default(),
        )
        .unwrap();
        assert_eq!(back_drawn.coverage(), front.coverage());
        // Same pixels, same points: the weights follow the face's own vertex order.
        for i in 0..front.tri.len() {
            if let (Some((_, a)), Some((_, b))) = (front.weights_at(i), back_drawn.weights_at(i)) {
                assert!((a[1] - b[2]).abs() < 1e-6 && (a[2] - b[1]).abs() < 1e-6);
            }
        }
        // The outside of the cube, seen from outside, is what survives culling.
        let (v, faces) = cube();
        let t = [0.0, 0.0, 5.0];
        let r = rotation_about([1.0, 1.0, 0.0], 0.6);
        let raster = raster_from_mesh(&cam, &r, &t, &v, &faces, &cull).unwrap();
        assert!(raster.covered_count() > 50);
        // From inside the cube only the inside is visible: with culling, nothing.
        let inside = raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &v, &faces, &cull).unwrap();
        let inside_all = raster_from_mesh(
            &cam,
            &IDENTITY,
            &[0.0; 3],
            &v,
            &faces,
            &RasterOptions::default(),
        )
        .unwrap();
        assert_eq!(inside.covered_count(), 0);
        // Without culling, the far face (z = 1) fills the view: its triangles all reach past the image.
        assert_eq!(inside_all.covered_count(), 32 * 32);
    }

    #[test]
    fn near_plane_and_unprojectable_vertices_drop_triangles() {
        let cam = pinhole(32, 32, 30.0);
        let tri = triangle_in_view(
            &cam,
            [[4.0, 4.0], [4.0, 28.0], [28.0, 4.0]],
            [1.0, 2.0, 2.0],
        );
        let opts = |near| RasterOptions {
            near,
            cull_back_faces: false,
        };
        assert!(
            raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &tri, &[[0, 1, 2]], &opts(0.5))
                .unwrap()
                .covered_count()
                > 0
        );
        assert_eq!(
            raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &tri, &[[0, 1, 2]], &opts(1.0))
                .unwrap()
                .covered_count(),
            0
        );
        // A vertex behind the camera.
        let mut behind = tri.clone();
        behind[0] = [0.1, 0.1, -1.0];
        assert_eq!(
            raster_from_mesh(
                &cam,
                &IDENTITY,
                &[0.0; 3],
                &behind,
                &[[0, 1, 2]],
                &opts(0.0)
            )
            .unwrap()
            .covered_count(),
            0
        );
    }

    #[test]
    fn folded_distortion_drops_vertices() {
        // OPENCV with k1 = -0.5: r_d = r (1 - r²/2) turns back at r = 0.816, so r = 1.2 lands at r_d = 0.34,
        // inside the image. The round trip catches it.
        let cam = Camera {
            camera_id: 3,
            model: CameraModel::OpenCv,
            width: 100,
            height: 100,
            params: vec![100.0, 100.0, 50.0, 50.0, -0.5, 0.0, 0.0, 0.0],
        };
        let ok = screen_vertex(
            &cam,
            &IDENTITY,
            &[0.0; 3],
            [0.3, 0.0, 1.0],
            0.0,
            false,
            true,
        );
        assert!(ok.is_some());
        let folded = [1.2f32, 0.0, 1.0];
        let px = cam.project(folded.map(|a| a as f64)).unwrap();
        assert!(
            px[0] > 50.0 && px[0] < 100.0,
            "the fold puts it inside the image: {px:?}"
        );
        assert!(screen_vertex(&cam, &IDENTITY, &[0.0; 3], folded, 0.0, false, true).is_none());
    }

    #[test]
    fn distorted_barycentrics_are_close() {
        // Straight edges in distorted space: the interpolated point reprojects close to the pixel centre
        // for triangles a few pixels across.
        let cam = opencv(160, 120, 150.0);
        let (v, faces) = icosphere(4);
        let r = rotation_about([0.0, 1.0, 0.2], 0.4);
        let t = [0.1, 0.0, 3.0];
        let raster = raster_from_mesh(&cam, &r, &t, &v, &faces, &RasterOptions::default()).unwrap();
        let pos = raster.interpolate(&v, &faces).unwrap();
        let mut worst = 0.0f64;
        for (idx, &p) in pos.iter().enumerate() {
            if raster.tri[idx] == NO_HIT {
                continue;
            }
            let q = cam.project(apply(&r, &t, p)).unwrap();
            let centre = [(idx % 160) as f64 + 0.5, (idx / 160) as f64 + 0.5];
            worst = worst.max((q[0] - centre[0]).hypot(q[1] - centre[1]));
        }
        assert!(raster.covered_count() > 5000);
        assert!(worst < 0.05, "reprojection error {worst} px");
    }

    #[test]
    fn output_does_not_depend_on_thread_count() {
        let cam = opencv(300, 200, 250.0);
        let (v, faces) = icosphere(4);
        let r = rotation_about([1.0, 0.3, -0.2], 1.1);
        let t = [0.2, -0.1, 2.5];
        let render = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                raster_from_mesh(&cam, &r, &t, &v, &faces, &RasterOptions::default()).unwrap()
            })
        };
        let one = render(1);
        let two = render(2);
        assert!(one.covered_count() > 10_000);
        assert_eq!(one, two);
        // Coplanar duplicates tie on depth: the smaller id wins, deterministically.
        let mut dup = faces.clone();
        dup.extend_from_slice(&faces);
        let d = raster_from_mesh(&cam, &r, &t, &v, &dup, &RasterOptions::default()).unwrap();
        assert_eq!(d.tri, one.tri);
    }

    #[test]
    fn equirectangular_sees_all_around() {
        let cam = Camera {
            camera_id: 4,
            model: CameraModel::Equirectangular,
            width: 128,
            height: 64,
            params: vec![128.0, 64.0],
        };
        let (v, faces) = icosphere(3);
        let raster = raster_from_mesh(
            &cam,
            &IDENTITY,
            &[0.0; 3],
            &v,
            &faces,
            &RasterOptions::default(),
        )
        .unwrap();
        // Only triangles straddling the seam (and the pole fans' slivers) are missing.
        let covered = raster.covered_count() as f64 / (128.0 * 64.0);
        assert!(covered > 0.9, "covered {covered}");
        for (i, &d) in raster.depth.iter().enumerate() {
            if raster.tri[i] != NO_HIT {
                assert!(d > 0.95 && d <= 1.0 + 1e-6, "range {d}");
            }
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let cam = pinhole(32, 32, 30.0);
        let tri = triangle_in_view(&cam, [[4.0, 4.0], [4.0, 28.0], [28.0, 4.0]], [2.0; 3]);
        let opts = RasterOptions::default();
        let e = raster_from_mesh(
            &cam,
            &IDENTITY,
            &[0.0; 3],
            &tri,
            &[[0, 1, 2], [0, 1, 3]],
            &opts,
        )
        .unwrap_err();
        assert_eq!(
            e,
            RasterError::FaceIndex {
                face: 1,
                index: 3,
                count: 3
            }
        );
        let mut bad = cam.clone();
        bad.params.pop();
        assert!(matches!(
            raster_from_mesh(&bad, &IDENTITY, &[0.0; 3], &tri, &[[0, 1, 2]], &opts),
            Err(RasterError::Camera(_))
        ));
        let mut huge = cam.clone();
        huge.width = 1 << 40;
        assert!(matches!(
            raster_from_mesh(&huge, &IDENTITY, &[0.0; 3], &tri, &[[0, 1, 2]], &opts),
            Err(RasterError::ImageSize { .. })
        ));
        let raster =
            raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &tri, &[[0, 1, 2]], &opts).unwrap();
        assert!(matches!(
            raster.interpolate(&tri, &[]),
            Err(RasterError::TriangleIndex { tri: 0, count: 0 })
        ));
        assert!(matches!(
            raster.interpolate(&tri[..2], &[[0, 1, 2]]),
            Err(RasterError::FaceIndex { .. })
        ));
        // Non-finite vertices are simply not drawn.
        let nan = vec![[f32::NAN, 0.0, 1.0], tri[1], tri[2]];
        assert_eq!(
            raster_from_mesh(&cam, &IDENTITY, &[0.0; 3], &nan, &[[0, 1, 2]], &opts)
                .unwrap()
                .covered_count(),
            0
        );
    }

    #[test]
    fn interpolate_matches_weights() {
        let cam = pinhole(64, 48, 50.0);
        let (v, faces) = icosphere(2);
        let t = [0.0, 0.0, 3.0];
        let raster =
            raster_from_mesh(&cam, &IDENTITY, &t, &v, &faces, &RasterOptions::default()).unwrap();
        let img = raster.interpolate(&v, &faces).unwrap();
        for (i, px) in img.iter().enumerate() {
            match raster.weights_at(i) {
                None => assert_eq!(*px, [0.0; 3]),
                Some((tri, w)) => {
                    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
                    let f = faces[tri as usize];
                    for c in 0..3 {
                        let e: f32 = (0..3).map(|k| w[k] * v[f[k] as usize][c]).sum();
                        assert!((px[c] - e).abs() < 1e-6);
                    }
                    // A unit sphere's surface point: on the sphere up to the chord sag.
                    let n = px.iter().map(|a| a * a).sum::<f32>().sqrt();
                    assert!(n > 0.95 && n <= 1.0 + 1e-5);
                }
            }
        }
    }

    /// Not a test of correctness: a timing at the benchmark's size. `cargo test --release -- --ignored`.
    #[test]
    #[ignore]
    fn timing_24_megapixels_1m_triangles() {
        let (v, faces) = icosphere(8); // 1.3M triangles
        let t = [0.0, 0.0, 2.6];
        for cam in [pinhole(6000, 4000, 5000.0), opencv(6000, 4000, 5000.0)] {
            let start = std::time::Instant::now();
            let raster =
                raster_from_mesh(&cam, &IDENTITY, &t, &v, &faces, &RasterOptions::default())
                    .unwrap();
            eprintln!(
                "{}: {} faces, {} covered pixels in {:?}",
                cam.model,
                faces.len(),
                raster.covered_count(),
                start.elapsed()
            );
        }
    }
}
