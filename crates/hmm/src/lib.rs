//! A generic, log-space hidden Markov model engine.
//!
//! - [`Emission`]: fills the `n_steps × K` matrix of emission log-likelihoods of a sequence
//!   (a step may depend on earlier observations: autoregressive emissions), samples one
//!   observation given the state and the previous observation, counts its free parameters.
//! - [`LearnEmission`]: learning by (generalised) EM from posterior-weighted sufficient
//!   statistics, with per-state M-steps that may refuse to move.
//! - [`Hmm<E>`]: validated initial probabilities `π`, transition matrix `A` and an emission.
//! - [`forward_backward`], [`viterbi`], [`log_likelihood`]: free functions over log matrices,
//!   one log-space numerical path with a per-step max shift (see [`inference`]).
//! - [`BaumWelch`]: EM over many sequences of different lengths, E-step in parallel with
//!   ordered reductions (results independent of the number of threads), optional Dirichlet
//!   pseudo-count, dead-state handling, restarts, a [`FitReport`] and an observer callback.
//! - [`GaussianEmission`]: a full-covariance Gaussian emission.
//! - [`semi`]: explicit-duration (hidden semi-Markov) inference over segmentations whose
//!   segments have a number of frames drawn per state (forward–backward, Viterbi), for
//!   variable-length segments.
//! - [`accel`]: the SQUAREM extrapolation step for accelerating an EM loop that is monotone
//!   (used by the variable-length fits of `hmmlfm-lfm-kernel`).
//!
//! # Layouts
//! Matrices are [`RowMatrix`]: dense, row-major, contiguous. Emission log-likelihoods and
//! posteriors `γ` are `n_steps × K` (row = step, column = state); `A` is `K × K` with row =
//! from-state; `π` is a slice of length `K`. States, steps and sequences are 0-based. For the
//! Gaussian emission a sequence is `[Vec<f64>]`, one `Vec` of `D` values per step.
//!
//! Zero probabilities in `π` or `A` are valid (`−∞` in log space) everywhere, and EM keeps
//! them at zero. Nothing here prints; progress goes to the observer passed to the fit.
//!
//! # Examples
//! Sample from a two-state Gaussian HMM, then fit a fresh model to the sample:
//!
//! ```
//! use hmm::{BaumWelchParams, GaussianEmission, GaussianInit, Hmm, Pairwise, RowMatrix};
//!
//! # fn main() -> Result<(), hmm::HmmError> {
//! let means = RowMatrix::from_rows(&[vec![0.0, 0.0], vec![4.0, 4.0]])?;
//! let cov = RowMatrix::from_rows(&[vec![1.0, 0.2], vec![0.2, 1.0]])?;
//! let emission = GaussianEmission::new(&means, &[cov.clone(), cov])?;
//! let transition = RowMatrix::from_rows(&[vec![0.9, 0.1], vec![0.2, 0.8]])?;
//! let truth = Hmm::new(vec![0.5, 0.5], transition, emission)?;
//!
//! // Three sequences of different lengths, seeded.
//! let sequences: Vec<Vec<Vec<f64>>> = [300, 200, 250]
//!     .iter()
//!     .enumerate()
//!     .map(|(i, &n)| truth.sample_seeded(n, i as u64).map(|s| s.sequence))
//!     .collect::<Result<_, _>>()?;
//!
//! let fitter = BaumWelchParams::new().n_init(2).seed(7).build()?;
//! let mut iterations_seen = 0;
//! let (model, report) = fitter.fit_from_data::<GaussianEmission, _, _, _>(
//!     &GaussianInit::default(),
//!     2,
//!     &sequences,
//!     |_progress| iterations_seen += 1,
//! )?;
//! assert!(report.history.windows(2).all(|w| w[1] >= w[0] - 1e-9 * w[0].abs()));
//! assert!(iterations_seen > 0);
//!
//! // The two recovered means are near (0, 0) and (4, 4), in some order.
//! let m0 = model.emission().mean(0)[0];
//! let m1 = model.emission().mean(1)[0];
//! assert!((m0.min(m1) - 0.0).abs() < 0.5 && (m0.max(m1) - 4.0).abs() < 0.5);
//!
//! // Decode and inspect posteriors.
//! let path = model.viterbi(&sequences[0])?;
//! let post = model.posteriors(&sequences[0], Pairwise::Summed)?;
//! assert_eq!(path.states.len(), 300);
//! assert_eq!(post.gamma.rows(), 300);
//! assert!(report.log_likelihood.is_finite() && report.bic.is_finite());
//! # Ok(())
//! # }
//! ```

pub mod accel;
mod compare;
mod emission;
mod error;
mod fit;
mod gaussian;
pub mod inference;
mod matrix;
mod model;
pub mod relay;
pub mod semi;

pub use compare::agreement;
pub use emission::{Emission, LearnEmission, MStep};
pub use error::{EmissionStage, GaussianParameter, HmmError, Operand, Setting};
pub use fit::{
    BaumWelch, BaumWelchParams, CONFIRM_TOL, DEFAULT_MAX_ITER, DEFAULT_MAX_REPAIRS,
    DEFAULT_MIN_RESPONSIBILITY, DEFAULT_TOL, FitControl, FitReport, FitWarning, Progress, Repair,
    RestartSummary, Termination, reaching_best,
};
pub use gaussian::{GaussianEmission, GaussianInit, GaussianState, GaussianStats, kmeans};
pub use inference::{
    Pairwise, Posteriors, ViterbiPath, forward_backward, log_likelihood, step_log_likelihoods,
    viterbi,
};
pub use matrix::RowMatrix;
pub use model::{Hmm, STOCHASTIC_TOLERANCE, Sample};
