//! # lfm-kernel
//!
//! The second-order latent force model (LFM) covariance of the hmmlfm project, with analytic
//! gradients, and Gaussian-process utilities on top of it.
//!
//! Each output `d` of an LFM obeys `y_d'' + C_d y_d' + B_d y_d = Σ_q S_{d,q} u_q(t)` with
//! `y_d(0) = y_d'(0) = 0`, driven by independent latent Gaussian processes of covariance
//! `exp(−(t−t')²/l_q²)`. The outputs are then jointly Gaussian with the covariance `K_ff` of
//! eq. 14–18 of the thesis, which this crate evaluates
//!
//! - in every damping regime (under-, over-, critically damped, and mixtures), with no branch
//!   that divides by `ω = 0`, accurate to about `1e-13` of the largest entry;
//! - without overflow for lengthscales `1e-4 … 1e4`, springs and dampers up to `1e4` and
//!   times up to `1e3`;
//! - with the analytic gradient with respect to every parameter, as derivative matrices or
//!   contracted against a weight matrix (`Σ W ∂K/∂θ`, what an optimiser needs).
//!
//! # Layout
//! Vectors of several outputs are *time-major interleaved*: entry `i·D + d` is output `d` at
//! time `t_i` ([`Layout::grid`], [`grid_points`]).
//!
//! # Examples
//! ```
//! use lfm_kernel::{kyy_grid, Cholesky, LfmParams, NoiseVar};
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
//! # Ok::<(), lfm_kernel::LfmError>(())
//! ```

pub mod emission;
mod error;
pub mod faddeeva;
pub mod gp;
mod kernel;
pub mod model;
mod params;
mod trajectory;

pub use emission::{FirstPoint, InitStrategy, LfmEmission, LfmInit, LfmState, MStepOptions};
pub use error::LfmError;
pub use gp::Cholesky;
pub use kernel::{KernelEval, Layout, grid_points, kff, kff_grid, kyy, kyy_grid, noise_contract};
pub use model::{FitInfo, FitOptions, HmmLfm, Scale, Segmentation, linspace};
pub use params::{LfmParams, NoiseVar};
pub use trajectory::Trajectory;
