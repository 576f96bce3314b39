//! The paper's two-stage separation (section 4.4), as DESIGN.md specifies it: stage 1 fits the mirror model
//! (eq. 23), its specular is rendered into every view as the initial `g_j = R_j(k · L(ω_·j))`, and stage 2
//! fits the dichromatic model (eq. 24) from there with a fresh Adam state.
//!
//! Inputs are plain structs: the mesh as slices, each view as a camera, a pose and a borrowed linear RGB
//! image (no file access here). Decisions taken where the paper is silent:
//! - Normals: the mesh's own when given (renormalised), else area-weighted face normals; a vertex whose
//!   normal is zero or not finite gets the face normal, and one that has none (isolated) `+z`.
//! - Saturation: a covered pixel leaves every data term when any channel is at or above
//!   [`Settings::saturation`] (a linear value: the caller converts "0.98 of full scale" of its encoding), is
//!   not finite, or is set in the view's optional mask; its output is the rendered diffuse.
//! - Initial albedo: the mesh colour (linear) divided by `C` where the mesh has colours (the paper); else the
//!   mean of the vertex's observations over all views, each usable pixel weighted by its barycentric weight
//!   for the vertex, divided by `C`. A vertex no usable pixel sees starts at the mean of all observations / C.
//! - Output in saturated covered pixels is the rendered diffuse clamped at 0; outside the mesh the input.
//!
//! The stages, each in its file: `sampling.rs` (input to problem: rasterized views, normals, initial albedo),
//! `stage_one.rs` (the mirror model on the moments), `robust_stage.rs` (the default's stage 2 on the
//! subdivided mesh) and `outputs.rs` (the common sheen's fit, the fused cues and each view's images); this
//! file holds the inputs, settings and results, and runs the stages in order.

use std::ops::ControlFlow;

use colmap_io::{Camera, Rigid3};
use rayon::prelude::*;

use crate::adam::{minimise, project_chroma, AdamSettings, StageReport, StopRule};
use crate::block_descent::{minimise_mirror, FastSettings};
use crate::energy::{diffuse_radiance, EnergyTerms, Params, Problem, Weights};
use crate::error::SolverError;
use crate::image_slot::{HeldImage, ViewSource};
use crate::model::{
    mirror_intensity_for_view, render3_at, shading_from_basis, specular_scalar_from_mirror, widen,
    ReflectionModel,
};
use crate::moments::Moments;
use crate::raster::{raster_from_mesh, RasterOptions};
use crate::reduce::{add_chunk_weighted, scatter_to_vertices};
use crate::robust::{
    chroma_from_cross_view, chroma_from_residuals, robust_separation, RobustResult, RobustSettings,
    RobustStart,
};
use crate::samples::{
    fine_samples_from_coarse, subsampled, view_samples_and_faces_from_raster, SampleFaces,
    ViewImage, ViewSamples,
};
use crate::sh::{sh_basis, SH_COUNT};
use crate::specular::envelope::tolerant_envelope;
use crate::specular::evidence::{
    confidence_of, saturated_excess, view_gains, EvidenceSettings, EvidenceSummary, ViewEvidence,
};
use crate::specular::fusion::{view_specular, EvidenceInput, ViewCues};
use crate::specular::sheen::{
    fit_views, light_from_sums, light_sums, SheenFit, SheenGeometry, SheenModel, ViewRays,
    FIT_PIXELS, LIGHT_STRIDE, REGION_SHARE,
};
use crate::specular::smoothing::{smoothed_where_weak, SMOOTHING_SIGMA, SMOOTHING_STRONG};
use crate::subdivide::{levels_for_pixels_per_vertex, raster_of_subdivided, subdivided};

mod outputs;
mod robust_stage;
mod sampling;
mod stage_one;

pub use outputs::CueShares;
use outputs::*;
use robust_stage::*;
use sampling::*;
use stage_one::*;

/// Most subdivision levels the robust variant uses (4 multiplies the vertices by 256).
pub const MAX_LEVELS: u32 = 4;

/// Share of the largest cross-view differences the chromaticity is estimated from.
const CHROMA_FRACTION: f64 = 0.01;

/// Up to this many usable pixels stage 1 iterates beside the robust stage's rounds (paper size: 5.0 → 3.6 s
/// at 2 threads when the two first ran side by side; 1.88 → 1.60 s, median of 10, once the fine problem was
/// made from stage 1's samples instead of the images). Above it they run one after the other: stage 1 is
/// then a small part of the time, and its moments and scratch beside the rounds cost memory for little gain
/// (12 × 6000×4000: 4.28 million kB resident at the peak, over the 4 GiB bar, for 1-2 s of 75).
const SIDE_BY_SIDE_SAMPLES: usize = 4_000_000;

/// The default of [`Settings::release_between_samplings`]: 0.9 GB less at stage 1's peak at 12 × 24 Mpixel.
/// The outputs read every image again in any case; only where the fine mesh is sampled from the images
/// (stage 1 on a subset of the pixels) does releasing them cost a second decode (2-4 s there on 2 cores).
/// Below it (the paper size is 4 M pixels, 12 views of 600×800 are 6 M) the images stay: the memory is
/// small.
pub const RELEASE_BETWEEN_SAMPLINGS: u64 = 50_000_000;

/// Pixels of every view's image together.
fn input_pixels(input: &SceneInput<'_>) -> u64 {
    input
        .views
        .iter()
        .map(|v| u64::from(v.image.width()) * u64::from(v.image.height()))
        .sum()
}

/// Robust solves: the first with C from cross-view differences, the next with C re-estimated from the
/// residuals of the clearest specular pixels (0.6° from the truth instead of 2.7° on the synthetic heads).
const CHROMA_PASSES: usize = 2;

/// One view: its camera, pose and image.
#[derive(Debug, Clone, Copy)]
pub struct ViewInput<'a> {
    /// The image's name (for messages).
    pub name: &'a str,
    /// Its camera (any COLMAP model; the image must have the camera's size).
    pub camera: &'a Camera,
    /// COLMAP's `cam_from_world` (world-to-camera) pose.
    pub cam_from_world: Rigid3,
    /// The image (linear floats, or the file's codes as stored), lent or in a slot the pipeline releases
    /// between the last sampling and the view's outputs ([`crate::image_slot`]).
    pub image: ViewSource<'a>,
    /// Optional per-pixel flags of pixels known to be saturated (e.g. from the integer code values), in
    /// addition to the linear threshold of [`Settings::saturation`].
    pub saturated: Option<&'a [bool]>,
}

/// The scene to separate: a triangle mesh in the model's world frame and the views.
#[derive(Debug, Clone)]
pub struct SceneInput<'a> {
    /// Vertex positions.
    pub vertices: &'a [[f32; 3]],
    /// Triangles (indices into `vertices`).
    pub faces: &'a [[u32; 3]],
    /// Vertex normals, when the mesh has them (computed from the faces otherwise).
    pub normals: Option<&'a [[f32; 3]]>,
    /// Vertex colours as linear RGB, when the mesh has them (the initial albedo).
    pub colors: Option<&'a [[f32; 3]]>,
    /// The views.
    pub views: Vec<ViewInput<'a>>,
}

/// Which method runs: the paper as written, or the default that repairs where it breaks (DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// Sections 3-4 exactly: stage 2 is the paper's Adam on the input mesh (the anchor the default must beat).
    Paper,
    /// Stage 1 as the paper on the input mesh, then the robust stage 2 of [`crate::robust`]: C from cross-view
    /// differences, the diffuse per vertex of a mesh subdivided to about one pixel per vertex, an L1 prior on g.
    #[default]
    Robust,
}

/// How fine the robust variant's diffuse is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DiffuseResolution {
    /// Subdivide until one vertex covers about one pixel of the finest view (at most 4 levels and
    /// [`MAX_FINE_VERTICES`] vertices).
    #[default]
    Auto,
    /// This many midpoint-subdivision levels (0: the input mesh).
    Levels(u32),
}

/// Which optimiser fits stage 1 (the paper variant's stage 2 is always the paper's Adam).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Optimizer {
    /// `Fast` where stage 1 only gives the light (the robust variant's two stages), `Adam` where stage 1's
    /// split of diffuse and specular is the output or stage 2's start (a mirror-only run, the paper
    /// variant): the fast optimiser reaches a lower objective there, but the objective is flat along
    /// "albedo along C down, k up", and where it ends on that valley is not where the paper's Adam ends
    /// (docs/method.md).
    #[default]
    Auto,
    /// Exact block descent on the per-view moments ([`crate::block_descent`]).
    Fast,
    /// The paper's full-batch Adam on the pixels ([`crate::adam`]), the reference the fast one is measured
    /// against.
    Adam,
}

impl Optimizer {
    /// What `Auto` means for a run that is (`robust`) or is not the robust variant's two stages.
    pub fn resolved(self, robust: bool) -> Optimizer {
        match self {
            Optimizer::Auto if robust => Optimizer::Fast,
            Optimizer::Auto => Optimizer::Adam,
            other => other,
        }
    }
}

/// The settings of [`separate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// `Mirror`: stage 1 only. `Dichromatic`: both stages.
    pub model: ReflectionModel,
    /// The paper's stage 2 or the robust one (default).
    pub variant: Variant,
    /// The robust variant's diffuse resolution.
    pub diffuse_resolution: DiffuseResolution,
    /// The robust variant's settings (the L1 prior weight μ among them).
    pub robust: RobustSettings,
    /// The robust variant's test of the evidence for each pixel's specular before it is removed
    /// ([`crate::specular::evidence`]).
    pub evidence: EvidenceSettings,
    /// The robust variant's common sheen ([`crate::specular::sheen`]): a lobe about the dominant light,
    /// fitted per region to the fused cues, raises each sample's specular to it. Runs only with the
    /// evidence test (its fit reads the gated cues). The fit makes the cues of its views once more
    /// ([`crate::specular::sheen::fit_views`]); a large capture's images are read again for it.
    pub sheen: bool,
    /// The robust variant fits stage 1 on the pixels of a `stage1_grid`-pixel grid (one in `stage1_grid²`;
    /// 1: all). There stage 1 only gives the SH light (for the albedo and `lighting.json`), the stage-2
    /// diffuse and specular come from the robust stage on every pixel, so the subset changes no output
    /// image while making stage 1 `stage1_grid²` times cheaper. Only with Adam: the fast optimiser works on
    /// moments, whose cost does not grow with the pixels, and fits every pixel. The paper variant always
    /// uses every pixel.
    pub stage1_grid: u32,
    /// Stage 1's optimiser.
    pub optimizer: Optimizer,
    /// The fast optimiser's settings.
    pub fast: FastSettings,
    /// `λ_NN` (paper: 10).
    pub lambda_nn: f64,
    /// `λ_OSP` (paper: 1).
    pub lambda_osp: f64,
    /// Drop `E_NN`.
    pub no_nn: bool,
    /// Drop `E_OSP`.
    pub no_osp: bool,
    /// Skip stage 1: stage 2 starts from the initial state with `g = 0` (only for `Dichromatic`; a
    /// mirror-only run always runs stage 1).
    pub no_mirror_init: bool,
    /// Most Adam steps per stage.
    pub max_iters: usize,
    /// Stop when the mean relative decrease over the last 10 iterations is below this (paper: 1e-3);
    /// 0 runs `max_iters` steps.
    pub stop_tolerance: f64,
    /// Linear saturation level: a pixel with a channel at or above it leaves the data terms. The default
    /// 0.98 is "0.98 of full scale" for linear input; for sRGB-encoded input the caller passes
    /// `linear_from_srgb(0.98)` (or a per-pixel mask in [`ViewInput::saturated`]).
    pub saturation: f32,
    /// Adam's hyper-parameters.
    pub adam: AdamSettings,
    /// Directions of the sphere on which `L ≥ 0` and `s ≥ 0` are asked (eq. 17).
    pub sphere_directions: usize,
    /// Rasterizer options.
    pub raster: RasterOptions,
    /// Above this many image pixels over all views, the robust variant lets the images it holds in slots
    /// ([`crate::image_slot`]) go once stage 1's samples are taken, not once the subdivided mesh's are
    /// (see [`RELEASE_BETWEEN_SAMPLINGS`]).
    pub release_between_samplings: u64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            model: ReflectionModel::Dichromatic,
            variant: Variant::Robust,
            diffuse_resolution: DiffuseResolution::Auto,
            robust: RobustSettings::default(),
            evidence: EvidenceSettings::default(),
            sheen: true,
            stage1_grid: 2,
            optimizer: Optimizer::Auto,
            fast: FastSettings::default(),
            lambda_nn: 10.0,
            lambda_osp: 1.0,
            no_nn: false,
            no_osp: false,
            no_mirror_init: false,
            max_iters: 2000,
            stop_tolerance: 1e-3,
            saturation: 0.98,
            adam: AdamSettings::default(),
            sphere_directions: 4096,
            raster: RasterOptions::default(),
            release_between_samplings: RELEASE_BETWEEN_SAMPLINGS,
        }
    }
}

impl Settings {
    /// The term weights these settings ask for.
    pub fn weights(&self) -> Weights {
        Weights {
            data: 1.0,
            nn: if self.no_nn { 0.0 } else { self.lambda_nn },
            osp: if self.no_osp { 0.0 } else { self.lambda_osp },
        }
    }

    fn stop_rule(&self) -> StopRule {
        StopRule {
            tolerance: self.stop_tolerance,
            max_iterations: self.max_iters,
            ..StopRule::default()
        }
    }

    fn validate(&self) -> Result<(), SolverError> {
        let bad = |m: String| Err(SolverError::Settings(m));
        if !(self.lambda_nn.is_finite() && self.lambda_nn >= 0.0) {
            return bad(format!(
                "λ_NN must be finite and ≥ 0, got {}",
                self.lambda_nn
            ));
        }
        if !(self.lambda_osp.is_finite() && self.lambda_osp >= 0.0) {
            return bad(format!(
                "λ_OSP must be finite and ≥ 0, got {}",
                self.lambda_osp
            ));
        }
        if self.saturation.is_nan() || self.saturation <= 0.0 {
            return bad(format!(
                "the saturation level must be > 0, got {}",
                self.saturation
            ));
        }
        if !self.stop_tolerance.is_finite() {
            return bad("the stopping tolerance must be finite".to_string());
        }
        let a = &self.adam;
        if !(a.learning_rate.is_finite() && a.learning_rate > 0.0) {
            return bad(format!(
                "the learning rate must be > 0, got {}",
                a.learning_rate
            ));
        }
        if !((0.0..1.0).contains(&a.beta1) && (0.0..1.0).contains(&a.beta2)) {
            return bad("Adam's β1 and β2 must lie in [0, 1)".to_string());
        }
        if !(a.epsilon.is_finite() && a.epsilon > 0.0) {
            return bad("Adam's ε must be > 0".to_string());
        }
        let r = &self.robust;
        if !(r.prior.is_finite() && r.prior >= 0.0) {
            return bad(format!(
                "the specular prior must be finite and ≥ 0, got {}",
                r.prior
            ));
        }
        if !(r.ratio_weight.is_finite() && (0.0..=1.0).contains(&r.ratio_weight)) {
            return bad(format!(
                "the weight of the intensity-ratio cue must lie in [0, 1], got {}",
                r.ratio_weight
            ));
        }
        if r.iterations == 0 {
            return bad("the robust variant needs at least one round".to_string());
        }
        if !(r.relaxation.is_finite() && (1.0..2.0).contains(&r.relaxation)) {
            return bad(format!(
                "the robust rounds' relaxation must lie in [1, 2), got {}",
                r.relaxation
            ));
        }
        if !(r.huber.is_finite() && r.huber > 0.0) {
            return bad(format!("the Huber threshold must be > 0, got {}", r.huber));
        }
        if let DiffuseResolution::Levels(n) = self.diffuse_resolution {
            if n > MAX_LEVELS {
                return bad(format!(
                    "at most {MAX_LEVELS} subdivision levels (each multiplies the vertices by 4), got {n}"
                ));
            }
        }
        if self.sphere_directions == 0 {
            return bad("at least one sphere direction is needed".to_string());
        }
        Ok(())
    }
}

/// The separation of one view. Images are row-major, top row first; RGB ones interleaved.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewSeparation {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The specular intensity `g_j` per pixel (0 outside Ω_j); the specular image is `g_j · C`
    /// ([`Separation::specular_image`]).
    pub specular: Vec<f32>,
    /// The highlight-free linear RGB image: `max(0, I − g C)` in Ω_j, the rendered diffuse in saturated
    /// covered pixels, the input elsewhere.
    pub highlight_free: Vec<f32>,
    /// The rendered diffuse `D_j` (linear RGB) at every covered pixel, 0 elsewhere.
    pub diffuse: Vec<f32>,
    /// Per pixel, whether the mesh covers it (usable or saturated): the pixels the separation decided.
    pub on_mesh: Vec<bool>,
    /// Per pixel, the confidence that it holds a highlight (0-255; [`crate::specular::evidence`]); empty
    /// where the evidence test did not run (the paper's variant, `--evidence off`).
    pub confidence: Vec<u8>,
    /// What the evidence test found in the view, where it ran.
    pub evidence: Option<EvidenceSummary>,
    /// Pixels that see the mesh.
    pub covered: usize,
    /// Pixels in Ω_j (covered, not saturated).
    pub usable: usize,
    /// Covered pixels left out as saturated or not finite.
    pub saturated: usize,
}

/// A view's size and pixel counts: what stays of a [`ViewSeparation`] once its images are handed over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCounts {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixels that see the mesh.
    pub covered: usize,
    /// Pixels in Ω_j (covered, not saturated).
    pub usable: usize,
    /// Covered pixels left out as saturated or not finite.
    pub saturated: usize,
    /// What the evidence test found in the view, where it ran.
    pub evidence: Option<EvidenceSummary>,
}

impl ViewSeparation {
    /// The view's size and pixel counts.
    pub fn counts(&self) -> ViewCounts {
        ViewCounts {
            width: self.width,
            height: self.height,
            covered: self.covered,
            usable: self.usable,
            saturated: self.saturated,
            evidence: self.evidence,
        }
    }

    /// The specular image `g_j · C` (linear RGB, interleaved) for the light's chromaticity `chroma`, built on
    /// demand to keep the result's memory at one scalar per pixel.
    pub fn specular_rgb(&self, chroma: [f64; 3]) -> Vec<f32> {
        let mut rgb = vec![0.0; 3 * self.specular.len()];
        specular_rgb_into(&self.specular, chroma, &mut rgb);
        rgb
    }
}

/// Writes the specular image `g · C` (linear RGB, interleaved) of a view's per-pixel `g` (its
/// [`ViewSeparation::specular`], taken apart from the rest) into `rgb`, three values a pixel: a buffer of
/// that size already held (a written image's) serves, instead of a new one.
pub fn specular_rgb_into(g: &[f32], chroma: [f64; 3], rgb: &mut [f32]) {
    let c = chroma.map(|x| x as f32);
    rgb.par_chunks_exact_mut(3)
        .zip(g.par_iter())
        .with_min_len(4096)
        .for_each(|(p, &g)| p.copy_from_slice(&c.map(|ch| g * ch)));
}

/// Receives each view's separation as soon as it is made, with its index and the light's chromaticity;
/// [`ControlFlow::Break`] stops the making of the rest (the caller could not take them, say a full disk).
/// Handing the views over one by one is what keeps a full-resolution run's memory at one view's images.
pub type ViewSink<'a> = dyn FnMut(usize, [f64; 3], ViewSeparation) -> ControlFlow<()> + 'a;

/// What [`separate`] found. `V` is a view's part: its images ([`ViewSeparation`], the default) or, where
/// [`separate_into`] handed them to a sink, its counts ([`ViewCounts`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Separation<V = ViewSeparation> {
    /// SH lighting coefficients `L_lm`.
    pub light: [f64; SH_COUNT],
    /// Light chromaticity `C` (`‖C‖ = 1`).
    pub chroma: [f64; 3],
    /// Diffuse albedo per vertex.
    pub albedo: Vec<[f64; 3]>,
    /// Mirror specular coefficient per vertex from stage 1 (0 where stage 1 did not run).
    pub k: Vec<f64>,
    /// Per view, in the input's order.
    pub views: Vec<V>,
    /// The stages run, in order, with their energy histories.
    pub stages: Vec<StageReport>,
    /// The robust variant's cues' parts of the removed specular (`None` elsewhere, or where nothing was
    /// removed).
    pub shares: Option<CueShares>,
}

impl Separation {
    /// The specular image `g_j · C` of view `view` (linear RGB, interleaved); see
    /// [`ViewSeparation::specular_rgb`].
    pub fn specular_image(&self, view: usize) -> Option<Vec<f32>> {
        Some(self.views.get(view)?.specular_rgb(self.chroma))
    }
}

/// Runs the separation; see [`separate_with_progress`].
pub fn separate(input: &SceneInput<'_>, settings: &Settings) -> Result<Separation, SolverError> {
    separate_with_progress(input, settings, &mut |_, _, _| {})
}

/// Runs the separation, calling `on_iteration(stage, iteration, terms)` at every evaluated point.
pub fn separate_with_progress(
    input: &SceneInput<'_>,
    settings: &Settings,
    on_iteration: &mut (dyn FnMut(ReflectionModel, usize, &EnergyTerms) + Send),
) -> Result<Separation, SolverError> {
    // Placed by index: the views whose cues the common sheen's fit kept are handed over first.
    let mut made: Vec<Option<ViewSeparation>> = (0..input.views.len()).map(|_| None).collect();
    let sep = separate_into(input, settings, on_iteration, &mut |j, _, view| {
        if let Some(slot) = made.get_mut(j) {
            *slot = Some(view);
        }
        ControlFlow::Continue(())
    })?;
    let views = made.into_iter().flatten().collect();
    Ok(Separation {
        light: sep.light,
        chroma: sep.chroma,
        albedo: sep.albedo,
        k: sep.k,
        views,
        stages: sep.stages,
        shares: sep.shares,
    })
}

/// Runs the separation as [`separate_with_progress`] does, but hands every view's images to `on_view` as soon
/// as they are made, with the view's index, and keeps only their counts: a caller that writes and drops each
/// view holds one view's output images at a time instead of all of them. The views come in the input's
/// order, except that those whose cues the common sheen's fit kept come first (the last fit view at least:
/// its image is still held). When `on_view` breaks, no further view is made and the result lists the views
/// handed over so far, in the input's order.
pub fn separate_into(
    input: &SceneInput<'_>,
    settings: &Settings,
    on_iteration: &mut (dyn FnMut(ReflectionModel, usize, &EnergyTerms) + Send),
    on_view: &mut ViewSink<'_>,
) -> Result<Separation<ViewCounts>, SolverError> {
    settings.validate()?;
    let robust =
        settings.model == ReflectionModel::Dichromatic && settings.variant == Variant::Robust;
    let optimizer = settings.optimizer.resolved(robust);
    let (mut problem, mut coarse_faces) = problem_and_faces_from_input(input, settings, robust)?;
    if robust && input_pixels(input) > settings.release_between_samplings {
        // Stage 1 reads only the samples, and the outputs read the images again: a large capture's images
        // need not be resident beside stage 1's problem and moments (its peak).
        for view in &input.views {
            view.image.release();
        }
    }
    let vertex_count = problem.vertex_count();
    // The robust variant's subdivision level comes from the coverage of every pixel, before stage 1's
    // subset is taken.
    let levels = robust.then(|| robust_levels(&problem, settings.diffuse_resolution));
    // The fast optimiser works on moments, whose cost does not grow with the pixels: it fits every pixel.
    if robust && settings.stage1_grid > 1 && optimizer == Optimizer::Adam {
        // Stage 1's subset is not every usable pixel: the fine problem samples the images again.
        coarse_faces = None;
        problem.views = problem
            .views
            .iter()
            .map(|v| subsampled(v, vertex_count, settings.stage1_grid))
            .collect();
        if problem.views.iter().all(|v| v.is_empty()) {
            return Err(SolverError::AllSaturated {
                covered: problem.views.iter().map(|v| v.covered).sum(),
                threshold: settings.saturation,
            });
        }
    }
    let weights = settings.weights();
    let stop = settings.stop_rule();

    let white = [1.0 / 3.0_f64.sqrt(); 3];
    let mut light = [0.0; SH_COUNT];
    light[0] = 1.0;
    let albedo = initial_albedo(&problem, input.colors, white);
    let mut stages = Vec::new();

    let run_mirror = settings.model == ReflectionModel::Mirror || !settings.no_mirror_init;
    let mut params = Params {
        light,
        chroma: white,
        albedo,
        k: vec![0.0; vertex_count],
        g: Vec::new(),
    };
    let side_by_side = problem.usable() <= SIDE_BY_SIDE_SAMPLES;
    if let (Some(levels), true, Optimizer::Fast, true) =
        (levels, run_mirror, optimizer, side_by_side)
    {
        // The robust stage takes nothing from stage 1 but the light for the albedo (and its chromaticity
        // where the views give none), so the two run side by side: each keeps the cores the other leaves.
        // Stage 1's fast optimiser reads the samples only to gather its moments; after that they become
        // the robust stage's fine problem ([`fine_samples_from_coarse`]), and stage 1 iterates beside the
        // rounds.
        tracing::info!(
            vertices = vertex_count,
            pixels = problem.usable(),
            "stage 1: mirror model, beside the robust stage 2"
        );
        let started = std::time::Instant::now();
        let moments = Moments::from_problem(&problem, input.faces);
        let gathered_s = started.elapsed().as_secs_f64();
        tracing::info!(
            seconds = gathered_s,
            edges = moments.views.iter().map(|v| v.col.len()).sum::<usize>(),
            "stage 1: moments gathered"
        );
        let coarse = coarse_faces
            .take()
            .map(|faces| (problem.take_views(), faces));
        let (fine, views_chroma, sheen) =
            fine_problem(input, settings, levels, &problem.normals, coarse)?;
        let progress = std::sync::Mutex::new(on_iteration);
        let report = |m: ReflectionModel, i: usize, t: &EnergyTerms| {
            let mut f = progress
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            (*f)(m, i, t)
        };
        let mut first = || {
            stage_one_on_moments(
                &problem,
                &moments,
                gathered_s,
                &mut params,
                weights,
                settings.fast,
                &mut |m, i, t| report(m, i, t),
            )
        };
        let (report1, second) = match views_chroma {
            Some(chroma) => {
                let (report1, second) = rayon::join(first, || {
                    robust_rounds(fine, sheen, chroma, settings, levels, &mut |m, i, t| {
                        report(m, i, t)
                    })
                });
                (report1?, second)
            }
            // No chromaticity from the views: stage 1's, once it is found.
            None => {
                let report1 = first()?;
                let chroma = project_chroma(params.chroma);
                let second =
                    robust_rounds(fine, sheen, chroma, settings, levels, &mut |m, i, t| {
                        report(m, i, t)
                    });
                (report1, second)
            }
        };
        drop(moments);
        let normals = std::mem::take(&mut problem.normals);
        drop(problem);
        log_stage(&report1);
        stages.push(report1);
        return separation_from_robust(input, settings, &normals, params, stages, second, on_view);
    }
    if run_mirror {
        tracing::info!(
            vertices = vertex_count,
            pixels = problem.usable(),
            "stage 1: mirror model"
        );
        let report = match optimizer {
            Optimizer::Adam | Optimizer::Auto => minimise(
                &problem,
                ReflectionModel::Mirror,
                &mut params,
                weights,
                settings.adam,
                stop,
                on_iteration,
            )?,
            Optimizer::Fast => stage_one_fast(
                &problem,
                input.faces,
                &mut params,
                weights,
                settings.fast,
                on_iteration,
            )?,
        };
        log_stage(&report);
        stages.push(report);
    }

    if let Some(levels) = levels {
        let normals = std::mem::take(&mut problem.normals);
        // The fine problem is made from the input mesh's samples where they are every usable pixel.
        let coarse = coarse_faces
            .take()
            .map(|faces| (problem.take_views(), faces));
        let stage = robust_stage(
            input,
            settings,
            levels,
            &normals,
            Some(project_chroma(params.chroma)),
            coarse,
            on_iteration,
        )?
        .ok_or(SolverError::NotSeen)?;
        return separation_from_robust(input, settings, &normals, params, stages, stage, on_view);
    }

    // The mirror specular per vertex and view, rendered into the views (stage 2's initial g, or the
    // output of a mirror-only run).
    let mut sigma = vec![0.0; vertex_count];
    let mirror_g: Vec<Vec<f32>> = problem
        .views
        .iter()
        .map(|view| {
            if run_mirror {
                mirror_intensity_for_view(
                    &problem.positions,
                    &problem.normals,
                    view,
                    &params.light,
                    &params.k,
                    &mut sigma,
                );
                specular_scalar_from_mirror(view, &sigma)
            } else {
                vec![0.0; view.len()]
            }
        })
        .collect();

    let k = std::mem::take(&mut params.k);
    let g = if settings.model == ReflectionModel::Dichromatic {
        params.g = mirror_g;
        tracing::info!(
            from_mirror = run_mirror,
            "stage 2: dichromatic model, fresh Adam state"
        );
        let report = minimise(
            &problem,
            ReflectionModel::Dichromatic,
            &mut params,
            weights,
            settings.adam,
            stop,
            on_iteration,
        )?;
        log_stage(&report);
        stages.push(report);
        std::mem::take(&mut params.g)
    } else {
        mirror_g
    };

    let views = outputs(&problem, input, &params, &g, on_view)?;
    Ok(Separation {
        light: params.light,
        chroma: params.chroma,
        albedo: params.albedo,
        k,
        views,
        stages,
        shares: None,
    })
}

/// The most vertices `--diffuse-resolution auto` gives the subdivided mesh (2^24, 16.8 M): a memory bound,
/// not a quality one. The robust stage holds about 60 bytes a fine vertex at its peak (the chromaticity's
/// per-vertex extremes beside the positions and normals), so the bound keeps that under 1 GB whatever the
/// capture. Where it binds: 12 views of 6000×4000 on a 500k-vertex mesh, whose finest view asks for 3 levels
/// (32 M vertices, 0.55 covered pixels a vertex); level 2 (8 M, 2.2 pixels a vertex) scores the same on
/// that synthetic capture (RMSE×100 1.357 against 1.352, SSIM 0.9335 both; BENCHMARKS.md). Every capture
/// of EVALUATION.md and 12 × 3000×2000 stay far below it. `--diffuse-resolution N` asks for a level outright.
pub const MAX_FINE_VERTICES: u64 = 1 << 24;

/// The most levels up to `levels` that keep a mesh of `coarse_vertices` vertices under `max_vertices` once
/// subdivided (each level multiplies the vertices by about four: one new vertex per edge).
pub fn levels_within(levels: u32, coarse_vertices: u64, max_vertices: u64) -> u32 {
    let mut levels = levels;
    while levels > 0 && coarse_vertices.saturating_mul(1u64 << (2 * levels.min(31))) > max_vertices
    {
        levels -= 1;
    }
    levels
}

fn log_stage(report: &StageReport) {
    let first = report.history.first().map(|e| e.total).unwrap_or(f64::NAN);
    let last = report.history.last().map(|e| e.total).unwrap_or(f64::NAN);
    tracing::info!(
        stage = report.model.name(),
        iterations = report.iterations,
        converged = report.converged,
        objective_start = first,
        objective_end = last,
        "stage done"
    );
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::samples::ImageRef;
    use crate::test_scene::{look_at, model_scene, raster_at, ModelScene};

    fn angle_degrees(a: [f64; 3], b: [f64; 3]) -> f64 {
        let d = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
            / ((a.iter().map(|x| x * x).sum::<f64>() * b.iter().map(|x| x * x).sum::<f64>())
                .sqrt());
        d.clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// RMSE over the covered pixels of every view between an image set and the true diffuse.
    fn rmse_to_diffuse(scene: &ModelScene, images: &[&[f32]]) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for (j, img) in images.iter().enumerate() {
            for (p, &cov) in scene.coverage[j].iter().enumerate() {
                if cov {
                    for c in 0..3 {
                        sum += (f64::from(img[3 * p + c]) - f64::from(scene.diffuse[j][3 * p + c]))
                            .powi(2);
                        n += 1;
                    }
                }
            }
        }
        (sum / n as f64).sqrt()
    }

    /// [`rmse_to_diffuse`] of the scene's input and of a separation's highlight-free images.
    fn rmse_of_input_and_output(scene: &ModelScene, out: &Separation) -> (f64, f64) {
        let free: Vec<&[f32]> = out
            .views
            .iter()
            .map(|v| v.highlight_free.as_slice())
            .collect();
        let input: Vec<&[f32]> = scene.images.iter().map(|v| v.as_slice()).collect();
        (
            rmse_to_diffuse(scene, &input),
            rmse_to_diffuse(scene, &free),
        )
    }

    #[test]
    fn stage_one_recovers_the_chromaticity_and_fits_the_images() {
        let scene = model_scene(4, 5, 64);
        let settings = Settings {
            model: ReflectionModel::Mirror,
            max_iters: 1500,
            stop_tolerance: 0.0,
            ..Settings::default()
        };
        let out = separate(&scene.input(), &settings).unwrap();
        assert_eq!(out.stages.len(), 1);
        let h = &out.stages[0].history;
        let (first, last) = (h[0].data, h.last().unwrap().data);
        let angle = angle_degrees(out.chroma, scene.chroma);
        eprintln!(
            "E0 {first:e} -> {last:e}, C {:?} vs {:?}: {angle:.3}°",
            out.chroma, scene.chroma
        );
        assert!(angle < 2.0, "C off by {angle}°");
        assert!(last < first / 50.0, "E0 {first} -> {last}");
        // Mirror-only output removes stage 1's specular.
        let (before, after) = rmse_of_input_and_output(&scene, &out);
        eprintln!("RMSE to the true diffuse: input {before}, mirror {after}");
        assert!(after < 0.5 * before);
    }

    #[test]
    fn fast_and_adam_agree_on_stage_one() {
        // Both minimise the same objective on a textured scene (the model does not fit it exactly), each at
        // its defaults: the fast optimiser ends no more than 1 % above Adam (in fact below), and within 3 %
        // of where Adam run until its objective stops moving ends. (Their mirror-removed images differ:
        // the objective is flat along "albedo along C down, k up", and the two end at different points of
        // that valley; which is closer to the truth depends on the scene: docs/method.md.)
        let scene = textured_scene();
        let run = |optimizer: Optimizer, stop_tolerance: f64, max_iters: usize| {
            let settings = Settings {
                model: ReflectionModel::Mirror,
                optimizer,
                stop_tolerance,
                max_iters,
                ..Settings::default()
            };
            separate(&scene.input(), &settings).unwrap()
        };
        let fast = run(Optimizer::Fast, 1e-3, 2000);
        let adam = run(Optimizer::Adam, 1e-3, 2000);
        let adam_long = run(Optimizer::Adam, 1e-6, 6000);
        let total = |s: &Separation| s.stages[0].history.last().unwrap().total;
        let rmse = |s: &Separation| -> f64 {
            let imgs: Vec<&[f32]> = s
                .views
                .iter()
                .map(|v| v.highlight_free.as_slice())
                .collect();
            100.0 * rmse_to_diffuse(&scene, &imgs)
        };
        let (ef, ea, el) = (total(&fast), total(&adam), total(&adam_long));
        let (rf, ra) = (rmse(&fast), rmse(&adam));
        eprintln!(
            "objective fast {ef:e} ({} sweeps), Adam {ea:e} ({} steps), Adam to convergence {el:e} ({} steps); RMSE×100 fast {rf:.3}, Adam {ra:.3}",
            fast.stages[0].iterations,
            adam.stages[0].iterations,
            adam_long.stages[0].iterations,
        );
        assert!(ef <= 1.01 * ea, "fast {ef} above Adam's {ea}");
        assert!(ef <= 1.03 * el, "fast {ef} vs converged Adam {el}");
        let h = &fast.stages[0].history;
        assert!(h.windows(2).all(|w| w[1].total <= w[0].total));
        assert_eq!(fast.stages[0].seconds.len(), h.len());
        let c = fast.chroma;
        assert!(((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_optimiser_of_stage_one_changes_no_robust_output_image() {
        // The robust variant takes only the light from stage 1 (for the albedo and lighting.json): its
        // highlight-free images and specular are the same whichever optimiser fitted stage 1.
        let scene = textured_scene();
        let run = |optimizer: Optimizer| {
            let settings = Settings {
                optimizer,
                sphere_directions: 512,
                ..Settings::default()
            };
            separate(&scene.input(), &settings).unwrap()
        };
        let (fast, adam) = (run(Optimizer::Fast), run(Optimizer::Adam));
        for (a, b) in fast.views.iter().zip(&adam.views) {
            assert_eq!(a.highlight_free, b.highlight_free);
            assert_eq!(a.specular, b.specular);
        }
        assert_eq!(fast.chroma, adam.chroma);
    }

    #[test]
    fn images_held_as_stored_codes_separate_as_their_decoded_floats() {
        // The stage keeps each view as the file's 8-bit codes; the separation must be the one of the same
        // codes decoded to floats up front.
        let mut scene = textured_scene();
        let size = scene.size;
        let stored: Vec<colmap_io::StoredImage> = scene
            .images
            .iter()
            .map(|img| {
                let codes = img
                    .iter()
                    .map(|&v| colmap_io::srgb::srgb8_from_linear(v))
                    .collect();
                colmap_io::StoredImage::from_codes8(size, size, codes, colmap_io::Encoding::Srgb)
                    .unwrap()
            })
            .collect();
        scene.images = stored.iter().map(|s| s.linear().data).collect();
        // The common sheen's fit reads each image once more: counted at the end.
        let settings = Settings {
            sphere_directions: 512,
            sheen: false,
            ..Settings::default()
        };
        let floats = separate(&scene.input(), &settings).unwrap();
        let mut input = scene.input();
        for (view, s) in input.views.iter_mut().zip(&stored) {
            view.image = s.into();
        }
        let codes = separate(&input, &settings).unwrap();
        assert_eq!(floats.chroma, codes.chroma);
        assert_eq!(floats.albedo, codes.albedo);
        for (a, b) in floats.views.iter().zip(&codes.views) {
            assert_eq!(a.highlight_free, b.highlight_free);
            assert_eq!(a.specular, b.specular);
            assert!(a.usable > 0);
        }

        // In slots, every image is let go once the subdivided mesh is sampled and read again (once) for
        // its view's outputs: the same separation, and no image held at the end.
        use std::sync::atomic::{AtomicUsize, Ordering};
        let reads = std::sync::Arc::new(AtomicUsize::new(0));
        let slots: Vec<crate::image_slot::ImageSlot> = stored
            .iter()
            .map(|s| {
                let (copy, reads) = (s.clone(), std::sync::Arc::clone(&reads));
                crate::image_slot::ImageSlot::new(s.clone(), move || {
                    reads.fetch_add(1, Ordering::SeqCst);
                    Ok(copy.clone())
                })
            })
            .collect();
        let mut input = scene.input();
        for (view, s) in input.views.iter_mut().zip(&slots) {
            view.image = s.into();
        }
        let slotted = separate(&input, &settings).unwrap();
        assert_eq!(reads.load(Ordering::SeqCst), slots.len());
        assert!(slots.iter().all(|s| !s.is_held()));
        // A large capture's images also go once stage 1's samples are taken; the fine mesh's samples are
        // made from those, so the outputs read them a second time only.
        let large = Settings {
            release_between_samplings: 0,
            ..settings
        };
        let twice = separate(&input, &large).unwrap();
        assert_eq!(reads.load(Ordering::SeqCst), 3 * slots.len());
        assert!(slots.iter().all(|s| !s.is_held()));
        for sep in [&slotted, &twice] {
            assert_eq!(sep.chroma, codes.chroma);
            for (a, b) in sep.views.iter().zip(&codes.views) {
                assert_eq!(a.highlight_free, b.highlight_free);
                assert_eq!(a.specular, b.specular);
            }
        }
        // With the common sheen, each image (let go by the runs above) is read for the sampling and for the
        // fit, which keeps it for the outputs of a capture this small (a large one's are let go and read a
        // third time, but for the last fit view's): the separation is the one of the images held throughout.
        let sheen = Settings {
            sheen: true,
            ..settings
        };
        let held = separate(&scene.input(), &sheen).unwrap();
        let before = reads.load(Ordering::SeqCst);
        let read_twice = separate(&input, &sheen).unwrap();
        assert_eq!(reads.load(Ordering::SeqCst) - before, 2 * slots.len());
        let before = reads.load(Ordering::SeqCst);
        let large_sheen = separate(
            &input,
            &Settings {
                release_between_samplings: 0,
                ..sheen.clone()
            },
        )
        .unwrap();
        // Let go after stage 1's samples, after the fit and after the outputs; but the last fit view's image
        // is held from the fit to its outputs, made first.
        assert_eq!(reads.load(Ordering::SeqCst) - before, 3 * slots.len() - 1);
        assert!(slots.iter().all(|s| !s.is_held()));
        for (a, b) in large_sheen.views.iter().zip(&held.views) {
            assert_eq!(a.specular, b.specular);
        }
        assert!(slots.iter().all(|s| !s.is_held()));
        assert!(held.shares.is_some());
        for (a, b) in read_twice.views.iter().zip(&held.views) {
            assert_eq!(a.highlight_free, b.highlight_free);
            assert_eq!(a.specular, b.specular);
        }
    }

    #[test]
    fn stage_two_output_is_closer_to_the_true_diffuse_than_the_input() {
        let scene = model_scene(4, 5, 64);
        let settings = Settings {
            variant: Variant::Paper,
            max_iters: 1000,
            ..Settings::default()
        };
        let out = separate(&scene.input(), &settings).unwrap();
        assert_eq!(out.stages.len(), 2);
        assert_eq!(out.stages[0].model, ReflectionModel::Mirror);
        assert_eq!(out.stages[1].model, ReflectionModel::Dichromatic);
        for st in &out.stages {
            eprintln!(
                "{}: {} iterations (converged {}), objective {:e} -> {:e}",
                st.model.name(),
                st.iterations,
                st.converged,
                st.history[0].total,
                st.history.last().unwrap().total
            );
        }
        let (before, after) = rmse_of_input_and_output(&scene, &out);
        eprintln!("RMSE to the true diffuse: input {before}, dichromatic {after}");
        assert!(after < before, "{after} >= {before}");
        // Stage 2 starts where stage 1 left the specular: its first data term equals stage 1's last.
        let e1 = out.stages[0].history.last().unwrap().data;
        let e2 = out.stages[1].history[0].data;
        assert!((e1 - e2).abs() < 1e-6 * e1.max(1e-9) + 1e-9, "{e1} vs {e2}");
    }

    /// A model scene on a coarse mesh whose diffuse carries a texture finer than the mesh (a function of the
    /// surface point, so every view sees the same texture).
    fn textured_scene() -> ModelScene {
        let mut scene = model_scene(2, 6, 96);
        for j in 0..scene.cameras.len() {
            let pose = scene.poses[j];
            let raster = raster_at(&scene.cameras[j], &pose, &scene.vertices, &scene.faces);
            for p in 0..scene.coverage[j].len() {
                let Some((tri, w)) = raster.weights_at(p) else {
                    continue;
                };
                let face = scene.faces[tri as usize];
                let x: [f64; 3] = [0, 1, 2].map(|k| {
                    (0..3)
                        .map(|t| f64::from(w[t]) * f64::from(scene.vertices[face[t] as usize][k]))
                        .sum()
                });
                let factor = 1.0 + 0.25 * (23.0 * x[0]).sin() * (19.0 * x[1] + 7.0 * x[2]).sin();
                // A sharp highlight (a small light, as on skin) instead of the scene's broad mirror term,
                // which every view sees and no least-specular prior can tell from the diffuse.
                let n = crate::samples::view_direction([0.0; 3], x);
                let o = crate::samples::view_direction(x, pose.inverse().translation);
                let omega = crate::samples::mirror_direction(n, o);
                let lobe = [0.5, 0.3, 0.81];
                let t: f64 = (0..3).map(|k| omega[k] * lobe[k]).sum::<f64>().max(0.0);
                let spec = 0.5 * t.powi(60);
                for c in 0..3 {
                    let textured = scene.diffuse[j][3 * p + c] * factor as f32;
                    scene.images[j][3 * p + c] = textured + (spec * scene.chroma[c]) as f32;
                    scene.diffuse[j][3 * p + c] = textured;
                }
            }
        }
        scene
    }

    #[test]
    fn the_robust_variant_beats_the_input_and_the_papers_stage_two() {
        let scene = textured_scene();
        let input: Vec<&[f32]> = scene.images.iter().map(|v| v.as_slice()).collect();
        let before = rmse_to_diffuse(&scene, &input);
        let run = |variant: Variant, ratio_weight: f64, evidence: bool| {
            let settings = Settings {
                variant,
                max_iters: 300,
                sphere_directions: 512,
                robust: RobustSettings {
                    ratio_weight,
                    ..RobustSettings::default()
                },
                evidence: EvidenceSettings {
                    enabled: evidence,
                    ..EvidenceSettings::default()
                },
                ..Settings::default()
            };
            let out = separate(&scene.input(), &settings).unwrap();
            let free: Vec<&[f32]> = out
                .views
                .iter()
                .map(|v| v.highlight_free.as_slice())
                .collect();
            (rmse_to_diffuse(&scene, &free), out)
        };
        let (paper, _) = run(Variant::Paper, 0.0, false);
        // The cues as they are, without the evidence test.
        let (cross, _) = run(Variant::Robust, 0.0, false);
        let (robust, out) = run(
            Variant::Robust,
            RobustSettings::default().ratio_weight,
            false,
        );
        // The default: the same with the evidence test, which on this scene's random vertex colours (a
        // brighter vertex within the misregistration radius of most pixels) keeps less of each highlight.
        let (default, _) = run(
            Variant::Robust,
            RobustSettings::default().ratio_weight,
            true,
        );
        let angle = angle_degrees(out.chroma, scene.chroma);
        eprintln!(
            "RMSE to the true diffuse: input {before}, paper {paper}, robust {robust} \
             (cross-view cue alone {cross}; with the evidence test {default}); C {angle:.2}°"
        );
        // The evidence test only ever takes removal away: the default lies between the input and the cues.
        assert!(default < 0.9 * before, "{default} vs input {before}");
        assert!(
            default >= robust - 1e-6,
            "{default} vs the cues without the test {robust}"
        );
        // The cross-view cue alone removes most of the highlight. This scene's vertices have random colours,
        // which the intensity-ratio cue misjudges (its clusters mix them): uncapped, it would call part of
        // that colour specular. The gate to the cross-view support and the cap at a few times the
        // cross-view cue keep the default's fusion as good as the cross-view cue alone here (on faces it is
        // better: tests/test_quality.py).
        assert!(cross < 0.75 * before, "{cross} vs input {before}");
        assert!(robust < 0.75 * before, "{robust} vs input {before}");
        assert!(
            robust < 1.05 * cross,
            "{robust} vs cross-view cue alone {cross}"
        );
        assert!(robust < paper, "{robust} vs paper {paper}");
        assert!(angle < 2.0, "C off by {angle}°");
        assert_eq!(out.stages.len(), 2);
        assert_eq!(out.albedo.len(), scene.vertices.len());
        // The robust stage's objective does not rise over its rounds.
        let h = &out.stages[1].history;
        assert!(h.last().unwrap().total <= h[0].total + 1e-12);
    }

    #[test]
    fn stage_one_on_a_pixel_grid_changes_no_robust_output_image() {
        // In the robust variant stage 1 only gives the light: fitting it on one pixel in four must leave
        // the highlight-free images and the specular exactly as with every pixel, and the light close.
        // With every pixel the fine problem is made from stage 1's samples (`fine_samples_from_coarse`),
        // on the grid by rasterizing and sampling the fine mesh: the images must not tell the two apart.
        let scene = textured_scene();
        let run = |grid: u32| {
            let settings = Settings {
                stage1_grid: grid,
                optimizer: Optimizer::Adam,
                max_iters: 200,
                sphere_directions: 512,
                ..Settings::default()
            };
            separate(&scene.input(), &settings).unwrap()
        };
        let (full, grid) = (run(1), run(2));
        assert!(grid.stages[0].history.len() > 1);
        for (a, b) in full.views.iter().zip(&grid.views) {
            assert_eq!(a.highlight_free, b.highlight_free);
            assert_eq!(a.specular, b.specular);
        }
        assert_eq!(full.chroma, grid.chroma);
        let dl: f64 = full
            .light
            .iter()
            .zip(&grid.light)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let norm: f64 = full.light.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!(dl < 0.1 * norm, "light moved by {dl} of {norm}");
    }

    #[test]
    fn one_view_takes_the_light_colour_from_stage_one() {
        // No vertex is seen twice, so there are no cross-view differences: the robust stage, which runs
        // beside stage 1, waits for stage 1's chromaticity and runs with it.
        let scene = model_scene(2, 1, 48);
        let settings = Settings {
            sphere_directions: 256,
            ..Settings::default()
        };
        let out = separate(&scene.input(), &settings).unwrap();
        assert_eq!(out.stages.len(), 2);
        assert_eq!(out.stages[1].optimizer, "robust alternation");
        let norm = out.chroma.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-9 && out.chroma.iter().all(|&c| c >= 0.0));
        // One view is all stage 1 has to go on (12.6° off here); the robust stage refines it from its
        // residuals but cannot do much better without a second view.
        let angle = angle_degrees(out.chroma, scene.chroma);
        assert!(angle < 20.0, "C off by {angle}°");
        assert!(out.views[0].usable > 0);
        assert!(out.views[0]
            .specular
            .iter()
            .all(|g| g.is_finite() && *g >= 0.0));
    }

    #[test]
    fn the_robust_variant_leaves_a_scene_without_highlights_alone() {
        // No specular: every residual along C is noise-free and below the prior, so g is 0 everywhere and
        // the output is the input.
        let mut scene = model_scene(2, 4, 48);
        scene.images = scene.diffuse.clone();
        for (img, cov) in scene.images.iter_mut().zip(&scene.coverage) {
            for (p, &c) in cov.iter().enumerate() {
                if !c {
                    img[3 * p..3 * p + 3].copy_from_slice(&[0.05; 3]);
                }
            }
        }
        let settings = Settings {
            max_iters: 50,
            sphere_directions: 256,
            ..Settings::default()
        };
        let out = separate(&scene.input(), &settings).unwrap();
        let g_max = out
            .views
            .iter()
            .flat_map(|v| v.specular.iter().copied())
            .fold(0.0f32, f32::max);
        assert!(g_max < 0.02, "largest g {g_max}");
    }

    fn quick() -> Settings {
        Settings {
            variant: Variant::Paper,
            max_iters: 4,
            sphere_directions: 256,
            ..Settings::default()
        }
    }

    #[test]
    fn views_are_handed_over_in_order_and_a_break_stops_them() {
        let scene = model_scene(2, 3, 32);
        let input = scene.input();
        for settings in [
            quick(),
            Settings {
                variant: Variant::Robust,
                ..quick()
            },
        ] {
            let whole = separate(&input, &settings).unwrap();
            let mut seen = Vec::new();
            let counted = separate_into(&input, &settings, &mut |_, _, _| {}, &mut |j, c, v| {
                assert_eq!(
                    c, whole.chroma,
                    "the sink gets the separation's light colour"
                );
                assert_eq!(v, whole.views[j], "view {j} as separate() makes it");
                seen.push(j);
                ControlFlow::Continue(())
            })
            .unwrap();
            // Each view once (the common sheen's kept views may come first).
            seen.sort_unstable();
            assert_eq!(seen, (0..whole.views.len()).collect::<Vec<_>>());
            assert_eq!(counted.chroma, whole.chroma);
            assert_eq!(counted.albedo, whole.albedo);
            let counts: Vec<ViewCounts> = whole.views.iter().map(ViewSeparation::counts).collect();
            assert_eq!(counted.views, counts);

            let mut calls = 0;
            let stopped = separate_into(&input, &settings, &mut |_, _, _| {}, &mut |_, _, _| {
                calls += 1;
                ControlFlow::Break(())
            })
            .unwrap();
            assert_eq!(
                (calls, stopped.views.len()),
                (1, 1),
                "{:?}",
                settings.variant
            );
        }
    }

    #[test]
    fn the_specular_rgb_is_g_times_the_chromaticity_in_any_buffer() {
        let g: Vec<f32> = (0..10_000).map(|i| (i % 97) as f32 * 0.01).collect();
        let chroma = [0.76, 0.53, 0.36];
        // A buffer that held another image (a written diffuse) is overwritten whole.
        let mut rgb = vec![f32::NAN; 3 * g.len()];
        specular_rgb_into(&g, chroma, &mut rgb);
        for (p, &gs) in rgb.chunks_exact(3).zip(&g) {
            for k in 0..3 {
                assert_eq!(p[k], gs * chroma[k] as f32);
            }
        }
        let vs = ViewSeparation {
            width: 100,
            height: 100,
            specular: g,
            highlight_free: Vec::new(),
            diffuse: Vec::new(),
            on_mesh: Vec::new(),
            confidence: Vec::new(),
            evidence: None,
            covered: 0,
            usable: 0,
            saturated: 0,
        };
        assert_eq!(vs.specular_rgb(chroma), rgb);
    }

    #[test]
    fn outputs_follow_the_masks_and_saturation() {
        let mut scene = model_scene(2, 3, 32);
        let covered: Vec<usize> = (0..scene.coverage[0].len())
            .filter(|&p| scene.coverage[0][p])
            .collect();
        let (hot, masked) = (covered[covered.len() / 2], covered[covered.len() / 3]);
        scene.images[0][3 * hot + 1] = 0.99;
        let outside = scene.coverage[0].iter().position(|c| !c).unwrap();
        let mut mask = vec![false; scene.coverage[0].len()];
        mask[masked] = true;
        let mut input = scene.input();
        input.views[0].saturated = Some(&mask);
        let out = separate(&input, &quick()).unwrap();
        let v = &out.views[0];
        assert_eq!(v.covered, covered.len());
        assert_eq!(v.saturated, 2);
        assert_eq!(v.usable, covered.len() - 2);
        for (j, view) in out.views.iter().enumerate() {
            let n = scene.coverage[j].iter().filter(|&&c| c).count();
            assert_eq!(view.covered, n);
            assert_eq!(view.specular.len(), 32 * 32);
            assert_eq!(view.highlight_free.len(), 3 * 32 * 32);
        }
        for p in [hot, masked] {
            assert_eq!(v.specular[p], 0.0);
            for c in 0..3 {
                assert_eq!(v.highlight_free[3 * p + c], v.diffuse[3 * p + c].max(0.0));
            }
        }
        for c in 0..3 {
            assert_eq!(
                v.highlight_free[3 * outside + c],
                scene.images[0][3 * outside + c]
            );
            assert_eq!(v.diffuse[3 * outside + c], 0.0);
        }
        assert_eq!(v.specular[outside], 0.0);
        let spec = out.specular_image(0).unwrap();
        let p = covered[5];
        for c in 0..3 {
            let expect =
                (scene.images[0][3 * p + c] - v.specular[p] * out.chroma[c] as f32).max(0.0);
            assert!((v.highlight_free[3 * p + c] - expect).abs() < 1e-6);
            assert_eq!(spec[3 * p + c], v.specular[p] * out.chroma[c] as f32);
        }
        assert!(out.specular_image(3).is_none());
    }

    #[test]
    fn skipping_the_mirror_stage_starts_stage_two_with_zero_specular() {
        let scene = model_scene(2, 3, 32);
        let settings = Settings {
            no_mirror_init: true,
            ..quick()
        };
        let out = separate(&scene.input(), &settings).unwrap();
        assert_eq!(out.stages.len(), 1);
        assert_eq!(out.stages[0].model, ReflectionModel::Dichromatic);
        assert!(out.k.iter().all(|&k| k == 0.0));
        assert_eq!(out.stages[0].history.len(), out.stages[0].iterations + 1);
        // Without E_NN and E_OSP the objective is the data term alone.
        let settings = Settings {
            no_nn: true,
            no_osp: true,
            ..settings
        };
        let out = separate(&scene.input(), &settings).unwrap();
        for e in &out.stages[0].history {
            assert_eq!(e.total, e.data);
        }
    }

    #[test]
    fn initial_albedo_is_the_mesh_colour_over_c_or_the_mean_observation() {
        let scene = model_scene(2, 3, 32);
        let colors: Vec<[f32; 3]> = (0..scene.vertices.len())
            .map(|i| [0.2, 0.3, (i % 7) as f32 / 10.0])
            .collect();
        let mut input = scene.input();
        input.colors = Some(&colors);
        let settings = Settings {
            max_iters: 0,
            ..quick()
        };
        let out = separate(&input, &settings).unwrap();
        let s3 = 3.0_f64.sqrt();
        for (a, c) in out.albedo.iter().zip(&colors) {
            for ch in 0..3 {
                assert!((a[ch] - f64::from(c[ch]) * s3).abs() < 1e-6);
            }
        }
        // Without colours: the barycentric-weighted mean of the vertex's observations, over C.
        let problem = problem_from_input(&scene.input(), &settings).unwrap();
        let albedo = initial_albedo(&problem, None, [1.0 / s3; 3]);
        let mut num = vec![[0.0f64; 3]; problem.vertex_count()];
        let mut den = vec![0.0f64; problem.vertex_count()];
        for view in &problem.views {
            for s in 0..view.len() {
                let (ids, w) = (view.vertex_ids(s), view.weights(s));
                for t in 0..3 {
                    for (n, &o) in num[ids[t] as usize].iter_mut().zip(&view.rgb(s)) {
                        *n += w[t] * f64::from(o);
                    }
                    den[ids[t] as usize] += w[t];
                }
            }
        }
        for v in 0..problem.vertex_count() {
            if den[v] > 0.0 {
                for ch in 0..3 {
                    assert!((albedo[v][ch] - num[v][ch] / den[v] * s3).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn impossible_inputs_are_clear_errors() {
        let scene = model_scene(1, 2, 16);
        let settings = quick();

        let mut input = scene.input();
        input.views.clear();
        assert_eq!(
            separate(&input, &settings).unwrap_err(),
            SolverError::NoViews
        );

        // Cameras looking away from the mesh.
        let mut input = scene.input();
        for v in input.views.iter_mut() {
            v.cam_from_world = look_at([0.0, 0.0, 5.0], [0.0, 0.0, 10.0]);
        }
        let err = separate(&input, &settings).unwrap_err();
        assert_eq!(err, SolverError::NotSeen);
        assert!(err.to_string().contains("coordinate frame"));

        let all_hot = Settings {
            saturation: 1e-6,
            ..quick()
        };
        assert!(matches!(
            separate(&scene.input(), &all_hot).unwrap_err(),
            SolverError::AllSaturated { .. }
        ));

        let mut input = scene.input();
        input.views[1].image = ImageRef {
            width: 15,
            height: 16,
            data: &scene.images[1][..3 * 15 * 16],
        }
        .into();
        let err = separate(&input, &settings).unwrap_err();
        assert!(matches!(err, SolverError::View { view: 1, .. }), "{err}");
        assert!(err.to_string().contains("view1.png"));

        let mut input = scene.input();
        let ViewSource::Image(ViewImage::Linear(whole)) = input.views[0].image else {
            unreachable!("the test scene's images are linear floats")
        };
        input.views[0].image = ImageRef {
            data: &scene.images[0][..10],
            ..whole
        }
        .into();
        assert!(matches!(
            separate(&input, &settings).unwrap_err(),
            SolverError::View { view: 0, .. }
        ));

        let mut input = scene.input();
        let normals = vec![[0.0f32, 0.0, 1.0]; 3];
        input.normals = Some(&normals);
        assert!(matches!(
            separate(&input, &settings).unwrap_err(),
            SolverError::AttributeLength {
                what: "normals",
                ..
            }
        ));

        let mut input = scene.input();
        let bad_faces = vec![[0u32, 1, 99_999]];
        input.faces = &bad_faces;
        assert!(matches!(
            separate(&input, &settings).unwrap_err(),
            SolverError::Mesh(_)
        ));
        input.faces = &[];
        assert!(matches!(
            separate(&input, &settings).unwrap_err(),
            SolverError::EmptyMesh { .. }
        ));

        let mut cam = scene.cameras[0].clone();
        cam.params.pop();
        let mut input = scene.input();
        input.views[0].camera = &cam;
        assert!(matches!(
            separate(&input, &settings).unwrap_err(),
            SolverError::Raster { view: 0, .. }
        ));

        for bad in [
            Settings {
                lambda_nn: -1.0,
                ..quick()
            },
            Settings {
                lambda_osp: f64::NAN,
                ..quick()
            },
            Settings {
                saturation: 0.0,
                ..quick()
            },
            Settings {
                sphere_directions: 0,
                ..quick()
            },
            Settings {
                variant: Variant::Robust,
                robust: RobustSettings {
                    iterations: 0,
                    ..RobustSettings::default()
                },
                ..quick()
            },
            Settings {
                variant: Variant::Robust,
                robust: RobustSettings {
                    ratio_weight: 1.5,
                    ..RobustSettings::default()
                },
                ..quick()
            },
            Settings {
                variant: Variant::Robust,
                robust: RobustSettings {
                    relaxation: 2.0,
                    ..RobustSettings::default()
                },
                ..quick()
            },
        ] {
            assert!(matches!(
                separate(&scene.input(), &bad).unwrap_err(),
                SolverError::Settings(_)
            ));
        }
    }

    #[test]
    fn fine_samples_from_the_coarse_ones_are_those_of_the_subdivided_raster() {
        let scene = model_scene(4, 5, 64);
        let input = scene.input();
        // A low threshold, so that some covered pixels are saturated and move too.
        let settings = Settings {
            saturation: 0.3,
            ..Settings::default()
        };
        for levels in [0u32, 1, 2] {
            let (coarse, faces) = problem_and_faces_from_input(&input, &settings, true).unwrap();
            let faces = faces.unwrap();
            assert!(coarse.views.iter().any(|v| !v.saturated.pixel.is_empty()));
            let normals = unit_normals(input.vertices, input.faces, input.normals);
            let fine =
                subdivided(input.vertices, input.faces, Some(&normals), None, levels).unwrap();
            let (sampled, _) = problem_from_mesh(
                &input,
                fine.vertices.clone(),
                &fine.faces,
                fine.normals.clone().unwrap(),
                Some((input.vertices, input.faces, levels)),
                &settings,
                false,
                false,
            )
            .unwrap();
            let mut usable = 0;
            for (j, (view, tri)) in coarse.views.into_iter().zip(faces).enumerate() {
                let moved =
                    fine_samples_from_coarse(view, tri, levels, &fine.faces, fine.vertices.len())
                        .unwrap();
                usable += moved.len();
                assert_eq!(moved, sampled.views[j], "view {j}, {levels} levels");
            }
            assert!(usable > 0);
        }
        // Triangles that do not match the samples are refused, not a panic.
        let (coarse, faces) = problem_and_faces_from_input(&input, &settings, true).unwrap();
        let view = coarse.views.into_iter().next().unwrap();
        let mut tri = faces.unwrap().swap_remove(0);
        tri.usable.pop();
        assert!(fine_samples_from_coarse(view, tri, 1, input.faces, input.vertices.len()).is_err());
    }

    #[test]
    fn auto_resolution_stays_within_the_vertex_bound() {
        // 500k vertices: 3 levels would make 32 M, 2 make 8 M.
        assert_eq!(levels_within(3, 500_000, MAX_FINE_VERTICES), 2);
        assert_eq!(levels_within(2, 500_000, MAX_FINE_VERTICES), 2);
        assert_eq!(levels_within(4, 16_000, MAX_FINE_VERTICES), 4);
        assert_eq!(levels_within(3, 1 << 40, MAX_FINE_VERTICES), 0);
        assert_eq!(levels_within(0, u64::MAX, 1), 0);
        // A small scene keeps the level its finest view asks for; an explicit level is taken as asked.
        let problem = crate::test_scene::problem_with_random_images(1, 1, 1, 64);
        let ppv = problem.views[0].covered as f64
            / problem.views[0]
                .seen
                .iter()
                .map(|w| w.count_ones() as f64)
                .sum::<f64>();
        assert_eq!(
            robust_levels(&problem, DiffuseResolution::Auto),
            levels_for_pixels_per_vertex(ppv, MAX_LEVELS)
        );
        assert_eq!(robust_levels(&problem, DiffuseResolution::Levels(3)), 3);
    }

    #[test]
    fn normals_are_computed_or_repaired() {
        let (v, f) = crate::test_scene::icosphere(1);
        let computed = unit_normals(&v, &f, None);
        for (n, p) in computed.iter().zip(&v) {
            // On a sphere the area-weighted normal is close to the radius.
            let d: f32 = (0..3).map(|k| n[k] * p[k]).sum();
            assert!(d > 0.98, "{d}");
        }
        let mut given = vec![[0.0f32, 0.0, 2.0]; v.len()];
        given[3] = [0.0; 3];
        given[4] = [f32::NAN, 0.0, 0.0];
        let fixed = unit_normals(&v, &f, Some(&given));
        assert_eq!(fixed[0], [0.0, 0.0, 1.0]);
        assert_eq!(fixed[3], computed[3]);
        assert_eq!(fixed[4], computed[4]);
    }

    /// Rough cost of one iteration at a larger size (run by hand: `cargo test -p hlr-solver --release
    /// timing_ -- --ignored --nocapture`).
    #[test]
    #[ignore]
    fn timing_four_megapixel_views() {
        let scene = model_scene(6, 4, 1024);
        let input = scene.input();
        let t0 = std::time::Instant::now();
        let problem = problem_from_input(&input, &Settings::default()).unwrap();
        let prep = t0.elapsed();
        let mut params = Params {
            light: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            chroma: [1.0 / 3.0_f64.sqrt(); 3],
            albedo: vec![[0.5; 3]; problem.vertex_count()],
            k: vec![0.1; problem.vertex_count()],
            g: Vec::new(),
        };
        let mut scratch = crate::energy::Scratch::new(&problem);
        let mut grad = params.zeros_like();
        let w = Settings::default().weights();
        let t1 = std::time::Instant::now();
        let iters = 10;
        for _ in 0..iters {
            crate::energy::energy_and_gradient(
                &problem,
                ReflectionModel::Mirror,
                &params,
                w,
                &mut scratch,
                &mut grad,
            );
        }
        let mirror = t1.elapsed() / iters;
        params.k.clear();
        params.g = problem.views.iter().map(|v| vec![0.1; v.len()]).collect();
        let mut grad = params.zeros_like();
        let t2 = std::time::Instant::now();
        for _ in 0..iters {
            crate::energy::energy_and_gradient(
                &problem,
                ReflectionModel::Dichromatic,
                &params,
                w,
                &mut scratch,
                &mut grad,
            );
        }
        let dichromatic = t2.elapsed() / iters;
        eprintln!(
            "{} samples, {} vertices, {} threads: sampling {prep:?}, mirror {mirror:?}/iter, dichromatic {dichromatic:?}/iter",
            problem.usable(),
            problem.vertex_count(),
            rayon::current_num_threads()
        );
    }

    #[test]
    fn the_separation_does_not_depend_on_the_thread_count() {
        // 10242 vertices (two merge blocks) and two sample chunks per view.
        // Both optimisers of stage 1; the wall times aside.
        let scene = model_scene(5, 3, 128);
        for optimizer in [Optimizer::Adam, Optimizer::Fast] {
            let settings = Settings {
                max_iters: 3,
                optimizer,
                ..quick()
            };
            let run = |threads: usize| {
                let mut out = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| separate(&scene.input(), &settings).unwrap());
                out.stages.iter_mut().for_each(|s| s.seconds.clear());
                out
            };
            let (one, three) = (run(1), run(3));
            assert!(one.views[0].usable > crate::samples::SAMPLE_CHUNK);
            assert_eq!(one, three, "{optimizer:?}");
        }
    }
}
