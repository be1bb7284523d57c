//! `hmmlfm.lfm_covariance`: the noise-free LFM covariance on the interleaved grid.

use lfm_kernel::{KernelEval, Layout, LfmParams};
use numpy::PyArray2;
use numpy::ndarray::Array2;
use pyo3::prelude::*;

use crate::convert::real_array;
use crate::{Error, Result};

/// The noise-free covariance ``K_ff`` of one latent force model with ``D`` outputs and ``Q``
/// latent forces, between every output at the times ``t`` and every output at the times ``tp``
/// (``tp=None``: ``t`` again, and the matrix is symmetric to the last bit).
///
/// Parameters: ``spring`` (D,) and ``damper`` (D,) positive, ``sensitivity`` (D, Q) of any
/// sign, ``lengthscale`` (Q,) positive, ``t`` (M,) and ``tp`` (P,) times >= 0.
///
/// Returns a float64 array of shape (M·D, P·D) in the time-major interleaved layout: row
/// ``i·D + d`` is output ``d`` at ``t[i]``, column ``j·D + d'`` output ``d'`` at ``tp[j]``.
/// Output ``d`` obeys ``y'' + C_d y' + B_d y = Σ_q S[d, q] u_q(t)`` with ``y(0) = y'(0) = 0``
/// and ``cov(u_q(t), u_q(t')) = exp(-(t - t')² / l_q²)``.
///
/// Raises HmmLfmError for invalid shapes or values. Runs with the GIL released.
#[pyfunction]
#[pyo3(signature = (spring, damper, sensitivity, lengthscale, t, tp = None))]
pub fn lfm_covariance<'py>(
    py: Python<'py>,
    spring: &Bound<'py, PyAny>,
    damper: &Bound<'py, PyAny>,
    sensitivity: &Bound<'py, PyAny>,
    lengthscale: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    tp: Option<&Bound<'py, PyAny>>,
) -> Result<Bound<'py, PyArray2<f64>>> {
    let spring = real_array(spring, "spring", 1, "(D,)")?;
    let d = spring.shape[0];
    let damper = real_array(damper, "damper", 1, "(D,)")?;
    let sens = real_array(sensitivity, "sensitivity", 2, "(D, Q)")?;
    let lengthscale = real_array(lengthscale, "lengthscale", 1, "(Q,)")?;
    let q = lengthscale.shape[0];
    if damper.shape[0] != d {
        return Err(Error::invalid(format!(
            "damper has shape ({},), expected ({d},) like spring",
            damper.shape[0]
        )));
    }
    if sens.shape != [d, q] {
        return Err(Error::invalid(format!(
            "sensitivity has shape ({}, {}), expected (D, Q) = ({d}, {q}) from spring and \
             lengthscale",
            sens.shape[0], sens.shape[1]
        )));
    }
    let params = LfmParams::from_flat(spring.data, damper.data, sens.data, lengthscale.data)?;
    let t = real_array(t, "t", 1, "(M,)")?.data;
    let tp = tp
        .filter(|x| !x.is_none())
        .map(|x| real_array(x, "tp", 1, "(P,)"))
        .transpose()?
        .map(|a| a.data);
    let k = py.detach(|| -> Result<Array2<f64>> {
        let layout = match &tp {
            None => Layout::grid(d, &t)?,
            Some(tp) => Layout::grid_cross(d, &t, tp)?,
        };
        let m = KernelEval::new(&params, &layout, false)?.matrix();
        Ok(Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| {
            m[(i, j)]
        }))
    })?;
    Ok(PyArray2::from_owned_array(py, k))
}
