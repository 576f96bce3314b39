//! Deterministic parallel reductions: every float sum is taken over fixed chunks in a fixed order, so the
//! energies and gradients are bit-identical whatever the number of threads (rayon's work stealing only
//! changes which thread does a chunk, never how the partial results are added up).
//!
//! Two shapes: sums over an index range cut in fixed chunks ([`sum_over_chunks`](crate::reduce::sum_over_chunks)), and the per-vertex scatter
//! of per-pixel contributions ([`scatter_to_vertices`](crate::reduce::scatter_to_vertices)): each sample chunk adds its contributions into a
//! small buffer indexed like its chunk table ([`ViewSamples::chunk_table`](crate::samples::ViewSamples::chunk_table)), and the buffers of a batch of
//! chunks are then added into the dense per-vertex array, in parallel over vertex blocks but, for every
//! vertex, in chunk order.

use std::ops::Range;

use rayon::prelude::*;

use crate::samples::ViewSamples;

/// Elements per chunk of the per-vertex and per-direction sums.
pub const VERTEX_CHUNK: usize = 4096;

/// Sample chunks whose partial buffers live at once: bounds the scratch memory to
/// `BATCH_CHUNKS × 3 × SAMPLE_CHUNK × 32` bytes (about 25 MB) whatever the image size.
const BATCH_CHUNKS: usize = 64;

/// Vertices per block of the ordered merge.
const MERGE_BLOCK: usize = 8192;

/// Adds `b` into `a`.
pub fn add_into<const K: usize>(a: &mut [f64; K], b: &[f64; K]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

/// `Σ f(range)` over `0..n` cut into chunks of `chunk`, evaluated in parallel and added in chunk order.
pub fn sum_over_chunks<const K: usize>(
    n: usize,
    chunk: usize,
    f: impl Fn(Range<usize>) -> [f64; K] + Sync,
) -> [f64; K] {
    let parts: Vec<[f64; K]> = (0..n.div_ceil(chunk))
        .into_par_iter()
        .map(|c| f(c * chunk..((c + 1) * chunk).min(n)))
        .collect();
    let mut total = [0.0; K];
    for p in &parts {
        add_into(&mut total, p);
    }
    total
}

/// A per-vertex total that chunk sums (always `f64`) are added into: `f64` where the totals feed further
/// sums, `f32` where the array is one of the run's largest (the robust stage's sums over tens of millions
/// of fine vertices: half the memory, and a vertex's total of a few dozen observations keeps 7 digits).
pub trait VertexSum: Copy + Send + Sync {
    /// Adds a chunk's partial sum.
    fn add_partial(&mut self, b: &[f64; 4]);
}

impl VertexSum for [f64; 4] {
    #[inline]
    fn add_partial(&mut self, b: &[f64; 4]) {
        add_into(self, b);
    }
}

impl VertexSum for [f32; 4] {
    #[inline]
    fn add_partial(&mut self, b: &[f64; 4]) {
        for (x, y) in self.iter_mut().zip(b) {
            *x = (f64::from(*x) + y) as f32;
        }
    }
}

/// Adds chunk `c` of `view` into `local` (its chunk-table slots, as [`scatter_to_vertices`] hands them
/// out): for each sample `value(s)` = (RGB, weight `h`), each corner gets `w_t h` times the RGB and `w_t h`,
/// `w_t` the corner's barycentric weight. The weighted per-vertex sum behind every per-vertex mean of
/// observations.
#[inline]
pub fn add_chunk_weighted(
    view: &ViewSamples,
    c: usize,
    local: &mut [[f64; 4]],
    mut value: impl FnMut(usize) -> ([f64; 3], f64),
) {
    for s in view.chunk_range(c) {
        let (v, h) = value(s);
        let w = view.weights(s);
        for t in 0..3 {
            let slot = &mut local[view.corner[s][t] as usize];
            let wt = w[t] * h;
            for k in 0..3 {
                slot[k] += wt * v[k];
            }
            slot[3] += wt;
        }
    }
}

/// One chunk's partial per-vertex buffer and its slice of the per-sample output.
type ChunkBuffers<'a> = (&'a mut [[f64; 4]], Option<&'a mut [f32]>);

/// Runs `f` over every sample chunk of `view` and gathers what it scatters to vertices.
///
/// `f(c, local, per_sample)` handles chunk `c`: it adds each sample's contribution for the vertex at
/// chunk-table index `l` into `local[l]` (zeroed beforehand), may write one value per sample of the chunk
/// into `per_sample` (the chunk's slice of the caller's `per_sample` buffer, when given) and returns a
/// result that `fold` receives in chunk order. The `local` buffers are added into `acc` (indexed by global
/// vertex id, not cleared here) in chunk order. `scratch` is reused between calls and grows once.
pub fn scatter_to_vertices<R, F, A: VertexSum>(
    view: &ViewSamples,
    scratch: &mut Vec<[f64; 4]>,
    mut per_sample: Option<&mut [f32]>,
    acc: &mut [A],
    f: F,
    mut fold: impl FnMut(R),
) where
    R: Send,
    F: Fn(usize, &mut [[f64; 4]], Option<&mut [f32]>) -> R + Sync,
{
    let chunks = view.chunk_count();
    let mut first = 0;
    while first < chunks {
        let last = (first + BATCH_CHUNKS).min(chunks);
        let base = view.chunk_start[first];
        let len = view.chunk_start[last] - base;
        if scratch.len() < len {
            scratch.resize(len, [0.0; 4]);
        }
        let buffer = &mut scratch[..len];
        buffer.par_iter_mut().for_each(|x| *x = [0.0; 4]);

        // `per_sample` starts at this batch's first sample: cut the batch off its front, then both the
        // partial buffer and the batch's samples into one slice per chunk.
        let batch_samples = view.chunk_range(last - 1).end - view.chunk_range(first).start;
        let mut head = match per_sample.take() {
            Some(s) => {
                let (h, t) = s.split_at_mut(batch_samples.min(s.len()));
                per_sample = Some(t);
                Some(h)
            }
            None => None,
        };
        let mut locals: Vec<ChunkBuffers<'_>> = Vec::with_capacity(last - first);
        let mut rest = buffer;
        for c in first..last {
            let (here, tail) = rest.split_at_mut(view.chunk_start[c + 1] - view.chunk_start[c]);
            rest = tail;
            let samples = match head.take() {
                Some(h) => {
                    let (a, b) = h.split_at_mut(view.chunk_range(c).len().min(h.len()));
                    head = Some(b);
                    Some(a)
                }
                None => None,
            };
            locals.push((here, samples));
        }
        let results: Vec<R> = locals
            .into_par_iter()
            .enumerate()
            .map(|(i, (local, samples))| f(first + i, local, samples))
            .collect();
        for r in results {
            fold(r);
        }
        merge_batch(view, first..last, &scratch[..len], acc);
        first = last;
    }
}

/// One chunk's entries that fall in one merge block: the block, and the entries' range in the batch's
/// concatenated tables (and buffers).
#[derive(Debug, Clone, Copy)]
struct BlockRun {
    block: usize,
    entries: (usize, usize),
}

/// The runs of `chunks`' tables, block by block and, within a block, in chunk order. A chunk's table is
/// sorted, so its entries in one block are contiguous; it touches a few blocks (its pixels' triangles are
/// neighbours, and a subdivided mesh's vertices of one region sit in a few id ranges), so this is linear in
/// the tables' length, where searching every block for every chunk's entries is not.
fn block_runs(view: &ViewSamples, chunks: Range<usize>) -> Vec<BlockRun> {
    let base = view.chunk_start[chunks.start];
    let mut runs = Vec::new();
    for c in chunks {
        let ids = view.chunk_table(c);
        let start = view.chunk_start[c] - base;
        let mut i = 0;
        while i < ids.len() {
            let block = ids[i] as usize / MERGE_BLOCK;
            let end = ((block + 1) * MERGE_BLOCK).min(u32::MAX as usize) as u32;
            let j = i + ids[i..].partition_point(|&v| v < end);
            runs.push(BlockRun {
                block,
                entries: (start + i, start + j),
            });
            i = j;
        }
    }
    // Stable: within a block the runs stay in chunk order.
    runs.sort_by_key(|r| r.block);
    runs
}

/// Adds the chunk buffers of `chunks` (concatenated in `buffer`) into `acc`, in chunk order for every vertex:
/// in parallel over the merge blocks the chunks touch.
fn merge_batch<A: VertexSum>(
    view: &ViewSamples,
    chunks: Range<usize>,
    buffer: &[[f64; 4]],
    acc: &mut [A],
) {
    let base = view.chunk_start[chunks.start];
    let ids = &view.chunk_vertices[base..view.chunk_start[chunks.end]];
    let runs = block_runs(view, chunks);
    acc.par_chunks_mut(MERGE_BLOCK)
        .enumerate()
        .for_each(|(b, block)| {
            let lo = b * MERGE_BLOCK;
            let first = runs.partition_point(|r| r.block < b);
            for run in runs[first..].iter().take_while(|r| r.block == b) {
                let (i0, i1) = run.entries;
                for i in i0..i1 {
                    block[ids[i] as usize - lo].add_partial(&buffer[i]);
                }
            }
        });
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::raster::Raster;
    use crate::samples::{view_samples_from_raster, ImageRef, SAMPLE_CHUNK};

    fn strip(n: usize) -> ViewSamples {
        let faces: Vec<[u32; 3]> = (0..n as u32)
            .map(|i| [i % 97, (i * 7) % 101, i % 13])
            .collect();
        let raster = Raster {
            width: n as u32,
            height: 1,
            tri: (0..n as u32).collect(),
            bary: (0..n).map(|i| [(i % 5) as f32 * 0.1, 0.2]).collect(),
            depth: vec![1.0; n],
        };
        let image: Vec<f32> = (0..3 * n).map(|i| (i % 17) as f32 / 20.0).collect();
        let img = ImageRef {
            width: n as u32,
            height: 1,
            data: &image,
        };
        view_samples_from_raster(&raster, &faces, 101, img, None, 0.98, [0.0; 3]).unwrap()
    }

    #[test]
    fn scatter_matches_a_plain_loop_and_writes_per_sample_values() {
        let n = 70 * SAMPLE_CHUNK + 123; // more than one batch
        let view = strip(n);
        let mut expect = vec![[0.0f64; 4]; 101];
        for s in 0..view.len() {
            let ids = view.vertex_ids(s);
            let w = view.weights(s);
            for t in 0..3 {
                expect[ids[t] as usize][0] += w[t] * view.rgb(s)[0] as f64;
                expect[ids[t] as usize][3] += w[t];
            }
        }
        let mut acc = vec![[0.0f64; 4]; 101];
        let mut scratch = Vec::new();
        let mut per_sample = vec![-1.0f32; view.len()];
        let mut count = 0usize;
        let mut order = Vec::new();
        scatter_to_vertices(
            &view,
            &mut scratch,
            Some(&mut per_sample),
            &mut acc,
            |c, local, out| {
                let out = out.unwrap();
                let range = view.chunk_range(c);
                assert_eq!(out.len(), range.len());
                for (k, s) in range.clone().enumerate() {
                    let w = view.weights(s);
                    for (&l, wt) in view.corner[s].iter().zip(w) {
                        local[l as usize][0] += wt * view.rgb(s)[0] as f64;
                        local[l as usize][3] += wt;
                    }
                    out[k] = s as f32;
                }
                (c, range.len())
            },
            |(c, len)| {
                order.push(c);
                count += len;
            },
        );
        assert_eq!(count, view.len());
        assert_eq!(order, (0..view.chunk_count()).collect::<Vec<_>>());
        for (s, v) in per_sample.iter().enumerate() {
            assert_eq!(*v, s as f32);
        }
        for v in 0..101 {
            for q in [0, 3] {
                assert!((acc[v][q] - expect[v][q]).abs() < 1e-9 * expect[v][q].abs().max(1.0));
            }
        }
        // Into f32 totals (the robust stage's sums): the same sums to f32's precision.
        let mut narrow = vec![[0.0f32; 4]; 101];
        scatter_to_vertices(
            &view,
            &mut scratch,
            None,
            &mut narrow,
            |c, local, _| {
                for s in view.chunk_range(c) {
                    let w = view.weights(s);
                    for (&l, wt) in view.corner[s].iter().zip(w) {
                        local[l as usize][0] += wt * view.rgb(s)[0] as f64;
                        local[l as usize][3] += wt;
                    }
                }
            },
            |()| {},
        );
        for v in 0..101 {
            for q in [0, 3] {
                let got = f64::from(narrow[v][q]);
                assert!((got - expect[v][q]).abs() < 1e-5 * expect[v][q].abs().max(1.0));
            }
        }
    }

    #[test]
    fn chunked_sums_are_thread_count_independent() {
        let f = |r: Range<usize>| [r.map(|i| (i as f64).sin() * 1e-3).sum::<f64>()];
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| sum_over_chunks(100_000, 1000, f));
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap()
            .install(|| sum_over_chunks(100_000, 1000, f));
        assert_eq!(one[0].to_bits(), four[0].to_bits());
    }
}
