//! `hmmlfm.HmmLfm`: the wrapper of [`lfm_kernel::HmmLfm`].

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError};

use lfm_kernel::constraints::{Fixed, parse_group};
use lfm_kernel::{
    Constraints, FirstPoint, FitOptions, FitProgress, FitReport, FitWarning, HmmLfm, ParamPath,
    PriorChoice, Scale, Trajectory, linspace,
};
use numpy::ndarray::{Array2, Array3};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::PyOSError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString, PyTuple, PyType};

use crate::convert::{self, count, integer, real, real_array, string, trajectory, type_name};
use crate::{Error, Result};

/// What `sample` returns: the trajectory `(T, D)` and the states `(N,)`.
type Sample<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<i64>>);

/// The settings given to the constructor: what [`PyHmmLfm::fit`] uses.
#[derive(Debug, Clone, PartialEq)]
struct Settings {
    n_states: usize,
    n_forces: usize,
    /// The shortest and longest segment (equal: fixed-length segments).
    segment_len: (usize, usize),
    times: (f64, f64),
    first_point: FirstPoint,
    scale: Scale,
    /// `None`: the library default ([`FitOptions::default`]).
    n_init: Option<usize>,
    max_iter: usize,
    tol: f64,
    seed: u64,
    outputs: Option<Vec<String>>,
    /// Fixed and tied parameters (user units).
    constraints: Constraints,
    prior: PriorChoice,
    repair_share: f64,
    split_trials: usize,
    learn_start: bool,
    /// `None`: the library's rule ([`FitOptions::get_max_init`]).
    max_init: Option<usize>,
    /// The screening iterations of variable-length restarts.
    screen_iter: usize,
}

impl Settings {
    fn fit_options(&self) -> FitOptions {
        let default = FitOptions::new();
        let options = FitOptions::new()
            .n_states(self.n_states)
            .n_forces(self.n_forces)
            .segment_lengths(self.segment_len.0, self.segment_len.1)
            .times(self.times)
            .first_point(self.first_point)
            .scale(self.scale)
            .n_init(self.n_init.unwrap_or(default.get_n_init()))
            .max_iter(self.max_iter)
            .tol(self.tol)
            .seed(self.seed)
            .outputs(self.outputs.clone())
            .constraints(self.constraints.clone())
            .priors(self.prior.clone())
            .repair_share(self.repair_share)
            .split_trials(self.split_trials)
            .screen_iter(self.screen_iter)
            .learn_start(self.learn_start);
        match self.max_init {
            Some(m) => options.max_init(m),
            None => options,
        }
    }

    /// The settings that describe a loaded model (fit settings at their defaults).
    fn of_model(model: &HmmLfm) -> Self {
        let em = model.emission();
        let chi = em.sample_locations();
        let default = FitOptions::new();
        Self {
            n_states: model.n_states(),
            n_forces: em.n_forces(),
            segment_len: model.segment_lengths(),
            times: (chi[0], chi[chi.len() - 1]),
            first_point: em.first_point(),
            scale: Scale::MaxAbs,
            n_init: None,
            max_iter: default.get_max_iter(),
            tol: default.get_tol(),
            seed: model.fit_info().map_or(default.get_seed(), |f| f.seed),
            outputs: Some(model.outputs().to_vec()),
            // the model stores them in model units
            constraints: em.constraints().to_model_units(1.0 / model.input_scale()),
            prior: if em.priors().is_empty() {
                PriorChoice::None
            } else {
                PriorChoice::Default
            },
            repair_share: default.get_repair_share(),
            split_trials: default.get_split_trials(),
            learn_start: em.has_start(),
            max_init: None,
            screen_iter: default.get_screen_iter(),
        }
    }
}

fn first_point_of(obj: &Bound<'_, PyAny>) -> Result<FirstPoint> {
    match string(obj, "first_point")?.as_str() {
        "condition" => Ok(FirstPoint::Condition),
        "joint" => Ok(FirstPoint::Joint),
        other => Err(Error::invalid(format!(
            "first_point must be \"condition\" or \"joint\", got {other:?}"
        ))),
    }
}

fn scale_of(obj: &Bound<'_, PyAny>) -> Result<Scale> {
    if obj.is_instance_of::<PyString>() {
        return match string(obj, "scale")?.as_str() {
            "max-abs" => Ok(Scale::MaxAbs),
            "none" => Ok(Scale::None),
            other => Err(Error::invalid(format!(
                "scale must be \"max-abs\", \"none\" or a positive number, got {other:?}"
            ))),
        };
    }
    let v = real(obj, "scale").map_err(|_| {
        Error::invalid(format!(
            "scale must be \"max-abs\", \"none\" or a positive number, got {} ({})",
            convert::repr(obj),
            type_name(obj)
        ))
    })?;
    // the range is checked with every other option (FitOptions::check)
    Ok(Scale::Value(v))
}

fn times_of(obj: &Bound<'_, PyAny>) -> Result<(f64, f64)> {
    let a = real_array(obj, "times", 1, "(2,)").map_err(|_| {
        Error::invalid(format!(
            "times must be a pair (first, last) of sample locations, got {}",
            convert::repr(obj)
        ))
    })?;
    let [t0, t1] = a.data[..] else {
        return Err(Error::invalid(format!(
            "times must be a pair (first, last) of sample locations, got {} values",
            a.data.len()
        )));
    };
    Ok((t0, t1))
}

fn path_of(obj: &Bound<'_, PyAny>, name: &str) -> Result<ParamPath> {
    string(obj, name)?
        .parse()
        .map_err(|e: String| Error::invalid(format!("{name}: {e}")))
}

/// `fix`: a dict `{PARAM: value}`.
fn fix_of(obj: &Bound<'_, PyAny>) -> Result<Vec<Fixed>> {
    let d = obj.cast::<PyDict>().map_err(|_| {
        Error::invalid(format!(
            "fix must be a dict {{parameter: value}}, e.g. {{\"sensitivity\": 1.0}}, got {}",
            type_name(obj)
        ))
    })?;
    let mut out = Vec::new();
    for (k, v) in d.iter() {
        let parameter = path_of(&k, "fix key")?;
        let value = real(&v, &format!("fix[{parameter}]"))?;
        out.push(Fixed { parameter, value });
    }
    Ok(out)
}

/// `tie`: a list whose entries are a str (`"lengthscale"`, `"spring[0],spring[1]"`) or a list
/// of str, one tie group each.
fn tie_of(obj: &Bound<'_, PyAny>) -> Result<Vec<Vec<ParamPath>>> {
    let bad = || {
        Error::invalid(format!(
            "tie must be a list of groups (a str such as \"lengthscale\" or a list of str), got {}",
            convert::repr(obj)
        ))
    };
    if obj.is_instance_of::<PyString>() {
        return Err(bad());
    }
    let mut groups = Vec::new();
    for (i, item) in obj.try_iter().map_err(|_| bad())?.enumerate() {
        let item = item?;
        let name = format!("tie[{i}]");
        let group = if item.is_instance_of::<PyString>() {
            parse_group(&string(&item, &name)?)
                .map_err(|e| Error::invalid(format!("{name}: {e}")))?
        } else {
            let mut g = Vec::new();
            for (j, p) in item.try_iter().map_err(|_| bad())?.enumerate() {
                g.push(path_of(&p?, &format!("{name}[{j}]"))?);
            }
            g
        };
        groups.push(group);
    }
    Ok(groups)
}

fn prior_of(obj: &Bound<'_, PyAny>) -> Result<PriorChoice> {
    let s = string(obj, "prior")?;
    s.parse().map_err(|_| {
        Error::invalid(format!(
            "prior must be \"default\" (weak default priors) or \"none\" (maximum \
             likelihood), got {s:?}"
        ))
    })
}

/// The segment (of `n_segments` with `segment_len` frames) a frame belongs to: a frame
/// shared by two segments to the later one, trailing frames to the last.
fn frame_segment(frame: usize, n_segments: usize, segment_len: usize) -> usize {
    (frame / (segment_len - 1)).min(n_segments - 1)
}

/// The segment of every frame of a trajectory of `n_frames` frames given the segments' first
/// frames: a frame shared by two segments to the later one, trailing frames to the last.
fn frame_segments(start_frames: &[usize], n_frames: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(n_frames);
    let mut seg = 0;
    for f in 0..n_frames {
        while seg + 1 < start_frames.len() && start_frames[seg + 1] <= f {
            seg += 1;
        }
        out.push(seg);
    }
    out
}

/// `segment_len` as Python sees it: an int, or `(min, max)` for variable-length segments.
fn segment_len_object<'py>(py: Python<'py>, (a, b): (usize, usize)) -> PyResult<Bound<'py, PyAny>> {
    if a == b {
        Ok(a.into_pyobject(py)?.into_any())
    } else {
        Ok((a, b).into_pyobject(py)?.into_any())
    }
}

/// `segment_len`: an int `S`, or a pair `(min, max)` of ints.
fn segment_len_of(obj: &Bound<'_, PyAny>) -> Result<(usize, usize)> {
    let pair =
        obj.is_instance_of::<pyo3::types::PyTuple>() || obj.is_instance_of::<pyo3::types::PyList>();
    if !pair {
        let v = count(obj, "segment_len", 0)?;
        return Ok((v, v));
    }
    let items: Vec<Bound<'_, PyAny>> = obj.try_iter()?.collect::<PyResult<_>>()?;
    if items.len() != 2 {
        return Err(Error::invalid(format!(
            "segment_len must be an int S or a pair (min, max), got {} items",
            items.len()
        )));
    }
    Ok((
        count(&items[0], "segment_len[0]", 0)?,
        count(&items[1], "segment_len[1]", 0)?,
    ))
}

/// hmmlearn's `X, lengths`, or a list of arrays, as trajectories. `X` a (T, D) array is one
/// trajectory, or with `lengths` (frame counts summing to T) several concatenated; `X` a list
/// of (T_i, D) arrays is one trajectory each (then `lengths` must be None). Returns them and
/// whether `X` was a list.
pub(crate) fn sequences_of(
    x: &Bound<'_, PyAny>,
    name: &str,
    lengths: Option<&Bound<'_, PyAny>>,
    n_outputs: Option<(usize, &str)>,
    segment_len: usize,
) -> Result<(Vec<Trajectory>, bool)> {
    let lengths = lengths.filter(|l| !l.is_none());
    let is_2d = x.getattr("ndim").and_then(|n| n.extract::<usize>()).ok() == Some(2);
    // a list of trajectories: a Python list or tuple whose first item is a 2-D array or a
    // list of rows (not a row of numbers)
    let seq_like = |o: &Bound<'_, PyAny>| {
        o.is_instance_of::<pyo3::types::PyList>() || o.is_instance_of::<pyo3::types::PyTuple>()
    };
    let ndim = |o: &Bound<'_, PyAny>| o.getattr("ndim").and_then(|n| n.extract::<usize>()).ok();
    let nested_2d = seq_like(x)
        && x.get_item(0).ok().is_some_and(|first| {
            ndim(&first) == Some(2)
                || (seq_like(&first)
                    && first
                        .get_item(0)
                        .ok()
                        .is_some_and(|row| seq_like(&row) || ndim(&row).is_some_and(|n| n >= 1)))
        });
    let empty = !is_2d && !x.is_instance_of::<PyString>() && x.len().ok() == Some(0);
    if empty {
        return Err(Error::invalid(format!(
            "{name} is empty: expected a (T, D) array or a list of them (at least one trajectory)"
        )));
    }
    if !is_2d && nested_2d {
        if lengths.is_some() {
            return Err(Error::invalid(
                "lengths goes with one (T, D) array of concatenated trajectories, not with a \
                 list of arrays",
            ));
        }
        let mut out: Vec<Trajectory> = Vec::new();
        for (i, item) in x.try_iter()?.enumerate() {
            let item = item?;
            let first_like = format!("like {name}[0]");
            let like = out
                .first()
                .map(|t: &Trajectory| (t.n_outputs(), first_like.as_str()))
                .or(n_outputs);
            out.push(trajectory(
                &item,
                &format!("{name}[{i}]"),
                like,
                segment_len,
            )?);
        }
        return Ok((out, true));
    }
    let Some(lengths) = lengths else {
        return Ok((vec![trajectory(x, name, n_outputs, segment_len)?], false));
    };
    let all = trajectory(x, name, n_outputs, 1)?;
    let mut counts = Vec::new();
    for (i, l) in lengths
        .try_iter()
        .map_err(|_| Error::invalid("lengths must be a list of frame counts or None"))?
        .enumerate()
    {
        counts.push(count(&l?, &format!("lengths[{i}]"), 1)?);
    }
    let total: usize = counts.iter().sum();
    if total != all.n_frames() {
        return Err(Error::invalid(format!(
            "lengths sum to {total} frames but {name} has {}",
            all.n_frames()
        )));
    }
    let d = all.n_outputs();
    let mut out = Vec::with_capacity(counts.len());
    let mut start = 0;
    for (i, &n) in counts.iter().enumerate() {
        if n < segment_len {
            return Err(Error::invalid(format!(
                "lengths[{i}] = {n} frames, fewer than one segment of {segment_len} frames"
            )));
        }
        out.push(Trajectory::new(
            d,
            all.as_slice()[start * d..(start + n) * d].to_vec(),
        )?);
        start += n;
    }
    Ok((out, false))
}

/// A Python `bool` (an int is not taken for one).
fn boolean(obj: &Bound<'_, PyAny>, name: &str) -> Result<bool> {
    obj.cast::<pyo3::types::PyBool>()
        .map(|b| b.is_true())
        .map_err(|_| {
            Error::invalid(format!(
                "{name} must be True or False, got {}",
                convert::repr(obj)
            ))
        })
}

fn outputs_of(obj: &Bound<'_, PyAny>) -> Result<Vec<String>> {
    let bad = || {
        Error::invalid(format!(
            "outputs must be a list of str (one name per column) or None, got {}",
            convert::repr(obj)
        ))
    };
    if obj.is_instance_of::<PyString>() {
        return Err(bad());
    }
    let mut names = Vec::new();
    for (i, item) in obj.try_iter().map_err(|_| bad())?.enumerate() {
        names.push(string(&item?, &format!("outputs[{i}]"))?);
    }
    if names.is_empty() {
        return Err(Error::invalid(
            "outputs must not be empty (or None for y0 … y{D-1})",
        ));
    }
    Ok(names)
}

/// The output indices of ``missing``: a list of output names or indices (or one name).
fn missing_of(obj: &Bound<'_, PyAny>, outputs: &[String]) -> Result<Vec<usize>> {
    let items: Vec<Bound<'_, PyAny>> = if obj.is_instance_of::<PyString>() {
        vec![obj.clone()]
    } else {
        obj.try_iter()
            .map_err(|_| {
                Error::invalid(format!(
                    "missing must be a list of output names or indices, got {}",
                    convert::repr(obj)
                ))
            })?
            .collect::<PyResult<Vec<_>>>()?
    };
    let mut idx = Vec::with_capacity(items.len());
    for (i, item) in items.iter().enumerate() {
        let o = if item.is_instance_of::<PyString>() {
            let name = string(item, &format!("missing[{i}]"))?;
            outputs.iter().position(|x| *x == name).ok_or_else(|| {
                Error::invalid(format!(
                    "missing[{i}] = {name:?} is not an output of the model (its outputs: {})",
                    outputs.join(", ")
                ))
            })?
        } else {
            integer(item, &format!("missing[{i}]"), 0)? as usize
        };
        idx.push(o);
    }
    Ok(idx)
}

fn first_point_name(fp: FirstPoint) -> &'static str {
    match fp {
        FirstPoint::Condition => "condition",
        FirstPoint::Joint => "joint",
    }
}

/// Calls the progress callback (if any) with one iteration's progress, then checks for
/// pending signals. `Ok(false)`: the callback returned `False` (stop the fit); `Err`: it raised,
/// or Ctrl-C was pressed (stop the fit, then raise).
fn report_progress(
    py: Python<'_>,
    callback: Option<&Py<PyAny>>,
    p: &FitProgress,
) -> PyResult<bool> {
    let mut go_on = true;
    if let Some(cb) = callback {
        let d = PyDict::new(py);
        d.set_item("restart", p.restart)?;
        d.set_item("iteration", p.iteration)?;
        d.set_item("log_likelihood", p.log_likelihood)?;
        d.set_item("objective", p.objective)?;
        d.set_item("relative_improvement", p.relative_improvement)?;
        d.set_item(
            "stage",
            match p.stage {
                lfm_kernel::FitStage::FixedStart => "fixed_start",
                _ => "em",
            },
        )?;
        let r = cb.call1(py, (d,))?;
        // exactly `False` stops; None (no return) and anything else go on
        go_on = !r.bind(py).is(pyo3::types::PyBool::new(py, false));
    }
    py.check_signals()?;
    Ok(go_on)
}

fn warning_dict<'py>(py: Python<'py>, w: &FitWarning) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match w {
        FitWarning::DeadState {
            iteration,
            state,
            responsibility,
        } => {
            d.set_item("kind", "dead_state")?;
            d.set_item("iteration", iteration)?;
            d.set_item("state", state)?;
            d.set_item("responsibility", responsibility)?;
        }
        FitWarning::DeadTransitionRow {
            iteration,
            row,
            responsibility,
        } => {
            d.set_item("kind", "dead_transition_row")?;
            d.set_item("iteration", iteration)?;
            d.set_item("row", row)?;
            d.set_item("responsibility", responsibility)?;
        }
        FitWarning::ObjectiveDecreased {
            iteration,
            previous,
            current,
        } => {
            d.set_item("kind", "objective_decreased")?;
            d.set_item("iteration", iteration)?;
            d.set_item("previous", previous)?;
            d.set_item("current", current)?;
        }
        FitWarning::MStepSolverFailed {
            iteration,
            state,
            moved,
            reason,
        } => {
            d.set_item("kind", "m_step_solver_failed")?;
            d.set_item("iteration", iteration)?;
            d.set_item("state", state)?;
            d.set_item("moved", moved)?;
            d.set_item("reason", reason)?;
        }
        other => {
            d.set_item("kind", "other")?;
            d.set_item("message", format!("{other:?}"))?;
        }
    }
    Ok(d)
}

fn report_dict<'py>(
    py: Python<'py>,
    model: &HmmLfm,
    report: &FitReport,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("log_likelihood", report.log_likelihood)?;
    d.set_item("log_prior", report.log_prior)?;
    d.set_item("iterations", report.iterations)?;
    d.set_item("termination", report.termination.name())?;
    d.set_item("history", report.history.clone())?;
    d.set_item("objective_history", report.objective_history.clone())?;
    d.set_item("aic", report.aic)?;
    d.set_item("bic", report.bic)?;
    d.set_item("n_free_params", report.n_free_params)?;
    d.set_item("n_segments", report.n_segments)?;
    d.set_item("n_observations", report.n_segments)?;
    d.set_item("n_values", report.n_values)?;
    d.set_item("n_missing", report.n_missing)?;
    d.set_item("restart", report.restart)?;
    let restarts = PyList::empty(py);
    for r in &report.restarts {
        let rd = PyDict::new(py);
        rd.set_item("termination", r.termination.name())?;
        rd.set_item("iterations", r.iterations)?;
        rd.set_item("objective", r.objective)?;
        rd.set_item("state_weights", r.state_weights.clone())?;
        rd.set_item("agreement", r.agreement)?;
        rd.set_item("repairs", r.repairs.len())?;
        rd.set_item("rejected_splits", r.rejected_splits)?;
        rd.set_item("extrapolations", r.extrapolations)?;
        restarts.append(rd)?;
    }
    d.set_item("restarts", restarts)?;
    d.set_item("best_reached", report.best_reached)?;
    let repairs = PyList::empty(py);
    for r in &report.repairs {
        let rd = PyDict::new(py);
        rd.set_item("iteration", r.iteration)?;
        rd.set_item("state", r.state)?;
        rd.set_item("responsibility", r.responsibility)?;
        rd.set_item("donor", r.donor)?;
        rd.set_item("segments", r.steps)?;
        rd.set_item("moved", r.moved)?;
        rd.set_item("split", r.split)?;
        rd.set_item("objective_before", r.objective_before)?;
        rd.set_item("objective_after", r.objective_after)?;
        repairs.append(rd)?;
    }
    d.set_item("repairs", repairs)?;
    let warnings = PyList::empty(py);
    for w in &report.warnings {
        warnings.append(warning_dict(py, w)?)?;
    }
    d.set_item("warnings", warnings)?;
    d.set_item("seed", model.fit_info().map(|f| f.seed))?;
    Ok(d)
}

fn fit_info_dict<'py>(py: Python<'py>, f: &lfm_kernel::FitInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("log_likelihood", f.log_likelihood)?;
    d.set_item("iterations", f.iterations)?;
    d.set_item("termination", f.termination.name())?;
    d.set_item("n_values", f.n_values)?;
    d.set_item("n_missing", f.n_missing)?;
    d.set_item("units", &f.units)?;
    d.set_item("history", f.history.clone())?;
    d.set_item("seed", f.seed)?;
    d.set_item("aic", f.aic)?;
    d.set_item("bic", f.bic)?;
    Ok(d)
}

/// An `OSError` of the right subclass (`FileNotFoundError`, `PermissionError`, …) naming
/// `path`.
fn os_error(e: &std::io::Error, path: &Path) -> Error {
    let shown = path.display().to_string();
    Error::Python(match e.raw_os_error() {
        Some(code) => PyOSError::new_err((code, e.to_string(), shown)),
        None => PyOSError::new_err(format!("{shown}: {e}")),
    })
}

/// `hmmlfm.DEFAULTS`: the library's default of every constructor argument (the one place
/// they are written is `lfm_kernel::defaults`; the command line's `--help` shows the same).
pub fn defaults_dict(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    use lfm_kernel::defaults as d;
    let out = PyDict::new(py);
    out.set_item("n_forces", d::N_FORCES)?;
    out.set_item("segment_len", d::SEGMENT_LEN)?;
    out.set_item("times", d::TIMES)?;
    out.set_item("first_point", d::FIRST_POINT.to_string())?;
    out.set_item("scale", d::SCALE.to_string())?;
    out.set_item("n_init", d::N_INIT)?;
    out.set_item("max_iter", d::MAX_ITER)?;
    out.set_item("tol", d::TOL)?;
    out.set_item("seed", d::SEED)?;
    out.set_item("repair_share", d::REPAIR_SHARE)?;
    out.set_item("split_trials", d::SPLIT_TRIALS)?;
    out.set_item("learn_start", d::LEARN_START)?;
    out.set_item("screen_iter", d::SCREEN_ITER)?;
    Ok(out)
}

/// Writes `text` to `path` with the library's atomic writer; an I/O failure becomes the
/// `OSError` subclass of its error code, naming `path`.
fn write_atomic(path: &Path, text: &str) -> Result<()> {
    lfm_kernel::io::write_atomic(path, text.as_bytes()).map_err(|e| match e.raw_os_error() {
        Some(code) => Error::Python(PyOSError::new_err((
            code,
            e.message().to_string(),
            path.display().to_string(),
        ))),
        None => Error::Python(PyOSError::new_err(e.message().to_string())),
    })
}

/// A hidden Markov model whose states are second-order latent force models (HMM-LFM), for
/// segmenting movement data into motor primitives.
///
/// ``HmmLfm(n_states, n_forces=1, segment_len=20, times=(0.1, 5.1), first_point="condition",
/// scale="max-abs", n_init=None, max_iter=100, tol=1e-6, seed=None, outputs=None, fix=None,
/// tie=None, prior="default", repair_share=0.25, split_trials=1, learn_start=True, max_init=None,
/// screen_iter=3)``
///
/// - ``n_states``: number of hidden states K (primitives).
/// - ``n_forces``: latent forces Q per state.
/// - ``segment_len``: frames per segment S; consecutive segments share one frame, so a
///   trajectory of T frames has N = (T - 1) // (S - 1) segments. A pair ``(min, max)`` asks
///   for variable-length segments whose durations each state learns (``times`` then spans
///   the longest; ``segmentation`` gives the boundaries, ``durations`` the distributions).
/// - ``times``: the first and last within-segment sample location; χ = linspace(first, last,
///   S).
/// - ``first_point``: ``"condition"`` (density of a segment given its first sample) or
///   ``"joint"`` (the original code's density over all samples).
/// - ``scale``: ``"max-abs"`` (divide the data by its largest absolute value), ``"none"`` or a
///   positive number (model value = raw value / scale).
/// - ``n_init``: restarts from seeded initialisations (``None``: the library default, 8).
/// - ``max_iter``, ``tol``: EM iteration limit and relative-improvement tolerance (with
///   variable-length segments each restart's fixed-length start stops at ``1e-3``, or at
///   ``tol`` if that is looser).
/// - ``seed``: seed of every random choice (``None`` means 0: fits are reproducible).
/// - ``outputs``: names of the D columns (default ``y0 … y{D-1}``).
/// - ``fix``: parameters held at a value while fitting, a dict such as ``{"sensitivity": 1.0}``
///   or ``{"states[0].noise_var[2]": 0.01}`` (a missing index or ``*`` means every one; values
///   in the data's units, a noise variance squared). Fixed parameters do not count in AIC/BIC.
/// - ``tie``: groups of parameters that share one value within each state, e.g.
///   ``["lengthscale"]`` (one lengthscale for all forces) or ``["spring[0],spring[1]"]``.
/// - ``prior``: ``"default"`` (weak priors set from the data and ``times``; MAP-EM) or
///   ``"none"`` (maximum likelihood).
/// - ``repair_share``: when EM converges with a state expecting fewer segments than this
///   share of an even split, the state is re-seeded (``0`` turns repairs off; in [0, 1)).
/// - ``split_trials``: rejected split trials per restart, at most (``0`` turns them off).
/// - ``learn_start``: learn each state's distribution of a trajectory's first frame
///   (condition mode), so the first frame is modelled and samples start from it.
/// - ``max_init``: at most this many restarts in all: while no other restart has reached the
///   best objective, ``n_init`` more run (``None``: exactly ``n_init`` restarts;
///   ``fit_report_["best_reached"]`` says how many reached the kept objective).
/// - ``screen_iter``: variable-length fits with several restarts evaluate every restart's
///   start once, run the two best there this many EM iterations over segmentations, then
///   only the better of them goes on (the others end as ``"screened"``); ``max_iter`` or more
///   runs every restart to the end.
///
/// Every invalid input raises ``HmmLfmError`` (a ValueError) naming the argument. Fitting,
/// decoding and sampling release the GIL. Parameters are in model units (data divided by
/// ``input_scale``).
#[pyclass(module = "hmmlfm", name = "HmmLfm", frozen)]
pub struct PyHmmLfm {
    settings: Settings,
    /// The fitted model (replaced whole by `fit` and `__setstate__`; read by everything else).
    model: Mutex<Option<Arc<HmmLfm>>>,
    /// The report of the last `fit` (`fit_report_`).
    report: Mutex<Option<Py<PyDict>>>,
}

impl PyHmmLfm {
    fn with_model(model: HmmLfm) -> Self {
        Self {
            settings: Settings::of_model(&model),
            model: Mutex::new(Some(Arc::new(model))),
            report: Mutex::new(None),
        }
    }

    fn current(&self) -> Option<Arc<HmmLfm>> {
        self.model
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    fn set(&self, model: HmmLfm) {
        *self.model.lock().unwrap_or_else(PoisonError::into_inner) = Some(Arc::new(model));
    }

    /// The fitted model, or `HmmLfmError("model is not fitted ...")`.
    /// The fit options of the constructor's settings.
    pub(crate) fn fit_options(&self) -> FitOptions {
        self.settings.fit_options()
    }

    fn fitted(&self) -> Result<Arc<HmmLfm>> {
        self.current().ok_or_else(|| {
            Error::invalid(
                "model is not fitted: call fit(...) first, or create it with \
                 HmmLfm.from_json / HmmLfm.load",
            )
        })
    }

    /// `X, lengths` (or a list of arrays) as trajectories for the fitted `model`.
    fn sequences_for(
        &self,
        model: &HmmLfm,
        x: &Bound<'_, PyAny>,
        name: &str,
        lengths: Option<&Bound<'_, PyAny>>,
    ) -> Result<Vec<Trajectory>> {
        let like = format!("the model's outputs {}", model.outputs().join(", "));
        Ok(sequences_of(
            x,
            name,
            lengths,
            Some((model.emission().n_outputs(), like.as_str())),
            model.segment_lengths().0,
        )?
        .0)
    }

    /// The result of `f` for `y` (a (T, D) array), or the list of its results for a list of
    /// them.
    fn each<'py>(
        &self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
        f: impl Fn(Python<'py>, &HmmLfm, &Trajectory) -> Result<Bound<'py, PyAny>>,
    ) -> Result<Bound<'py, PyAny>> {
        let m = self.fitted()?;
        let (ts, listed) = {
            let like = format!("the model's outputs {}", m.outputs().join(", "));
            sequences_of(
                y,
                "Y",
                None,
                Some((m.emission().n_outputs(), like.as_str())),
                m.segment_lengths().0,
            )?
        };
        if listed {
            let items = ts
                .iter()
                .map(|t| f(py, &m, t))
                .collect::<Result<Vec<_>>>()?;
            Ok(pyo3::types::PyList::new(py, items)?.into_any())
        } else {
            f(py, &m, &ts[0])
        }
    }

    fn details_dict<'py>(
        py: Python<'py>,
        m: &HmmLfm,
        t: &Trajectory,
    ) -> Result<Bound<'py, PyDict>> {
        let s = py.detach(|| m.score_details(t))?;
        let d = PyDict::new(py);
        d.set_item("log_likelihood", s.log_likelihood)?;
        d.set_item("n_segments", s.n_segments)?;
        d.set_item("n_frames", s.n_frames)?;
        d.set_item("n_values", s.n_values)?;
        d.set_item("per_frame", s.per_frame())?;
        d.set_item("per_segment", PyArray1::from_vec(py, s.per_segment))?;
        Ok(d)
    }

    fn per_state<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&lfm_kernel::LfmState) -> Vec<f64>,
    ) -> Result<Bound<'py, PyArray2<f64>>> {
        let m = self.fitted()?;
        let rows: Vec<Vec<f64>> = m.emission().states().iter().map(f).collect();
        let cols = rows.first().map_or(0, Vec::len);
        let a = Array2::from_shape_fn((rows.len(), cols), |(i, j)| rows[i][j]);
        Ok(PyArray2::from_owned_array(py, a))
    }
}

#[pymethods]
impl PyHmmLfm {
    #[new]
    #[pyo3(
        signature = (
            n_states = None, n_forces = None, segment_len = None, times = None, first_point = None,
            scale = None, n_init = None, max_iter = None, tol = None, seed = None, outputs = None,
            fix = None, tie = None, prior = None, repair_share = None, split_trials = None,
            learn_start = None, max_init = None, screen_iter = None, n_components = None
        ),
        text_signature = "(n_states=None, n_forces=1, segment_len=20, times=(0.1, 5.1), \
                          first_point='condition', scale='max-abs', n_init=None, max_iter=100, \
                          tol=1e-06, seed=None, outputs=None, fix=None, tie=None, \
                          prior='default', repair_share=0.25, split_trials=1, learn_start=True, \
                          max_init=None, screen_iter=3, n_components=None)"
    )]
    #[allow(clippy::too_many_arguments)]
    fn new<'py>(
        n_states: Option<&Bound<'py, PyAny>>,
        n_forces: Option<&Bound<'py, PyAny>>,
        segment_len: Option<&Bound<'py, PyAny>>,
        times: Option<&Bound<'py, PyAny>>,
        first_point: Option<&Bound<'py, PyAny>>,
        scale: Option<&Bound<'py, PyAny>>,
        n_init: Option<&Bound<'py, PyAny>>,
        max_iter: Option<&Bound<'py, PyAny>>,
        tol: Option<&Bound<'py, PyAny>>,
        seed: Option<&Bound<'py, PyAny>>,
        outputs: Option<&Bound<'py, PyAny>>,
        fix: Option<&Bound<'py, PyAny>>,
        tie: Option<&Bound<'py, PyAny>>,
        prior: Option<&Bound<'py, PyAny>>,
        repair_share: Option<&Bound<'py, PyAny>>,
        split_trials: Option<&Bound<'py, PyAny>>,
        learn_start: Option<&Bound<'py, PyAny>>,
        max_init: Option<&Bound<'py, PyAny>>,
        screen_iter: Option<&Bound<'py, PyAny>>,
        n_components: Option<&Bound<'py, PyAny>>,
    ) -> Result<Self> {
        let default = FitOptions::new();
        let given = |o: Option<&Bound<'py, PyAny>>| o.filter(|x| !x.is_none()).cloned();
        // hmmlearn's name for the number of states is accepted too
        let n_states = match (given(n_states), given(n_components)) {
            (Some(a), None) => count(&a, "n_states", 0)?,
            (None, Some(b)) => count(&b, "n_components", 0)?,
            (Some(a), Some(b)) => {
                let (a, b) = (count(&a, "n_states", 0)?, count(&b, "n_components", 0)?);
                if a != b {
                    return Err(Error::invalid(format!(
                        "n_states={a} and n_components={b} disagree: give one of them"
                    )));
                }
                a
            }
            (None, None) => {
                return Err(Error::invalid(
                    "the number of states is required: HmmLfm(n_states) or \
                     HmmLfm(n_components=K)",
                ));
            }
        };
        let tol = match given(tol) {
            Some(t) => real(&t, "tol")?,
            None => default.get_tol(),
        };
        let settings = Settings {
            // types here; ranges in FitOptions::check, below, with every other option
            n_states,
            n_forces: given(n_forces)
                .map_or(Ok(default.get_n_forces()), |x| count(&x, "n_forces", 0))?,
            segment_len: given(segment_len).map_or(
                Ok((default.get_segment_len(), default.get_segment_len())),
                |x| segment_len_of(&x),
            )?,
            times: given(times).map_or(Ok(default.get_times()), |x| times_of(&x))?,
            first_point: given(first_point)
                .map_or(Ok(default.get_first_point()), |x| first_point_of(&x))?,
            scale: given(scale).map_or(Ok(default.get_scale()), |x| scale_of(&x))?,
            n_init: given(n_init).map(|x| count(&x, "n_init", 0)).transpose()?,
            max_iter: given(max_iter)
                .map_or(Ok(default.get_max_iter()), |x| count(&x, "max_iter", 0))?,
            tol,
            seed: given(seed).map_or(Ok(default.get_seed()), |x| integer(&x, "seed", 0))?,
            outputs: given(outputs).map(|x| outputs_of(&x)).transpose()?,
            constraints: Constraints {
                fixed: given(fix)
                    .map(|x| fix_of(&x))
                    .transpose()?
                    .unwrap_or_default(),
                tied: given(tie)
                    .map(|x| tie_of(&x))
                    .transpose()?
                    .unwrap_or_default(),
            },
            prior: given(prior).map_or(Ok(default.get_priors().clone()), |x| prior_of(&x))?,
            repair_share: given(repair_share)
                .map_or(Ok(default.get_repair_share()), |x| real(&x, "repair_share"))?,
            split_trials: given(split_trials).map_or(Ok(default.get_split_trials()), |x| {
                count(&x, "split_trials", 0)
            })?,
            learn_start: given(learn_start).map_or(Ok(default.get_learn_start()), |x| {
                boolean(&x, "learn_start")
            })?,
            max_init: given(max_init)
                .map(|x| count(&x, "max_init", 0))
                .transpose()?,
            screen_iter: given(screen_iter).map_or(Ok(default.get_screen_iter()), |x| {
                count(&x, "screen_iter", 0)
            })?,
        };
        settings.fit_options().check()?;
        Ok(Self {
            settings,
            model: Mutex::new(None),
            report: Mutex::new(None),
        })
    }

    /// Fits the model to trajectories, replacing any previous fit, and returns the model
    /// (hmmlearn's convention; the report is ``fit_report_``). ``X`` is a list of (T_i, D)
    /// arrays, or one (T, D) array: one trajectory, or with ``lengths`` (frame counts summing
    /// to T) several concatenated. Every trajectory needs at least ``segment_len`` frames.
    ///
    /// ``callback``, if given, is called after every EM iteration of every restart with a dict
    /// ``{"restart", "iteration", "log_likelihood", "objective", "relative_improvement"}``
    /// (``relative_improvement`` is None at iteration 0). If it returns ``False`` the fit stops
    /// cleanly: the best model so far is kept and the report's ``termination`` is
    /// ``"stopped"``. If it raises (or Ctrl-C is pressed) the fit stops the same way, the
    /// stopped model is kept (``fit_info["termination"] == "stopped"``) and the exception then
    /// propagates.
    ///
    /// The fit report (``fit_report_``) is a dict with ``log_likelihood`` (of the data in their units),
    /// ``n_values`` (values the density covers), ``iterations``, ``termination``
    /// (``"converged"``, ``"max-iter"``, ``"stopped"``, ``"objective-decreased"`` or
    /// ``"m-step-failed"``), ``history`` (log-likelihood after every iteration, the first entry
    /// being the starting model), ``aic``, ``bic``, ``n_free_params``, ``n_segments``,
    /// ``log_prior`` (of the parameters, MAP-EM), ``objective_history`` (log-likelihood plus
    /// log prior, never decreasing), ``restart`` (the kept one), ``restarts`` (each with
    /// ``termination``, ``iterations``, ``objective``, ``agreement`` — the share of training
    /// segments whose Viterbi state equals the kept restart's after the best relabelling —,
    /// ``state_weights`` — the expected segments per state —, its number of ``repairs``, of
    /// ``rejected_splits`` and of accepted ``extrapolations`` of accelerated EM (variable-length
    /// fits); restarts run in parallel, and the callback sees their iterations
    /// interleaved),
    /// ``repairs`` (of the kept restart:
    /// ``iteration``, ``state``, ``responsibility``, ``donor``, ``segments``, ``moved``,
    /// ``objective_before``, ``objective_after``, ``split`` — an accepted split trial rather
    /// than the repair of a collapsed state), ``warnings`` and ``seed``.
    #[pyo3(signature = (X, lengths = None, callback = None))]
    #[allow(non_snake_case)]
    fn fit<'py>(
        slf: &Bound<'py, Self>,
        X: &Bound<'py, PyAny>,
        lengths: Option<&Bound<'py, PyAny>>,
        callback: Option<&Bound<'py, PyAny>>,
    ) -> Result<Bound<'py, Self>> {
        let py = slf.py();
        let me = slf.get();
        let (trajs, _) = sequences_of(X, "X", lengths, None, me.settings.segment_len.0)?;
        if let Some(o) = &me.settings.outputs
            && o.len() != trajs[0].n_outputs()
        {
            return Err(Error::invalid(format!(
                "outputs names {} columns but the arrays have {}",
                o.len(),
                trajs[0].n_outputs()
            )));
        }
        let callback: Option<Py<PyAny>> = match callback.filter(|c| !c.is_none()) {
            Some(c) if c.is_callable() => Some(c.clone().unbind()),
            Some(c) => {
                return Err(Error::invalid(format!(
                    "callback must be callable or None, got {}",
                    type_name(c)
                )));
            }
            None => None,
        };
        let options = me.settings.fit_options();
        // The callback runs between EM iterations on this thread. A callback that returns
        // False stops the fit cleanly (termination "stopped"); one that raises (or Ctrl-C)
        // stops it the same way, and the exception is raised once the stopped model is kept.
        let mut failure: Option<PyErr> = None;
        let fitted = py.detach(|| {
            HmmLfm::fit(&trajs, &options, |p: &FitProgress| {
                match Python::attach(|py| report_progress(py, callback.as_ref(), p)) {
                    Ok(true) => ControlFlow::Continue(()),
                    Ok(false) => ControlFlow::Break(()),
                    Err(e) => {
                        failure = Some(e);
                        ControlFlow::Break(())
                    }
                }
            })
        });
        let (model, report) = fitted?;
        let d = report_dict(py, &model, &report)?;
        *me.report.lock().expect("report lock") = Some(d.unbind());
        me.set(model);
        if let Some(e) = failure {
            return Err(Error::Python(e));
        }
        Ok(slf.clone())
    }

    /// The report of the last ``fit`` (``None`` before one): the dict described in ``fit``.
    #[getter]
    #[allow(non_snake_case)]
    fn fit_report_(&self, py: Python<'_>) -> Option<Py<PyDict>> {
        self.report
            .lock()
            .expect("report lock")
            .as_ref()
            .map(|d| d.clone_ref(py))
    }

    /// The most likely state of every frame (hmmlearn's ``predict``): ``X`` is a (T, D) array
    /// (several trajectories concatenated when ``lengths`` gives their frame counts) or a list
    /// of arrays; the result is an int64 array with one state per frame, in order. A frame is
    /// given the Viterbi state of its segment; a frame shared by two segments belongs to the
    /// later one, and frames after the last whole segment to the last segment.
    #[pyo3(signature = (X, lengths = None))]
    #[allow(non_snake_case)]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        lengths: Option<&Bound<'py, PyAny>>,
    ) -> Result<Bound<'py, PyArray1<i64>>> {
        Ok(self.decode(py, X, lengths, "viterbi")?.1)
    }

    /// Posterior state probabilities of every frame (hmmlearn's ``predict_proba``): a
    /// (frames, K) float64 array, each frame with its segment's posterior (frames assigned as
    /// in ``predict``). ``X`` and ``lengths`` as in ``predict``.
    #[pyo3(signature = (X, lengths = None))]
    #[allow(non_snake_case)]
    fn predict_proba<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        lengths: Option<&Bound<'py, PyAny>>,
    ) -> Result<Bound<'py, PyArray2<f64>>> {
        Ok(self.score_samples(py, X, lengths)?.1)
    }

    /// hmmlearn's ``score_samples``: ``(log p(X), posteriors)`` with the log-likelihood of all
    /// trajectories (the data's units) and the per-frame posteriors of ``predict_proba``.
    #[pyo3(signature = (X, lengths = None))]
    #[allow(non_snake_case)]
    fn score_samples<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        lengths: Option<&Bound<'py, PyAny>>,
    ) -> Result<(f64, Bound<'py, PyArray2<f64>>)> {
        let m = self.fitted()?;
        let ts = self.sequences_for(&m, X, "X", lengths)?;
        let k = m.n_states();
        let (total, rows) = py.detach(|| -> Result<(f64, Vec<f64>)> {
            let mut total = 0.0;
            let mut rows = Vec::new();
            for t in &ts {
                total += m.score(t)?;
                let g = m.posteriors(t)?;
                for f in 0..t.n_frames() {
                    rows.extend_from_slice(g.row(frame_segment(
                        f,
                        g.rows(),
                        m.emission().segment_len(),
                    )));
                }
            }
            Ok((total, rows))
        })?;
        let n = rows.len() / k;
        let a = Array2::from_shape_vec((n, k), rows).expect("a row-major frames × K buffer");
        Ok((total, PyArray2::from_owned_array(py, a)))
    }

    /// hmmlearn's ``decode``: ``(log_prob, states)`` with one state per frame (frames
    /// assigned as in ``predict``). ``algorithm="viterbi"``: the Viterbi path and its
    /// ``log p(X, z*)``; ``"map"``: each frame's most probable state and ``log p(X)``.
    #[pyo3(signature = (X, lengths = None, algorithm = "viterbi"))]
    #[allow(non_snake_case)]
    fn decode<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        lengths: Option<&Bound<'py, PyAny>>,
        algorithm: &str,
    ) -> Result<(f64, Bound<'py, PyArray1<i64>>)> {
        let m = self.fitted()?;
        let map = match algorithm {
            "viterbi" => false,
            "map" => true,
            other => {
                return Err(Error::invalid(format!(
                    "algorithm must be \"viterbi\" or \"map\", got {other:?}"
                )));
            }
        };
        let ts = self.sequences_for(&m, X, "X", lengths)?;
        let s = m.emission().segment_len();
        let (total, states) = py.detach(|| -> Result<(f64, Vec<i64>)> {
            let mut total = 0.0;
            let mut states = Vec::new();
            for t in &ts {
                let per_segment: Vec<usize> = if map {
                    total += m.score(t)?;
                    let g = m.posteriors(t)?;
                    (0..g.rows())
                        .map(|n| {
                            let row = g.row(n);
                            (0..row.len())
                                .max_by(|&a, &b| row[a].total_cmp(&row[b]).then(b.cmp(&a)))
                                .expect("K > 0")
                        })
                        .collect()
                } else {
                    let v = m.segment(t)?;
                    total += v.log_probability;
                    // frames by the path's own boundaries (variable-length segments)
                    states.extend(
                        frame_segments(&v.start_frames, t.n_frames())
                            .into_iter()
                            .map(|n| v.states[n] as i64),
                    );
                    continue;
                };
                states.extend(
                    (0..t.n_frames())
                        .map(|f| per_segment[frame_segment(f, per_segment.len(), s)] as i64),
                );
            }
            Ok((total, states))
        })?;
        Ok((total, PyArray1::from_vec(py, states)))
    }

    /// The Viterbi segmentation of a (T, D) trajectory: an int64 array with one state per
    /// segment (N = (T - 1) // (S - 1) entries; trailing frames are dropped). A list of
    /// trajectories gives a list of arrays.
    #[pyo3(signature = (Y))]
    #[allow(non_snake_case)]
    fn segment<'py>(&self, py: Python<'py>, Y: &Bound<'py, PyAny>) -> Result<Bound<'py, PyAny>> {
        self.each(py, Y, |py, m, t| {
            let seg = py.detach(|| m.segment(t))?;
            let states: Vec<i64> = seg.states.iter().map(|&s| s as i64).collect();
            Ok(PyArray1::from_vec(py, states).into_any())
        })
    }

    /// The Viterbi segmentation of a (T, D) trajectory with its boundaries: a dict with
    /// ``states``, ``start_frames`` and ``end_frames`` (int64 arrays, one entry per segment;
    /// frames 0-based, a segment's last frame is the next one's first; with variable-length
    /// segments they follow the data) and ``log_probability`` (of the path, the data's units).
    /// A list of trajectories gives a list of dicts.
    #[pyo3(signature = (Y))]
    #[allow(non_snake_case)]
    fn segmentation<'py>(
        &self,
        py: Python<'py>,
        Y: &Bound<'py, PyAny>,
    ) -> Result<Bound<'py, PyAny>> {
        self.each(py, Y, |py, m, t| {
            let seg = py.detach(|| m.segment(t))?;
            let ints = |v: &[usize]| PyArray1::from_vec(py, v.iter().map(|&x| x as i64).collect());
            let d = PyDict::new(py);
            d.set_item("states", ints(&seg.states))?;
            d.set_item("start_frames", ints(&seg.start_frames))?;
            d.set_item("end_frames", ints(&seg.end_frames))?;
            d.set_item("log_probability", seg.log_probability)?;
            Ok(d.into_any())
        })
    }

    /// Posterior state probabilities of every segment of a (T, D) trajectory: an (N, K)
    /// float64 array whose rows sum to 1 (a list of them for a list of trajectories).
    #[pyo3(signature = (Y))]
    #[allow(non_snake_case)]
    fn posteriors<'py>(&self, py: Python<'py>, Y: &Bound<'py, PyAny>) -> Result<Bound<'py, PyAny>> {
        self.each(py, Y, |py, m, t| {
            let g = py.detach(|| m.posteriors(t))?;
            let a = Array2::from_shape_vec((g.rows(), g.cols()), g.into_vec())
                .expect("a row-major N × K buffer");
            Ok(PyArray2::from_owned_array(py, a).into_any())
        })
    }

    /// ``log p(Y)`` of a (T, D) trajectory: the log density of the data in their own units
    /// (the model's ``input_scale`` accounted for), in the model's ``first_point`` mode. As in
    /// hmmlearn, ``X`` may hold several trajectories (``lengths``, or a list): their sum.
    #[pyo3(signature = (Y, lengths = None))]
    #[allow(non_snake_case)]
    fn score(
        &self,
        py: Python<'_>,
        Y: &Bound<'_, PyAny>,
        lengths: Option<&Bound<'_, PyAny>>,
    ) -> Result<f64> {
        let m = self.fitted()?;
        let ts = self.sequences_for(&m, Y, "Y", lengths)?;
        py.detach(|| ts.iter().map(|t| m.score(t)).sum::<Result<f64, _>>())
            .map_err(Into::into)
    }

    /// ``score`` with what it covers: a dict with ``log_likelihood`` (the data's units),
    /// ``n_segments``, ``n_frames`` (frames scored: N·(S−1) in condition mode, N·S in joint
    /// mode), ``n_values`` (frames scored × outputs), ``per_frame`` (log_likelihood /
    /// n_frames) and ``per_segment`` (float64 array: log p(segment n | segments before it),
    /// summing to log_likelihood).
    #[pyo3(signature = (Y))]
    #[allow(non_snake_case)]
    fn score_details<'py>(
        &self,
        py: Python<'py>,
        Y: &Bound<'py, PyAny>,
    ) -> Result<Bound<'py, PyAny>> {
        self.each(py, Y, |py, m, t| {
            Ok(Self::details_dict(py, m, t)?.into_any())
        })
    }

    /// Predicts every frame and output of one (T, D) trajectory after conditioning on its
    /// Viterbi path and every observed value; the outputs in ``missing`` (names or indices)
    /// are treated as unobserved in every frame (``docs/model.md``, *Prediction*).
    ///
    /// Returns a dict: ``mean``, ``sd`` (of an observation, noise included) and
    /// ``sd_noise_free``, float64 arrays of shape (F, D) in the data's units for the
    /// F = N·(S−1)+1 frames the N segments cover; ``states`` (F,) int64, a frame shared by two
    /// segments having the later one's state and prediction; ``segment_states`` (N,) the path
    /// on the observed outputs; ``log_probability`` its log p(Y_observed, z*).
    #[pyo3(signature = (Y, missing = None))]
    #[allow(non_snake_case)]
    fn predict_outputs<'py>(
        &self,
        py: Python<'py>,
        Y: &Bound<'py, PyAny>,
        missing: Option<&Bound<'py, PyAny>>,
    ) -> Result<Bound<'py, PyAny>> {
        let m = self.fitted()?;
        let missing = match missing.filter(|x| !x.is_none()) {
            Some(obj) => missing_of(obj, m.outputs())?,
            None => Vec::new(),
        };
        self.each(py, Y, |py, m, t| {
            let p = py.detach(|| m.predict_outputs(t, &missing))?;
            let (f, d) = (p.n_frames(), p.n_outputs);
            let mat = |v: Vec<f64>| {
                PyArray2::from_owned_array(
                    py,
                    Array2::from_shape_vec((f, d), v).expect("a row-major F × D buffer"),
                )
            };
            let out = PyDict::new(py);
            let states: Vec<i64> = p.states.iter().map(|&s| s as i64).collect();
            let path: Vec<i64> = p.segment_states.iter().map(|&s| s as i64).collect();
            out.set_item("mean", mat(p.mean))?;
            out.set_item("sd", mat(p.sd))?;
            out.set_item("sd_noise_free", mat(p.sd_noise_free))?;
            out.set_item("states", PyArray1::from_vec(py, states))?;
            out.set_item("segment_states", PyArray1::from_vec(py, path))?;
            let starts: Vec<i64> = p.segment_starts.iter().map(|&s| s as i64).collect();
            out.set_item("segment_starts", PyArray1::from_vec(py, starts))?;
            out.set_item("log_probability", p.log_probability)?;
            Ok(out.into_any())
        })
    }

    /// State ``state``'s covariance of one segment over every output and sample location,
    /// ``c² K_yy`` in the data's squared units, as an (S·D, S·D) float64 array, entries
    /// time-major (output d at sample location i is entry i·D + d). With ``conditional``, the
    /// ((S−1)·D)² covariance of the samples after the first given the first (what condition
    /// mode uses); with ``correlation``, correlations.
    #[pyo3(signature = (state, conditional = false, correlation = false))]
    fn covariance<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        conditional: bool,
        correlation: bool,
    ) -> Result<Bound<'py, PyArray2<f64>>> {
        let m = self.fitted()?;
        let k = integer(state, "state", 0)? as usize;
        let c = m.segment_covariance(k, conditional)?;
        let c = if correlation { c.to_correlation() } else { c };
        let n = c.dim();
        Ok(PyArray2::from_owned_array(
            py,
            Array2::from_shape_vec((n, n), c.matrix).expect("a row-major n × n buffer"),
        ))
    }

    /// Samples one trajectory of ``n_segments`` segments from the model, starting at 0.
    ///
    /// Returns ``(Y, states)``: Y of shape (n_segments·(S−1)+1, D) in the user's units (model
    /// values times ``input_scale``) and the int64 states of the segments. Deterministic given
    /// ``seed`` (``None`` means 0). With variable-length segments the durations are drawn
    /// too, so Y has between n_segments·(min−1)+1 and n_segments·(max−1)+1 frames;
    /// ``segmentation(Y)`` decodes its boundaries.
    #[pyo3(signature = (n_segments, seed = None))]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        n_segments: &Bound<'py, PyAny>,
        seed: Option<&Bound<'py, PyAny>>,
    ) -> Result<Sample<'py>> {
        let m = self.fitted()?;
        let n = count(n_segments, "n_segments", 1)?;
        let seed = match seed.filter(|s| !s.is_none()) {
            Some(s) => integer(s, "seed", 0)?,
            None => 0,
        };
        let (y, z) = py.detach(|| m.sample(n, seed))?;
        let (t, d) = (y.n_frames(), y.n_outputs());
        let a = Array2::from_shape_vec((t, d), y.as_slice().to_vec())
            .expect("a row-major T × D buffer");
        let states: Vec<i64> = z.iter().map(|&s| s as i64).collect();
        Ok((
            PyArray2::from_owned_array(py, a),
            PyArray1::from_vec(py, states),
        ))
    }

    /// The model as its JSON document (version 2, ``docs/format.md``; the same files as the
    /// command line's).
    fn to_json(&self) -> Result<String> {
        Ok(self.fitted()?.to_json())
    }

    /// A model from its JSON document (version 1 or 2), e.g. written by ``to_json``, ``save`` or
    /// ``hmmlfm fit``. Invalid documents raise HmmLfmError naming the field.
    #[classmethod]
    #[pyo3(signature = (s))]
    fn from_json(_cls: &Bound<'_, PyType>, py: Python<'_>, s: &Bound<'_, PyAny>) -> Result<Self> {
        let text = string(s, "s")?;
        let model = py.detach(|| HmmLfm::from_json(&text))?;
        Ok(Self::with_model(model))
    }

    /// A model from a JSON file (``str`` or ``os.PathLike``). A missing or unreadable file
    /// raises the corresponding OSError; an invalid document HmmLfmError naming the file and
    /// the field.
    #[classmethod]
    #[pyo3(signature = (path))]
    fn load(_cls: &Bound<'_, PyType>, py: Python<'_>, path: &Bound<'_, PyAny>) -> Result<Self> {
        let path = convert::path(path, "path")?;
        let text = std::fs::read_to_string(&path).map_err(|e| os_error(&e, &path))?;
        let model = py
            .detach(|| HmmLfm::from_json(&text))
            .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
        Ok(Self::with_model(model))
    }

    /// Writes the model's JSON to ``path`` atomically (a temporary file in the same
    /// directory, then a rename).
    #[pyo3(signature = (path))]
    fn save(&self, path: &Bound<'_, PyAny>) -> Result<()> {
        let m = self.fitted()?;
        let path = convert::path(path, "path")?;
        write_atomic(&path, &m.to_json())
    }

    /// Pickling: the constructor arguments and, when fitted, the model JSON and the fit
    /// report (``fit_report_``, ``None`` for a loaded model) as the state.
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(
        Bound<'py, PyType>,
        Bound<'py, PyTuple>,
        Option<(String, Option<Py<PyDict>>)>,
    )> {
        let py = slf.py();
        let me = slf.get();
        let s = &me.settings;
        let scale = match s.scale {
            Scale::MaxAbs => "max-abs".into_pyobject(py)?.into_any(),
            Scale::None => "none".into_pyobject(py)?.into_any(),
            Scale::Value(v) => v.into_pyobject(py)?.into_any(),
        };
        let args = PyTuple::new(
            py,
            [
                s.n_states.into_pyobject(py)?.into_any(),
                s.n_forces.into_pyobject(py)?.into_any(),
                segment_len_object(py, s.segment_len)?,
                (s.times.0, s.times.1).into_pyobject(py)?.into_any(),
                first_point_name(s.first_point)
                    .into_pyobject(py)?
                    .into_any(),
                scale,
                s.n_init.into_pyobject(py)?.into_any(),
                s.max_iter.into_pyobject(py)?.into_any(),
                s.tol.into_pyobject(py)?.into_any(),
                s.seed.into_pyobject(py)?.into_any(),
                s.outputs.clone().into_pyobject(py)?.into_any(),
                {
                    let fix = PyDict::new(py);
                    for f in &s.constraints.fixed {
                        fix.set_item(f.parameter.to_string(), f.value)?;
                    }
                    fix.into_any()
                },
                s.constraints
                    .tied
                    .iter()
                    .map(|g| g.iter().map(ToString::to_string).collect::<Vec<_>>())
                    .collect::<Vec<_>>()
                    .into_pyobject(py)?
                    .into_any(),
                match s.prior {
                    PriorChoice::None => "none",
                    _ => "default",
                }
                .into_pyobject(py)?
                .into_any(),
                s.repair_share.into_pyobject(py)?.into_any(),
                s.split_trials.into_pyobject(py)?.into_any(),
                pyo3::types::PyBool::new(py, s.learn_start)
                    .to_owned()
                    .into_any(),
                s.max_init.into_pyobject(py)?.into_any(),
                s.screen_iter.into_pyobject(py)?.into_any(),
            ],
        )?;
        let state = me.current().map(|m| (m.to_json(), me.fit_report_(py)));
        Ok((slf.get_type(), args, state))
    }

    /// Restores the fitted model and its fit report (the state of ``__reduce__``: a tuple
    /// ``(model JSON, report or None)``, or the JSON alone as pickled by 0.1.0 before the
    /// report travelled).
    fn __setstate__(&self, py: Python<'_>, state: &Bound<'_, PyAny>) -> Result<()> {
        let (text, report) = match state.cast::<PyTuple>() {
            Ok(t) if t.len() == 2 => {
                let report = t.get_item(1)?;
                let report = if report.is_none() {
                    None
                } else {
                    Some(
                        report
                            .cast_into::<PyDict>()
                            .map_err(|_| {
                                Error::invalid("state: the fit report must be a dict or None")
                            })?
                            .unbind(),
                    )
                };
                (string(&t.get_item(0)?, "state")?, report)
            }
            _ => (string(state, "state")?, None),
        };
        let model = py.detach(|| HmmLfm::from_json(&text))?;
        self.set(model);
        *self.report.lock().expect("report lock") = report;
        Ok(())
    }

    fn __repr__(&self) -> String {
        let s = &self.settings;
        let mut r = format!(
            "HmmLfm(n_states={}, n_forces={}, segment_len={}, first_point='{}'",
            s.n_states,
            s.n_forces,
            if s.segment_len.0 == s.segment_len.1 {
                s.segment_len.0.to_string()
            } else {
                format!("({}, {})", s.segment_len.0, s.segment_len.1)
            },
            first_point_name(s.first_point)
        );
        match self.current() {
            Some(m) => r.push_str(&format!(
                ", fitted: outputs=[{}], input_scale={})",
                m.outputs().join(", "),
                m.input_scale()
            )),
            None => r.push_str(", not fitted)"),
        }
        r
    }

    /// Whether the model has parameters (fitted or loaded).
    #[getter]
    fn is_fitted(&self) -> bool {
        self.current().is_some()
    }

    /// Number of hidden states K.
    #[getter]
    fn n_states(&self) -> usize {
        self.current()
            .map_or(self.settings.n_states, |m| m.n_states())
    }

    /// Number of latent forces Q per state.
    #[getter]
    fn n_forces(&self) -> usize {
        self.current()
            .map_or(self.settings.n_forces, |m| m.emission().n_forces())
    }

    /// Segment length S (frames per segment), or ``(min, max)`` for variable-length segments.
    #[getter]
    fn segment_len<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let lens = self
            .current()
            .map_or(self.settings.segment_len, |m| m.segment_lengths());
        segment_len_object(py, lens)
    }

    /// Per-state segment durations of a model with variable-length segments: ``{"min",
    /// "max", "pmf"}`` with ``pmf`` a (K, max - min + 1) array of probabilities; ``None`` for
    /// fixed-length segments (or before fitting).
    #[getter]
    fn durations<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(m) = self.current() else {
            return Ok(None);
        };
        let Some(d) = m.durations() else {
            return Ok(None);
        };
        let out = PyDict::new(py);
        out.set_item("min", d.min)?;
        out.set_item("max", d.max)?;
        let rows: Vec<Vec<f64>> = d.pmf.clone();
        out.set_item("pmf", PyArray2::from_vec2(py, &rows)?)?;
        Ok(Some(out))
    }

    /// Number of outputs D (fitted models only).
    #[getter]
    fn n_outputs(&self) -> Result<usize> {
        Ok(self.fitted()?.emission().n_outputs())
    }

    /// ``"condition"`` or ``"joint"``.
    #[getter]
    fn first_point(&self) -> &'static str {
        first_point_name(
            self.current()
                .map_or(self.settings.first_point, |m| m.emission().first_point()),
        )
    }

    /// Output names (``None`` before fitting when not given to the constructor).
    #[getter]
    fn outputs(&self) -> Option<Vec<String>> {
        self.current()
            .map(|m| m.outputs().to_vec())
            .or_else(|| self.settings.outputs.clone())
    }

    /// Model value = raw value / ``input_scale`` (fitted models only).
    #[getter]
    fn input_scale(&self) -> Result<f64> {
        Ok(self.fitted()?.input_scale())
    }

    /// The within-segment sample locations χ, shape (S,).
    #[getter]
    fn sample_locations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let chi = match self.current() {
            Some(m) => m.emission().sample_locations().to_vec(),
            None => {
                let s = &self.settings;
                linspace(s.times.0, s.times.1, s.segment_len.1)
            }
        };
        PyArray1::from_vec(py, chi)
    }

    /// Initial state probabilities π, shape (K,).
    #[getter]
    fn initial_probs<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray1<f64>>> {
        let m = self.fitted()?;
        Ok(PyArray1::from_vec(py, m.hmm().initial_probs().to_vec()))
    }

    /// Transition matrix A (rows sum to 1), shape (K, K).
    #[getter]
    fn transition_matrix<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        let m = self.fitted()?;
        let a = m.hmm().transition_matrix();
        let arr = Array2::from_shape_vec((a.rows(), a.cols()), a.as_slice().to_vec())
            .expect("a row-major K × K buffer");
        Ok(PyArray2::from_owned_array(py, arr))
    }

    /// hmmlearn's name for ``n_states``.
    #[getter]
    fn n_components(&self) -> usize {
        self.n_states()
    }

    /// hmmlearn's name for ``initial_probs``: π, shape (K,).
    #[getter]
    #[allow(non_snake_case)]
    fn startprob_<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray1<f64>>> {
        self.initial_probs(py)
    }

    /// hmmlearn's name for ``transition_matrix``: A, shape (K, K).
    #[getter]
    #[allow(non_snake_case)]
    fn transmat_<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        self.transition_matrix(py)
    }

    /// Springs B of every state and output, shape (K, D).
    #[getter]
    fn spring<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        self.per_state(py, |s| s.params.spring().to_vec())
    }

    /// Dampers C of every state and output, shape (K, D).
    #[getter]
    fn damper<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        self.per_state(py, |s| s.params.damper().to_vec())
    }

    /// Lengthscales l of every state and latent force, shape (K, Q).
    #[getter]
    fn lengthscale<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        self.per_state(py, |s| s.params.lengthscale().to_vec())
    }

    /// Noise variances σ² of every state and output (model units), shape (K, D).
    #[getter]
    fn noise_var<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f64>>> {
        self.per_state(py, |s| s.noise.as_slice().to_vec())
    }

    /// Sensitivities S of every state, output and latent force, shape (K, D, Q).
    #[getter]
    fn sensitivity<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray3<f64>>> {
        let m = self.fitted()?;
        let em = m.emission();
        let (k, d, q) = (m.n_states(), em.n_outputs(), em.n_forces());
        let states = em.states();
        let a = Array3::from_shape_fn((k, d, q), |(i, j, l)| states[i].params.sensitivity(j, l));
        Ok(PyArray3::from_owned_array(py, a))
    }

    /// The fit summary stored with the model (as in its JSON ``fit`` field), or None.
    #[getter]
    fn fit_info<'py>(&self, py: Python<'py>) -> Result<Option<Bound<'py, PyDict>>> {
        let m = self.fitted()?;
        Ok(m.fit_info().map(|f| fit_info_dict(py, f)).transpose()?)
    }
}

/// Classifies trajectories with one model per class (``docs/model.md``, *Classification*).
///
/// ``models``: a dict ``{name: HmmLfm}`` (or a list of ``(name, HmmLfm)`` pairs), fitted, that
/// score the same values (same outputs, segment length, first-point mode, learned start or
/// none). ``Ys``: a list of (T, D) arrays, or one. ``class_prior``: ``{name: p}`` for every
/// model (positive, normalised; ``None``: uniform).
///
/// Returns one dict per trajectory: ``label`` (the name of largest posterior),
/// ``log_likelihood``, ``per_frame`` and ``posterior`` (dicts by name; log-likelihoods in the
/// data's units) and ``n_frames`` (frames scored).
#[pyfunction]
#[pyo3(signature = (models, Ys, class_prior = None))]
#[allow(non_snake_case)]
pub fn classify<'py>(
    py: Python<'py>,
    models: &Bound<'py, PyAny>,
    Ys: &Bound<'py, PyAny>,
    class_prior: Option<&Bound<'py, PyAny>>,
) -> Result<Vec<Bound<'py, PyDict>>> {
    let pairs: Vec<(Bound<'py, PyAny>, Bound<'py, PyAny>)> = match models.cast::<PyDict>() {
        Ok(d) => d.iter().collect(),
        Err(_) => {
            let bad = || {
                Error::invalid(format!(
                    "models must be a dict {{name: HmmLfm}} or a list of (name, HmmLfm) pairs, \
                     got {}",
                    convert::repr(models)
                ))
            };
            let mut v = Vec::new();
            for item in models.try_iter().map_err(|_| bad())? {
                let item = item?;
                let (a, b): (Bound<'py, PyAny>, Bound<'py, PyAny>) =
                    item.extract().map_err(|_| bad())?;
                v.push((a, b));
            }
            v
        }
    };
    let mut names: Vec<String> = Vec::with_capacity(pairs.len());
    let mut fitted: Vec<Arc<HmmLfm>> = Vec::with_capacity(pairs.len());
    for (i, (name, model)) in pairs.iter().enumerate() {
        let name = string(name, &format!("models name {i}"))?;
        if names.contains(&name) {
            return Err(Error::invalid(format!(
                "models: the name {name:?} is given twice"
            )));
        }
        let m = model.cast::<PyHmmLfm>().map_err(|_| {
            Error::invalid(format!(
                "models[{name:?}] must be an HmmLfm, got {}",
                type_name(model)
            ))
        })?;
        fitted.push(m.get().fitted()?);
        names.push(name);
    }
    let prior = match class_prior.filter(|p| !p.is_none()) {
        None => None,
        Some(p) => {
            let d = p.cast::<PyDict>().map_err(|_| {
                Error::invalid(format!(
                    "class_prior must be a dict {{name: p}} or None, got {}",
                    convert::repr(p)
                ))
            })?;
            let mut v = vec![None; names.len()];
            for (k, x) in d.iter() {
                let k = string(&k, "class_prior key")?;
                let Some(i) = names.iter().position(|n| *n == k) else {
                    return Err(Error::invalid(format!(
                        "class_prior[{k:?}]: not one of the models ({})",
                        names.join(", ")
                    )));
                };
                v[i] = Some(real(&x, &format!("class_prior[{k:?}]"))?);
            }
            if let Some(i) = v.iter().position(Option::is_none) {
                return Err(Error::invalid(format!(
                    "class_prior has no entry for {:?}; give one for every model or None",
                    names[i]
                )));
            }
            Some(
                v.into_iter()
                    .map(|x| x.expect("checked"))
                    .collect::<Vec<f64>>(),
            )
        }
    };
    let refs: Vec<&HmmLfm> = fitted.iter().map(|m| m.as_ref()).collect();
    lfm_kernel::classify::check_comparable(&refs)?;
    let trajectories = match refs.first() {
        Some(m) => {
            let like = format!("the models' outputs {}", m.outputs().join(", "));
            sequences_of(
                Ys,
                "Ys",
                None,
                Some((m.emission().n_outputs(), like.as_str())),
                m.segment_lengths().0,
            )?
            .0
        }
        None => Vec::new(),
    };
    let results = py.detach(|| {
        trajectories
            .iter()
            .map(|t| lfm_kernel::classify(&refs, t, prior.as_deref()))
            .collect::<Result<Vec<_>, _>>()
    })?;
    let by_name = |v: &[f64]| -> Result<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (n, x) in names.iter().zip(v) {
            d.set_item(n, x)?;
        }
        Ok(d)
    };
    results
        .iter()
        .map(|c| {
            let d = PyDict::new(py);
            d.set_item("label", &names[c.label])?;
            d.set_item("log_likelihood", by_name(&c.log_likelihood)?)?;
            d.set_item("per_frame", by_name(&c.per_frame)?)?;
            d.set_item("posterior", by_name(&c.posterior)?)?;
            d.set_item("n_frames", c.n_frames)?;
            Ok(d)
        })
        .collect()
}
