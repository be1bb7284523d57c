//! Baum–Welch (generalised EM) over many sequences.

use std::borrow::Borrow;
use std::sync::atomic::{AtomicBool, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Exp1;
use rayon::prelude::*;

use crate::inference::Pairwise;
use crate::{EmissionStage, Hmm, HmmError, LearnEmission, MStep, RowMatrix, Setting};

/// Default [`BaumWelchParams::max_iter`].
pub const DEFAULT_MAX_ITER: usize = 100;
/// Default [`BaumWelchParams::tol`].
pub const DEFAULT_TOL: f64 = 1e-6;
/// Default [`BaumWelchParams::min_responsibility`].
pub const DEFAULT_MIN_RESPONSIBILITY: f64 = 1e-8;
/// Two restarts reached the same optimum ([`BaumWelchParams::max_init`]) when their final
/// objectives differ by at most this, relative: ten times the default convergence tolerance.
pub const CONFIRM_TOL: f64 = 1e-5;
/// Default [`BaumWelchParams::max_repairs`] (repairs are off by default:
/// [`BaumWelchParams::repair_share`] is 0).
pub const DEFAULT_MAX_REPAIRS: usize = 10;

/// Unvalidated settings of [`BaumWelch`]; [`BaumWelchParams::build`] validates them.
///
/// Defaults: `max_iter` = 100, `tol` = 1e-6, `pseudo_count` = 0, `n_init` = 1, `max_init` = 0
/// (no confirmation restarts), `seed` = 0, `min_responsibility` = 1e-8, `repair_share` = 0 (no
/// repairs), `max_repairs` = 10.
#[derive(Debug, Clone, PartialEq)]
pub struct BaumWelchParams {
    max_iter: usize,
    tol: f64,
    pseudo_count: f64,
    n_init: usize,
    max_init: usize,
    seed: u64,
    min_responsibility: f64,
    repair_share: f64,
    max_repairs: usize,
    split_trials: usize,
}

impl Default for BaumWelchParams {
    fn default() -> Self {
        BaumWelchParams {
            max_iter: DEFAULT_MAX_ITER,
            tol: DEFAULT_TOL,
            pseudo_count: 0.0,
            n_init: 1,
            max_init: 0,
            seed: 0,
            min_responsibility: DEFAULT_MIN_RESPONSIBILITY,
            repair_share: 0.0,
            max_repairs: DEFAULT_MAX_REPAIRS,
            split_trials: 0,
        }
    }
}

impl BaumWelchParams {
    /// The defaults.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Maximum number of M-steps. `0` only evaluates the starting model. Reaching it is not
    /// an error ([`Termination::MaxIterations`]).
    #[must_use]
    pub fn max_iter(mut self, max_iter: usize) -> Self {
        self.max_iter = max_iter;
        self
    }

    /// Relative tolerance: stop when `(L_i − L_{i−1}) / |L_{i−1}| < tol`, where `L` is the
    /// objective (`log p(Y)` plus the log prior of the pseudo-counts). Finite, `≥ 0`.
    #[must_use]
    pub fn tol(mut self, tol: f64) -> Self {
        self.tol = tol;
        self
    }

    /// Dirichlet pseudo-count `c ≥ 0` added to the expected counts of `π` and of every row of
    /// `A` (a MAP estimate under a symmetric Dirichlet prior of concentration `c + 1`).
    /// It is added only to entries that are positive in the current model, so structural zeros
    /// stay zero; the log prior is then `c (Σ_{π_k>0} log π_k + Σ_{A_jk>0} log A_jk)`.
    #[must_use]
    pub fn pseudo_count(mut self, pseudo_count: f64) -> Self {
        self.pseudo_count = pseudo_count;
        self
    }

    /// Number of restarts of [`BaumWelch::fit_from_data`] (`≥ 1`); the best final objective
    /// is kept. Ignored by [`BaumWelch::fit`].
    #[must_use]
    pub fn n_init(mut self, n_init: usize) -> Self {
        self.n_init = n_init;
        self
    }

    /// Confirmation restarts of [`BaumWelch::fit_from_data`]: when no other restart reached
    /// the best final objective (within [`CONFIRM_TOL`] relative), run `n_init` more, and so
    /// on until one does or `max_init` restarts have run in all. Restart `r` is the same
    /// whichever batch it runs in (its own seed stream), so the result is that of the first
    /// `n` restarts of a plain fit, `n` the number run. `0` or at most `n_init`: off (the
    /// default).
    #[must_use]
    pub fn max_init(mut self, max_init: usize) -> Self {
        self.max_init = max_init;
        self
    }

    /// Seed of the initialisations of [`BaumWelch::fit_from_data`]: restart `r` uses a
    /// [`ChaCha8Rng`] seeded from `seed` on stream `r`.
    #[must_use]
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// A state whose total responsibility `N_k = Σ_s Σ_n γ_n(k)` is below this (or a row of
    /// `A` whose expected number of transitions `Σ_k Σ_n ξ_n(j, k)` is) keeps its parameters
    /// (its row) and is reported in [`FitReport::warnings`]. Finite, `≥ 0`.
    #[must_use]
    pub fn min_responsibility(mut self, min_responsibility: f64) -> Self {
        self.min_responsibility = min_responsibility;
        self
    }

    /// Repairs of collapsed states: when EM converges with a state whose total responsibility
    /// `N_k` is below `repair_share · N / K` (`N` steps in all, `K` states; `1/K` of the steps
    /// is an even share), that state is re-seeded and EM goes on, the other collapsed states
    /// re-seeded one per iteration after it — see [`BaumWelch`], *Repairs*. In `[0, 1)`;
    /// `0` (the default) turns repairs off.
    #[must_use]
    pub fn repair_share(mut self, repair_share: f64) -> Self {
        self.repair_share = repair_share;
        self
    }

    /// At most this many repairs per restart (default 10); a state still collapsed when they
    /// are spent stays as it is (and [`RestartSummary::state_weights`] shows it).
    #[must_use]
    pub fn max_repairs(mut self, max_repairs: usize) -> Self {
        self.max_repairs = max_repairs;
        self
    }

    /// Split trials: when EM has converged with every state in use, re-seed the least-used
    /// state from the worst-explained half of the largest one's steps (the re-seeding of a
    /// repair), let EM converge again, and keep the result only if the objective rose —
    /// otherwise go back to the converged model. At most this many rejected trials per restart
    /// (default 0: none); an accepted trial does not use one up. See [`BaumWelch`],
    /// *Split trials*.
    #[must_use]
    pub fn split_trials(mut self, split_trials: usize) -> Self {
        self.split_trials = split_trials;
        self
    }

    /// Validates the settings.
    ///
    /// # Errors
    /// [`HmmError::InvalidSetting`] naming the first setting out of range.
    pub fn build(self) -> Result<BaumWelch, HmmError> {
        let check = |setting, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(HmmError::InvalidSetting { setting, value })
            }
        };
        check(Setting::Tolerance, self.tol)?;
        check(Setting::PseudoCount, self.pseudo_count)?;
        check(Setting::MinResponsibility, self.min_responsibility)?;
        if !(self.repair_share >= 0.0 && self.repair_share < 1.0) {
            return Err(HmmError::InvalidSetting {
                setting: Setting::RepairShare,
                value: self.repair_share,
            });
        }
        if self.n_init == 0 {
            return Err(HmmError::InvalidSetting {
                setting: Setting::Restarts,
                value: 0.0,
            });
        }
        Ok(BaumWelch { params: self })
    }
}

/// Validated Baum–Welch settings; runs the fits. Build with [`BaumWelchParams`].
///
/// # Algorithm
/// Every iteration is one M-step followed by one E-step, so the returned model is always the
/// last one evaluated and [`FitReport::log_likelihood`] is its exact `log p(Y)`:
///
/// 1. E-step (sequences in parallel, reduced in sequence order): forward–backward on every
///    sequence; `log p(Y) = Σ_s log p(Y_s)`, `G_k = Σ_s γ^s_0(k)`,
///    `X_jk = Σ_s Σ_n ξ^s_n(j, k)`, `N_k = Σ_s Σ_n γ^s_n(k)` and the emission's statistics.
/// 2. M-step: `π_k ∝ G_k + c`, `A_jk ∝ X_jk + c` (on positive entries, see
///    [`BaumWelchParams::pseudo_count`]); rows with `Σ_k X_jk` below the threshold keep their
///    old values; emission states with `N_k` at or above the threshold get
///    [`LearnEmission::m_step_state`] (in parallel), the others keep their parameters.
///
/// Each block (π, each row of A, each emission state) is maximised or left unchanged, so the
/// objective `log p(Y) + log prior` never decreases (generalised EM) — between repairs.
///
/// # Repairs
/// With [`BaumWelchParams::repair_share`] `> 0`, when EM has converged with a state that has
/// collapsed (the one with the smallest `N_k` first), it re-seeds that state and goes on; a
/// state that is small early in a fit is left to grow by itself. After a repair, the next
/// state still collapsed (one not re-seeded in this chain) is re-seeded right after the
/// following M-step, without waiting for EM to converge again, until none is left: a fit with
/// many states can end its first convergence with several unused at once, and repairing them
/// one convergence at a time cost most of its iterations. Each repair:
///
/// 1. The *donor* is the largest other state (largest `N_k`; ties to the lower index).
/// 2. The steps whose most probable state (largest `γ_n(k)`) is the donor are ranked by the
///    donor's own log-density of them, and the worst-explained half (rounded up) is taken.
/// 3. The collapsed state's emission is fitted to those steps alone: it starts from a copy of
///    the donor's parameters ([`LearnEmission::state_params`]; from its own where the
///    emission cannot give them), [`LearnEmission::forget_state`] drops any memory of its
///    earlier fit, and [`LearnEmission::m_step_state`] runs on statistics that weigh those
///    steps 1 and every other step 0. Started from the donor, the M-step can only explain
///    them better than the donor does.
/// 4. It takes half of the donor's probability of being entered: `π` and every column of
///    `A` move half of the donor's entry to the repaired state, whose row of `A` becomes a copy
///    of the donor's.
///
/// A repair trades objective now for a used state, so the objective may drop at a repair
/// (recorded in [`Repair`]); EM is monotone from there on, and convergence is declared only
/// with no state collapsed or no repairs left (or when `max_iter` comes first). A donor with fewer than two steps, or a
/// state the M-step cannot move, makes the repair fail (recorded, [`Repair::moved`] false).
#[derive(Debug, Clone, PartialEq)]
pub struct BaumWelch {
    params: BaumWelchParams,
}

/// How a fit ended. Reaching the iteration limit is a normal outcome, not an error.
///
/// [`Display`](std::fmt::Display) and [`Termination::name`] give the one name used in every
/// report (`converged`, `max-iter`, `stopped`, `objective-decreased`, `m-step-failed`,
/// `screened`);
/// [`FromStr`](std::str::FromStr) reads it back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Termination {
    /// The relative improvement of the objective fell below the tolerance (an improvement
    /// that is not positive, down to a relative decrease of `1e-9`, counts as converged).
    Converged,
    /// `max_iter` M-steps were done.
    MaxIterations,
    /// The observer asked to stop ([`FitControl`]); the model is the last one evaluated.
    Stopped,
    /// The objective fell by more than `1e-9` relative after an M-step; the model before that
    /// M-step is returned (it is the best one evaluated).
    ObjectiveDecreased,
    /// In one iteration every state's M-step solver failed without an improving point, so
    /// the emission could not move.
    MStepFailed,
    /// A restart of a fit that screens its restarts (variable-length fits) was left after the
    /// screening iterations because another restart had the higher objective.
    Screened,
}

impl Termination {
    /// Every termination, in declaration order.
    pub const ALL: [Termination; 6] = [
        Termination::Converged,
        Termination::MaxIterations,
        Termination::Stopped,
        Termination::ObjectiveDecreased,
        Termination::MStepFailed,
        Termination::Screened,
    ];

    /// The name used in reports and files.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Termination::Converged => "converged",
            Termination::MaxIterations => "max-iter",
            Termination::Stopped => "stopped",
            Termination::ObjectiveDecreased => "objective-decreased",
            Termination::MStepFailed => "m-step-failed",
            Termination::Screened => "screened",
        }
    }
}

impl std::fmt::Display for Termination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Termination {
    type Err = String;
    /// Reads a [`Termination::name`]; `max_iter` (the spelling of early model files) is
    /// accepted for [`Termination::MaxIterations`].
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max_iter" {
            return Ok(Termination::MaxIterations);
        }
        Termination::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Termination::ALL.iter().map(|t| t.name()).collect();
                format!(
                    "unknown termination {s:?}: expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// What an observer returns after each evaluation: whether the fit goes on.
///
/// Implemented for `()` (always go on: `|_| {}` is a valid observer), for
/// [`ControlFlow<()>`](std::ops::ControlFlow) (`Break` stops) and for `bool` (`false` stops).
/// A stopped fit is not an error: it returns the models evaluated so far with
/// [`Termination::Stopped`].
pub trait FitControl {
    /// `true` to stop the fit.
    fn stop(self) -> bool;
}

impl FitControl for () {
    fn stop(self) -> bool {
        false
    }
}

impl FitControl for std::ops::ControlFlow<()> {
    fn stop(self) -> bool {
        self.is_break()
    }
}

impl FitControl for bool {
    fn stop(self) -> bool {
        !self
    }
}

/// Something worth knowing about a fit that did not stop it.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum FitWarning {
    /// State `state` had total responsibility `responsibility` below the threshold in the
    /// E-step before M-step `iteration` and kept its emission parameters.
    DeadState {
        /// The M-step (1-based).
        iteration: usize,
        /// The state.
        state: usize,
        /// Its total responsibility `N_k`.
        responsibility: f64,
    },
    /// Row `row` of `A` had an expected transition count below the threshold and was kept.
    DeadTransitionRow {
        /// The M-step (1-based).
        iteration: usize,
        /// The row.
        row: usize,
        /// Its expected number of transitions `Σ_k X_jk`.
        responsibility: f64,
    },
    /// The M-step solver of `state` failed at M-step `iteration` (`reason`); `moved` says
    /// whether an improving point found before the failure was installed.
    MStepSolverFailed {
        /// The M-step (1-based).
        iteration: usize,
        /// The state.
        state: usize,
        /// Whether the state's parameters changed anyway.
        moved: bool,
        /// The solver's description.
        reason: String,
    },
    /// The objective decreased by more than `1e-9` relative after M-step `iteration` (this
    /// points at an emission whose M-step does not respect generalised EM); the fit ended
    /// with [`Termination::ObjectiveDecreased`] and the model before the M-step.
    ObjectiveDecreased {
        /// The M-step (1-based).
        iteration: usize,
        /// The objective before.
        previous: f64,
        /// The objective after.
        current: f64,
    },
}

/// Progress passed to the observer after every evaluation of the objective.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct Progress {
    /// Restart index (0-based).
    pub restart: usize,
    /// Number of M-steps done so far (0 for the starting model).
    pub iteration: usize,
    /// `log p(Y)` of the current model.
    pub log_likelihood: f64,
    /// `log p(Y)` plus the log prior (equal to `log_likelihood` without pseudo-count).
    pub objective: f64,
    /// `(L_i − L_{i−1}) / |L_{i−1}|` of the objective, `None` at iteration 0.
    pub relative_improvement: Option<f64>,
}

/// Summary of one restart.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct RestartSummary {
    /// How it ended.
    pub termination: Termination,
    /// M-steps done.
    pub iterations: usize,
    /// Final objective.
    pub objective: f64,
    /// `N_k`, the expected number of steps of every state under the final model.
    pub state_weights: Vec<f64>,
    /// Repairs done (see [`BaumWelch`], *Repairs*), accepted split trials included.
    pub repairs: Vec<Repair>,
    /// Split trials tried and rejected (the restart went back to its converged model).
    pub rejected_splits: usize,
    /// The share of training steps whose Viterbi state equals the kept restart's after the
    /// best relabelling ([`agreement`](crate::agreement); 1 for the kept restart): how stable
    /// the answer is across restarts.
    pub agreement: f64,
}

/// One repair of a collapsed state (see [`BaumWelch`], *Repairs*).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct Repair {
    /// Done before M-step `iteration` (1-based).
    pub iteration: usize,
    /// The collapsed state.
    pub state: usize,
    /// Its total responsibility `N_k` before the repair.
    pub responsibility: f64,
    /// The state whose worst-explained steps it was fitted to.
    pub donor: usize,
    /// Number of those steps.
    pub steps: usize,
    /// Whether the state's emission parameters changed.
    pub moved: bool,
    /// The objective before and after the repair.
    pub objective_before: f64,
    /// See `objective_before`.
    pub objective_after: f64,
    /// Whether this was an accepted split trial ([`BaumWelchParams::split_trials`]) rather
    /// than the repair of a collapsed state; `objective_after` is then the objective right
    /// after the re-seeding, and the trial was kept because EM then converged higher.
    pub split: bool,
}

/// The report of a fit (of the kept restart, except [`FitReport::restarts`]).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct FitReport {
    /// How the fit ended.
    pub termination: Termination,
    /// Number of M-steps done.
    pub iterations: usize,
    /// `log p(Y)` of the returned model.
    pub log_likelihood: f64,
    /// Log prior of the returned model: the Dirichlet term of the pseudo-count plus the
    /// emission's [`LearnEmission::log_prior`] (0 for maximum likelihood).
    pub log_prior: f64,
    /// `log p(Y)` after each M-step; entry 0 is the starting model (`iterations + 1` entries).
    pub history: Vec<f64>,
    /// The objective (`log p(Y)` + log prior) after each M-step, like `history`.
    pub objective_history: Vec<f64>,
    /// Warnings, in the order they arose.
    pub warnings: Vec<FitWarning>,
    /// Repairs of the kept restart (see [`BaumWelch`], *Repairs*); `history` is
    /// non-decreasing between them.
    pub repairs: Vec<Repair>,
    /// Index of the kept restart.
    pub restart: usize,
    /// One summary per restart, in order.
    pub restarts: Vec<RestartSummary>,
    /// How many restarts reached the kept restart's objective (within [`CONFIRM_TOL`]
    /// relative; 1: no other did, so another seed may well give another answer). See
    /// [`BaumWelchParams::max_init`].
    pub best_reached: usize,
    /// Free parameters of the model ([`Hmm::n_free_params`]).
    pub n_free_params: usize,
    /// Number of observations (steps, summed over sequences).
    pub n_observations: usize,
    /// [`Hmm::aic`] of the returned model.
    pub aic: f64,
    /// [`Hmm::bic`] of the returned model.
    pub bic: f64,
}

/// The M-step outcome of one state (`None`: dead, not called).
type StateUpdate<E> =
    Option<Result<MStep<<E as LearnEmission>::StateParams>, <E as crate::Emission>::Error>>;

/// Expected counts of one E-step.
struct Counts<S> {
    log_likelihood: f64,
    n_observations: usize,
    gamma0: Vec<f64>,
    xi: Vec<f64>,
    n: Vec<f64>,
    emission: S,
}

struct Run<E> {
    model: Hmm<E>,
    termination: Termination,
    history: Vec<f64>,
    objective_history: Vec<f64>,
    warnings: Vec<FitWarning>,
    repairs: Vec<Repair>,
    rejected_splits: usize,
    state_weights: Vec<f64>,
    log_prior: f64,
    n_observations: usize,
}

/// A converged restart saved before a split trial, to go back to if the trial does not pay.
struct Snapshot<E> {
    model: Hmm<E>,
    objective: f64,
    log_prior: f64,
    history: usize,
    repairs: usize,
    warnings: usize,
}

impl<E> Run<E> {
    fn objective(&self) -> f64 {
        *self
            .objective_history
            .last()
            .expect("at least the starting model")
    }
}

/// How many of the final `objectives` reach the best one: within [`CONFIRM_TOL`] relative to
/// each (what [`FitReport::best_reached`] counts; for restarts run outside the engine).
pub fn reaching_best(objectives: &[f64]) -> usize {
    let best = objectives.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    objectives
        .iter()
        .filter(|&&o| relative(best, o) <= CONFIRM_TOL)
        .count()
}

/// Relative change, safe for a zero denominator.
fn relative(new: f64, old: f64) -> f64 {
    (new - old) / old.abs().max(f64::MIN_POSITIVE)
}

impl BaumWelch {
    /// The settings.
    #[must_use]
    pub fn params(&self) -> &BaumWelchParams {
        &self.params
    }

    /// Fits starting from `model` (one run; `n_init` and `seed` are not used).
    ///
    /// `sequences` may have different lengths; `observer` is called after every evaluation
    /// (pass `|_| {}` for none).
    ///
    /// # Errors
    /// [`HmmError::NoSequences`]; any error of the E-step ([`HmmError::EmptySequence`],
    /// [`HmmError::ImpossibleObservation`], …, naming the sequence) or of the emission
    /// ([`HmmError::Emission`]). Hitting `max_iter` is not an error.
    pub fn fit<E, Q, F, C>(
        &self,
        model: Hmm<E>,
        sequences: &[Q],
        mut observer: F,
    ) -> Result<(Hmm<E>, FitReport), HmmError>
    where
        E: LearnEmission,
        Q: Borrow<E::Sequence> + Sync,
        F: FnMut(&Progress) -> C,
        C: FitControl,
    {
        let seqs: Vec<&E::Sequence> = sequences.iter().map(Borrow::borrow).collect();
        if seqs.is_empty() {
            return Err(HmmError::NoSequences);
        }
        let mut observe = |p: &Progress| observer(p).stop();
        let run = self.run(model, &seqs, 0, &mut observe)?;
        Self::finish(vec![run], 0, &seqs)
    }

    /// Fits from `n_init` seeded initialisations and keeps the best final objective (ties to
    /// the earliest restart).
    ///
    /// Restart `r` draws, from a [`ChaCha8Rng`] seeded with `seed` on stream `r`: the emission
    /// ([`LearnEmission::initialize`] with `options`), then `A`, whose row `j` is
    /// `0.5·e_j + 0.5·d_j` with `d_j ~ Dirichlet(1, …, 1)`; `π` is uniform.
    ///
    /// The restarts run in parallel on the current rayon pool (started in order); the result
    /// does not depend on the number of threads. `observer` is called on the calling thread
    /// only, with the progress of the restarts interleaved as they report it
    /// ([`Progress::restart`] says which), and not after it asked to stop. Called from outside
    /// the pool (the usual case), each restart waits for the observer's answer, so the restart
    /// that reported ends at once ([`Termination::Stopped`]), the other running ones at their
    /// next evaluation, and later ones do not start. Called from a worker of the pool (e.g.
    /// inside `ThreadPool::install`), the caller helps run the restarts, progress is relayed
    /// without waiting, and a stop reaches the restarts a little later (a fast restart may do
    /// a few more iterations first). Either way a stopped fit depends on timing; one that is not
    /// stopped does not.
    /// Each restart's Viterbi agreement with the kept one is in
    /// [`RestartSummary::agreement`]. With [`BaumWelchParams::max_init`], batches of `n_init`
    /// restarts run until two reach the best objective or `max_init` have run.
    ///
    /// # Errors
    /// As [`BaumWelch::fit`], plus [`HmmError::NoStates`] for `n_states = 0` and
    /// [`HmmError::Emission`] (stage [`EmissionStage::Initialize`]).
    pub fn fit_from_data<E, Q, F, C>(
        &self,
        options: &E::InitOptions,
        n_states: usize,
        sequences: &[Q],
        mut observer: F,
    ) -> Result<(Hmm<E>, FitReport), HmmError>
    where
        E: LearnEmission,
        Q: Borrow<E::Sequence> + Sync,
        F: FnMut(&Progress) -> C,
        C: FitControl,
    {
        if n_states == 0 {
            return Err(HmmError::NoStates);
        }
        let seqs: Vec<&E::Sequence> = sequences.iter().map(Borrow::borrow).collect();
        if seqs.is_empty() {
            return Err(HmmError::NoSequences);
        }
        let n_init = self.params.n_init;
        let max_init = self.params.max_init.max(n_init);
        let stop = AtomicBool::new(false);
        let mut runs: Vec<Run<E>> = Vec::with_capacity(n_init);
        // batches of n_init restarts until the best objective is confirmed (max_init)
        let mut next = 0;
        'batches: while next < max_init {
            let batch = next..(next + n_init).min(max_init);
            next = batch.end;
            for slot in self.run_batch(options, n_states, &seqs, batch, &stop, &mut observer) {
                match slot {
                    Some(Ok(run)) => runs.push(run),
                    Some(Err(e)) => return Err(e),
                    // not started after a stop: the restarts before it are the fit
                    None => break 'batches,
                }
            }
            if stop.load(Ordering::Relaxed) || Self::reached_best(&runs) >= 2 {
                break;
            }
        }
        if runs.is_empty() {
            // stopped before any restart ran (an observer that stops at once): run the first
            // so that there is a model to return
            runs.push(self.restart(options, n_states, &seqs, 0, &mut |_| true)?);
        }
        // Strictly better replaces: ties go to the earliest restart.
        let best = (1..runs.len()).fold(0, |b, i| {
            if runs[i].objective() > runs[b].objective() {
                i
            } else {
                b
            }
        });
        Self::finish(runs, best, &seqs)
    }

    /// How many restarts reached the best final objective ([`CONFIRM_TOL`]).
    fn reached_best<E>(runs: &[Run<E>]) -> usize {
        reaching_best(&runs.iter().map(Run::objective).collect::<Vec<_>>())
    }

    /// Runs the restarts `batch` in parallel on the current thread pool, started in order,
    /// each deterministic given its stream; their progress comes to this thread, which alone
    /// calls the observer ([`crate::relay::run`]). A stop (`stop`, also set by a restart that
    /// fails) ends every restart at its next evaluation and keeps the ones not yet started
    /// from starting (`None`).
    fn run_batch<E, F, C>(
        &self,
        options: &E::InitOptions,
        n_states: usize,
        seqs: &[&E::Sequence],
        batch: std::ops::Range<usize>,
        stop: &AtomicBool,
        observer: &mut F,
    ) -> Vec<Option<Result<Run<E>, HmmError>>>
    where
        E: LearnEmission,
        F: FnMut(&Progress) -> C,
        C: FitControl,
    {
        let first = batch.start;
        crate::relay::run(
            batch.len(),
            stop,
            &mut |p: &Progress| observer(p).stop(),
            |i, report| {
                let result = self.restart(options, n_states, seqs, first + i, report);
                if result.is_err() {
                    stop.store(true, Ordering::Relaxed);
                }
                result
            },
        )
    }

    /// Restart `r`: its initialisation (see [`BaumWelch::fit_from_data`]) and its run.
    fn restart<E: LearnEmission>(
        &self,
        options: &E::InitOptions,
        n_states: usize,
        seqs: &[&E::Sequence],
        r: usize,
        observer: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<Run<E>, HmmError> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.params.seed);
        rng.set_stream(r as u64);
        let emission = E::initialize(options, seqs, n_states, &mut rng)
            .map_err(|e| HmmError::emission(EmissionStage::Initialize, e))?;
        let transition = random_transition(n_states, &mut rng);
        let initial = vec![1.0 / n_states as f64; n_states];
        let model = Hmm::new(initial, transition, emission)?;
        self.run(model, seqs, r, observer)
    }

    fn finish<E: LearnEmission>(
        runs: Vec<Run<E>>,
        best: usize,
        seqs: &[&E::Sequence],
    ) -> Result<(Hmm<E>, FitReport), HmmError> {
        // every restart's Viterbi paths on the training data, concatenated
        let paths = |model: &Hmm<E>| -> Result<Vec<usize>, HmmError> {
            let per: Vec<Result<Vec<usize>, HmmError>> = seqs
                .par_iter()
                .map(|&q| model.viterbi(q).map(|v| v.states))
                .collect();
            Ok(per.into_iter().collect::<Result<Vec<_>, _>>()?.concat())
        };
        let kept = paths(&runs[best].model)?;
        let mut restarts = Vec::with_capacity(runs.len());
        for (i, r) in runs.iter().enumerate() {
            let agreement = if i == best || runs.len() == 1 {
                1.0
            } else {
                crate::agreement(&kept, &paths(&r.model)?).unwrap_or(1.0)
            };
            restarts.push(RestartSummary {
                termination: r.termination,
                iterations: r.history.len() - 1,
                objective: r.objective(),
                state_weights: r.state_weights.clone(),
                repairs: r.repairs.clone(),
                rejected_splits: r.rejected_splits,
                agreement,
            });
        }
        let best_reached = Self::reached_best(&runs);
        let stopped = runs.iter().any(|r| r.termination == Termination::Stopped);
        let run = runs.into_iter().nth(best).expect("best is a valid restart");
        let log_likelihood = *run.history.last().expect("at least the starting model");
        let report = FitReport {
            // a stop ends the whole fit, whichever restart is kept
            termination: if stopped {
                Termination::Stopped
            } else {
                run.termination
            },
            iterations: run.history.len() - 1,
            log_likelihood,
            log_prior: run.log_prior,
            history: run.history,
            objective_history: run.objective_history,
            warnings: run.warnings,
            repairs: run.repairs,
            restart: best,
            restarts,
            best_reached,
            n_free_params: run.model.n_free_params(),
            n_observations: run.n_observations,
            aic: run.model.aic(log_likelihood),
            bic: run.model.bic(log_likelihood, run.n_observations),
        };
        Ok((run.model, report))
    }

    fn run<E: LearnEmission>(
        &self,
        mut model: Hmm<E>,
        seqs: &[&E::Sequence],
        restart: usize,
        observer: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<Run<E>, HmmError> {
        let mut counts = e_step(&model, seqs)?;
        let mut log_prior = self.log_prior(&model);
        let mut objective = counts.log_likelihood + log_prior;
        let mut history = vec![counts.log_likelihood];
        let mut objective_history = vec![objective];
        let mut warnings = Vec::new();
        let mut repairs: Vec<Repair> = Vec::new();
        let mut pending_repair = None;
        // states re-seeded in the current chain of repairs of collapsed states (see
        // *Repairs*: after one, the next collapsed state is repaired at once)
        let mut chain: Vec<usize> = Vec::new();
        let mut trial: Option<Snapshot<E>> = None;
        let mut rejected_splits = 0;
        let stop = observer(&Progress {
            restart,
            iteration: 0,
            log_likelihood: counts.log_likelihood,
            objective,
            relative_improvement: None,
        });
        let mut termination = if stop {
            Termination::Stopped
        } else {
            Termination::MaxIterations
        };
        let mut iteration = 0;
        while termination == Termination::MaxIterations && iteration < self.params.max_iter {
            iteration += 1;
            let repaired_now = pending_repair.is_some();
            if let Some(state) = pending_repair.take() {
                if trial.is_none() {
                    chain.push(state);
                }
                let (repaired, repair) =
                    self.repair(model, seqs, &counts, state, iteration, objective)?;
                model = repaired;
                counts = e_step(&model, seqs)?;
                log_prior = self.log_prior(&model);
                objective = counts.log_likelihood + log_prior;
                repairs.push(Repair {
                    objective_after: objective,
                    split: trial.is_some(),
                    ..repair
                });
            }
            let previous = model.clone();
            let (next, stuck) = self.m_step(model, &counts, iteration, &mut warnings)?;
            model = next;
            let new_counts = e_step(&model, seqs)?;
            let new_log_prior = self.log_prior(&model);
            let new_objective = new_counts.log_likelihood + new_log_prior;
            let rel = relative(new_objective, objective);
            if rel < -1e-9 {
                warnings.push(FitWarning::ObjectiveDecreased {
                    iteration,
                    previous: objective,
                    current: new_objective,
                });
                // keep the better model evaluated before this M-step
                model = previous;
                termination = Termination::ObjectiveDecreased;
                break;
            }
            counts = new_counts;
            log_prior = new_log_prior;
            objective = new_objective;
            history.push(counts.log_likelihood);
            objective_history.push(objective);
            let stop = observer(&Progress {
                restart,
                iteration,
                log_likelihood: counts.log_likelihood,
                objective,
                relative_improvement: Some(rel),
            });
            let collapsed_repairs = repairs.iter().filter(|r| !r.split).count();
            let chained = if repaired_now && !chain.is_empty() && trial.is_none() {
                self.collapsed_except(&counts.n, &chain)
                    .filter(|_| collapsed_repairs < self.params.max_repairs)
            } else {
                None
            };
            if chained.is_none() {
                chain.clear();
            }
            if stop {
                termination = Termination::Stopped;
            } else if stuck {
                termination = Termination::MStepFailed;
            } else if chained.is_some() {
                pending_repair = chained;
            } else if rel < self.params.tol || rel <= 0.0 {
                // converged; with a collapsed state and repairs left, repair it and go on
                pending_repair = self
                    .collapsed(&counts.n)
                    .filter(|_| collapsed_repairs < self.params.max_repairs);
                if pending_repair.is_none() {
                    // a split trial that has converged is judged; then perhaps another
                    if let Some(t) = trial.take()
                        && !self.improves(objective, t.objective)
                    {
                        rejected_splits += 1;
                        model = t.model;
                        counts = e_step(&model, seqs)?;
                        (objective, log_prior) = (t.objective, t.log_prior);
                        history.truncate(t.history);
                        objective_history.truncate(t.history);
                        repairs.truncate(t.repairs);
                        warnings.truncate(t.warnings);
                    }
                    if rejected_splits < self.params.split_trials && model.n_states() > 1 {
                        // the least-used state first; after a rejection the next one
                        let mut order: Vec<usize> = (0..counts.n.len()).collect();
                        order.sort_by(|&a, &b| counts.n[a].total_cmp(&counts.n[b]));
                        let smallest = order[rejected_splits % (order.len() - 1)];
                        trial = Some(Snapshot {
                            model: model.clone(),
                            objective,
                            log_prior,
                            history: history.len(),
                            repairs: repairs.len(),
                            warnings: warnings.len(),
                        });
                        pending_repair = Some(smallest);
                    } else {
                        termination = Termination::Converged;
                    }
                }
            }
        }
        // a trial cut short (iteration limit, stop, failure) is kept only if it already pays
        if let Some(t) = trial.take()
            && !self.improves(objective, t.objective)
        {
            rejected_splits += 1;
            model = t.model;
            counts = e_step(&model, seqs)?;
            log_prior = t.log_prior;
            history.truncate(t.history);
            objective_history.truncate(t.history);
            repairs.truncate(t.repairs);
            warnings.truncate(t.warnings);
            if termination != Termination::Stopped {
                termination = Termination::Converged;
            }
        }
        Ok(Run {
            model,
            termination,
            history,
            objective_history,
            warnings,
            repairs,
            rejected_splits,
            state_weights: counts.n,
            log_prior,
            n_observations: counts.n_observations,
        })
    }

    /// Whether a split trial's objective `new` beats the converged `old` by more than the
    /// convergence tolerance.
    fn improves(&self, new: f64, old: f64) -> bool {
        relative(new, old) > self.params.tol.max(1e-12)
    }

    /// The collapsed state with the smallest `N_k`, if any (see
    /// [`BaumWelchParams::repair_share`]).
    fn collapsed(&self, n: &[f64]) -> Option<usize> {
        self.collapsed_except(n, &[])
    }

    /// [`Self::collapsed`] among the states not in `except`.
    fn collapsed_except(&self, n: &[f64], except: &[usize]) -> Option<usize> {
        let share = self.params.repair_share;
        if share <= 0.0 || n.len() < 2 {
            return None;
        }
        let limit = share * n.iter().sum::<f64>() / n.len() as f64;
        (0..n.len())
            .filter(|&k| n[k] < limit && !except.contains(&k))
            .min_by(|&a, &b| n[a].total_cmp(&n[b]))
    }

    /// Re-seeds `state` (see [`BaumWelch`], *Repairs*); the returned record's
    /// `objective_after` is filled in by the caller.
    fn repair<E: LearnEmission>(
        &self,
        model: Hmm<E>,
        seqs: &[&E::Sequence],
        counts: &Counts<E::Stats>,
        state: usize,
        iteration: usize,
        objective: f64,
    ) -> Result<(Hmm<E>, Repair), HmmError> {
        let k = model.n_states();
        let donor = (0..k)
            .filter(|&j| j != state)
            .fold(None, |best: Option<usize>, j| match best {
                Some(b) if counts.n[b] >= counts.n[j] => Some(b),
                _ => Some(j),
            })
            .expect("at least two states");
        let mut record = Repair {
            iteration,
            state,
            responsibility: counts.n[state],
            donor,
            steps: 0,
            moved: false,
            objective_before: objective,
            objective_after: objective,
            split: false,
        };
        let per_sequence: Vec<Result<(RowMatrix, RowMatrix), HmmError>> = seqs
            .par_iter()
            .enumerate()
            .map(|(i, &seq)| {
                let lb = model.emission_matrix(seq, i)?;
                let post = model.posteriors_of_matrix(&lb, Pairwise::None, i)?;
                Ok((lb, post.gamma))
            })
            .collect();
        let per_sequence = per_sequence.into_iter().collect::<Result<Vec<_>, _>>()?;
        // (donor's log-density, sequence, step) of the donor's steps, worst first
        let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
        for (i, (lb, gamma)) in per_sequence.iter().enumerate() {
            for (n, row) in gamma.iter_rows().enumerate() {
                let top = (0..k).fold(0, |b, j| if row[j] > row[b] { j } else { b });
                if top == donor {
                    candidates.push((lb.row(n)[donor], i, n));
                }
            }
        }
        if candidates.len() < 2 {
            return Ok((model, record));
        }
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
        candidates.truncate(candidates.len().div_ceil(2));
        candidates.sort_by_key(|c| (c.1, c.2));
        record.steps = candidates.len();
        let (mut initial, mut transition, mut emission) = model.into_parts();
        // start from the donor's parameters (statistics are accumulated by the model whose
        // M-step uses them, so the copy comes first)
        let mut copied = false;
        let original = emission.state_params(state);
        if let Some(p) = emission.state_params(donor) {
            emission
                .set_state(state, p)
                .map_err(|e| HmmError::emission(EmissionStage::SetState { state }, e))?;
            copied = true;
        }
        emission.forget_state(state);
        let mut stats = emission.new_stats();
        let mut c = 0;
        for (i, (lb, _)) in per_sequence.iter().enumerate() {
            if c == candidates.len() || candidates[c].1 != i {
                continue;
            }
            let mut weights = RowMatrix::zeros(lb.rows(), k);
            while c < candidates.len() && candidates[c].1 == i {
                weights.row_mut(candidates[c].2)[state] = 1.0;
                c += 1;
            }
            // the copied state's column changed: the emission sees the current model's matrix
            let fresh;
            let lb_now = if copied {
                let mut m = RowMatrix::zeros(lb.rows(), k);
                emission.log_likelihoods(seqs[i], &mut m).map_err(|e| {
                    HmmError::emission(EmissionStage::LogLikelihoods { sequence: i }, e)
                })?;
                fresh = m;
                &fresh
            } else {
                lb
            };
            emission
                .accumulate(&mut stats, seqs[i], &weights, lb_now)
                .map_err(|e| HmmError::emission(EmissionStage::Accumulate { sequence: i }, e))?;
        }
        let params = match emission
            .m_step_state(state, &stats)
            .map_err(|e| HmmError::emission(EmissionStage::MStep { state }, e))?
        {
            MStep::Update(p)
            | MStep::SolverFailed {
                params: Some(p), ..
            } => Some(p),
            MStep::Keep | MStep::SolverFailed { params: None, .. } => None,
        };
        // a copy of the donor that its M-step did not move would stay the donor's twin
        record.moved = params.is_some();
        if let Some(p) = params {
            emission
                .set_state(state, p)
                .map_err(|e| HmmError::emission(EmissionStage::SetState { state }, e))?;
        } else if let Some(o) = original.filter(|_| copied) {
            emission
                .set_state(state, o)
                .map_err(|e| HmmError::emission(EmissionStage::SetState { state }, e))?;
        }
        if record.moved {
            let half = 0.5 * initial[donor];
            initial[donor] -= half;
            initial[state] += half;
            for j in 0..k {
                let row = transition.row_mut(j);
                let half = 0.5 * row[donor];
                row[donor] -= half;
                row[state] += half;
            }
            let donor_row = transition.row(donor).to_vec();
            transition.row_mut(state).copy_from_slice(&donor_row);
        }
        Ok((
            Hmm::from_parts_unchecked(initial, transition, emission),
            record,
        ))
    }

    /// `c (Σ_{π_k>0} log π_k + Σ_{A_jk>0} log A_jk)` plus the emission's
    /// [`LearnEmission::log_prior`].
    fn log_prior<E: LearnEmission>(&self, model: &Hmm<E>) -> f64 {
        let c = self.params.pseudo_count;
        let emission = model.emission().log_prior();
        if c == 0.0 {
            return emission;
        }
        let pos_log = |p: &f64| if *p > 0.0 { p.ln() } else { 0.0 };
        let s: f64 = model.initial_probs().iter().map(pos_log).sum::<f64>()
            + model
                .transition_matrix()
                .as_slice()
                .iter()
                .map(pos_log)
                .sum::<f64>();
        c * s + emission
    }

    fn m_step<E: LearnEmission>(
        &self,
        model: Hmm<E>,
        counts: &Counts<E::Stats>,
        iteration: usize,
        warnings: &mut Vec<FitWarning>,
    ) -> Result<(Hmm<E>, bool), HmmError> {
        let c = self.params.pseudo_count;
        let threshold = self.params.min_responsibility;
        let (old_initial, old_transition, mut emission) = model.into_parts();
        let k = old_initial.len();

        let initial = normalised(&old_initial, &counts.gamma0, c).unwrap_or(old_initial);

        let mut transition = old_transition.clone();
        for j in 0..k {
            let xi_row = &counts.xi[j * k..(j + 1) * k];
            let total: f64 = xi_row.iter().sum();
            if total < threshold || total == 0.0 {
                warnings.push(FitWarning::DeadTransitionRow {
                    iteration,
                    row: j,
                    responsibility: total,
                });
                continue;
            }
            if let Some(row) = normalised(old_transition.row(j), xi_row, c) {
                transition.row_mut(j).copy_from_slice(&row);
            }
        }

        let live: Vec<bool> = counts
            .n
            .iter()
            .map(|&n| n >= threshold && n > 0.0)
            .collect();
        for (state, (&alive, &n)) in live.iter().zip(&counts.n).enumerate() {
            if !alive {
                warnings.push(FitWarning::DeadState {
                    iteration,
                    state,
                    responsibility: n,
                });
            }
        }
        let updates: Vec<StateUpdate<E>> = {
            let em = &emission;
            (0..k)
                .into_par_iter()
                .map(|state| live[state].then(|| em.m_step_state(state, &counts.emission)))
                .collect()
        };
        // `stuck`: at least one live state, and every live state's solver failed unmoved
        let mut stuck = live.iter().any(|&l| l);
        for (state, update) in updates.into_iter().enumerate() {
            let install = match update {
                None => None,
                Some(Ok(MStep::Keep)) => {
                    stuck = false;
                    None
                }
                Some(Ok(MStep::Update(p))) => {
                    stuck = false;
                    Some(p)
                }
                Some(Ok(MStep::SolverFailed { params, reason })) => {
                    warnings.push(FitWarning::MStepSolverFailed {
                        iteration,
                        state,
                        moved: params.is_some(),
                        reason,
                    });
                    if params.is_some() {
                        stuck = false;
                    }
                    params
                }
                Some(Err(e)) => return Err(HmmError::emission(EmissionStage::MStep { state }, e)),
            };
            if let Some(p) = install {
                emission
                    .set_state(state, p)
                    .map_err(|e| HmmError::emission(EmissionStage::SetState { state }, e))?;
            }
        }
        Ok((
            Hmm::from_parts_unchecked(initial, transition, emission),
            stuck,
        ))
    }
}

/// `p_k ∝ counts_k + c` on the support of `old` (zeros stay zero); `None` if the total is 0.
fn normalised(old: &[f64], counts: &[f64], c: f64) -> Option<Vec<f64>> {
    let mut new: Vec<f64> = old
        .iter()
        .zip(counts)
        .map(|(&o, &x)| if o > 0.0 { x + c } else { 0.0 })
        .collect();
    let total: f64 = new.iter().sum();
    if total <= 0.0 || !total.is_finite() {
        return None;
    }
    for v in &mut new {
        *v /= total;
    }
    Some(new)
}

/// Row `j` = `0.5 e_j + 0.5 Dirichlet(1, …, 1)`.
fn random_transition<R: Rng + ?Sized>(k: usize, rng: &mut R) -> RowMatrix {
    let mut a = RowMatrix::zeros(k, k);
    for j in 0..k {
        let row = a.row_mut(j);
        for v in row.iter_mut() {
            *v = rng.sample::<f64, _>(Exp1);
        }
        let s: f64 = row.iter().sum();
        for v in row.iter_mut() {
            *v = 0.5 * *v / s;
        }
        row[j] += 0.5;
    }
    a
}

fn e_step<E: LearnEmission>(
    model: &Hmm<E>,
    seqs: &[&E::Sequence],
) -> Result<Counts<E::Stats>, HmmError> {
    let k = model.n_states();
    let em = model.emission();
    let parts: Vec<Result<Counts<E::Stats>, HmmError>> = seqs
        .par_iter()
        .enumerate()
        .map(|(i, &seq)| {
            let lb = model.emission_matrix(seq, i)?;
            let post = model.posteriors_of_matrix(&lb, Pairwise::Summed, i)?;
            let mut stats = em.new_stats();
            em.accumulate(&mut stats, seq, &post.gamma, &lb)
                .map_err(|e| HmmError::emission(EmissionStage::Accumulate { sequence: i }, e))?;
            let mut n = vec![0.0; k];
            for row in post.gamma.iter_rows() {
                for (nk, &g) in n.iter_mut().zip(row) {
                    *nk += g;
                }
            }
            Ok(Counts {
                log_likelihood: post.log_likelihood,
                n_observations: lb.rows(),
                gamma0: post.gamma.row(0).to_vec(),
                xi: post.xi_sum.expect("summed xi was asked for").into_vec(),
                n,
                emission: stats,
            })
        })
        .collect();
    // Ordered reduction: independent of the number of threads.
    let mut parts = parts.into_iter();
    let mut total = parts.next().expect("at least one sequence")?;
    for part in parts {
        let part = part?;
        total.log_likelihood += part.log_likelihood;
        total.n_observations += part.n_observations;
        let add = |a: &mut [f64], b: &[f64]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        add(&mut total.gamma0, &part.gamma0);
        add(&mut total.xi, &part.xi);
        add(&mut total.n, &part.n);
        em.merge_stats(&mut total.emission, part.emission);
    }
    Ok(total)
}
