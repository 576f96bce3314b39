//! Rasterizer throughput: one 1024² view (≈ 1.05 Mpixel) of an icosphere of 82k and of 1.3M triangles.
//! Throughput is the view's pixels per second (criterion's Melem/s = Mpixel/s); the id ends in the rayon
//! thread count (`RAYON_NUM_THREADS` sets it).
//!
//! `cargo bench -p hlr-solver --bench raster`; `scripts/bench.sh` runs it with short settings at 1 and 2
//! threads and puts the figures in its table.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

mod common;

fn raster(c: &mut Criterion) {
    let threads = rayon::current_num_threads();
    let view = common::ring(1).remove(0);
    let pixels = view.camera.width * view.camera.height;
    let mut group = c.benchmark_group("raster");
    group.throughput(Throughput::Elements(pixels));
    for (levels, label) in [(6, "82k-tri"), (8, "1.3M-tri")] {
        let mesh = common::icosphere(levels);
        let covered = common::raster(&mesh, &view).covered_count();
        eprintln!(
            "raster/{label}: {} triangles, {pixels} pixels, {covered} covered",
            mesh.faces.len()
        );
        group.bench_function(BenchmarkId::new(label, format!("{threads}t")), |b| {
            b.iter(|| black_box(common::raster(black_box(&mesh), &view)))
        });
    }
    group.finish();
}

criterion_group!(benches, raster);
criterion_main!(benches);
