//! Stage 1 (the mirror model, eq. 23) by the fast optimiser: on the moments of the coarse problem.

use super::*;

/// Stage 1 by the fast optimiser: the moments of `problem`, then block descent from `params`.
pub(super) fn stage_one_fast(
    problem: &Problem,
    faces: &[[u32; 3]],
    params: &mut Params,
    weights: Weights,
    settings: FastSettings,
    on_iteration: &mut dyn FnMut(ReflectionModel, usize, &EnergyTerms),
) -> Result<StageReport, SolverError> {
    let started = std::time::Instant::now();
    let moments = Moments::from_problem(problem, faces);
    let gathered_s = started.elapsed().as_secs_f64();
    tracing::info!(
        seconds = gathered_s,
        edges = moments.views.iter().map(|v| v.col.len()).sum::<usize>(),
        "stage 1: moments gathered"
    );
    stage_one_on_moments(
        problem,
        &moments,
        gathered_s,
        params,
        weights,
        settings,
        on_iteration,
    )
}

/// Stage 1 by the fast optimiser on `moments`, gathered from `problem` in `gathered_s` seconds (the stage's
/// clock starts before them, as Adam's starts at its first pass). `problem` may have handed its samples over
/// ([`Problem::take_views`]): only its geometry and sample count are read.
pub(super) fn stage_one_on_moments(
    problem: &Problem,
    moments: &Moments,
    gathered_s: f64,
    params: &mut Params,
    weights: Weights,
    settings: FastSettings,
    on_iteration: &mut dyn FnMut(ReflectionModel, usize, &EnergyTerms),
) -> Result<StageReport, SolverError> {
    let mut report = minimise_mirror(problem, moments, params, weights, settings, on_iteration)?;
    report
        .seconds
        .iter_mut()
        .for_each(|s| *s += gathered_s.max(0.0));
    Ok(report)
}
