//! The command line: `hlr <command> [flags]`, kebab-case flags with COLMAP-style aliases.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Multi-view specular highlight removal, as a stage between COLMAP passes.
#[derive(Debug, Parser)]
#[command(name = "hlr", version, about, long_about = None)]
pub struct Cli {
    /// Print nothing but errors (and the JSON where --json is given).
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// More log output (repeat for more).
    #[arg(long, short, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Describe a COLMAP workspace: model, database and mesh, as hlr reads them.
    Inspect(InspectArgs),
    /// Rewrite a sparse model in binary or text (like `colmap model_converter`).
    Convert(ConvertArgs),
    /// Remove the highlights of every image of a workspace; write the cleaned workspace.
    Run(RunArgs),
    /// Make a synthetic multi-view face capture with ground truth, as a COLMAP workspace.
    Synth(SynthArgs),
    /// Score predicted highlight-free images against ground truth (RMSE x100, SSIM; SD and RSD across views).
    Eval(EvalArgs),
    /// Rebuild O/hlr/report.html (pictures, scores, light, objective) from a finished `hlr run` output.
    Report(ReportArgs),
    /// Write the sparse model's points with oriented normals as a PLY for `colmap poisson_mesher` (a mesh
    /// without dense stereo).
    OrientedPoints(OrientedPointsArgs),
}

/// `hlr oriented-points`.
#[derive(Debug, Args)]
pub struct OrientedPointsArgs {
    /// Where the workspace is (its sparse model is read).
    #[command(flatten)]
    pub ws: WorkspaceArgs,
    /// The PLY to write (x y z nx ny nz red green blue, as stereo_fusion's fused.ply); replaced if it exists.
    #[arg(long, visible_alias = "output_path", value_name = "PLY")]
    pub out: PathBuf,
    /// Each normal is the smallest principal axis of this many nearest points (the point itself included).
    #[arg(long, value_name = "K", default_value_t = 20)]
    pub neighbours: usize,
}

/// `hlr report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The output folder of a finished `hlr run`.
    #[arg(value_name = "OUT")]
    pub out: PathBuf,
    /// Ground truth (`ground_truth/` with `diffuse/`, `mask/`, `specular/`); default: the input workspace's
    /// `ground_truth/` where it exists.
    #[arg(long, value_name = "DIR")]
    pub gt: Option<PathBuf>,
}

/// `hlr synth`.
#[derive(Debug, Args, Clone)]
pub struct SynthArgs {
    /// The workspace folder to create.
    #[arg(long, visible_alias = "output_path", value_name = "DIR")]
    pub out: PathBuf,
    /// Number of views on the arc.
    #[arg(long, default_value_t = 12)]
    pub views: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 600)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 800)]
    pub height: u32,
    /// Seed of everything random (head shape, skin, lights, noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The yaw span of the camera arc in degrees.
    #[arg(long, default_value_t = 120.0)]
    pub arc_deg: f64,
    /// The light's chromaticity: warm, cool, white or R,G,B.
    #[arg(long, default_value = "warm")]
    pub light_color: String,
    /// RMS of the low-frequency noise on the rough mesh, in metres.
    #[arg(long, default_value_t = 0.0008)]
    pub mesh_noise: f64,
    /// The sensor noise's standard deviation, as a multiple of a native sensor pixel's (1). A capture
    /// resized F times down before the stage, as the paper's 800×400 crops of 24-Mpixel photographs were,
    /// averages F² pixels into one: 1/F.
    #[arg(long, default_value_t = 1.0)]
    pub noise_scale: f64,
    /// Target covered pixels per rough-mesh vertex per view (sets the rough mesh's vertex count).
    #[arg(long, conflicts_with = "rough_vertices")]
    pub pixels_per_vertex: Option<f64>,
    /// The rough mesh's vertex count (default: about 17 covered pixels per vertex per view, as a Poisson mesh).
    #[arg(long)]
    pub rough_vertices: Option<usize>,
    /// Triangles of the true head mesh.
    #[arg(long, default_value_t = crate::synth::head::DEFAULT_TRIANGLES)]
    pub triangles: usize,
    /// The camera model of the capture.
    #[arg(long, value_enum, default_value_t = SynthCameraModel::SimpleRadial)]
    pub camera_model: SynthCameraModel,
    /// The COLMAP version whose files to write.
    #[arg(long, value_enum, default_value_t = SynthFormat::Colmap38)]
    pub format: SynthFormat,
    /// Number of lights (1-3: a key softbox, a fill, a top light), besides the SH environment; default:
    /// 1-3 drawn from the seed.
    #[arg(long, value_name = "N")]
    pub lights: Option<usize>,
    /// Per-view exposure jitter, the standard deviation in stops (log2 of a gain drawn per view, the
    /// capture's geometric mean kept at 1): auto-exposure between photographs. 0 (default): none.
    #[arg(long, value_name = "STOPS", default_value_t = 0.0)]
    pub exposure_jitter: f64,
    /// Per-view white-balance jitter, the standard deviation of the natural log of a gain drawn per view
    /// and channel (each channel's geometric mean over the views kept at 1): auto white balance.
    /// 0 (default): none.
    #[arg(long, value_name = "SD", default_value_t = 0.0)]
    pub wb_jitter: f64,
    /// Misregister the workspace's mesh by this many pixels: every rough-mesh vertex moved by P pixels'
    /// worth (at the head's distance) along a slowly varying direction, so its image in a view is off by
    /// up to P px. 0 (default): the rough mesh as it is.
    #[arg(long, value_name = "PX", default_value_t = 0.0)]
    pub mesh_shift_px: f64,
    /// Matte achromatic objects in the frame (0-6, in order: a white collar under the chin, a grey sphere,
    /// a white box, a grey panel behind the head, a white cylinder, a white sphere), Lambertian without
    /// specular, in the true and the rough mesh. 0 (default): the head alone.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub matte_props: usize,
    /// Multiplier of the skin's specular strength everywhere: 0 makes a fully matte capture.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub specular_scale: f64,
    /// The skin's GGX roughness α as a range LO,HI (e.g. 0.3,0.5: the broad sheen of measured skin over
    /// the whole face): the regional map (smooth T-zone, rough cheeks) rescaled into it. Default: the
    /// regional map itself (T-zone 0.11, cheeks 0.40).
    #[arg(long, value_name = "LO,HI")]
    pub roughness: Option<String>,
    /// The skin's Fresnel reflectance at normal incidence (Schlick), 0.028 for n ≈ 1.4.
    #[arg(long, value_name = "F0", default_value_t = crate::synth::skin::SKIN_F0)]
    pub f0: f64,
    /// Replace an existing output folder.
    #[arg(long)]
    pub overwrite: bool,
}

/// `--camera-model` of `hlr synth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SynthCameraModel {
    /// No distortion.
    Pinhole,
    /// One radial distortion coefficient.
    SimpleRadial,
}

/// `--format` of `hlr synth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SynthFormat {
    /// COLMAP 3.8: no rigs/frames, the 3.8 database schema.
    Colmap38,
    /// COLMAP 4.x: rigs.bin and frames.bin, the 4.x database schema.
    Colmap4,
}

/// `hlr eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The predicted images: a folder of images, an `hlr run` output, or a workspace (its `images/`).
    #[arg(long, value_name = "DIR")]
    pub pred: PathBuf,
    /// The ground-truth diffuse images, or a `ground_truth/` folder holding `diffuse/`, `mask/`, `specular/`.
    #[arg(long, value_name = "DIR")]
    pub gt: PathBuf,
    /// Masks (white = measured); default: `mask/` beside the ground truth where it exists.
    #[arg(long, value_name = "DIR")]
    pub mask: Option<PathBuf>,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `hlr convert`.
#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// The sparse model folder to read (binary or text).
    #[arg(long, visible_alias = "input_path", value_name = "DIR")]
    pub input: PathBuf,
    /// The folder to write (created if missing).
    #[arg(long, visible_alias = "output_path", value_name = "DIR")]
    pub output: PathBuf,
    /// BIN or TXT.
    #[arg(long, visible_alias = "output_type", value_enum, ignore_case = true)]
    pub output_type: OutputType,
}

/// `--output-type`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum OutputType {
    /// cameras.bin, images.bin, points3D.bin (and rigs.bin, frames.bin for 4.x models).
    Bin,
    /// The same as text.
    Txt,
}

/// Where the workspace and its parts are; every part is found automatically unless given.
#[derive(Debug, Args, Clone)]
pub struct WorkspaceArgs {
    /// The COLMAP workspace (project folder, or a dense folder from image_undistorter).
    #[arg(long, visible_alias = "workspace_path", value_name = "DIR")]
    pub workspace: PathBuf,
    /// The sparse model folder (default: the W/sparse/N with the most registered images, or the dense folder's
    /// sparse/ for the dense layout).
    #[arg(long, visible_alias = "input_path", value_name = "DIR")]
    pub sparse: Option<PathBuf>,
    /// The image folder (default: W/images, or W/dense/images for the dense layout).
    #[arg(long, visible_alias = "image_path", value_name = "DIR")]
    pub images: Option<PathBuf>,
    /// The mesh (default: the newest of meshed-poisson.ply and meshed-delaunay.ply in the model's dense folder:
    /// W/dense/N for W/sparse/N, as automatic_reconstructor lays them, else W/dense).
    #[arg(long, visible_alias = "mesh_path", value_name = "PLY")]
    pub mesh: Option<PathBuf>,
    /// The COLMAP database (default: W/database.db where it exists).
    #[arg(long, visible_alias = "database_path", value_name = "DB")]
    pub database: Option<PathBuf>,
    /// Force the layout instead of guessing it.
    #[arg(long, value_enum)]
    pub layout: Option<LayoutArg>,
}

/// `--layout`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum LayoutArg {
    /// Original images and the mapper's model.
    Sparse,
    /// `image_undistorter`'s undistorted images and PINHOLE model.
    Dense,
}

/// `hlr inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Where the workspace is.
    #[command(flatten)]
    pub ws: WorkspaceArgs,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Also open every image of the model and check it exists and matches its camera's size.
    #[arg(long)]
    pub check_images: bool,
}

impl WorkspaceArgs {
    /// The overrides for `colmap_io::Workspace::discover`.
    pub fn overrides(&self) -> colmap_io::WorkspaceOverrides {
        colmap_io::WorkspaceOverrides {
            layout: self.layout.map(|l| match l {
                LayoutArg::Sparse => colmap_io::Layout::Sparse,
                LayoutArg::Dense => colmap_io::Layout::Dense,
            }),
            sparse: self.sparse.clone(),
            images: self.images.clone(),
            mesh: self.mesh.clone(),
            database: self.database.clone(),
        }
    }
}

/// `hlr run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Where the workspace is.
    #[command(flatten)]
    pub ws: WorkspaceArgs,
    /// The output workspace to create (written as OUT.partial, then renamed; OUT.lock beside it is held while
    /// the run lasts, and a second command on OUT stops at once naming this one).
    #[arg(
        long,
        visible_alias = "output_path",
        value_name = "DIR",
        required_unless_present = "plan"
    )]
    pub out: Option<PathBuf>,
    /// Separate nothing and write nothing: read the workspace as the run would (model, image headers, mesh)
    /// and print what the run would read and its expected peak memory and time (the model fitted in
    /// BENCHMARKS.md, "Planning a run"), so that a cluster job asks for what the run needs.
    #[arg(long)]
    pub plan: bool,
    /// Replace an existing output folder (in one rename: OUT is always the old output or the new one).
    #[arg(long)]
    pub overwrite: bool,
    /// A damaged input image (truncated, or corrupt data) is copied through unchanged to the output, left out
    /// of the separation and listed in the summary and the report, instead of failing the run.
    #[arg(long)]
    pub skip_bad_images: bool,
    /// `mirror`: stage 1 only; `dichromatic`: stage 1 then stage 2 (the paper).
    #[arg(long, value_enum, default_value_t = ModelArg::Dichromatic)]
    pub model: ModelArg,
    /// `robust` (default): stage 2 with an L1 prior on the specular and the diffuse at pixel resolution;
    /// `paper`: stage 2 exactly as the paper (its anchor; drifts into dark blotches on real meshes).
    #[arg(long, value_enum, default_value_t = VariantArg::Robust)]
    pub variant: VariantArg,
    /// Stage 1's optimiser: `fast` minimises the same objective by exact block descent on per-view
    /// moments, in a fraction of the time; `adam` is the paper's (lr 1e-2, its stopping rule); `auto`
    /// (default) is `fast` for the robust variant, whose images do not depend on stage 1, and `adam` for
    /// `--variant paper` and `--model mirror`. The paper variant's stage 2 always runs the paper's Adam.
    #[arg(long, value_enum, default_value_t = OptimizerArg::Auto)]
    pub optimizer: OptimizerArg,
    /// Robust variant with `--optimizer adam`: fit stage 1 (there only the SH light, for the albedo and
    /// lighting.json) on one pixel of each N×N cell (1: every pixel). Changes no output image; makes
    /// stage 1 N² times cheaper. The fast optimiser always fits every pixel.
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub stage1_grid: u32,
    /// Robust variant: `auto` subdivides the mesh until a vertex covers about one pixel of the finest
    /// view, within 2^24 fine vertices (a memory bound); N subdivides N times (0 keeps the input mesh; each
    /// level multiplies the vertices by 4).
    #[arg(long, default_value = "auto", value_parser = parse_diffuse_resolution)]
    pub diffuse_resolution: DiffuseResolutionArg,
    /// Robust variant: weight μ of the L1 prior on the specular (linear units along the unit light colour).
    /// A residual along the light's colour below μ is not specular. The default 0.01 is about twice the
    /// sensor noise of a mid-tone 8-bit pixel: lower turns noise into specular, higher leaves faint sheen.
    #[arg(long, value_name = "MU", default_value_t = 0.01)]
    pub specular_prior: f64,
    /// Robust variant: weight w of the single-image intensity-ratio cue (Shen 2013 under the multi-view
    /// light colour) in the output's specular, `g = (1 − w) g_cross-view + w g_ratio`. 0 keeps the
    /// cross-view cue alone. Before the mean the ratio cue is capped at 3 · g_cross-view + 0.05, so that
    /// it refines how much a highlight holds without calling texture specular; with the cap 0.8 is best.
    #[arg(long, value_name = "W", default_value_t = hlr_solver::specular::ratio::DEFAULT_RATIO_WEIGHT)]
    pub ratio_weight: f64,
    /// Robust variant: test the evidence for every pixel's specular before removing it (per-view exposure
    /// and white-balance gains, a misregistration-tolerant excess along the light's colour, a noise
    /// threshold; `solver/src/specular/evidence.rs`). `off` removes the cues' specular as it is (the
    /// behaviour before the test, which darkens matte real photographs).
    #[arg(long, value_enum, default_value_t = Switch::On)]
    pub evidence: Switch,
    /// Robust variant: the common sheen (`solver/src/specular/sheen.rs`): a lobe about the dominant light,
    /// fitted per region of the surface to the other cues' specular over every view, raises each pixel's
    /// specular to it, so that a broad sheen every view holds part of goes too. Needs the evidence test.
    /// The fit makes the cues of its views once more (all views up to 48 Mpixel in all, else an evenly
    /// spaced subset), reading a large capture's images again.
    #[arg(long, value_enum, default_value_t = Switch::On)]
    pub common_sheen: Switch,
    /// Robust variant, evidence test: multiple z of each view's robust residual spread below which an
    /// excess along the light's colour is not a highlight.
    #[arg(long, value_name = "Z", default_value_t = hlr_solver::specular::evidence::DEFAULT_NOISE_Z)]
    pub evidence_z: f64,
    /// Robust variant, evidence test: weight κ of the residual off the light's colour line against the
    /// evidence (a highlight adds the light's colour; a misfit of the surface's own colour does not).
    #[arg(long, value_name = "K", default_value_t = hlr_solver::specular::evidence::DEFAULT_OFF_LINE)]
    pub evidence_off_line: f64,
    /// Robust variant, evidence test: how far (pixels) the mesh may misregister texture; a pixel is a
    /// highlight only if it is brighter than the diffuse of every pixel that near. `auto`: 0.3 % of the
    /// image's larger side, at least 2 px (2 px at 640 × 480, 18 at 6000 × 4000).
    #[arg(long, value_name = "PX", default_value = "auto", value_parser = parse_misregistration)]
    pub misregistration_px: MisregistrationArg,
    /// Robust variant, evidence test: the confidence of the pixels over the threshold spreads to their
    /// neighbours within about this many misregistration radii (the tails of a lobe beside its core).
    #[arg(long, value_name = "S", default_value_t = hlr_solver::specular::evidence::DEFAULT_SPREAD)]
    pub evidence_spread: f64,
    /// Robust variant, evidence test: block side of the regional evidence, as a share of the image's
    /// larger side (0: off). A broad sheen below the per-pixel threshold still counts where the mean
    /// excess over the 3 × 3 blocks around a pixel is over a third of the threshold.
    #[arg(long, value_name = "SHARE", default_value_t = hlr_solver::specular::evidence::DEFAULT_REGION_SHARE)]
    pub evidence_region: f64,
    /// Robust variant: rounds of the alternation (each pixel's `g`, then each vertex's diffuse) before the
    /// light's colour is estimated again from the residuals; the second pass, started from the first's
    /// diffuse, takes half as many (rounded up). Each round is one pass over every sample of every view:
    /// about 3 s at 12 × 24 Mpixel on 2 cores.
    #[arg(long, value_name = "N", default_value_t = hlr_solver::robust::DEFAULT_ROUNDS,
          value_parser = clap::value_parser!(u32).range(1..=100))]
    pub robust_rounds: u32,
    /// Robust variant: over-relaxation of the rounds after each pass's first: the diffuse moves B times the
    /// plain alternation's step, so that 4 rounds go where 7 plain ones did. 1 is the plain alternation;
    /// it must lie in [1, 2) (at 2 and above, the vertices one plain round settles would swing for ever).
    #[arg(long, value_name = "B", default_value_t = hlr_solver::robust::DEFAULT_RELAXATION)]
    pub robust_relaxation: f64,
    /// Weight of the non-negativity term E_NN.
    #[arg(long, default_value_t = 10.0)]
    pub lambda_nn: f64,
    /// Weight of the orthogonal-subspace-projection term E_OSP.
    #[arg(long, default_value_t = 1.0)]
    pub lambda_osp: f64,
    /// Leave out E_OSP.
    #[arg(long)]
    pub no_osp: bool,
    /// Leave out E_NN.
    #[arg(long)]
    pub no_nn: bool,
    /// Skip stage 1: stage 2 starts from the initial state.
    #[arg(long)]
    pub no_mirror_init: bool,
    /// Most iterations per stage.
    #[arg(long, default_value_t = 2000)]
    pub max_iters: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// How 8/16-bit images are encoded (EXR is always linear).
    #[arg(long, value_enum, default_value_t = InputEncoding::Srgb)]
    pub input_encoding: InputEncoding,
    /// Pixels with a channel at or above this fraction of full scale are left out of the data terms.
    #[arg(long, default_value_t = 0.98)]
    pub saturation: f64,
    /// `multiview` (the default, needs a mesh) or a single-image method applied to each view alone.
    #[arg(long, value_enum, default_value_t = MethodArg::Multiview)]
    pub method: MethodArg,
    /// Pixels the mesh does not cover: left as they are, or cleaned by a single-image method.
    #[arg(long, value_enum, default_value_t = OffMeshArg::Passthrough)]
    pub off_mesh: OffMeshArg,
    /// The illuminant for single-image methods: `estimate` (inverse-intensity chromaticity, one for the
    /// capture), `multiview` (the multi-view solver's estimate; needs a mesh), or R,G,B.
    #[arg(
        long,
        default_value = "estimate",
        value_name = "estimate|multiview|R,G,B"
    )]
    pub light_chroma: String,
    /// Print the run's report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `--method`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// The multi-view separation (a mesh is needed).
    Multiview,
    /// Yang, Wang, Ahuja 2010 (bilateral filtering of the maximum chromaticity).
    Yang2010,
    /// Shen and Zheng 2013 (intensity ratio).
    Shen2013,
    /// Souza et al. 2018 (intensity ratio with pixel clustering).
    Souza2018,
}

/// `--off-mesh`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OffMeshArg {
    /// The input, unchanged.
    Passthrough,
    /// Yang 2010.
    Yang2010,
    /// Shen 2013.
    Shen2013,
    /// Souza 2018.
    Souza2018,
}

impl MethodArg {
    /// The single-image method, `None` for the multi-view one.
    pub fn baseline(self) -> Option<hlr_solver::baseline::Baseline> {
        hlr_solver::baseline::Baseline::from_name(self.name())
    }
    /// The flag's value.
    pub fn name(self) -> &'static str {
        match self {
            MethodArg::Multiview => "multiview",
            MethodArg::Yang2010 => "yang2010",
            MethodArg::Shen2013 => "shen2013",
            MethodArg::Souza2018 => "souza2018",
        }
    }
}

impl OffMeshArg {
    /// The single-image method, `None` for passthrough.
    pub fn baseline(self) -> Option<hlr_solver::baseline::Baseline> {
        match self {
            OffMeshArg::Passthrough => None,
            OffMeshArg::Yang2010 => Some(hlr_solver::baseline::Baseline::Yang2010),
            OffMeshArg::Shen2013 => Some(hlr_solver::baseline::Baseline::Shen2013),
            OffMeshArg::Souza2018 => Some(hlr_solver::baseline::Baseline::Souza2018),
        }
    }
}

/// `--model`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelArg {
    /// Stage 1 only.
    Mirror,
    /// Stages 1 and 2.
    Dichromatic,
}

/// `--variant`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VariantArg {
    /// The paper's stage 2 as written.
    Paper,
    /// The L1 prior and the pixel-resolution diffuse.
    Robust,
}

/// `--optimizer`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OptimizerArg {
    /// `fast` for the robust variant (stage 1 gives only the light there), `adam` otherwise.
    Auto,
    /// Exact block descent on per-view moments.
    Fast,
    /// The paper's Adam on the pixels.
    Adam,
}

/// `--diffuse-resolution`: `auto` or a level count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiffuseResolutionArg {
    /// About one pixel per vertex.
    Auto,
    /// This many subdivision levels.
    Levels(u32),
}

fn parse_diffuse_resolution(s: &str) -> Result<DiffuseResolutionArg, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(DiffuseResolutionArg::Auto);
    }
    match s.parse::<u32>() {
        Ok(n) if n <= 4 => Ok(DiffuseResolutionArg::Levels(n)),
        Ok(n) => Err(format!("at most 4 subdivision levels, got {n}")),
        Err(_) => Err(format!("expected `auto` or a level count 0..=4, got `{s}`")),
    }
}

/// A feature turned on or off (`--evidence on|off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Switch {
    /// On.
    On,
    /// Off.
    Off,
}

/// `--misregistration-px`: `auto` or a radius in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MisregistrationArg {
    /// A share of the image's larger side.
    Auto,
    /// This many pixels.
    Px(f64),
}

impl MisregistrationArg {
    /// The radius in pixels, `None` for `auto`.
    pub fn px(self) -> Option<f64> {
        match self {
            MisregistrationArg::Auto => None,
            MisregistrationArg::Px(px) => Some(px),
        }
    }
}

fn parse_misregistration(s: &str) -> Result<MisregistrationArg, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(MisregistrationArg::Auto);
    }
    match s.parse::<f64>() {
        Ok(px) if px.is_finite() && (0.0..=1000.0).contains(&px) => Ok(MisregistrationArg::Px(px)),
        _ => Err(format!(
            "expected `auto` or a radius in pixels from 0 to 1000, got `{s}`"
        )),
    }
}

/// `--input-encoding`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputEncoding {
    /// sRGB-encoded integer images (cameras' JPEG/PNG).
    Srgb,
    /// Linear integer images (raw conversions).
    Linear,
}
