//! # hmmlfm (Python)
//!
//! The Python package `hmmlfm`: a thin [pyo3] layer over [`lfm_kernel`] (`docs/`). It holds no
//! mathematics of its own:
//!
//! - [`model::PyHmmLfm`] (`hmmlfm.HmmLfm`) wraps [`lfm_kernel::HmmLfm`]: fit, segment,
//!   posteriors, score, sample, the model JSON (`docs/format.md`) (`to_json`, `from_json`, `load`,
//!   `save`, pickling) and the parameters as NumPy arrays;
//! - [`kernel::lfm_covariance`] (`hmmlfm.lfm_covariance`) evaluates the noise-free `K_ff` on
//!   the time-major interleaved grid ([`lfm_kernel::Layout::grid`]);
//! - [`HmmLfmError`] (`hmmlfm.HmmLfmError`, a `ValueError`) is raised for every invalid input
//!   and every library error, through the one conversion `From<Error> for PyErr`.
//!
//! Inputs are any real array-like (lists, `float32`, integer or non-contiguous arrays); they are
//! converted to `float64` with NumPy and validated with messages naming the argument and its
//! expected shape ([`convert`]). Fitting, decoding and kernel evaluation run with the GIL
//! released.
//!
//! The crate is built into an abi3 wheel by maturin (`crates/py/pyproject.toml`) as the native
//! module `hmmlfm._hmmlfm`, re-exported by `python/hmmlfm/__init__.py` beside the typed stubs
//! (`__init__.pyi`, `py.typed`). Its tests are the pytest suite in `tests/python`, run by
//! `scripts/test-python`.

use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

pub mod convert;
pub mod kernel;
pub mod model;
pub mod readers;
pub mod select;

// `hmmlfm.HmmLfmError`: its `__module__` is `hmmlfm`, where the package re-exports it.
create_exception!(
    hmmlfm,
    HmmLfmError,
    PyValueError,
    "Raised by hmmlfm for invalid inputs, invalid models and failures of the library (a \
     ValueError subclass). The message names the offending argument or model field."
);

/// Every failure of the bindings. Converted to a Python exception in one place
/// (`From<Error> for PyErr`): library errors and invalid arguments become [`HmmLfmError`],
/// Python exceptions (e.g. raised by a progress callback, or `OSError` from the file system)
/// propagate unchanged.
#[derive(Debug)]
pub enum Error {
    /// An error of the library (its message names the parameter, index or model field).
    Lfm(lfm_kernel::LfmError),
    /// An invalid argument; the message names it and says what was expected.
    Invalid(String),
    /// A Python exception, passed through.
    Python(PyErr),
}

impl Error {
    /// An invalid-argument error with the given message.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::Invalid(message.into())
    }
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Lfm(e) => e.fmt(f),
            Self::Invalid(m) => f.write_str(m),
            Self::Python(e) => e.fmt(f),
        }
    }
}

impl From<lfm_kernel::LfmError> for Error {
    fn from(e: lfm_kernel::LfmError) -> Self {
        Self::Lfm(e)
    }
}

impl From<lfm_kernel::KernelError> for Error {
    fn from(e: lfm_kernel::KernelError) -> Self {
        Self::Lfm(e.into())
    }
}

impl From<PyErr> for Error {
    fn from(e: PyErr) -> Self {
        Self::Python(e)
    }
}

impl From<Error> for PyErr {
    fn from(e: Error) -> Self {
        match e {
            Error::Python(e) => e,
            other => HmmLfmError::new_err(other.to_string()),
        }
    }
}

/// The result type of the bindings.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Hidden Markov models whose states are second-order latent force models, for segmenting
/// movement data into motor primitives.
///
/// - ``HmmLfm``: fit, segment, posteriors, score, sample, save/load (model JSON), pickling.
/// - ``lfm_covariance``: the noise-free LFM covariance K_ff on a time-major interleaved grid.
/// - ``classify``: the model of each class that explains each trajectory best.
/// - ``read_amc``, ``read_csv``: the command line's readers.
/// - ``HmmLfmError``: raised for invalid inputs (a ValueError).
///
/// The native part of the package: `python/hmmlfm/__init__.py` re-exports it as `hmmlfm`.
#[pymodule(name = "_hmmlfm")]
fn hmmlfm_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("HmmLfmError", m.py().get_type::<HmmLfmError>())?;
    m.add_class::<model::PyHmmLfm>()?;
    m.add("DEFAULTS", model::defaults_dict(m.py())?)?;
    m.add_function(wrap_pyfunction!(kernel::lfm_covariance, m)?)?;
    m.add_function(wrap_pyfunction!(model::classify, m)?)?;
    m.add_function(wrap_pyfunction!(readers::read_amc, m)?)?;
    m.add_function(wrap_pyfunction!(readers::read_csv, m)?)?;
    m.add_function(wrap_pyfunction!(select::_select_plan, m)?)?;
    m.add_function(wrap_pyfunction!(select::_select_run, m)?)?;
    m.add_function(wrap_pyfunction!(select::_select_summary, m)?)?;
    m.add_function(wrap_pyfunction!(select::_select_local, m)?)?;
    Ok(())
}
