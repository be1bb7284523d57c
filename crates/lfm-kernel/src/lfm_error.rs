//! The model layer's error type.

use thiserror::Error;

use crate::error::KernelError;
use crate::io::ReadError;
use crate::options::OptionError;

/// Everything that can go wrong in the model layer: the numerics core's errors, bad options,
/// bad data, bad model files, reader errors and errors of the HMM engine.
///
/// Messages are lowercase without a final period and name what is wrong.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum LfmError {
    /// An error of the numerics core (shapes, parameter values, factorisation).
    #[error(transparent)]
    Kernel(#[from] KernelError),
    /// The data have no variation at all: nothing to learn.
    #[error("the trajectories' segments have zero variance (constant data)")]
    ConstantData,
    /// An output has no observed value in any training trajectory (every value missing).
    #[error("output {output} has no observed value in any trajectory; drop it or add data")]
    NeverObserved {
        /// The output: its name where known, else its index.
        output: String,
    },
    /// A trajectory is shorter than one segment.
    #[error("trajectory {index} has {frames} frames, fewer than one segment of {segment_len}")]
    TooShort {
        /// Index of the trajectory in the input list.
        index: usize,
        /// Its number of frames.
        frames: usize,
        /// The segment length.
        segment_len: usize,
    },
    /// A model file or value is invalid; `field` names it (e.g. `states[1].spring[0]`).
    #[error("invalid model: {field}: {reason}")]
    InvalidModel {
        /// The offending field, as a path into the model JSON.
        field: String,
        /// What is wrong and what was expected.
        reason: String,
    },
    /// A constraint, prior or initialisation option does not fit the model (an index out of
    /// range, a value out of range, a tie across states, a state that does not satisfy it);
    /// `item` names it.
    #[error("invalid {what} {item}: {reason}")]
    InvalidSpec {
        /// `constraint`, `prior` or `option`.
        what: &'static str,
        /// The constraint or prior (a parameter path, with `=value` for a fixed value).
        item: String,
        /// What is wrong.
        reason: String,
    },
    /// An option (of a fit, or of a call such as `state` or `segments`) is out of range.
    #[error(transparent)]
    InvalidOption(#[from] OptionError),
    /// A reader failed (file, line or field named in the message).
    #[error(transparent)]
    Read(#[from] ReadError),
    /// An error of the HMM engine (E-step, Viterbi, sampling, …).
    #[error(transparent)]
    Hmm(#[from] Box<hmm::HmmError>),
    /// A fit's objective became non-finite (NaN or infinite): a numerical failure on valid
    /// input, not expected to happen; the values name what was not finite.
    #[error(
        "the fit's objective is not finite at restart {restart}, iteration {iteration} \
         (log-likelihood {log_likelihood}, log prior {log_prior}); please report it with the data"
    )]
    NonFiniteObjective {
        /// The restart (0-based).
        restart: usize,
        /// M-steps done in it.
        iteration: usize,
        /// The log-likelihood of the data (model units).
        log_likelihood: f64,
        /// The log prior (emission priors and Dirichlet terms).
        log_prior: f64,
    },
    /// The caller's observer stopped work that has no partial result to return (a model
    /// selection).
    #[error("stopped by the caller")]
    Stopped,
    /// One fit of a model selection failed; `task` names it (`4 states x 2 forces, fold 3`).
    #[error("{task}: {source}")]
    InTask {
        /// The grid point and fold.
        task: String,
        /// What went wrong.
        source: Box<LfmError>,
    },
}

impl From<hmm::HmmError> for LfmError {
    fn from(e: hmm::HmmError) -> Self {
        Self::Hmm(Box::new(e))
    }
}

impl LfmError {
    /// [`LfmError::InvalidSpec`] from a `(item, reason)` pair (what
    /// [`Constraints::resolve`](crate::Constraints::resolve) and
    /// [`resolve_priors`](crate::constraints::resolve_priors) return).
    pub fn spec(what: &'static str, (item, reason): (String, String)) -> Self {
        Self::InvalidSpec { what, item, reason }
    }

    /// Whether the error is the caller's (bad data, options, files), as opposed to a numerical
    /// failure on valid input (a covariance that cannot be factorised, an engine failure).
    pub fn is_input_error(&self) -> bool {
        let mut current: &(dyn std::error::Error + 'static) = self;
        let mut input = true;
        loop {
            if let Some(e) = current.downcast_ref::<LfmError>() {
                input = !matches!(
                    e,
                    LfmError::Hmm(_)
                        | LfmError::NonFiniteObjective { .. }
                        | LfmError::Kernel(KernelError::NotPositiveDefinite { .. })
                );
            } else if let Some(KernelError::NotPositiveDefinite { .. }) =
                current.downcast_ref::<KernelError>()
            {
                input = false;
            }
            match current.source() {
                Some(s) => current = s,
                None => return input,
            }
        }
    }
}
