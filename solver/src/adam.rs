//! The paper's optimiser (section 4.4): full-batch Adam (Kingma & Ba 2015, the paper's ref. \[47\]) over every
//! parameter block, with the chromaticity projected back onto `‖C‖ = 1, C ≥ 0` after each step, and the
//! stopping rule DESIGN.md fixes for "stop when the change of the objective falls below 1e-3".

use rayon::prelude::*;

use crate::energy::{energy_and_gradient, EnergyTerms, Params, Problem, Scratch, Weights};
use crate::error::SolverError;
use crate::model::ReflectionModel;

/// Adam's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AdamSettings {
    /// Step size (paper: 1e-2).
    pub learning_rate: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator guard.
    pub epsilon: f64,
}

impl Default for AdamSettings {
    fn default() -> Self {
        AdamSettings {
            learning_rate: 1e-2,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// When to stop: once the mean per-iteration relative decrease of the objective over the last `window`
/// iterations is below `tolerance`, checked from iteration `from` on; never past `max_iterations` steps.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StopRule {
    /// Iterations averaged.
    pub window: usize,
    /// First iteration at which the rule is checked.
    pub from: usize,
    /// Threshold on the mean relative decrease (paper: 1e-3). 0 or less never stops early.
    pub tolerance: f64,
    /// Most Adam steps taken.
    pub max_iterations: usize,
}

impl Default for StopRule {
    fn default() -> Self {
        StopRule {
            window: 10,
            from: 20,
            tolerance: 1e-3,
            max_iterations: 2000,
        }
    }
}

impl StopRule {
    /// Whether to stop, given the objective at iterations `0..=t` (`t = objective.len() − 1`). The relative
    /// decrease at `t` is `(E_{t−1} − E_t) / |E_{t−1}|` (0 when `E_{t−1} = 0`); an increase counts negative,
    /// so a run that stalls or climbs stops too.
    pub fn should_stop(&self, objective: &[f64]) -> bool {
        let Some(t) = objective.len().checked_sub(1) else {
            return false;
        };
        if self.tolerance <= 0.0 || t < self.from.max(self.window) || self.window == 0 {
            return false;
        }
        let mean = (t + 1 - self.window..=t)
            .map(|i| {
                let (prev, cur) = (objective[i - 1], objective[i]);
                if prev == 0.0 {
                    0.0
                } else {
                    (prev - cur) / prev.abs()
                }
            })
            .sum::<f64>()
            / self.window as f64;
        mean < self.tolerance
    }
}

/// Adam's state: the step count and the two moment estimates, shaped like the parameters.
#[derive(Debug, Clone)]
pub struct Adam {
    settings: AdamSettings,
    steps: i32,
    m: Params,
    v: Params,
}

/// One Adam update of a scalar; returns the new value. `t` counts from 1.
fn adam_update(
    x: f64,
    g: f64,
    m: &mut f64,
    v: &mut f64,
    s: &AdamSettings,
    c1: f64,
    c2: f64,
) -> f64 {
    *m = s.beta1 * *m + (1.0 - s.beta1) * g;
    *v = s.beta2 * *v + (1.0 - s.beta2) * g * g;
    let m_hat = *m / c1;
    let v_hat = *v / c2;
    x - s.learning_rate * m_hat / (v_hat.sqrt() + s.epsilon)
}

impl Adam {
    /// A fresh state (zero moments) for parameters shaped like `params`.
    pub fn new(params: &Params, settings: AdamSettings) -> Adam {
        Adam {
            settings,
            steps: 0,
            m: params.zeros_like(),
            v: params.zeros_like(),
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> usize {
        self.steps as usize
    }

    /// One step along `grad`, then the projection of `C` onto `‖C‖ = 1, C ≥ 0`.
    pub fn step(&mut self, params: &mut Params, grad: &Params) {
        self.steps = self.steps.saturating_add(1);
        let s = self.settings;
        let c1 = 1.0 - s.beta1.powi(self.steps);
        let c2 = 1.0 - s.beta2.powi(self.steps);
        let (m, v) = (&mut self.m, &mut self.v);
        for i in 0..params.light.len() {
            params.light[i] = adam_update(
                params.light[i],
                grad.light[i],
                &mut m.light[i],
                &mut v.light[i],
                &s,
                c1,
                c2,
            );
        }
        for i in 0..3 {
            params.chroma[i] = adam_update(
                params.chroma[i],
                grad.chroma[i],
                &mut m.chroma[i],
                &mut v.chroma[i],
                &s,
                c1,
                c2,
            );
        }
        params
            .albedo
            .par_iter_mut()
            .zip(grad.albedo.par_iter())
            .zip(m.albedo.par_iter_mut().zip(v.albedo.par_iter_mut()))
            .for_each(|((x, g), (m, v))| {
                for c in 0..3 {
                    x[c] = adam_update(x[c], g[c], &mut m[c], &mut v[c], &s, c1, c2);
                }
            });
        params
            .k
            .par_iter_mut()
            .zip(grad.k.par_iter())
            .zip(m.k.par_iter_mut().zip(v.k.par_iter_mut()))
            .for_each(|((x, g), (m, v))| *x = adam_update(*x, *g, m, v, &s, c1, c2));
        for (j, g_view) in params.g.iter_mut().enumerate() {
            g_view
                .par_iter_mut()
                .zip(grad.g[j].par_iter())
                .zip(m.g[j].par_iter_mut().zip(v.g[j].par_iter_mut()))
                .for_each(|((x, g), (m, v))| {
                    let (mut m64, mut v64) = (f64::from(*m), f64::from(*v));
                    *x = adam_update(f64::from(*x), f64::from(*g), &mut m64, &mut v64, &s, c1, c2)
                        as f32;
                    *m = m64 as f32;
                    *v = v64 as f32;
                });
        }
        params.chroma = project_chroma(params.chroma);
    }
}

/// The nearest point of `{‖C‖ = 1, C ≥ 0}` in direction: negative channels clamped to 0, then normalised; a
/// chromaticity with nothing left (all channels ≤ 0, or not finite) goes back to white.
pub fn project_chroma(c: [f64; 3]) -> [f64; 3] {
    let c = c.map(|x| if x.is_finite() { x.max(0.0) } else { 0.0 });
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    if n > 0.0 {
        c.map(|x| x / n)
    } else {
        [1.0 / 3.0_f64.sqrt(); 3]
    }
}

/// How a stage's optimisation went.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StageReport {
    /// Which model the stage fitted.
    pub model: ReflectionModel,
    /// How: `adam` (the paper's), `block descent` (the fast optimiser) or `robust alternation` (the robust
    /// variant's closed forms).
    pub optimizer: &'static str,
    /// The objective and its terms at iterations `0..=iterations` (before each step, and at the end).
    pub history: Vec<EnergyTerms>,
    /// Wall seconds from the stage's start to each entry of `history` (how fast the objective fell: what
    /// the fast optimiser is measured by against Adam).
    pub seconds: Vec<f64>,
    /// Adam steps taken.
    pub iterations: usize,
    /// Whether the stopping rule ended the stage (rather than the iteration cap).
    pub converged: bool,
}

/// Minimises the objective of `model` from `params` (changed in place) with a fresh Adam state; `on_iteration`
/// sees every evaluated point. Fails if the objective stops being finite.
#[allow(clippy::too_many_arguments)]
pub fn minimise(
    problem: &Problem,
    model: ReflectionModel,
    params: &mut Params,
    weights: Weights,
    adam: AdamSettings,
    stop: StopRule,
    on_iteration: &mut dyn FnMut(ReflectionModel, usize, &EnergyTerms),
) -> Result<StageReport, SolverError> {
    let mut state = Adam::new(params, adam);
    let mut scratch = Scratch::new(problem);
    let mut grad = params.zeros_like();
    let mut history: Vec<EnergyTerms> = Vec::new();
    let mut seconds: Vec<f64> = Vec::new();
    let started = std::time::Instant::now();
    let mut objective: Vec<f64> = Vec::new();
    loop {
        let terms = energy_and_gradient(problem, model, params, weights, &mut scratch, &mut grad);
        if !terms.total.is_finite() {
            return Err(SolverError::Diverged {
                stage: model.name(),
                iteration: state.steps(),
            });
        }
        on_iteration(model, state.steps(), &terms);
        history.push(terms);
        seconds.push(started.elapsed().as_secs_f64());
        objective.push(terms.total);
        let converged = stop.should_stop(&objective);
        if converged || state.steps() >= stop.max_iterations {
            return Ok(StageReport {
                model,
                optimizer: "adam",
                history,
                seconds,
                iterations: state.steps(),
                converged,
            });
        }
        state.step(params, &grad);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;

    #[test]
    fn stop_rule_waits_for_the_window_and_the_start() {
        let rule = StopRule::default();
        // Flat from the start: stops exactly at iteration 20, not before.
        let flat = vec![1.0; 40];
        assert!(!(0..20).any(|t| rule.should_stop(&flat[..=t])));
        assert!(rule.should_stop(&flat[..=20]));
        // Halving every step never stops.
        let fast: Vec<f64> = (0..50).map(|i| 0.5f64.powi(i)).collect();
        assert!(!(0..50).any(|t| rule.should_stop(&fast[..=t])));
        // A mean decrease just above / below the threshold.
        let geo = |r: f64| (0..30).map(|i| (1.0 - r).powi(i)).collect::<Vec<f64>>();
        assert!(!rule.should_stop(&geo(1.1e-3)));
        assert!(rule.should_stop(&geo(0.9e-3)));
        // An increase stops it.
        let up: Vec<f64> = (0..25).map(|i| 1.0 + i as f64).collect();
        assert!(rule.should_stop(&up));
        let never = StopRule {
            tolerance: 0.0,
            ..rule
        };
        assert!(!never.should_stop(&flat));
    }

    #[test]
    fn projection_keeps_unit_non_negative_chroma() {
        let c = project_chroma([3.0, -1.0, 4.0]);
        assert!((c[0] - 0.6).abs() < 1e-12 && c[1] == 0.0 && (c[2] - 0.8).abs() < 1e-12);
        let w = project_chroma([-1.0, -2.0, f64::NAN]);
        assert!((w[0] - 1.0 / 3.0_f64.sqrt()).abs() < 1e-12 && w[0] == w[2]);
    }

    #[test]
    fn adam_first_step_moves_each_coordinate_by_the_learning_rate() {
        let params = Params {
            light: [0.0; 9],
            chroma: [0.0, 0.6, 0.8],
            albedo: vec![[1.0, 2.0, 3.0]],
            k: vec![0.5],
            g: vec![vec![0.25, -0.25]],
        };
        let mut grad = params.zeros_like();
        grad.light[4] = 3.0;
        grad.albedo[0] = [-1.0, 0.0, 2.0];
        grad.k[0] = 1e-3;
        grad.g[0] = vec![-5.0, 7.0];
        let mut p = params.clone();
        let mut adam = Adam::new(&p, AdamSettings::default());
        adam.step(&mut p, &grad);
        // Bias-corrected first step: −lr · sign(g) (up to ε).
        assert!((p.light[4] + 0.01).abs() < 1e-6 && p.light[0] == 0.0);
        assert!((p.albedo[0][0] - 1.01).abs() < 1e-6);
        assert_eq!(p.albedo[0][1], 2.0);
        assert!((p.albedo[0][2] - 2.99).abs() < 1e-6);
        assert!((p.k[0] - 0.49).abs() < 1e-5);
        assert!((p.g[0][0] - 0.26).abs() < 1e-6 && (p.g[0][1] + 0.26).abs() < 1e-6);
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn minimise_fits_a_tiny_problem_and_reports_history() {
        let problem = crate::test_scene::small_problem(1);
        let mut params = Params {
            light: {
                let mut l = [0.0; 9];
                l[0] = 1.0;
                l
            },
            chroma: [1.0 / 3.0_f64.sqrt(); 3],
            albedo: vec![[0.5; 3]; problem.vertex_count()],
            k: vec![0.0; problem.vertex_count()],
            g: Vec::new(),
        };
        let weights = Weights {
            data: 1.0,
            nn: 10.0,
            osp: 1.0,
        };
        let stop = StopRule {
            max_iterations: 60,
            ..StopRule::default()
        };
        let mut seen = 0;
        let report = minimise(
            &problem,
            ReflectionModel::Mirror,
            &mut params,
            weights,
            AdamSettings::default(),
            stop,
            &mut |_, _, _| seen += 1,
        )
        .unwrap();
        assert_eq!(report.history.len(), report.iterations + 1);
        assert_eq!(seen, report.history.len());
        assert!(report.iterations <= 60);
        let first = report.history[0].total;
        let last = report.history.last().unwrap().total;
        assert!(last < first, "{first} -> {last}");
        let n = params.chroma.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!((n - 1.0).abs() < 1e-12 && params.chroma.iter().all(|&c| c >= 0.0));
    }
}
