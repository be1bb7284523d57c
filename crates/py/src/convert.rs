//! Conversion and validation of Python arguments.
//!
//! Arrays are accepted as anything `numpy.asarray` understands (lists, tuples, `float32`,
//! integer and non-contiguous arrays) whose dtype is real (integer or floating point); they
//! are copied into row-major `float64` buffers so that the work can run with the GIL released.
//! Every error is an [`Error::Invalid`] whose message names the argument and its expected
//! shape, e.g. `Y must be a 2-D array of shape (T, D), got a 1-D array of shape (40,)`.

use lfm_kernel::Trajectory;
use numpy::{PyArrayDyn, PyArrayMethods};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt, PyString};

use crate::{Error, Result};

/// A real array copied out of Python: its shape and its values in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// The shape.
    pub shape: Vec<usize>,
    /// The values, row-major (`C` order).
    pub data: Vec<f64>,
}

/// `type(obj).__name__`, for messages.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "object".to_string(), |n| n.to_string())
}

fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn position_text(shape: &[usize], flat: usize) -> String {
    let mut index = vec![0; shape.len()];
    let mut rest = flat;
    for (k, &n) in shape.iter().enumerate().rev() {
        index[k] = rest % n.max(1);
        rest /= n.max(1);
    }
    match index.as_slice() {
        [i] => format!("index {i}"),
        [i, j] => format!("row {i}, column {j}"),
        _ => format!("index {}", shape_text(&index)),
    }
}

/// Converts `obj` to a real `ndim`-dimensional array; `shape` (e.g. `"(T, D)"`) is what the
/// messages call the expected shape. Rejects non-finite values (naming their position).
///
/// # Errors
/// [`Error::Invalid`] when `obj` is not an array-like of real numbers, has another number of
/// dimensions, or contains NaN or infinity.
pub fn real_array(obj: &Bound<'_, PyAny>, name: &str, ndim: usize, shape: &str) -> Result<Array> {
    real_array_of(obj, name, ndim, shape, false)
}

/// [`real_array`], with NaN allowed (a missing value) when `missing_ok`.
fn real_array_of(
    obj: &Bound<'_, PyAny>,
    name: &str,
    ndim: usize,
    shape: &str,
    missing_ok: bool,
) -> Result<Array> {
    let py = obj.py();
    let expected = format!("a {ndim}-D array of real numbers of shape {shape}");
    if obj.is_none() || obj.is_instance_of::<PyString>() {
        return Err(Error::invalid(format!(
            "{name} must be {expected}, got {}",
            type_name(obj)
        )));
    }
    let np = py.import(intern!(py, "numpy"))?;
    let arr = np
        .call_method1(intern!(py, "asarray"), (obj,))
        .map_err(|e| {
            Error::invalid(format!(
                "{name} must be {expected}; a {} cannot be converted to an array: {e}",
                type_name(obj)
            ))
        })?;
    let dtype = arr.getattr(intern!(py, "dtype"))?;
    let kind: String = dtype.getattr(intern!(py, "kind"))?.extract()?;
    let got_shape: Vec<usize> = arr.getattr(intern!(py, "shape"))?.extract()?;
    if !matches!(kind.as_str(), "i" | "u" | "f") {
        return Err(Error::invalid(format!(
            "{name} must be {expected}, got {} of dtype {} and shape {}",
            type_name(obj),
            dtype.str()?,
            shape_text(&got_shape)
        )));
    }
    if got_shape.len() != ndim {
        let hint = if ndim == 2 && got_shape.len() == 1 {
            " (for a single output, pass Y.reshape(-1, 1))"
        } else {
            ""
        };
        return Err(Error::invalid(format!(
            "{name} must be {expected}, got a {}-D array of shape {}{hint}",
            got_shape.len(),
            shape_text(&got_shape)
        )));
    }
    let arr = arr.call_method1(intern!(py, "astype"), (intern!(py, "float64"),))?;
    let arr = arr
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|e| Error::Python(e.into()))?;
    let ro = arr.readonly();
    // `iter` walks in logical (row-major) order whatever the strides.
    let data: Vec<f64> = ro.as_array().iter().copied().collect();
    if let Some(bad) = data
        .iter()
        .position(|v| !(v.is_finite() || (missing_ok && v.is_nan())))
    {
        let what = if missing_ok {
            "finite numbers or NaN (a missing value)"
        } else {
            "finite numbers"
        };
        return Err(Error::invalid(format!(
            "{name} must contain {what}, found {} at {}",
            data[bad],
            position_text(&got_shape, bad)
        )));
    }
    Ok(Array {
        shape: got_shape,
        data,
    })
}

/// Converts `obj` to a trajectory of `T ≥ segment_len` frames × `D` outputs (`D` must equal
/// `n_outputs` when given; `like` names where that number comes from, for the message).
///
/// # Errors
/// As [`real_array`], except that NaN is a missing value; [`Error::Invalid`] for zero or the
/// wrong number of columns and for fewer frames than one segment.
pub fn trajectory(
    obj: &Bound<'_, PyAny>,
    name: &str,
    n_outputs: Option<(usize, &str)>,
    segment_len: usize,
) -> Result<Trajectory> {
    let a = real_array_of(obj, name, 2, "(T, D)", true)?;
    let (t, d) = (a.shape[0], a.shape[1]);
    if d == 0 {
        return Err(Error::invalid(format!(
            "{name} has shape ({t}, 0): expected (T, D) with at least one output column"
        )));
    }
    if let Some((want, like)) = n_outputs
        && d != want
    {
        return Err(Error::invalid(format!(
            "{name} has {d} columns (outputs), expected {want} ({like})"
        )));
    }
    if t < segment_len {
        return Err(Error::invalid(format!(
            "{name} has {t} frames (rows), fewer than one segment of {segment_len} frames"
        )));
    }
    Ok(Trajectory::new(d, a.data)?)
}

/// An integer argument `>= min` (`bool` is rejected).
///
/// # Errors
/// [`Error::Invalid`] naming `name` for a non-integer or a value below `min`.
pub fn integer(obj: &Bound<'_, PyAny>, name: &str, min: u64) -> Result<u64> {
    let kind = if min == 0 {
        "a non-negative integer".to_string()
    } else {
        format!("an integer >= {min}")
    };
    let not_int = || {
        Error::invalid(format!(
            "{name} must be {kind}, got {} ({})",
            repr(obj),
            type_name(obj)
        ))
    };
    if obj.is_instance_of::<PyBool>() {
        return Err(not_int());
    }
    // Python ints and anything with __index__ (NumPy integers); not floats.
    let index = obj
        .call_method0(intern!(obj.py(), "__index__"))
        .map_err(|_| not_int())?;
    let v: i128 = index.extract().map_err(|_| not_int())?;
    if v < i128::from(min) || v > i128::from(u64::MAX) {
        return Err(Error::invalid(format!("{name} must be {kind}, got {v}")));
    }
    Ok(v as u64)
}

/// An integer count (`usize`) `>= min`.
///
/// # Errors
/// As [`integer`].
pub fn count(obj: &Bound<'_, PyAny>, name: &str, min: usize) -> Result<usize> {
    let v = integer(obj, name, min as u64)?;
    usize::try_from(v).map_err(|_| Error::invalid(format!("{name} = {v} is too large")))
}

/// A finite real number (Python `int`/`float` or a NumPy scalar; `bool` is rejected).
///
/// # Errors
/// [`Error::Invalid`] naming `name`.
pub fn real(obj: &Bound<'_, PyAny>, name: &str) -> Result<f64> {
    let bad = || {
        Error::invalid(format!(
            "{name} must be a finite real number, got {} ({})",
            repr(obj),
            type_name(obj)
        ))
    };
    if obj.is_instance_of::<PyBool>() || obj.is_instance_of::<PyString>() {
        return Err(bad());
    }
    let v: f64 = if obj.is_instance_of::<PyFloat>() || obj.is_instance_of::<PyInt>() {
        obj.extract().map_err(|_| bad())?
    } else {
        obj.call_method0(intern!(obj.py(), "__float__"))
            .and_then(|f| f.extract())
            .map_err(|_| bad())?
    };
    if v.is_finite() { Ok(v) } else { Err(bad()) }
}

/// A `str` argument.
///
/// # Errors
/// [`Error::Invalid`] naming `name` for anything else.
pub fn string(obj: &Bound<'_, PyAny>, name: &str) -> Result<String> {
    obj.cast::<PyString>()
        .map_err(|_| Error::invalid(format!("{name} must be a str, got {}", type_name(obj))))?
        .extract::<String>()
        .map_err(Error::Python)
}

/// A file-system path: a `str` or an `os.PathLike` of one.
///
/// # Errors
/// [`Error::Invalid`] naming `name` for anything else.
pub fn path(obj: &Bound<'_, PyAny>, name: &str) -> Result<std::path::PathBuf> {
    let py = obj.py();
    let os = py.import(intern!(py, "os"))?;
    let p = os
        .call_method1(intern!(py, "fspath"), (obj,))
        .map_err(|_| {
            Error::invalid(format!(
                "{name} must be a str or os.PathLike, got {}",
                type_name(obj)
            ))
        })?;
    let s = string(&p, name)?;
    Ok(std::path::PathBuf::from(s))
}

/// `repr(obj)`, shortened for messages.
pub fn repr(obj: &Bound<'_, PyAny>) -> String {
    let r = obj
        .repr()
        .map_or_else(|_| "<unrepresentable>".to_string(), |r| r.to_string());
    if r.chars().count() > 60 {
        format!("{}…", r.chars().take(60).collect::<String>())
    } else {
        r
    }
}
