//! Model selection: fit every point of a grid of state and force counts, score each point by
//! K-fold cross-validation over sequences (the held-out log-likelihood per frame, in the
//! data's units) or by BIC on all the data, and choose one (`docs/model.md`, *Model
//! selection*).
//!
//! The work is a list of independent [`Task`]s (one fit each) that [`Plan::tasks`] lists,
//! [`run_task`] runs and [`summarise`] turns into a table and a choice; [`select`] does all of
//! it in parallel on this machine. Tasks and their [`TaskResult`]s serialise to JSON, so the
//! same plan can run anywhere (the Python `hmmlfm.select` sends them to any executor) and give
//! the same numbers: a fit depends only on its data, options and seed.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::lfm_error::LfmError;
use crate::model::{FitReport, HmmLfm};
use crate::options::{FitOption, FitOptions, OptionError};
use crate::trajectory::Trajectory;
use hmm::{FitControl, Termination};

/// Folds of a cross-validation when the caller names none (fewer when there are fewer
/// sequences: [`default_folds`]).
pub const DEFAULT_FOLDS: usize = 5;

/// The folds used when the caller names none: [`DEFAULT_FOLDS`], or one per sequence when
/// there are fewer.
pub fn default_folds(n_sequences: usize) -> usize {
    DEFAULT_FOLDS.min(n_sequences)
}

/// The largest number of states or forces a grid may name.
pub const MAX_GRID_VALUE: usize = 1000;

/// How grid points are compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Criterion {
    /// K-fold cross-validation over sequences: the held-out log-likelihood per frame (data
    /// units), averaged over the folds; larger is better.
    #[serde(rename = "heldout")]
    HeldOut,
    /// The BIC of a fit to all the data, `k ln(N) − 2 log L` with `N` the number of training
    /// segments (the observations of the HMM); smaller is better.
    #[serde(rename = "bic")]
    Bic,
}

impl Criterion {
    /// `heldout` or `bic`.
    pub fn name(self) -> &'static str {
        match self {
            Self::HeldOut => "heldout",
            Self::Bic => "bic",
        }
    }
}

impl fmt::Display for Criterion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Criterion {
    type Err = OptionError;
    fn from_str(s: &str) -> Result<Self, OptionError> {
        match s {
            "heldout" => Ok(Self::HeldOut),
            "bic" => Ok(Self::Bic),
            other => Err(OptionError::new(
                FitOption::Criterion,
                format!("{other:?}"),
                "heldout or bic",
            )),
        }
    }
}

/// A validated grid with its folds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// State counts tried, ascending, each once.
    pub states: Vec<usize>,
    /// Force counts tried, ascending, each once.
    pub forces: Vec<usize>,
    /// Folds of the cross-validation (0 with [`Criterion::Bic`]).
    pub folds: usize,
    /// How points are compared.
    pub criterion: Criterion,
    /// Sequences of the data; sequence `i` is held out in fold `i mod folds`.
    pub n_sequences: usize,
}

/// One fit of a selection: `states` × `forces` fitted to the sequences `train` (indices into
/// the data) and scored on `test`; `fold` is `None` for a fit to all the data.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Task {
    /// Number of states.
    pub states: usize,
    /// Number of forces.
    pub forces: usize,
    /// The fold held out, or `None` for a fit to all the sequences.
    pub fold: Option<usize>,
    /// Training sequences.
    pub train: Vec<usize>,
    /// Held-out sequences (empty for a fit to all).
    pub test: Vec<usize>,
}

impl fmt::Display for Task {
    /// `4 states x 2 forces, fold 3` (folds counted from 1), or `…, all data`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let plural = |n: usize, w: &str| {
            if n == 1 {
                format!("1 {w}")
            } else {
                format!("{n} {w}s")
            }
        };
        write!(
            f,
            "{} x {}, ",
            plural(self.states, "state"),
            plural(self.forces, "force")
        )?;
        match self.fold {
            Some(k) => write!(f, "fold {}", k + 1),
            None => f.write_str("all data"),
        }
    }
}

/// What one [`Task`] gave. Log-likelihoods are in the data's units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// The task.
    pub task: Task,
    /// Log-likelihood of the training sequences under the fitted model.
    pub train_log_likelihood: f64,
    /// BIC of the fit ([`FitReport::bic`]).
    pub bic: f64,
    /// Free parameters of the model.
    pub n_free_params: usize,
    /// Training segments (the `N` of the BIC).
    pub n_segments: usize,
    /// Log-likelihood of the held-out sequences (0 without any).
    pub heldout_log_likelihood: f64,
    /// Frames the held-out log-likelihood covers.
    pub heldout_frames: usize,
    /// States that the Viterbi paths of the training sequences use.
    pub states_used: usize,
    /// EM iterations of the kept restart.
    pub iterations: usize,
    /// How the kept restart ended.
    #[serde(with = "crate::model::termination_serde")]
    pub termination: Termination,
    /// Wall-clock seconds of the fit and scoring (the one number that depends on the machine).
    pub seconds: f64,
}

impl TaskResult {
    /// The held-out log-likelihood per frame (NaN without held-out frames).
    pub fn heldout_per_frame(&self) -> f64 {
        if self.heldout_frames == 0 {
            f64::NAN
        } else {
            self.heldout_log_likelihood / self.heldout_frames as f64
        }
    }
}

/// One grid point of a [`Summary`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Number of states.
    pub states: usize,
    /// Number of forces.
    pub forces: usize,
    /// The criterion's value: the mean over folds of the held-out log-likelihood per frame, or
    /// the BIC.
    pub score: f64,
    /// Standard deviation over folds (sample, `n − 1`); `None` with BIC.
    pub sd: Option<f64>,
    /// The value of each fold, in fold order (empty with BIC).
    pub per_fold: Vec<f64>,
    /// The fewest states any of the point's fits used (Viterbi on its training data).
    pub states_used: usize,
    /// Fits of the point that ended converged.
    pub converged: usize,
    /// Fits of the point.
    pub fits: usize,
    /// Seconds of all the point's fits (summed).
    pub seconds: f64,
}

/// The table of a selection and its choice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// How points were compared.
    pub criterion: Criterion,
    /// One row per grid point: states ascending, then forces.
    pub rows: Vec<Row>,
    /// The chosen row: the best score among the points whose every fit used all its states
    /// (the best overall when there is none; then [`Summary::uses_all_states`] is false).
    /// Ties go to the earlier (smaller) point.
    pub best: usize,
    /// Whether every fit of the chosen point used all its states.
    pub uses_all_states: bool,
}

/// A finished selection: the table, every task's result, and the chosen model fitted to all
/// the data with its report.
#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct Selection {
    /// The table and the choice.
    pub summary: Summary,
    /// Every task's result, in [`Plan::tasks`] order.
    pub results: Vec<TaskResult>,
    /// The result of the chosen model's fit to all the data.
    pub chosen: TaskResult,
    /// The chosen model, fitted to all the data.
    pub model: HmmLfm,
    /// Its fit report.
    pub report: FitReport,
}

/// Progress of [`select`]: called after every finished task, from the thread that ran it.
#[derive(Debug, Clone, Copy)]
#[non_exhaustive]
pub struct SelectProgress<'a> {
    /// Tasks finished so far (this one included).
    pub done: usize,
    /// Tasks in all (with the final fit of a held-out selection).
    pub total: usize,
    /// The task just finished.
    pub result: &'a TaskResult,
}

fn grid(values: &[usize], option: FitOption) -> Result<Vec<usize>, LfmError> {
    if values.is_empty() {
        return Err(OptionError::new(option, "[]", "at least one value").into());
    }
    if let Some(v) = values.iter().find(|&&v| v == 0 || v > MAX_GRID_VALUE) {
        return Err(OptionError::new(
            option,
            v,
            format!("whole numbers from 1 to {MAX_GRID_VALUE}"),
        )
        .into());
    }
    let mut v = values.to_vec();
    v.sort_unstable();
    v.dedup();
    Ok(v)
}

impl Plan {
    /// Checks a grid: `states` and `forces` non-empty lists of numbers ≥ 1 (sorted and made
    /// unique here); with [`Criterion::HeldOut`], `2 ≤ folds ≤ n_sequences` (`folds` is
    /// ignored with BIC).
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`] naming `n_states`, `n_forces` or `folds`.
    pub fn new(
        states: &[usize],
        forces: &[usize],
        folds: usize,
        criterion: Criterion,
        n_sequences: usize,
    ) -> Result<Self, LfmError> {
        let states = grid(states, FitOption::NStates)?;
        let forces = grid(forces, FitOption::NForces)?;
        let folds = match criterion {
            Criterion::Bic => 0,
            Criterion::HeldOut => {
                if n_sequences < 2 {
                    return Err(OptionError::new(
                        FitOption::Folds,
                        folds,
                        format!(
                            "at least 2 sequences to hold some out (the data have \
                             {n_sequences}); split the recording or use the BIC criterion"
                        ),
                    )
                    .into());
                }
                if folds < 2 || folds > n_sequences {
                    return Err(OptionError::new(
                        FitOption::Folds,
                        folds,
                        format!(
                            "a number from 2 to {n_sequences} (the number of sequences; each \
                             fold holds out at least one)"
                        ),
                    )
                    .into());
                }
                folds
            }
        };
        Ok(Self {
            states,
            forces,
            folds,
            criterion,
            n_sequences,
        })
    }

    /// Checks a plan built by hand or read from JSON as [`Plan::new`] does.
    ///
    /// # Errors
    /// As [`Plan::new`]; a plan whose grids are not sorted and unique.
    pub fn check(&self) -> Result<(), LfmError> {
        let again = Plan::new(
            &self.states,
            &self.forces,
            self.folds,
            self.criterion,
            self.n_sequences,
        )?;
        if again != *self {
            return Err(OptionError::new(
                FitOption::Task,
                "plan",
                "grids sorted and unique, and 0 folds with BIC (as Plan::new makes them)",
            )
            .into());
        }
        Ok(())
    }

    /// The grid points `(states, forces)`: states ascending, then forces.
    pub fn points(&self) -> Vec<(usize, usize)> {
        self.states
            .iter()
            .flat_map(|&k| self.forces.iter().map(move |&q| (k, q)))
            .collect()
    }

    /// The fits the criterion needs: for each point, one per fold (held out: the sequences
    /// `i` with `i mod folds == fold`), or one fit to all the data with BIC.
    pub fn tasks(&self) -> Vec<Task> {
        let mut tasks = Vec::new();
        for (k, q) in self.points() {
            match self.criterion {
                Criterion::Bic => tasks.push(self.final_task(k, q)),
                Criterion::HeldOut => {
                    for f in 0..self.folds {
                        let (test, train): (Vec<usize>, Vec<usize>) =
                            (0..self.n_sequences).partition(|i| i % self.folds == f);
                        tasks.push(Task {
                            states: k,
                            forces: q,
                            fold: Some(f),
                            train,
                            test,
                        });
                    }
                }
            }
        }
        tasks
    }

    /// The fit of `states` × `forces` to all the sequences.
    pub fn final_task(&self, states: usize, forces: usize) -> Task {
        Task {
            states,
            forces,
            fold: None,
            train: (0..self.n_sequences).collect(),
            test: Vec::new(),
        }
    }
}

/// Runs one task: fits `task.states` × `task.forces` (every other option from `options`) to
/// the training sequences, counts the states their Viterbi paths use, and scores the held-out
/// sequences. `observer` sees the fit's progress as in [`HmmLfm::fit`].
///
/// # Errors
/// [`LfmError::InvalidOption`] (`task`) for indices out of range or no training sequence;
/// the errors of [`HmmLfm::fit`] and [`HmmLfm::score_details`].
pub fn run_task<F, C>(
    trajectories: &[Trajectory],
    options: &FitOptions,
    task: &Task,
    observer: F,
) -> Result<(TaskResult, HmmLfm, FitReport), LfmError>
where
    F: FnMut(&crate::model::FitProgress) -> C,
    C: FitControl,
{
    let n = trajectories.len();
    if task.train.is_empty() {
        return Err(OptionError::new(FitOption::Task, "train = []", "a training sequence").into());
    }
    if let Some(i) = task.train.iter().chain(&task.test).find(|&&i| i >= n) {
        return Err(OptionError::new(
            FitOption::Task,
            format!("sequence {i}"),
            format!("indices below {n} (the number of sequences)"),
        )
        .into());
    }
    let start = Instant::now();
    let pick = |idx: &[usize]| -> Vec<Trajectory> {
        idx.iter().map(|&i| trajectories[i].clone()).collect()
    };
    let train = pick(&task.train);
    let opts = options.clone().n_states(task.states).n_forces(task.forces);
    let (model, report) = HmmLfm::fit(&train, &opts, observer)?;
    let mut counts = vec![0usize; task.states];
    for t in &train {
        for z in model.segment(t)?.states {
            counts[z] += 1;
        }
    }
    let (mut heldout, mut frames) = (0.0, 0);
    for &i in &task.test {
        let s = model.score_details(&trajectories[i])?;
        heldout += s.log_likelihood;
        frames += s.n_frames;
    }
    let result = TaskResult {
        task: task.clone(),
        train_log_likelihood: report.log_likelihood,
        bic: report.bic,
        n_free_params: report.n_free_params,
        n_segments: report.n_segments,
        heldout_log_likelihood: heldout,
        heldout_frames: frames,
        states_used: counts.iter().filter(|&&c| c > 0).count(),
        iterations: report.iterations,
        termination: report.termination,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((result, model, report))
}

/// The table and the choice from the results of [`Plan::tasks`] (in any order; results of
/// other tasks, such as the final fit, are ignored).
///
/// # Errors
/// [`LfmError::InvalidOption`] (`task`) when a task of the plan has no result, or has two.
pub fn summarise(plan: &Plan, results: &[TaskResult]) -> Result<Summary, LfmError> {
    plan.check()?;
    let tasks = plan.tasks();
    let mut rows = Vec::new();
    for (k, q) in plan.points() {
        let mut mine: Vec<&TaskResult> = Vec::new();
        for t in tasks.iter().filter(|t| t.states == k && t.forces == q) {
            let found: Vec<&TaskResult> = results.iter().filter(|r| &r.task == t).collect();
            if found.len() != 1 {
                return Err(OptionError::new(
                    FitOption::Task,
                    t,
                    format!("exactly one result (found {})", found.len()),
                )
                .into());
            }
            mine.push(found[0]);
        }
        let per_fold: Vec<f64> = match plan.criterion {
            Criterion::HeldOut => mine.iter().map(|r| r.heldout_per_frame()).collect(),
            Criterion::Bic => Vec::new(),
        };
        let (score, sd) = match plan.criterion {
            Criterion::Bic => (mine[0].bic, None),
            Criterion::HeldOut => {
                let m = per_fold.len() as f64;
                let mean = per_fold.iter().sum::<f64>() / m;
                let var = per_fold.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0);
                (mean, Some(var.sqrt()))
            }
        };
        rows.push(Row {
            states: k,
            forces: q,
            score,
            sd,
            per_fold,
            states_used: mine.iter().map(|r| r.states_used).min().unwrap_or(0),
            converged: mine
                .iter()
                .filter(|r| r.termination == Termination::Converged)
                .count(),
            fits: mine.len(),
            seconds: mine.iter().map(|r| r.seconds).sum(),
        });
    }
    let better = |a: f64, b: f64| match plan.criterion {
        Criterion::HeldOut => a > b,
        Criterion::Bic => a < b,
    };
    let pick = |eligible: &dyn Fn(&Row) -> bool| -> Option<usize> {
        let mut best: Option<usize> = None;
        for (i, r) in rows.iter().enumerate() {
            if !eligible(r) || !r.score.is_finite() {
                continue;
            }
            if best.is_none_or(|b| better(r.score, rows[b].score)) {
                best = Some(i);
            }
        }
        best
    };
    let (best, uses_all_states) = match pick(&|r: &Row| r.states_used == r.states) {
        Some(b) => (b, true),
        None => match pick(&|_: &Row| true) {
            Some(b) => (b, false),
            None => {
                return Err(OptionError::new(
                    FitOption::Task,
                    "every grid point",
                    "a finite score (every fit's held-out log-likelihood or BIC is infinite or NaN)",
                )
                .into());
            }
        },
    };
    Ok(Summary {
        criterion: plan.criterion,
        rows,
        best,
        uses_all_states,
    })
}

/// Runs a whole selection on this machine: every task of `plan` in parallel (rayon; each fit
/// is itself parallel over its restarts), then the chosen point fitted to all the data (with
/// BIC, the chosen point's fit already is). `options` gives every fit option but the state
/// and force counts. The result does not depend on the number of threads.
///
/// `observer` is called after every finished task, from the thread that ran it; its
/// [`FitControl`] value stops the selection (running fits stop at their next iteration, the
/// others do not start) and [`select`] returns [`LfmError::Stopped`].
///
/// # Errors
/// The first error of a task, in task order; [`LfmError::Stopped`].
pub fn select<F, C>(
    trajectories: &[Trajectory],
    options: &FitOptions,
    plan: &Plan,
    observer: F,
) -> Result<Selection, LfmError>
where
    F: Fn(&SelectProgress<'_>) -> C + Sync,
    C: FitControl,
{
    if trajectories.len() != plan.n_sequences {
        return Err(OptionError::new(
            FitOption::Task,
            format!("{} sequences", trajectories.len()),
            format!("the plan's {}", plan.n_sequences),
        )
        .into());
    }
    options.check()?;
    plan.check()?;
    let tasks = plan.tasks();
    let total = tasks.len() + usize::from(plan.criterion == Criterion::HeldOut);
    let stop = AtomicBool::new(false);
    let done = AtomicUsize::new(0);
    let run = |task: &Task| -> Result<(TaskResult, HmmLfm, FitReport), LfmError> {
        if stop.load(Ordering::Relaxed) {
            return Err(LfmError::Stopped);
        }
        let out = run_task(trajectories, options, task, |_| {
            !stop.load(Ordering::Relaxed)
        })
        .map_err(|e| {
            // a failed fit fails the selection: the other fits need not run on
            stop.store(true, Ordering::Relaxed);
            LfmError::InTask {
                task: task.to_string(),
                source: Box::new(e),
            }
        })?;
        if out.0.termination == Termination::Stopped {
            return Err(LfmError::Stopped);
        }
        let progress = SelectProgress {
            done: done.fetch_add(1, Ordering::Relaxed) + 1,
            total,
            result: &out.0,
        };
        if observer(&progress).stop() {
            stop.store(true, Ordering::Relaxed);
        }
        Ok(out)
    };
    type Outcome = Result<(TaskResult, Option<(HmmLfm, FitReport)>), LfmError>;
    let outcomes: Vec<Outcome> = tasks
        .par_iter()
        .map(|t| {
            run(t).map(|(r, m, rep)| {
                let keep = (plan.criterion == Criterion::Bic).then_some((m, rep));
                (r, keep)
            })
        })
        .collect();
    let mut results = Vec::with_capacity(outcomes.len());
    let mut models = Vec::with_capacity(outcomes.len());
    let mut first_error = None;
    for o in outcomes {
        match o {
            Ok((r, m)) => {
                results.push(r);
                models.push(m);
            }
            // a real error wins over the Stopped of the tasks it stopped
            Err(LfmError::Stopped) => {
                first_error.get_or_insert(LfmError::Stopped);
            }
            Err(e) => {
                if matches!(first_error, None | Some(LfmError::Stopped)) {
                    first_error = Some(e);
                }
            }
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    if stop.load(Ordering::Relaxed) {
        return Err(LfmError::Stopped);
    }
    let summary = summarise(plan, &results)?;
    let row = &summary.rows[summary.best];
    let (chosen, model, report) = match plan.criterion {
        Criterion::Bic => {
            let i = results
                .iter()
                .position(|r| r.task.states == row.states && r.task.forces == row.forces)
                .expect("every point has its result");
            let (m, rep) = models[i].take().expect("kept with BIC");
            (results[i].clone(), m, rep)
        }
        Criterion::HeldOut => run(&plan.final_task(row.states, row.forces))?,
    };
    Ok(Selection {
        summary,
        results,
        chosen,
        model,
        report,
    })
}
