//! `hlr`: the highlight-removal stage for COLMAP workspaces.

mod synth;

fn main() {}
