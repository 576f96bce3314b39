//! `hlr run --plan`: what a run would read, and the peak memory and time it is expected to need.
//!
//! A cluster queue (Slurm's `--mem`, `--time`) must be told before a job starts what it will take; a task that
//! asks for too little is killed, one that asks for too much waits longer and blocks others. The plan reads the
//! workspace exactly as the run does ([`crate::run::read_inputs`]: model, mesh; then every image's header,
//! checked against its camera), separates nothing and writes nothing, and turns the pixels and the mesh's size
//! into figures with a linear model whose coefficients were fitted to `/usr/bin/time -v` measurements of the
//! default `hlr run` (BENCHMARKS.md, "Planning a run": the command and every measurement).

use anyhow::Result;
use serde::Serialize;

use crate::cli::{MethodArg, OptimizerArg, RunArgs, VariantArg};
use crate::run::{encoding, image_file, image_header, read_inputs, Inputs};

/// A figure as a function of the input pixels P (all views together), the largest view's pixels p, the input
/// mesh's vertices V and the threads T:
/// `constant + pixel_coefficient · P^exponent + per_mesh_vertex · V + T · (per_thread + per_thread_view_coefficient · p^exponent)`.
///
/// The pixels' power is below 1 because the largest part of the run's memory and time is the fine diffuse
/// problem, whose vertices stop growing with the pixels (`--diffuse-resolution auto` subdivides within 2^24
/// vertices), and because the views' images are held one at a time; a linear fit in P and V was 26 % off at
/// both ends of the measured sizes. The thread term is each worker's buffers (a share of a view's rows) and
/// its allocator heap: 1 to 8 threads cost 58 to 130 MB at 4 × 200×150. BENCHMARKS.md, "Planning a run", has
/// every measurement and the fit.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SizeModel {
    /// At no pixel, no vertex and no thread: the binary and the fixed parts of the report page.
    pub constant: f64,
    /// The coefficient of the pixels' power.
    pub pixel_coefficient: f64,
    /// The pixels' exponent (of P and of p).
    pub exponent: f64,
    /// Per vertex of the input mesh (its rasters, stage 1, the per-vertex sums, the albedo mesh written).
    pub per_mesh_vertex: f64,
    /// Per thread.
    pub per_thread: f64,
    /// Per thread, the coefficient of the largest view's pixels' power.
    pub per_thread_view_coefficient: f64,
}

impl SizeModel {
    /// The figure at `pixels` (all views), `view_pixels` (the largest view), `vertices` and `threads`.
    pub fn at(&self, pixels: u64, view_pixels: u64, vertices: u64, threads: usize) -> f64 {
        let pow = |x: u64| (x as f64).powf(self.exponent);
        self.constant
            + self.pixel_coefficient * pow(pixels)
            + self.per_mesh_vertex * vertices as f64
            + threads as f64
                * (self.per_thread + self.per_thread_view_coefficient * pow(view_pixels))
    }
}

/// Peak resident memory in bytes (`/usr/bin/time -v`'s maximum resident set size of the default `hlr run`),
/// fitted in BENCHMARKS.md, "Planning a run": within 17 % of all 15 measurements (4 × 200×150 to
/// 12 × 6000×4000, 1 to 8 threads).
pub const PEAK_MEMORY_BYTES: SizeModel = SizeModel {
    constant: 4.967e7,
    pixel_coefficient: 908.15,
    exponent: 0.75,
    per_mesh_vertex: 2420.0,
    per_thread: 6.603e6,
    per_thread_view_coefficient: 1415.9,
};

/// CPU seconds (user + system) of the same runs at 2 threads, fitted there too: within 24 % of the 9
/// measurements (the CPU time barely changes with the threads).
pub const CPU_SECONDS: SizeModel = SizeModel {
    constant: 0.00866,
    pixel_coefficient: 1.9278e-5,
    exponent: 0.8,
    per_mesh_vertex: 1.966e-5,
    per_thread: 0.0,
    per_thread_view_coefficient: 0.0,
};

/// The share of N threads' time the run keeps busy (CPU seconds over N × wall seconds: 97-101 s over
/// 2 × 56-60 s at 12 × 6000×4000 on a quiet 2-core machine, BENCHMARKS.md): the wall time at N threads is
/// CPU / (N × this).
/// Beyond 2 threads it is a guess the measurements do not cover, so the wall estimate there is optimistic; a
/// cluster task should ask for time by the CPU seconds over its cores, with a margin.
pub const PARALLEL_EFFICIENCY: f64 = 0.85;

/// What the plan reports.
#[derive(Debug, Serialize)]
pub struct Plan {
    /// The workspace as found.
    pub workspace: std::path::PathBuf,
    /// `sparse` or `dense`.
    pub layout: colmap_io::Layout,
    /// The sparse model read.
    pub sparse_path: std::path::PathBuf,
    /// The image folder read.
    pub images_path: std::path::PathBuf,
    /// The mesh read (none for a single-image method).
    pub mesh: Option<std::path::PathBuf>,
    /// Images of the model (each read whole by the run).
    pub images: usize,
    /// Pixels of all images together.
    pub pixels: u64,
    /// The largest image, width and height.
    pub largest_image: [u32; 2],
    /// Input bytes of the image files.
    pub image_bytes: u64,
    /// Vertices of the input mesh (0 without one).
    pub mesh_vertices: u64,
    /// Triangles of the input mesh.
    pub mesh_triangles: u64,
    /// Threads the run would use (`--threads`, or every core).
    pub threads: usize,
    /// The estimates.
    pub estimate: Estimate,
    /// The model the estimates come from.
    pub model: Model,
}

/// The expected cost of the run.
#[derive(Debug, Serialize)]
pub struct Estimate {
    /// Peak resident memory, bytes.
    pub peak_memory_bytes: u64,
    /// CPU time, seconds (user + system): the wall time on one core.
    pub cpu_seconds: f64,
    /// Wall time at `threads`, seconds.
    pub wall_seconds: f64,
    /// Disk the output takes, bytes: 2 MiB (the report page), 1.5 times the image files (the highlight-free
    /// and specular images as stored, and the report's pictures) and 6 bytes a pixel (the two linear EXRs per
    /// view, run-length coded, and the confidence PNGs), as measured on `hlr synth` captures.
    pub output_bytes: u64,
}

/// The model's coefficients and what they were fitted on.
#[derive(Debug, Serialize)]
pub struct Model {
    /// Peak memory, bytes.
    pub peak_memory_bytes: SizeModel,
    /// CPU seconds.
    pub cpu_seconds: SizeModel,
    /// Busy share of the threads.
    pub parallel_efficiency: f64,
    /// Where the fit is written down.
    pub source: &'static str,
    /// What the fit does not cover, for this run's flags (empty where it does).
    pub caveats: Vec<String>,
}

/// Runs `hlr run --plan`.
pub fn run(args: &RunArgs, quiet: bool) -> Result<()> {
    let plan = plan(args, quiet || args.json)?;
    for c in &plan.model.caveats {
        tracing::warn!("plan: {c}");
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&plan)?);
    } else {
        print!("{}", summary(&plan));
    }
    Ok(())
}

/// Reads the workspace of `args` as `hlr run` would and estimates the run.
pub fn plan(args: &RunArgs, quiet: bool) -> Result<Plan> {
    let Inputs { ws, rec, mesh, .. } = read_inputs(args, quiet)?;
    let encoding = encoding(args);
    let (mut pixels, mut largest, mut image_bytes) = (0u64, [0u32; 2], 0u64);
    for im in &rec.images {
        let path = image_file(&ws, im)?;
        let (w, h, _) = image_header(&path, &rec, im, encoding)?;
        pixels += u64::from(w) * u64::from(h);
        if u64::from(w) * u64::from(h) > u64::from(largest[0]) * u64::from(largest[1]) {
            largest = [w, h];
        }
        image_bytes += std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    }
    let (mesh_vertices, mesh_triangles) = mesh
        .as_ref()
        .map_or((0, 0), |m| (m.vertices.len() as u64, m.faces.len() as u64));
    // The run's pool: `--threads`, else rayon's default (RAYON_NUM_THREADS, else every core this process may use).
    let threads = args.threads.unwrap_or_else(rayon::current_num_threads);
    let view_pixels = u64::from(largest[0]) * u64::from(largest[1]);
    let cpu_seconds = CPU_SECONDS
        .at(pixels, view_pixels, mesh_vertices, threads)
        .max(0.0);
    let wall_seconds = cpu_seconds / (threads as f64 * PARALLEL_EFFICIENCY).max(1.0);
    let peak = PEAK_MEMORY_BYTES
        .at(pixels, view_pixels, mesh_vertices, threads)
        .max(0.0);
    Ok(Plan {
        workspace: ws.root.clone(),
        layout: ws.layout,
        sparse_path: ws.sparse_dir.clone(),
        images_path: ws.images_dir.clone(),
        mesh: mesh.as_ref().and(ws.mesh.clone()),
        images: rec.images.len(),
        pixels,
        largest_image: largest,
        image_bytes,
        mesh_vertices,
        mesh_triangles,
        threads,
        estimate: Estimate {
            peak_memory_bytes: peak.round() as u64,
            cpu_seconds,
            wall_seconds,
            output_bytes: (2 << 20) + image_bytes * 3 / 2 + 6 * pixels,
        },
        model: Model {
            peak_memory_bytes: PEAK_MEMORY_BYTES,
            cpu_seconds: CPU_SECONDS,
            parallel_efficiency: PARALLEL_EFFICIENCY,
            source: "BENCHMARKS.md, \"Planning a run\"",
            caveats: caveats(args),
        },
    })
}

/// The flags under which the fit (made with the defaults) is not a measurement of this run.
fn caveats(args: &RunArgs) -> Vec<String> {
    let mut c = Vec::new();
    if args.method != MethodArg::Multiview {
        c.push(format!(
            "--method {}: fitted on the multi-view method; a single-image method needs less of both",
            args.method.name()
        ));
    }
    if args.variant == VariantArg::Paper {
        c.push(
            "--variant paper: fitted on the robust variant; the paper's uses less memory but its Adam stages \
             can take several times the time"
                .to_string(),
        );
    }
    if args.optimizer == OptimizerArg::Adam {
        c.push("--optimizer adam: fitted on the fast stage 1; Adam takes longer".to_string());
    }
    c
}

fn summary(p: &Plan) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let gib = |b: u64| b as f64 / f64::from(1u32 << 30);
    let _ = writeln!(s, "workspace           {}", p.workspace.display());
    let _ = writeln!(
        s,
        "images              {} ({:.1} Mpixel, largest {}x{}, {:.1} MiB of files) from {}",
        p.images,
        p.pixels as f64 / 1e6,
        p.largest_image[0],
        p.largest_image[1],
        p.image_bytes as f64 / f64::from(1u32 << 20),
        p.images_path.display()
    );
    match &p.mesh {
        Some(m) => {
            let _ = writeln!(
                s,
                "mesh                {} ({} vertices, {} triangles)",
                m.display(),
                p.mesh_vertices,
                p.mesh_triangles
            );
        }
        None => {
            let _ = writeln!(s, "mesh                none (single-image method)");
        }
    }
    let _ = writeln!(
        s,
        "expected            peak memory {:.2} GiB, {:.0} CPU seconds, {:.0} s wall at {} threads, output {:.2} GiB",
        gib(p.estimate.peak_memory_bytes),
        p.estimate.cpu_seconds,
        p.estimate.wall_seconds,
        p.threads,
        gib(p.estimate.output_bytes)
    );
    let _ = writeln!(s, "model               {}", p.model.source);
    s
}
