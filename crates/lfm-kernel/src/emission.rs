//! The autoregressive LFM emission (`docs/model.md`) for the `hmm` engine, with its
//! sufficient-statistics M-step (`docs/model.md`, "Learning").

use std::sync::Mutex;

use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Mat, Par};
use hmm::{Emission, LearnEmission, MStep, RowMatrix};
use nalgebra::DVector;
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::constraints::{
    Constraints, ParamKind, ParamPath, Prior, PriorChoice, PriorFamily, Slot, StateMap, kind_of,
    path_of, resolve_priors,
};
use crate::error::KernelError;
use crate::gp::{BlockStats, Cholesky, LN_2PI, stats_objective_nested};
use crate::kernel::{KernelEval, Layout, add_noise, kyy};
use crate::lfm_error::LfmError;
use crate::missing::{Expected, Projected, SegmentObs, step_variances};
use crate::params::{LfmParams, NoiseVar};
use crate::trajectory::Trajectory;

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

/// The parameters of one state: an LFM, its per-output noise variances and, in a model with a
/// learned start, the distribution of a trajectory's first frame when it starts in this state.
#[derive(Debug, Clone, PartialEq)]
pub struct LfmState {
    /// The LFM parameters `B, C, S, l`.
    pub params: LfmParams,
    /// Noise variances `σ²_d`.
    pub noise: NoiseVar,
    /// The learned start (`docs/model.md`, *Learned start*); `None` leaves a trajectory's
    /// first frame unmodelled (and sampling starts at 0). Either every state of an emission has
    /// one or none has.
    pub start: Option<StartDist>,
}

/// The distribution of a trajectory's first frame under a state: independent normals per
/// output (model units).
#[derive(Debug, Clone, PartialEq)]
pub struct StartDist {
    /// Mean per output.
    pub mean: Vec<f64>,
    /// Variance per output, `> 0`.
    pub var: Vec<f64>,
}

impl StartDist {
    /// `Σ_d ln N(y_d; mean_d, var_d)` over the outputs observed (a missing `y_d`, `NaN`, is
    /// left out: the marginal of the others).
    pub fn log_density(&self, y: &[f64]) -> f64 {
        y.iter()
            .zip(&self.mean)
            .zip(&self.var)
            .filter(|((y, _), _)| !y.is_nan())
            .map(|((&y, &m), &v)| -0.5 * ((y - m) * (y - m) / v + v.ln() + LN_2PI))
            .sum()
    }
}

impl StartDist {
    /// Adds `g0` times a first frame `y0` to a state's start statistics `(Σ g, Σ g y, Σ g y²)`
    /// (per output); a missing value enters with its expectation under this start.
    pub(crate) fn add_first_frame(
        &self,
        y0: &[f64],
        g0: f64,
        (w, s1, s2): &mut (f64, Vec<f64>, Vec<f64>),
    ) {
        *w += g0;
        for (o, &y) in y0.iter().enumerate() {
            let (e1, e2) = if y.is_nan() {
                (self.mean[o], self.mean[o] * self.mean[o] + self.var[o])
            } else {
                (y, y * y)
            };
            s1[o] += g0 * e1;
            s2[o] += g0 * e2;
        }
    }
}

impl LfmState {
    /// A state without a learned start.
    pub fn new(params: LfmParams, noise: NoiseVar) -> Self {
        Self {
            params,
            noise,
            start: None,
        }
    }

    /// Number of free parameters, `2D + DQ + Q + D` (plus `2D` with a learned start).
    pub fn n_free_params(&self) -> usize {
        self.params.n_params()
            + self.noise.len()
            + self.start.as_ref().map_or(0, |s| 2 * s.mean.len())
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
    /// Fisher-preconditioned M-steps: each M-step first computes the expected (Fisher)
    /// information of its objective at the state's current parameters, on the segments'
    /// first [`FISHER_FRAMES`] frames, and runs L-BFGS in coordinates in which that
    /// information (damped, [`INFORMATION_DAMPING`]) is the identity (`z = z₀ + L⁻ᵀu` with
    /// `F = LLᵀ`). The objective is badly conditioned in the natural coordinates (springs,
    /// dampers, sensitivities, lengthscales and noise variances pull on one covariance in
    /// very different measure), and L-BFGS from the identity creeps along its valleys;
    /// preconditioned, M-steps reach optima several times higher (measured: 4–5× the gain in
    /// 25 iterations in a fixed-length start; over segmentations, 2–4× in 100 iterations what
    /// plain L-BFGS reaches in 3000), and EM converges in a fraction of the iterations.
    /// [`Precondition::VariableLength`] by default: on in EM over segmentations, where the
    /// fits converge in fewer EM iterations (BENCHMARKS.md, *Fisher-preconditioned
    /// M-steps*); off in fixed-length fits, where the information
    /// costs more than it saves with short segments (about ten evaluations of the objective
    /// on 10-frame segments at 12 outputs and 3 forces, against one on 40-frame ones), and in
    /// a variable-length fit's fixed-length start, where preconditioned M-steps are faster
    /// but left the strikes' fit far lower ([`Precondition::Always`]). The initialisation's M-steps (one per cluster,
    /// from random parameters far from the cluster's data, where the information at the
    /// start models the objective poorly) stay plain. Preconditioned M-steps start afresh
    /// each time, so [`MStepOptions::warm_start`] applies only to plain ones (and to an
    /// M-step whose information cannot be factorised, which falls back to plain L-BFGS).
    /// Every M-step still only accepts a point that improves its objective.
    pub precondition: Precondition,
}

/// When M-steps are Fisher-preconditioned ([`MStepOptions::precondition`]; default
/// [`crate::defaults::M_STEP_PRECONDITION`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precondition {
    /// Plain L-BFGS in every M-step.
    Never,
    /// Every M-step after the initialisation's (in a variable-length fit, its fixed-length
    /// start's too).
    Always,
    /// [`Precondition::Always`] in EM over segmentations (segments of `MIN < MAX` frames,
    /// [`crate::semi::SemiLfm::fit`]), [`Precondition::Never`] in fixed-length fits and in a
    /// variable-length fit's fixed-length start.
    VariableLength,
}

impl Precondition {
    /// What this setting means in a fit whose segments vary in length (`variable`) or not.
    #[must_use]
    pub fn resolve(self, variable: bool) -> Self {
        match self {
            Self::VariableLength if variable => Self::Always,
            Self::VariableLength => Self::Never,
            other => other,
        }
    }
}

/// How many leading frames of the segments the information of a preconditioned M-step
/// ([`MStepOptions::precondition`]) covers: its cost grows as the cube of the rows (`D` per
/// frame), and as a preconditioner it needs the parameters' scales and correlations, not
/// every frame's share of them.
pub const FISHER_FRAMES: usize = 10;

impl Default for MStepOptions {
    fn default() -> Self {
        Self {
            max_iter: crate::options::defaults::M_STEP_MAX_ITER,
            memory: crate::options::defaults::M_STEP_MEMORY,
            warm_start: crate::options::defaults::M_STEP_WARM_START,
            precondition: crate::options::defaults::M_STEP_PRECONDITION,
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
    /// Fixed and tied parameters (model units).
    pub constraints: Constraints,
    /// The priors of MAP-EM.
    pub priors: PriorChoice,
    /// Learn each state's start distribution (`docs/model.md`, *Learned start*).
    pub learn_start: bool,
    /// Per output, the unit in which the M-step moves the sensitivities (`docs/model.md`,
    /// *Optimiser*); `None` (the usual choice): computed from the data. Variable-length fits
    /// give their fixed-length start the longest grid's units, so both stages work in one.
    pub sensitivity_units: Option<Vec<f64>>,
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
    /// `K_yy` per state (what `factors` factorise), for segments with missing values.
    kmats: Vec<Mat<f64>>,
    m_step: MStepOptions,
    noise_floor: f64,
    warm: WarmStarts,
    /// Fixed and tied parameters as given (model units), and per state, its coordinates
    /// mapped to free parameters.
    constraints: Constraints,
    maps: Vec<StateMap>,
    /// The priors as given, and per state and coordinate, the prior that applies.
    priors: Vec<Prior>,
    coordinate_priors: Vec<Vec<Option<Prior>>>,
    /// The inverse-gamma prior `IG(1, β_d)` on the start variances (`β_d` per output, model
    /// units), or `None`: maximum likelihood with the variances kept above the noise floor.
    start_prior: Option<Vec<f64>>,
    /// Per output, the unit in which the M-step moves the sensitivities (it optimises
    /// `S / u`): [`sensitivity_units`] of the data for an initialised emission, 1 for one
    /// built from states. Without it the optimiser's steps in the sensitivities would depend
    /// on the data's units while every other coordinate is a logarithm.
    sensitivity_unit: Vec<f64>,
}

/// Posterior-weighted sufficient statistics of every state: `N_k = Σ γ` and
/// `Σ_k = Σ γ r rᵀ` (`SD × SD`), and, for segments that cover only the first frames of the
/// sample locations (variable-length fits, [`crate::semi`]), their statistics on those
/// frames.
#[derive(Debug, Clone)]
pub struct LfmStats {
    /// `N_k` per state: every segment, on the whole sample locations or in
    /// [`LfmStats::blocks`].
    pub weights: Vec<f64>,
    /// `Σ_k` per state: the segments on the whole sample locations (in variable-length fits
    /// the longest length class, padded to the longest segment, and every segment with missing
    /// values).
    pub scatter: Vec<Mat<f64>>,
    /// Per state, the segments that cover only the leading `rows` entries (time-major: the
    /// first `rows / D` frames), one entry per shorter length class; empty in fixed-length
    /// fits. Their weights are part of [`LfmStats::weights`].
    pub blocks: Vec<Vec<BlockStats>>,
    /// Per state: `Σ_s γ^s_0(k)`, and per output `Σ_s γ^s_0(k) y^s_0` and
    /// `Σ_s γ^s_0(k) (y^s_0)²` (first frames; zero without a learned start).
    pub start: Vec<(f64, Vec<f64>, Vec<f64>)>,
}

/// Averages the two triangles of a square matrix (symmetric to the bit).
fn symmetric_to_the_bit(m: &mut Mat<f64>) {
    for i in 0..m.nrows() {
        for j in 0..i {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

/// Adds `part`'s blocks to `total`'s, block by block of the same `rows` (appended when
/// `total` has none of that size).
fn merge_blocks(total: &mut Vec<BlockStats>, part: &[BlockStats]) {
    for b in part {
        match total.iter_mut().find(|t| t.rows == b.rows) {
            Some(t) => {
                t.weight += b.weight;
                t.scatter += &b.scatter;
            }
            None => total.push(b.clone()),
        }
    }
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
            if s.start.is_some() != first.start.is_some() {
                return Err(KernelError::ShapeMismatch {
                    name: "states with a start",
                    expected: if first.start.is_some() {
                        states.len()
                    } else {
                        0
                    },
                    found: states.iter().filter(|t| t.start.is_some()).count(),
                }
                .into());
            }
            if let Some(st) = &s.start {
                if st.mean.len() != d || st.var.len() != d {
                    return Err(KernelError::ShapeMismatch {
                        name: "start outputs",
                        expected: d,
                        found: st.mean.len().min(st.var.len()),
                    }
                    .into());
                }
                if let Some((i, &v)) = st
                    .var
                    .iter()
                    .enumerate()
                    .find(|(_, v)| !(**v > 0.0 && v.is_finite()))
                {
                    return Err(KernelError::NonPositive {
                        name: "start variance",
                        index: i,
                        value: v,
                    }
                    .into());
                }
            }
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
        let (kmats, factors): (Vec<_>, Vec<_>) = states
            .iter()
            .map(|s| factor(s, &layout))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .unzip();
        let n = first.n_free_params();
        Ok(Self {
            chi,
            layout,
            first_point,
            warm: WarmStarts::new(states.len()),
            maps: vec![StateMap::identity(n); states.len()],
            coordinate_priors: vec![vec![None; n]; states.len()],
            states,
            factors,
            kmats,
            m_step: MStepOptions::default(),
            noise_floor: 0.0,
            constraints: Constraints::default(),
            priors: Vec::new(),
            start_prior: None,
            sensitivity_unit: vec![1.0; d],
        })
    }

    /// Whether the states have a learned start.
    pub fn has_start(&self) -> bool {
        self.states[0].start.is_some()
    }

    /// Values the start covers per trajectory: `D` with a learned start, else 0.
    pub fn start_values(&self) -> usize {
        if self.has_start() {
            self.n_outputs()
        } else {
            0
        }
    }

    /// The number of values each segment's density covers (a log-likelihood in the user's
    /// units adds `−ln c` per value): `(S−1)·D` in condition mode and `S·D` in joint mode for a
    /// complete segment; with missing values one per row of `z` (`docs/model.md`, *Missing
    /// values*): each observed value after the first frame, except, for an output measured by
    /// differences (its first value missing with nothing observed before it), its first
    /// observed value in the segment; the first segment also covers the observed values of the
    /// first frame under a learned start.
    pub fn segment_values(&self, t: &Trajectory) -> Vec<usize> {
        segment_values(t, self.segment_len(), self.first_point, self.has_start())
    }

    /// The same emission with fixed and tied parameters (model units; `docs/model.md`,
    /// "Constraints"). They govern fitting ([`LearnEmission::m_step_state`] moves only the free
    /// parameters, [`Emission::n_free_params`] counts them); the states must already satisfy
    /// them.
    ///
    /// # Errors
    /// [`LfmError::InvalidSpec`] for a constraint that does not fit the model, or a state that
    /// does not satisfy it (the parameter named).
    pub fn with_constraints(mut self, constraints: Constraints) -> Result<Self, LfmError> {
        let (k, d, q) = (self.n_states(), self.n_outputs(), self.n_forces());
        let maps = constraints
            .resolve(k, d, q)
            .map_err(|e| LfmError::spec("constraint", e))?;
        for (s, (state, map)) in self.states.iter().zip(&maps).enumerate() {
            let theta = natural(state);
            let mut first: Vec<Option<f64>> = vec![None; map.n_free];
            for (c, slot) in map.slots.iter().enumerate() {
                let want = match *slot {
                    Slot::Fixed(v) => v,
                    Slot::Free(j) => *first[j].get_or_insert(theta[c]),
                };
                if (theta[c] - want).abs() > 1e-9 * want.abs().max(f64::MIN_POSITIVE) {
                    return Err(LfmError::InvalidSpec {
                        what: "constraint",
                        item: path_of(s, d, q, c).to_string(),
                        reason: format!("is {} but the constraints make it {want}", theta[c]),
                    });
                }
            }
        }
        self.constraints = constraints;
        self.maps = maps;
        Ok(self)
    }

    /// The same emission with priors for MAP-EM (model units; `docs/model.md`, "Priors"):
    /// fitting maximises the log-likelihood plus [`LearnEmission::log_prior`].
    ///
    /// # Errors
    /// [`LfmError::InvalidSpec`] for a prior that does not fit the model.
    pub fn with_priors(mut self, priors: Vec<Prior>) -> Result<Self, LfmError> {
        let (k, d, q) = (self.n_states(), self.n_outputs(), self.n_forces());
        self.coordinate_priors =
            resolve_priors(&priors, k, d, q).map_err(|e| LfmError::spec("prior", e))?;
        self.priors = priors;
        Ok(self)
    }

    /// The fixed and tied parameters (model units).
    pub fn constraints(&self) -> &Constraints {
        &self.constraints
    }

    /// The priors (model units).
    pub fn priors(&self) -> &[Prior] {
        &self.priors
    }

    /// `state` moved onto its constraints: fixed parameters set, each tied group set to the
    /// geometric mean of its members (arithmetic for sensitivities).
    fn project(&self, s: usize, state: &LfmState) -> Result<LfmState, LfmError> {
        let map = &self.maps[s];
        if map.is_identity() {
            return Ok(state.clone());
        }
        let keep_start = |mut st: LfmState| {
            st.start.clone_from(&state.start);
            st
        };
        let (d, q) = (self.n_outputs(), self.n_forces());
        let theta = natural(state);
        let mut sum = vec![0.0; map.n_free];
        let mut count = vec![0usize; map.n_free];
        // a group whose members already agree keeps their value to the bit
        let mut same: Vec<Option<f64>> = vec![None; map.n_free];
        let mut agree = vec![true; map.n_free];
        for (c, slot) in map.slots.iter().enumerate() {
            if let Slot::Free(j) = *slot {
                agree[j] &= *same[j].get_or_insert(theta[c]) == theta[c];
                sum[j] += if kind_of(d, q, c).is_positive() {
                    theta[c].ln()
                } else {
                    theta[c]
                };
                count[j] += 1;
            }
        }
        let out: Vec<f64> = map
            .slots
            .iter()
            .enumerate()
            .map(|(c, slot)| match *slot {
                Slot::Fixed(v) => v,
                Slot::Free(j) if agree[j] => theta[c],
                Slot::Free(j) => {
                    let m = sum[j] / count[j] as f64;
                    if kind_of(d, q, c).is_positive() {
                        m.exp()
                    } else {
                        m
                    }
                }
            })
            .collect();
        of_natural(d, q, &out).map(keep_start)
    }

    /// The M-step settings of a fit of this emission.
    #[must_use]
    pub fn m_step(&self) -> MStepOptions {
        self.m_step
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

    /// Takes `other`'s M-step memory (see [`MStepOptions::warm_start`]), leaving `other`
    /// without one: for a model that replaces `other` in a fit, e.g. an extrapolated one.
    pub(crate) fn adopt_m_step_memory(&mut self, other: &mut Self) {
        std::mem::swap(&mut self.warm, &mut other.warm);
    }

    /// Per output, the unit in which the M-step moves the sensitivities (see
    /// [`LfmInit::sensitivity_units`]).
    pub fn sensitivity_units(&self) -> &[f64] {
        &self.sensitivity_unit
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

    /// State `k`'s Cholesky factor of `K_yy` on the sample locations.
    pub(crate) fn factor(&self, k: usize) -> &Cholesky {
        &self.factors[k]
    }

    /// State `k`'s `K_yy` on the sample locations.
    pub(crate) fn kmat(&self, k: usize) -> &Mat<f64> {
        &self.kmats[k]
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
        let s = self.segment_len();
        let (r, holed) = complete_residuals(seq, s);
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
            for (n, obs) in &holed {
                let p = Projected::new(obs, self.kmats[k].as_ref())?;
                out.row_mut(*n)[k] = p.log_density(obs)? + extra;
            }
            if let Some(st) = &self.states[k].start
                && !ll.is_empty()
            {
                out.row_mut(0)[k] += st.log_density(&seq.as_slice()[..d]);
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

/// [`LfmEmission::segment_values`] for segment length `s`, a first-point mode and whether
/// the model has a learned start.
pub(crate) fn segment_values(
    t: &Trajectory,
    s: usize,
    first_point: FirstPoint,
    has_start: bool,
) -> Vec<usize> {
    let d = t.n_outputs();
    let lead = match first_point {
        FirstPoint::Condition => d,
        FirstPoint::Joint => 0,
    };
    let steps = if t.n_missing() > 0 {
        step_variances(t)
    } else {
        Vec::new()
    };
    let mut v: Vec<usize> = (0..t.n_segments(s))
        .map(|n| {
            if t.segment_has_missing(n, s) {
                SegmentObs::of_segment(t, n, s, &steps).len() - lead
            } else {
                s * d - lead
            }
        })
        .collect();
    if let (true, Some(first)) = (has_start, v.first_mut()) {
        *first += t.frame(0).iter().filter(|y| !y.is_nan()).count();
    }
    v
}

/// The residuals of `t`'s segments (columns) with the columns of segments that have a missing
/// value set to zero, and those segments' observations (`crate::missing`).
fn complete_residuals(t: &Trajectory, s: usize) -> (Mat<f64>, Vec<(usize, SegmentObs)>) {
    let mut r = t.residuals(s);
    let mut holed = Vec::new();
    if t.n_missing() > 0 {
        let steps = step_variances(t);
        for n in 0..r.ncols() {
            if t.segment_has_missing(n, s) {
                for i in 0..r.nrows() {
                    r[(i, n)] = 0.0;
                }
                holed.push((n, SegmentObs::of_segment(t, n, s, &steps)));
            }
        }
    }
    (r, holed)
}

/// Per-output mean and variance over every frame of the sequences (observed values only).
fn frame_moments(seqs: &[&Trajectory], d: usize) -> (Vec<f64>, Vec<f64>) {
    let (mut n, mut s1, mut s2) = (vec![0usize; d], vec![0.0; d], vec![0.0; d]);
    for t in seqs {
        for frame in t.as_slice().chunks(d) {
            for (o, &y) in frame.iter().enumerate() {
                if !y.is_nan() {
                    n[o] += 1;
                    s1[o] += y;
                    s2[o] += y * y;
                }
            }
        }
    }
    let mean: Vec<f64> = (0..d).map(|o| s1[o] / n[o].max(1) as f64).collect();
    let var = (0..d)
        .map(|o| (s2[o] / n[o].max(1) as f64 - mean[o] * mean[o]).max(0.0))
        .collect();
    (mean, var)
}

/// `ln IG(v; α = 1, β) = ln β − 2 ln v − β / v`, the prior of a start variance.
fn log_inverse_gamma_1(v: f64, beta: f64) -> f64 {
    beta.ln() - 2.0 * v.ln() - beta / v
}

impl LfmEmission {
    /// The start of `state` that maximises its term of the objective given the first-frame
    /// statistics `(w, Σ w y, Σ w y²)`: the weighted mean, and the variance
    /// `(Σ w (y − μ)² + 2β) / (w + 4)` under the prior `IG(1, β)` (maximum likelihood, kept above
    /// the noise floor, without priors). `None` without a learned start or with no weight.
    fn start_update(&self, state: usize, stats: &(f64, Vec<f64>, Vec<f64>)) -> Option<StartDist> {
        let old = self.states[state].start.as_ref()?;
        let (w, s1, s2) = stats;
        if *w < 1e-8 {
            return None;
        }
        let mean: Vec<f64> = s1.iter().map(|v| v / w).collect();
        let var = (0..mean.len())
            .map(|o| {
                let ss = (s2[o] - s1[o] * mean[o]).max(0.0);
                match &self.start_prior {
                    Some(beta) => (ss + 2.0 * beta[o]) / (w + 4.0),
                    None => (ss / w).max(self.noise_floor.max(f64::MIN_POSITIVE)),
                }
            })
            .collect();
        let new = StartDist { mean, var };
        (new != *old).then_some(new)
    }
}

/// A state's coordinates ([`crate::constraints::coordinate`] order): `B, C, S, l, σ²`.
fn natural(s: &LfmState) -> Vec<f64> {
    let mut v = s.params.to_vec();
    v.extend_from_slice(s.noise.as_slice());
    v
}

/// The inverse of [`natural`].
fn of_natural(d: usize, q: usize, v: &[f64]) -> Result<LfmState, LfmError> {
    let np = 2 * d + d * q + q;
    Ok(LfmState {
        params: LfmParams::from_vec(d, q, &v[..np])?,
        noise: NoiseVar::new(v[np..].to_vec())?,
        start: None,
    })
}

fn factor(s: &LfmState, layout: &Layout) -> Result<(Mat<f64>, Cholesky), LfmError> {
    let k = kyy(&s.params, &s.noise, layout)?;
    let c = Cholesky::new(k.as_ref())?;
    Ok((k, c))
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
        let start: Vec<f64> = match (previous, &self.states[state].start) {
            (Some(p), _) => p[p.len() - d..].to_vec(),
            (None, Some(st)) => st
                .mean
                .iter()
                .zip(&st.var)
                .map(|(&m, &v)| m + v.sqrt() * rng.sample::<f64, _>(StandardNormal))
                .collect(),
            (None, None) => vec![0.0; d],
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

    /// Free parameters after the constraints ([`LfmEmission::with_constraints`]): without
    /// them `K (2D + DQ + Q + D)`.
    fn n_free_params(&self) -> usize {
        self.maps.iter().map(|m| m.n_free).sum::<usize>()
            + self.n_states() * 2 * self.start_values()
    }
}

/// The width (in log units) of the soft edges of [`soft_box`].
const SOFT_EDGE: f64 = 0.5;

/// Maps a coordinate `x` into `(lo, hi)` smoothly: the identity at least
/// `m = min(SOFT_EDGE, (hi − lo)/4)` inside the bounds, and beyond that an exponential approach to the bound with slope 1 where it
/// starts (continuously differentiable). Returns the value and its derivative.
fn soft_box(x: f64, lo: f64, hi: f64) -> (f64, f64) {
    let m = SOFT_EDGE.min(0.25 * (hi - lo));
    if x < lo + m {
        let e = ((x - lo - m) / m).exp();
        (lo + m * e, e)
    } else if x > hi - m {
        let e = ((hi - m - x) / m).exp();
        (hi - m * e, e)
    } else {
        (x, 1.0)
    }
}

/// The slope of [`soft_box`] below which an M-step does not start: a state on (or very near)
/// a bound starts where the map still passes on this fraction of the gradient, so it can move
/// inwards (deeper in the tail its coordinate would be frozen).
const START_DEPTH: f64 = 0.1;

/// The inverse of [`soft_box`] for `u` in `[lo, hi]`, placed no deeper into an edge than where
/// the map's slope is `floor` (`floor = 0` inverts exactly down to a slope of `1e-300`).
fn soft_box_inverse(u: f64, lo: f64, hi: f64, floor: f64) -> f64 {
    let m = SOFT_EDGE.min(0.25 * (hi - lo));
    let floor = floor.max(1e-300);
    if u < lo + m {
        lo + m + m * ((u - lo) / m).max(floor).ln()
    } else if u > hi - m {
        hi - m - m * ((hi - u) / m).max(floor).ln()
    } else {
        u
    }
}

/// A cached evaluation: the point, the objective and its gradient.
type Evaluated = (Vec<f64>, f64, Vec<f64>);

/// The box (natural units) the M-step keeps each coordinate of a state in: the kernel's range
/// `[PARAM_MIN, PARAM_MAX]`, narrowed by the coordinate's prior support, and for tied
/// coordinates the intersection over the tie, so every member decodes to the same value (an
/// empty intersection, priors that contradict each other, leaves each member its own box).
/// Used for springs, dampers and lengthscales.
fn coordinate_boxes(map: &StateMap, priors: &[Option<Prior>]) -> Vec<(f64, f64)> {
    let own: Vec<(f64, f64)> = priors
        .iter()
        .map(|p| match p {
            Some(p) if p.lower.is_some() || p.upper.is_some() => p.bounds(),
            _ => (PARAM_MIN, PARAM_MAX),
        })
        .collect();
    let mut group = vec![(0.0f64, f64::INFINITY); map.n_free];
    for (i, slot) in map.slots.iter().enumerate() {
        if let Slot::Free(j) = *slot {
            group[j] = (group[j].0.max(own[i].0), group[j].1.min(own[i].1));
        }
    }
    map.slots
        .iter()
        .enumerate()
        .map(|(i, slot)| match *slot {
            Slot::Free(j) if group[j].0 <= group[j].1 => group[j],
            _ => own[i],
        })
        .collect()
}

/// The M-step problem of one state: minimise `−(L(θ) + ln p(θ))/N` over the state's free
/// parameters `z` ([`StateMap`]), each the coordinate `x = (log B, log C, S, log l,
/// log(σ² − floor))` of the parameters it stands for; fixed parameters keep their values.
/// Remembers the best point evaluated.
struct MStepProblem<'a> {
    layout: &'a Layout,
    /// Every segment's weight (of the full length and of the blocks).
    n: f64,
    /// The full-length segments' scatter.
    scatter: &'a Mat<f64>,
    /// The shorter segments' statistics ([`LfmStats::blocks`]).
    blocks: &'a [BlockStats],
    leading: usize,
    d: usize,
    q: usize,
    floor: f64,
    map: &'a StateMap,
    priors: &'a [Option<Prior>],
    /// [`coordinate_boxes`] of the state.
    boxes: Vec<(f64, f64)>,
    /// Per free parameter, its unit ([`LfmEmission::free_units`]): a free sensitivity is
    /// `z · unit`.
    units: Vec<f64>,
    cache: Mutex<Option<Evaluated>>,
    best: Mutex<Option<(f64, Vec<f64>)>>,
}

/// A decoded point: the parameters (coordinate order) and `dθ/dx` per coordinate (0 where
/// fixed).
struct Decoded {
    theta: Vec<f64>,
    chain: Vec<f64>,
}

impl MStepProblem<'_> {
    /// The parameters at `z`: springs, dampers and lengthscales mapped into
    /// `[PARAM_MIN, PARAM_MAX]` (the range where the kernel is verified, narrowed by a prior's
    /// support) by [`soft_box`] in log space, so the objective stays smooth up to the bounds.
    fn decode(&self, z: &[f64]) -> Decoded {
        let (d, q) = (self.d, self.q);
        let np = 2 * d + d * q + q;
        let n = self.map.slots.len();
        let mut out = Decoded {
            theta: vec![0.0; n],
            chain: vec![0.0; n],
        };
        for (i, slot) in self.map.slots.iter().enumerate() {
            let (x, unit) = match *slot {
                Slot::Fixed(v) => {
                    out.theta[i] = v;
                    continue;
                }
                Slot::Free(j) => (z[j], self.units[j]),
            };
            if i >= np {
                let e = x.exp();
                out.theta[i] = self.floor + e;
                out.chain[i] = e;
            } else if is_sensitivity(i, d, q) {
                out.theta[i] = x * unit;
                out.chain[i] = unit;
            } else {
                // the kernel's range, narrowed by the prior's support (and the tie's)
                let (lo, hi) = self.boxes[i];
                let (u, du) = soft_box(x, lo.ln(), hi.ln());
                out.theta[i] = u.exp();
                out.chain[i] = out.theta[i] * du;
            }
        }
        out
    }

    fn state_of(&self, z: &[f64]) -> Result<LfmState, LfmError> {
        of_natural(self.d, self.q, &self.decode(z).theta)
    }

    /// `Σ ln p(θ_i)` over the coordinates with a prior that are not fixed, and its gradient
    /// in `x`.
    fn log_prior(&self, dec: &Decoded) -> (f64, Vec<f64>) {
        let mut value = 0.0;
        let mut grad = vec![0.0; dec.theta.len()];
        for (i, p) in self.priors.iter().enumerate() {
            let Some(p) = p else { continue };
            if matches!(self.map.slots[i], Slot::Fixed(_)) {
                continue;
            }
            let (u, du) = if kind_of(self.d, self.q, i).is_positive() {
                (dec.theta[i].ln(), dec.chain[i] / dec.theta[i])
            } else {
                (dec.theta[i], dec.chain[i])
            };
            let (v, g) = p.log_density(u);
            value += v;
            grad[i] = g * du;
        }
        (value, grad)
    }

    fn eval(&self, z: &[f64]) -> Result<(f64, Vec<f64>), LfmError> {
        if let Some((cz, f, g)) = self.cache.lock().expect("cache lock").as_ref()
            && cz.as_slice() == z
        {
            return Ok((*f, g.clone()));
        }
        let dec = self.decode(z);
        let (f, g) = self.objective_of(&dec, true)?;
        *self.cache.lock().expect("cache lock") = Some((z.to_vec(), f, g.clone()));
        let mut best = self.best.lock().expect("best lock");
        if best.as_ref().is_none_or(|(bf, _)| f < *bf) {
            *best = Some((f, z.to_vec()));
        }
        Ok((f, g))
    }

    /// The objective (negative log posterior per segment) at the decoded point and, if
    /// `with_gradient`, its gradient in the free coordinates (else an empty vector, and only
    /// the value needs to be finite).
    fn objective_of(
        &self,
        dec: &Decoded,
        with_gradient: bool,
    ) -> Result<(f64, Vec<f64>), LfmError> {
        let st = of_natural(self.d, self.q, &dec.theta)?;
        // the full-length segments' weight: the rest of `n` is in the blocks (exactly `n`
        // without blocks)
        let n_full = self.blocks.iter().fold(self.n, |acc, b| acc - b.weight);
        let (value, grad) = stats_objective_nested(
            &st.params,
            &st.noise,
            self.layout,
            n_full.max(0.0),
            self.scatter.as_ref(),
            self.blocks,
            self.leading,
            0.0,
        )?;
        let (lp, lp_grad) = self.log_prior(dec);
        if !value.is_finite()
            || !lp.is_finite()
            || (with_gradient && grad.iter().any(|g| !g.is_finite()))
        {
            return Err(KernelError::NonFinite {
                name: "m-step objective",
                index: 0,
                value,
            }
            .into());
        }
        let f = -(value + lp) / self.n;
        if !with_gradient {
            return Ok((f, Vec::new()));
        }
        let mut g = vec![0.0; self.map.n_free];
        for (i, slot) in self.map.slots.iter().enumerate() {
            if let Slot::Free(j) = *slot {
                g[j] += -(grad[i] * dec.chain[i] + lp_grad[i]) / self.n;
            }
        }
        Ok((f, g))
    }
}

impl MStepProblem<'_> {
    /// The expected (Fisher) information of the objective in the free coordinates at `z`,
    /// per segment (divided by `N`, like the objective), on `layout`: the leading frames of
    /// the problem's layout ([`FISHER_FRAMES`]; every segment and block is cut to them, and
    /// is exact when `layout` is the whole one). For vectors `N(0, K)`,
    /// `F_ij = (n/2) tr(K⁻¹ ∂_iK K⁻¹ ∂_jK)` in the parameters `θ`, and the free coordinates
    /// get `F_z = Jᵀ F_θ J` (`J = dθ/dz`, ties summed). Without conditioning, at statistics
    /// the model expects (`Σ = nK`), it is the objective's Hessian exactly. Conditioned on
    /// the first sample, the first sample's own information is subtracted (the chain rule of
    /// information): the segment's information given its start, averaged over starts drawn
    /// from the model, an approximation of the objective's curvature (whose segments all
    /// start at zero residual). The priors' curvature is not included.
    fn information(&self, z: &[f64], layout: &Layout) -> Result<Mat<f64>, LfmError> {
        let dec = self.decode(z);
        let st = of_natural(self.d, self.q, &dec.theta)?;
        let ev = KernelEval::new(&st.params, layout, true)?;
        let mut k = ev.matrix();
        add_noise(&mut k, &st.noise, layout);
        let chol = Cholesky::with_fixed_jitter(k.as_ref(), 0.0)?;
        let jac = ev.jacobian();
        let np = jac.len();
        let nth = np + self.d;
        let mcap = layout.n_rows();
        let outs = layout.row_outputs();
        // (rows, weight): the full-length segments and each block, cut to the layout
        let n_full = self
            .blocks
            .iter()
            .fold(self.n, |acc, b| acc - b.weight)
            .max(0.0);
        let mut sizes: Vec<(usize, f64)> = vec![(self.layout.n_rows().min(mcap), n_full)];
        for b in self.blocks {
            let m = b.rows.min(mcap);
            match sizes.iter_mut().find(|e| e.0 == m) {
                Some(e) => e.1 += b.weight,
                None => sizes.push((m, b.weight)),
            }
        }
        if self.leading > 0 {
            // every vector is conditioned on its first sample
            sizes.push((self.leading.min(mcap), -self.n));
        }
        let mut f = Mat::<f64>::zeros(nth, nth);
        for &(m, w) in &sizes {
            if w == 0.0 || m == 0 {
                continue;
            }
            let mut x = Mat::<f64>::identity(m, m);
            solve_lower_triangular_in_place(
                chol.factor().submatrix(0, 0, m, m),
                x.as_mut(),
                Par::Seq,
            );
            let kinv = x.transpose() * &x;
            // columns vec(K⁻¹ ∂_iK) and vec((K⁻¹ ∂_iK)ᵀ): F_ij = (w/2) Σ_ab B_i[a,b] B_j[b,a]
            let mut b = Mat::<f64>::zeros(m * m, nth);
            let mut bt = Mat::<f64>::zeros(m * m, nth);
            for i in 0..nth {
                let bi = if i < np {
                    &kinv * jac[i].submatrix(0, 0, m, m)
                } else {
                    let o = i - np;
                    Mat::from_fn(m, m, |r, c| if outs[c] == o { kinv[(r, c)] } else { 0.0 })
                };
                for c in 0..m {
                    for r in 0..m {
                        b[(c * m + r, i)] = bi[(r, c)];
                        bt[(r * m + c, i)] = bi[(r, c)];
                    }
                }
            }
            let g = b.transpose() * &bt;
            for i in 0..nth {
                for j in 0..nth {
                    f[(i, j)] += 0.25 * w * (g[(i, j)] + g[(j, i)]);
                }
            }
        }
        let nf = self.map.n_free;
        let mut fz = Mat::<f64>::zeros(nf, nf);
        for (i, si) in self.map.slots.iter().enumerate() {
            let Slot::Free(a) = *si else { continue };
            for (j, sj) in self.map.slots.iter().enumerate() {
                let Slot::Free(b) = *sj else { continue };
                fz[(a, b)] += dec.chain[i] * dec.chain[j] * f[(i, j)] / self.n;
            }
        }
        Ok(fz)
    }

    /// The lower Cholesky factor of [`MStepProblem::information`] at `z`, its diagonal damped
    /// ([`INFORMATION_DAMPING`]) and `1e-8` of its mean diagonal added (a direction the data
    /// do not inform stays finite); `None` when the information cannot be computed or is not
    /// positive definite.
    fn information_factor(&self, z: &[f64], layout: &Layout) -> Option<Mat<f64>> {
        let mut f = self.information(z, layout).ok()?;
        let n = f.nrows();
        let mean = (0..n).map(|i| f[(i, i)]).sum::<f64>() / n as f64;
        if !(mean.is_finite() && mean > 0.0) {
            return None;
        }
        for i in 0..n {
            f[(i, i)] = f[(i, i)] * (1.0 + INFORMATION_DAMPING) + INFORMATION_RIDGE * mean;
        }
        let l = f.as_ref().llt(faer::Side::Lower).ok()?.L().to_owned();
        (0..n).all(|i| l[(i, i)].is_finite()).then_some(l)
    }
}

/// Marquardt damping of a preconditioned M-step's information ([`MStepOptions::precondition`]):
/// each diagonal entry is multiplied by `1 + INFORMATION_DAMPING` before the information is
/// factorised (and `1e-8` of the mean diagonal added, so a parameter the statistics do not
/// inform at all still factorises). Scaled by each parameter's own information, the damping
/// keeps the preconditioner's scales and bounds how far it stretches the directions the
/// diagonal alone leaves ill-determined (combinations of nearly collinear parameters): the
/// damped information, scaled by the undamped diagonal, has no eigenvalue below
/// `INFORMATION_DAMPING`, so no direction is stretched more than about
/// `1/√INFORMATION_DAMPING` ≈ 32 times beyond a diagonal preconditioner. Undamped, EM settled lower more often: in the
/// synthetic check of `tests/semi.rs`, 3 of 8 seeds failed it (two below 95 % of frames
/// right); damped, all 8 reach the highest log-likelihood any variant reached (plain L-BFGS: 5 of 8;
/// BENCHMARKS.md, *Fisher-preconditioned M-steps*).
pub const INFORMATION_DAMPING: f64 = 1e-3;

/// Share of the information's mean diagonal added to its diagonal (after
/// [`INFORMATION_DAMPING`]).
const INFORMATION_RIDGE: f64 = 1e-8;

/// An M-step problem in preconditioned coordinates `u`, `z = z₀ + L⁻ᵀu`
/// ([`MStepOptions::precondition`]): the objective is the problem's, its gradient
/// `L⁻¹ ∇_z`.
struct Preconditioned<'a, 'b> {
    problem: &'a MStepProblem<'b>,
    z0: Vec<f64>,
    /// `L`, lower triangular.
    l: Mat<f64>,
}

impl Preconditioned<'_, '_> {
    fn z_of(&self, u: &[f64]) -> Vec<f64> {
        let mut v = Mat::<f64>::from_fn(u.len(), 1, |i, _| u[i]);
        solve_upper_triangular_in_place(self.l.transpose(), v.as_mut(), Par::Seq);
        self.z0
            .iter()
            .enumerate()
            .map(|(i, z)| z + v[(i, 0)])
            .collect()
    }

    fn eval(&self, u: &[f64]) -> Result<(f64, Vec<f64>), LfmError> {
        let (f, g) = self.problem.eval(&self.z_of(u))?;
        let mut v = Mat::<f64>::from_fn(g.len(), 1, |i, _| g[i]);
        solve_lower_triangular_in_place(self.l.as_ref(), v.as_mut(), Par::Seq);
        Ok((f, (0..g.len()).map(|i| v[(i, 0)]).collect()))
    }
}

impl CostFunction for &Preconditioned<'_, '_> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, x: &DVector<f64>) -> Result<f64, argmin::core::Error> {
        Ok(self.eval(x.as_slice()).map_err(argmin::core::Error::new)?.0)
    }
}

impl Gradient for &Preconditioned<'_, '_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, x: &DVector<f64>) -> Result<DVector<f64>, argmin::core::Error> {
        Ok(DVector::from_vec(
            self.eval(x.as_slice()).map_err(argmin::core::Error::new)?.1,
        ))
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

/// Relative width of the uncertainty interval at which the M-step's Moré–Thuente line search
/// stops: L-BFGS-B's value (`xtol = 0.1`). argmin's default, `1e-10`, let a line search near
/// an optimum, where the objective is flat to rounding, take hundreds of evaluations.
const LINE_SEARCH_WIDTH: f64 = 0.1;

/// The M-step's L-BFGS stops when one iteration lowers the objective by less than this share
/// of its starting value: L-BFGS-B's default (`factr = 1e7`, i.e. `1e7 ε`).
const COST_TOLERANCE: f64 = 1e7 * f64::EPSILON;

impl LfmEmission {
    /// The free parameters `z` of state `k` at `s` (each the mean of the coordinates it
    /// stands for; see [`MStepProblem`]).
    fn to_free(&self, k: usize, s: &LfmState) -> Vec<f64> {
        let (d, q) = (self.n_outputs(), self.n_forces());
        let np = 2 * d + d * q + q;
        let theta = natural(s);
        let map = &self.maps[k];
        let boxes = coordinate_boxes(map, &self.coordinate_priors[k]);
        let units = self.free_units(k);
        let mut sum = vec![0.0; map.n_free];
        let mut count = vec![0usize; map.n_free];
        for (i, slot) in map.slots.iter().enumerate() {
            let Slot::Free(j) = *slot else { continue };
            let x = if i >= np {
                // noise above the floor; a state below it (a loaded model) starts just above it
                (theta[i] - self.noise_floor).max(1e-300).ln()
            } else if is_sensitivity(i, d, q) {
                theta[i] / units[j]
            } else {
                let (lo, hi) = boxes[i];
                soft_box_inverse(theta[i].ln(), lo.ln(), hi.ln(), START_DEPTH)
            };
            sum[j] += x;
            count[j] += 1;
        }
        sum.iter().zip(&count).map(|(s, &c)| s / c as f64).collect()
    }

    /// Per free parameter of state `k`, the unit of its M-step coordinate: for a (tied group
    /// of) sensitivities the geometric mean of their outputs' [`LfmEmission::sensitivity_unit`],
    /// else 1.
    fn free_units(&self, k: usize) -> Vec<f64> {
        let (d, q) = (self.n_outputs(), self.n_forces());
        let map = &self.maps[k];
        let mut log_sum = vec![0.0; map.n_free];
        let mut count = vec![0usize; map.n_free];
        for (i, slot) in map.slots.iter().enumerate() {
            if let Slot::Free(j) = *slot
                && is_sensitivity(i, d, q)
            {
                log_sum[j] += self.sensitivity_unit[(i - 2 * d) / q].ln();
                count[j] += 1;
            }
        }
        log_sum
            .iter()
            .zip(&count)
            .map(|(l, &c)| if c == 0 { 1.0 } else { (l / c as f64).exp() })
            .collect()
    }

    /// Every state's parameters as unconstrained coordinates, appended to `out` (for the
    /// extrapolation of accelerated EM, `crate::semi`): logarithms of springs, dampers,
    /// lengthscales and noise variances, sensitivities in their units (`S / u`, see
    /// [`LfmEmission::sensitivity_unit`]).
    pub(crate) fn push_coords(&self, out: &mut Vec<f64>) {
        let (d, q) = (self.n_outputs(), self.n_forces());
        for s in &self.states {
            for (i, &v) in natural(s).iter().enumerate() {
                out.push(if is_sensitivity(i, d, q) {
                    v / self.sensitivity_unit[(i - 2 * d) / q]
                } else {
                    v.ln()
                });
            }
        }
    }

    /// The number of coordinates [`LfmEmission::push_coords`] appends.
    pub(crate) fn n_coords(&self) -> usize {
        let (d, q) = (self.n_outputs(), self.n_forces());
        self.states.len() * (3 * d + d * q + q)
    }

    /// Sets every state from coordinates in the order of [`LfmEmission::push_coords`]; where
    /// `keep[i]`, coordinate `i` keeps the state's current value exactly (no round trip
    /// through the logarithm). Springs, dampers and lengthscales are clamped to the M-step's
    /// range (`[PARAM_MIN, PARAM_MAX]`, narrowed by a prior's support), noise variances to the
    /// noise floor; constraints are applied and the starts kept as in
    /// [`LearnEmission::set_state`].
    ///
    /// # Errors
    /// A parameter that is not valid (e.g. a noise variance that underflows to 0 without a
    /// floor) or a `K_yy` whose Cholesky factorisation fails.
    pub(crate) fn set_coords(&mut self, x: &[f64], keep: &[bool]) -> Result<(), LfmError> {
        let (d, q) = (self.n_outputs(), self.n_forces());
        let np = 2 * d + d * q + q;
        let per = np + d;
        for k in 0..self.states.len() {
            let mut theta = natural(&self.states[k]);
            let boxes = coordinate_boxes(&self.maps[k], &self.coordinate_priors[k]);
            for (i, slot) in theta.iter_mut().enumerate() {
                let j = k * per + i;
                if keep[j] {
                    continue;
                }
                *slot = if i >= np {
                    x[j].exp().max(self.noise_floor).max(f64::MIN_POSITIVE)
                } else if is_sensitivity(i, d, q) {
                    x[j] * self.sensitivity_unit[(i - 2 * d) / q]
                } else {
                    // the M-step's box (`coordinate_boxes`): the kernel's range, narrowed by
                    // the prior's support and the tie's
                    let (lo, hi) = boxes[i];
                    x[j].exp().clamp(lo, hi)
                };
            }
            let st = of_natural(d, q, &theta)?;
            self.set_state(k, st)?;
        }
        Ok(())
    }

    /// Optimises one state's parameters on the statistics `(n, scatter)` from `start`:
    /// [`MStep::Update`] with the best state evaluated if it improves on `start`,
    /// [`MStep::Keep`] if none does, [`MStep::SolverFailed`] (with the best improving state,
    /// if any) when L-BFGS stopped with an error. With `precondition`, L-BFGS runs in the
    /// coordinates of [`MStepOptions::precondition`] (plain when the information cannot be
    /// factorised).
    #[allow(clippy::too_many_arguments)]
    fn optimise(
        &self,
        k: usize,
        start: &LfmState,
        n: f64,
        scatter: &Mat<f64>,
        blocks: &[BlockStats],
        warm: Option<&Mutex<Option<MStepSolver>>>,
        precondition: bool,
    ) -> Result<MStep<LfmState>, LfmError> {
        let leading = match self.first_point {
            FirstPoint::Condition => self.n_outputs(),
            FirstPoint::Joint => 0,
        };
        let problem = MStepProblem {
            layout: &self.layout,
            n,
            scatter,
            blocks,
            leading,
            d: self.n_outputs(),
            q: self.n_forces(),
            floor: self.noise_floor,
            map: &self.maps[k],
            priors: &self.coordinate_priors[k],
            boxes: coordinate_boxes(&self.maps[k], &self.coordinate_priors[k]),
            units: self.free_units(k),
            cache: Mutex::new(None),
            best: Mutex::new(None),
        };
        if problem.map.n_free == 0 {
            return Ok(MStep::Keep);
        }
        let x0 = self.to_free(k, start);
        // The optimiser starts at x0, which `to_free` may have moved off a bound (see
        // START_DEPTH); a result is accepted only if it improves on the exact start, so EM
        // stays monotone.
        let exact = natural(start);
        let moved = problem
            .decode(&x0)
            .theta
            .iter()
            .zip(&exact)
            .any(|(a, b)| (a - b).abs() > 1e-12 * b.abs());
        let f0 = if moved {
            let n = exact.len();
            // (a start whose value cannot be evaluated exactly, e.g. a K_yy that does not
            // factor, is compared at the moved start)
            problem
                .objective_of(
                    &Decoded {
                        theta: exact,
                        chain: vec![0.0; n],
                    },
                    false,
                )
                .or_else(|_| problem.eval(&x0))
        } else {
            problem.eval(&x0)
        };
        let f0 = match f0 {
            Ok((f, _)) => f,
            // The current parameters cannot be evaluated here, not even moved into the box:
            // nothing to compare against, keep them.
            Err(_) => return Ok(MStep::Keep),
        };
        let max_iter = self.m_step.max_iter;
        let fresh = || {
            LBFGS::new(
                MoreThuenteLineSearch::new()
                    .with_width_tolerance(LINE_SEARCH_WIDTH)
                    .expect("valid line-search width"),
                self.m_step.memory,
            )
            .with_tolerance_grad(1e-9)
            .expect("valid L-BFGS tolerances")
        };
        // relative to this M-step's starting value (also for a remembered solver)
        let cost_tolerance = COST_TOLERANCE * f0.abs().max(1.0);
        let warm = warm.filter(|_| self.m_step.warm_start);
        let information = if precondition && max_iter > 0 {
            let frames = FISHER_FRAMES.min(self.segment_len());
            Layout::grid(self.n_outputs(), &self.chi[..frames])
                .ok()
                .and_then(|layout| problem.information_factor(&x0, &layout))
        } else {
            None
        };
        // A failed run (e.g. a line search that leaves the valid region) is not an error of
        // the fit: the best point evaluated so far is still a valid candidate, and the failure
        // is passed up for the report (and the next M-step of the state starts afresh).
        let failure = if let Some(l) = information {
            if let Some(w) = warm {
                // curvature pairs of an older, unpreconditioned M-step are stale by now
                *w.lock().expect("warm-start lock") = None;
            }
            let pre = Preconditioned {
                problem: &problem,
                z0: x0.clone(),
                l,
            };
            let solver = fresh()
                .with_tolerance_cost(cost_tolerance)
                .expect("valid L-BFGS tolerances");
            Executor::new(&pre, solver)
                .configure(|st| st.param(DVector::zeros(x0.len())).max_iters(max_iter))
                .run()
                .err()
                .map(|e| format!("L-BFGS stopped: {e}"))
        } else {
            let remembered = warm.and_then(|w| w.lock().expect("warm-start lock").take());
            let solver = remembered
                .unwrap_or_else(fresh)
                .with_tolerance_cost(cost_tolerance)
                .expect("valid L-BFGS tolerances");
            match Executor::new(&problem, solver)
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
            }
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

/// Per output, `√(end_var / k)` with `k` the prior variance at the last sample of `chi` under
/// the given dynamics and every sensitivity `1/√q`: the factor that scales those
/// sensitivities to the data's variance there.
fn end_scales(
    chi: &[f64],
    q: usize,
    spring: &[f64],
    damper: &[f64],
    lengthscale: &[f64],
    end_var: &[f64],
    floor: f64,
) -> Result<Vec<f64>, LfmError> {
    let d = spring.len();
    let unit = vec![1.0 / (q as f64).sqrt(); d * q];
    let p = LfmParams::from_flat(spring.to_vec(), damper.to_vec(), unit, lengthscale.to_vec())?;
    let layout = Layout::grid(d, chi)?;
    let k = crate::kernel::KernelEval::new(&p, &layout, false)?.matrix();
    let s = chi.len();
    Ok((0..d)
        .map(|o| {
            let prior = k[((s - 1) * d + o, (s - 1) * d + o)].max(f64::MIN_POSITIVE);
            (end_var[o].max(floor) / prior).sqrt()
        })
        .collect())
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
    // scale the sensitivities so that the prior variance at the last sample matches the data
    let scales = end_scales(chi, q, &spring, &damper, &lengthscale, end_var, floor)?;
    let mut sens = Vec::with_capacity(d * q);
    for &scale in &scales {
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
    Ok(LfmState::new(params, noise))
}

/// The M-step's unit of a sensitivity is this multiple of [`sensitivity_units`]' reference
/// size. Measured on the mocap-sized stand-in and the walking trials (BENCHMARKS.md, *The
/// sensitivities' units*): 1 reaches the stand-in's generating model but lets the walking fits
/// drift along the over-damped ridge (dampers and sensitivities growing together; seeds agree
/// less), 4 loses on the stand-in; 2 does well on both.
const SENSITIVITY_UNIT_FACTOR: f64 = 2.0;

/// Per output, the unit in which the M-step moves its sensitivities, for data whose residuals
/// have per-output end variance `end_var` on sample locations `chi` spanning `T`:
/// [`SENSITIVITY_UNIT_FACTOR`] times the sensitivity (the same for each of the `q` forces)
/// under which an output with the default priors' central dynamics (spring `(2π/T)²`, damper
/// just above critical, lengthscales `T/2`; see [`default_priors`]) has that variance at the
/// last sample. It follows the data's units (twice the data, twice the unit) and their time
/// scale.
///
/// # Errors
/// Bad sample locations (validated by the emission before this is called).
pub(crate) fn sensitivity_units(
    chi: &[f64],
    q: usize,
    end_var: &[f64],
    floor: f64,
) -> Result<Vec<f64>, LfmError> {
    let d = end_var.len();
    let span = chi[chi.len() - 1] - chi[0];
    let omega = 2.0 * std::f64::consts::PI / span;
    // 2.1ω rather than the critical 2ω (C² = 4B), where the kernel takes its slower path
    let (b0, c0, l0) = (omega * omega, 2.1 * omega, 0.5 * span);
    let rq = 1.0 / (q as f64).sqrt();
    let scales = end_scales(
        chi,
        q,
        &vec![b0; d],
        &vec![c0; d],
        &vec![l0; q],
        end_var,
        floor,
    )?;
    Ok(scales
        .iter()
        .map(|s| SENSITIVITY_UNIT_FACTOR * rq * s)
        .collect())
}

/// Scale (standard deviation of `ln x`) of the default log-normal priors.
pub const DEFAULT_PRIOR_LOG_SCALE: f64 = 2.0;
/// The default noise prior is centred on this share of each output's variance at the segment
/// end.
pub const DEFAULT_PRIOR_NOISE_SHARE: f64 = 0.01;

/// The weak default priors (`docs/model.md`, "Priors"), in model units, for sample locations
/// `chi` spanning `T` with smallest spacing `Δ` and per-output residual variances `end_var` at
/// the segment end: log-normal springs around `(2π/T)²` (one period per segment) up to the
/// Nyquist limit `(π/Δ)²`, dampers around `4π/T` (critical damping there), lengthscales
/// around `T/2` from `Δ` up, noise variances around [`DEFAULT_PRIOR_NOISE_SHARE`] of
/// `end_var`, each with log-scale [`DEFAULT_PRIOR_LOG_SCALE`]. Sensitivities have no prior:
/// their scale goes with the dynamics.
///
/// # Errors
/// None at present (sample locations are validated by the emission).
pub fn default_priors(chi: &[f64], end_var: &[f64], floor: f64) -> Result<Vec<Prior>, LfmError> {
    let span = chi[chi.len() - 1] - chi[0];
    let delta = chi
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    let omega = 2.0 * std::f64::consts::PI / span;
    let (b0, c0, l0) = (omega * omega, 2.0 * omega, 0.5 * span);
    let nyquist = std::f64::consts::PI / delta;
    let log_normal = |kind, location: f64, lower, upper| Prior {
        parameter: ParamPath::every(kind),
        family: PriorFamily::LogNormal,
        location,
        scale: DEFAULT_PRIOR_LOG_SCALE,
        lower,
        upper,
    };
    let mut priors = vec![
        log_normal(ParamKind::Spring, b0.ln(), None, Some(nyquist * nyquist)),
        log_normal(ParamKind::Damper, c0.ln(), None, None),
        log_normal(ParamKind::Lengthscale, l0.ln(), Some(delta), None),
    ];
    for (o, &v) in end_var.iter().enumerate() {
        priors.push(Prior {
            parameter: ParamPath {
                index: [
                    crate::constraints::Index::At(o),
                    crate::constraints::Index::All,
                ],
                ..ParamPath::every(ParamKind::NoiseVar)
            },
            ..log_normal(
                ParamKind::NoiseVar,
                (DEFAULT_PRIOR_NOISE_SHARE * v.max(floor)).ln(),
                None,
                None,
            )
        });
    }
    Ok(priors)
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
        // the heuristics below (scales, clusters) see missing values filled in
        let filled_seqs: Vec<Trajectory>;
        let heuristic: Vec<&Trajectory> = if sequences.iter().any(|t| t.n_missing() > 0) {
            if let Some(output) = (0..d).find(|&o| {
                sequences
                    .iter()
                    .all(|t| (0..t.n_frames()).all(|f| t.frame(f)[o].is_nan()))
            }) {
                return Err(LfmError::NeverObserved {
                    output: output.to_string(),
                });
            }
            filled_seqs = sequences.iter().map(|t| t.filled()).collect();
            filled_seqs.iter().collect()
        } else {
            sequences.to_vec()
        };
        let (end_var, all_var) = residual_scale(&heuristic, s, d);
        if all_var <= 0.0 || !all_var.is_finite() {
            return Err(LfmError::ConstantData);
        }
        let floor = 1e-6 * all_var;
        let mut states = Vec::with_capacity(n_states);
        for _ in 0..n_states {
            states.push(random_state(rng, &chi, d, q, &end_var, floor)?);
        }
        let priors = match &options.priors {
            PriorChoice::Default => default_priors(&chi, &end_var, floor)?,
            PriorChoice::None => Vec::new(),
            PriorChoice::Given(p) => p.clone(),
        };
        // the learned start begins at the mean and variance of all frames
        let learn_start = options.learn_start && options.first_point == FirstPoint::Condition;
        let frames = frame_moments(sequences, d);
        if learn_start {
            for st in &mut states {
                st.start = Some(StartDist {
                    mean: frames.0.clone(),
                    var: frames.1.iter().map(|&v| v.max(floor)).collect(),
                });
            }
        }
        let mut em = Self::new(chi, options.first_point, states)?
            .with_m_step(options.m_step)
            .with_priors(priors)?;
        em.noise_floor = floor;
        em.sensitivity_unit = match &options.sensitivity_units {
            Some(u) if u.len() == d && u.iter().all(|v| v.is_finite() && *v > 0.0) => u.clone(),
            Some(u) => {
                return Err(LfmError::spec(
                    "option",
                    (
                        "sensitivity_units".into(),
                        format!("expected {d} positive finite values (one per output), got {u:?}"),
                    ),
                ));
            }
            None => sensitivity_units(&em.chi, q, &end_var, floor)?,
        };
        if learn_start && options.priors != PriorChoice::None {
            em.start_prior = Some(frames.1.iter().map(|&v| v.max(floor)).collect());
        }
        let (k, dd, qq) = (n_states, d, q);
        em.maps = options
            .constraints
            .resolve(k, dd, qq)
            .map_err(|e| LfmError::spec("constraint", e))?;
        em.constraints = options.constraints.clone();
        for k in 0..n_states {
            let st = em.states[k].clone();
            em.set_state(k, st)?;
        }
        if options.strategy == InitStrategy::Cluster {
            let cols: Vec<Mat<f64>> = heuristic.iter().map(|t| t.residuals(s)).collect();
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
                            Some(em.optimise(
                                k,
                                &em.states[k],
                                members.len() as f64,
                                &scatter,
                                &[],
                                None,
                                // plain: from the random start, far from the cluster's data,
                                // the information at the start is a poor model of the
                                // objective (BENCHMARKS.md, *Fisher-preconditioned M-steps*)
                                false,
                            ))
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
        let d = self.n_outputs();
        LfmStats {
            weights: vec![0.0; self.n_states()],
            scatter: vec![Mat::zeros(p, p); self.n_states()],
            blocks: vec![Vec::new(); self.n_states()],
            start: vec![(0.0, vec![0.0; d], vec![0.0; d]); self.n_states()],
        }
    }

    fn accumulate(
        &self,
        stats: &mut LfmStats,
        sequence: &Trajectory,
        gamma: &RowMatrix,
        _log_likelihoods: &RowMatrix,
    ) -> Result<(), LfmError> {
        let (r, holed) = complete_residuals(sequence, self.segment_len());
        let y0 = &sequence.as_slice()[..self.n_outputs()];
        for k in 0..self.n_states() {
            let g: Vec<f64> = (0..r.ncols()).map(|n| gamma.row(n)[k]).collect();
            stats.weights[k] += g.iter().sum::<f64>();
            if let (true, Some(g0), Some(st)) = (self.has_start(), g.first(), &self.states[k].start)
            {
                st.add_first_frame(y0, *g0, &mut stats.start[k]);
            }
            // segments with missing values have zero columns in `r`
            let rw = Mat::<f64>::from_fn(r.nrows(), r.ncols(), |i, n| r[(i, n)] * g[n]);
            stats.scatter[k] += &rw * r.transpose();
            if holed.iter().any(|(n, _)| g[*n] != 0.0) {
                let kk = self.kmats[k].as_ref();
                let mut e = Expected::new(r.nrows());
                for (n, obs) in &holed {
                    if g[*n] != 0.0 {
                        e.add(obs, &Projected::new(obs, kk)?, g[*n]);
                    }
                }
                stats.scatter[k] += e.scatter(kk);
            }
        }
        Ok(())
    }

    fn merge_stats(&self, total: &mut LfmStats, part: LfmStats) {
        for k in 0..total.weights.len() {
            total.weights[k] += part.weights[k];
            total.scatter[k] += &part.scatter[k];
            merge_blocks(&mut total.blocks[k], &part.blocks[k]);
            let (w, s1, s2) = &mut total.start[k];
            let (pw, p1, p2) = &part.start[k];
            *w += pw;
            for o in 0..s1.len() {
                s1[o] += p1[o];
                s2[o] += p2[o];
            }
        }
    }

    fn m_step_state(&self, state: usize, stats: &LfmStats) -> Result<MStep<LfmState>, LfmError> {
        let mut scatter = stats.scatter[state].clone();
        symmetric_to_the_bit(&mut scatter);
        let blocks: Vec<BlockStats> = stats.blocks[state]
            .iter()
            .filter(|b| b.weight > 0.0)
            .map(|b| {
                let mut b = b.clone();
                symmetric_to_the_bit(&mut b.scatter);
                b
            })
            .collect();
        let step = self.optimise(
            state,
            &self.states[state],
            stats.weights[state],
            &scatter,
            &blocks,
            self.warm.0.get(state),
            self.m_step.precondition == Precondition::Always,
        )?;
        // the start's closed-form update maximises its own term of the objective
        let Some(new_start) = self.start_update(state, &stats.start[state]) else {
            return Ok(step);
        };
        let with_start = |mut p: LfmState| {
            p.start = Some(new_start.clone());
            p
        };
        Ok(match step {
            MStep::Update(p) => MStep::Update(with_start(p)),
            MStep::Keep => MStep::Update(with_start(self.states[state].clone())),
            MStep::SolverFailed { params, reason } => MStep::SolverFailed {
                params: Some(with_start(
                    params.unwrap_or_else(|| self.states[state].clone()),
                )),
                reason,
            },
        })
    }

    fn state_params(&self, state: usize) -> Option<LfmState> {
        self.states.get(state).cloned()
    }

    fn forget_state(&mut self, state: usize) {
        if let Some(w) = self.warm.0.get(state) {
            *w.lock().expect("warm-start lock") = None;
        }
    }

    /// The log prior density of the free parameters of every state (0 without priors).
    fn log_prior(&self) -> f64 {
        let (d, q) = (self.n_outputs(), self.n_forces());
        let mut total = 0.0;
        for ((state, map), priors) in self
            .states
            .iter()
            .zip(&self.maps)
            .zip(&self.coordinate_priors)
        {
            let theta = natural(state);
            for (i, p) in priors.iter().enumerate() {
                let Some(p) = p else { continue };
                if matches!(map.slots[i], Slot::Fixed(_)) {
                    continue;
                }
                let u = if kind_of(d, q, i).is_positive() {
                    theta[i].ln()
                } else {
                    theta[i]
                };
                total += p.log_density(u).0;
            }
            if let (Some(st), Some(beta)) = (&state.start, &self.start_prior) {
                total += st
                    .var
                    .iter()
                    .zip(beta)
                    .map(|(&v, &b)| log_inverse_gamma_1(v, b))
                    .sum::<f64>();
            }
        }
        total
    }

    /// Installs `params`, moved onto the state's constraints first (a repair's copy of
    /// another state may differ in what is fixed); `params` without a start keep the state's
    /// start.
    fn set_state(&mut self, state: usize, params: LfmState) -> Result<(), LfmError> {
        let mut params = self.project(state, &params)?;
        // parameters from an optimiser of the LFM part alone keep the state's start
        if params.start.is_none() {
            params.start.clone_from(&self.states[state].start);
        }
        let (k, f) = factor(&params, &self.layout)?;
        self.states[state] = params;
        self.factors[state] = f;
        self.kmats[state] = k;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::constraints::Fixed;
    use rand::SeedableRng;

    /// A two-output, two-force state on five sample locations, its emission with constraints
    /// and the default priors, and the statistics of a few segments drawn from it.
    /// Extrapolated coordinates (accelerated EM) land in the M-step's box and above the noise
    /// floor, respect fixed and tied parameters, keep the learned start, and coordinates
    /// marked to keep stay to the bit.
    #[test]
    fn set_coords_applies_bounds_constraints_and_keeps_the_start() {
        let (mut em, _, _) = setup();
        let mut st = em.states()[0].clone();
        let start = StartDist {
            mean: vec![0.1, 0.2],
            var: vec![0.3, 0.4],
        };
        st.start = Some(start.clone());
        em.set_state(0, st).unwrap();
        let before = em.states()[0].clone();
        let mut x = Vec::new();
        em.push_coords(&mut x);
        assert_eq!(x.len(), em.n_coords());
        // coordinates: springs 0–1, dampers 2–3, sensitivities 4–7 (row-major), lengthscales
        // 8–9, noise 10–11
        x[0] = 100.0; // far above the box
        x[5] = 3.0; // sensitivity[0][1], fixed at −0.4
        x[8] = 0.1; // the two lengthscales, tied
        x[9] = 0.5;
        x[10] = -60.0; // noise below the floor
        x[11] = -61.0;
        let mut keep = vec![false; x.len()];
        keep[2] = true;
        em.set_coords(&x, &keep).unwrap();
        let s = &em.states()[0];
        let hi = em.coordinate_priors[0][0]
            .as_ref()
            .map_or(PARAM_MAX, |p| p.bounds().1);
        assert_eq!(s.params.spring()[0], hi);
        assert_eq!(s.params.damper()[0], before.params.damper()[0]);
        assert_eq!(s.params.sensitivity(0, 1), -0.4);
        assert_eq!(s.params.lengthscale()[0], s.params.lengthscale()[1]);
        assert!(s.noise.as_slice().iter().all(|&v| v >= 1e-8));
        assert_eq!(s.start.as_ref(), Some(&start));
    }

    fn setup() -> (LfmEmission, f64, Mat<f64>) {
        let chi = crate::model::linspace(0.1, 2.1, 5);
        let d = 2;
        let params = LfmParams::from_flat(
            vec![2.0, 0.7],
            vec![1.5, 3.0],
            vec![0.7, -0.4, 1.1, 0.3],
            vec![0.8, 0.8],
        )
        .unwrap();
        let noise = NoiseVar::new(vec![0.01, 0.01]).unwrap();
        let state = LfmState::new(params, noise);
        let constraints = Constraints {
            fixed: vec![Fixed {
                parameter: "sensitivity[0][1]".parse().unwrap(),
                value: -0.4,
            }],
            tied: vec![
                vec!["lengthscale".parse().unwrap()],
                vec!["noise_var".parse().unwrap()],
            ],
        };
        let priors = default_priors(&chi, &[0.5, 0.2], 1e-8).unwrap();
        let mut em = LfmEmission::new(chi, FirstPoint::Condition, vec![state])
            .unwrap()
            .with_priors(priors)
            .unwrap()
            .with_constraints(constraints)
            .unwrap();
        em.noise_floor = 1e-8;
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let p = em.segment_len() * d;
        let n = 12;
        let cols: Vec<Vec<f64>> = (0..n).map(|_| em.sample_residual(0, &mut rng)).collect();
        let x = Mat::<f64>::from_fn(p, n, |i, j| cols[j][i] * 1.3);
        let scatter = &x * x.transpose();
        (em, n as f64, scatter)
    }

    fn problem<'a>(em: &'a LfmEmission, n: f64, scatter: &'a Mat<f64>) -> MStepProblem<'a> {
        MStepProblem {
            layout: &em.layout,
            n,
            scatter,
            blocks: &[],
            leading: em.n_outputs(),
            d: em.n_outputs(),
            q: em.n_forces(),
            floor: em.noise_floor,
            map: &em.maps[0],
            priors: &em.coordinate_priors[0],
            boxes: coordinate_boxes(&em.maps[0], &em.coordinate_priors[0]),
            units: em.free_units(0),
            cache: Mutex::new(None),
            best: Mutex::new(None),
        }
    }

    /// With blocks (segments shorter than the window, variable-length fits) the M-step's
    /// objective is −(L_full + Σ L_block + ln p)/N with `N` every segment's weight, the full
    /// part's weight `N − Σ n_block`, and each block's `L` the plain statistics on its own,
    /// shorter layout.
    #[test]
    fn the_m_step_objective_with_blocks_sums_the_segments_layouts() {
        let (em, n, scatter) = setup();
        let d = em.n_outputs();
        let frames = 3;
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let cols: Vec<Vec<f64>> = (0..5).map(|_| em.sample_residual(0, &mut rng)).collect();
        let rows = frames * d;
        let x = Mat::<f64>::from_fn(rows, cols.len(), |i, j| cols[j][i]);
        let blocks = vec![BlockStats {
            rows,
            weight: cols.len() as f64,
            scatter: &x * x.transpose(),
        }];
        let total = n + blocks[0].weight;
        let pr = MStepProblem {
            n: total,
            blocks: &blocks,
            ..problem(&em, total, &scatter)
        };
        let (f, _) = pr.eval(&em.to_free(0, &em.states[0])).unwrap();
        let st = &em.states[0];
        // the plain objective of state 0 on a layout
        let plain = |layout: &Layout, n: f64, scatter: &Mat<f64>| {
            crate::gp::stats_objective(&st.params, &st.noise, layout, n, scatter.as_ref(), d, 0.0)
                .unwrap()
                .0
        };
        let l_full = plain(&em.layout, n, &scatter);
        let short = Layout::grid(d, &em.chi[..frames]).unwrap();
        let l_block = plain(&short, blocks[0].weight, &blocks[0].scatter);
        let want = -(l_full + l_block + em.log_prior()) / total;
        assert!((f - want).abs() <= 1e-12 * want.abs(), "{f} vs {want}");
    }

    #[test]
    fn the_constrained_map_objective_is_the_log_posterior_and_its_gradient_is_exact() {
        let (em, n, scatter) = setup();
        // 2 springs + 2 dampers + 3 free sensitivities + 1 lengthscale + 1 noise
        assert_eq!(em.n_free_params(), 9);
        let pr = problem(&em, n, &scatter);
        let z0 = em.to_free(0, &em.states[0]);
        // the objective is −(L + ln p)/N with L from the statistics and ln p the emission's
        let (f, _) = pr.eval(&z0).unwrap();
        let st = &em.states[0];
        let (l, _) = crate::gp::stats_objective(
            &st.params,
            &st.noise,
            &em.layout,
            n,
            scatter.as_ref(),
            2,
            0.0,
        )
        .unwrap();
        let want = -(l + em.log_prior()) / n;
        assert!((f - want).abs() <= 1e-12 * want.abs(), "{f} vs {want}");
        assert!(em.log_prior() < 0.0);
        // central differences in every free coordinate, at the state and at a point in the
        // soft edges of the box: the first spring 0.2 inside the prior's Nyquist bound
        // (π/Δ)², Δ = 0.5, and the lengthscale 0.3 beyond its spacing bound 0.5 (log units)
        let mut z_edge = z0.clone();
        z_edge[0] = (std::f64::consts::PI / 0.5).powi(2).ln() - 0.2;
        z_edge[7] = 0.5f64.ln() - 0.3;
        let dec = pr.decode(&z_edge);
        assert!(
            dec.chain[0] < 0.99 * dec.theta[0],
            "the spring is in its edge"
        );
        assert!(
            dec.chain[8] < 0.5 * dec.theta[8],
            "the lengthscale is in its edge"
        );
        for z_at in [z0.clone(), z_edge] {
            let (_, g) = pr.eval(&z_at).unwrap();
            for j in 0..z_at.len() {
                let h = 1e-5 * z_at[j].abs().max(1.0);
                let at = |dz: f64| {
                    let mut z = z_at.clone();
                    z[j] += dz;
                    pr.eval(&z).unwrap().0
                };
                let fd = (at(h) - at(-h)) / (2.0 * h);
                assert!(
                    (fd - g[j]).abs() <= 1e-6 * g[j].abs().max(1e-3),
                    "coordinate {j} at {z_at:?}: {} vs {fd}",
                    g[j]
                );
            }
        }
    }

    #[test]
    fn the_default_priors_keep_springs_below_nyquist_and_lengthscales_above_the_spacing() {
        let (em, n, scatter) = setup();
        // χ = 0.1, 0.6, …, 2.1: Δ = 0.5, Nyquist spring (π/Δ)²
        let nyquist = (std::f64::consts::PI / 0.5).powi(2);
        let pr = problem(&em, n, &scatter);
        let mut z = em.to_free(0, &em.states[0]);
        z[0] = (10.0 * nyquist).ln();
        let l = em.maps[0].slots[2 * 2 + 2 * 2];
        let Slot::Free(jl) = l else {
            panic!("lengthscale free")
        };
        z[jl] = (0.01f64).ln();
        let dec = pr.decode(&z);
        // beyond the soft edge the parameters approach the bounds from inside, and the
        // objective keeps a (small) gradient there
        assert!(
            dec.theta[0] < nyquist && dec.theta[0] > 0.99 * nyquist,
            "{}",
            dec.theta[0]
        );
        let l = dec.theta[2 * 2 + 2 * 2];
        assert!(l > 0.5 && l < 0.5 * 1.001, "{l}");
        assert!(dec.chain[0] > 0.0 && dec.chain[0] < 0.01 * dec.theta[0]);
        let (_, g) = pr.eval(&z).unwrap();
        assert!(g.iter().all(|v| v.is_finite()));
        // without priors only the kernel's range applies
        let plain =
            LfmEmission::new(em.chi.clone(), FirstPoint::Condition, em.states.clone()).unwrap();
        let pr = problem(&plain, n, &scatter);
        let mut z = plain.to_free(0, &plain.states[0]);
        z[0] = (10.0 * nyquist).ln();
        assert!((pr.decode(&z).theta[0] - 10.0 * nyquist).abs() < 1e-9 * nyquist);
    }

    #[test]
    fn the_soft_box_is_smooth_inverts_and_stays_inside() {
        for (lo, hi) in [(-9.2, 9.2), (0.3, 0.9)] {
            let m = SOFT_EDGE.min(0.25 * (hi - lo));
            let mut x = lo - 40.0;
            while x < hi + 40.0 {
                let (u, du) = soft_box(x, lo, hi);
                assert!(u > lo && u < hi || (u - lo).abs() < 1e-15 || (hi - u).abs() < 1e-15);
                assert!(du > 0.0 && du <= 1.0);
                // the derivative against central differences, and continuity (no kink: the
                // one-sided differences agree)
                let h = 1e-6;
                let (a, b) = (soft_box(x - h, lo, hi).0, soft_box(x + h, lo, hi).0);
                assert!(((b - a) / (2.0 * h) - du).abs() < 1e-6, "{x}");
                assert!(((b - u) / h - (u - a) / h).abs() < 1e-4, "{x}");
                // (far into the tails the bound absorbs the small difference: rounding)
                if (u - lo) / m > 1e-5 && (hi - u) / m > 1e-5 {
                    let back = soft_box_inverse(u, lo, hi, 0.0);
                    assert!((back - x).abs() < 1e-8 * x.abs().max(1.0), "{x} {back}");
                }
                x += 0.0137;
            }
            // the identity away from the edges, and a value on a bound maps to a finite point
            assert_eq!(soft_box(0.5 * (lo + hi), lo, hi), (0.5 * (lo + hi), 1.0));
            assert!(soft_box_inverse(lo, lo, hi, 0.0).is_finite());
            assert!(soft_box_inverse(hi, lo, hi, 0.0).is_finite());
            // a start on a bound is placed where the map's slope is START_DEPTH
            for b in [lo, hi] {
                let (_, du) = soft_box(soft_box_inverse(b, lo, hi, START_DEPTH), lo, hi);
                assert!((du - START_DEPTH).abs() < 1e-12, "{du}");
            }
        }
    }

    /// The Hessian of a problem's objective in its free coordinates at `z`, by central
    /// differences of the exact gradient.
    fn fd_hessian(pr: &MStepProblem<'_>, z: &[f64]) -> Mat<f64> {
        let grad = |z: &[f64]| pr.objective_of(&pr.decode(z), true).unwrap().1;
        let (nf, h) = (z.len(), 1e-5);
        let mut out = Mat::<f64>::zeros(nf, nf);
        for j in 0..nf {
            let (mut zp, mut zm) = (z.to_vec(), z.to_vec());
            zp[j] += h;
            zm[j] -= h;
            let (gp, gm) = (grad(&zp), grad(&zm));
            for i in 0..nf {
                out[(i, j)] = (gp[i] - gm[i]) / (2.0 * h);
            }
        }
        out
    }

    /// `a` and `b` agree entry by entry within `1e-6 √(|b_ii b_jj|)` (plus `1e-9` of the
    /// largest entry).
    fn assert_close(a: &Mat<f64>, b: &Mat<f64>, what: &str) {
        let n = b.nrows();
        let mut largest: f64 = 0.0;
        for i in 0..n {
            for j in 0..n {
                largest = largest.max(b[(i, j)].abs());
            }
        }
        for i in 0..n {
            for j in 0..n {
                let tol = 1e-6 * (b[(i, i)] * b[(j, j)]).abs().sqrt() + 1e-9 * largest;
                assert!(
                    (a[(i, j)] - b[(i, j)]).abs() <= tol,
                    "{what} ({i}, {j}): {} vs {}",
                    a[(i, j)],
                    b[(i, j)]
                );
            }
        }
    }

    /// The information of a preconditioned M-step ([`MStepProblem::information`]) is the
    /// objective's Hessian at statistics the model expects (`Σ = nK`, each block's `n_b K_b`),
    /// where the gradient vanishes: central differences of the exact gradient, without priors
    /// (their curvature is not in the information), with and without blocks, for a state with
    /// a fixed and two tied parameters and for one with every parameter free and distinct
    /// (each output's noise variance, each force's lengthscale). Cut to the first frames it is
    /// the Hessian of the segments cut to them (blocks merged by their cut length);
    /// conditioned on the first sample, the joint information less the Hessian of the first
    /// sample's objective alone.
    #[test]
    fn the_information_is_the_hessian_at_the_models_own_statistics() {
        let (tied, _, _) = setup();
        let params = LfmParams::from_flat(
            vec![2.0, 0.7],
            vec![1.5, 3.0],
            vec![0.7, -0.4, 1.1, 0.3],
            vec![0.8, 1.3],
        )
        .unwrap();
        let noise = NoiseVar::new(vec![0.01, 0.03]).unwrap();
        let mut free = LfmEmission::new(
            tied.sample_locations().to_vec(),
            FirstPoint::Condition,
            vec![LfmState::new(params, noise)],
        )
        .unwrap();
        free.noise_floor = 1e-8;
        for em in [&tied, &free] {
            let st = &em.states[0];
            let k = kyy(&st.params, &st.noise, &em.layout).unwrap();
            let d = em.n_outputs();
            let no_priors: Vec<Option<Prior>> = vec![None; em.coordinate_priors[0].len()];
            let z = em.to_free(0, st);
            let nf = z.len();
            let scaled = |m: usize, w: f64| Mat::<f64>::from_fn(m, m, |i, j| w * k[(i, j)]);
            let block = |frames: usize, weight: f64| BlockStats {
                rows: frames * d,
                weight,
                scatter: scaled(frames * d, weight),
            };
            let on = |frames: usize| Layout::grid(d, &em.chi[..frames]).unwrap();
            for with_blocks in [false, true] {
                let blocks: Vec<BlockStats> = if with_blocks {
                    vec![block(2, 3.0), block(4, 5.0)]
                } else {
                    Vec::new()
                };
                let n_full = 7.0;
                let n = n_full + blocks.iter().map(|b| b.weight).sum::<f64>();
                let scatter = scaled(k.nrows(), n_full);
                let what = format!("{nf} free, blocks {with_blocks}");
                let pr = MStepProblem {
                    blocks: &blocks,
                    leading: 0,
                    priors: &no_priors,
                    ..problem(em, n, &scatter)
                };
                let info = pr.information(&z, &em.layout).unwrap();
                let hess = fd_hessian(&pr, &z);
                assert_close(&info, &hess, &what);
                let gmax = pr
                    .eval(&z)
                    .unwrap()
                    .1
                    .iter()
                    .fold(0.0f64, |a, g| a.max(g.abs()));
                let hmax = (0..nf).fold(0.0f64, |a, i| a.max(hess[(i, i)]));
                assert!(
                    gmax < 1e-9 * hmax,
                    "{what}: gradient {gmax:e} at the model's statistics"
                );
                // cut to three frames: the full-length segments and the 4-frame block become
                // 3-frame segments, the 2-frame block stays one
                let three = on(3);
                let (cut_full, cut_blocks) = if with_blocks {
                    (n_full + 5.0, vec![block(2, 3.0)])
                } else {
                    (n_full, Vec::new())
                };
                let cut_scatter = scaled(3 * d, cut_full);
                let cut = MStepProblem {
                    layout: &three,
                    blocks: &cut_blocks,
                    leading: 0,
                    priors: &no_priors,
                    ..problem(em, n, &cut_scatter)
                };
                assert_close(
                    &pr.information(&z, &three).unwrap(),
                    &fd_hessian(&cut, &z),
                    &format!("{what}, cut to 3 frames"),
                );
                // conditioned on the first sample: less the first sample's own
                let conditioned = MStepProblem {
                    blocks: &blocks,
                    leading: d,
                    priors: &no_priors,
                    ..problem(em, n, &scatter)
                };
                let cond = conditioned.information(&z, &em.layout).unwrap();
                let one = on(1);
                let first_scatter = scaled(d, n);
                let first = MStepProblem {
                    layout: &one,
                    blocks: &[],
                    leading: 0,
                    priors: &no_priors,
                    ..problem(em, n, &first_scatter)
                };
                let first_hess = fd_hessian(&first, &z);
                let want = Mat::<f64>::from_fn(nf, nf, |i, j| hess[(i, j)] - first_hess[(i, j)]);
                assert_close(&cond, &want, &format!("{what}, conditioned"));
            }
        }
    }

    #[test]
    fn m_steps_move_only_the_free_parameters_and_improve_the_log_posterior() {
        for precondition in [Precondition::Never, Precondition::Always] {
            m_steps_move_only_the_free_parameters(precondition);
        }
    }

    fn m_steps_move_only_the_free_parameters(precondition: Precondition) {
        let (em, n, scatter) = setup();
        let mut em = em.with_m_step(MStepOptions {
            precondition,
            ..MStepOptions::default()
        });
        let stats = LfmStats {
            weights: vec![n],
            scatter: vec![scatter.clone()],
            blocks: vec![Vec::new()],
            start: vec![(0.0, vec![0.0; 2], vec![0.0; 2])],
        };
        let before = problem(&em, n, &scatter)
            .eval(&em.to_free(0, &em.states[0]))
            .unwrap()
            .0;
        if precondition == Precondition::Always {
            // the information factorises here, so the preconditioned path is the one tested
            assert!(
                problem(&em, n, &scatter)
                    .information_factor(&em.to_free(0, &em.states[0]), &em.layout)
                    .is_some()
            );
        }
        let MStep::Update(new) = em.m_step_state(0, &stats).unwrap() else {
            panic!("no improvement")
        };
        em.set_state(0, new.clone()).unwrap();
        assert_eq!(
            new, em.states[0],
            "an M-step result satisfies its constraints"
        );
        let p = &new.params;
        assert_eq!(p.sensitivity(0, 1), -0.4);
        assert_eq!(p.lengthscale()[0], p.lengthscale()[1]);
        assert_eq!(new.noise.as_slice()[0], new.noise.as_slice()[1]);
        assert_ne!(p.spring()[0], 2.0);
        let after = problem(&em, n, &scatter)
            .eval(&em.to_free(0, &em.states[0]))
            .unwrap()
            .0;
        assert!(
            after < before,
            "precondition {precondition:?}: {after} vs {before}"
        );
        // a state installed from elsewhere is moved onto the constraints
        let mut other = new.clone();
        other.params = LfmParams::from_flat(
            vec![2.0, 0.7],
            vec![1.5, 3.0],
            vec![0.7, 5.0, 1.1, 0.3],
            vec![0.5, 2.0],
        )
        .unwrap();
        em.set_state(0, other).unwrap();
        let p = &em.states[0].params;
        assert_eq!(p.sensitivity(0, 1), -0.4);
        assert!((p.lengthscale()[0] - 1.0).abs() < 1e-12, "geometric mean");
    }

    #[test]
    fn a_state_on_a_bound_moves_off_it_and_the_m_step_improves_on_its_exact_parameters() {
        // the data come from dampers 1.5 and 3 and springs 2 and 0.7 (`setup`); the state
        // starts with its first damper on the upper bound and its second spring on the lower
        // one, where the smooth box is flat: the start guard must let both move inwards
        let (mut em, n, scatter) = setup();
        let mut st = em.states[0].clone();
        st.params = LfmParams::from_flat(
            vec![2.0, PARAM_MIN],
            vec![PARAM_MAX, 3.0],
            vec![0.7, -0.4, 1.1, 0.3],
            vec![0.8, 0.8],
        )
        .unwrap();
        em.set_state(0, st.clone()).unwrap();
        let stats = LfmStats {
            weights: vec![n],
            scatter: vec![scatter.clone()],
            blocks: vec![Vec::new()],
            start: vec![(0.0, vec![0.0; 2], vec![0.0; 2])],
        };
        let exact = |em: &LfmEmission, s: &LfmState| {
            let theta = natural(s);
            let k = theta.len();
            problem(em, n, &scatter)
                .objective_of(
                    &Decoded {
                        theta,
                        chain: vec![0.0; k],
                    },
                    false,
                )
                .unwrap()
                .0
        };
        let before = exact(&em, &st);
        let MStep::Update(new) = em.m_step_state(0, &stats).unwrap() else {
            panic!("no improvement")
        };
        assert!(new.params.damper()[0] < 0.5 * PARAM_MAX, "{:?}", new.params);
        assert!(new.params.spring()[1] > 2.0 * PARAM_MIN, "{:?}", new.params);
        let after = exact(&em, &new);
        assert!(after < before, "{after} vs {before}");
    }

    #[test]
    fn tied_parameters_share_the_intersection_of_their_boxes() {
        // the two lengthscales are tied (`setup`); a user prior raises the second one's
        // lower bound to 0.9 (the first keeps the spacing, 0.5): both live in [0.9, 1e4]
        let (em, n, scatter) = setup();
        let mut priors = em.priors.clone();
        priors.push(Prior {
            parameter: "lengthscale[1]".parse().unwrap(),
            family: PriorFamily::LogNormal,
            location: 0.0,
            scale: 1.0,
            lower: Some(0.9),
            upper: None,
        });
        let mut em = em.with_priors(priors).unwrap();
        let boxes = coordinate_boxes(&em.maps[0], &em.coordinate_priors[0]);
        let (jl0, jl1) = (2 * 2 + 2 * 2, 2 * 2 + 2 * 2 + 1);
        assert_eq!(boxes[jl0], (0.9, PARAM_MAX));
        assert_eq!(boxes[jl1], (0.9, PARAM_MAX));
        // inside the edge both decode to one value, at or above 0.9
        let pr = problem(&em, n, &scatter);
        let mut z = em.to_free(0, &em.states[0]);
        z[7] = 0.9f64.ln() + 0.1;
        let dec = pr.decode(&z);
        assert_eq!(dec.theta[jl0], dec.theta[jl1]);
        let want = 0.9 * (0.5 * (-0.8f64).exp()).exp();
        assert!(
            (dec.theta[jl0] - want).abs() < 1e-12 * want,
            "{}",
            dec.theta[jl0]
        );
        // and an M-step's result is installed as it was evaluated (no projection moves it)
        let stats = LfmStats {
            weights: vec![n],
            scatter: vec![scatter.clone()],
            blocks: vec![Vec::new()],
            start: vec![(0.0, vec![0.0; 2], vec![0.0; 2])],
        };
        if let MStep::Update(new) = em.m_step_state(0, &stats).unwrap() {
            em.set_state(0, new.clone()).unwrap();
            assert_eq!(new, em.states[0]);
            assert!(new.params.lengthscale().iter().all(|&l| l >= 0.9));
        }
    }

    #[test]
    fn a_state_that_breaks_its_constraints_is_refused_with_the_parameter_named() {
        let (em, _, _) = setup();
        let state = em.states[0].clone();
        let c = Constraints {
            fixed: vec![Fixed {
                parameter: "states[0].damper[1]".parse().unwrap(),
                value: 2.0,
            }],
            tied: vec![],
        };
        let e = LfmEmission::new(em.chi.clone(), FirstPoint::Condition, vec![state])
            .unwrap()
            .with_constraints(c)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid constraint states[0].damper[1]: is 3 but the constraints make it 2"
        );
    }
}
