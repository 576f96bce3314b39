//! The robust variant's stage 2 as the pipeline runs it: how many times the mesh is subdivided, the fine
//! problem sampled on it, and the rounds of [`crate::robust`], with the light's chromaticity refined
//! between passes.

use super::*;

/// The subdivision level of the robust variant: as asked, or for `auto` enough levels that a vertex covers
/// about one pixel of the view where the input mesh's vertices cover the most pixels, within
/// [`MAX_FINE_VERTICES`].
pub(super) fn robust_levels(coarse: &Problem, resolution: DiffuseResolution) -> u32 {
    match resolution {
        DiffuseResolution::Levels(n) => n,
        DiffuseResolution::Auto => {
            let finest = coarse
                .views
                .iter()
                .map(|v| {
                    let seen: usize = v.seen.iter().map(|w| w.count_ones() as usize).sum();
                    if seen > 0 {
                        v.covered as f64 / seen as f64
                    } else {
                        0.0
                    }
                })
                .fold(0.0, f64::max);
            levels_within(
                levels_for_pixels_per_vertex(finest, MAX_LEVELS),
                coarse.vertex_count() as u64,
                MAX_FINE_VERTICES,
            )
        }
    }
}

/// What the robust stage 2 found, before the light of stage 1 turns its diffuse into albedo.
pub(super) struct RobustStage {
    pub(super) fine: Problem,
    /// What the common sheen keeps of the fine mesh, where it runs.
    pub(super) sheen: Option<SheenGeometry>,
    pub(super) result: RobustResult,
    pub(super) chroma: [f64; 3],
    pub(super) report: StageReport,
}

/// The robust variant's stage 2 (see [`crate::robust`]) on the input mesh (whose unit normals are
/// `normals`) subdivided `levels` times: [`fine_problem`], then [`robust_rounds`]. The light's
/// chromaticity comes from the views' cross-view differences, else `fallback` (stage 1's); `None` when
/// there is neither.
pub(super) fn robust_stage(
    input: &SceneInput<'_>,
    settings: &Settings,
    levels: u32,
    normals: &[[f32; 3]],
    fallback: Option<[f64; 3]>,
    coarse: Option<(Vec<ViewSamples>, Vec<SampleFaces>)>,
    on_iteration: &mut dyn FnMut(ReflectionModel, usize, &EnergyTerms),
) -> Result<Option<RobustStage>, SolverError> {
    let (fine, chroma, sheen) = fine_problem(input, settings, levels, normals, coarse)?;
    Ok(chroma
        .or(fallback)
        .map(|chroma| robust_rounds(fine, sheen, chroma, settings, levels, on_iteration)))
}

/// What [`fine_problem`] makes: the fine problem, the light's chromaticity from the views (where they give one)
/// and what the common sheen keeps of the fine geometry (where it runs).
pub(super) type FineParts = (Problem, Option<[f64; 3]>, Option<SheenGeometry>);

/// The robust stage's problem: the input mesh (whose unit normals are `normals`) subdivided `levels`
/// times, its samples, and the light's chromaticity from the views' cross-view differences (`None` where
/// they give none). The geometry is released: the rounds and the outputs read only the samples, and the
/// common sheen's model what it keeps of the geometry ([`SheenGeometry`], where [`Settings::sheen`] asks
/// for it).
///
/// With `coarse` (the input mesh's samples and their triangles) the fine problem is made from those
/// samples ([`fine_samples_from_coarse`]), the same samples without rasterizing and reading every view again.
pub(super) fn fine_problem(
    input: &SceneInput<'_>,
    settings: &Settings,
    levels: u32,
    normals: &[[f32; 3]],
    coarse: Option<(Vec<ViewSamples>, Vec<SampleFaces>)>,
) -> Result<FineParts, SolverError> {
    let mut fine_mesh = subdivided(input.vertices, input.faces, Some(normals), None, levels)
        .map_err(SolverError::Mesh)?;
    let t_fine = std::time::Instant::now();
    // The problem takes the fine positions and normals over (at 24 Mpixel each is hundreds of MB); the
    // faces go once every view is sampled.
    let fine_normals = fine_mesh.normals.take().unwrap_or_default();
    let fine_vertices = std::mem::take(&mut fine_mesh.vertices);
    let mut fine = match coarse {
        Some((coarse, faces)) if faces.len() == coarse.len() => {
            let vertex_count = fine_vertices.len();
            let mut views = Vec::with_capacity(coarse.len());
            for (j, (view, tri)) in coarse.into_iter().zip(faces).enumerate() {
                let fine_view =
                    fine_samples_from_coarse(view, tri, levels, &fine_mesh.faces, vertex_count)
                        .map_err(|message| SolverError::View {
                            view: j,
                            name: input.views.get(j).map_or("", |v| v.name).to_string(),
                            message,
                        })?;
                views.push(fine_view);
            }
            // As after a sampling that read them: the outputs read the images again.
            for view in &input.views {
                view.image.release();
            }
            Problem::new(
                fine_vertices,
                fine_normals,
                views,
                settings.sphere_directions,
            )
        }
        _ => {
            problem_from_mesh(
                input,
                fine_vertices,
                &fine_mesh.faces,
                fine_normals,
                Some((input.vertices, input.faces, levels)),
                settings,
                true,
                false,
            )?
            .0
        }
    };
    drop(fine_mesh);
    tracing::debug!(
        seconds = t_fine.elapsed().as_secs_f64(),
        "fine problem sampled"
    );
    let chroma = chroma_from_cross_view(&fine, CHROMA_FRACTION);
    let sheen = (settings.sheen && settings.evidence.enabled)
        .then(|| SheenGeometry::from_mesh(&fine.positions, &fine.normals, REGION_SHARE));
    fine.release_geometry();
    Ok((fine, chroma, sheen))
}

/// The robust stage's rounds on `fine` (from [`fine_problem`], `levels` subdivisions of the input mesh)
/// under the light's chromaticity `chroma`: [`CHROMA_PASSES`] passes, each after the first from the
/// chromaticity of the previous one's residuals.
pub(super) fn robust_rounds(
    fine: Problem,
    sheen: Option<SheenGeometry>,
    chroma: [f64; 3],
    settings: &Settings,
    levels: u32,
    on_iteration: &mut dyn FnMut(ReflectionModel, usize, &EnergyTerms),
) -> RobustStage {
    tracing::info!(
        levels,
        vertices = fine.vertex_count(),
        chroma = ?chroma,
        "stage 2: robust dichromatic model on the subdivided mesh"
    );
    let rs = settings.robust;
    let mut chroma = chroma;
    let started = std::time::Instant::now();
    let mut seconds = Vec::new();
    // Every pass's rounds in order (the report's history and seconds run over all of them).
    let mut on_round = |i: usize, t: &EnergyTerms| {
        seconds.push(started.elapsed().as_secs_f64());
        on_iteration(ReflectionModel::Dichromatic, i, t)
    };
    let mut result = robust_separation(&fine, chroma, &rs, None, &mut on_round);
    let mut history = std::mem::take(&mut result.history);
    let mut rounds = rs.iterations;
    for _ in 1..CHROMA_PASSES {
        // Each view's gains under this pass's diffuse, as the evidence test will find them: the residuals of
        // a view photographed brighter hold its surface's colour besides the highlight's.
        let gains: Vec<[f32; 3]> = fine
            .views
            .par_iter()
            .map(|view| view_gains(view, &result.diffuse))
            .collect();
        let Some(c) =
            chroma_from_residuals(&fine, &result.diffuse, &result.g, &gains, CHROMA_FRACTION)
        else {
            break;
        };
        chroma = c;
        // The light's colour moved by a degree or so: the previous diffuse is already near the new
        // minimum, so fewer rounds from it reach it (the objective settles within 4 rounds from the mean).
        let warm = RobustSettings {
            iterations: rs.iterations.div_ceil(2),
            ..rs
        };
        // The previous pass's g goes before the next pass starts (a scalar per sample of every view).
        let start = RobustStart {
            diffuse: std::mem::take(&mut result.diffuse),
            global: result.global,
        };
        drop(result);
        result = robust_separation(&fine, chroma, &warm, Some(start), &mut on_round);
        history.append(&mut result.history);
        rounds += warm.iterations;
    }
    let report = StageReport {
        model: ReflectionModel::Dichromatic,
        optimizer: "robust alternation",
        history,
        seconds,
        iterations: rounds,
        converged: true,
    };
    RobustStage {
        fine,
        sheen,
        result,
        chroma,
        report,
    }
}
