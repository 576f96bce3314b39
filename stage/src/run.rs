//! `hlr run`: read a COLMAP workspace, separate every image, write the highlight-free workspace.
//!
//! Output (DESIGN.md, "Outputs"): for the sparse layout `O/images/<name>` (same name, format, bit depth and
//! size as the input), `O/sparse/0` (the input model, copied) and `O/database.db` (copied); for a dense input
//! `O/dense/{images,sparse,stereo}` as `image_undistorter` lays them. Beside them `O/hlr/`: `specular/<name>`,
//! `diffuse-linear/<name>.exr`, `specular-linear/<name>.exr`, `lighting.json`, `albedo.ply`, `report.json`.
//! The whole folder appears at once (see [`crate::output`]); the input is only read.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use colmap_io::{
    read_image_header, read_image_stored, read_metadata, read_ply, read_reconstruction, write_exr,
    write_image_with_metadata, write_ply, Encoding, ImageInfo, ImageMetadata, Layout, Mesh,
    Reconstruction, RgbImage, StoredImage, Workspace,
};
use hlr_solver::image_slot::ImageSlot;
use hlr_solver::model::ReflectionModel;
use hlr_solver::pipeline::{
    separate_into, specular_rgb_into, SceneInput, Separation, Settings, ViewCounts, ViewInput,
    ViewSeparation, ViewSink,
};
use hlr_solver::samples::ImageRef;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::json;

use crate::cli::{InputEncoding, ModelArg, RunArgs};
use crate::output::AtomicOutput;
use crate::output_lock::OutputLock;
use crate::report::ViewThumbnail;
use crate::single_image::{self, LightChroma};

/// One input view: its header read, its pixels read when first needed.
struct LoadedView {
    /// Index into the reconstruction's images.
    image_index: usize,
    /// The image as the file stores it (8-bit codes take a quarter of linear floats' memory), in a slot that
    /// reads the file when the separation first asks for it, which the separation lets go of once the view is
    /// sampled and which reads the file again for its outputs: at full resolution the twelve images would
    /// otherwise stay resident through the longest phase.
    image: ImageSlot,
    /// How the file was stored, to write the output the same way.
    info: ImageInfo,
    /// The file's metadata (EXIF, ICC, XMP, text chunks, ...), carried into every image made from it.
    metadata: ImageMetadata,
}

/// An input image found damaged and, with `--skip-bad-images`, copied through unchanged instead of separated.
struct SkippedImage {
    /// Index into the reconstruction's images.
    image_index: usize,
    /// The file.
    path: PathBuf,
    /// What is wrong with it.
    reason: String,
}

/// What `hlr run` reads before it separates anything: the workspace found, its model, and the mesh where the
/// method needs one. `hlr run --plan` ([`crate::plan`]) reads exactly this and stops, so that the estimate
/// describes the inputs the run would take, and a workspace the run would refuse is refused by the plan too.
pub(crate) struct Inputs {
    /// The workspace, its parts found or overridden.
    pub ws: Workspace,
    /// The sparse model.
    pub rec: Reconstruction,
    /// The single-image method, `None` for the multi-view one.
    pub method: Option<hlr_solver::baseline::Baseline>,
    /// The single-image methods' illuminant.
    pub light: LightChroma,
    /// The mesh, where the method needs one.
    pub mesh: Option<Mesh>,
}

/// Finds and reads the workspace of `args` (model, mesh), and checks what needs no image: the model has
/// images, and their names are safe relative paths.
pub(crate) fn read_inputs(args: &RunArgs, quiet: bool) -> Result<Inputs> {
    let ws = Workspace::discover(&args.ws.workspace, &args.ws.overrides())?;
    if let Some(choice) = &ws.choice {
        tracing::info!("{choice}");
    }
    let (rec, format) = read_reconstruction(&ws.sparse_dir)?;
    let method = args.method.baseline();
    let light = crate::single_image::light_chroma_from_arg(&args.light_chroma)?;
    let needs_mesh = method.is_none() || light == LightChroma::Multiview;
    let mesh = if needs_mesh {
        Some(load_mesh(&ws, &rec, format, quiet)?)
    } else {
        if !quiet {
            eprintln!(
                "hlr: {} on {} images from {} (single-image method: no mesh used)",
                args.method.name(),
                rec.images.len(),
                ws.images_dir.display()
            );
        }
        None
    };
    if rec.images.is_empty() {
        bail!("{}: the model has no images", ws.sparse_dir.display());
    }
    for im in &rec.images {
        crate::output::checked_relative(&im.name).with_context(|| {
            format!(
                "{}: image {} has an unsafe name",
                ws.sparse_dir.display(),
                im.image_id
            )
        })?;
    }
    Ok(Inputs {
        ws,
        rec,
        method,
        light,
        mesh,
    })
}

/// The output folder of `args`; clap requires `--out` unless `--plan` is given, and only a plan runs without it.
fn out_path(args: &RunArgs) -> Result<&Path> {
    args.out
        .as_deref()
        .context("--out is required (only `hlr run --plan` runs without it)")
}

/// Runs `hlr run` (or, with `--plan`, only says what it would read and need: [`crate::plan`]).
pub fn run(args: &RunArgs, quiet: bool) -> Result<()> {
    if args.plan {
        return crate::plan::run(args, quiet);
    }
    let t_start = Instant::now();
    let out_dir = out_path(args)?;
    // First of all, so that a second run on the same output stops at once: the lock of `O`, held until the
    // output is renamed into place (or removed).
    let lock = OutputLock::acquire(out_dir)?;
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting --threads")?;
    }
    if out_dir.exists() && !args.overwrite {
        bail!(
            "{}: output folder already exists (pass --overwrite to replace it)",
            out_dir.display()
        );
    }
    let Inputs {
        ws,
        rec,
        method,
        light,
        mesh,
    } = read_inputs(args, quiet)?;
    let encoding = encoding(args);

    let t_read = Instant::now();
    let (views, skipped) = load_views(&ws, &rec, encoding, args.skip_bad_images, quiet)?;
    let read_s = t_read.elapsed().as_secs_f64();

    // The single-image methods work on linear floats: decoded for them only (the multi-view method reads the
    // stored codes, and decodes one view at a time where it needs floats).
    let linear: Vec<RgbImage> = if method.is_some() {
        views
            .par_iter()
            .map(|v| Ok(v.image.get().map_err(anyhow::Error::msg)?.linear()))
            .collect::<Result<_>>()?
    } else {
        Vec::new()
    };
    let images: Vec<ImageRef<'_>> = linear.iter().map(ImageRef::from).collect();
    let settings = settings_from_args(args, encoding, &views);
    // The output folder is begun before the solve: the multi-view separation hands each view's images over
    // as soon as they are made, and they are written and dropped at once (one view's outputs in memory).
    let out = AtomicOutput::begin_locked(lock, out_dir, args.overwrite)?;
    let images_rel = match ws.layout {
        Layout::Sparse => "images",
        Layout::Dense => "dense/images",
    };
    // The damaged images skipped: the next pass gets them as they are.
    for s in &skipped {
        let name = &rec.images[s.image_index].name;
        out.copy_in(&s.path, &format!("{images_rel}/{name}"))?;
    }
    let t_solve = Instant::now();
    let mut views_write_s = 0.0;
    let view_name = |j: usize| rec.images[views[j].image_index].name.as_str();
    let multiview = |mesh: &Mesh, on_view: &mut ViewSink<'_>| {
        separate_multiview(&ws, &rec, &views, mesh, &settings, quiet, on_view)
    };
    // Writes every view of a separation made whole (the single-image methods), side by side.
    let write_all = |sep: Separation| -> Result<Separation<ViewCounts>> {
        let Separation {
            light,
            chroma,
            albedo,
            k,
            views: made,
            stages,
            shares,
        } = sep;
        let counts = made
            .into_par_iter()
            .enumerate()
            .map(|(j, vs)| {
                let input = views[j].image.get().map_err(anyhow::Error::msg)?;
                let view = (j, view_name(j), &*input);
                write_view(&out, images_rel, view, &views[j], vs, chroma)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Separation {
            light,
            chroma,
            albedo,
            k,
            views: counts,
            stages,
            shares,
        })
    };
    let sep = match (method, light, mesh.as_ref()) {
        (None, _, Some(mesh)) => {
            let off = args.off_mesh.baseline();
            let mut failed = None;
            let sep = multiview(mesh, &mut |j, chroma, mut vs| {
                let t = Instant::now();
                // The separation holds the view's image until this returns: no second read.
                let done = views[j]
                    .image
                    .get()
                    .map_err(anyhow::Error::msg)
                    .and_then(|input| {
                        if let Some(m) = off {
                            let linear = input.linear();
                            single_image::fill_off_mesh(
                                &mut vs,
                                m,
                                &ImageRef::from(&linear),
                                chroma,
                            )?;
                        }
                        let view = (j, view_name(j), &*input);
                        write_view(&out, images_rel, view, &views[j], vs, chroma)
                    });
                views_write_s += t.elapsed().as_secs_f64();
                match done {
                    Ok(_) => ControlFlow::Continue(()),
                    Err(e) => {
                        failed = Some(e);
                        ControlFlow::Break(())
                    }
                }
            })?;
            if let Some(e) = failed {
                return Err(e);
            }
            sep
        }
        (Some(b), LightChroma::Multiview, Some(mesh)) => {
            let chroma = multiview(mesh, &mut |_, _, _| ControlFlow::Continue(()))?.chroma;
            write_all(single_image::separation_from_single_image(
                b, &images, chroma,
            )?)?
        }
        (Some(b), LightChroma::Given(c), _) => {
            write_all(single_image::separation_from_single_image(b, &images, c)?)?
        }
        (Some(b), _, _) => {
            let c = single_image::capture_illuminant_iic(&images)?;
            write_all(single_image::separation_from_single_image(b, &images, c)?)?
        }
        (None, _, None) => bail!("the multi-view method needs a mesh"),
    };
    let solve_s = t_solve.elapsed().as_secs_f64() - views_write_s;

    let t_write = Instant::now();
    write_model_and_mesh(&out, &ws, &sep, mesh.as_ref())?;
    let write_s = views_write_s + t_write.elapsed().as_secs_f64();
    // The decoded inputs are done with (the report page reads the files): at full resolution they are
    // gigabytes the page would otherwise add to.
    drop(images);
    drop(linear);
    for v in &views {
        v.image.release();
    }
    let total_s = t_start.elapsed().as_secs_f64();
    let report = report_json(
        args,
        &ws,
        &rec,
        &views,
        &sep,
        &settings,
        &skipped,
        [read_s, solve_s, write_s, total_s],
    );
    std::fs::write(
        out.file("hlr/report.json")?,
        serde_json::to_string_pretty(&report)?,
    )
    .context("writing report.json")?;
    std::fs::write(
        out.file("hlr/lighting.json")?,
        serde_json::to_string_pretty(&lighting_json(&sep))?,
    )
    .context("writing lighting.json")?;
    // The page to look at the run; a failure costs only the page (`hlr report O` rebuilds it), not the run.
    let t_page = Instant::now();
    if let Err(e) = crate::report::write_report(out.root(), None) {
        tracing::warn!("writing the report page failed (rebuild it with `hlr report`): {e:#}");
    }
    tracing::debug!(
        seconds = t_page.elapsed().as_secs_f64(),
        "report page written"
    );
    let final_dir = out.commit()?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else if !quiet {
        print!(
            "{}",
            summary_from(
                &sep,
                &rec,
                &skipped,
                &final_dir,
                [read_s, solve_s, write_s, total_s]
            )
        );
    }
    Ok(())
}

/// Reads the mesh the workspace names (an error naming the COLMAP command that makes one when there is none),
/// says in one line what the run uses, and logs the mesh's tolerated defects.
fn load_mesh(
    ws: &Workspace,
    rec: &Reconstruction,
    format: colmap_io::SparseFormat,
    quiet: bool,
) -> Result<Mesh> {
    let mesh_path = ws.mesh.clone().ok_or_else(|| ws.missing_mesh_error())?;
    let mesh = read_ply(&mesh_path)?;
    if !quiet {
        eprintln!(
            "hlr: {} layout: {} images from {}, model {} ({:?}, {} cameras), mesh {} ({} vertices, {} faces)",
            match ws.layout {
                Layout::Sparse => "sparse",
                Layout::Dense => "dense",
            },
            rec.images.len(),
            ws.images_dir.display(),
            ws.sparse_dir.display(),
            format,
            rec.cameras.len(),
            mesh_path.display(),
            mesh.vertices.len(),
            mesh.faces.len()
        );
    }
    let defects = mesh.defects();
    if defects != colmap_io::MeshDefects::default() {
        tracing::debug!(
            "mesh defects (tolerated): {} zero-area faces, {} duplicate faces, {} unreferenced vertices, {} boundary edges, {} non-manifold edges",
            defects.zero_area_faces,
            defects.duplicate_faces,
            defects.unreferenced_vertices,
            defects.boundary_edges,
            defects.non_manifold_edges
        );
    }
    Ok(mesh)
}

/// The multi-view separation of every view (the paper's method or the robust variant, per `settings`).
fn separate_multiview(
    ws: &Workspace,
    rec: &Reconstruction,
    views: &[LoadedView],
    mesh: &Mesh,
    settings: &Settings,
    quiet: bool,
    on_view: &mut ViewSink<'_>,
) -> Result<Separation<ViewCounts>> {
    let colors: Option<Vec<[f32; 3]>> = mesh.colors.as_ref().map(|c| {
        c.iter()
            .map(|c| c.map(colmap_io::srgb::linear_from_srgb8))
            .collect()
    });
    let cameras: Vec<&colmap_io::Camera> = views
        .iter()
        .map(|v| {
            let im = &rec.images[v.image_index];
            rec.camera(im.camera_id).with_context(|| {
                format!(
                    "{}: image {} refers to camera {}, which the model lacks",
                    ws.sparse_dir.display(),
                    im.name,
                    im.camera_id
                )
            })
        })
        .collect::<Result<_>>()?;
    let input = SceneInput {
        vertices: &mesh.vertices,
        faces: &mesh.faces,
        normals: mesh.normals.as_deref(),
        colors: colors.as_deref(),
        views: views
            .iter()
            .zip(&cameras)
            .map(|(v, cam)| {
                let im = &rec.images[v.image_index];
                ViewInput {
                    name: &im.name,
                    camera: cam,
                    cam_from_world: im.cam_from_world,
                    image: (&v.image).into(),
                    saturated: None,
                }
            })
            .collect(),
    };
    let bar = progress_bar(
        quiet,
        settings.max_iters as u64
            * if settings.model == ReflectionModel::Mirror {
                1
            } else {
                2
            },
    );
    let mut last_model = None;
    let on_iteration = &mut |model, it, terms: &hlr_solver::energy::EnergyTerms| {
        if last_model != Some(model) {
            last_model = Some(model);
            bar.set_message(format!("stage {}", model_name(model)));
        }
        // Every iterate (indicatif limits the redraws): a fast-optimiser sweep can take seconds at full
        // resolution, an Adam step milliseconds.
        bar.set_message(format!(
            "stage {} it {it} E={:.3e}",
            model_name(model),
            terms.total
        ));
        bar.inc(1);
    };
    // At full resolution a view's outputs take seconds to make and write: the bar counts them.
    let count = views.len();
    let mut written = 0;
    let on_view = &mut |j: usize, chroma, view| {
        let flow = on_view(j, chroma, view);
        written += 1;
        bar.set_message(format!(
            "output images: {written}/{count} views written ({})",
            rec.images[views[j].image_index].name
        ));
        flow
    };
    let sep = separate_into(&input, settings, on_iteration, on_view)
        .with_context(|| format!("separating the views of {}", ws.root.display()))?;
    bar.finish_and_clear();
    for (v, vs) in views.iter().zip(&sep.views) {
        if vs.covered == 0 {
            tracing::warn!(
                "{}: the mesh covers no pixel of this view; it is copied unchanged",
                rec.images[v.image_index].name
            );
        }
    }

    Ok(sep)
}

fn model_name(m: ReflectionModel) -> &'static str {
    match m {
        ReflectionModel::Mirror => "1 (mirror)",
        ReflectionModel::Dichromatic => "2 (dichromatic)",
    }
}

fn progress_bar(quiet: bool, len: u64) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// How the run decodes 8/16-bit images (`--input-encoding`).
pub(crate) fn encoding(args: &RunArgs) -> Encoding {
    match args.input_encoding {
        InputEncoding::Srgb => Encoding::Srgb,
        InputEncoding::Linear => Encoding::Linear,
    }
}

/// The file of model image `im`, which must exist (an error naming it, the model, and `--images`).
pub(crate) fn image_file(ws: &Workspace, im: &colmap_io::Image) -> Result<PathBuf> {
    let path = ws.images_dir.join(&im.name);
    if !path.is_file() {
        bail!(
            "{}: image file does not exist (image {} of the model {}; pass --images if the images are elsewhere)",
            path.display(),
            im.image_id,
            ws.sparse_dir.display()
        );
    }
    Ok(path)
}

/// The header of image `im`'s file at `path` (size, format), checked against its camera's size: what the run
/// and the plan know of an image without decoding its pixels.
pub(crate) fn image_header(
    path: &Path,
    rec: &Reconstruction,
    im: &colmap_io::Image,
    encoding: Encoding,
) -> Result<(u32, u32, ImageInfo)> {
    let (width, height, info) = read_image_header(path, encoding)?;
    let cam = rec.camera(im.camera_id).with_context(|| {
        format!(
            "image {} refers to camera {}, which the model lacks",
            im.name, im.camera_id
        )
    })?;
    colmap_io::check_dimensions(path, (width, height), cam.width, cam.height)?;
    Ok((width, height, info))
}

/// Checks every image of the model (in parallel): that it is whole ([`colmap_io::check_image_integrity`]: a
/// damaged one fails the run, or with `skip_bad` is set aside, before anything is written), and its header
/// against its camera's size. The pixels are read when the separation first needs them.
fn load_views(
    ws: &Workspace,
    rec: &Reconstruction,
    encoding: Encoding,
    skip_bad: bool,
    quiet: bool,
) -> Result<(Vec<LoadedView>, Vec<SkippedImage>)> {
    let bar = progress_bar(quiet, rec.images.len() as u64);
    bar.set_message("reading images");
    let checked = rec
        .images
        .par_iter()
        .enumerate()
        .map(|(i, im)| {
            let path = image_file(ws, im)?;
            match colmap_io::check_image_integrity(&path) {
                Ok(()) => {}
                Err(colmap_io::Error::Damaged { what, .. }) if skip_bad => {
                    bar.inc(1);
                    return Ok(Err(SkippedImage { image_index: i, path, reason: what }));
                }
                Err(e @ colmap_io::Error::Damaged { .. }) => {
                    return Err(anyhow::Error::new(e).context(format!(
                        "image {} of the model is damaged (pass --skip-bad-images to copy such images through unchanged and leave them out)",
                        im.name
                    )))
                }
                Err(e) => return Err(e.into()),
            }
            // The header now, the pixels when the separation first needs them (each view's image is
            // decoded while the view before it is worked on: BENCHMARKS.md).
            let (width, height, info) = image_header(&path, rec, im, encoding)?;
            let reread = path.clone();
            let image = ImageSlot::unread(width, height, move || {
                read_image_stored(&reread, encoding)
                    .map(|(image, _)| image)
                    .map_err(|e| format!("reading the image: {e}"))
            });
            // A container whose metadata cannot be parsed costs only its metadata (the pixels' decode, later,
            // is what decides whether the file is usable).
            let metadata = read_metadata(&path).unwrap_or_else(|e| {
                tracing::warn!("{e}: the outputs made from it carry no metadata");
                ImageMetadata::default()
            });
            bar.inc(1);
            Ok(Ok(LoadedView { image_index: i, image, info, metadata }))
        })
        .collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    let (mut views, mut skipped) = (Vec::new(), Vec::new());
    for c in checked {
        match c {
            Ok(v) => views.push(v),
            Err(s) => skipped.push(s),
        }
    }
    for s in &skipped {
        tracing::warn!(
            "{}: damaged ({}); copied through unchanged and left out of the separation (--skip-bad-images)",
            s.path.display(),
            s.reason
        );
    }
    if views.is_empty() {
        bail!(
            "{}: every image of the model is damaged; nothing to separate",
            ws.images_dir.display()
        );
    }
    report_metadata(&views);
    Ok((views, skipped))
}

/// Says once per run what of the inputs' metadata the outputs keep and what their format cannot keep.
fn report_metadata(views: &[LoadedView]) {
    let mut carried: Vec<&str> = Vec::new();
    let mut lost: Vec<(&str, usize)> = Vec::new();
    for v in views {
        for c in v.metadata.carried() {
            if !carried.contains(&c.as_str()) {
                carried.push(c);
            }
        }
        for n in v.metadata.not_carried() {
            match lost.iter_mut().find(|(name, _)| *name == n.as_str()) {
                Some((_, count)) => *count += 1,
                None => lost.push((n, 1)),
            }
        }
    }
    if !carried.is_empty() {
        tracing::info!(
            "the outputs keep the inputs' metadata: {}",
            carried.join(", ")
        );
    }
    if !lost.is_empty() {
        let format = views
            .iter()
            .find(|v| !v.metadata.not_carried().is_empty())
            .map_or("the", |v| match v.info.format {
                colmap_io::FileFormat::Tiff => "TIFF",
                colmap_io::FileFormat::Jpeg => "JPEG",
                colmap_io::FileFormat::Png => "PNG",
                colmap_io::FileFormat::Exr => "EXR",
            });
        let list: Vec<String> = lost
            .iter()
            .map(|(name, n)| format!("{name} ({n} of {} images)", views.len()))
            .collect();
        tracing::warn!(
            "metadata the {format} outputs cannot carry as hlr writes them, left out: {}",
            list.join(", ")
        );
    }
}

/// The solver's settings from the flags. The saturation level is "0.98 of full scale" of the stored values,
/// converted to linear for sRGB-encoded integer images.
fn settings_from_args(args: &RunArgs, encoding: Encoding, views: &[LoadedView]) -> Settings {
    let integer = views
        .iter()
        .all(|v| v.info.format != colmap_io::FileFormat::Exr);
    let saturation = if integer && encoding == Encoding::Srgb {
        colmap_io::srgb::linear_from_srgb(args.saturation as f32)
    } else {
        args.saturation as f32
    };
    Settings {
        model: match args.model {
            ModelArg::Mirror => ReflectionModel::Mirror,
            ModelArg::Dichromatic => ReflectionModel::Dichromatic,
        },
        variant: match args.variant {
            crate::cli::VariantArg::Paper => hlr_solver::Variant::Paper,
            crate::cli::VariantArg::Robust => hlr_solver::Variant::Robust,
        },
        diffuse_resolution: match args.diffuse_resolution {
            crate::cli::DiffuseResolutionArg::Auto => hlr_solver::DiffuseResolution::Auto,
            crate::cli::DiffuseResolutionArg::Levels(n) => hlr_solver::DiffuseResolution::Levels(n),
        },
        robust: hlr_solver::robust::RobustSettings {
            prior: args.specular_prior,
            ratio_weight: args.ratio_weight,
            iterations: args.robust_rounds as usize,
            relaxation: args.robust_relaxation,
            ..Default::default()
        },
        evidence: hlr_solver::specular::evidence::EvidenceSettings {
            enabled: args.evidence == crate::cli::Switch::On,
            noise_z: args.evidence_z,
            off_line: args.evidence_off_line,
            radius_px: args.misregistration_px.px(),
            spread: args.evidence_spread,
            region: args.evidence_region,
        },
        sheen: args.common_sheen == crate::cli::Switch::On,
        stage1_grid: args.stage1_grid,
        optimizer: match args.optimizer {
            crate::cli::OptimizerArg::Auto => hlr_solver::Optimizer::Auto,
            crate::cli::OptimizerArg::Fast => hlr_solver::Optimizer::Fast,
            crate::cli::OptimizerArg::Adam => hlr_solver::Optimizer::Adam,
        },
        lambda_nn: args.lambda_nn,
        lambda_osp: args.lambda_osp,
        no_nn: args.no_nn,
        no_osp: args.no_osp,
        no_mirror_init: args.no_mirror_init,
        max_iters: args.max_iters,
        saturation,
        ..Settings::default()
    }
}

fn rgb_image(width: u32, height: u32, data: Vec<f32>) -> RgbImage {
    RgbImage {
        width,
        height,
        data,
    }
}

/// Writes view `name`'s images into the partial output: the highlight-free image under `images_rel` as the input
/// was stored (`loaded.info`, with the input's metadata), and under `hlr/` the specular image (with it too) and the linear EXR of the specular and the
/// diffuse (two at a time), and the report page's thumbnails of view `index` (`input` is its image as
/// stored). Takes the view's images by value (they move into the files' buffers) and returns what stays of it.
///
/// Each full-resolution image goes as soon as its files are written, and the diffuse's buffer is the
/// specular's RGB next: at 24 Mpixel each is 288 MB, and the first views' outputs are the run's peak of
/// memory, beside the samples of the views still to come.
fn write_view(
    out: &AtomicOutput,
    images_rel: &str,
    (index, name, input): (usize, &str, &StoredImage),
    loaded: &LoadedView,
    vs: ViewSeparation,
    chroma: [f64; 3],
) -> Result<ViewCounts> {
    let counts = vs.counts();
    let (info, metadata) = (&loaded.info, &loaded.metadata);
    let (w, h) = (vs.width, vs.height);
    let ViewSeparation {
        specular,
        highlight_free,
        diffuse,
        confidence,
        ..
    } = vs;
    let assets = out.root().join(crate::report::REPORT_ASSETS);
    // The page's pictures cost only the page when they fail (it then makes them from the files).
    let thumbnail = |of: ViewThumbnail<'_>| {
        let made = std::fs::create_dir_all(&assets)
            .with_context(|| format!("creating {}", assets.display()))
            .and_then(|()| crate::report::write_view_thumbnail(&assets, index, of));
        if let Err(e) = made {
            tracing::warn!("{name}: the report page's thumbnails were not written: {e:#}");
        }
    };
    let t0 = std::time::Instant::now();
    let diffuse = rgb_image(w, h, diffuse);
    // The confidence map (one byte a pixel) is encoded beside the diffuse EXR.
    let (confidence_png, diffuse_exr) = rayon::join(
        || {
            if confidence.is_empty() {
                Ok(())
            } else {
                write_confidence(out, name, w, h, &confidence)
            }
        },
        || -> Result<()> {
            write_exr(
                out.file(&format!("hlr/diffuse-linear/{name}.exr"))?,
                &diffuse,
            )?;
            Ok(())
        },
    );
    confidence_png.and(diffuse_exr)?;
    drop(confidence);
    let mut spec = diffuse;
    specular_rgb_into(&specular, chroma, &mut spec.data);
    drop(specular);
    tracing::debug!(
        view = name,
        diffuse_exr_s = t0.elapsed().as_secs_f64(),
        "view's diffuse EXR written"
    );
    let (clean, spec_files) = rayon::join(
        || -> Result<()> {
            let t0 = std::time::Instant::now();
            let clean = rgb_image(w, h, highlight_free);
            write_image_with_metadata(
                out.file(&format!("{images_rel}/{name}"))?,
                &clean,
                info,
                metadata,
            )?;
            let t1 = std::time::Instant::now();
            thumbnail(ViewThumbnail::Input(input));
            thumbnail(ViewThumbnail::Clean(&clean));
            tracing::debug!(
                view = name,
                clean_s = (t1 - t0).as_secs_f64(),
                thumbnails_s = t1.elapsed().as_secs_f64(),
                "view's clean image and thumbnails written"
            );
            Ok(())
        },
        || -> Result<()> {
            let t0 = std::time::Instant::now();
            write_image_with_metadata(
                out.file(&format!("hlr/specular/{name}"))?,
                &spec,
                info,
                metadata,
            )?;
            let t1 = std::time::Instant::now();
            thumbnail(ViewThumbnail::Specular(&spec));
            write_exr(out.file(&format!("hlr/specular-linear/{name}.exr"))?, &spec)?;
            tracing::debug!(
                view = name,
                specular_s = (t1 - t0).as_secs_f64(),
                specular_exr_s = t1.elapsed().as_secs_f64(),
                "view's specular image, thumbnail and EXR written"
            );
            Ok(())
        },
    );
    clean.and(spec_files)?;
    Ok(counts)
}

/// The grey 8-bit PNG of a view's per-pixel confidence that it holds a highlight (0-255, linear codes), at
/// `hlr/confidence/<name>.png`: where it is 0 the output is the input.
fn write_confidence(
    out: &AtomicOutput,
    name: &str,
    w: u32,
    h: u32,
    confidence: &[u8],
) -> Result<()> {
    colmap_io::write_grey8_png(
        out.file(&format!("hlr/confidence/{name}.png"))?,
        w,
        h,
        confidence,
    )?;
    Ok(())
}

/// Writes the copied model and database (and the dense layout's stereo files) and `hlr/albedo.ply` into the
/// partial output.
fn write_model_and_mesh(
    out: &AtomicOutput,
    ws: &Workspace,
    sep: &Separation<ViewCounts>,
    mesh: Option<&Mesh>,
) -> Result<()> {
    let sparse_rel = match ws.layout {
        Layout::Sparse => "sparse/0",
        Layout::Dense => "dense/sparse",
    };
    copy_model_files(out, &ws.sparse_dir, sparse_rel)?;
    if let Some(db) = &ws.database {
        out.copy_in(db, "database.db")?;
    }
    if ws.layout == Layout::Dense {
        copy_stereo_layout(out, ws)?;
    }
    // The albedo per vertex of the input mesh (a single-image run has neither).
    if let Some(mesh) = mesh.filter(|m| m.vertices.len() == sep.albedo.len()) {
        let albedo_mesh = Mesh {
            vertices: mesh.vertices.clone(),
            normals: mesh.normals.clone(),
            colors: Some(
                sep.albedo
                    .iter()
                    .map(|a| {
                        let c = sep.chroma;
                        [0, 1, 2].map(|i| colmap_io::srgb::srgb8_from_linear((a[i] * c[i]) as f32))
                    })
                    .collect(),
            ),
            faces: mesh.faces.clone(),
        };
        write_ply(out.file("hlr/albedo.ply")?, &albedo_mesh)?;
    }
    Ok(())
}

/// Copies the model's files (cameras, images, points3D, rigs, frames; binary or text) unchanged.
fn copy_model_files(out: &AtomicOutput, dir: &Path, rel: &str) -> Result<()> {
    for stem in ["cameras", "images", "points3D", "rigs", "frames"] {
        for ext in ["bin", "txt"] {
            let src = dir.join(format!("{stem}.{ext}"));
            if src.is_file() {
                out.copy_in(&src, &format!("{rel}/{stem}.{ext}"))?;
            }
        }
    }
    Ok(())
}

/// The rest of `image_undistorter`'s layout: `stereo/` with its configuration files and empty map folders, and
/// the `run-colmap-*.sh` scripts, so `patch_match_stereo` runs on the output as on the input.
fn copy_stereo_layout(out: &AtomicOutput, ws: &Workspace) -> Result<()> {
    let Some(dense) = &ws.dense_dir else {
        return Ok(());
    };
    for f in [
        "stereo/patch-match.cfg",
        "stereo/fusion.cfg",
        "run-colmap-geometric.sh",
        "run-colmap-photometric.sh",
    ] {
        let src = dense.join(f);
        if src.is_file() {
            out.copy_in(&src, &format!("dense/{f}"))?;
        }
    }
    for d in ["depth_maps", "normal_maps", "consistency_graphs"] {
        let p: PathBuf = out.root().join("dense/stereo").join(d);
        std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
    }
    Ok(())
}

fn lighting_json(sep: &Separation<ViewCounts>) -> serde_json::Value {
    json!({
        "sh_coefficients": sep.light,
        "sh_order": 2,
        "chromaticity": sep.chroma,
        "stages": sep.stages,
    })
}

#[allow(clippy::too_many_arguments)]
fn report_json(
    args: &RunArgs,
    ws: &Workspace,
    rec: &Reconstruction,
    views: &[LoadedView],
    sep: &Separation<ViewCounts>,
    settings: &Settings,
    skipped: &[SkippedImage],
    [read_s, solve_s, write_s, total_s]: [f64; 4],
) -> serde_json::Value {
    json!({
        "workspace": ws.root,
        "layout": ws.layout,
        "sparse_path": ws.sparse_dir,
        "images_path": ws.images_dir,
        "mesh": ws.mesh,
        "mesh_origin": ws.mesh.as_deref().and_then(crate::sparse_mesh::read_origin)
            .map(|o| crate::sparse_mesh::origin_line(&o)),
        "output": args.out.as_deref(),
        "settings": {
            "model": format!("{:?}", settings.model).to_lowercase(),
            "variant": format!("{:?}", settings.variant).to_lowercase(),
            "stage1_grid": settings.stage1_grid,
            "optimizer": format!(
                "{:?}",
                settings.optimizer.resolved(
                    settings.model == ReflectionModel::Dichromatic
                        && settings.variant == hlr_solver::Variant::Robust
                )
            )
            .to_lowercase(),
            "specular_prior": settings.robust.prior,
            "ratio_weight": settings.robust.ratio_weight,
            "evidence": settings.evidence,
            "common_sheen": settings.sheen,
            "robust_rounds": settings.robust.iterations,
            "robust_relaxation": settings.robust.relaxation,
            "lambda_nn": settings.lambda_nn,
            "lambda_osp": settings.lambda_osp,
            "no_nn": settings.no_nn,
            "no_osp": settings.no_osp,
            "no_mirror_init": settings.no_mirror_init,
            "max_iters": settings.max_iters,
            "saturation_linear": settings.saturation,
            "input_encoding": format!("{:?}", args.input_encoding).to_lowercase(),
            "threads": rayon::current_num_threads(),
        },
        "chromaticity": sep.chroma,
        "sh_coefficients": sep.light,
        // Each cue's part of the removed specular (sums over every sample, linear along the light's colour).
        "cue_shares": sep.shares,
        "stages": sep.stages.iter().map(|s| json!({
            "model": format!("{:?}", s.model).to_lowercase(),
            "optimizer": s.optimizer,
            "iterations": s.iterations,
            "converged": s.converged,
            "initial": s.history.first(),
            "final": s.history.last(),
        })).collect::<Vec<_>>(),
        "views": views.iter().zip(&sep.views).map(|(v, vs)| json!({
            "name": rec.images[v.image_index].name,
            "image_id": rec.images[v.image_index].image_id,
            "width": vs.width,
            "height": vs.height,
            "covered": vs.covered,
            "usable": vs.usable,
            "saturated": vs.saturated,
            "evidence": vs.evidence.map(|e| json!({
                "gains": e.gains,
                "noise": e.noise,
                "confident_pixels": e.confident,
            })),
        })).collect::<Vec<_>>(),
        "skipped_images": skipped.iter().map(|s| json!({
            "name": rec.images[s.image_index].name,
            "image_id": rec.images[s.image_index].image_id,
            "reason": s.reason,
        })).collect::<Vec<_>>(),
        "timings_s": {"read": read_s, "solve": solve_s, "write": write_s, "total": total_s},
    })
}

fn summary_from(
    sep: &Separation<ViewCounts>,
    rec: &Reconstruction,
    skipped: &[SkippedImage],
    out: &Path,
    [read_s, solve_s, write_s, total_s]: [f64; 4],
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let c = sep.chroma;
    let _ = writeln!(
        s,
        "light chromaticity  ({:.4}, {:.4}, {:.4})",
        c[0], c[1], c[2]
    );
    for st in &sep.stages {
        let (first, last) = (st.history.first(), st.history.last());
        if let (Some(a), Some(b)) = (first, last) {
            let _ = writeln!(
                s,
                "stage {:<16} {:>5} {}{}  objective {:.4e} -> {:.4e}  (E0 {:.3e}, E_NN {:.3e}, E_OSP {:.3e})",
                model_name(st.model),
                st.iterations,
                match st.optimizer {
                    "block descent" => "sweeps of block descent",
                    "robust alternation" => "rounds of alternation",
                    _ => "Adam iterations",
                },
                if st.converged { " (converged)" } else { " (iteration cap)" },
                a.total,
                b.total,
                b.data,
                b.nn,
                b.osp
            );
        }
    }
    let covered: usize = sep.views.iter().map(|v| v.covered).sum();
    let saturated: usize = sep.views.iter().map(|v| v.saturated).sum();
    let _ = writeln!(s, "pixels on the mesh  {covered} in {} views ({saturated} saturated, filled with the diffuse)", sep.views.len());
    if !skipped.is_empty() {
        let _ = writeln!(
            s,
            "skipped (damaged)   {} images copied through unchanged, left out of the separation:",
            skipped.len()
        );
        for k in skipped {
            let _ = writeln!(
                s,
                "                    {}: {}",
                rec.images[k.image_index].name, k.reason
            );
        }
    }
    let _ = writeln!(s, "time                read {read_s:.2} s, solve {solve_s:.2} s, write {write_s:.2} s, total {total_s:.2} s");
    let _ = writeln!(s, "output              {}", out.display());
    s
}
