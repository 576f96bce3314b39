//! The reflection models of the paper's section 3.2 and the rendering `R_j` of eq. (11).
//!
//! - Diffuse (eq. 5, 7): `d_v = a_v ⊙ C · s(n_v)`, `s(n) = Σ Â_l L_lm Y_lm(n)`.
//! - Mirror specular, stage 1 (eq. 8, 9): `h_vj = k_v · C · L(ω_vj)`, `ω_vj = 2⟨n_v, o_vj⟩ n_v − o_vj`.
//!   Only the scalar `σ_vj = k_v L(ω_vj)` is kept; the colour is always `C`.
//! - Dichromatic specular, stage 2 (eq. 10, 13): `H_j(x) = g_j(x) · C`, one scalar per pixel of Ω_j.
//! - Rendering (eq. 11): `R_j(attr)(x) = Σ_v w_xv attr_v` over the visible triangle's three vertices.

use rayon::prelude::*;

use crate::samples::{mirror_direction, view_direction, weights_from_bary, ViewSamples};
use crate::sh::{sh_basis, shading_factors, SH_COUNT};

/// Which specular model a stage fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReflectionModel {
    /// Stage 1: per-vertex mirror coefficient `k_v` under the SH lighting (eq. 8).
    Mirror,
    /// Stage 2: per-pixel specular intensity `g_j(x)` of the light's colour (eq. 10).
    Dichromatic,
}

impl ReflectionModel {
    /// The stage's name in reports.
    pub fn name(self) -> &'static str {
        match self {
            ReflectionModel::Mirror => "mirror",
            ReflectionModel::Dichromatic => "dichromatic",
        }
    }
}

/// `[f32; 3] → [f64; 3]`.
pub fn widen(v: [f32; 3]) -> [f64; 3] {
    v.map(f64::from)
}

/// `Σ_i L_i Y_i` for a precomputed basis.
pub fn dot9(light: &[f64; SH_COUNT], y: &[f64; SH_COUNT]) -> f64 {
    light.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// The shading `s(n)` of eq. (7) for a precomputed basis `y = Y(n)`.
pub fn shading_from_basis(light: &[f64; SH_COUNT], y: &[f64; SH_COUNT]) -> f64 {
    let a = shading_factors();
    (0..SH_COUNT).map(|i| a[i] * light[i] * y[i]).sum()
}

/// The per-vertex shading `s(n_v)` (eq. 7) and diffuse radiance `d_v = a_v ⊙ C · s(n_v)` (eq. 5), written into
/// `shading` and `diffuse` (one entry per vertex), in parallel.
pub fn diffuse_from_params(
    normals: &[[f32; 3]],
    light: &[f64; SH_COUNT],
    chroma: &[f64; 3],
    albedo: &[[f64; 3]],
    shading: &mut [f64],
    diffuse: &mut [[f64; 3]],
) {
    shading
        .par_iter_mut()
        .zip(diffuse.par_iter_mut())
        .zip(normals.par_iter().zip(albedo.par_iter()))
        .for_each(|((s, d), (n, a))| {
            *s = shading_from_basis(light, &sh_basis(widen(*n)));
            *d = [0, 1, 2].map(|c| a[c] * chroma[c] * *s);
        });
}

/// The mirror direction `ω_vj` of a vertex seen from a camera centre (eq. 9).
pub fn vertex_mirror_direction(position: [f32; 3], normal: [f32; 3], centre: [f64; 3]) -> [f64; 3] {
    mirror_direction(widen(normal), view_direction(widen(position), centre))
}

/// The mirror specular intensity `σ_vj = k_v L(ω_vj)` of every vertex for one view (eq. 8), 0 for vertices the
/// view does not see; in parallel.
pub fn mirror_intensity_for_view(
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    view: &ViewSamples,
    light: &[f64; SH_COUNT],
    k: &[f64],
    out: &mut [f64],
) {
    out.par_iter_mut().enumerate().for_each(|(v, o)| {
        *o = if view.is_seen(v) {
            let w = vertex_mirror_direction(positions[v], normals[v], view.centre);
            k[v] * dot9(light, &sh_basis(w))
        } else {
            0.0
        };
    });
}

/// `R_j(attr)(x)` of eq. (11) for a per-vertex RGB attribute at sample `s`.
pub fn render3<T: Copy + Into<f64>>(view: &ViewSamples, s: usize, attr: &[[T; 3]]) -> [f64; 3] {
    render3_at(view.vertex_ids(s), view.bary[s], attr)
}

/// `R_j(attr)(x)` of eq. (11) for a per-vertex scalar attribute at sample `s`.
pub fn render1(view: &ViewSamples, s: usize, attr: &[f64]) -> f64 {
    let ids = view.vertex_ids(s);
    let w = view.weights(s);
    (0..3).map(|t| w[t] * attr[ids[t] as usize]).sum()
}

/// `Σ_t w_t attr_{v_t}` for a triangle given by its vertex ids and the weights of its vertices 1 and 2 (the
/// saturated samples' layout).
pub fn render3_at<T: Copy + Into<f64>>(ids: [u32; 3], bary: [f32; 2], attr: &[[T; 3]]) -> [f64; 3] {
    let w = weights_from_bary(bary);
    let mut out = [0.0; 3];
    for t in 0..3 {
        let a = attr[ids[t] as usize];
        for c in 0..3 {
            out[c] += w[t] * a[c].into();
        }
    }
    out
}

/// The dichromatic specular image of stage 2 initialised from stage 1 (the paper's section 4.4): for every
/// sample of the view, `g_j(x) = R_j(k · L(ω_·j))(x)`, given `sigma = k · L(ω_·j)` per vertex.
pub fn specular_scalar_from_mirror(view: &ViewSamples, sigma: &[f64]) -> Vec<f32> {
    (0..view.len())
        .into_par_iter()
        .map(|s| render1(view, s, sigma) as f32)
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use crate::sh::{radiance, shading};

    #[test]
    fn diffuse_is_albedo_times_chroma_times_shading() {
        let normals = [[0.0f32, 0.0, 1.0], [0.6, 0.0, 0.8]];
        let mut light = [0.0; SH_COUNT];
        light[0] = 1.0;
        light[2] = 0.5;
        let chroma = [0.8, 0.5, 0.33];
        let albedo = [[0.2, 0.4, 0.6], [1.0, 1.0, 1.0]];
        let mut s = [0.0; 2];
        let mut d = [[0.0; 3]; 2];
        diffuse_from_params(&normals, &light, &chroma, &albedo, &mut s, &mut d);
        for v in 0..2 {
            let expect = shading(&light, widen(normals[v]));
            assert!((s[v] - expect).abs() < 1e-12);
            for c in 0..3 {
                assert!((d[v][c] - albedo[v][c] * chroma[c] * expect).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn mirror_intensity_reads_the_light_in_the_mirror_direction() {
        // A vertex at the origin facing +z, camera up the x = z diagonal: the mirror direction is (-1, 0, 1)/√2.
        let mut light = [0.0; SH_COUNT];
        light[3] = 1.0; // Y11 ∝ x
        light[0] = 0.2;
        let w = vertex_mirror_direction([0.0; 3], [0.0, 0.0, 1.0], [2.0, 0.0, 2.0]);
        let expect = 0.7 * radiance(&light, w);
        let view = ViewSamples {
            width: 1,
            height: 1,
            centre: [2.0, 0.0, 2.0],
            covered: 1,
            pixel: vec![0],
            corner: vec![[0, 0, 0]],
            bary: vec![[0.0, 0.0]],
            colours: crate::samples::SampleColours::Linear(vec![[0.0; 3]]),
            chunk_vertices: vec![0],
            chunk_start: vec![0, 1],
            seen: vec![1],
            saturated: Default::default(),
        };
        let mut out = [0.0; 2];
        mirror_intensity_for_view(
            &[[0.0; 3], [1.0; 3]],
            &[[0.0, 0.0, 1.0]; 2],
            &view,
            &light,
            &[0.7, 5.0],
            &mut out,
        );
        assert!((out[0] - expect).abs() < 1e-12);
        assert_eq!(out[1], 0.0, "unseen vertex");
        assert!(expect < 0.0, "x < 0 there, so the Y11 lobe reads negative");
    }
}
