//! `hlr`: the highlight-removal stage for COLMAP workspaces.

fn main() {}
