//! `hlr convert`: rewrite a sparse model in binary or text, as `colmap model_converter` does.
//!
//! It exists so that users (and the integration tests) can check that hlr reads and writes models exactly as
//! COLMAP does: a binary model converted to binary comes out byte-identical.

use anyhow::{Context, Result};
use colmap_io::{read_reconstruction, write_binary, write_text};

use crate::cli::{ConvertArgs, OutputType};

/// Runs `hlr convert`.
pub fn run(args: &ConvertArgs) -> Result<()> {
    let (rec, _) = read_reconstruction(&args.input)?;
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("creating the output folder {}", args.output.display()))?;
    match args.output_type {
        OutputType::Bin => write_binary(&args.output, &rec)?,
        OutputType::Txt => write_text(&args.output, &rec)?,
    }
    tracing::info!(
        "wrote {} cameras, {} images, {} points to {}",
        rec.cameras.len(),
        rec.images.len(),
        rec.points3d.len(),
        args.output.display()
    );
    Ok(())
}
