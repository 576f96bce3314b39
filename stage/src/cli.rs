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
}

/// Where the workspace and its parts are; every part is found automatically unless given.
#[derive(Debug, Args, Clone)]
pub struct WorkspaceArgs {
    /// The COLMAP workspace (project folder, or a dense folder from image_undistorter).
    #[arg(long, visible_alias = "workspace_path", value_name = "DIR")]
    pub workspace: PathBuf,
    /// The sparse model folder (default: the largest of W/sparse/N, or W/dense/sparse for the dense layout).
    #[arg(long, visible_alias = "input_path", value_name = "DIR")]
    pub sparse: Option<PathBuf>,
    /// The image folder (default: W/images, or W/dense/images for the dense layout).
    #[arg(long, visible_alias = "image_path", value_name = "DIR")]
    pub images: Option<PathBuf>,
    /// The mesh (default: the newest of W/dense/meshed-poisson.ply and W/dense/meshed-delaunay.ply).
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
