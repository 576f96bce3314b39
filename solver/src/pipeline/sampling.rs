//! From the input to the problem: each view rasterized and its usable pixels kept, the unit normals and
//! the initial albedo.

use super::*;

/// Checks the input, rasterizes every view and keeps its usable pixels.
#[cfg(test)]
pub(super) fn problem_from_input(
    input: &SceneInput<'_>,
    settings: &Settings,
) -> Result<Problem, SolverError> {
    Ok(problem_and_faces_from_input(input, settings, false)?.0)
}

/// Checks the input, rasterizes every view and keeps its usable pixels; with `keep_faces` also every
/// sample's triangle (for [`fine_samples_from_coarse`]).
pub(super) fn problem_and_faces_from_input(
    input: &SceneInput<'_>,
    settings: &Settings,
    keep_faces: bool,
) -> Result<(Problem, Option<Vec<SampleFaces>>), SolverError> {
    if input.views.is_empty() {
        return Err(SolverError::NoViews);
    }
    let vertex_count = input.vertices.len();
    if vertex_count == 0 || input.faces.is_empty() {
        return Err(SolverError::EmptyMesh {
            vertices: vertex_count,
            faces: input.faces.len(),
        });
    }
    if vertex_count > u32::MAX as usize {
        return Err(SolverError::Mesh(format!(
            "{vertex_count} vertices exceed the solver's u32 vertex ids"
        )));
    }
    for (what, len) in [
        ("normals", input.normals.map(|n| n.len())),
        ("colors", input.colors.map(|c| c.len())),
    ] {
        if let Some(len) = len {
            if len != vertex_count {
                return Err(SolverError::AttributeLength {
                    what,
                    vertices: vertex_count,
                    len,
                });
            }
        }
    }
    if let Some(f) = input
        .faces
        .iter()
        .position(|f| f.iter().any(|&i| i as usize >= vertex_count))
    {
        return Err(SolverError::Mesh(format!(
            "face {f} names a vertex beyond the mesh's {vertex_count} vertices"
        )));
    }
    let normals = unit_normals(input.vertices, input.faces, input.normals);
    problem_from_mesh(
        input,
        input.vertices.to_vec(),
        input.faces,
        normals,
        None,
        settings,
        false,
        keep_faces,
    )
}

/// A mesh's vertices and faces and how many times it was subdivided into the one a problem is built on.
pub(super) type CoarseMesh<'a> = (&'a [[f32; 3]], &'a [[u32; 3]], u32);

/// Rasterizes every view of `input` against the mesh `vertices`, `faces` (checked by the caller) and keeps
/// its usable pixels. With `coarse = Some((vertices, faces, levels))` the mesh is that one subdivided
/// `levels` times: the coarse mesh is rasterized and each raster moved to the fine triangles
/// ([`raster_of_subdivided`]), the same raster for a fraction of the work. With `release` each view's
/// image is let go once it is sampled; with `keep_faces` every sample's triangle comes back too (for
/// [`fine_samples_from_coarse`]).
#[allow(clippy::too_many_arguments)]
pub(super) fn problem_from_mesh(
    input: &SceneInput<'_>,
    vertices: Vec<[f32; 3]>,
    faces: &[[u32; 3]],
    normals: Vec<[f32; 3]>,
    coarse: Option<CoarseMesh<'_>>,
    settings: &Settings,
    release: bool,
    keep_faces: bool,
) -> Result<(Problem, Option<Vec<SampleFaces>>), SolverError> {
    let vertex_count = vertices.len();
    let mut sample_faces = keep_faces.then(|| Vec::with_capacity(input.views.len()));
    let (raster_vertices, raster_faces, levels) = coarse.unwrap_or((&vertices, faces, 0));
    let mut views = Vec::with_capacity(input.views.len());
    // The next view's image, read (decoded on one thread, where its slot holds none: `hlr run`'s slots read
    // their file when first asked, and a large capture's were let go before its fine sampling) while this one
    // is rasterized and sampled on the others: decoding is serial, and the sampling has serial parts, so each
    // fills the other's idle core.
    let mut next: Option<Result<HeldImage<'_>, SolverError>> = None;
    for (j, view) in input.views.iter().enumerate() {
        let pose = view.cam_from_world;
        let prefetched = next.take();
        let raster = || {
            raster_from_mesh(
                view.camera,
                &pose.rotation_matrix(),
                &pose.translation,
                raster_vertices,
                raster_faces,
                &settings.raster,
            )
            .map(|r| raster_of_subdivided(r, levels))
            .map_err(|cause| SolverError::Raster {
                view: j,
                name: view.name.to_string(),
                cause,
            })
        };
        let sampled = || {
            // The first view's image is read while it is rasterized; the others' were read before.
            let (raster, image) = match prefetched {
                Some(image) => (raster(), image),
                None => rayon::join(raster, || held_image(j, view)),
            };
            let (raster, image) = (raster?, image?);
            let sampled = view_samples_and_faces_from_raster(
                &raster,
                faces,
                vertex_count,
                image.view(),
                view.saturated,
                settings.saturation,
                pose.inverse().translation,
                keep_faces,
            )
            .map_err(|message| SolverError::View {
                view: j,
                name: view.name.to_string(),
                message,
            })?;
            drop(image);
            Ok::<_, SolverError>(sampled)
        };
        let following = input.views.get(j + 1);
        let (sampled, upcoming) = rayon::join(sampled, || following.map(|v| held_image(j + 1, v)));
        next = upcoming;
        let (samples, tri) = sampled?;
        if let (Some(all), Some(tri)) = (&mut sample_faces, tri) {
            all.push(tri);
        }
        if release {
            // The last sampling of the view: its samples hold the covered pixels' colours until the
            // outputs read the image again.
            view.image.release();
        }
        tracing::debug!(
            view = view.name,
            covered = samples.covered,
            usable = samples.len(),
            "view sampled"
        );
        views.push(samples);
    }
    let covered: usize = views.iter().map(|v| v.covered).sum();
    if covered == 0 {
        return Err(SolverError::NotSeen);
    }
    if views.iter().all(|v| v.is_empty()) {
        return Err(SolverError::AllSaturated {
            covered,
            threshold: settings.saturation,
        });
    }
    Ok((
        Problem::new(vertices, normals, views, settings.sphere_directions),
        sample_faces,
    ))
}

/// Unit vertex normals: the given ones renormalised, else (and where a given one is unusable) the
/// area-weighted mean of the adjacent faces' normals; `+z` for a vertex with neither.
pub(super) fn unit_normals(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    given: Option<&[[f32; 3]]>,
) -> Vec<[f32; 3]> {
    let normalise = |n: [f64; 3]| {
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        (len > 0.0 && len.is_finite()).then(|| n.map(|c| (c / len) as f32))
    };
    let mut out: Vec<Option<[f32; 3]>> = match given {
        Some(n) => n.iter().map(|&v| normalise(v.map(f64::from))).collect(),
        None => vec![None; vertices.len()],
    };
    if out.iter().any(Option::is_none) {
        let mut sum = vec![[0.0f64; 3]; vertices.len()];
        for f in faces {
            let p = f.map(|i| vertices[i as usize].map(f64::from));
            let e1 = [0, 1, 2].map(|k| p[1][k] - p[0][k]);
            let e2 = [0, 1, 2].map(|k| p[2][k] - p[0][k]);
            // The cross product's length is twice the area: area weighting for free.
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            for &i in f {
                for k in 0..3 {
                    sum[i as usize][k] += n[k];
                }
            }
        }
        for (o, s) in out.iter_mut().zip(&sum) {
            if o.is_none() {
                *o = normalise(*s);
            }
        }
    }
    out.into_iter()
        .map(|n| n.unwrap_or([0.0, 0.0, 1.0]))
        .collect()
}

/// The initial albedo (see the module documentation): mesh colour / C, or the barycentric-weighted mean of
/// the vertex's observations / C.
pub(super) fn initial_albedo(
    problem: &Problem,
    colors: Option<&[[f32; 3]]>,
    chroma: [f64; 3],
) -> Vec<[f64; 3]> {
    let over_c = |c: [f64; 3]| [0, 1, 2].map(|k| c[k] / chroma[k]);
    if let Some(colors) = colors {
        return colors
            .iter()
            .map(|c| over_c(c.map(|x| if x.is_finite() { f64::from(x) } else { 0.0 })))
            .collect();
    }
    let vertex_count = problem.vertex_count();
    let mut total = vec![[0.0f64; 4]; vertex_count];
    let mut acc = vec![[0.0f64; 4]; vertex_count];
    let mut scratch = Vec::new();
    let mut global = [0.0f64; 4];
    for view in &problem.views {
        acc.par_iter_mut().for_each(|x| *x = [0.0; 4]);
        scatter_to_vertices(
            view,
            &mut scratch,
            None,
            &mut acc,
            |c, local, _| {
                let mut sum = [0.0f64; 4];
                add_chunk_weighted(view, c, local, |s| {
                    let rgb = view.rgb(s).map(f64::from);
                    for k in 0..3 {
                        sum[k] += rgb[k];
                    }
                    sum[3] += 1.0;
                    (rgb, 1.0)
                });
                sum
            },
            |sum| crate::reduce::add_into(&mut global, &sum),
        );
        total.par_iter_mut().zip(acc.par_iter()).for_each(|(t, a)| {
            for k in 0..4 {
                t[k] += a[k];
            }
        });
    }
    let mean_all = [0, 1, 2].map(|k| global[k] / global[3].max(1.0));
    total
        .into_iter()
        .map(|t| {
            if t[3] > 1e-12 {
                over_c([0, 1, 2].map(|k| t[k] / t[3]))
            } else {
                over_c(mean_all)
            }
        })
        .collect()
}
