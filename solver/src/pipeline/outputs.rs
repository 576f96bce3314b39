//! The robust variant's outputs: the common sheen fitted, then view by view the specular cues fused
//! ([`crate::specular`]), the sheen raised, and the highlight-free, diffuse and confidence images made for
//! the caller's sink (each view's image read while the one before it is separated).

use super::*;

/// The separation from the robust stage 2 and stage 1's `params` (its light makes the albedo).
pub(super) fn separation_from_robust(
    input: &SceneInput<'_>,
    settings: &Settings,
    normals: &[[f32; 3]],
    mut params: Params,
    mut stages: Vec<StageReport>,
    stage: RobustStage,
    on_view: &mut ViewSink<'_>,
) -> Result<Separation<ViewCounts>, SolverError> {
    let RobustStage {
        mut fine,
        sheen,
        mut result,
        chroma,
        report,
    } = stage;
    log_stage(&report);
    stages.push(report);
    // The coarse vertices keep their ids in the subdivided mesh: their albedo is d_v / (C s(n_v)).
    let albedo = (0..normals.len())
        .map(|v| {
            let s = shading_from_basis(&params.light, &sh_basis(widen(normals[v])));
            let d = result.diffuse[v];
            [0, 1, 2].map(|k| {
                let den = s * chroma[k];
                if den > 1e-6 {
                    f64::from(d[k]) / den
                } else {
                    0.0
                }
            })
        })
        .collect();
    let weight = settings.robust.ratio_weight;
    let started = std::time::Instant::now();
    let envelope = settings
        .evidence
        .enabled
        .then(|| capture_envelope(&fine, &result.diffuse, chroma, &settings.evidence));
    let envelope = envelope.as_deref();
    let (sheen, carried) = match sheen {
        Some(geometry) => {
            common_sheen(input, settings, &fine, &result, chroma, geometry, envelope)?
        }
        None => (None, Vec::new()),
    };
    // Each view's samples and g are dropped once its images are made: at full resolution the fine problem
    // is gigabytes, and the outputs grow while it shrinks.
    let mut fine_views: Vec<Option<(ViewSamples, Vec<f32>)>> = std::mem::take(&mut fine.views)
        .into_iter()
        .zip(std::mem::take(&mut result.g))
        .map(Some)
        .collect();
    let n = fine_views.len().min(input.views.len());
    // The views whose cues the sheen's fit kept go first, in the fit's order; then the others in order.
    let mut kept: Vec<Option<ViewCues>> = (0..n).map(|_| None).collect();
    let mut order = Vec::with_capacity(n);
    for c in carried {
        if c.view < n {
            order.push(c.view);
            kept[c.view] = Some(c.cues);
        }
    }
    order.extend((0..n).filter(|&j| kept[j].is_none()));
    let mut counts: Vec<Option<ViewCounts>> = (0..n).map(|_| None).collect();
    let mut view_shares = vec![CueShares::default(); n];
    // The next view's image, read (decoded on one thread, where its slot was let go) while this one's
    // outputs are made on the others. Once the intensity-ratio cue held no image-sized buffers, a second
    // image fits beside the first view's outputs (at 12 × 6000×4000 it had been the run's peak of memory).
    let mut ahead: Option<Result<HeldImage<'_>, SolverError>> = None;
    for (at, &j) in order.iter().enumerate() {
        let Some((view, g)) = fine_views[j].take() else {
            continue;
        };
        let view_in = &input.views[j];
        let t_view = std::time::Instant::now();
        let image = match ahead.take() {
            Some(image) => image?,
            None => held_image(j, view_in)?,
        };
        let read_s = t_view.elapsed().as_secs_f64();
        let next = order.get(at + 1).map(|&k| (k, &input.views[k]));
        let kept = kept[j].take();
        let ((made, ratio_s, shares), next) = rayon::join(
            || {
                let cross = g;
                let ViewCues {
                    fused: mut g,
                    ratio,
                    evidence,
                } = kept.unwrap_or_else(|| {
                    view_specular(
                        &view,
                        image.view(),
                        &result.diffuse,
                        &cross,
                        chroma,
                        weight,
                        EvidenceInput {
                            settings: &settings.evidence,
                            envelope,
                        },
                    )
                });
                let cross_sum = match &evidence {
                    Some(e) => e.gated_sum(&cross),
                    None => positive_sum(&cross),
                };
                let fused_sum = positive_sum(&g);
                let added = match (&sheen, view_rays(view_in)) {
                    (Some((geometry, model)), Some(rays)) => {
                        model.raise(geometry, &view, &rays, ratio.as_deref(), &mut g)
                    }
                    _ => 0.0,
                };
                // With the evidence test off, the cues' `g` is removed as it is (the behaviour before it).
                let g = if settings.evidence.enabled {
                    smoothed_where_weak(&view, g, SMOOTHING_SIGMA, SMOOTHING_STRONG)
                } else {
                    g
                };
                let shares = CueShares {
                    cross: cross_sum,
                    ratio: fused_sum - cross_sum,
                    sheen: added,
                };
                if let Some(e) = &evidence {
                    tracing::debug!(
                        view = view_in.name,
                        gains = ?e.gains,
                        noise = e.noise,
                        "evidence"
                    );
                }
                let ratio_s = t_view.elapsed().as_secs_f64() - read_s;
                let made = view_output(
                    &view,
                    image.view(),
                    &result.diffuse,
                    chroma,
                    &g,
                    evidence.as_ref().map(|e| (e, settings.saturation)),
                );
                (made, ratio_s, shares)
            },
            || next.map(|(k, v)| held_image(k, v)),
        );
        ahead = next;
        view_shares[j] = shares;
        let made_s = t_view.elapsed().as_secs_f64();
        counts[j] = Some(made.counts());
        let done = on_view(j, chroma, made).is_break();
        tracing::debug!(
            view = view_in.name,
            read_s,
            ratio_s,
            images_s = made_s - read_s - ratio_s,
            written_s = t_view.elapsed().as_secs_f64() - made_s,
            "view's outputs"
        );
        // The view is written: its image goes (at full resolution, one view's at a time).
        drop(image);
        view_in.image.release();
        if done {
            // The view read ahead is not wanted.
            drop(ahead.take());
            if let Some(&k) = order.get(at + 1) {
                input.views[k].image.release();
            }
            break;
        }
    }
    // Summed in the views' order, whatever order they were made in.
    let mut shares = CueShares::default();
    for s in view_shares {
        shares.add(s);
    }
    let views: Vec<ViewCounts> = counts.into_iter().flatten().collect();
    tracing::debug!(
        seconds = started.elapsed().as_secs_f64(),
        "robust outputs made"
    );
    let total = shares.cross + shares.ratio + shares.sheen;
    if total > 0.0 {
        tracing::info!(
            cross_view = shares.cross / total,
            ratio = shares.ratio / total,
            common_sheen = shares.sheen / total,
            "each cue's share of the removed specular"
        );
    }
    Ok(Separation {
        light: params.light,
        chroma,
        albedo,
        k: std::mem::take(&mut params.k),
        views,
        stages,
        shares: (total > 0.0).then_some(shares),
    })
}

/// Each cue's part of the removed specular, summed over the samples of every view (linear, along the unit
/// light colour): the cross-view `g` as the evidence test lets it through, what the intensity-ratio cue adds
/// in the fusion, and what the common sheen adds above both.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CueShares {
    /// The gated cross-view cue.
    pub cross: f64,
    /// The intensity-ratio cue (the fusion's change; negative where its cap lowers the cross-view cue).
    pub ratio: f64,
    /// The common sheen.
    pub sheen: f64,
}

impl CueShares {
    fn add(&mut self, o: CueShares) {
        self.cross += o.cross;
        self.ratio += o.ratio;
        self.sheen += o.sheen;
    }
}

pub(super) fn positive_sum(g: &[f32]) -> f64 {
    g.par_iter().map(|&x| f64::from(x.max(0.0))).sum()
}

/// The rays of a view's pixels for the common sheen; `None` for a camera without focal lengths
/// (equirectangular), where the model is not applied.
pub(super) fn view_rays(view: &ViewInput<'_>) -> Option<ViewRays> {
    let focal = view.camera.focal_lengths()?;
    let principal = view.camera.principal_point()?;
    let r = view.cam_from_world.rotation_matrix();
    Some(ViewRays {
        rotation: [0, 1, 2].map(|a| [r[0][a], r[1][a], r[2][a]]),
        focal,
        principal,
        width: view.camera.width as u32,
    })
}

/// The capture's tolerant envelope per vertex ([`crate::specular::envelope`]) over the evidence's
/// misregistration radius, each view's gains found as the evidence test finds them.
fn capture_envelope(
    fine: &Problem,
    diffuse: &[[f32; 3]],
    chroma: [f64; 3],
    evidence: &EvidenceSettings,
) -> Vec<f32> {
    let started = std::time::Instant::now();
    let gains: Vec<[f32; 3]> = fine
        .views
        .par_iter()
        .map(|view| view_gains(view, diffuse))
        .collect();
    let envelope = tolerant_envelope(
        &fine.views,
        &gains,
        chroma,
        |v| evidence.radius_for(v.width, v.height),
        diffuse.len(),
    );
    tracing::debug!(
        seconds = started.elapsed().as_secs_f64(),
        "tolerant envelope"
    );
    envelope
}

/// The common sheen as fitted: what it keeps of the fine mesh, and its model.
pub(super) type FittedSheen = (SheenGeometry, SheenModel);

/// The common sheen's model ([`crate::specular::sheen`]): the dominant light from the cross-view `g`, then
/// each region's strength fitted to the fused cues of the views [`fit_views`] picks. A large capture's images
/// are read for their ratio cue and let go again (the outputs read them once more); a small one's stay held.
/// `None` where no sample holds a specular.
pub(super) fn common_sheen(
    input: &SceneInput<'_>,
    settings: &Settings,
    fine: &Problem,
    result: &RobustResult,
    chroma: [f64; 3],
    geometry: SheenGeometry,
    envelope: Option<&[f32]>,
) -> Result<(Option<FittedSheen>, Vec<CarriedView>), SolverError> {
    let started = std::time::Instant::now();
    let mut sums = [0.0; 4];
    for ((view, view_in), g) in fine.views.iter().zip(&input.views).zip(&result.g) {
        if let Some(rays) = view_rays(view_in) {
            let s = light_sums(&geometry, view, &rays, g, LIGHT_STRIDE);
            sums = std::array::from_fn(|k| sums[k] + s[k]);
        }
    }
    let Some(light) = light_from_sums(sums) else {
        return Ok((None, Vec::new()));
    };
    tracing::debug!(light = ?light.0, concentration = light.1, "common sheen's light");
    let mut fit = SheenFit::new(&geometry, light);
    let pixels: Vec<u64> = fine
        .views
        .iter()
        .map(|v| u64::from(v.width) * u64::from(v.height))
        .collect();
    // A small capture's images stay held for the outputs; a large one's go after the fit reads each.
    let release = input_pixels(input) > settings.release_between_samplings;
    let chosen: Vec<(usize, ViewRays)> = fit_views(&pixels, FIT_PIXELS)
        .into_iter()
        .filter_map(|j| view_rays(&input.views[j]).map(|rays| (j, rays)))
        .collect();
    // Each fit view's image is read while the one before it is separated (as the outputs read ahead).
    let mut ahead: Option<Result<HeldImage<'_>, SolverError>> = None;
    let mut carried = Vec::new();
    let mut carried_samples = 0;
    for (i, (j, rays)) in chosen.iter().enumerate() {
        let (view, view_in, g) = (&fine.views[*j], &input.views[*j], &result.g[*j]);
        let image = match ahead.take() {
            Some(image) => image?,
            None => held_image(*j, view_in)?,
        };
        let next = chosen.get(i + 1).map(|&(k, _)| (k, &input.views[k]));
        let (cues, next) = rayon::join(
            || {
                view_specular(
                    view,
                    image.view(),
                    &result.diffuse,
                    g,
                    chroma,
                    settings.robust.ratio_weight,
                    EvidenceInput {
                        settings: &settings.evidence,
                        envelope,
                    },
                )
            },
            || next.map(|(k, v)| held_image(k, v)),
        );
        ahead = next;
        drop(image);
        fit.add_view(&geometry, view, rays, &cues.fused);
        // The last fit view is the outputs' first, so its cues are kept (and its image held) whatever the
        // capture's size: they take the place of the first view's, made next. The others are kept while they
        // are few samples (a small capture's images stay held anyway).
        let last = i + 1 == chosen.len();
        if last || (!release && carried_samples + view.len() <= CARRY_SAMPLES) {
            carried_samples += view.len();
            carried.push(CarriedView { view: *j, cues });
        } else if release {
            view_in.image.release();
        }
    }
    let model = fit.model();
    tracing::debug!(
        seconds = started.elapsed().as_secs_f64(),
        views = chosen.len(),
        regions = model.strength.iter().filter(|&&k| k > 0.0).count(),
        carried = carried.len(),
        "common sheen fitted"
    );
    Ok((Some((geometry, model)), carried))
}

/// Most samples of the fit views, besides the last, whose cues the fit keeps for the outputs (28 bytes a
/// sample: about 120 MB).
const CARRY_SAMPLES: usize = 4 << 20;

/// A fit view's cues as the fit made them: the outputs' own call of [`view_specular`] would make the same.
pub(super) struct CarriedView {
    /// The view's index.
    view: usize,
    /// The cues, before the common sheen raises the fused specular.
    cues: ViewCues,
}

/// The output images of every view.
pub(super) fn outputs(
    problem: &Problem,
    input: &SceneInput<'_>,
    params: &Params,
    g: &[Vec<f32>],
    on_view: &mut ViewSink<'_>,
) -> Result<Vec<ViewCounts>, SolverError> {
    let (_, diffuse) = diffuse_radiance(problem, params);
    let chroma = project_chroma(params.chroma);
    let mut views = Vec::with_capacity(problem.views.len());
    for (j, ((view, view_in), g)) in problem.views.iter().zip(&input.views).zip(g).enumerate() {
        let image = held_image(j, view_in)?;
        let made = view_output(view, image.view(), &diffuse, chroma, g, None);
        views.push(made.counts());
        // The separation's own chromaticity (the result's `chroma`), as the specular image always took.
        if on_view(j, params.chroma, made).is_break() {
            break;
        }
    }
    Ok(views)
}

/// View `j`'s image, held while its outputs are made (read again where its slot was released).
pub(super) fn held_image<'a>(j: usize, view: &ViewInput<'a>) -> Result<HeldImage<'a>, SolverError> {
    view.image.hold().map_err(|message| SolverError::View {
        view: j,
        name: view.name.to_string(),
        message,
    })
}

/// One view's images, written row by row in parallel (samples are in pixel order, so each row's samples
/// are a contiguous range found by bisection).
///
/// With `evidence` (the view's [`ViewEvidence`] and the run's linear saturation level) the view's own diffuse
/// is the gained one, `G ⊙ D`, and a saturated pixel gets it only as far as its unclipped channels show a
/// highlight ([`saturated_excess`]): a yellow surface clipped in red and green is not a highlight. Without
/// it (the paper's variant) a saturated pixel gets the rendered diffuse, as DESIGN.md says.
pub(super) fn view_output<T: Copy + Into<f64> + Sync>(
    view: &ViewSamples,
    image: ViewImage<'_>,
    diffuse: &[[T; 3]],
    chroma: [f64; 3],
    g: &[f32],
    evidence: Option<(&ViewEvidence, f32)>,
) -> ViewSeparation {
    let width = view.width as usize;
    let pixels = width * view.height as usize;
    let mut specular = vec![0.0f32; pixels];
    // The input everywhere but at the samples, decoded row by row in parallel below (a stored image's
    // decode on one thread was 0.1-0.2 s of each 24-Mpixel view).
    let mut highlight_free = vec![0.0f32; 3 * pixels];
    let mut diffuse_image = vec![0.0f32; 3 * pixels];
    let mut on_mesh = vec![false; pixels];
    let mut confidence = vec![0u8; pixels];
    let gained = |d: [f64; 3]| evidence.map_or(d, |(e, _)| e.gained(d));
    let to_code = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
    if width > 0 {
        specular
            .par_chunks_mut(width)
            .zip(highlight_free.par_chunks_mut(3 * width))
            .zip(diffuse_image.par_chunks_mut(3 * width))
            .zip(on_mesh.par_chunks_mut(width))
            .zip(confidence.par_chunks_mut(width))
            .enumerate()
            .for_each(|(row, ((((spec, free), diff), seen), conf))| {
                let lo = (row * width) as u32;
                let hi = lo + width as u32;
                for (x, px) in free.chunks_exact_mut(3).enumerate() {
                    px.copy_from_slice(&image.rgb(lo as usize + x));
                }
                let range = |pix: &[u32]| {
                    let a = pix.partition_point(|&p| p < lo);
                    a..a + pix[a..].partition_point(|&p| p < hi)
                };
                for s in range(&view.pixel) {
                    let x = (view.pixel[s] - lo) as usize;
                    let d = match evidence {
                        Some((e, _)) => e.diffuse[s].map(f64::from),
                        None => render3_at(view.vertex_ids(s), view.bary[s], diffuse),
                    };
                    let gs = g[s];
                    spec[x] = gs;
                    seen[x] = true;
                    if let Some((e, _)) = evidence {
                        conf[x] = to_code(e.confidence[s]);
                    }
                    let obs = view.rgb(s);
                    for c in 0..3 {
                        let i = f64::from(obs[c]);
                        free[3 * x + c] = (i - f64::from(gs) * chroma[c]).max(0.0) as f32;
                        diff[3 * x + c] = d[c] as f32;
                    }
                }
                let sat = &view.saturated;
                for s in range(&sat.pixel) {
                    let x = (sat.pixel[s] - lo) as usize;
                    let d = gained(render3_at(sat.vertices[s], sat.bary[s], diffuse));
                    seen[x] = true;
                    // How much of the rendered diffuse replaces the input: all of it without the evidence
                    // test, else as far as the unclipped channels show a highlight.
                    let share = evidence.map_or(1.0, |(e, saturation)| {
                        let obs = [0, 1, 2].map(|c| free[3 * x + c]);
                        let excess = saturated_excess(obs, d, chroma, f64::from(saturation));
                        let share = confidence_of(excess, e.noise);
                        conf[x] = to_code(share);
                        share
                    });
                    for c in 0..3 {
                        let rendered = d[c].max(0.0) as f32;
                        let i = free[3 * x + c];
                        free[3 * x + c] = if share >= 1.0 {
                            rendered
                        } else {
                            i + share * (rendered - i)
                        };
                        diff[3 * x + c] = d[c] as f32;
                    }
                }
            });
    }
    if evidence.is_none() {
        confidence = Vec::new();
    }
    ViewSeparation {
        width: view.width,
        height: view.height,
        specular,
        highlight_free,
        diffuse: diffuse_image,
        on_mesh,
        confidence,
        evidence: evidence.map(|(e, _)| e.summary()),
        covered: view.covered,
        usable: view.len(),
        saturated: view.saturated.pixel.len(),
    }
}
