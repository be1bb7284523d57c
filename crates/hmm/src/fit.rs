//! Baum–Welch (generalised EM) over many sequences.

use std::borrow::Borrow;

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

/// Unvalidated settings of [`BaumWelch`]; [`BaumWelchParams::build`] validates them.
///
/// Defaults: `max_iter` = 100, `tol` = 1e-6, `pseudo_count` = 0, `n_init` = 1, `seed` = 0,
/// `min_responsibility` = 1e-8.
#[derive(Debug, Clone, PartialEq)]
pub struct BaumWelchParams {
    max_iter: usize,
    tol: f64,
    pseudo_count: f64,
    n_init: usize,
    seed: u64,
    min_responsibility: f64,
}

impl Default for BaumWelchParams {
    fn default() -> Self {
        BaumWelchParams {
            max_iter: DEFAULT_MAX_ITER,
            tol: DEFAULT_TOL,
            pseudo_count: 0.0,
            n_init: 1,
            seed: 0,
            min_responsibility: DEFAULT_MIN_RESPONSIBILITY,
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
/// objective `log p(Y) + log prior` never decreases (generalised EM).
#[derive(Debug, Clone, PartialEq)]
pub struct BaumWelch {
    params: BaumWelchParams,
}

/// How a fit ended. Reaching the iteration limit is a normal outcome, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Termination {
    /// The relative improvement fell below the tolerance (or was not positive).
    Converged,
    /// `max_iter` M-steps were done.
    MaxIterations,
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
    /// The objective decreased by more than `1e-9` relative after M-step `iteration` (this
    /// points at an emission whose M-step does not respect generalised EM).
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
    /// Log prior of the returned model (0 without pseudo-count).
    pub log_prior: f64,
    /// `log p(Y)` after each M-step; entry 0 is the starting model (`iterations + 1` entries).
    pub history: Vec<f64>,
    /// The objective (`log p(Y)` + log prior) after each M-step, like `history`.
    pub objective_history: Vec<f64>,
    /// Warnings, in the order they arose.
    pub warnings: Vec<FitWarning>,
    /// Index of the kept restart.
    pub restart: usize,
    /// One summary per restart, in order.
    pub restarts: Vec<RestartSummary>,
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
    log_prior: f64,
    n_observations: usize,
}

impl<E> Run<E> {
    fn objective(&self) -> f64 {
        *self
            .objective_history
            .last()
            .expect("at least the starting model")
    }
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
    pub fn fit<E, Q, F>(
        &self,
        model: Hmm<E>,
        sequences: &[Q],
        mut observer: F,
    ) -> Result<(Hmm<E>, FitReport), HmmError>
    where
        E: LearnEmission,
        Q: Borrow<E::Sequence> + Sync,
        F: FnMut(&Progress),
    {
        let seqs: Vec<&E::Sequence> = sequences.iter().map(Borrow::borrow).collect();
        if seqs.is_empty() {
            return Err(HmmError::NoSequences);
        }
        let run = self.run(model, &seqs, 0, &mut observer)?;
        Ok(Self::finish(vec![run], 0))
    }

    /// Fits from `n_init` seeded initialisations and keeps the best final objective (ties to
    /// the earliest restart).
    ///
    /// Restart `r` draws, from a [`ChaCha8Rng`] seeded with `seed` on stream `r`: the emission
    /// ([`LearnEmission::initialize`] with `options`), then `A`, whose row `j` is
    /// `0.5·e_j + 0.5·d_j` with `d_j ~ Dirichlet(1, …, 1)`; `π` is uniform.
    ///
    /// # Errors
    /// As [`BaumWelch::fit`], plus [`HmmError::NoStates`] for `n_states = 0` and
    /// [`HmmError::Emission`] (stage [`EmissionStage::Initialize`]).
    pub fn fit_from_data<E, Q, F>(
        &self,
        options: &E::InitOptions,
        n_states: usize,
        sequences: &[Q],
        mut observer: F,
    ) -> Result<(Hmm<E>, FitReport), HmmError>
    where
        E: LearnEmission,
        Q: Borrow<E::Sequence> + Sync,
        F: FnMut(&Progress),
    {
        if n_states == 0 {
            return Err(HmmError::NoStates);
        }
        let seqs: Vec<&E::Sequence> = sequences.iter().map(Borrow::borrow).collect();
        if seqs.is_empty() {
            return Err(HmmError::NoSequences);
        }
        let mut runs: Vec<Run<E>> = Vec::with_capacity(self.params.n_init);
        for r in 0..self.params.n_init {
            let mut rng = ChaCha8Rng::seed_from_u64(self.params.seed);
            rng.set_stream(r as u64);
            let emission = E::initialize(options, &seqs, n_states, &mut rng)
                .map_err(|e| HmmError::emission(EmissionStage::Initialize, e))?;
            let transition = random_transition(n_states, &mut rng);
            let initial = vec![1.0 / n_states as f64; n_states];
            let model = Hmm::new(initial, transition, emission)?;
            runs.push(self.run(model, &seqs, r, &mut observer)?);
        }
        // Strictly better replaces: ties go to the earliest restart.
        let best = (1..runs.len()).fold(0, |b, i| {
            if runs[i].objective() > runs[b].objective() {
                i
            } else {
                b
            }
        });
        Ok(Self::finish(runs, best))
    }

    fn finish<E: LearnEmission>(runs: Vec<Run<E>>, best: usize) -> (Hmm<E>, FitReport) {
        let restarts = runs
            .iter()
            .map(|r| RestartSummary {
                termination: r.termination,
                iterations: r.history.len() - 1,
                objective: r.objective(),
            })
            .collect();
        let run = runs.into_iter().nth(best).expect("best is a valid restart");
        let log_likelihood = *run.history.last().expect("at least the starting model");
        let report = FitReport {
            termination: run.termination,
            iterations: run.history.len() - 1,
            log_likelihood,
            log_prior: run.log_prior,
            history: run.history,
            objective_history: run.objective_history,
            warnings: run.warnings,
            restart: best,
            restarts,
            n_free_params: run.model.n_free_params(),
            n_observations: run.n_observations,
            aic: run.model.aic(log_likelihood),
            bic: run.model.bic(log_likelihood, run.n_observations),
        };
        (run.model, report)
    }

    fn run<E: LearnEmission>(
        &self,
        mut model: Hmm<E>,
        seqs: &[&E::Sequence],
        restart: usize,
        observer: &mut dyn FnMut(&Progress),
    ) -> Result<Run<E>, HmmError> {
        let mut counts = e_step(&model, seqs)?;
        let mut log_prior = self.log_prior(&model);
        let mut objective = counts.log_likelihood + log_prior;
        let mut history = vec![counts.log_likelihood];
        let mut objective_history = vec![objective];
        let mut warnings = Vec::new();
        observer(&Progress {
            restart,
            iteration: 0,
            log_likelihood: counts.log_likelihood,
            objective,
            relative_improvement: None,
        });
        let mut termination = Termination::MaxIterations;
        for iteration in 1..=self.params.max_iter {
            model = self.m_step(model, &counts, iteration, &mut warnings)?;
            counts = e_step(&model, seqs)?;
            log_prior = self.log_prior(&model);
            let new_objective = counts.log_likelihood + log_prior;
            let rel = relative(new_objective, objective);
            if rel < -1e-9 {
                warnings.push(FitWarning::ObjectiveDecreased {
                    iteration,
                    previous: objective,
                    current: new_objective,
                });
            }
            objective = new_objective;
            history.push(counts.log_likelihood);
            objective_history.push(objective);
            observer(&Progress {
                restart,
                iteration,
                log_likelihood: counts.log_likelihood,
                objective,
                relative_improvement: Some(rel),
            });
            if rel < self.params.tol || rel <= 0.0 {
                termination = Termination::Converged;
                break;
            }
        }
        Ok(Run {
            model,
            termination,
            history,
            objective_history,
            warnings,
            log_prior,
            n_observations: counts.n_observations,
        })
    }

    /// `c (Σ_{π_k>0} log π_k + Σ_{A_jk>0} log A_jk)`.
    fn log_prior<E: LearnEmission>(&self, model: &Hmm<E>) -> f64 {
        let c = self.params.pseudo_count;
        if c == 0.0 {
            return 0.0;
        }
        let pos_log = |p: &f64| if *p > 0.0 { p.ln() } else { 0.0 };
        let s: f64 = model.initial_probs().iter().map(pos_log).sum::<f64>()
            + model
                .transition_matrix()
                .as_slice()
                .iter()
                .map(pos_log)
                .sum::<f64>();
        c * s
    }

    fn m_step<E: LearnEmission>(
        &self,
        model: Hmm<E>,
        counts: &Counts<E::Stats>,
        iteration: usize,
        warnings: &mut Vec<FitWarning>,
    ) -> Result<Hmm<E>, HmmError> {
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
        for (state, update) in updates.into_iter().enumerate() {
            match update {
                None | Some(Ok(MStep::Keep)) => {}
                Some(Ok(MStep::Update(p))) => emission
                    .set_state(state, p)
                    .map_err(|e| HmmError::emission(EmissionStage::SetState { state }, e))?,
                Some(Err(e)) => return Err(HmmError::emission(EmissionStage::MStep { state }, e)),
            }
        }
        Ok(Hmm::from_parts_unchecked(initial, transition, emission))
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
