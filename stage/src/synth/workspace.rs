//! `hlr synth --out W`: writes a synthetic studio capture as a COLMAP workspace with ground truth.
//!
//! # Layout of `W`
//! - `images/camNN.png`: the input views, 8-bit sRGB, sensor noise, highlights clipping where they do.
//!   The noise is a native sensor pixel's by default; `--noise-scale 1/F` gives that of photographs
//!   resized F times down before the stage (F² pixels averaged into one), as the paper's 800×400 crops of
//!   24-Mpixel photographs were: its quality figures (SSIM 0.98) are on such images.
//! - `sparse/0/{cameras,images,points3D}.bin` (and `rigs.bin`, `frames.bin` for `--format colmap4`): the
//!   true poses, one shared camera (id 1), image ids 1..N in name order, and a few thousand true surface
//!   points, each seen (depth-tested against the raster) in at least two views, with their observations
//!   as the images' `points2D` (exact projections through the camera model, distortion included).
//! - `database.db`: COLMAP 3.8's or 4.x's schema, the camera, the images, and as keypoints the
//!   observations above (COLMAP's 6-column layout); no descriptors or matches.
//! - `dense/meshed-poisson.ply`: a rough mesh as a reconstruction from these images would give: coarser
//!   (about `--pixels-per-vertex` covered pixels per vertex per view, 17 by default), smoothed, perturbed
//!   by `--mesh-noise`, dented under the strongest highlights; face normals and, as vertex colours, the
//!   mean 8-bit colour of the views that see the vertex (what a fused point cloud carries).
//! - `ground_truth/`: `diffuse/`, `specular/` (sRGB PNG of the noiseless linear terms), `mask/` (grey PNG,
//!   255 where the head or a prop is seen), `perfect/` (sRGB PNG: a perfect removal that keeps the camera's
//!   noise, the input before its encode minus the true specular, the true diffuse where the input clips),
//!   `diffuse-linear/`, `specular-linear/`, `render-linear/` (32-bit EXR; diffuse + specular = render),
//!   `mesh.ply` (the true head and props), `meta.json` (seed, settings, lighting, camera, per-view gains,
//!   props, rough mesh, per-view figures).
//!
//! # Real photographs' departures (each off by default, so the default capture is unchanged)
//! - `--exposure-jitter S`, `--wb-jitter S`: a gain per view and channel (`Settings::view_gains`) on the
//!   radiance before the noise and the 8-bit encode. Decision: the ground truth carries the same gain (the
//!   truth a view is scored against is its own diffuse as photographed), since a highlight remover should
//!   not change the exposure; only the specular is to go.
//! - `--mesh-shift-px P`: the rough mesh (head and props) moved by P pixels' worth at the head's distance
//!   (`distance / focal`), along one seeded direction wobbling slowly over the scene (features of 6 cm):
//!   in each view its image is off by up to P px (P times the sine of the angle between the shift and the
//!   view ray). The poses, points and the true scene stay exact.
//! - `--matte-props N`: `props` (white and grey, Lambertian, no specular) in the true scene and, coarser and
//!   perturbed like the head, in the rough mesh.
//! - `--specular-scale`, `--roughness LO,HI`, `--f0`: the skin's GGX lobe (`skin::LobeOverride`); 0 gives a
//!   fully matte capture, `--roughness 0.3,0.5` the broad sheen measured skin has (Weyrich et al. 2006).
//! - `--lights N`: 1-3 lights besides the SH environment instead of the seed's count.
//!
//! One shared camera, because it is what a studio rig of identical cameras gives and what COLMAP's
//! `--ImageReader.single_camera 1` produces, so `point_triangulator` can be run on the true model against a
//! fresh feature database. World frame = head frame (see `head`). Everything is a function of the seed
//! and the flags: the same command writes the same bytes with any number of threads. The output appears
//! whole or not at all (`crate::output::AtomicOutput`).

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use colmap_io::image_file::{Encoding, FileFormat, ImageInfo};
use colmap_io::{
    write_binary, write_exr, write_image, write_ply, DataId, DatabaseSchema, DatabaseWriter, Frame,
    Image, Mesh, Point2D, Point3D, Reconstruction, RgbImage, Rig as ColmapRig, Rigid3, SensorId,
    SensorType, TrackElement,
};
use rayon::prelude::*;
use serde_json::json;

use super::capture::{focal_for_framing, rig_from_params, Lens, Rig, RigParams};
use super::head::vertex_normals;
use super::head::{head_mesh, radial_error, rough_mesh, HeadShape, RoughParams, TriMesh};
use super::image::{
    pixel_rays, raster_view, render_view, SceneRef, ViewRender, READ_NOISE_SIGMA, SATURATED_CODE,
    SHOT_NOISE_GAIN,
};
use super::lighting::{chromaticity_from_name, Lighting};
use super::noise::{fbm, FBM3_RMS};
use super::props::{append_mesh, matte_props, MAX_PROPS};
use super::render::highlight_dents;
use super::rng::{derive_seed, SplitMix64};
use super::skin::{LobeOverride, Skin};
use super::vec3::{add, cross, dot, from_f32, norm, normalize_or, scale, sub};
use crate::cli::{SynthArgs, SynthCameraModel, SynthFormat};
use crate::output::AtomicOutput;

/// Covered pixels per rough-mesh vertex per view by default: DESIGN.md's studio case (12.7k vertices,
/// 600×800 views).
pub const DEFAULT_PIXELS_PER_VERTEX: f64 = 17.0;
/// Radial distortion of the SIMPLE_RADIAL lens (about a pixel at the corners of a 600×800 view).
pub const SIMPLE_RADIAL_K: f64 = -0.05;
/// Surface points sampled as candidates for the sparse model (those seen in two views or more are kept:
/// about half).
pub const SPARSE_CANDIDATES: usize = 6000;
/// Highlight dents in the rough mesh: how many, how far apart, how wide (metres).
const DENT_COUNT: usize = 5;
const DENT_SEPARATION: f64 = 0.02;
const DENT_RADIUS: f64 = 0.007;
/// Depth of the strongest dent per metre of `--mesh-noise` (2 mm at the default 0.8 mm).
const DENT_DEPTH_PER_NOISE: f64 = 2.5;
/// A point is seen in a view when its depth is within this of the raster's (metres), or it lies on the
/// pixel's own triangle.
const VISIBILITY_TOLERANCE: f64 = 0.001;
/// ... and faces the camera at least this much (cosine of the angle between normal and view ray).
const MIN_FACING: f64 = 0.15;

/// How the rough mesh's density is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RoughDensity {
    /// Mean covered pixels of the true head per view, per rough vertex.
    PixelsPerVertex(f64),
    /// A vertex count.
    Vertices(usize),
}

/// The validated settings of one capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Number of views.
    pub views: usize,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Seed of everything random.
    pub seed: u64,
    /// Yaw span of the arc (degrees).
    pub arc_deg: f64,
    /// The `--light-color` as given.
    pub light_color: String,
    /// Its unit chromaticity.
    pub chroma: [f64; 3],
    /// RMS of the rough mesh's perturbation (metres).
    pub mesh_noise: f64,
    /// The sensor noise's standard deviation relative to a native pixel's.
    pub noise_scale: f64,
    /// The rough mesh's density.
    pub rough: RoughDensity,
    /// Triangles of the true head.
    pub triangles: usize,
    /// The lens.
    pub lens: Lens,
    /// Which COLMAP's files.
    pub format: SynthFormat,
    /// Number of lights (1-3: `--lights`, or from the seed).
    pub lights: usize,
    /// SD of the per-view exposure, stops.
    pub exposure_jitter: f64,
    /// SD of the per-view, per-channel log white-balance gain.
    pub wb_jitter: f64,
    /// Misregistration of the rough mesh, pixels.
    pub mesh_shift_px: f64,
    /// How many matte props.
    pub matte_props: usize,
    /// The skin's specular lobe changes.
    pub lobe: LobeOverride,
}

impl Settings {
    /// Checks the flags; every message names the flag.
    pub fn from_args(args: &SynthArgs) -> Result<Settings> {
        if args.views < 2 || args.views > 1000 {
            bail!("--views {}: needs 2 to 1000 views", args.views);
        }
        for (flag, v) in [("--width", args.width), ("--height", args.height)] {
            if !(16..=16384).contains(&v) {
                bail!("{flag} {v}: must be 16 to 16384 pixels");
            }
        }
        if !(args.arc_deg.is_finite() && args.arc_deg >= 0.0 && args.arc_deg <= 300.0) {
            bail!(
                "--arc-deg {}: must be between 0 and 300 degrees",
                args.arc_deg
            );
        }
        let chroma = chromaticity_from_name(&args.light_color)
            .map_err(|e| anyhow::anyhow!("--light-color: {e}"))?;
        if !(args.mesh_noise.is_finite() && (0.0..=0.02).contains(&args.mesh_noise)) {
            bail!(
                "--mesh-noise {}: must be between 0 and 0.02 m",
                args.mesh_noise
            );
        }
        if !(args.noise_scale.is_finite() && (0.0..=4.0).contains(&args.noise_scale)) {
            bail!(
                "--noise-scale {}: must be between 0 and 4",
                args.noise_scale
            );
        }
        let rough = match (args.pixels_per_vertex, args.rough_vertices) {
            (Some(p), _) if !(p.is_finite() && p > 0.0) => {
                bail!("--pixels-per-vertex {p}: must be a positive number")
            }
            (Some(p), _) => RoughDensity::PixelsPerVertex(p),
            (None, Some(n)) if !(12..=10_000_000).contains(&n) => {
                bail!("--rough-vertices {n}: must be 12 to 10 000 000")
            }
            (None, Some(n)) => RoughDensity::Vertices(n),
            (None, None) => RoughDensity::PixelsPerVertex(DEFAULT_PIXELS_PER_VERTEX),
        };
        if !(20..=4_000_000).contains(&args.triangles) {
            bail!("--triangles {}: must be 20 to 4 000 000", args.triangles);
        }
        let lights = match args.lights {
            Some(n) if !(1..=3).contains(&n) => bail!("--lights {n}: must be 1, 2 or 3"),
            Some(n) => n,
            None => 1 + (derive_seed(args.seed, 0x4C49_4E55) % 3) as usize,
        };
        for (flag, v, hi) in [
            ("--exposure-jitter", args.exposure_jitter, 2.0),
            ("--wb-jitter", args.wb_jitter, 1.0),
            ("--mesh-shift-px", args.mesh_shift_px, 50.0),
            ("--specular-scale", args.specular_scale, 10.0),
            ("--f0", args.f0, 1.0),
        ] {
            if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                bail!("{flag} {v}: must be between 0 and {hi}");
            }
        }
        if args.matte_props > MAX_PROPS {
            bail!(
                "--matte-props {}: at most {MAX_PROPS} props",
                args.matte_props
            );
        }
        let roughness = match &args.roughness {
            None => None,
            Some(text) => Some(parse_roughness(text)?),
        };
        let lens = match args.camera_model {
            SynthCameraModel::Pinhole => Lens::Pinhole,
            SynthCameraModel::SimpleRadial => Lens::SimpleRadial { k: SIMPLE_RADIAL_K },
        };
        Ok(Settings {
            views: args.views,
            width: args.width,
            height: args.height,
            seed: args.seed,
            arc_deg: args.arc_deg,
            light_color: args.light_color.clone(),
            chroma,
            mesh_noise: args.mesh_noise,
            noise_scale: args.noise_scale,
            rough,
            triangles: args.triangles,
            lens,
            format: args.format,
            lights,
            exposure_jitter: args.exposure_jitter,
            wb_jitter: args.wb_jitter,
            mesh_shift_px: args.mesh_shift_px,
            matte_props: args.matte_props,
            lobe: LobeOverride {
                strength_scale: args.specular_scale,
                roughness,
                f0: args.f0,
            },
        })
    }

    /// Per view, the camera's RGB gain: `2^(σ_e z_j) · e^(σ_wb z_jc)` with standard normal draws from the
    /// seed, each channel's log gain centred over the views (the capture's geometric mean stays 1, so the
    /// jitter moves views against each other, not the whole capture). Empty when there is no jitter.
    pub fn view_gains(&self) -> Vec<[f64; 3]> {
        if self.exposure_jitter == 0.0 && self.wb_jitter == 0.0 {
            return Vec::new();
        }
        let mut rng = SplitMix64::new(derive_seed(self.seed, 0x4741_494E));
        let logs: Vec<[f64; 3]> = (0..self.views)
            .map(|_| {
                let e = std::f64::consts::LN_2 * self.exposure_jitter * rng.normal();
                [0, 1, 2].map(|_| e + self.wb_jitter * rng.normal())
            })
            .collect();
        let mean = [0, 1, 2].map(|c| logs.iter().map(|l| l[c]).sum::<f64>() / logs.len() as f64);
        logs.iter()
            .map(|l| [0, 1, 2].map(|c| (l[c] - mean[c]).exp()))
            .collect()
    }

    /// The camera rig.
    pub fn rig_params(&self) -> RigParams {
        RigParams {
            views: self.views,
            arc_deg: self.arc_deg,
            width: self.width,
            height: self.height,
            lens: self.lens,
            ..RigParams::default()
        }
    }
}

/// `--roughness LO,HI`: two numbers, 0 < LO ≤ HI ≤ 1.
fn parse_roughness(text: &str) -> Result<[f64; 2]> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("--roughness {text}: {e}; expected LO,HI such as 0.3,0.5"))?;
    match parts[..] {
        [lo, hi] if lo > 0.0 && lo <= hi && hi <= 1.0 => Ok([lo, hi]),
        _ => bail!("--roughness {text}: expected LO,HI with 0 < LO <= HI <= 1, such as 0.3,0.5"),
    }
}

/// What a run reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Views written.
    pub views: usize,
    /// Share (per cent) of head pixels with a channel at or above 0.98 of full scale, over all views.
    pub saturated_percent: f64,
    /// Mean covered pixels of the true head per view.
    pub mean_covered_pixels: f64,
    /// Vertices of the rough mesh.
    pub rough_vertices: usize,
    /// `mean_covered_pixels / rough_vertices`.
    pub pixels_per_vertex: f64,
    /// Points in the sparse model.
    pub points3d: usize,
    /// Observations (keypoints) per view.
    pub keypoints_per_view: Vec<usize>,
}

/// `hlr synth`.
pub fn run(args: &SynthArgs, quiet: bool) -> Result<()> {
    let settings = Settings::from_args(args)?;
    let start = Instant::now();
    let out = AtomicOutput::begin(&args.out, args.overwrite)?;
    let summary = write_workspace(&settings, &out, quiet)?;
    let dir = out.commit()?;
    let mean_kp = summary.keypoints_per_view.iter().sum::<usize>() as f64 / summary.views as f64;
    tracing::info!(
        "synth: {} views {}x{} in {:.1} s → {}; saturated {:.2}% of head pixels; rough mesh {} vertices \
         ({:.1} px/vertex); {} points3D, {:.0} observations per view",
        summary.views,
        settings.width,
        settings.height,
        start.elapsed().as_secs_f64(),
        dir.display(),
        summary.saturated_percent,
        summary.rough_vertices,
        summary.pixels_per_vertex,
        summary.points3d,
        mean_kp
    );
    Ok(())
}

/// A candidate sparse point on the true surface.
#[derive(Debug, Clone, Copy)]
struct SurfacePoint {
    p: [f64; 3],
    n: [f64; 3],
    tri: u32,
}

/// `count` points uniformly over the surface of `mesh` (by area), deterministic for `seed`.
fn surface_points(mesh: &TriMesh, count: usize, seed: u64) -> Vec<SurfacePoint> {
    let corners = |f: &[u32; 3]| f.map(|i| from_f32(mesh.vertices[i as usize]));
    let mut cumulative = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0;
    for f in &mesh.faces {
        let [a, b, c] = corners(f);
        total += 0.5 * norm(cross(sub(b, a), sub(c, a)));
        cumulative.push(total);
    }
    let mut rng = SplitMix64::new(seed);
    (0..count)
        .map(|_| {
            let x = rng.next_f64() * total;
            let tri = cumulative
                .partition_point(|&c| c <= x)
                .min(mesh.faces.len() - 1);
            let f = &mesh.faces[tri];
            let [a, b, c] = corners(f);
            let (r1, r2) = (rng.next_f64().sqrt(), rng.next_f64());
            let w = [1.0 - r1, r1 * (1.0 - r2), r1 * r2];
            let p = add(add(scale(a, w[0]), scale(b, w[1])), scale(c, w[2]));
            let mut n = [0.0; 3];
            for k in 0..3 {
                n = add(n, scale(from_f32(mesh.normals[f[k] as usize]), w[k]));
            }
            SurfacePoint {
                p,
                n: normalize_or(n, [0.0, 0.0, 1.0]),
                tri: tri as u32,
            }
        })
        .collect()
}

/// Where `p` (world, with outward normal `n`) is seen in a view whose raster is `raster`: its pixel
/// coordinates and the pixel's index, when it is in the image, faces the camera and passes the depth test
/// (or lies on the pixel's own triangle, `tri`).
fn observation(
    camera: &colmap_io::Camera,
    view: &super::capture::CaptureView,
    raster: &hlr_solver::raster::Raster,
    p: [f64; 3],
    n: [f64; 3],
    tri: Option<u32>,
) -> Option<([f64; 2], usize)> {
    let r = &view.rotation;
    let pc = [0, 1, 2].map(|k| dot(r[k], p) + view.translation[k]);
    if pc[2] <= 0.0 || dot(n, normalize_or(sub(view.center, p), n)) < MIN_FACING {
        return None;
    }
    let xy = camera.project(pc)?;
    let (w, h) = (camera.width as f64, camera.height as f64);
    if !(xy[0] >= 0.0 && xy[0] < w && xy[1] >= 0.0 && xy[1] < h) {
        return None;
    }
    let k = xy[1] as usize * camera.width as usize + xy[0] as usize;
    let seen_tri = raster.tri[k];
    if seen_tri == hlr_solver::raster::NO_HIT {
        return None;
    }
    let same_tri = tri == Some(seen_tri);
    if same_tri || (f64::from(raster.depth[k]) - pc[2]).abs() < VISIBILITY_TOLERANCE {
        Some((xy, k))
    } else {
        None
    }
}

/// The 8-bit colour of pixel `k`.
fn code_at(img: &ViewRender, k: usize) -> [u8; 3] {
    [
        img.input8[3 * k],
        img.input8[3 * k + 1],
        img.input8[3 * k + 2],
    ]
}

/// An image file to write and how.
struct ImageJob {
    rel: String,
    image: RgbImage,
    info: Option<ImageInfo>,
}

const PNG8_RGB: ImageInfo = ImageInfo {
    format: FileFormat::Png,
    bit_depth: 8,
    channels: 3,
    encoding: Encoding::Srgb,
};

const PNG8_GREY: ImageInfo = ImageInfo {
    format: FileFormat::Png,
    bit_depth: 8,
    channels: 1,
    encoding: Encoding::Srgb,
};

/// Generates the capture into `out` (see the module doc); does not commit.
pub fn write_workspace(settings: &Settings, out: &AtomicOutput, quiet: bool) -> Result<Summary> {
    let seed = settings.seed;
    let shape = HeadShape::from_seed(seed);
    let mesh = head_mesh(&shape, settings.triangles);
    let skin = Skin::new(seed, &shape.layout).with_lobe(settings.lobe);
    let lighting = Lighting::studio(seed, settings.chroma, settings.lights);
    let rig: Rig = rig_from_params(&settings.rig_params(), [0.0; 3]);
    let camera = &rig.camera;
    let rays = pixel_rays(camera);
    // The true scene: the head, then each matte prop (its faces tagged k + 1).
    let props = matte_props(seed, settings.matte_props);
    let mut scene_mesh = mesh.clone();
    let mut face_prop = Vec::new();
    if !props.is_empty() {
        face_prop = vec![0u8; mesh.faces.len()];
        for (k, prop) in props.iter().enumerate() {
            let m = prop.mesh(PROP_TRUE_EDGE, &|_: [f64; 3]| 0.0);
            face_prop.extend(std::iter::repeat_n(k as u8 + 1, m.faces.len()));
            append_mesh(&mut scene_mesh, &m);
        }
    }
    let gains = settings.view_gains();
    let scene = SceneRef {
        mesh: &scene_mesh,
        skin: &skin,
        lighting: &lighting,
        camera,
        rays: &rays,
        seed,
        noise_scale: settings.noise_scale,
        gains: &gains,
        face_prop: &face_prop,
        props: &props,
    };

    // The rough mesh's density needs the head's coverage of every view.
    let mut covered = Vec::with_capacity(rig.views.len());
    for v in &rig.views {
        covered.push(
            raster_view(camera, v, &mesh)
                .context("rasterizing the true head")?
                .covered_count(),
        );
    }
    let mean_covered = covered.iter().sum::<usize>() as f64 / covered.len() as f64;
    let target_vertices = match settings.rough {
        RoughDensity::PixelsPerVertex(p) => (mean_covered / p).round().max(12.0) as usize,
        RoughDensity::Vertices(n) => n,
    };
    let centers: Vec<[f64; 3]> = rig.views.iter().map(|v| v.center).collect();
    let dents = highlight_dents(
        &mesh.vertices,
        &mesh.normals,
        &centers,
        &skin,
        &lighting,
        DENT_COUNT,
        DENT_SEPARATION,
        DENT_RADIUS,
        DENT_DEPTH_PER_NOISE * settings.mesh_noise,
    );
    let rough_params = RoughParams {
        vertices: target_vertices,
        mesh_noise: settings.mesh_noise,
        seed: derive_seed(seed, 0x524F_5547_4800),
        ..RoughParams::default()
    };
    let mut rough = rough_mesh(&shape, &rough_params, &dents);
    let rough_edge = mean_edge(&rough);
    // Misregistration: every rough vertex (head and props alike) moved by P pixels' worth at the head's
    // distance, along a direction that varies slowly over the scene.
    let metres_per_px = settings.rig_params().distance / focal_for_framing(&settings.rig_params());
    let shift_seed = derive_seed(seed, 0x5348_4946);
    let shift_dir = {
        let mut rng = SplitMix64::new(shift_seed);
        normalize_or([rng.normal(), rng.normal(), rng.normal()], [1.0, 0.0, 0.0])
    };
    let shift = |p: [f64; 3]| -> [f64; 3] {
        let wobble = [1u64, 2, 3]
            .map(|k| SHIFT_WOBBLE * fbm(derive_seed(shift_seed, k), p, SHIFT_SCALE, 3) / FBM3_RMS);
        scale(
            normalize_or(add(shift_dir, wobble), shift_dir),
            settings.mesh_shift_px * metres_per_px,
        )
    };
    if settings.mesh_shift_px > 0.0 {
        shift_mesh(&mut rough, &shift);
    }
    let rough_head_vertices = rough.vertices.len();
    let rough_radial = rms(&radial_error(&shape, &rough));
    let noise_seed = derive_seed(seed, 0x5052_4E4F);
    for prop in &props {
        let mut m = prop.mesh(rough_edge, &|p: [f64; 3]| {
            settings.mesh_noise / FBM3_RMS * fbm(noise_seed, p, rough_params.noise_scale, 3)
        });
        if settings.mesh_shift_px > 0.0 {
            shift_mesh(&mut m, &shift);
        }
        append_mesh(&mut rough, &m);
    }
    let candidates = surface_points(
        &scene_mesh,
        SPARSE_CANDIDATES,
        derive_seed(seed, 0x5350_4152),
    );

    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(rig.views.len() as u64);
        if let Ok(style) =
            indicatif::ProgressStyle::with_template("synth {bar:30} {pos}/{len} views ({elapsed})")
        {
            b.set_style(style);
        }
        b
    };
    // Per candidate: its observations (image index, pixel) and colour sums; per rough vertex: colour sums.
    let mut seen: Vec<Vec<(usize, [f64; 2])>> = vec![Vec::new(); candidates.len()];
    let mut point_color = vec![[0u64; 4]; candidates.len()];
    let mut rough_color = vec![[0u64; 4]; rough.vertices.len()];
    let (mut saturated, mut head_pixels) = (0usize, 0usize);
    let mut per_view = Vec::with_capacity(rig.views.len());
    for (index, view) in rig.views.iter().enumerate() {
        let img = render_view(&scene, view, index).context("rendering a view")?;
        let sat = img.saturated_pixels();
        let cov = img.raster.covered_count();
        saturated += sat;
        head_pixels += cov;
        per_view.push((sat, cov));

        let obs: Vec<Option<([f64; 2], usize)>> = candidates
            .par_iter()
            .map(|c| observation(camera, view, &img.raster, c.p, c.n, Some(c.tri)))
            .collect();
        for (i, o) in obs.into_iter().enumerate() {
            if let Some((xy, k)) = o {
                seen[i].push((index, xy));
                accumulate(&mut point_color[i], code_at(&img, k));
            }
        }
        let rough_raster =
            raster_view(camera, view, &rough).context("rasterizing the rough mesh")?;
        let rough_obs: Vec<Option<([f64; 2], usize)>> = rough
            .vertices
            .par_iter()
            .zip(&rough.normals)
            .map(|(v, n)| {
                observation(
                    camera,
                    view,
                    &rough_raster,
                    from_f32(*v),
                    from_f32(*n),
                    None,
                )
            })
            .collect();
        for (i, o) in rough_obs.into_iter().enumerate() {
            if let Some((_, k)) = o {
                accumulate(&mut rough_color[i], code_at(&img, k));
            }
        }
        write_view_images(out, &format!("{}.png", view.name), img)?;
        bar.inc(1);
    }
    bar.finish_and_clear();

    // The sparse model: candidates seen twice or more, ids in sampling order.
    let mut images: Vec<Image> = rig
        .views
        .iter()
        .enumerate()
        .map(|(i, v)| Image {
            image_id: i as u32 + 1,
            cam_from_world: Rigid3 {
                rotation: v.quaternion,
                translation: v.translation,
            },
            camera_id: camera.camera_id,
            name: format!("{}.png", v.name),
            points2d: Vec::new(),
        })
        .collect();
    let mut points3d = Vec::new();
    for (i, obs) in seen.iter().enumerate() {
        if obs.len() < 2 {
            continue;
        }
        let point3d_id = points3d.len() as u64 + 1;
        let track = obs
            .iter()
            .map(|&(view, xy)| {
                let im = &mut images[view];
                im.points2d.push(Point2D {
                    xy,
                    point3d_id: Some(point3d_id),
                });
                TrackElement {
                    image_id: im.image_id,
                    point2d_idx: im.points2d.len() as u32 - 1,
                }
            })
            .collect();
        points3d.push(Point3D {
            point3d_id,
            xyz: candidates[i].p,
            color: mean_color(&point_color[i]).unwrap_or([128; 3]),
            error: 0.0,
            track,
        });
    }
    let colmap4 = settings.format == SynthFormat::Colmap4;
    let camera_sensor = SensorId {
        sensor_type: SensorType::Camera,
        id: camera.camera_id,
    };
    let rec = Reconstruction {
        cameras: vec![camera.clone()],
        rigs: colmap4.then(|| {
            vec![ColmapRig {
                rig_id: 1,
                ref_sensor: Some(camera_sensor),
                sensors: Vec::new(),
            }]
        }),
        frames: colmap4.then(|| {
            images
                .iter()
                .map(|im| Frame {
                    frame_id: im.image_id,
                    rig_id: 1,
                    rig_from_world: im.cam_from_world,
                    data_ids: vec![DataId {
                        sensor: camera_sensor,
                        data_id: u64::from(im.image_id),
                    }],
                })
                .collect()
        }),
        images,
        points3d,
    };
    let sparse_dir = out
        .file("sparse/0/cameras.bin")?
        .parent()
        .map(Path::to_path_buf)
        .context("sparse/0 has no parent")?;
    write_binary(&sparse_dir, &rec)?;

    let schema = if colmap4 {
        DatabaseSchema::V4
    } else {
        DatabaseSchema::V3_8
    };
    let mut db = DatabaseWriter::create(out.file("database.db")?, schema)?;
    db.add_camera(camera, true)?;
    for im in &rec.images {
        db.add_image(im.image_id, &im.name, im.camera_id)?;
        let xy: Vec<[f32; 2]> = im
            .points2d
            .iter()
            .map(|p| [p.xy[0] as f32, p.xy[1] as f32])
            .collect();
        db.add_keypoints_xy(im.image_id, &xy)?;
    }
    db.finish()?;

    // The rough mesh, coloured; unseen vertices (the back of the head) get the mean colour of the seen.
    let mean_seen = {
        let mut all = [0u64; 4];
        for c in rough_color.iter().filter(|c| c[3] > 0) {
            for k in 0..3 {
                all[k] += c[k] / c[3];
            }
            all[3] += 1;
        }
        mean_color(&all).unwrap_or([128; 3])
    };
    let mut rough_ply = Mesh {
        vertices: rough.vertices.clone(),
        normals: None,
        colors: Some(
            rough_color
                .iter()
                .map(|c| mean_color(c).unwrap_or(mean_seen))
                .collect(),
        ),
        faces: rough.faces.clone(),
    };
    rough_ply.normals = Some(rough_ply.vertex_normals_from_faces());
    write_ply(out.file("dense/meshed-poisson.ply")?, &rough_ply)?;
    let true_ply = Mesh {
        vertices: scene_mesh.vertices.clone(),
        normals: Some(scene_mesh.normals.clone()),
        colors: None,
        faces: scene_mesh.faces.clone(),
    };
    write_ply(out.file("ground_truth/mesh.ply")?, &true_ply)?;

    let summary = Summary {
        views: rig.views.len(),
        saturated_percent: 100.0 * saturated as f64 / head_pixels.max(1) as f64,
        mean_covered_pixels: mean_covered,
        rough_vertices: rough.vertices.len(),
        pixels_per_vertex: mean_covered / rough.vertices.len() as f64,
        points3d: rec.points3d.len(),
        keypoints_per_view: rec.images.iter().map(|i| i.points2d.len()).collect(),
    };
    let meta = json!({
        "generator": "hlr synth",
        "version": env!("CARGO_PKG_VERSION"),
        "seed": seed,
        "settings": {
            "views": settings.views,
            "width": settings.width,
            "height": settings.height,
            "arc_deg": settings.arc_deg,
            "pitch_deg": settings.rig_params().pitch_deg,
            "distance_m": settings.rig_params().distance,
            "light_color": settings.light_color,
            "mesh_noise_m": settings.mesh_noise,
            "pixels_per_vertex": match settings.rough { RoughDensity::PixelsPerVertex(p) => Some(p), _ => None },
            "rough_vertices": match settings.rough { RoughDensity::Vertices(n) => Some(n), _ => None },
            "triangles": settings.triangles,
            "format": match settings.format { SynthFormat::Colmap38 => "colmap38", SynthFormat::Colmap4 => "colmap4" },
            "lights": settings.lights,
            "exposure_jitter_stops": settings.exposure_jitter,
            "wb_jitter": settings.wb_jitter,
            "mesh_shift_px": settings.mesh_shift_px,
            "matte_props": settings.matte_props,
            "specular_scale": settings.lobe.strength_scale,
            "roughness": settings.lobe.roughness,
            "f0": settings.lobe.f0,
        },
        "view_gains": if gains.is_empty() { vec![[1.0; 3]; rig.views.len()] } else { gains.clone() },
        "view_gains_model": "input = gain * (diffuse + specular) + noise per view and channel; ground_truth/{diffuse,specular,perfect} carry the same gain (the view as photographed)",
        "props": props.iter().map(|p| json!({
            "name": p.name,
            "centre": p.centre,
            "albedo": p.level,
            "shape": format!("{:?}", p.shape),
        })).collect::<Vec<_>>(),
        "camera": {
            "camera_id": camera.camera_id,
            "model": camera.model.name(),
            "width": camera.width,
            "height": camera.height,
            "params": camera.params,
        },
        "lighting": {
            "chromaticity": lighting.chroma,
            "sh": lighting.sh,
            "sh_order": "real SH bands 0-2, order l^2+l+m, head frame (y up, z out of the face)",
            "lights": lighting.lights.iter().map(|l| json!({
                "direction": l.direction,
                "irradiance": l.irradiance,
                "angular_radius_rad": l.angular_radius,
            })).collect::<Vec<_>>(),
        },
        "reflectance": {
            "diffuse": "Lambertian albedo/pi * C * (SH irradiance + sum_i E_i max(0, n.l_i)), smooth normal",
            "specular": format!("C * sum_i E_i (n.l_i) GGX(D, Smith G, Schlick F, f0 {}), per-point roughness and strength, pore-bumped normal, alpha widened by each light's angular radius; matte props have none", settings.lobe.f0),
        },
        "sensor_noise": {
            "read_sigma": READ_NOISE_SIGMA * settings.noise_scale,
            "shot_gain": SHOT_NOISE_GAIN * settings.noise_scale * settings.noise_scale,
            "noise_scale": settings.noise_scale,
            "model": "Gaussian, variance read_sigma^2 + shot_gain * linear value, input images only",
        },
        "saturation": {
            "code": SATURATED_CODE,
            "percent_of_head_pixels": summary.saturated_percent,
        },
        "head": {
            "radii_m": shape.layout.radii,
            "vertices": mesh.vertices.len(),
            "triangles": mesh.faces.len(),
        },
        "rough_mesh": {
            "vertices": rough.vertices.len(),
            "faces": rough.faces.len(),
            "mean_covered_pixels_per_view": mean_covered,
            "pixels_per_vertex": summary.pixels_per_vertex,
            "smoothing_passes": rough_params.smoothing,
            "noise_scale_m": rough_params.noise_scale,
            "mesh_noise_m": settings.mesh_noise,
            "rms_radial_error_m": rough_radial,
            "head_vertices": rough_head_vertices,
            "mean_edge_m": rough_edge,
            "shift_px": settings.mesh_shift_px,
            "shift_m": settings.mesh_shift_px * metres_per_px,
            "dents": dents.iter().map(|d| json!({
                "centre": d.centre, "radius_m": d.radius, "depth_m": d.depth,
            })).collect::<Vec<_>>(),
        },
        "points3D": summary.points3d,
        "views": rig.views.iter().zip(&per_view).enumerate().map(|(i, (v, (sat, cov)))| json!({
            "image_id": i + 1,
            "name": format!("{}.png", v.name),
            "yaw_deg": v.yaw_deg,
            "pitch_deg": v.pitch_deg,
            "center": v.center,
            "covered_pixels": cov,
            "saturated_pixels": sat,
            "observations": summary.keypoints_per_view[i],
        })).collect::<Vec<_>>(),
    });
    let meta_path = out.file("ground_truth/meta.json")?;
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta)? + "\n")
        .with_context(|| format!("writing {}", meta_path.display()))?;
    Ok(summary)
}

/// Edge length of the true props' tessellation (metres).
const PROP_TRUE_EDGE: f64 = 0.003;
/// How far the mesh shift's direction wanders (relative to its constant part) and over what size (metres).
const SHIFT_WOBBLE: f64 = 0.7;
const SHIFT_SCALE: f64 = 0.06;

/// Mean edge length of `mesh`.
fn mean_edge(mesh: &TriMesh) -> f64 {
    let mut sum = 0.0;
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (
                mesh.vertices[f[k] as usize],
                mesh.vertices[f[(k + 1) % 3] as usize],
            );
            sum += norm(sub(from_f32(a), from_f32(b)));
        }
    }
    sum / (3 * mesh.faces.len()).max(1) as f64
}

/// Moves every vertex `p` of `mesh` by `shift(p)`, normals recomputed.
fn shift_mesh(mesh: &mut TriMesh, shift: &dyn Fn([f64; 3]) -> [f64; 3]) {
    let moved: Vec<[f64; 3]> = mesh
        .vertices
        .iter()
        .map(|v| {
            let p = from_f32(*v);
            add(p, shift(p))
        })
        .collect();
    mesh.normals = vertex_normals(&moved, &mesh.faces)
        .iter()
        .map(|n| super::vec3::to_f32(*n))
        .collect();
    mesh.vertices = moved.iter().map(|v| super::vec3::to_f32(*v)).collect();
}

/// Root mean square.
fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// Adds an 8-bit colour to a running sum (r, g, b, count).
fn accumulate(sum: &mut [u64; 4], c: [u8; 3]) {
    for k in 0..3 {
        sum[k] += u64::from(c[k]);
    }
    sum[3] += 1;
}

/// The rounded mean of a colour sum, `None` for no samples.
fn mean_color(sum: &[u64; 4]) -> Option<[u8; 3]> {
    (sum[3] > 0).then(|| [0, 1, 2].map(|k| ((sum[k] + sum[3] / 2) / sum[3]).min(255) as u8))
}

/// Writes one view's input image and ground truth, the files in parallel.
fn write_view_images(out: &AtomicOutput, name: &str, img: ViewRender) -> Result<()> {
    let stem = Path::new(name)
        .file_stem()
        .and_then(|s| s.to_str())
        .context("image name has no stem")?
        .to_string();
    let (w, h) = (img.raster.width, img.raster.height);
    let rgb = |data: Vec<f32>| RgbImage {
        width: w,
        height: h,
        data,
    };
    let mask: Vec<f32> = img
        .raster
        .tri
        .iter()
        .flat_map(|&t| {
            let v = if t == hlr_solver::raster::NO_HIT {
                0.0
            } else {
                1.0
            };
            [v; 3]
        })
        .collect();
    let noiseless = img.noiseless();
    let ViewRender {
        diffuse,
        specular,
        input,
        perfect,
        ..
    } = img;
    let jobs = vec![
        ImageJob {
            rel: format!("images/{name}"),
            image: rgb(input),
            info: Some(PNG8_RGB),
        },
        ImageJob {
            rel: format!("ground_truth/diffuse/{name}"),
            image: rgb(diffuse.clone()),
            info: Some(PNG8_RGB),
        },
        ImageJob {
            rel: format!("ground_truth/specular/{name}"),
            image: rgb(specular.clone()),
            info: Some(PNG8_RGB),
        },
        ImageJob {
            rel: format!("ground_truth/perfect/{name}"),
            image: rgb(perfect),
            info: Some(PNG8_RGB),
        },
        ImageJob {
            rel: format!("ground_truth/mask/{name}"),
            image: rgb(mask),
            info: Some(PNG8_GREY),
        },
        ImageJob {
            rel: format!("ground_truth/diffuse-linear/{stem}.exr"),
            image: rgb(diffuse),
            info: None,
        },
        ImageJob {
            rel: format!("ground_truth/specular-linear/{stem}.exr"),
            image: rgb(specular),
            info: None,
        },
        ImageJob {
            rel: format!("ground_truth/render-linear/{stem}.exr"),
            image: rgb(noiseless),
            info: None,
        },
    ];
    jobs.into_par_iter().try_for_each(|job| -> Result<()> {
        let path = out.file(&job.rel)?;
        match job.info {
            Some(info) => write_image(&path, &job.image, &info)?,
            None => write_exr(&path, &job.image)?,
        }
        Ok(())
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    use colmap_io::{read_binary, read_image, read_ply, Database};

    use super::*;
    use crate::cli::{SynthCameraModel, SynthFormat};
    use crate::synth::lighting::chromaticity_from_name;

    fn small_args(out: PathBuf) -> SynthArgs {
        SynthArgs {
            out,
            views: 4,
            width: 96,
            height: 128,
            seed: 5,
            arc_deg: 120.0,
            light_color: "warm".into(),
            mesh_noise: 0.0008,
            noise_scale: 1.0,
            pixels_per_vertex: None,
            rough_vertices: None,
            triangles: 6000,
            camera_model: SynthCameraModel::SimpleRadial,
            format: SynthFormat::Colmap38,
            lights: None,
            exposure_jitter: 0.0,
            wb_jitter: 0.0,
            mesh_shift_px: 0.0,
            matte_props: 0,
            specular_scale: 1.0,
            roughness: None,
            f0: crate::synth::skin::SKIN_F0,
            overwrite: false,
        }
    }

    /// Runs a capture to `args.out` on a pool of `threads`, returns its summary.
    fn synth(args: &SynthArgs, threads: usize) -> Summary {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let settings = Settings::from_args(args).unwrap();
            let out = AtomicOutput::begin(&args.out, args.overwrite).unwrap();
            let s = write_workspace(&settings, &out, true).unwrap();
            out.commit().unwrap();
            s
        })
    }

    /// Every file under `dir`, by relative path, with its bytes.
    fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
        let mut out = BTreeMap::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let bytes = std::fs::read(&p).unwrap();
                    out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), bytes);
                }
            }
        }
        out
    }

    #[test]
    fn same_seed_same_bytes_with_any_thread_count() {
        let t = tempfile::tempdir().unwrap();
        let a = small_args(t.path().join("a"));
        let b = small_args(t.path().join("b"));
        synth(&a, 1);
        synth(&b, 2);
        let (fa, fb) = (files(&a.out), files(&b.out));
        assert!(fa.len() >= 4 * 7 + 7, "{} files", fa.len());
        assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
        for (k, v) in &fa {
            assert!(
                v == &fb[k],
                "{} differs between 1 and 2 threads",
                k.display()
            );
        }
        let c = SynthArgs {
            seed: 6,
            ..small_args(t.path().join("c"))
        };
        synth(&c, 2);
        let fc = files(&c.out);
        let img = PathBuf::from("images/cam01.png");
        assert_ne!(fa[&img], fc[&img], "another seed gives another image");
    }

    #[test]
    fn ground_truth_adds_up_and_the_input_is_the_render_plus_mild_noise() {
        let t = tempfile::tempdir().unwrap();
        let args = SynthArgs {
            camera_model: SynthCameraModel::Pinhole,
            ..small_args(t.path().join("ws"))
        };
        let summary = synth(&args, 2);
        let gt = args.out.join("ground_truth");
        for v in 0..args.views {
            let exr = |kind: &str| {
                read_image(gt.join(format!("{kind}/cam{v:02}.exr")), Encoding::Linear)
                    .unwrap()
                    .0
            };
            let (d, s, r) = (
                exr("diffuse-linear"),
                exr("specular-linear"),
                exr("render-linear"),
            );
            assert_eq!((d.width, d.height), (96, 128));
            for i in 0..r.data.len() {
                assert!((d.data[i] + s.data[i] - r.data[i]).abs() <= 1e-4);
                assert!(d.data[i] >= 0.0 && s.data[i] >= 0.0);
            }
            let name = format!("cam{v:02}.png");
            let (mask, _) = read_image(gt.join("mask").join(&name), Encoding::Srgb).unwrap();
            let (input, info) =
                read_image(args.out.join("images").join(&name), Encoding::Srgb).unwrap();
            assert_eq!((info.format, info.bit_depth), (FileFormat::Png, 8));
            let (mut covered, mut err, mut n) = (0, 0.0f64, 0);
            for p in 0..mask.pixel_count() {
                let m = mask.data[3 * p] > 0.5;
                covered += usize::from(m);
                for c in 0..3 {
                    let k = 3 * p + c;
                    if !m {
                        assert_eq!(s.data[k], 0.0, "no specular off the head");
                    }
                    if r.data[k] < 0.9 {
                        let enc =
                            |x: f32| f64::from(colmap_io::srgb_from_linear(x.clamp(0.0, 1.0)));
                        err += (enc(input.data[k]) - enc(r.data[k])).abs();
                        n += 1;
                    }
                }
            }
            assert!(covered > 2000, "{covered}");
            // Mild: well under two 8-bit codes on average.
            assert!(
                err / f64::from(n) * 255.0 < 2.0,
                "{}",
                err / f64::from(n) * 255.0
            );
        }
        // The default lights clip some highlights in 8 bits.
        assert!(summary.saturated_percent > 0.0, "{summary:?}");
        assert!(summary.saturated_percent < 10.0, "{summary:?}");
    }

    /// RMS difference, in 8-bit codes, between the input images and the sRGB encode of the noiseless
    /// render, over the channels of every view whose render is below 0.9 linear (no clipping).
    fn input_noise_codes(ws: &Path, views: usize) -> f64 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for v in 0..views {
            let name = format!("cam{v:02}");
            let render = ws.join(format!("ground_truth/render-linear/{name}.exr"));
            let (r, _) = read_image(render, Encoding::Linear).unwrap();
            let input = ws.join(format!("images/{name}.png"));
            let (input, _) = read_image(input, Encoding::Srgb).unwrap();
            for (&x, &y) in r.data.iter().zip(&input.data) {
                if x < 0.9 {
                    let enc = |x: f32| f64::from(colmap_io::srgb_from_linear(x.clamp(0.0, 1.0)));
                    let d = (enc(y) - enc(x)) * 255.0;
                    sum += d * d;
                    n += 1;
                }
            }
        }
        (sum / n as f64).sqrt()
    }

    #[test]
    fn the_noise_scale_scales_the_sensor_noise_and_nothing_else() {
        let t = tempfile::tempdir().unwrap();
        let at = |scale: f64| {
            let args = SynthArgs {
                noise_scale: scale,
                ..small_args(t.path().join(format!("n{scale}")))
            };
            synth(&args, 2);
            let read = |p: &str| std::fs::read(args.out.join(p)).unwrap();
            let gt = read("ground_truth/diffuse/cam01.png");
            let meta: serde_json::Value =
                serde_json::from_slice(&read("ground_truth/meta.json")).unwrap();
            let noise = input_noise_codes(&args.out, args.views);
            (noise, gt, meta["sensor_noise"]["read_sigma"].as_f64())
        };
        let (full, gt_full, read_full) = at(1.0);
        let (half, gt_half, read_half) = at(0.5);
        let (none, gt_none, _) = at(0.0);
        assert!(
            gt_full == gt_half && gt_half == gt_none,
            "the ground truth is noiseless"
        );
        assert_eq!(read_full, Some(READ_NOISE_SIGMA));
        assert_eq!(read_half, Some(READ_NOISE_SIGMA / 2.0));
        // Without noise only the 8-bit rounding is left (uniform: 1/√12 ≈ 0.29 of a code).
        assert!(none < 0.35, "{none}");
        // Half the noise, plus the same rounding: about half the difference from the render.
        let (fs, hs) = (full * full - none * none, half * half - none * none);
        let ratio = (hs / fs).sqrt();
        assert!((0.4..0.6).contains(&ratio), "{full} {half} {none}: {ratio}");
    }

    #[test]
    fn sparse_model_and_database_hold_the_true_observations() {
        let t = tempfile::tempdir().unwrap();
        for format in [SynthFormat::Colmap38, SynthFormat::Colmap4] {
            let args = SynthArgs {
                format,
                ..small_args(t.path().join(format!("{format:?}")))
            };
            let summary = synth(&args, 2);
            let rec = read_binary(args.out.join("sparse/0")).unwrap();
            assert_eq!(rec.cameras.len(), 1);
            let cam = &rec.cameras[0];
            assert_eq!(cam.model, colmap_io::CameraModel::SimpleRadial);
            let names: Vec<&str> = rec.images.iter().map(|i| i.name.as_str()).collect();
            assert_eq!(names, ["cam00.png", "cam01.png", "cam02.png", "cam03.png"]);
            assert!(rec
                .images
                .iter()
                .enumerate()
                .all(|(i, im)| im.image_id == i as u32 + 1));
            assert!(rec.points3d.len() > 1000, "{}", rec.points3d.len());
            assert_eq!(rec.points3d.len(), summary.points3d);
            for p in &rec.points3d {
                assert!(p.track.len() >= 2);
                for el in &p.track {
                    let im = rec.image(el.image_id).unwrap();
                    let pt = im.points2d[el.point2d_idx as usize];
                    assert_eq!(pt.point3d_id, Some(p.point3d_id));
                    let xy = cam
                        .project(im.cam_from_world.transform_point(p.xyz))
                        .unwrap();
                    assert!((xy[0] - pt.xy[0]).abs() < 1e-6 && (xy[1] - pt.xy[1]).abs() < 1e-6);
                }
            }
            assert_eq!(
                rec.rigs.as_ref().map(Vec::len),
                (format == SynthFormat::Colmap4).then_some(1)
            );
            assert_eq!(
                rec.frames.as_ref().map(Vec::len),
                (format == SynthFormat::Colmap4).then_some(4)
            );
            let db = Database::open(args.out.join("database.db")).unwrap();
            assert_eq!(db.cameras().unwrap(), rec.cameras);
            for im in &rec.images {
                let kp = db.keypoints(im.image_id).unwrap().unwrap();
                assert_eq!(kp.rows, im.points2d.len());
                assert_eq!(
                    kp.xy(0).unwrap(),
                    [im.points2d[0].xy[0] as f32, im.points2d[0].xy[1] as f32]
                );
            }
            let rough = read_ply(args.out.join("dense/meshed-poisson.ply")).unwrap();
            assert!(rough.normals.is_some() && rough.colors.is_some());
            let truth = read_ply(args.out.join("ground_truth/mesh.ply")).unwrap();
            assert!(truth.vertices.len() > 2 * rough.vertices.len());
        }
    }

    #[test]
    fn rough_mesh_density_follows_the_flags() {
        let t = tempfile::tempdir().unwrap();
        let default = synth(&small_args(t.path().join("d")), 2);
        assert!(
            (default.pixels_per_vertex / DEFAULT_PIXELS_PER_VERTEX - 1.0).abs() < 0.2,
            "{default:?}"
        );
        let dense = synth(
            &SynthArgs {
                pixels_per_vertex: Some(4.0),
                ..small_args(t.path().join("p"))
            },
            2,
        );
        assert!(
            (dense.pixels_per_vertex / 4.0 - 1.0).abs() < 0.15,
            "{dense:?}"
        );
        let counted = synth(
            &SynthArgs {
                rough_vertices: Some(2000),
                ..small_args(t.path().join("n"))
            },
            2,
        );
        assert!(
            (counted.rough_vertices as f64 / 2000.0 - 1.0).abs() < 0.1,
            "{counted:?}"
        );
        let ply = read_ply(t.path().join("n/dense/meshed-poisson.ply")).unwrap();
        assert_eq!(ply.vertices.len(), counted.rough_vertices);
    }

    #[test]
    fn output_appears_whole_or_not_at_all() {
        let t = tempfile::tempdir().unwrap();
        let args = small_args(t.path().join("ws"));
        // Bad flags: nothing is created.
        let bad = SynthArgs {
            light_color: "purple".into(),
            ..args.clone()
        };
        assert!(run(&bad, true).is_err());
        assert!(!args.out.exists() && !crate::output::partial_dir_of(&args.out).exists());
        // While writing, only the .partial folder exists; dropped without commit, nothing is left.
        {
            let settings = Settings::from_args(&args).unwrap();
            let out = AtomicOutput::begin(&args.out, false).unwrap();
            write_workspace(&settings, &out, true).unwrap();
            assert!(!args.out.exists());
            assert!(crate::output::partial_dir_of(&args.out)
                .join("database.db")
                .is_file());
        }
        assert!(!args.out.exists() && !crate::output::partial_dir_of(&args.out).exists());
        // A finished run; a second one refuses to replace it without --overwrite.
        run(&args, true).unwrap();
        let before = files(&args.out);
        assert!(run(&args, true).is_err());
        assert_eq!(files(&args.out), before);
        let again = SynthArgs {
            overwrite: true,
            ..args.clone()
        };
        run(&again, true).unwrap();
        assert_eq!(files(&args.out), before);
    }

    /// A view's linear EXR of `kind` in workspace `ws`.
    fn exr(ws: &Path, kind: &str, view: usize) -> RgbImage {
        read_image(
            ws.join(format!("ground_truth/{kind}/cam{view:02}.exr")),
            Encoding::Linear,
        )
        .unwrap()
        .0
    }

    /// A view's 8-bit PNG codes under `rel` (`images`, `ground_truth/perfect`, ...).
    fn codes(ws: &Path, rel: &str, view: usize) -> Vec<u8> {
        let path = ws.join(format!("{rel}/cam{view:02}.png"));
        let (img, _) = read_image(path, Encoding::Srgb).unwrap();
        img.data
            .iter()
            .map(|v| colmap_io::srgb::srgb8_from_linear(*v))
            .collect()
    }

    #[test]
    fn exposure_and_white_balance_gains_scale_each_view_and_its_truth() {
        let t = tempfile::tempdir().unwrap();
        let plain = small_args(t.path().join("plain"));
        let jittered = SynthArgs {
            exposure_jitter: 0.3,
            wb_jitter: 0.05,
            ..small_args(t.path().join("jit"))
        };
        synth(&plain, 2);
        synth(&jittered, 2);
        let settings = Settings::from_args(&jittered).unwrap();
        let gains = settings.view_gains();
        assert_eq!(gains.len(), 4);
        assert!(Settings::from_args(&plain).unwrap().view_gains().is_empty());
        // Centred: each channel's log gains sum to 0; and they differ between views and channels.
        for c in 0..3 {
            let s: f64 = gains.iter().map(|g| g[c].ln()).sum();
            assert!(s.abs() < 1e-12, "{s}");
        }
        assert!(gains.iter().any(|g| (g[0] / g[2] - 1.0).abs() > 0.01));
        assert!(gains.iter().any(|g| (g[1] - 1.0).abs() > 0.05));
        let meta: serde_json::Value = serde_json::from_slice(
            &std::fs::read(jittered.out.join("ground_truth/meta.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(meta["view_gains"][1][2].as_f64(), Some(gains[1][2]));
        for v in 0..4 {
            for kind in ["diffuse-linear", "specular-linear"] {
                let (a, b) = (exr(&plain.out, kind, v), exr(&jittered.out, kind, v));
                for k in 0..a.data.len() {
                    let want = f64::from(a.data[k]) * gains[v][k % 3];
                    assert!((f64::from(b.data[k]) - want).abs() <= 1e-6 * want.max(1e-3));
                }
            }
            // The input follows its gain: the mean input over the head, per channel, scales with it.
            let (ia, ib) = (
                codes(&plain.out, "images", v),
                codes(&jittered.out, "images", v),
            );
            for c in 0..3 {
                let mean = |x: &[u8]| {
                    x.iter()
                        .skip(c)
                        .step_by(3)
                        .map(|&y| f64::from(colmap_io::srgb::linear_from_srgb8(y)))
                        .sum::<f64>()
                };
                let ratio = mean(&ib) / mean(&ia);
                assert!(
                    (ratio / gains[v][c] - 1.0).abs() < 0.03,
                    "view {v} channel {c}: {ratio} vs {:?}",
                    gains[v]
                );
            }
        }
    }

    #[test]
    fn the_perfect_removal_is_the_input_less_the_true_specular() {
        let t = tempfile::tempdir().unwrap();
        let args = small_args(t.path().join("ws"));
        synth(&args, 2);
        let quiet = SynthArgs {
            noise_scale: 0.0,
            ..small_args(t.path().join("quiet"))
        };
        synth(&quiet, 2);
        let (mut far, mut n, mut removed) = (0usize, 0usize, 0usize);
        for v in 0..4 {
            // Without noise the perfect removal is the true diffuse (to a code of float rounding).
            let (p, d) = (
                codes(&quiet.out, "ground_truth/perfect", v),
                codes(&quiet.out, "ground_truth/diffuse", v),
            );
            assert!(p.iter().zip(&d).all(|(a, b)| a.abs_diff(*b) <= 1));
            // With noise: the input where the truth has no specular, darker where it has.
            let (input, perfect) = (
                codes(&args.out, "images", v),
                codes(&args.out, "ground_truth/perfect", v),
            );
            let spec = exr(&args.out, "specular-linear", v);
            for k in 0..input.len() {
                let px = 3 * (k / 3);
                let saturated = input[px..px + 3].iter().any(|&c| c >= SATURATED_CODE);
                if spec.data[k] == 0.0 && !saturated {
                    assert_eq!(input[k], perfect[k]);
                } else if spec.data[k] > 0.05 && !saturated {
                    removed += usize::from(perfect[k] < input[k]);
                    n += 1;
                }
                far += usize::from(perfect[k].abs_diff(d[k]) > 12);
            }
        }
        assert!(n > 50 && removed == n, "{removed}/{n}");
        assert!(far < 4 * 96 * 128 * 3 / 100, "{far}");
    }

    #[test]
    fn the_mesh_shift_moves_every_rough_vertex_by_its_pixels() {
        let t = tempfile::tempdir().unwrap();
        let plain = small_args(t.path().join("plain"));
        let shifted = SynthArgs {
            mesh_shift_px: 2.0,
            ..small_args(t.path().join("shift"))
        };
        synth(&plain, 2);
        synth(&shifted, 2);
        let a = read_ply(plain.out.join("dense/meshed-poisson.ply")).unwrap();
        let b = read_ply(shifted.out.join("dense/meshed-poisson.ply")).unwrap();
        assert_eq!(a.faces, b.faces);
        let rec = read_binary(plain.out.join("sparse/0")).unwrap();
        let cam = &rec.cameras[0];
        let rho = 0.8 / focal_for_framing(&Settings::from_args(&shifted).unwrap().rig_params());
        let (mut sum, mut n, mut most) = (0.0, 0usize, 0.0f64);
        for (p, q) in a.vertices.iter().zip(&b.vertices) {
            let (p, q) = (from_f32(*p), from_f32(*q));
            assert!((norm(sub(q, p)) / (2.0 * rho) - 1.0).abs() < 1e-3);
            for im in &rec.images {
                let (Some(x), Some(y)) = (
                    cam.project(im.cam_from_world.transform_point(p)),
                    cam.project(im.cam_from_world.transform_point(q)),
                ) else {
                    continue;
                };
                let d = ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2)).sqrt();
                sum += d;
                most = most.max(d);
                n += 1;
            }
        }
        let mean = sum / n as f64;
        // Off by up to 2 px (a little more on the near side of the head), about 1.5 on average.
        assert!(mean > 0.6 && mean < 2.0 && most < 2.5, "{mean} {most}");
        // The images and the truth are those of the unshifted capture.
        assert_eq!(
            codes(&plain.out, "images", 1),
            codes(&shifted.out, "images", 1)
        );
    }

    #[test]
    fn matte_props_and_a_matte_face_have_no_specular() {
        let t = tempfile::tempdir().unwrap();
        let plain = small_args(t.path().join("plain"));
        let props = SynthArgs {
            matte_props: 4,
            ..small_args(t.path().join("props"))
        };
        let matte = SynthArgs {
            specular_scale: 0.0,
            matte_props: 2,
            ..small_args(t.path().join("matte"))
        };
        let a = synth(&plain, 2);
        let b = synth(&props, 2);
        synth(&matte, 2);
        assert!(b.rough_vertices > a.rough_vertices);
        let chroma = chromaticity_from_name("warm").unwrap();
        for v in 0..4 {
            let mask = |ws: &Path| {
                let (m, _) = read_image(
                    ws.join(format!("ground_truth/mask/cam{v:02}.png")),
                    Encoding::Srgb,
                )
                .unwrap();
                m.data.chunks(3).map(|c| c[0] > 0.5).collect::<Vec<bool>>()
            };
            let (ma, mb) = (mask(&plain.out), mask(&props.out));
            let (spec, diff) = (
                exr(&props.out, "specular-linear", v),
                exr(&props.out, "diffuse-linear", v),
            );
            let mut prop_pixels = 0;
            for i in 0..ma.len() {
                // Where a prop is seen and the head is not: no specular, and the light's own colour.
                if mb[i] && !ma[i] {
                    prop_pixels += 1;
                    let d = &diff.data[3 * i..3 * i + 3];
                    assert!(spec.data[3 * i..3 * i + 3].iter().all(|s| *s == 0.0));
                    let k = f64::from(d[0]) / chroma[0];
                    for c in 0..3 {
                        assert!((f64::from(d[c]) - k * chroma[c]).abs() < 1e-5 * k.max(1.0));
                    }
                }
            }
            assert!(prop_pixels > 300, "view {v}: {prop_pixels}");
            // The fully matte capture: no specular anywhere, its perfect removal is its input.
            assert!(exr(&matte.out, "specular-linear", v)
                .data
                .iter()
                .all(|s| *s == 0.0));
            assert_eq!(
                codes(&matte.out, "images", v),
                codes(&matte.out, "ground_truth/perfect", v)
            );
        }
    }

    #[test]
    fn flags_are_checked() {
        let base = small_args(PathBuf::from("unused"));
        for bad in [
            SynthArgs {
                views: 1,
                ..base.clone()
            },
            SynthArgs {
                width: 0,
                ..base.clone()
            },
            SynthArgs {
                mesh_noise: -1.0,
                ..base.clone()
            },
            SynthArgs {
                noise_scale: f64::NAN,
                ..base.clone()
            },
            SynthArgs {
                pixels_per_vertex: Some(0.0),
                ..base.clone()
            },
            SynthArgs {
                rough_vertices: Some(3),
                ..base.clone()
            },
            SynthArgs {
                arc_deg: f64::NAN,
                ..base.clone()
            },
            SynthArgs {
                lights: Some(4),
                ..base.clone()
            },
            SynthArgs {
                exposure_jitter: -0.1,
                ..base.clone()
            },
            SynthArgs {
                wb_jitter: f64::INFINITY,
                ..base.clone()
            },
            SynthArgs {
                mesh_shift_px: -1.0,
                ..base.clone()
            },
            SynthArgs {
                matte_props: MAX_PROPS + 1,
                ..base.clone()
            },
            SynthArgs {
                specular_scale: -1.0,
                ..base.clone()
            },
            SynthArgs {
                roughness: Some("0.5,0.3".into()),
                ..base.clone()
            },
            SynthArgs {
                roughness: Some("0.3".into()),
                ..base.clone()
            },
            SynthArgs {
                roughness: Some("0,0.5".into()),
                ..base.clone()
            },
            SynthArgs {
                f0: 1.5,
                ..base.clone()
            },
        ] {
            assert!(Settings::from_args(&bad).is_err(), "{bad:?}");
        }
        let s = Settings::from_args(&base).unwrap();
        assert!((1..=3).contains(&s.lights));
        assert_eq!(s.lobe, LobeOverride::default());
        let given = SynthArgs {
            lights: Some(3),
            roughness: Some(" 0.3, 0.5".into()),
            ..base.clone()
        };
        let g = Settings::from_args(&given).unwrap();
        assert_eq!((g.lights, g.lobe.roughness), (3, Some([0.3, 0.5])));
        assert_eq!(
            s.rough,
            RoughDensity::PixelsPerVertex(DEFAULT_PIXELS_PER_VERTEX)
        );
    }
}
