//! The numerics core's error type.

use thiserror::Error;

/// Everything that can go wrong in the numerics core (kernel, parameters, GP utilities).
///
/// Messages are lowercase without a final period, and every variant carries the data that
/// explains it (which parameter, which index, which value).
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum KernelError {
    /// A parameter that must be strictly positive is zero or negative.
    #[error("{name}[{index}] must be positive, got {value}")]
    NonPositive {
        /// Parameter name (`spring`, `damper`, `lengthscale`, `noise_var`, …).
        name: &'static str,
        /// Flat index of the offending entry.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A parameter or input value is NaN or infinite.
    #[error("{name}[{index}] must be finite, got {value}")]
    NonFinite {
        /// Parameter or input name.
        name: &'static str,
        /// Flat index of the offending entry.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// Two inputs disagree in size.
    #[error("{name} has length {found}, expected {expected}")]
    ShapeMismatch {
        /// The input whose shape is wrong.
        name: &'static str,
        /// The length implied by the other inputs.
        expected: usize,
        /// The length found.
        found: usize,
    },
    /// A model needs at least one output and one latent force.
    #[error("{name} must not be empty")]
    Empty {
        /// The empty input.
        name: &'static str,
    },
    /// A time is negative: the ODE starts at t = 0 with zero initial conditions.
    #[error("{name}[{index}] = {value} is negative; times must be >= 0")]
    NegativeTime {
        /// Which time list.
        name: &'static str,
        /// Index into that list.
        index: usize,
        /// The offending time.
        value: f64,
    },
    /// An output index is out of range.
    #[error(
        "{name}[{index}] = {output} is not an output index (the model has {n_outputs} outputs)"
    )]
    OutputOutOfRange {
        /// Which output list.
        name: &'static str,
        /// Index into that list.
        index: usize,
        /// The offending output index.
        output: usize,
        /// The number of outputs of the model.
        n_outputs: usize,
    },
    /// A covariance matrix could not be factorised, even with the largest jitter tried.
    #[error(
        "covariance matrix of size {size} is not positive definite \
         (pivot {pivot} failed, jitter up to {max_jitter:e} tried)"
    )]
    NotPositiveDefinite {
        /// Matrix dimension.
        size: usize,
        /// The index of the first non-positive pivot at the last attempt.
        pivot: usize,
        /// The largest diagonal jitter that was tried.
        max_jitter: f64,
    },
    /// An index set for conditioning is invalid.
    #[error("index {index} is out of range or repeated in {name} (size {size})")]
    BadIndex {
        /// Which index list.
        name: &'static str,
        /// The offending index.
        index: usize,
        /// The size of the vector being indexed.
        size: usize,
    },
    /// A list that must increase strictly does not.
    #[error("{name} must be strictly increasing (value {value} does not exceed its predecessor)")]
    NotIncreasing {
        /// Which list.
        name: &'static str,
        /// The first value that is not larger than the one before it.
        value: f64,
    },
}
