//! The autoregressive LFM emission (`docs/model.md`) for the `hmm` engine, with its
//! sufficient-statistics M-step (`docs/model.md`, "Learning").

use std::sync::Mutex;

use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use faer::Mat;
use hmm::{Emission, LearnEmission, MStep, RowMatrix};
use nalgebra::DVector;
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::KernelError;
use crate::gp::{Cholesky, stats_objective};
use crate::kernel::{Layout, kyy};
use crate::lfm_error::LfmError;
use crate::params::{LfmParams, NoiseVar};
use crate::trajectory::Trajectory;

const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// Whether entry `i` of the flat parameter vector ([`LfmParams::to_vec`] order: springs,
/// dampers, sensitivities, lengthscales) is a sensitivity, the only unconstrained block.
fn is_sensitivity(i: usize, d: usize, q: usize) -> bool {
    (2 * d..2 * d + d * q).contains(&i)
}

/// The M-step keeps springs, dampers and lengthscales within `[PARAM_MIN, PARAM_MAX]`.
pub const PARAM_MIN: f64 = 1e-4;
/// See [`PARAM_MIN`].
pub const PARAM_MAX: f64 = 1e4;

/// How the first sample of a segment enters its density (`docs/model.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FirstPoint {
    /// `p(r[D..] | r[..D] = 0)`: the remaining samples given the first (default).
    #[default]
    Condition,
    /// `N(r; 0, K_yy)` over all `S·D` entries (compatibility with the original code).
    Joint,
}

impl std::fmt::Display for FirstPoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Condition => "condition",
            Self::Joint => "joint",
        })
    }
}

impl std::str::FromStr for FirstPoint {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "condition" => Ok(Self::Condition),
            "joint" => Ok(Self::Joint),
            other => Err(format!(
                "unknown first_point {other:?}: expected \"condition\" or \"joint\""
            )),
        }
    }
}

/// The parameters of one state: an LFM and its per-output noise variances.
#[derive(Debug, Clone, PartialEq)]
pub struct LfmState {
    /// The LFM parameters `B, C, S, l`.
    pub params: LfmParams,
    /// Noise variances `σ²_d`.
    pub noise: NoiseVar,
}

impl LfmState {
    /// Number of free parameters, `2D + DQ + Q + D`.
    pub fn n_free_params(&self) -> usize {
        self.params.n_params() + self.noise.len()
    }
}

/// Settings of the M-step optimiser.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MStepOptions {
    /// L-BFGS iterations per state and EM iteration.
    pub max_iter: u64,
    /// L-BFGS memory.
    pub memory: usize,
    /// Warm-started M-steps: each state's L-BFGS starts from the curvature pairs (its
    /// inverse-Hessian approximation) left by that state's previous M-step in the same fit,
    /// instead of from the identity. The objective changes little between EM iterations, so
    /// the remembered curvature stays a good model of it: the M-step gets much closer to its
    /// maximum in the same number of iterations, and EM needs far fewer of them
    /// (BENCHMARKS.md). Every M-step still only accepts a point that improves its objective, so
    /// EM stays monotone. The memory lives in the [`LfmEmission`] being fitted: see
    /// [`LfmEmission::without_m_step_memory`].
    pub warm_start: bool,
}

impl Default for MStepOptions {
    fn default() -> Self {
        Self {
            max_iter: crate::options::defaults::M_STEP_MAX_ITER,
            memory: crate::options::defaults::M_STEP_MEMORY,
            warm_start: crate::options::defaults::M_STEP_WARM_START,
        }
    }
}

/// The L-BFGS solver of the M-step, with its curvature pairs.
type MStepSolver =
    LBFGS<MoreThuenteLineSearch<DVector<f64>, DVector<f64>, f64>, DVector<f64>, DVector<f64>, f64>;

/// Each state's M-step solver as its last M-step left it (see [`MStepOptions::warm_start`]).
/// Memory of the fit in progress, not part of the model: a clone starts without it.
struct WarmStarts(Vec<Mutex<Option<MStepSolver>>>);

impl WarmStarts {
    fn new(n_states: usize) -> Self {
        Self((0..n_states).map(|_| Mutex::new(None)).collect())
    }
}

impl Clone for WarmStarts {
    fn clone(&self) -> Self {
        Self::new(self.0.len())
    }
}

impl std::fmt::Debug for WarmStarts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let warm = self
            .0
            .iter()
            .filter(|m| m.lock().map(|s| s.is_some()).unwrap_or(false))
            .count();
        write!(f, "WarmStarts({warm} of {} states)", self.0.len())
    }
}

/// How [`LearnEmission::initialize`] chooses the starting parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InitStrategy {
    /// Plausible random parameters for the data (see [`LfmInit`]).
    Random,
    /// Cluster the segments' residuals (seeded k-means++), then fit each state to its
    /// cluster with one M-step from plausible random parameters (default).
    #[default]
    Cluster,
}

/// Options of the LFM emission's initialisation.
#[derive(Debug, Clone, PartialEq)]
pub struct LfmInit {
    /// Number of latent forces `Q`.
    pub n_forces: usize,
    /// Sample locations `χ` (one per sample of a segment).
    pub sample_locations: Vec<f64>,
    /// First-point mode of the emission.
    pub first_point: FirstPoint,
    /// Starting-point strategy.
    pub strategy: InitStrategy,
    /// M-step settings of the fitted emission.
    pub m_step: MStepOptions,
}

/// The autoregressive LFM emission: each step is one segment of a trajectory; state `k` models
/// the segment's residual (the segment minus its first sample) as a GP with covariance
/// `K_yy(θ_k)` on the sample locations.
///
/// One Cholesky factor per state is kept up to date (one factorisation per state per
/// E-step); all segments of a sequence are solved at once.
#[derive(Debug, Clone)]
pub struct LfmEmission {
    chi: Vec<f64>,
    layout: Layout,
    first_point: FirstPoint,
    states: Vec<LfmState>,
    factors: Vec<Cholesky>,
    m_step: MStepOptions,
    noise_floor: f64,
    warm: WarmStarts,
}

/// Posterior-weighted sufficient statistics of every state: `N_k = Σ γ` and
/// `Σ_k = Σ γ r rᵀ` (`SD × SD`).
#[derive(Debug, Clone)]
pub struct LfmStats {
    /// `N_k` per state.
    pub weights: Vec<f64>,
    /// `Σ_k` per state.
    pub scatter: Vec<Mat<f64>>,
}

impl LfmEmission {
    /// Builds the emission from validated states on the sample locations `chi`.
    ///
    /// # Errors
    /// [`KernelError::Empty`] without states, [`KernelError::ShapeMismatch`] when the states differ
    /// in outputs or forces, bad sample locations, and [`KernelError::NotPositiveDefinite`] when a
    /// state's `K_yy` cannot be factorised.
    pub fn new(
        chi: Vec<f64>,
        first_point: FirstPoint,
        states: Vec<LfmState>,
    ) -> Result<Self, LfmError> {
        let first = states
            .first()
            .ok_or(KernelError::Empty { name: "states" })?;
        let (d, q) = (first.params.n_outputs(), first.params.n_forces());
        if chi.len() < 2 {
            return Err(KernelError::ShapeMismatch {
                name: "sample_locations",
                expected: 2,
                found: chi.len(),
            }
            .into());
        }
        for w in chi.windows(2) {
            if w[1] <= w[0] || !w[1].is_finite() || w[0] < 0.0 {
                return Err(KernelError::NotIncreasing {
                    name: "sample_locations",
                    value: w[1],
                }
                .into());
            }
        }
        for s in &states {
            if s.params.n_outputs() != d || s.noise.len() != d {
                return Err(KernelError::ShapeMismatch {
                    name: "state outputs",
                    expected: d,
                    found: s.params.n_outputs(),
                }
                .into());
            }
            if s.params.n_forces() != q {
                return Err(KernelError::ShapeMismatch {
                    name: "state forces",
                    expected: q,
                    found: s.params.n_forces(),
                }
                .into());
            }
        }
        let layout = Layout::grid(d, &chi)?;
        let factors = states
            .iter()
            .map(|s| factor(s, &layout))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            chi,
            layout,
            first_point,
            warm: WarmStarts::new(states.len()),
            states,
            factors,
            m_step: MStepOptions::default(),
            noise_floor: 0.0,
        })
    }

    /// The same emission with other M-step settings.
    pub fn with_m_step(mut self, m_step: MStepOptions) -> Self {
        self.m_step = m_step;
        self
    }

    /// The same emission without the M-steps' memory of a fit in progress (see
    /// [`MStepOptions::warm_start`]); a clone has none either.
    ///
    /// While it has that memory, an M-step ([`LearnEmission::m_step_state`]) continues from the
    /// curvature the previous one left, so two calls with the same statistics can return
    /// different (both improving) parameters. [`crate::HmmLfm::fit`] returns its model without
    /// it; an emission fitted with the generic engine directly (`hmm::BaumWelch::fit`) keeps it
    /// until cloned or passed through this method, and a further fit of it then starts warm.
    #[must_use]
    pub fn without_m_step_memory(mut self) -> Self {
        self.warm = WarmStarts::new(self.states.len());
        self
    }

    /// The same emission with another first-point mode.
    pub fn with_first_point(mut self, first_point: FirstPoint) -> Self {
        self.first_point = first_point;
        self
    }

    /// Sample locations `χ`.
    pub fn sample_locations(&self) -> &[f64] {
        &self.chi
    }

    /// Segment length `S`.
    pub fn segment_len(&self) -> usize {
        self.chi.len()
    }

    /// Number of outputs `D`.
    pub fn n_outputs(&self) -> usize {
        self.states[0].params.n_outputs()
    }

    /// Number of latent forces `Q`.
    pub fn n_forces(&self) -> usize {
        self.states[0].params.n_forces()
    }

    /// First-point mode.
    pub fn first_point(&self) -> FirstPoint {
        self.first_point
    }

    /// The states' parameters.
    pub fn states(&self) -> &[LfmState] {
        &self.states
    }

    /// The grid layout on `χ` (time-major interleaved, `S·D` points).
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Emission log-densities of every segment (column) under every state: an `N × K`
    /// matrix of `log p(r_n | θ_k)` in this emission's first-point mode.
    fn fill(&self, seq: &Trajectory, out: &mut RowMatrix) -> Result<(), LfmError> {
        if seq.n_outputs() != self.n_outputs() {
            return Err(KernelError::ShapeMismatch {
                name: "trajectory outputs",
                expected: self.n_outputs(),
                found: seq.n_outputs(),
            }
            .into());
        }
        let r = seq.residuals(self.segment_len());
        let d = self.n_outputs();
        for (k, chol) in self.factors.iter().enumerate() {
            let ll = chol.log_density_many(r.as_ref())?;
            let extra = match self.first_point {
                FirstPoint::Joint => 0.0,
                FirstPoint::Condition => 0.5 * (chol.log_det_leading(d) + d as f64 * LN_2PI),
            };
            for (n, v) in ll.iter().enumerate() {
                out.row_mut(n)[k] = v + extra;
            }
        }
        Ok(())
    }

    /// Draws the residual of one segment from state `k`: zero at the first sample and the
    /// Gaussian conditional of the rest given it (`x₂ = L₁₁ z`).
    fn sample_residual<R: Rng + ?Sized>(&self, k: usize, rng: &mut R) -> Vec<f64> {
        let l = self.factors[k].factor();
        let (n, d) = (l.nrows(), self.n_outputs());
        let z: Vec<f64> = (0..n)
            .map(|i| {
                if i < d {
                    0.0
                } else {
                    rng.sample(StandardNormal)
                }
            })
            .collect();
        (0..n)
            .map(|i| {
                if i < d {
                    0.0
                } else {
                    (d..=i).map(|j| l[(i, j)] * z[j]).sum()
                }
            })
            .collect()
    }
}

fn factor(s: &LfmState, layout: &Layout) -> Result<Cholesky, LfmError> {
    let k = kyy(&s.params, &s.noise, layout)?;
    Ok(Cholesky::new(k.as_ref())?)
}

impl Emission for LfmEmission {
    type Sequence = Trajectory;
    type SequenceBuf = Trajectory;
    type Observation = Vec<f64>;
    type Error = LfmError;

    fn n_states(&self) -> usize {
        self.states.len()
    }

    fn n_steps(&self, sequence: &Trajectory) -> usize {
        sequence.n_segments(self.segment_len())
    }

    fn log_likelihoods(&self, sequence: &Trajectory, out: &mut RowMatrix) -> Result<(), LfmError> {
        self.fill(sequence, out)
    }

    fn sample<R: Rng + ?Sized>(
        &self,
        state: usize,
        previous: Option<&Vec<f64>>,
        rng: &mut R,
    ) -> Result<Vec<f64>, LfmError> {
        let d = self.n_outputs();
        let start: Vec<f64> = match previous {
            Some(p) => p[p.len() - d..].to_vec(),
            None => vec![0.0; d],
        };
        let mut r = self.sample_residual(state, rng);
        for (i, v) in r.iter_mut().enumerate() {
            *v += start[i % d];
        }
        Ok(r)
    }

    fn assemble_sequence(&self, observations: Vec<Vec<f64>>) -> Result<Trajectory, LfmError> {
        let d = self.n_outputs();
        let mut data = Vec::new();
        for (n, seg) in observations.iter().enumerate() {
            let skip = if n == 0 { 0 } else { d };
            data.extend_from_slice(&seg[skip..]);
        }
        Trajectory::new(d, data)
    }

    fn n_free_params(&self) -> usize {
        self.states.iter().map(LfmState::n_free_params).sum()
    }
}

/// A cached evaluation: the point, the objective and its gradient.
type Evaluated = (Vec<f64>, f64, Vec<f64>);

/// The M-step problem of one state: minimise `−L(θ)/N` over
/// `x = (log B, log C, S, log l, log(σ² − floor))`, remembering the best point evaluated.
struct MStepProblem<'a> {
    layout: &'a Layout,
    n: f64,
    scatter: &'a Mat<f64>,
    leading: usize,
    d: usize,
    q: usize,
    floor: f64,
    cache: Mutex<Option<Evaluated>>,
    best: Mutex<Option<(f64, Vec<f64>)>>,
}

impl MStepProblem<'_> {
    /// The state at `x`, with springs, dampers and lengthscales clamped to
    /// `[PARAM_MIN, PARAM_MAX]` (the range where the kernel is verified), and the quadratic
    /// penalty `Σ (x_i − clamp(x_i))²` (in log space) that pulls the optimiser back inside.
    fn clamped(&self, x: &[f64]) -> Result<(LfmState, f64, Vec<f64>), LfmError> {
        let (d, q) = (self.d, self.q);
        let np = 2 * d + d * q + q;
        let (lo, hi) = (PARAM_MIN.ln(), PARAM_MAX.ln());
        let mut v = x[..np].to_vec();
        let mut penalty = 0.0;
        let mut pgrad = vec![0.0; x.len()];
        for (i, vi) in v.iter_mut().enumerate() {
            if !is_sensitivity(i, d, q) {
                let c = vi.clamp(lo, hi);
                penalty += (*vi - c) * (*vi - c);
                pgrad[i] = 2.0 * (*vi - c);
                *vi = c.exp();
            }
        }
        let params = LfmParams::from_vec(d, q, &v)?;
        let noise = NoiseVar::new(x[np..].iter().map(|&z| self.floor + z.exp()).collect())?;
        Ok((LfmState { params, noise }, penalty, pgrad))
    }

    fn state_of(&self, x: &[f64]) -> Result<LfmState, LfmError> {
        Ok(self.clamped(x)?.0)
    }

    fn eval(&self, x: &[f64]) -> Result<(f64, Vec<f64>), LfmError> {
        if let Some((cx, f, g)) = self.cache.lock().expect("cache lock").as_ref()
            && cx.as_slice() == x
        {
            return Ok((*f, g.clone()));
        }
        let (st, penalty, pgrad) = self.clamped(x)?;
        let (value, grad) = stats_objective(
            &st.params,
            &st.noise,
            self.layout,
            self.n,
            self.scatter.as_ref(),
            self.leading,
            0.0,
        )?;
        if !value.is_finite() || grad.iter().any(|g| !g.is_finite()) {
            return Err(KernelError::NonFinite {
                name: "m-step objective",
                index: 0,
                value,
            }
            .into());
        }
        let (d, q) = (self.d, self.q);
        let np = 2 * d + d * q + q;
        let (lo, hi) = (PARAM_MIN.ln(), PARAM_MAX.ln());
        let f_true = -value / self.n;
        let g: Vec<f64> = grad
            .iter()
            .enumerate()
            .map(|(i, gi)| {
                let chain = if i < np && is_sensitivity(i, d, q) {
                    1.0
                } else if i < np {
                    // clamped coordinates do not move the state
                    if x[i] < lo || x[i] > hi {
                        0.0
                    } else {
                        x[i].exp()
                    }
                } else {
                    x[i].exp()
                };
                -gi * chain / self.n + pgrad[i]
            })
            .collect();
        let f = f_true + penalty;
        *self.cache.lock().expect("cache lock") = Some((x.to_vec(), f, g.clone()));
        let mut best = self.best.lock().expect("best lock");
        if best.as_ref().is_none_or(|(bf, _)| f_true < *bf) {
            *best = Some((f_true, x.to_vec()));
        }
        Ok((f, g))
    }
}

impl CostFunction for MStepProblem<'_> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, x: &DVector<f64>) -> Result<f64, argmin::core::Error> {
        Ok(self.eval(x.as_slice()).map_err(argmin::core::Error::new)?.0)
    }
}

impl Gradient for MStepProblem<'_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, x: &DVector<f64>) -> Result<DVector<f64>, argmin::core::Error> {
        Ok(DVector::from_vec(
            self.eval(x.as_slice()).map_err(argmin::core::Error::new)?.1,
        ))
    }
}

impl LfmEmission {
    fn to_unconstrained(&self, s: &LfmState) -> Vec<f64> {
        let (d, q) = (self.n_outputs(), self.n_forces());
        let mut x: Vec<f64> = s
            .params
            .to_vec()
            .iter()
            .enumerate()
            .map(|(i, &v)| if is_sensitivity(i, d, q) { v } else { v.ln() })
            .collect();
        // noise above the floor; a state below it (a loaded model) starts just above it
        x.extend(
            s.noise
                .as_slice()
                .iter()
                .map(|&v| (v - self.noise_floor).max(1e-300).ln()),
        );
        x
    }

    /// Optimises one state's parameters on the statistics `(n, scatter)` from `start`:
    /// [`MStep::Update`] with the best state evaluated if it improves on `start`,
    /// [`MStep::Keep`] if none does, [`MStep::SolverFailed`] (with the best improving state,
    /// if any) when L-BFGS stopped with an error.
    fn optimise(
        &self,
        start: &LfmState,
        n: f64,
        scatter: &Mat<f64>,
        warm: Option<&Mutex<Option<MStepSolver>>>,
    ) -> Result<MStep<LfmState>, LfmError> {
        let leading = match self.first_point {
            FirstPoint::Condition => self.n_outputs(),
            FirstPoint::Joint => 0,
        };
        let problem = MStepProblem {
            layout: &self.layout,
            n,
            scatter,
            leading,
            d: self.n_outputs(),
            q: self.n_forces(),
            floor: self.noise_floor,
            cache: Mutex::new(None),
            best: Mutex::new(None),
        };
        let x0 = self.to_unconstrained(start);
        let f0 = match problem.eval(&x0) {
            Ok((f, _)) => f,
            // The current parameters cannot be evaluated here (e.g. a loaded model below the
            // noise floor): nothing to compare against, keep them.
            Err(_) => return Ok(MStep::Keep),
        };
        let warm = warm.filter(|_| self.m_step.warm_start);
        let remembered = warm.and_then(|w| w.lock().expect("warm-start lock").take());
        let solver = match remembered {
            Some(s) => s,
            None => LBFGS::new(MoreThuenteLineSearch::new(), self.m_step.memory)
                .with_tolerance_grad(1e-9)
                .and_then(|s| s.with_tolerance_cost(1e-13))
                .expect("valid L-BFGS tolerances"),
        };
        let max_iter = self.m_step.max_iter;
        // A failed run (e.g. a line search that leaves the valid region) is not an error of
        // the fit: the best point evaluated so far is still a valid candidate, and the failure
        // is passed up for the report (and the next M-step of the state starts afresh).
        let failure = match Executor::new(&problem, solver)
            .configure(|st| st.param(DVector::from_vec(x0.clone())).max_iters(max_iter))
            .run()
        {
            Ok(result) => {
                if let Some(w) = warm {
                    *w.lock().expect("warm-start lock") = Some(result.solver);
                }
                None
            }
            Err(e) => Some(format!("L-BFGS stopped: {e}")),
        };
        let best = problem.best.lock().expect("best lock").take();
        let improved = match best {
            Some((f, x)) if f < f0 => Some(problem.state_of(&x)?),
            _ => None,
        };
        Ok(match (improved, failure) {
            (params, Some(reason)) => MStep::SolverFailed { params, reason },
            (Some(p), None) => MStep::Update(p),
            (None, None) => MStep::Keep,
        })
    }
}

impl CostFunction for &MStepProblem<'_> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, x: &DVector<f64>) -> Result<f64, argmin::core::Error> {
        (*self).cost(x)
    }
}

impl Gradient for &MStepProblem<'_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, x: &DVector<f64>) -> Result<DVector<f64>, argmin::core::Error> {
        (*self).gradient(x)
    }
}

/// Per-output variance of the residuals at the last sample, and over all samples.
fn residual_scale(seqs: &[&Trajectory], s: usize, d: usize) -> (Vec<f64>, f64) {
    let mut end = vec![0.0; d];
    let mut all = 0.0;
    let mut n = 0usize;
    for seq in seqs {
        let r = seq.residuals(s);
        for c in 0..r.ncols() {
            for o in 0..d {
                let v = r[((s - 1) * d + o, c)];
                end[o] += v * v;
            }
            for i in 0..r.nrows() {
                all += r[(i, c)] * r[(i, c)];
            }
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    (
        end.iter().map(|v| v / n).collect(),
        all / (n * (s * d) as f64),
    )
}

fn log_uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    (lo.ln() + rng.random::<f64>() * (hi.ln() - lo.ln())).exp()
}

/// Plausible random parameters for data whose residuals have per-output end variance `end_var`.
fn random_state<R: Rng + ?Sized>(
    rng: &mut R,
    chi: &[f64],
    d: usize,
    q: usize,
    end_var: &[f64],
    floor: f64,
) -> Result<LfmState, LfmError> {
    let span = chi[chi.len() - 1] - chi[0];
    let spring: Vec<f64> = (0..d).map(|_| log_uniform(rng, 0.5, 15.0)).collect();
    let damper: Vec<f64> = (0..d).map(|_| log_uniform(rng, 0.5, 10.0)).collect();
    let lengthscale: Vec<f64> = (0..q).map(|_| span * log_uniform(rng, 0.2, 1.0)).collect();
    let unit: Vec<f64> = (0..d * q).map(|_| 1.0 / (q as f64).sqrt()).collect();
    let p1 = LfmParams::from_flat(spring.clone(), damper.clone(), unit, lengthscale.clone())?;
    // scale the sensitivities so that the prior variance at the last sample matches the data
    let layout = Layout::grid(d, chi)?;
    let k = crate::kernel::KernelEval::new(&p1, &layout, false)?.matrix();
    let s = chi.len();
    let mut sens = Vec::with_capacity(d * q);
    for o in 0..d {
        let prior = k[((s - 1) * d + o, (s - 1) * d + o)].max(f64::MIN_POSITIVE);
        let scale = (end_var[o].max(floor) / prior).sqrt();
        for _ in 0..q {
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            sens.push(sign * scale * (0.5 + rng.random::<f64>()) / (q as f64).sqrt());
        }
    }
    let params = LfmParams::from_flat(spring, damper, sens, lengthscale)?;
    let noise = NoiseVar::new(
        end_var
            .iter()
            .map(|&v| floor + 0.02 * v.max(floor) * log_uniform(rng, 0.5, 2.0))
            .collect(),
    )?;
    Ok(LfmState { params, noise })
}

/// Seeded k-means++ (the `hmm` crate's) on the columns of `x`; the cluster of every column.
fn kmeans<R: Rng + ?Sized>(x: &Mat<f64>, k: usize, rng: &mut R) -> Vec<usize> {
    let cols: Vec<Vec<f64>> = (0..x.ncols())
        .map(|a| (0..x.nrows()).map(|i| x[(i, a)]).collect())
        .collect();
    let points: Vec<&[f64]> = cols.iter().map(Vec::as_slice).collect();
    let centres = hmm::kmeans(&points, k, 50, rng);
    let dist = |p: &[f64], c: &[f64]| p.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
    points
        .iter()
        .map(|p| {
            (0..k)
                .min_by(|&i, &j| dist(p, &centres[i]).total_cmp(&dist(p, &centres[j])))
                .expect("k > 0")
        })
        .collect()
}

impl LearnEmission for LfmEmission {
    type InitOptions = LfmInit;
    type Stats = LfmStats;
    type StateParams = LfmState;

    fn initialize<R: Rng + ?Sized>(
        options: &LfmInit,
        sequences: &[&Trajectory],
        n_states: usize,
        rng: &mut R,
    ) -> Result<Self, LfmError> {
        let first = sequences
            .first()
            .ok_or(KernelError::Empty { name: "sequences" })?;
        let d = first.n_outputs();
        let q = options.n_forces;
        if q == 0 {
            return Err(KernelError::Empty {
                name: "latent forces",
            }
            .into());
        }
        let chi = options.sample_locations.clone();
        let s = chi.len();
        let (end_var, all_var) = residual_scale(sequences, s, d);
        if all_var <= 0.0 || !all_var.is_finite() {
            return Err(LfmError::ConstantData);
        }
        let floor = 1e-6 * all_var;
        let mut states = Vec::with_capacity(n_states);
        for _ in 0..n_states {
            states.push(random_state(rng, &chi, d, q, &end_var, floor)?);
        }
        let mut em = Self::new(chi, options.first_point, states)?.with_m_step(options.m_step);
        em.noise_floor = floor;
        if options.strategy == InitStrategy::Cluster {
            let cols: Vec<Mat<f64>> = sequences.iter().map(|t| t.residuals(s)).collect();
            let total: usize = cols.iter().map(|c| c.ncols()).sum();
            if total >= n_states {
                let mut x = Mat::<f64>::zeros(s * d, total);
                let mut c0 = 0;
                for c in &cols {
                    for j in 0..c.ncols() {
                        for i in 0..c.nrows() {
                            x[(i, c0 + j)] = c[(i, j)];
                        }
                    }
                    c0 += c.ncols();
                }
                let assign = kmeans(&x, n_states, rng);
                // one M-step per cluster, the clusters in parallel (each is independent of the
                // others, so the result does not depend on the number of threads), installed
                // in state order
                let steps: Vec<Option<Result<MStep<LfmState>, LfmError>>> = {
                    let em = &em;
                    let x = &x;
                    (0..n_states)
                        .into_par_iter()
                        .map(|k| {
                            let members: Vec<usize> =
                                (0..total).filter(|&a| assign[a] == k).collect();
                            if members.is_empty() {
                                return None;
                            }
                            let xm = Mat::<f64>::from_fn(s * d, members.len(), |i, j| {
                                x[(i, members[j])]
                            });
                            let scatter = &xm * xm.transpose();
                            Some(em.optimise(&em.states[k], members.len() as f64, &scatter, None))
                        })
                        .collect()
                };
                for (k, step) in steps.into_iter().enumerate() {
                    if let Some(
                        MStep::Update(st)
                        | MStep::SolverFailed {
                            params: Some(st), ..
                        },
                    ) = step.transpose()?
                    {
                        em.set_state(k, st)?;
                    }
                }
            }
        }
        Ok(em)
    }

    fn new_stats(&self) -> LfmStats {
        let p = self.segment_len() * self.n_outputs();
        LfmStats {
            weights: vec![0.0; self.n_states()],
            scatter: vec![Mat::zeros(p, p); self.n_states()],
        }
    }

    fn accumulate(
        &self,
        stats: &mut LfmStats,
        sequence: &Trajectory,
        gamma: &RowMatrix,
        _log_likelihoods: &RowMatrix,
    ) -> Result<(), LfmError> {
        let r = sequence.residuals(self.segment_len());
        for k in 0..self.n_states() {
            let g: Vec<f64> = (0..r.ncols()).map(|n| gamma.row(n)[k]).collect();
            stats.weights[k] += g.iter().sum::<f64>();
            let rw = Mat::<f64>::from_fn(r.nrows(), r.ncols(), |i, n| r[(i, n)] * g[n]);
            stats.scatter[k] += &rw * r.transpose();
        }
        Ok(())
    }

    fn merge_stats(&self, total: &mut LfmStats, part: LfmStats) {
        for k in 0..total.weights.len() {
            total.weights[k] += part.weights[k];
            total.scatter[k] += &part.scatter[k];
        }
    }

    fn m_step_state(&self, state: usize, stats: &LfmStats) -> Result<MStep<LfmState>, LfmError> {
        let mut scatter = stats.scatter[state].clone();
        // symmetric to the bit
        for i in 0..scatter.nrows() {
            for j in 0..i {
                let v = 0.5 * (scatter[(i, j)] + scatter[(j, i)]);
                scatter[(i, j)] = v;
                scatter[(j, i)] = v;
            }
        }
        self.optimise(
            &self.states[state],
            stats.weights[state],
            &scatter,
            self.warm.0.get(state),
        )
    }

    fn state_params(&self, state: usize) -> Option<LfmState> {
        self.states.get(state).cloned()
    }

    fn forget_state(&mut self, state: usize) {
        if let Some(w) = self.warm.0.get(state) {
            *w.lock().expect("warm-start lock") = None;
        }
    }

    fn set_state(&mut self, state: usize, params: LfmState) -> Result<(), LfmError> {
        let f = factor(&params, &self.layout)?;
        self.states[state] = params;
        self.factors[state] = f;
        Ok(())
    }
}
