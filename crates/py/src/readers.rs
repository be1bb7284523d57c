//! `hmmlfm.read_amc` and `hmmlfm.read_csv`: the command line's readers (`lfm_kernel::io`).

use std::path::Path;

use lfm_kernel::io::{FileKind, ReadOptions, SkipFrames, read_inputs};
use numpy::PyArray2;
use numpy::ndarray::Array2;
use pyo3::exceptions::PyOSError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use crate::convert::{self, count, real, string};
use crate::{Error, Result};

/// Output names: a list of str, or one comma-separated str.
fn names_of(obj: &Bound<'_, PyAny>, name: &str) -> Result<Vec<String>> {
    let names: Vec<String> = if obj.is_instance_of::<PyString>() {
        string(obj, name)?
            .split(',')
            .map(|s| s.trim().to_string())
            .collect()
    } else {
        let bad = || {
            Error::invalid(format!(
                "{name} must be a list of str or a comma-separated str, got {}",
                convert::repr(obj)
            ))
        };
        let mut v = Vec::new();
        for (i, item) in obj.try_iter().map_err(|_| bad())?.enumerate() {
            v.push(string(&item?, &format!("{name}[{i}]"))?.trim().to_string());
        }
        v
    };
    if names.is_empty() || names.iter().any(String::is_empty) {
        return Err(Error::invalid(format!(
            "{name} must name at least one output, with no empty name, got {}",
            convert::repr(obj)
        )));
    }
    Ok(names)
}

#[allow(clippy::too_many_arguments)]
fn read<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    kind: FileKind,
    selection: Option<&Bound<'py, PyAny>>,
    selection_name: &str,
    asf: Option<&Bound<'py, PyAny>>,
    resample: Option<&Bound<'py, PyAny>>,
    amc_rate: Option<&Bound<'py, PyAny>>,
    skip_frames: Option<&Bound<'py, PyAny>>,
) -> Result<Bound<'py, PyDict>> {
    let given = |o: Option<&Bound<'py, PyAny>>| o.filter(|x| !x.is_none()).cloned();
    let file = convert::path(path, "path")?;
    if FileKind::of(&file) != kind {
        return Err(Error::invalid(match kind {
            FileKind::Amc => format!(
                "read_amc: {} is not an .amc file (read_csv reads CSV)",
                file.display()
            ),
            FileKind::Csv => format!(
                "read_csv: {} is an .amc file (read_amc reads it)",
                file.display()
            ),
        }));
    }
    let resample = given(resample).map(|r| real(&r, "resample")).transpose()?;
    if let Some(hz) = resample
        && hz <= 0.0
    {
        return Err(Error::invalid(format!(
            "resample must be a positive rate in Hz, got {hz}"
        )));
    }
    let amc_rate = given(amc_rate)
        .map(|r| real(&r, "amc_rate"))
        .transpose()?
        .unwrap_or(120.0);
    if amc_rate <= 0.0 {
        return Err(Error::invalid(format!(
            "amc_rate must be a positive rate in Hz, got {amc_rate}"
        )));
    }
    let skip = given(skip_frames)
        .map(|k| count(&k, "skip_frames", 0))
        .transpose()?
        .unwrap_or(0);
    let opts = ReadOptions {
        selection: given(selection)
            .map(|s| names_of(&s, selection_name))
            .transpose()?,
        asf: given(asf)
            .map(|a| convert::path(&a, "asf"))
            .transpose()?
            .into_iter()
            .collect(),
        skip_frames: if skip == 0 {
            SkipFrames::None
        } else {
            SkipFrames::All(skip)
        },
        resample,
        amc_rate,
    };
    let inputs = py
        .detach(|| read_inputs(std::slice::from_ref(&file), &opts))
        .map_err(|e| read_error(&e, &file))?;
    let out = PyDict::new(py);
    let ys: Vec<Bound<'py, PyArray2<f64>>> = inputs
        .sequences
        .iter()
        .map(|s| {
            let t = &s.trajectory;
            PyArray2::from_owned_array(
                py,
                Array2::from_shape_vec((t.n_frames(), t.n_outputs()), t.as_slice().to_vec())
                    .expect("a row-major T × D buffer"),
            )
        })
        .collect();
    let names: Vec<String> = inputs.sequences.iter().map(|s| s.name.clone()).collect();
    let rate = match (resample, kind) {
        (Some(hz), _) => Some(hz),
        (None, FileKind::Amc) => Some(amc_rate),
        (None, FileKind::Csv) => None,
    };
    out.set_item("Y", ys)?;
    out.set_item("names", names)?;
    out.set_item("outputs", inputs.outputs)?;
    out.set_item("frame_rate", rate)?;
    out.set_item("warnings", inputs.warnings)?;
    Ok(out)
}

/// A reader's error: an I/O failure as the `OSError` subclass of its code, anything else as
/// `HmmLfmError` with the command line's message (file, line or field, what was expected).
fn read_error(e: &lfm_kernel::io::ReadError, file: &Path) -> Error {
    match e.raw_os_error() {
        Some(code) => Error::Python(PyOSError::new_err((
            code,
            e.message().to_string(),
            // the file that failed: the skeleton rather than the trial when the ASF is missing
            e.path().unwrap_or(file).display().to_string(),
        ))),
        None => Error::invalid(e.to_string()),
    }
}

/// Reads a CMU Acclaim ``.amc`` file with the command line's reader.
///
/// ``joints``: channels ``bone.dof`` or bone names (all their DOFs), a list or a
/// comma-separated str (default: every channel); ``asf``: the skeleton (default: the single
/// ``*.asf`` beside the file, else in its parent folder); ``resample``: a rate in Hz to
/// interpolate onto (the file's frames are ``amc_rate`` Hz apart); ``skip_frames``: leading
/// frames to drop.
///
/// Returns a dict: ``Y`` (a list with one (T, D) float64 array), ``names`` (the sequence
/// names, as the command line's outputs show them), ``outputs`` (channel names),
/// ``frame_rate`` (Hz) and ``warnings``.
#[pyfunction]
#[pyo3(
    signature = (path, joints = None, asf = None, resample = None, amc_rate = None, skip_frames = None),
    text_signature = "(path, joints=None, asf=None, resample=None, amc_rate=120.0, skip_frames=0)"
)]
pub fn read_amc<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    joints: Option<&Bound<'py, PyAny>>,
    asf: Option<&Bound<'py, PyAny>>,
    resample: Option<&Bound<'py, PyAny>>,
    amc_rate: Option<&Bound<'py, PyAny>>,
    skip_frames: Option<&Bound<'py, PyAny>>,
) -> Result<Bound<'py, PyDict>> {
    read(
        py,
        path,
        FileKind::Amc,
        joints,
        "joints",
        asf,
        resample,
        amc_rate,
        skip_frames,
    )
}

/// Reads a trajectory CSV with the command line's reader (``docs/format.md``: a header row;
/// a ``sequence`` column splits the file into sequences, ``frame``/``time``/``state``/
/// ``segment`` are reserved).
///
/// ``columns``: the output columns, a list or a comma-separated str (default: every other
/// column); ``resample``: a rate in Hz to interpolate onto (needs a ``time`` column);
/// ``skip_frames``: leading frames of every sequence to drop.
///
/// Returns a dict: ``Y`` (a list of (T_i, D) float64 arrays, one per sequence), ``names``
/// (``FILE`` or ``FILE#ID``), ``outputs``, ``frame_rate`` (Hz with ``resample``, else
/// ``None``) and ``warnings``.
#[pyfunction]
#[pyo3(
    signature = (path, columns = None, resample = None, skip_frames = None),
    text_signature = "(path, columns=None, resample=None, skip_frames=0)"
)]
pub fn read_csv<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    columns: Option<&Bound<'py, PyAny>>,
    resample: Option<&Bound<'py, PyAny>>,
    skip_frames: Option<&Bound<'py, PyAny>>,
) -> Result<Bound<'py, PyDict>> {
    read(
        py,
        path,
        FileKind::Csv,
        columns,
        "columns",
        None,
        resample,
        None,
        skip_frames,
    )
}
