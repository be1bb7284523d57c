//! # lfm-kernel
//!
//! The library of the hmmlfm project: hidden Markov models whose states are second-order
//! latent force models (HMM-LFM), learnt from movement data. Two layers:
//!
//! - **The numerics core** (always built; `default-features = false` gives it alone, with
//!   numeric dependencies only): the LFM covariance and its analytic gradient ([`kyy_grid`],
//!   [`KernelEval`]), parameters ([`LfmParams`], [`NoiseVar`]), GP utilities ([`gp`],
//!   [`Cholesky`]), special functions ([`faddeeva`]), and its error type [`KernelError`].
//! - **The model layer** (feature `model`, on by default): trajectories ([`Trajectory`]),
//!   the autoregressive LFM emission ([`LfmEmission`]), the model [`HmmLfm`] with its options
//!   ([`FitOptions`], [`defaults`]), reports ([`FitReport`], [`ScoreDetails`]) and JSON form,
//!   the CSV and CMU Acclaim AMC/ASF readers and an atomic writer ([`io`]), predictions of
//!   every frame with outputs missing ([`HmmLfm::predict_outputs`]), a state's covariance of a
//!   segment ([`HmmLfm::segment_covariance`]), variable-length segments ([`semi`],
//!   [`FitOptions::segment_lengths`]), classification by model likelihoods
//!   ([`classify()`]), and its error type [`LfmError`]. Every type its public API uses is re-exported here (the HMM engine's
//!   [`Termination`], [`FitWarning`], [`FitControl`], [`RowMatrix`], [`Pairwise`],
//!   [`Posteriors`]), so a program needs this crate alone.
//!
//! The model, the units of every reported log-likelihood, the kernel numerics and the model
//! file format are documented in the repository's `docs/` folder (`docs/model.md`,
//! `docs/numerics.md`, `docs/format.md`).
//!
//! # The whole cycle
//! Read a CSV, fit, segment, predict and save:
//! ```
//! # #[cfg(feature = "model")]
//! # fn main() -> Result<(), lfm_kernel::LfmError> {
//! use lfm_kernel::io::{ReadOptions, parse_model, read_inputs, save_model};
//! use lfm_kernel::{FitOptions, HmmLfm, Termination};
//!
//! let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/synthetic.csv");
//! let inputs = read_inputs(&[data], &ReadOptions::default())?;
//! let trajectories: Vec<_> = inputs.sequences.iter().map(|s| s.trajectory.clone()).collect();
//!
//! // a short fit: 2 restarts of at most 5 EM iterations
//! let options = FitOptions::new().n_init(2).max_iter(5).outputs(Some(inputs.outputs.clone()));
//! let (model, report) = HmmLfm::fit(&trajectories[..2], &options, |_| {})?;
//! assert!(matches!(report.termination, Termination::Converged | Termination::MaxIterations));
//!
//! // Viterbi states of a held-out sequence, and its log-likelihood in the data's units
//! let held_out = &trajectories[5];
//! let path = model.segment(held_out)?;
//! let score = model.score_details(held_out)?;
//! assert_eq!(path.states.len(), score.n_segments);
//! let total: f64 = score.per_segment.iter().sum();
//! assert!((total - score.log_likelihood).abs() < 1e-8 * score.log_likelihood.abs());
//!
//! // predict segment 1 from its first frame, in the state Viterbi chose
//! let s = model.emission().segment_len();
//! let d = held_out.n_outputs();
//! let start = &held_out.as_slice()[(s - 1) * d..s * d];
//! let chi = model.emission().sample_locations().to_vec();
//! let (mean, var) = model.predict(path.states[1], start, &[], &chi)?;
//! assert_eq!(mean.len(), chi.len() * d);
//! assert!(var.iter().all(|v| *v >= 0.0));
//!
//! // save atomically and read back
//! let dir = std::env::temp_dir().join(format!("lfm-kernel-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).map_err(|e| lfm_kernel::io::ReadError::io(&dir, "create it", &e))?;
//! let file = dir.join("model.json");
//! save_model(&model, &file)?;
//! let again = parse_model("model.json", &std::fs::read(&file).unwrap())?;
//! assert_eq!(again.score(held_out)?, model.score(held_out)?);
//! # std::fs::remove_dir_all(&dir).ok();
//! # Ok(())
//! # }
//! # #[cfg(not(feature = "model"))]
//! # fn main() {}
//! ```
//!
//! # The numerics core
//! The outputs of an LFM obey `y_d'' + C_d y_d' + B_d y_d = Σ_q S_{d,q} u_q(t)` with
//! `y_d(0) = y_d'(0) = 0`, driven by independent latent Gaussian processes of covariance
//! `exp(−(t−t')²/l_q²)`; they are jointly Gaussian with covariance `K_ff` (eq. 14–18 of the
//! thesis), evaluated here
//!
//! - in every damping regime (under-, over-, critically damped, and mixtures), with no branch
//!   that divides by `ω = 0`, accurate to about `1e-13` of the largest entry, also where two
//!   roots nearly cancel (strongly over-damped or lightly damped outputs; shown for lengthscales
//!   up to 25 `t_max`, beyond which the error grows with `l`, `docs/numerics.md`);
//! - without overflow for lengthscales `1e-4 … 1e4`, springs and dampers up to `1e4` and
//!   times up to `1e3`;
//! - with the analytic gradient with respect to every parameter, as derivative matrices or
//!   contracted against a weight matrix (`Σ W ∂K/∂θ`, what an optimiser needs).
//!
//! Vectors of several outputs are *time-major interleaved*: entry `i·D + d` is output `d` at
//! time `t_i` ([`Layout::grid`], [`grid_points`]).
//!
//! ```
//! use lfm_kernel::{kyy_grid, Cholesky, KernelError, LfmParams, NoiseVar};
//! let params = LfmParams::new(
//!     vec![3.0, 1.0],             // springs B
//!     vec![1.0, 2.0],             // dampers C (output 1 is critically damped: C² = 4B)
//!     vec![vec![1.0], vec![0.5]], // sensitivities S (D×Q)
//!     vec![1.5],                  // lengthscales l (Q)
//! )?;
//! let noise = NoiseVar::new(vec![1e-3, 1e-3])?;
//! let times: Vec<f64> = (0..20).map(|i| 0.1 + 5.0 * i as f64 / 19.0).collect();
//! let k = kyy_grid(&params, &noise, &times)?;          // 40 × 40
//! assert_eq!(k[(3, 5)], k[(5, 3)]);                    // symmetric to the bit
//! let chol = Cholesky::new(k.as_ref())?;               // positive definite
//! let y = vec![0.0; 40];
//! assert!(chol.log_density(&y)?.is_finite());
//! # Ok::<(), KernelError>(())
//! ```

mod error;
pub mod faddeeva;
pub mod gp;
mod kernel;
mod params;

pub use error::KernelError;
pub use gp::Cholesky;
pub use kernel::{KernelEval, Layout, grid_points, kff, kff_grid, kyy, kyy_grid, noise_contract};
pub use params::{LfmParams, NoiseVar};

#[cfg(feature = "model")]
pub mod classify;
#[cfg(feature = "model")]
pub mod constraints;
#[cfg(feature = "model")]
pub mod emission;
#[cfg(feature = "model")]
pub mod io;
#[cfg(feature = "model")]
mod lfm_error;
#[cfg(feature = "model")]
mod missing;
#[cfg(feature = "model")]
pub mod model;
#[cfg(feature = "model")]
mod options;
#[cfg(feature = "model")]
mod prediction;
#[cfg(feature = "model")]
pub mod select;
#[cfg(feature = "model")]
pub mod semi;
#[cfg(feature = "model")]
mod trajectory;

#[cfg(feature = "model")]
pub use classify::{Classification, classify};
#[cfg(feature = "model")]
pub use constraints::{Constraints, ParamPath, Prior, PriorChoice};
#[cfg(feature = "model")]
pub use emission::{
    FISHER_FRAMES, FirstPoint, INFORMATION_DAMPING, InitStrategy, LfmEmission, LfmInit, LfmState,
    MStepOptions, Precondition,
};
#[cfg(feature = "model")]
pub use hmm::semi::Segment;
#[cfg(feature = "model")]
pub use hmm::{
    CONFIRM_TOL, FitControl, FitWarning, HmmError, Pairwise, Posteriors, RowMatrix, Termination,
};
#[cfg(feature = "model")]
pub use lfm_error::LfmError;
#[cfg(feature = "model")]
pub use model::{
    FitInfo, FitProgress, FitReport, FitStage, HmmLfm, RestartReport, Scale, ScoreDetails,
    Segmentation, linspace,
};
#[cfg(feature = "model")]
pub use options::{FitOption, FitOptions, OptionError, defaults};
#[cfg(feature = "model")]
pub use prediction::{OutputPrediction, SegmentCovariance};
#[cfg(feature = "model")]
pub use select::{Criterion, Plan, Selection, select};
#[cfg(feature = "model")]
pub use trajectory::Trajectory;
