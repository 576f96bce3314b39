//! The observations the energies are made of: for every view, the pixels of Ω_j (those that see the mesh and
//! are not saturated) with their visible triangle, barycentric weights and observed linear colour — the
//! data of the paper's eq. (15)-(16) and (22) — and the geometry of the mirror direction of eq. (9).
//!
//! Layout, chosen for memory (12 views of 24 Mpixel must fit) and for deterministic parallel sums:
//! - Struct of arrays, one entry per usable pixel, in pixel order (row-major, top row first).
//! - Samples are cut into fixed chunks of [`SAMPLE_CHUNK`](crate::samples::SAMPLE_CHUNK). Each chunk keeps the sorted list of the global
//!   vertex ids its triangles use (`chunk_vertices`), and a sample stores its triangle's three vertices as
//!   `u16` indices into that list: 6 bytes instead of 12, and a chunk's per-vertex sums (gradients) land in
//!   a small dense buffer that is later merged into the global arrays in chunk order (see
//!   [`crate::reduce`]), which is what makes the results independent of the thread count.
//! - Barycentrics keep the weights of the face's vertices 1 and 2 (`w0 = 1 − w1 − w2`), as the raster does.
//! - Per (view, vertex) directions `o_vj` and `ω_vj` are not stored: they are recomputed on the fly from the
//!   vertex, its normal and the camera centre ([`view_direction`](crate::samples::view_direction), [`mirror_direction`](crate::samples::mirror_direction)), only for the
//!   vertices the view sees (a bitset per view). That costs a few flops per vertex and iteration and no
//!   memory at all.
//! - Saturated (or non-finite) covered pixels are excluded from every data term but remembered, with their
//!   triangle and weights, so that the output can put the rendered diffuse there.

use std::ops::Range;

use rayon::prelude::*;

use crate::raster::{Raster, NO_HIT};

/// Samples per chunk: the unit of parallel work and of the ordered reduction. A chunk uses at most
/// `3 × SAMPLE_CHUNK` distinct vertices, which must fit the `u16` corner indices.
pub const SAMPLE_CHUNK: usize = 4096;

const _: () = assert!(3 * SAMPLE_CHUNK <= u16::MAX as usize + 1);

/// A borrowed linear RGB image: `data` is interleaved RGB, row-major, top row first, `3 × width × height`
/// values (the layout of `colmap_io::RgbImage`, which converts with `ImageRef::from(&image)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageRef<'a> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Interleaved linear RGB.
    pub data: &'a [f32],
}

impl<'a> From<&'a colmap_io::RgbImage> for ImageRef<'a> {
    fn from(image: &'a colmap_io::RgbImage) -> Self {
        ImageRef {
            width: image.width,
            height: image.height,
            data: &image.data,
        }
    }
}

/// A view's image as the pipeline reads it: linear floats, or the file's code values as stored (a quarter
/// of the memory for 8-bit files; the pipeline holds every view's image through the run).
#[derive(Debug, Clone, Copy)]
pub enum ViewImage<'a> {
    /// Linear RGB floats.
    Linear(ImageRef<'a>),
    /// Code values with their table to linear light.
    Stored(&'a colmap_io::StoredImage),
}

impl<'a> From<ImageRef<'a>> for ViewImage<'a> {
    fn from(image: ImageRef<'a>) -> Self {
        ViewImage::Linear(image)
    }
}

impl<'a> From<&'a colmap_io::StoredImage> for ViewImage<'a> {
    fn from(image: &'a colmap_io::StoredImage) -> Self {
        ViewImage::Stored(image)
    }
}

impl<'a> ViewImage<'a> {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        match self {
            ViewImage::Linear(i) => i.width,
            ViewImage::Stored(i) => i.width,
        }
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        match self {
            ViewImage::Linear(i) => i.height,
            ViewImage::Stored(i) => i.height,
        }
    }

    /// Whether the buffer holds exactly `width × height` RGB pixels (a stored image always does).
    pub fn is_whole(&self) -> bool {
        match self {
            ViewImage::Linear(i) => i.data.len() == 3 * i.width as usize * i.height as usize,
            ViewImage::Stored(_) => true,
        }
    }

    /// The linear RGB of pixel `p` (`row * width + column`).
    #[inline]
    pub fn rgb(&self, p: usize) -> [f32; 3] {
        match self {
            ViewImage::Linear(i) => [i.data[3 * p], i.data[3 * p + 1], i.data[3 * p + 2]],
            ViewImage::Stored(i) => i.rgb(p),
        }
    }

    /// The image as linear floats: borrowed when it is, decoded (one view's worth) when stored.
    pub fn linear(&self) -> std::borrow::Cow<'a, [f32]> {
        match *self {
            ViewImage::Linear(i) => std::borrow::Cow::Borrowed(i.data),
            ViewImage::Stored(i) => std::borrow::Cow::Owned(i.linear().data),
        }
    }
}

/// Covered pixels left out of the data terms: saturated (a channel at or above the threshold, or marked by
/// the caller's mask) or not finite. Kept so the output can show the rendered diffuse there.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SaturatedSamples {
    /// Pixel index `row * width + column`.
    pub pixel: Vec<u32>,
    /// The visible triangle's vertex ids.
    pub vertices: Vec<[u32; 3]>,
    /// Weights of the triangle's vertices 1 and 2 (`w0 = 1 − w1 − w2`).
    pub bary: Vec<[f32; 2]>,
}

/// The usable pixels of one view (its Ω_j) and what the energies need about them.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewSamples {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The camera centre in world coordinates (`−Rᵀt`).
    pub centre: [f64; 3],
    /// Pixels that see the mesh, saturated ones included.
    pub covered: usize,
    /// Pixel index of each sample, increasing.
    pub pixel: Vec<u32>,
    /// The visible triangle's vertices as indices into the sample's chunk table.
    pub corner: Vec<[u16; 3]>,
    /// Weights of the triangle's vertices 1 and 2 (`w0 = 1 − w1 − w2`).
    pub bary: Vec<[f32; 2]>,
    /// Observed colour of each sample (see [`ViewSamples::rgb`]).
    pub colours: SampleColours,
    /// Sorted distinct global vertex ids of each chunk, concatenated.
    pub chunk_vertices: Vec<u32>,
    /// Start of each chunk's table in `chunk_vertices`; one entry more than there are chunks.
    pub chunk_start: Vec<usize>,
    /// Bitset over the mesh's vertices: those used by a usable sample of this view.
    pub seen: Vec<u64>,
    /// Covered pixels excluded from the data terms.
    pub saturated: SaturatedSamples,
}

impl ViewSamples {
    /// Number of usable samples (|Ω_j|).
    pub fn len(&self) -> usize {
        self.pixel.len()
    }

    /// The observed linear RGB of sample `s`.
    #[inline]
    pub fn rgb(&self, s: usize) -> [f32; 3] {
        self.colours.get(s)
    }

    /// Whether Ω_j is empty.
    pub fn is_empty(&self) -> bool {
        self.pixel.is_empty()
    }

    /// Number of chunks.
    pub fn chunk_count(&self) -> usize {
        self.chunk_start.len().saturating_sub(1)
    }

    /// The samples of chunk `c`.
    pub fn chunk_range(&self, c: usize) -> Range<usize> {
        c * SAMPLE_CHUNK..((c + 1) * SAMPLE_CHUNK).min(self.len())
    }

    /// The sorted global vertex ids used by chunk `c`.
    pub fn chunk_table(&self, c: usize) -> &[u32] {
        &self.chunk_vertices[self.chunk_start[c]..self.chunk_start[c + 1]]
    }

    /// The global vertex ids of sample `s`'s triangle, in the face's order.
    pub fn vertex_ids(&self, s: usize) -> [u32; 3] {
        let table = self.chunk_table(s / SAMPLE_CHUNK);
        self.corner[s].map(|l| table[l as usize])
    }

    /// The three barycentric weights of sample `s` (`w0 = 1 − w1 − w2` taken in f64).
    pub fn weights(&self, s: usize) -> [f64; 3] {
        weights_from_bary(self.bary[s])
    }

    /// Whether vertex `v` is used by a usable sample of this view.
    pub fn is_seen(&self, v: usize) -> bool {
        self.seen
            .get(v / 64)
            .is_some_and(|word| word >> (v % 64) & 1 == 1)
    }
}

/// The observed colour of each sample: linear floats, or the image's code values with their table to linear
/// light (3 bytes a sample instead of 12 for 8-bit files: at full resolution the samples of every view are
/// the run's largest buffer).
#[derive(Debug, Clone, PartialEq)]
pub enum SampleColours {
    /// Linear RGB.
    Linear(Vec<[f32; 3]>),
    /// 8-bit codes and the linear light of each code.
    Codes8(Vec<[u8; 3]>, &'static [f32]),
    /// 16-bit codes and the linear light of each code.
    Codes16(Vec<[u16; 3]>, &'static [f32]),
}

impl Default for SampleColours {
    fn default() -> Self {
        SampleColours::Linear(Vec::new())
    }
}

impl SampleColours {
    /// The linear RGB of sample `s`.
    #[inline]
    pub fn get(&self, s: usize) -> [f32; 3] {
        match self {
            SampleColours::Linear(v) => v[s],
            SampleColours::Codes8(c, t) => c[s].map(|k| t[usize::from(k)]),
            SampleColours::Codes16(c, t) => c[s].map(|k| t[usize::from(k)]),
        }
    }

    /// The number of samples.
    pub fn len(&self) -> usize {
        match self {
            SampleColours::Linear(v) => v.len(),
            SampleColours::Codes8(c, _) => c.len(),
            SampleColours::Codes16(c, _) => c.len(),
        }
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The colours of the samples `keep`, in that order, kept in the same form.
    pub fn subset(&self, keep: &[usize]) -> SampleColours {
        match self {
            SampleColours::Linear(v) => SampleColours::Linear(keep.iter().map(|&s| v[s]).collect()),
            SampleColours::Codes8(c, t) => {
                SampleColours::Codes8(keep.iter().map(|&s| c[s]).collect(), t)
            }
            SampleColours::Codes16(c, t) => {
                SampleColours::Codes16(keep.iter().map(|&s| c[s]).collect(), t)
            }
        }
    }

    /// The colours of pixels `pixels` of `image`, as codes where the image holds integer codes.
    pub fn from_pixels(image: &ViewImage<'_>, pixels: &[u32]) -> SampleColours {
        if let ViewImage::Stored(i) = image {
            if let Some((codes, table)) = i.codes8() {
                return SampleColours::Codes8(rgb_codes_at(codes, pixels), table);
            }
            if let Some((codes, table)) = i.codes16() {
                return SampleColours::Codes16(rgb_codes_at(codes, pixels), table);
            }
        }
        SampleColours::Linear(pixels.iter().map(|&p| image.rgb(p as usize)).collect())
    }
}

/// The RGB codes of pixels `pixels` of interleaved RGB `codes`.
fn rgb_codes_at<T: Copy>(codes: &[T], pixels: &[u32]) -> Vec<[T; 3]> {
    pixels
        .iter()
        .map(|&p| {
            let o = 3 * p as usize;
            [codes[o], codes[o + 1], codes[o + 2]]
        })
        .collect()
}

/// The three barycentric weights from the stored two (`w0 = 1 − w1 − w2`, in f64).
pub fn weights_from_bary(bary: [f32; 2]) -> [f64; 3] {
    let (w1, w2) = (f64::from(bary[0]), f64::from(bary[1]));
    [1.0 - w1 - w2, w1, w2]
}

/// Whether an observed colour can enter the data terms: finite, every channel below `saturation` (linear),
/// and not marked by the caller's mask.
pub fn is_usable(rgb: [f32; 3], saturation: f32, masked: bool) -> bool {
    !masked && rgb.iter().all(|c| c.is_finite() && *c < saturation)
}

/// The usable pixels of one view from its raster.
///
/// `faces` is the face list the raster was made from, `vertex_count` the mesh's vertex count; `image` the
/// view's linear RGB (same size as the raster); `saturated_mask`, when given, one flag per pixel marking
/// pixels the caller knows to be saturated (e.g. from the integer code values before decoding), in addition
/// to the linear threshold `saturation`; `centre` the camera centre in world coordinates.
pub fn view_samples_from_raster<'a>(
    raster: &Raster,
    faces: &[[u32; 3]],
    vertex_count: usize,
    image: impl Into<ViewImage<'a>>,
    saturated_mask: Option<&[bool]>,
    saturation: f32,
    centre: [f64; 3],
) -> Result<ViewSamples, String> {
    let (samples, _) = view_samples_and_faces_from_raster(
        raster,
        faces,
        vertex_count,
        image.into(),
        saturated_mask,
        saturation,
        centre,
        false,
    )?;
    Ok(samples)
}

/// The triangle (index into the face list the raster was made from) of every usable and every saturated
/// sample of a view, in sample order: what [`fine_samples_from_coarse`] needs to move the samples onto a
/// subdivision of that mesh.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SampleFaces {
    /// The triangle of each usable sample.
    pub usable: Vec<u32>,
    /// The triangle of each saturated sample.
    pub saturated: Vec<u32>,
}

/// [`view_samples_from_raster`], and with `keep_faces` each sample's triangle.
#[allow(clippy::too_many_arguments)]
pub fn view_samples_and_faces_from_raster(
    raster: &Raster,
    faces: &[[u32; 3]],
    vertex_count: usize,
    image: ViewImage<'_>,
    saturated_mask: Option<&[bool]>,
    saturation: f32,
    centre: [f64; 3],
    keep_faces: bool,
) -> Result<(ViewSamples, Option<SampleFaces>), String> {
    let pixels = raster.width as usize * raster.height as usize;
    if image.width() != raster.width || image.height() != raster.height {
        return Err(format!(
            "the image is {}x{} but the camera is {}x{}",
            image.width(),
            image.height(),
            raster.width,
            raster.height
        ));
    }
    if let ViewImage::Linear(i) = image {
        if i.data.len() != 3 * pixels {
            return Err(format!(
                "the image buffer holds {} values, {} expected for {}x{} RGB",
                i.data.len(),
                3 * pixels,
                i.width,
                i.height
            ));
        }
    }
    if raster.tri.len() != pixels || raster.bary.len() != pixels {
        return Err("the raster's buffers do not match its size".to_string());
    }
    if let Some(mask) = saturated_mask {
        if mask.len() != pixels {
            return Err(format!(
                "the saturation mask has {} entries, {pixels} expected",
                mask.len()
            ));
        }
    }
    if vertex_count > u32::MAX as usize {
        return Err(format!("{vertex_count} vertices exceed the u32 ids"));
    }

    // Sized once from the covered count: at 24 Mpixel, growing by doubling would copy each array a dozen
    // times and leave the freed copies with the allocator at the run's peak.
    let hits = raster.tri.par_iter().filter(|&&t| t != NO_HIT).count();
    let mut pixel = Vec::with_capacity(hits);
    let mut bary = Vec::with_capacity(hits);
    let mut ids: Vec<[u32; 3]> = Vec::with_capacity(hits);
    let mut saturated = SaturatedSamples::default();
    let mut tri_of = keep_faces.then(|| SampleFaces {
        usable: Vec::with_capacity(hits),
        saturated: Vec::new(),
    });
    let mut covered = 0usize;
    for (p, &tri) in raster.tri.iter().enumerate() {
        if tri == NO_HIT {
            continue;
        }
        covered += 1;
        let face = *faces.get(tri as usize).ok_or_else(|| {
            format!(
                "the raster names triangle {tri} but there are {} faces",
                faces.len()
            )
        })?;
        if face.iter().any(|&v| v as usize >= vertex_count) {
            return Err(format!(
                "face {tri} names a vertex beyond the {vertex_count} vertices"
            ));
        }
        let colour = image.rgb(p);
        let masked = saturated_mask.is_some_and(|m| m[p]);
        if is_usable(colour, saturation, masked) {
            pixel.push(p as u32);
            bary.push(raster.bary[p]);
            ids.push(face);
            if let Some(t) = &mut tri_of {
                t.usable.push(tri);
            }
        } else {
            saturated.pixel.push(p as u32);
            saturated.vertices.push(face);
            saturated.bary.push(raster.bary[p]);
            if let Some(t) = &mut tri_of {
                t.saturated.push(tri);
            }
        }
    }

    let colours = SampleColours::from_pixels(&image, &pixel);
    let samples = assemble(
        raster.width,
        raster.height,
        centre,
        covered,
        pixel,
        bary,
        colours,
        &ids,
        saturated,
        vertex_count,
    );
    Ok((samples, tri_of))
}

/// The samples of `view` (made from a raster of a mesh, with `faces` their triangles) moved onto that mesh
/// subdivided `levels` times (`fine_faces`, `vertex_count` vertices): the same pixels and colours, each on
/// the fine triangle under it with its barycentric weights there ([`fine_triangle_from_coarse`], as
/// [`raster_of_subdivided`] moves a raster). The same samples as [`view_samples_from_raster`] of the
/// subdivided raster, without rasterizing or reading the image again.
///
/// [`fine_triangle_from_coarse`]: crate::subdivide::fine_triangle_from_coarse
/// [`raster_of_subdivided`]: crate::subdivide::raster_of_subdivided
pub fn fine_samples_from_coarse(
    view: ViewSamples,
    faces: SampleFaces,
    levels: u32,
    fine_faces: &[[u32; 3]],
    vertex_count: usize,
) -> Result<ViewSamples, String> {
    if faces.usable.len() != view.len() || faces.saturated.len() != view.saturated.pixel.len() {
        return Err(format!(
            "{} triangles for {} samples and {} for {} saturated ones",
            faces.usable.len(),
            view.len(),
            faces.saturated.len(),
            view.saturated.pixel.len()
        ));
    }
    let ViewSamples {
        width,
        height,
        centre,
        covered,
        pixel,
        mut bary,
        colours,
        mut saturated,
        ..
    } = view;
    let to_fine = |tri: u32, w: &mut [f32; 2]| -> Option<[u32; 3]> {
        let mut t = tri;
        for _ in 0..levels {
            (t, *w) = crate::subdivide::fine_triangle_from_coarse(t, *w);
        }
        fine_faces
            .get(t as usize)
            .copied()
            .filter(|f| f.iter().all(|&v| (v as usize) < vertex_count))
    };
    let bad = || format!("a sample's triangle is not in the mesh subdivided {levels} times");
    let ids: Vec<[u32; 3]> = bary
        .par_iter_mut()
        .zip(&faces.usable)
        .map(|(w, &t)| to_fine(t, w))
        .collect::<Option<_>>()
        .ok_or_else(bad)?;
    saturated.vertices = saturated
        .bary
        .par_iter_mut()
        .zip(&faces.saturated)
        .map(|(w, &t)| to_fine(t, w))
        .collect::<Option<_>>()
        .ok_or_else(bad)?;
    Ok(assemble(
        width,
        height,
        centre,
        covered,
        pixel,
        bary,
        colours,
        &ids,
        saturated,
        vertex_count,
    ))
}

/// The samples of `view` at the pixels whose column and row are multiples of `cell` (one in `cell²`, spread
/// evenly over the view), for fitting a few global parameters on fewer pixels. `covered` is kept (it counts
/// the view's pixels on the mesh); the saturated samples are dropped (nothing is written from this subset).
pub fn subsampled(view: &ViewSamples, vertex_count: usize, cell: u32) -> ViewSamples {
    let cell = cell.max(1);
    let w = view.width.max(1);
    let keep: Vec<usize> = (0..view.len())
        .filter(|&s| {
            let p = view.pixel[s];
            (p % w).is_multiple_of(cell) && (p / w).is_multiple_of(cell)
        })
        .collect();
    assemble(
        view.width,
        view.height,
        view.centre,
        view.covered,
        keep.iter().map(|&s| view.pixel[s]).collect(),
        keep.iter().map(|&s| view.bary[s]).collect(),
        view.colours.subset(&keep),
        &keep.iter().map(|&s| view.vertex_ids(s)).collect::<Vec<_>>(),
        SaturatedSamples::default(),
        vertex_count,
    )
}

// A chunk's corners number at most 3 × SAMPLE_CHUNK: their positions fit the 16 low bits of a sort key,
// and an index into the table fits a u16.
const _: () = assert!(3 * SAMPLE_CHUNK <= 1 << 16);

/// One chunk's table (its distinct vertex ids, increasing) and each sample's corners as positions in it
/// (the tests' entry; the sampling calls `table_into`).
///
/// By a radix sort of the corners (the id above the corner's position, a byte of the id per pass, as many
/// passes as the largest id has bytes), then one walk that numbers the distinct ids: a comparison sort and
/// a binary search per corner cost five times as much, most of the sampling of a view.
#[cfg(test)]
fn table_and_corners(chunk: &[[u32; 3]]) -> (Vec<u32>, Vec<[u16; 3]>) {
    let mut corners = vec![[0u16; 3]; chunk.len()];
    let table = table_into(chunk, &mut corners, &mut RadixScratch::default());
    (table, corners)
}

/// The two key buffers of `table_into`'s radix sort, kept by each worker from chunk to chunk. Fresh buffers
/// per chunk, and corners written to a chunk's own array then copied, were a fifth of the page faults of a
/// 12 × 6000×4000 run (BENCHMARKS.md).
#[derive(Default)]
struct RadixScratch {
    keys: Vec<u64>,
    spare: Vec<u64>,
}

/// The table of `table_and_corners`, with the corners written into `corners` (one per face of `chunk`: the
/// chunk's slice of the view's corner array), so that they are written once, where they stay.
fn table_into(
    chunk: &[[u32; 3]],
    corners: &mut [[u16; 3]],
    scratch: &mut RadixScratch,
) -> Vec<u32> {
    let RadixScratch { keys, spare } = scratch;
    keys.clear();
    keys.extend(
        chunk
            .iter()
            .flatten()
            .enumerate()
            .map(|(k, &v)| u64::from(v) << 16 | k as u64),
    );
    let largest = chunk.iter().flatten().copied().max().unwrap_or(0);
    spare.clear();
    spare.resize(keys.len(), 0);
    let mut shift = 16;
    while shift < 16 + (32 - largest.leading_zeros()) {
        // One stable counting pass over the byte at `shift`.
        let digit = |key: u64| ((key >> shift) & 0xFF) as usize;
        let mut start = [0usize; 257];
        for &key in keys.iter() {
            start[digit(key) + 1] += 1;
        }
        for b in 0..256 {
            start[b + 1] += start[b];
        }
        for &key in keys.iter() {
            let d = digit(key);
            spare[start[d]] = key;
            start[d] += 1;
        }
        std::mem::swap(keys, spare);
        shift += 8;
    }
    let mut table: Vec<u32> = Vec::new();
    for &key in keys.iter() {
        let (v, k) = ((key >> 16) as u32, (key & 0xFFFF) as usize);
        if table.last() != Some(&v) {
            table.push(v);
        }
        corners[k / 3][k % 3] = (table.len() - 1) as u16;
    }
    table
}

/// Builds the chunk tables (in parallel, concatenated in chunk order) and the seen-bitset of a view's samples.
#[allow(clippy::too_many_arguments)]
fn assemble(
    width: u32,
    height: u32,
    centre: [f64; 3],
    covered: usize,
    pixel: Vec<u32>,
    bary: Vec<[f32; 2]>,
    colours: SampleColours,
    ids: &[[u32; 3]],
    saturated: SaturatedSamples,
    vertex_count: usize,
) -> ViewSamples {
    let mut corner = vec![[0u16; 3]; ids.len()];
    let tables: Vec<Vec<u32>> = ids
        .par_chunks(SAMPLE_CHUNK)
        .zip(corner.par_chunks_mut(SAMPLE_CHUNK))
        .map_init(RadixScratch::default, |scratch, (chunk, corners)| {
            table_into(chunk, corners, scratch)
        })
        .collect();
    let mut chunk_vertices = Vec::with_capacity(tables.iter().map(Vec::len).sum());
    let mut chunk_start = Vec::with_capacity(tables.len() + 1);
    chunk_start.push(0);
    let mut seen = vec![0u64; vertex_count.div_ceil(64)];
    for table in tables {
        for &v in &table {
            seen[v as usize / 64] |= 1 << (v % 64);
        }
        chunk_vertices.extend_from_slice(&table);
        chunk_start.push(chunk_vertices.len());
    }

    ViewSamples {
        width,
        height,
        centre,
        covered,
        pixel,
        corner,
        bary,
        colours,
        chunk_vertices,
        chunk_start,
        seen,
        saturated,
    }
}

/// The unit direction `o_vj` from a surface point to the camera centre (paper eq. 9's `ω_o`); zero when the
/// point is the centre.
pub fn view_direction(point: [f64; 3], centre: [f64; 3]) -> [f64; 3] {
    let d = [
        centre[0] - point[0],
        centre[1] - point[1],
        centre[2] - point[2],
    ];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if n > 0.0 {
        d.map(|c| c / n)
    } else {
        [0.0; 3]
    }
}

/// The mirror direction of paper eq. (9), `ω = 2⟨n, o⟩ n − o`: the direction light must come from to be
/// reflected by a mirror of unit normal `n` towards the unit direction `o`. Unit when `n` and `o` are.
pub fn mirror_direction(normal: [f64; 3], o: [f64; 3]) -> [f64; 3] {
    let d = 2.0 * (normal[0] * o[0] + normal[1] * o[1] + normal[2] * o[2]);
    [
        d * normal[0] - o[0],
        d * normal[1] - o[1],
        d * normal[2] - o[2],
    ]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A chunk's table and corners by a comparison sort and a binary search per corner: the reference.
    fn table_and_corners_by_search(chunk: &[[u32; 3]]) -> (Vec<u32>, Vec<[u16; 3]>) {
        let mut table: Vec<u32> = chunk.iter().flatten().copied().collect();
        table.sort_unstable();
        table.dedup();
        let corners = chunk
            .iter()
            .map(|f| f.map(|v| table.partition_point(|&t| t < v) as u16))
            .collect();
        (table, corners)
    }

    proptest! {
        #[test]
        fn chunk_tables_are_those_of_a_sort_and_search(
            faces in proptest::collection::vec(proptest::array::uniform3(0u32..5000), 0..300),
            spread in 0u32..3,
        ) {
            // Ids of one, two, three and four bytes.
            let scale = [1u32, 3571, 851_239][spread as usize];
            let chunk: Vec<[u32; 3]> = faces.iter().map(|f| f.map(|v| v.wrapping_mul(scale))).collect();
            prop_assert_eq!(table_and_corners(&chunk), table_and_corners_by_search(&chunk));
        }
    }

    #[test]
    fn a_full_chunk_of_large_ids_keeps_every_corner() {
        let chunk: Vec<[u32; 3]> = (0..SAMPLE_CHUNK as u32)
            .map(|s| [s.wrapping_mul(2_654_435_761), u32::MAX - s % 7, s / 3])
            .collect();
        assert_eq!(
            table_and_corners(&chunk),
            table_and_corners_by_search(&chunk)
        );
    }

    /// A 4×2 raster over a two-triangle mesh with a hand-made image.
    fn tiny() -> (Raster, Vec<[u32; 3]>, Vec<f32>) {
        let raster = Raster {
            width: 4,
            height: 2,
            tri: vec![NO_HIT, 0, 0, 1, 1, NO_HIT, 1, 0],
            bary: vec![
                [0.0, 0.0],
                [0.25, 0.25],
                [0.5, 0.0],
                [0.0, 0.5],
                [0.1, 0.2],
                [0.0, 0.0],
                [0.3, 0.3],
                [0.2, 0.7],
            ],
            depth: vec![1.0; 8],
        };
        let faces = vec![[0, 1, 2], [2, 1, 3]];
        let mut image = vec![0.5f32; 24];
        image[3 * 2 + 1] = 0.99; // pixel 2 saturated in green
        image[3 * 4] = f32::NAN; // pixel 4 not finite
        (raster, faces, image)
    }

    #[test]
    fn saturated_and_uncovered_pixels_are_left_out_and_remembered() {
        let (raster, faces, image) = tiny();
        let img = ImageRef {
            width: 4,
            height: 2,
            data: &image,
        };
        let s = view_samples_from_raster(&raster, &faces, 4, img, None, 0.98, [0.0; 3]).unwrap();
        assert_eq!(s.covered, 6);
        assert_eq!(s.pixel, vec![1, 3, 6, 7]);
        assert_eq!(s.saturated.pixel, vec![2, 4]);
        assert_eq!(s.saturated.vertices, vec![[0, 1, 2], [2, 1, 3]]);
        assert_eq!(s.vertex_ids(0), [0, 1, 2]);
        assert_eq!(s.vertex_ids(1), [2, 1, 3]);
        assert_eq!(s.vertex_ids(3), [0, 1, 2]);
        assert_eq!(s.weights(3), weights_from_bary([0.2, 0.7]));
        assert_eq!(s.chunk_count(), 1);
        assert_eq!(s.chunk_table(0), &[0, 1, 2, 3]);
        assert!((0..4).all(|v| s.is_seen(v)));
        assert!(!s.is_seen(4));

        // A caller's mask removes pixel 6 as well; a lower threshold removes everything.
        let mut mask = vec![false; 8];
        mask[6] = true;
        let s =
            view_samples_from_raster(&raster, &faces, 4, img, Some(&mask), 0.98, [0.0; 3]).unwrap();
        assert_eq!(s.pixel, vec![1, 3, 7]);
        assert_eq!(s.saturated.pixel, vec![2, 4, 6]);
        let s = view_samples_from_raster(&raster, &faces, 4, img, None, 0.5, [0.0; 3]).unwrap();
        assert!(s.is_empty());
        assert_eq!(s.saturated.pixel.len(), 6);
    }

    #[test]
    fn samples_of_a_stored_image_keep_its_codes() {
        let (raster, faces, image) = tiny();
        // The samples of `stored` and of its decoded floats: same pixels, same colours.
        let both = |stored: &colmap_io::StoredImage| {
            let decoded = stored.linear();
            let sample = |img: ViewImage<'_>| {
                view_samples_from_raster(&raster, &faces, 4, img, None, 0.98, [0.0; 3]).unwrap()
            };
            let (codes, floats) = (
                sample(stored.into()),
                sample(ImageRef::from(&decoded).into()),
            );
            assert!(matches!(floats.colours, SampleColours::Linear(..)));
            assert_eq!(codes.pixel, floats.pixel);
            assert!(!codes.is_empty());
            for s in 0..codes.len() {
                assert_eq!(codes.rgb(s), floats.rgb(s));
            }
            (codes, floats)
        };
        let srgb8: Vec<u8> = image
            .iter()
            .map(|&v| colmap_io::srgb::srgb8_from_linear(v))
            .collect();
        let stored =
            colmap_io::StoredImage::from_codes8(4, 2, srgb8, colmap_io::Encoding::Srgb).unwrap();
        let (codes, floats) = both(&stored);
        assert!(matches!(codes.colours, SampleColours::Codes8(..)));
        // The subset keeps the form.
        let sub = codes.colours.subset(&[0]);
        assert!(matches!(sub, SampleColours::Codes8(ref c, _) if c.len() == 1));
        assert_eq!(sub.get(0), floats.rgb(0));
        // 16-bit codes, linear encoding.
        let linear16: Vec<u16> = image
            .iter()
            .map(|&v| (v * 65535.0).round() as u16)
            .collect();
        let stored =
            colmap_io::StoredImage::from_codes16(4, 2, linear16, colmap_io::Encoding::Linear)
                .unwrap();
        let (codes, _) = both(&stored);
        assert!(matches!(codes.colours, SampleColours::Codes16(..)));
    }

    #[test]
    fn subsampling_keeps_the_grid_pixels_with_their_triangles() {
        let (raster, faces, image) = tiny();
        let img = ImageRef {
            width: 4,
            height: 2,
            data: &image,
        };
        let s = view_samples_from_raster(&raster, &faces, 4, img, None, 0.98, [0.0; 3]).unwrap();
        // Usable pixels 1, 3, 6, 7 of the 4×2 image; a 2-pixel grid keeps only pixels 0 and 2 (columns 0
        // and 2 of row 0), neither usable, so nothing; a 1-pixel grid keeps everything.
        let all = subsampled(&s, 4, 1);
        assert_eq!(all.pixel, s.pixel);
        assert_eq!(all.colours, s.colours);
        assert_eq!(
            (0..4).map(|i| all.vertex_ids(i)).collect::<Vec<_>>(),
            (0..4).map(|i| s.vertex_ids(i)).collect::<Vec<_>>()
        );
        assert_eq!(all.covered, s.covered);
        assert!(all.saturated.pixel.is_empty());
        let none = subsampled(&s, 4, 2);
        assert!(none.is_empty() && none.covered == 6);
        // A 4×4 raster of one triangle keeps pixels 0, 2, 8 and 10.
        let raster = Raster {
            width: 4,
            height: 4,
            tri: vec![0; 16],
            bary: vec![[0.25, 0.25]; 16],
            depth: vec![1.0; 16],
        };
        let image = vec![0.5f32; 48];
        let img = ImageRef {
            width: 4,
            height: 4,
            data: &image,
        };
        let s = view_samples_from_raster(&raster, &faces, 4, img, None, 0.98, [0.0; 3]).unwrap();
        let q = subsampled(&s, 4, 2);
        assert_eq!(q.pixel, vec![0, 2, 8, 10]);
        assert_eq!(q.vertex_ids(3), [0, 1, 2]);
        assert_eq!(q.weights(1), s.weights(2));
        assert!((0..3).all(|v| q.is_seen(v)) && !q.is_seen(3));
    }

    #[test]
    fn an_rgb_image_lends_itself_as_a_view() {
        let image = colmap_io::RgbImage {
            width: 2,
            height: 1,
            data: vec![0.5; 6],
        };
        let view = ImageRef::from(&image);
        assert_eq!((view.width, view.height, view.data.len()), (2, 1, 6));
    }

    #[test]
    fn mismatched_sizes_are_errors() {
        let (raster, faces, image) = tiny();
        let small = ImageRef {
            width: 4,
            height: 2,
            data: &image[..21],
        };
        assert!(view_samples_from_raster(&raster, &faces, 4, small, None, 0.98, [0.0; 3]).is_err());
        let other = ImageRef {
            width: 2,
            height: 4,
            data: &image,
        };
        assert!(view_samples_from_raster(&raster, &faces, 4, other, None, 0.98, [0.0; 3]).is_err());
        let img = ImageRef {
            width: 4,
            height: 2,
            data: &image,
        };
        let mask = vec![false; 3];
        assert!(
            view_samples_from_raster(&raster, &faces, 4, img, Some(&mask), 0.98, [0.0; 3]).is_err()
        );
        assert!(view_samples_from_raster(&raster, &faces, 3, img, None, 0.98, [0.0; 3]).is_err());
        assert!(
            view_samples_from_raster(&raster, &faces[..1], 4, img, None, 0.98, [0.0; 3]).is_err()
        );
    }

    #[test]
    fn chunks_split_large_views_and_tables_are_sorted() {
        // 3 chunks' worth of samples over a strip of triangles.
        let n = 2 * SAMPLE_CHUNK + 100;
        let faces: Vec<[u32; 3]> = (0..n as u32).map(|i| [i + 2, i, i + 1]).collect();
        let raster = Raster {
            width: n as u32,
            height: 1,
            tri: (0..n as u32).collect(),
            bary: vec![[0.25, 0.25]; n],
            depth: vec![1.0; n],
        };
        let image = vec![0.1f32; 3 * n];
        let img = ImageRef {
            width: n as u32,
            height: 1,
            data: &image,
        };
        let s =
            view_samples_from_raster(&raster, &faces, n + 2, img, None, 0.98, [0.0; 3]).unwrap();
        assert_eq!(s.chunk_count(), 3);
        assert_eq!(s.chunk_range(2), 2 * SAMPLE_CHUNK..n);
        for c in 0..3 {
            assert!(s.chunk_table(c).windows(2).all(|w| w[0] < w[1]));
        }
        for i in [0, SAMPLE_CHUNK - 1, SAMPLE_CHUNK, n - 1] {
            assert_eq!(s.vertex_ids(i), faces[i]);
        }
    }

    #[test]
    fn mirror_direction_reflects_about_the_normal() {
        let n = [0.0, 0.0, 1.0];
        let o = view_direction([0.0, 0.0, 0.0], [1.0, 0.0, 1.0]);
        let w = mirror_direction(n, o);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((w[0] + s).abs() < 1e-12 && w[1].abs() < 1e-12 && (w[2] - s).abs() < 1e-12);
        // Looking straight down the normal, the mirror direction is the view direction itself.
        let w = mirror_direction(n, [0.0, 0.0, 1.0]);
        assert_eq!(w, [0.0, 0.0, 1.0]);
        assert_eq!(view_direction([1.0; 3], [1.0; 3]), [0.0; 3]);
    }
}
