//! One evaluation of the objective and its gradient (the cost of one Adam step), for stage 1 (mirror model)
//! and stage 2 (dichromatic model), on 4 views of 1024² (≈ 4.2 Mpixel, the usable ones counted) of an
//! 82k-triangle icosphere; and the default variant's whole robust stage 2 (its default alternation rounds,
//! closed forms) on one 1024² view of a 1.3M-triangle icosphere (about one vertex per 1-2 pixels, as
//! `--diffuse-resolution auto` makes it).
//!
//! Throughput is the usable pixels (the data terms' Σ_j |Ω_j|) per second: criterion's Melem/s = Mpixel/s.
//! The id ends in the rayon thread count (`RAYON_NUM_THREADS` sets it); at `1t` it is the figure per core.
//! `cargo bench -p hlr-solver --bench energy`; `scripts/bench.sh` runs it with short settings.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hlr_solver::energy::{energy_and_gradient, Params, Problem, Scratch};
use hlr_solver::model::ReflectionModel;
use hlr_solver::robust::{robust_separation, RobustSettings};
use hlr_solver::sh::SH_COUNT;
use hlr_solver::Settings;

mod common;

/// Views of the energy problems.
const VIEWS: usize = 4;

/// A mid-range state: a light with some shape, a warm unit chromaticity, grey albedo and a little specular.
fn params(problem: &Problem, model: ReflectionModel) -> Params {
    let mut light = [0.0; SH_COUNT];
    light[..4].copy_from_slice(&[0.9, 0.15, 0.2, -0.1]);
    let c = [1.0f64, 0.8, 0.6];
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    let vertices = problem.vertex_count();
    let mirror = model == ReflectionModel::Mirror;
    Params {
        light,
        chroma: c.map(|x| x / n),
        albedo: vec![[0.5; 3]; vertices],
        k: if mirror {
            vec![0.3; vertices]
        } else {
            Vec::new()
        },
        g: if mirror {
            Vec::new()
        } else {
            problem.views.iter().map(|v| vec![0.05; v.len()]).collect()
        },
    }
}

fn energy(c: &mut Criterion) {
    let threads = rayon::current_num_threads();
    let weights = Settings::default().weights();
    let mesh = common::icosphere(6);
    let problem = common::problem(&mesh, VIEWS);
    let usable = problem.usable();
    eprintln!(
        "energy: {} triangles, {VIEWS} views of {}², {usable} usable pixels",
        mesh.faces.len(),
        common::SIDE
    );
    let mut group = c.benchmark_group("energy");
    group.throughput(Throughput::Elements(usable as u64));
    for (model, label) in [
        (ReflectionModel::Mirror, "stage1-mirror"),
        (ReflectionModel::Dichromatic, "stage2-dichromatic"),
    ] {
        let params = params(&problem, model);
        let mut grad = params.zeros_like();
        let mut scratch = Scratch::new(&problem);
        group.bench_function(BenchmarkId::new(label, format!("{threads}t")), |b| {
            b.iter(|| {
                black_box(energy_and_gradient(
                    &problem,
                    model,
                    black_box(&params),
                    weights,
                    &mut scratch,
                    &mut grad,
                ))
            })
        });
    }
    group.finish();

    // One view: the whole stage takes about 1 s per Mpixel and core, too long for several views.
    let fine = common::icosphere(8);
    let problem = common::problem(&fine, 1);
    let usable = problem.usable();
    let chroma = params(&problem, ReflectionModel::Dichromatic).chroma;
    let settings = RobustSettings::default();
    eprintln!(
        "robust: {} triangles, 1 view of {}², {usable} usable pixels, {} rounds",
        fine.faces.len(),
        common::SIDE,
        settings.iterations
    );
    let mut group = c.benchmark_group("robust");
    group.throughput(Throughput::Elements(usable as u64));
    group.bench_function(
        BenchmarkId::new(
            format!("stage2-{}-rounds", settings.iterations),
            format!("{threads}t"),
        ),
        |b| {
            b.iter(|| {
                black_box(robust_separation(
                    &problem,
                    chroma,
                    &settings,
                    None,
                    &mut |_, _| {},
                ))
            })
        },
    );
    group.finish();
}

criterion_group!(benches, energy);
criterion_main!(benches);
