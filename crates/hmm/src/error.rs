//! The crate's error type.

use std::fmt;

/// The operand of an inference routine whose number of states disagrees with the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Operand {
    /// The initial probabilities `π` (length `K`).
    InitialProbabilities,
    /// The transition matrix `A` (`K × K`).
    TransitionMatrix,
    /// The emission log-likelihood matrix (`n_steps × K`).
    EmissionLogLikelihoods,
    /// The emission model (its [`Emission::n_states`](crate::Emission::n_states)).
    Emission,
    /// The duration log-probabilities of an explicit-duration model (`K × durations`,
    /// [`semi`](crate::semi)).
    Durations,
}

impl fmt::Display for Operand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Operand::InitialProbabilities => "initial probabilities",
            Operand::TransitionMatrix => "transition matrix",
            Operand::EmissionLogLikelihoods => "emission log-likelihood matrix",
            Operand::Emission => "emission",
            Operand::Durations => "duration log-probability matrix",
        })
    }
}

/// A setting of [`BaumWelchParams`](crate::BaumWelchParams) or of an emission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Setting {
    /// Relative convergence tolerance (finite, `≥ 0`).
    Tolerance,
    /// Dirichlet pseudo-count (finite, `≥ 0`).
    PseudoCount,
    /// Responsibility below which a state counts as dead (finite, `≥ 0`).
    MinResponsibility,
    /// Number of restarts (`≥ 1`).
    Restarts,
    /// Covariance floor of the Gaussian emission (finite, `≥ 0`).
    CovarianceFloor,
    /// Share of an even split below which a state is repaired (finite, in `[0, 1)`).
    RepairShare,
    /// A segment-duration range `min … max` (`2 ≤ min ≤ max`; the value is the offending
    /// bound).
    Durations,
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Setting::Tolerance => "tolerance",
            Setting::PseudoCount => "pseudo-count",
            Setting::MinResponsibility => "minimum responsibility",
            Setting::Restarts => "number of restarts",
            Setting::CovarianceFloor => "covariance floor",
            Setting::RepairShare => "repair share",
            Setting::Durations => "segment duration range bound",
        })
    }
}

/// Where an emission's own error happened (carried by [`HmmError::Emission`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum EmissionStage {
    /// While computing the log-likelihood matrix of a sequence.
    LogLikelihoods {
        /// Index of the sequence (0-based, in input order).
        sequence: usize,
    },
    /// While accumulating sufficient statistics of a sequence.
    Accumulate {
        /// Index of the sequence (0-based, in input order).
        sequence: usize,
    },
    /// During the M-step of one state.
    MStep {
        /// Index of the state (0-based).
        state: usize,
    },
    /// While installing the new parameters of one state.
    SetState {
        /// Index of the state (0-based).
        state: usize,
    },
    /// While initialising the emission from data.
    Initialize,
    /// While sampling an observation or assembling sampled observations into a sequence.
    Sample,
}

impl fmt::Display for EmissionStage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EmissionStage::LogLikelihoods { sequence } => {
                write!(f, "computing log-likelihoods of sequence {sequence}")
            }
            EmissionStage::Accumulate { sequence } => {
                write!(f, "accumulating statistics of sequence {sequence}")
            }
            EmissionStage::MStep { state } => write!(f, "the m-step of state {state}"),
            EmissionStage::SetState { state } => write!(f, "setting parameters of state {state}"),
            EmissionStage::Initialize => f.write_str("initialisation"),
            EmissionStage::Sample => f.write_str("sampling"),
        }
    }
}

/// Every error of this crate.
///
/// Indices (states, rows, sequences, steps) are 0-based. Routines that see a single sequence
/// (the free functions of [`inference`](crate::inference) and the single-sequence methods of
/// [`Hmm`](crate::Hmm)) report it as sequence 0.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HmmError {
    /// A model needs at least one state.
    #[error("a model needs at least one state")]
    NoStates,
    /// An initial probability is negative, above 1 or not finite.
    #[error("initial probability of state {state} is {value}, expected a finite value in [0, 1]")]
    InvalidInitialProbability {
        /// The offending state.
        state: usize,
        /// Its value.
        value: f64,
    },
    /// The initial probabilities do not sum to 1 (within 1e-9).
    #[error("initial probabilities sum to {sum}, expected 1")]
    InitialNotStochastic {
        /// Their sum.
        sum: f64,
    },
    /// A transition probability is negative, above 1 or not finite.
    #[error(
        "transition probability in row {row}, column {column} is {value}, \
         expected a finite value in [0, 1]"
    )]
    InvalidTransitionProbability {
        /// Row (from-state).
        row: usize,
        /// Column (to-state).
        column: usize,
        /// Its value.
        value: f64,
    },
    /// A row of the transition matrix does not sum to 1 (within 1e-9).
    #[error("row {row} of the transition matrix sums to {sum}, expected 1")]
    TransitionRowNotStochastic {
        /// The offending row.
        row: usize,
        /// Its sum.
        sum: f64,
    },
    /// The transition matrix is not square.
    #[error("transition matrix is {rows} x {cols}, expected a square matrix")]
    NotSquare {
        /// Number of rows.
        rows: usize,
        /// Number of columns.
        cols: usize,
    },
    /// Operands disagree on the number of states.
    #[error("{operand} has {found} states, expected {expected}")]
    StateCountMismatch {
        /// Which operand disagrees.
        operand: Operand,
        /// The number of states of the model (or of the initial probabilities).
        expected: usize,
        /// The operand's number of states.
        found: usize,
    },
    /// A flat buffer does not hold `rows × cols` values.
    #[error("a {rows} x {cols} matrix needs {expected} values, got {found}")]
    MatrixDataLength {
        /// Requested rows.
        rows: usize,
        /// Requested columns.
        cols: usize,
        /// `rows · cols`.
        expected: usize,
        /// Length of the buffer.
        found: usize,
    },
    /// Rows of a nested-vector matrix have different lengths.
    #[error("row {row} has {found} entries, expected {expected}")]
    RaggedRows {
        /// The first row whose length differs from row 0.
        row: usize,
        /// Length of row 0.
        expected: usize,
        /// Length of this row.
        found: usize,
    },
    /// Fitting or scoring was asked for without any sequence.
    #[error("no sequences given")]
    NoSequences,
    /// A sequence has no steps.
    #[error("sequence {sequence} is empty")]
    EmptySequence {
        /// The empty sequence.
        sequence: usize,
    },
    /// The sequence has probability zero under the model: at `step` every state has
    /// forward probability zero (the observation is impossible under every state that can be
    /// reached).
    #[error("sequence {sequence} is impossible under the model at step {step}")]
    ImpossibleObservation {
        /// The sequence.
        sequence: usize,
        /// The first step at which every forward probability is zero.
        step: usize,
    },
    /// An emission log-likelihood is NaN or `+∞` (`−∞`, a zero likelihood, is valid).
    #[error("log-likelihood of sequence {sequence} at step {step}, state {state} is {value}")]
    NonFiniteLogLikelihood {
        /// The sequence.
        sequence: usize,
        /// The step.
        step: usize,
        /// The state.
        state: usize,
        /// The value (NaN or `+∞`).
        value: f64,
    },
    /// A setting is out of its range.
    #[error("{setting} is {value}, out of range")]
    InvalidSetting {
        /// The setting.
        setting: Setting,
        /// Its value.
        value: f64,
    },
    /// An observation has the wrong number of components.
    #[error("observation at step {step} has {found} components, expected {expected}")]
    ObservationDimension {
        /// The step.
        step: usize,
        /// The emission's dimension.
        expected: usize,
        /// The observation's length.
        found: usize,
    },
    /// An observation has a NaN or infinite component.
    #[error("observation at step {step} has a non-finite component {component}")]
    NonFiniteObservation {
        /// The step.
        step: usize,
        /// The component.
        component: usize,
    },
    /// A Gaussian parameter of a state has the wrong shape.
    #[error("{parameter} of state {state} has dimension {found}, expected {expected}")]
    ParameterDimension {
        /// The parameter.
        parameter: GaussianParameter,
        /// The state.
        state: usize,
        /// Expected dimension `D`.
        expected: usize,
        /// The parameter's dimension (rows, for a covariance).
        found: usize,
    },
    /// A Gaussian parameter has a non-finite entry.
    #[error("{parameter} of state {state} has a non-finite entry")]
    NonFiniteParameter {
        /// The parameter.
        parameter: GaussianParameter,
        /// The state.
        state: usize,
    },
    /// A covariance matrix is not symmetric.
    #[error("covariance of state {state} is not symmetric at ({row}, {column})")]
    CovarianceNotSymmetric {
        /// The state.
        state: usize,
        /// Row of the first asymmetric pair.
        row: usize,
        /// Column of the first asymmetric pair.
        column: usize,
    },
    /// A covariance matrix is not positive definite (its Cholesky factorisation failed).
    #[error("covariance of state {state} is not positive definite")]
    CovarianceNotPositiveDefinite {
        /// The state.
        state: usize,
    },
    /// Initialisation from data found no observation at all.
    #[error("initialisation needs at least one observation")]
    NoObservations,
    /// An emission failed; `source` is the emission's own error.
    #[error("emission failed during {stage}")]
    Emission {
        /// What the engine was doing.
        stage: EmissionStage,
        /// The emission's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

/// A parameter of the Gaussian emission, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum GaussianParameter {
    /// The mean vector.
    Mean,
    /// The covariance matrix.
    Covariance,
}

impl fmt::Display for GaussianParameter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            GaussianParameter::Mean => "mean",
            GaussianParameter::Covariance => "covariance",
        })
    }
}

impl HmmError {
    /// Wraps an emission's error with the stage at which it happened.
    pub fn emission<E>(stage: EmissionStage, source: E) -> Self
    where
        E: std::error::Error + Send + Sync + 'static,
    {
        HmmError::Emission {
            stage,
            source: Box::new(source),
        }
    }

    /// Replaces the sequence index of sequence-level errors (used when a routine that sees one
    /// sequence is run on sequence `sequence` of many).
    #[must_use]
    pub(crate) fn in_sequence(self, index: usize) -> Self {
        match self {
            HmmError::EmptySequence { .. } => HmmError::EmptySequence { sequence: index },
            HmmError::ImpossibleObservation { step, .. } => HmmError::ImpossibleObservation {
                sequence: index,
                step,
            },
            HmmError::NonFiniteLogLikelihood {
                step, state, value, ..
            } => HmmError::NonFiniteLogLikelihood {
                sequence: index,
                step,
                state,
                value,
            },
            HmmError::Emission { stage, source } => {
                let stage = match stage {
                    EmissionStage::LogLikelihoods { .. } => {
                        EmissionStage::LogLikelihoods { sequence: index }
                    }
                    EmissionStage::Accumulate { .. } => {
                        EmissionStage::Accumulate { sequence: index }
                    }
                    other => other,
                };
                HmmError::Emission { stage, source }
            }
            other => other,
        }
    }
}
