//! The two traits an emission model implements: [`Emission`] (evaluate and sample) and
//! [`LearnEmission`] (fit by generalised EM from sufficient statistics).

use std::borrow::Borrow;

use rand::Rng;

use crate::RowMatrix;

/// An emission model of `K` states: the distribution of a sequence's steps given the hidden
/// states.
///
/// A *sequence* ([`Emission::Sequence`]) is whatever the emission needs to evaluate all of its
/// steps; a *step* may depend on earlier observations of the same sequence (autoregressive
/// emissions), so the emission always sees the whole sequence. The likelihood of a sequence
/// given a state path `z` is `Π_n p(y_n | z_n, y_{<n})`; [`Emission::log_likelihoods`] fills
/// the `n_steps × K` matrix of `log p(y_n | z_n = k, y_{<n})`.
///
/// Implementations hold validated parameters; the methods never see an invalid model.
pub trait Emission: Send + Sync + Sized {
    /// One sequence, borrowed (e.g. `[Vec<f64>]`: one row per step).
    type Sequence: ?Sized + Sync;
    /// An owned sequence, as produced by sampling ([`Emission::assemble_sequence`]).
    type SequenceBuf: Borrow<Self::Sequence> + Send + Sync;
    /// One step's observation, as produced by [`Emission::sample`].
    type Observation: Send;
    /// The emission's own error type; the engine wraps it in
    /// [`HmmError::Emission`](crate::HmmError::Emission) together with the stage and the
    /// sequence or state concerned.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Number of hidden states `K`.
    fn n_states(&self) -> usize;

    /// Number of steps of `sequence` (`0` for a sequence too short to have a step; the engine
    /// reports it as [`HmmError::EmptySequence`](crate::HmmError::EmptySequence)).
    fn n_steps(&self, sequence: &Self::Sequence) -> usize;

    /// Fills `out`, an `n_steps × K` row-major matrix (row `n` = step `n`, column `k` =
    /// state), with `log p(y_n | z_n = k, y_{<n})`.
    ///
    /// Entries may be `−∞` (impossible under that state) but never NaN or `+∞`; the engine
    /// checks this.
    ///
    /// # Errors
    /// The emission's error when the sequence is malformed.
    fn log_likelihoods(
        &self,
        sequence: &Self::Sequence,
        out: &mut RowMatrix,
    ) -> Result<(), Self::Error>;

    /// Draws one observation given the state and the previous observation (`None` at the first
    /// step).
    ///
    /// # Errors
    /// The emission's error if it cannot sample (implementations with validated parameters
    /// usually cannot fail).
    fn sample<R: Rng + ?Sized>(
        &self,
        state: usize,
        previous: Option<&Self::Observation>,
        rng: &mut R,
    ) -> Result<Self::Observation, Self::Error>;

    /// Turns sampled observations (in step order) into a sequence that
    /// [`Emission::log_likelihoods`] accepts, with one step per observation.
    ///
    /// # Errors
    /// The emission's error if the observations cannot form a sequence.
    fn assemble_sequence(
        &self,
        observations: Vec<Self::Observation>,
    ) -> Result<Self::SequenceBuf, Self::Error>;

    /// Number of free parameters of the emission (used for AIC and BIC).
    fn n_free_params(&self) -> usize;
}

/// The outcome of one state's M-step.
#[derive(Debug, Clone, PartialEq)]
pub enum MStep<P> {
    /// Move to these parameters; they must not decrease the state's expected complete-data
    /// log-likelihood `Σ_n γ_n(k) log p(y_n | θ_k)` relative to the current parameters
    /// (generalised EM).
    Update(P),
    /// Keep the current parameters (e.g. the optimiser found no improving step).
    Keep,
    /// The state's optimiser failed (`reason` says how). `params`, if any, is the best point it
    /// evaluated that improves on the current parameters (installed like [`MStep::Update`]);
    /// the engine reports the failure in [`FitWarning::MStepSolverFailed`](crate::FitWarning).
    SolverFailed {
        /// An improving point found before the failure, if any.
        params: Option<P>,
        /// The solver's own description of the failure.
        reason: String,
    },
}

/// Learning an emission by (generalised) EM from posterior-weighted sufficient statistics.
///
/// The engine ([`BaumWelch`](crate::BaumWelch)) drives it as follows, for every iteration:
///
/// 1. **E-step**, sequences in parallel: for sequence `s`, the engine computes the emission
///    log-likelihood matrix and the posteriors `γ`, then calls
///    [`new_stats`](LearnEmission::new_stats) and [`accumulate`](LearnEmission::accumulate)
///    for that sequence alone. The per-sequence statistics are then merged **sequentially in
///    sequence order** with [`merge_stats`](LearnEmission::merge_stats), so that results do not
///    depend on the number of threads.
/// 2. **M-step**, states in parallel: for every state whose total responsibility
///    `N_k = Σ_s Σ_n γ_n(k)` reaches the engine's threshold
///    ([`BaumWelchParams::min_responsibility`](crate::BaumWelchParams::min_responsibility)),
///    [`m_step_state`](LearnEmission::m_step_state) is called with the current (old)
///    parameters in `self`; states below it are not called at all (they keep their
///    parameters and are reported as dead). The returned updates are then installed in state
///    order with [`set_state`](LearnEmission::set_state).
///
/// For EM to be monotone (`log p(Y)` non-decreasing), an [`MStep::Update`] must not decrease
/// `Σ_n γ_n(k) log p(y_n | θ_k)` computed from the statistics; return [`MStep::Keep`] when it
/// would. Anything the likelihood depends on besides the parameters (e.g. a jitter) must stay
/// fixed during a fit. The engine clones the model once per iteration, to return the model
/// before an M-step that decreased the objective.
pub trait LearnEmission: Emission + Clone {
    /// Options for [`initialize`](LearnEmission::initialize) (hyperparameters the emission
    /// needs besides the data, e.g. its dimension-independent settings).
    type InitOptions: Sync;
    /// Posterior-weighted sufficient statistics of all states.
    type Stats: Send + Sync;
    /// New parameters of one state, produced by the M-step.
    type StateParams: Send;

    /// Builds a `n_states`-state emission with plausible parameters for `sequences`,
    /// deterministically from `rng`.
    ///
    /// # Errors
    /// The emission's error if the data cannot support an initialisation.
    fn initialize<R: Rng + ?Sized>(
        options: &Self::InitOptions,
        sequences: &[&Self::Sequence],
        n_states: usize,
        rng: &mut R,
    ) -> Result<Self, Self::Error>;

    /// Empty (zero) statistics for the current model.
    fn new_stats(&self) -> Self::Stats;

    /// Adds one sequence's contribution, weighted by its posteriors `gamma`
    /// (`n_steps × K`, `gamma[(n, k)] = p(z_n = k | Y)`); `log_likelihoods` is the matrix the
    /// E-step computed with [`Emission::log_likelihoods`] for this sequence (same shape), passed
    /// so that it need not be recomputed.
    ///
    /// # Errors
    /// The emission's error when the sequence is malformed.
    fn accumulate(
        &self,
        stats: &mut Self::Stats,
        sequence: &Self::Sequence,
        gamma: &RowMatrix,
        log_likelihoods: &RowMatrix,
    ) -> Result<(), Self::Error>;

    /// Adds `part` into `total`. The engine calls it in sequence order.
    fn merge_stats(&self, total: &mut Self::Stats, part: Self::Stats);

    /// The M-step of state `state`: new parameters from the statistics, or [`MStep::Keep`].
    /// `self` holds the current (old) parameters. Called in parallel for different states.
    ///
    /// # Errors
    /// The emission's error if the optimisation fails irrecoverably.
    fn m_step_state(
        &self,
        state: usize,
        stats: &Self::Stats,
    ) -> Result<MStep<Self::StateParams>, Self::Error>;

    /// Installs new parameters of state `state` (from [`m_step_state`](Self::m_step_state)).
    ///
    /// # Errors
    /// The emission's error if the parameters are invalid.
    fn set_state(&mut self, state: usize, params: Self::StateParams) -> Result<(), Self::Error>;

    /// Called before the engine re-fits state `state` to other steps (a repair, see
    /// [`BaumWelch`](crate::BaumWelch), *Repairs*): an emission that keeps memory of the fit
    /// in progress per state (e.g. an optimiser's curvature) drops that state's here. The
    /// default does nothing.
    fn forget_state(&mut self, _state: usize) {}

    /// The current parameters of state `state`, in the form
    /// [`set_state`](Self::set_state) takes, if the emission can give them. A repair starts
    /// the collapsed state from a copy of the donor's parameters when it can (so its M-step
    /// can only explain the donor's worst steps better than the donor does); the default
    /// `None` makes it start from its own.
    fn state_params(&self, _state: usize) -> Option<Self::StateParams> {
        None
    }

    /// The log prior density of the emission's parameters, for MAP-EM: the engine maximises
    /// the log-likelihood plus this (and the Dirichlet term of
    /// [`BaumWelchParams::pseudo_count`](crate::BaumWelchParams::pseudo_count)), so each
    /// [`m_step_state`](Self::m_step_state) must improve its state's expected complete-data
    /// log-likelihood plus its part of this prior. The default 0 is maximum likelihood.
    fn log_prior(&self) -> f64 {
        0.0
    }
}
