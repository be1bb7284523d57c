//! The hidden Markov model `Hmm<E>`: validated initial probabilities, transition matrix and an
//! emission.

use std::borrow::Borrow;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::inference::{
    Pairwise, Posteriors, Transitions, ViterbiPath, check_log_emission, forward_backward_unchecked,
    log_likelihood_unchecked, viterbi_unchecked,
};
use crate::{Emission, EmissionStage, HmmError, Operand, RowMatrix};

/// Tolerance on the sums of `π` and of the rows of `A`.
pub const STOCHASTIC_TOLERANCE: f64 = 1e-9;

/// A hidden Markov model with `K` states: initial probabilities `π` (length `K`), transition
/// matrix `A` (`K × K`, row `j` = from-state `j`, `A_jk = p(z_{n+1} = k | z_n = j)`) and an
/// emission `E`.
///
/// Constructed only through [`Hmm::new`], which validates; zero entries in `π` or `A` are
/// valid (e.g. left-to-right models) and stay zero under EM.
#[derive(Debug, Clone, PartialEq)]
pub struct Hmm<E> {
    initial: Vec<f64>,
    transition: RowMatrix,
    log_initial: Vec<f64>,
    log_transition: RowMatrix,
    emission: E,
}

/// A sampled sequence and its hidden state path.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample<S> {
    /// The state of every step.
    pub states: Vec<usize>,
    /// The observations, as a sequence (one step per state).
    pub sequence: S,
}

/// Validates `π` and `A` against each other and the emission's number of states.
fn validate(initial: &[f64], transition: &RowMatrix, n_emission: usize) -> Result<(), HmmError> {
    let k = initial.len();
    if k == 0 {
        return Err(HmmError::NoStates);
    }
    if transition.rows() != transition.cols() {
        return Err(HmmError::NotSquare {
            rows: transition.rows(),
            cols: transition.cols(),
        });
    }
    if transition.rows() != k {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::TransitionMatrix,
            expected: k,
            found: transition.rows(),
        });
    }
    if n_emission != k {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::Emission,
            expected: k,
            found: n_emission,
        });
    }
    for (state, &value) in initial.iter().enumerate() {
        if !(0.0..=1.0).contains(&value) {
            return Err(HmmError::InvalidInitialProbability { state, value });
        }
    }
    let sum: f64 = initial.iter().sum();
    if (sum - 1.0).abs() > STOCHASTIC_TOLERANCE {
        return Err(HmmError::InitialNotStochastic { sum });
    }
    for (row, r) in transition.iter_rows().enumerate() {
        for (column, &value) in r.iter().enumerate() {
            if !(0.0..=1.0).contains(&value) {
                return Err(HmmError::InvalidTransitionProbability { row, column, value });
            }
        }
        let sum: f64 = r.iter().sum();
        if (sum - 1.0).abs() > STOCHASTIC_TOLERANCE {
            return Err(HmmError::TransitionRowNotStochastic { row, sum });
        }
    }
    Ok(())
}

/// Draws an index from the probabilities `p` (entries `≥ 0`, summing to 1 up to rounding);
/// zero-probability entries are never drawn.
pub(crate) fn draw_categorical<R: Rng + ?Sized>(p: &[f64], rng: &mut R) -> usize {
    let u: f64 = rng.random();
    let mut cum = 0.0;
    let mut last_positive = 0;
    for (i, &pi) in p.iter().enumerate() {
        if pi > 0.0 {
            cum += pi;
            last_positive = i;
            if u < cum {
                return i;
            }
        }
    }
    last_positive
}

impl<E: Emission> Hmm<E> {
    /// A model from `π` (length `K`), `A` (`K × K`) and an emission with `K` states.
    ///
    /// # Errors
    /// - [`HmmError::NoStates`] if `K = 0`;
    /// - [`HmmError::NotSquare`], [`HmmError::StateCountMismatch`] on inconsistent shapes;
    /// - [`HmmError::InvalidInitialProbability`], [`HmmError::InvalidTransitionProbability`]
    ///   for an entry that is NaN, infinite, negative or above 1;
    /// - [`HmmError::InitialNotStochastic`], [`HmmError::TransitionRowNotStochastic`] (naming
    ///   the row) if a sum differs from 1 by more than [`STOCHASTIC_TOLERANCE`].
    pub fn new(initial: Vec<f64>, transition: RowMatrix, emission: E) -> Result<Self, HmmError> {
        validate(&initial, &transition, emission.n_states())?;
        Ok(Self::from_parts_unchecked(initial, transition, emission))
    }

    /// Builds without validation (for EM updates, which are stochastic by construction).
    pub(crate) fn from_parts_unchecked(
        initial: Vec<f64>,
        transition: RowMatrix,
        emission: E,
    ) -> Self {
        let log_initial = initial.iter().map(|p| p.ln()).collect();
        let log_transition = transition.map(f64::ln);
        Hmm {
            initial,
            transition,
            log_initial,
            log_transition,
            emission,
        }
    }

    /// Number of states `K`.
    #[must_use]
    pub fn n_states(&self) -> usize {
        self.initial.len()
    }

    /// Initial probabilities `π` (length `K`).
    #[must_use]
    pub fn initial_probs(&self) -> &[f64] {
        &self.initial
    }

    /// Transition matrix `A` (`K × K`, row-major, row = from-state).
    #[must_use]
    pub fn transition_matrix(&self) -> &RowMatrix {
        &self.transition
    }

    /// `log π` (zero entries are `−∞`).
    #[must_use]
    pub fn log_initial_probs(&self) -> &[f64] {
        &self.log_initial
    }

    /// `log A` (zero entries are `−∞`).
    #[must_use]
    pub fn log_transition_matrix(&self) -> &RowMatrix {
        &self.log_transition
    }

    /// The emission.
    #[must_use]
    pub fn emission(&self) -> &E {
        &self.emission
    }

    /// Replaces the emission (keeping `π` and `A`).
    ///
    /// # Errors
    /// [`HmmError::StateCountMismatch`] if its number of states differs.
    pub fn with_emission(self, emission: E) -> Result<Self, HmmError> {
        Hmm::new(self.initial, self.transition, emission)
    }

    /// Splits the model into `(π, A, emission)`.
    #[must_use]
    pub fn into_parts(self) -> (Vec<f64>, RowMatrix, E) {
        (self.initial, self.transition, self.emission)
    }

    /// The emission log-likelihood matrix of a sequence (`n_steps × K`), checked.
    ///
    /// # Errors
    /// [`HmmError::EmptySequence`], [`HmmError::Emission`] (stage
    /// [`EmissionStage::LogLikelihoods`]) or [`HmmError::NonFiniteLogLikelihood`].
    pub fn log_likelihoods(&self, sequence: &E::Sequence) -> Result<RowMatrix, HmmError> {
        self.emission_matrix(sequence, 0)
    }

    pub(crate) fn emission_matrix(
        &self,
        sequence: &E::Sequence,
        index: usize,
    ) -> Result<RowMatrix, HmmError> {
        let t = self.emission.n_steps(sequence);
        if t == 0 {
            return Err(HmmError::EmptySequence { sequence: index });
        }
        let k = self.n_states();
        let mut m = RowMatrix::zeros(t, k);
        self.emission
            .log_likelihoods(sequence, &mut m)
            .map_err(|e| {
                HmmError::emission(EmissionStage::LogLikelihoods { sequence: index }, e)
            })?;
        if m.cols() != k {
            return Err(HmmError::StateCountMismatch {
                operand: Operand::EmissionLogLikelihoods,
                expected: k,
                found: m.cols(),
            });
        }
        if m.rows() != t {
            return Err(HmmError::MatrixDataLength {
                rows: t,
                cols: k,
                expected: t * k,
                found: m.as_slice().len(),
            });
        }
        check_log_emission(&m).map_err(|e| e.in_sequence(index))?;
        Ok(m)
    }

    fn transitions(&self) -> Transitions<'_> {
        Transitions {
            a: self.transition.as_slice(),
            log_a: self.log_transition.as_slice(),
        }
    }

    /// Forward–backward on a checked emission matrix (sequence `index` for errors).
    pub(crate) fn posteriors_of_matrix(
        &self,
        log_emission: &RowMatrix,
        pairwise: Pairwise,
        index: usize,
    ) -> Result<Posteriors, HmmError> {
        forward_backward_unchecked(
            &self.log_initial,
            self.transitions(),
            log_emission,
            pairwise,
        )
        .map_err(|e| e.in_sequence(index))
    }

    /// `log p(Y)` of one sequence.
    ///
    /// # Errors
    /// As [`Hmm::log_likelihoods`], and [`HmmError::ImpossibleObservation`] if `p(Y) = 0`.
    pub fn score(&self, sequence: &E::Sequence) -> Result<f64, HmmError> {
        self.score_indexed(sequence, 0)
    }

    /// `log p(y_n | y_0, …, y_{n−1})` of every step of one sequence (see
    /// [`step_log_likelihoods`](crate::inference::step_log_likelihoods)); they sum to
    /// [`Hmm::score`].
    ///
    /// # Errors
    /// As [`Hmm::score`].
    pub fn step_scores(&self, sequence: &E::Sequence) -> Result<Vec<f64>, HmmError> {
        let m = self.emission_matrix(sequence, 0)?;
        crate::inference::step_log_likelihoods_unchecked(&self.log_initial, self.transitions(), &m)
    }

    fn score_indexed(&self, sequence: &E::Sequence, index: usize) -> Result<f64, HmmError> {
        let m = self.emission_matrix(sequence, index)?;
        log_likelihood_unchecked(&self.log_initial, self.transitions(), &m)
            .map_err(|e| e.in_sequence(index))
    }

    /// `log p(Y_s)` of each sequence, computed in parallel, in input order.
    ///
    /// # Errors
    /// As [`Hmm::score`], naming the first failing sequence in input order.
    pub fn score_sequences<Q>(&self, sequences: &[Q]) -> Result<Vec<f64>, HmmError>
    where
        Q: Borrow<E::Sequence> + Sync,
    {
        sequences
            .par_iter()
            .enumerate()
            .map(|(i, s)| self.score_indexed(s.borrow(), i))
            .collect::<Vec<_>>()
            .into_iter()
            .collect()
    }

    /// Forward–backward posteriors of one sequence (see
    /// [`forward_backward`](crate::forward_backward)).
    ///
    /// # Errors
    /// As [`Hmm::score`].
    pub fn posteriors(
        &self,
        sequence: &E::Sequence,
        pairwise: Pairwise,
    ) -> Result<Posteriors, HmmError> {
        let m = self.emission_matrix(sequence, 0)?;
        self.posteriors_of_matrix(&m, pairwise, 0)
    }

    /// The Viterbi path of one sequence (ties to the lowest state index, see
    /// [`viterbi`](crate::viterbi)).
    ///
    /// # Errors
    /// As [`Hmm::score`].
    pub fn viterbi(&self, sequence: &E::Sequence) -> Result<ViterbiPath, HmmError> {
        let m = self.emission_matrix(sequence, 0)?;
        viterbi_unchecked(&self.log_initial, self.log_transition.as_slice(), &m)
    }

    /// Samples a state path of `n_steps` steps: `z_0 ~ π`, `z_n ~ A[z_{n−1}]`.
    pub fn sample_states<R: Rng + ?Sized>(&self, n_steps: usize, rng: &mut R) -> Vec<usize> {
        let mut states = Vec::with_capacity(n_steps);
        if n_steps == 0 {
            return states;
        }
        let mut z = draw_categorical(&self.initial, rng);
        states.push(z);
        for _ in 1..n_steps {
            z = draw_categorical(self.transition.row(z), rng);
            states.push(z);
        }
        states
    }

    /// Samples a state path and observations (each drawn given its state and the previous
    /// observation), assembled into a sequence by the emission.
    ///
    /// # Errors
    /// [`HmmError::Emission`] (stage [`EmissionStage::Sample`]) if the emission fails.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        n_steps: usize,
        rng: &mut R,
    ) -> Result<Sample<E::SequenceBuf>, HmmError> {
        let states = self.sample_states(n_steps, rng);
        let mut observations: Vec<E::Observation> = Vec::with_capacity(n_steps);
        let wrap = |e| HmmError::emission(EmissionStage::Sample, e);
        for &z in &states {
            let obs = self
                .emission
                .sample(z, observations.last(), rng)
                .map_err(wrap)?;
            observations.push(obs);
        }
        let sequence = self
            .emission
            .assemble_sequence(observations)
            .map_err(wrap)?;
        Ok(Sample { states, sequence })
    }

    /// [`Hmm::sample`] with a [`ChaCha8Rng`] seeded from `seed`.
    ///
    /// # Errors
    /// As [`Hmm::sample`].
    pub fn sample_seeded(
        &self,
        n_steps: usize,
        seed: u64,
    ) -> Result<Sample<E::SequenceBuf>, HmmError> {
        self.sample(n_steps, &mut ChaCha8Rng::seed_from_u64(seed))
    }

    /// Number of free parameters: the emission's plus `K − 1` for `π` plus `K(K − 1)` for
    /// `A`. Zero entries of `π` and `A` are counted like any other (as hmmlearn does).
    #[must_use]
    pub fn n_free_params(&self) -> usize {
        let k = self.n_states();
        self.emission.n_free_params() + (k - 1) + k * (k - 1)
    }

    /// Akaike's information criterion `2p − 2 log L` with `p` = [`Hmm::n_free_params`].
    #[must_use]
    pub fn aic(&self, log_likelihood: f64) -> f64 {
        2.0 * self.n_free_params() as f64 - 2.0 * log_likelihood
    }

    /// The Bayesian information criterion `p log n − 2 log L` with `p` =
    /// [`Hmm::n_free_params`] and `n` the number of observations (steps, summed over
    /// sequences).
    #[must_use]
    pub fn bic(&self, log_likelihood: f64, n_observations: usize) -> f64 {
        self.n_free_params() as f64 * (n_observations as f64).ln() - 2.0 * log_likelihood
    }
}
