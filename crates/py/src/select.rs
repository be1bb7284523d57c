//! The native half of `hmmlfm.select` (`python/hmmlfm/__init__.py` is the other): a plan of
//! tasks as JSON, one task run on any worker, the table from the results, and the whole
//! selection on this machine. Everything crosses as JSON text, so tasks and results travel to
//! any `concurrent.futures.Executor` (Dask, Ray) and back unchanged.

use lfm_kernel::select::{Summary, Task, TaskResult, default_folds, run_task, summarise};
use lfm_kernel::{Criterion, Plan};
use pyo3::prelude::*;
use serde::Serialize;

use crate::model::{PyHmmLfm, sequences_of};
use crate::{Error, Result};

fn to_json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("selection values serialise")
}

fn from_json<T: serde::de::DeserializeOwned>(text: &str, what: &str) -> Result<T> {
    serde_json::from_str(text).map_err(|e| Error::invalid(format!("{what}: invalid JSON: {e}")))
}

/// The plan of `_select_plan`'s JSON (its `tasks` are derived from it again).
fn plan_of(text: &str) -> Result<Plan> {
    #[derive(serde::Deserialize)]
    struct In {
        plan: Plan,
    }
    Ok(from_json::<In>(text, "plan")?.plan)
}

/// The trajectories `Ys` and the fit options of `template`'s settings.
fn data_and_options(
    template: &Bound<'_, PyHmmLfm>,
    ys: &Bound<'_, PyAny>,
) -> Result<(Vec<lfm_kernel::Trajectory>, lfm_kernel::FitOptions)> {
    let options = template.get().fit_options();
    let (trajs, _) = sequences_of(ys, "Ys", None, None, options.get_segment_len())?;
    Ok((trajs, options))
}

/// The plan and its tasks: `{"plan": …, "tasks": [...]}`.
#[pyfunction]
#[pyo3(signature = (states, forces, folds, criterion, n_sequences))]
pub fn _select_plan(
    states: Vec<usize>,
    forces: Vec<usize>,
    folds: Option<usize>,
    criterion: &str,
    n_sequences: usize,
) -> Result<String> {
    let criterion: Criterion = criterion
        .parse()
        .map_err(|e: lfm_kernel::OptionError| Error::invalid(e.to_string()))?;
    let folds = folds.unwrap_or(default_folds(n_sequences));
    let plan = Plan::new(&states, &forces, folds, criterion, n_sequences)?;
    #[derive(Serialize)]
    struct Out {
        plan: Plan,
        tasks: Vec<Task>,
    }
    Ok(to_json(&Out {
        tasks: plan.tasks(),
        plan,
    }))
}

/// Runs one task with `template`'s settings (its state and force counts are the task's) on
/// the trajectories `Ys`: `(result JSON, model JSON or None)`, the model for a fit to all the
/// data only.
#[pyfunction]
#[pyo3(signature = (template, Ys, task))]
#[allow(non_snake_case)]
pub fn _select_run(
    py: Python<'_>,
    template: &Bound<'_, PyHmmLfm>,
    Ys: &Bound<'_, PyAny>,
    task: &str,
) -> Result<(String, Option<String>)> {
    let task: Task = from_json(task, "task")?;
    let (trajs, options) = data_and_options(template, Ys)?;
    let (result, model, _) = py.detach(|| run_task(&trajs, &options, &task, |_| ()))?;
    let model = task.fold.is_none().then(|| model.to_json());
    Ok((to_json(&result), model))
}

/// The table from the results of the plan's tasks, with the chosen point's fit to all the
/// data: `{"summary": …, "final_task": …}`.
#[pyfunction]
#[pyo3(signature = (plan, results))]
pub fn _select_summary(plan: &str, results: Vec<String>) -> Result<String> {
    let plan = plan_of(plan)?;
    let results: Vec<TaskResult> = results
        .iter()
        .map(|r| from_json(r, "result"))
        .collect::<Result<_>>()?;
    let summary = summarise(&plan, &results)?;
    let row = &summary.rows[summary.best];
    #[derive(Serialize)]
    struct Out<'a> {
        summary: &'a Summary,
        final_task: Task,
    }
    Ok(to_json(&Out {
        final_task: plan.final_task(row.states, row.forces),
        summary: &summary,
    }))
}

/// The whole selection on this machine (parallel, the GIL released): `(summary JSON, [result
/// JSON], final result JSON, model JSON)`.
#[pyfunction]
#[pyo3(signature = (template, Ys, plan))]
#[allow(non_snake_case)]
pub fn _select_local(
    py: Python<'_>,
    template: &Bound<'_, PyHmmLfm>,
    Ys: &Bound<'_, PyAny>,
    plan: &str,
) -> Result<(String, Vec<String>, String, String)> {
    let plan = plan_of(plan)?;
    let (trajs, options) = data_and_options(template, Ys)?;
    let sel = py.detach(|| lfm_kernel::select(&trajs, &options, &plan, |_| ()))?;
    Ok((
        to_json(&sel.summary),
        sel.results.iter().map(to_json).collect(),
        to_json(&sel.chosen),
        sel.model.to_json(),
    ))
}
