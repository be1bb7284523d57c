//! `hmmlfm fit FILES… -o model.json`: learn a model, write its JSON, print a summary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::error::CliError;
use crate::output::Output;
use lfm_kernel::io::ReadOptions;
use lfm_kernel::{FitOptions, FitWarning, HmmLfm, Termination, Trajectory};

use super::args::FitArgs;
use super::common::{any_amc, in_pool, load_inputs, note, read_options, warn};
use super::progress::FitProgress;

/// The validated configuration of `fit`.
pub struct Config {
    files: Vec<PathBuf>,
    read: ReadOptions,
    options: FitOptions,
    output: Output,
    threads: Option<usize>,
}

impl Config {
    /// Validates the flags.
    pub fn new(a: FitArgs) -> Result<Self, CliError> {
        let options = FitOptions::new()
            .n_states(a.states)
            .n_forces(a.forces)
            .segment_len(a.segment_len)
            .times((a.times.0, a.times.1))
            .first_point(a.first_point.into())
            .scale(a.scale)
            .n_init(a.n_init)
            .max_iter(a.max_iter)
            .tol(a.tol)
            .seed(a.seed)
            .init(a.init.into())
            .pseudo_count(a.pseudo_count);
        options.check().map_err(|e| CliError::from_lfm("", &e))?;
        let read = read_options(a.input)?;
        if read.selection.is_none() && any_amc(&a.files) {
            return Err(CliError::usage(
                "fit on AMC files needs --joints (all 62 channels are rarely what anyone \
                 wants), e.g. --joints ltibia.rx,rtibia.rx,lradius.rx,rradius.rx",
            ));
        }
        Ok(Self {
            files: a.files,
            read,
            options,
            output: Output::from_arg(a.output.as_deref()),
            threads: a.threads,
        })
    }
}

fn describe(w: &FitWarning) -> String {
    match w {
        FitWarning::DeadState {
            iteration,
            state,
            responsibility,
        } => format!(
            "state {state} had responsibility {responsibility:.3e} before M-step {iteration} \
             and kept its parameters"
        ),
        FitWarning::DeadTransitionRow {
            iteration,
            row,
            responsibility,
        } => format!(
            "row {row} of the transition matrix had {responsibility:.3e} expected transitions \
             before M-step {iteration} and was kept"
        ),
        FitWarning::ObjectiveDecreased {
            iteration,
            previous,
            current,
        } => format!(
            "the objective decreased from {previous} to {current} at M-step {iteration}; the \
             model before that M-step was kept"
        ),
        FitWarning::MStepSolverFailed {
            iteration,
            state,
            moved,
            reason,
        } => format!(
            "the optimiser of state {state} failed at M-step {iteration} ({reason}); {}",
            if *moved {
                "its best improving point was kept"
            } else {
                "the state kept its parameters"
            }
        ),
        other => format!("{other:?}"),
    }
}

/// Runs `fit`.
pub fn run(mut cfg: Config) -> Result<(), CliError> {
    let start = Instant::now();
    let s = cfg.options.get_segment_len();
    let inputs = load_inputs(&cfg.files, &cfg.read, s)?;
    cfg.output
        .check_destination(inputs.files_read.iter().map(PathBuf::as_path))?;
    cfg.options = cfg.options.outputs(Some(inputs.outputs.clone()));
    let trajectories: Vec<Trajectory> = inputs
        .sequences
        .iter()
        .map(|s| s.trajectory.clone())
        .collect();
    let n_segments: usize = trajectories.iter().map(|t| t.n_segments(s)).sum();
    note(format!(
        "fitting {} states x {} force{} to {} sequence{} ({n_segments} segments, outputs {})",
        cfg.options.get_n_states(),
        cfg.options.get_n_forces(),
        if cfg.options.get_n_forces() == 1 {
            ""
        } else {
            "s"
        },
        trajectories.len(),
        if trajectories.len() == 1 { "" } else { "s" },
        inputs.outputs.join(", ")
    ));
    let mut progress = FitProgress::new(cfg.options.get_n_init(), cfg.options.get_max_iter());
    let options = &cfg.options;
    let fitted = in_pool(cfg.threads, || {
        let fitted = HmmLfm::fit(&trajectories, options, |p| progress.update(p));
        fitted.map(|(model, report)| {
            // for the summary only: a failure here does not fail the fit
            let used: Option<Vec<Vec<usize>>> = trajectories
                .iter()
                .map(|t| model.segment(t).map(|v| v.states))
                .collect::<Result<_, _>>()
                .ok();
            (model, report, used)
        })
    })?;
    progress.finish();
    let (model, report, paths) = fitted.map_err(|e| CliError::from_lfm("fit", &e))?;
    cfg.output
        .write(lfm_kernel::io::model_json(&model).as_bytes())?;

    for w in report.warnings.iter().take(5) {
        warn(describe(w));
    }
    if report.warnings.len() > 5 {
        warn(format!(
            "… and {} more fit warnings",
            report.warnings.len() - 5
        ));
    }
    let k = model.n_states();
    let termination = match report.termination {
        Termination::MaxIterations => "reached --max-iter".to_string(),
        Termination::Stopped => "stopped".to_string(),
        other => other.to_string(),
    };
    note(format!(
        "kept restart {} of {}: {termination} after {} iterations",
        report.restart + 1,
        report.restarts.len(),
        report.iterations
    ));
    note(format!(
        "log-likelihood {:.6} of the data in their units ({} values, {:.6} per frame), AIC \
         {:.3}, BIC {:.3} ({} free parameters, {} segments; input_scale {})",
        report.log_likelihood,
        report.n_values,
        report.log_likelihood * model.outputs().len() as f64 / report.n_values as f64,
        report.aic,
        report.bic,
        report.n_free_params,
        report.n_segments,
        model.input_scale()
    ));
    if let Some(paths) = paths {
        let mut counts = vec![0usize; k];
        for z in paths.iter().flatten() {
            counts[*z] += 1;
        }
        note(format!(
            "states used (Viterbi on the training data): {} of {k}; segments per state: {}",
            counts.iter().filter(|&&c| c > 0).count(),
            counts
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let dest = cfg
        .output
        .path()
        .map_or_else(|| "stdout".to_string(), |p: &Path| p.display().to_string());
    note(format!(
        "time {:.1} s; model written to {dest}",
        start.elapsed().as_secs_f64()
    ));
    Ok(())
}
