//! `hmmlfm fit FILES… -o model.json`: learn a model, write its JSON, print a summary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::error::CliError;
use crate::output::Output;
use lfm_kernel::io::ReadOptions;
use lfm_kernel::{Constraints, FitOptions, FitWarning, HmmLfm, Termination, Trajectory};

use super::args::{FitArgs, TrainArgs};
use super::common::{
    any_amc, in_pool, load_inputs, missing_note, note, plural, read_options, warn,
};
use super::progress::FitProgress;

/// The validated configuration of `fit`.
pub struct Config {
    files: Vec<PathBuf>,
    read: ReadOptions,
    options: FitOptions,
    output: Output,
    threads: Option<usize>,
}

/// The fit options of the shared fitting flags, with `states` states and `forces` forces, checked.
pub fn fit_options(states: usize, forces: usize, t: TrainArgs) -> Result<FitOptions, CliError> {
    let options = FitOptions::new()
        .n_states(states)
        .n_forces(forces)
        .segment_lengths(t.segment_len.0, t.segment_len.1)
        .times((t.times.0, t.times.1))
        .first_point(t.first_point.into())
        .scale(t.scale)
        .n_init(t.n_init)
        .max_iter(t.max_iter)
        .tol(t.tol)
        .seed(t.seed)
        .init(t.init.into())
        .pseudo_count(t.pseudo_count)
        .repair_share(t.repair_share)
        .max_repairs(t.max_repairs)
        .split_trials(t.split_trials)
        .screen_iter(t.screen_iter)
        .learn_start(t.start)
        .constraints(Constraints {
            fixed: t.fix,
            tied: t.tie,
        })
        .priors(t.prior);
    let options = match t.max_init {
        Some(m) => options.max_init(m),
        None => options,
    };
    options.check().map_err(|e| CliError::from_lfm("", &e))?;
    Ok(options)
}

/// Refuses AMC inputs without a channel selection.
pub fn check_amc_selection(read: &ReadOptions, files: &[PathBuf]) -> Result<(), CliError> {
    if read.selection.is_none() && any_amc(files) {
        return Err(CliError::usage(
            "fitting AMC files needs --joints (all 62 channels are rarely what anyone \
             wants), e.g. --joints ltibia.rx,rtibia.rx,lradius.rx,rradius.rx",
        ));
    }
    Ok(())
}

impl Config {
    /// Validates the flags.
    pub fn new(a: FitArgs) -> Result<Self, CliError> {
        let threads = a.train.threads;
        let options = fit_options(a.states, a.forces, a.train)?;
        let read = read_options(a.input)?;
        check_amc_selection(&read, &a.files)?;
        Ok(Self {
            files: a.files,
            read,
            options,
            output: Output::from_arg(a.output.as_deref()),
            threads,
        })
    }
}

/// The kinds of fit warning, in the order the summary lists them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    ObjectiveDecreased,
    DeadState,
    DeadRow,
    SolverFailed,
    Other,
}

fn kind(w: &FitWarning) -> (Kind, Option<usize>) {
    match w {
        FitWarning::ObjectiveDecreased { .. } => (Kind::ObjectiveDecreased, None),
        FitWarning::DeadState { state, .. } => (Kind::DeadState, Some(*state)),
        FitWarning::DeadTransitionRow { row, .. } => (Kind::DeadRow, Some(*row)),
        FitWarning::MStepSolverFailed { state, .. } => (Kind::SolverFailed, Some(*state)),
        _ => (Kind::Other, None),
    }
}

fn first_detail(w: &FitWarning) -> String {
    match w {
        FitWarning::ObjectiveDecreased {
            iteration,
            previous,
            current,
        } => format!("from {previous} to {current} at M-step {iteration}"),
        FitWarning::DeadState {
            iteration,
            responsibility,
            ..
        } => format!("first at M-step {iteration}, {responsibility:.3e} expected segments"),
        FitWarning::DeadTransitionRow {
            iteration,
            responsibility,
            ..
        } => format!("first at M-step {iteration}, {responsibility:.3e} expected transitions"),
        FitWarning::MStepSolverFailed {
            iteration, reason, ..
        } => format!("first at M-step {iteration}: {reason}"),
        other => format!("{other:?}"),
    }
}

/// One line per kind of warning: how many, which states, the first one, and what to make of it.
fn summarise(warnings: &[FitWarning]) -> Vec<String> {
    let mut kinds: Vec<(Kind, usize, Vec<usize>, &FitWarning)> = Vec::new();
    for w in warnings {
        let (k, state) = kind(w);
        let entry = match kinds.iter_mut().find(|e| e.0 == k) {
            Some(e) => e,
            None => {
                kinds.push((k, 0, Vec::new(), w));
                kinds.last_mut().expect("just pushed")
            }
        };
        entry.1 += 1;
        if let Some(s) = state
            && !entry.2.contains(&s)
        {
            entry.2.push(s);
        }
    }
    kinds.sort_by_key(|e| e.0);
    kinds
        .into_iter()
        .map(|(k, n, mut states, first)| {
            states.sort_unstable();
            let which = states
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ");
            let times = if n == 1 {
                "once".to_string()
            } else {
                format!("{n} times")
            };
            let detail = first_detail(first);
            match k {
                Kind::ObjectiveDecreased => format!(
                    "the objective decreased ({detail}); the model before that M-step was kept. \
                     This points at a numerical problem: please report it with the data"
                ),
                Kind::DeadState => format!(
                    "state{} {which} had almost no segments {times} ({detail}) and kept {} \
                     parameters: the data may not support this many states (try more --n-init, \
                     another --seed or fewer --states)",
                    if states.len() == 1 { "" } else { "s" },
                    if states.len() == 1 { "its" } else { "their" }
                ),
                Kind::DeadRow => format!(
                    "transition row{} {which} had almost no expected transitions {times} \
                     ({detail}) and kept {} values (the states were hardly used)",
                    if states.len() == 1 { "" } else { "s" },
                    if states.len() == 1 { "its" } else { "their" }
                ),
                Kind::SolverFailed => format!(
                    "the M-step optimiser of state{} {which} stopped early {times} ({detail}); \
                     EM went on from its best point, which is harmless unless the fit ended \
                     with \"M-step failed\"",
                    if states.len() == 1 { "" } else { "s" }
                ),
                Kind::Other => format!("{n} other fit warnings ({detail})"),
            }
        })
        .collect()
}

/// Why a state can be unused on the training data after a fit with these options and
/// `n_repairs` repairs in its report (the end of the summary's warning; a variable-length
/// fit's report does not list its fixed-length start's repairs).
fn unused_reason(options: &FitOptions, n_repairs: usize) -> String {
    let s = if n_repairs == 1 { "" } else { "s" };
    if options.get_max_segment_len().is_some() {
        // repairs act in the fixed-length start only (docs/model.md, *Repairs of collapsed
        // states*): EM over segmentations can still empty a state
        "EM over segmentations emptied it after the fixed-length start (repairs act only \
         there, not on variable-length segments)"
            .to_string()
    } else if options.get_repair_share() == 0.0 {
        "repairs are off (--repair-share 0)".to_string()
    } else if n_repairs >= options.get_max_repairs() {
        format!("after {n_repairs} repairs (--max-repairs)")
    } else {
        format!("after {n_repairs} repair{s}; its expected share stayed above --repair-share")
    }
}

/// Runs `fit`.
pub fn run(mut cfg: Config) -> Result<(), CliError> {
    let start = Instant::now();
    let s = cfg.options.get_segment_len();
    let inputs = load_inputs(
        &cfg.files,
        &cfg.read,
        (s, cfg.options.get_max_segment_len().unwrap_or(s)),
    )?;
    if let Some(max) = cfg.options.get_max_segment_len() {
        // the fit starts from the longest segments (docs/model.md, *Variable-length
        // segments*): one sequence must hold one
        let longest = inputs
            .sequences
            .iter()
            .map(|s| s.trajectory.n_frames())
            .max()
            .unwrap_or(0);
        if longest < max {
            return Err(CliError::usage(format!(
                "--segment-len {s}:{max}: no sequence holds a segment of {max} frames (the \
                 longest has {longest}); a variable-length fit starts from one, so MAX must be \
                 at most {longest}"
            )));
        }
    }
    cfg.output
        .check_destination(inputs.files_read.iter().map(PathBuf::as_path))?;
    cfg.options = cfg.options.outputs(Some(inputs.outputs.clone()));
    let trajectories: Vec<Trajectory> = inputs
        .sequences
        .iter()
        .map(|s| s.trajectory.clone())
        .collect();
    let n_segments: usize = trajectories.iter().map(|t| t.n_segments(s)).sum();
    let n_missing: usize = trajectories.iter().map(Trajectory::n_missing).sum();
    let n_data: usize = trajectories.iter().map(|t| t.as_slice().len()).sum();
    note(format!(
        "fitting {} x {} to {} ({}, outputs {}){}",
        plural(cfg.options.get_n_states(), "state"),
        plural(cfg.options.get_n_forces(), "force"),
        plural(trajectories.len(), "sequence"),
        plural(n_segments, "segment"),
        inputs.outputs.join(", "),
        missing_note(n_missing, n_data)
    ));
    let mut progress = FitProgress::new(
        cfg.options.get_n_init(),
        cfg.options.get_max_init(),
        cfg.options.get_max_iter(),
    );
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

    for line in summarise(&report.warnings) {
        warn(line);
    }
    let k = model.n_states();
    if report.restarts.len() > 1 || report.restarts.iter().any(|r| !r.repairs.is_empty()) {
        for (i, r) in report.restarts.iter().enumerate() {
            let used = r.state_weights.iter().filter(|&&w| w >= 0.5).count();
            note(format!(
                "restart {}: objective {:.6}, states used {used} of {k}, {}, {}{}{}",
                i + 1,
                r.objective,
                plural(r.iterations, "iteration"),
                match r.termination {
                    Termination::MaxIterations => "reached --max-iter".to_string(),
                    Termination::Screened => "screened out (another restart went on)".to_string(),
                    other => other.to_string(),
                },
                {
                    let splits = r.repairs.iter().filter(|x| x.split).count();
                    let mut t = match r.repairs.len() - splits {
                        0 => String::new(),
                        1 => ", 1 repair".to_string(),
                        n => format!(", {n} repairs"),
                    };
                    let tried = splits + r.rejected_splits;
                    if tried > 0 {
                        t.push_str(&format!(
                            ", {splits} of {tried} split trial{} kept",
                            if tried == 1 { "" } else { "s" }
                        ));
                    }
                    if r.extrapolations > 0 {
                        t.push_str(&format!(", {}", plural(r.extrapolations, "extrapolation")));
                    }
                    t
                },
                if i == report.restart {
                    ", kept".to_string()
                } else if r.agreement.is_nan() {
                    String::new()
                } else {
                    format!(", segments agree {:.2} with the kept", r.agreement)
                }
            ));
        }
    }
    for r in &report.repairs {
        note(format!(
            "{} before M-step {}: state {} ({:.1} expected segments) refitted to {} segments \
             of state {}{}",
            if r.split {
                "split trial (kept)"
            } else {
                "repair"
            },
            r.iteration,
            r.state,
            r.responsibility,
            r.steps,
            r.donor,
            if r.moved {
                ""
            } else {
                " (failed: it did not move)"
            }
        ));
    }
    let termination = match report.termination {
        Termination::MaxIterations => "reached --max-iter".to_string(),
        Termination::Stopped => "stopped".to_string(),
        other => other.to_string(),
    };
    // how many restarts reached the kept optimum (the confirmation of --max-init)
    let screened = report
        .restarts
        .iter()
        .filter(|r| r.termination == Termination::Screened)
        .count();
    let confirmation = match (report.best_reached, report.restarts.len()) {
        (_, 1) => String::new(),
        (_, n) if screened > 0 => format!(
            "; {screened} of the {n} restarts screened out, at their first evaluation or after {} (--screen-iter)",
            plural(cfg.options.get_screen_iter(), "iteration")
        ),
        (1, n) => format!("; no other of the {n} restarts reached its objective"),
        (k, n) => format!("; {k} of the {n} restarts reached its objective"),
    };
    note(format!(
        "kept restart {} of {}: {termination} after {}{confirmation}",
        report.restart + 1,
        report.restarts.len(),
        plural(report.iterations, "iteration")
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
        let unused: Vec<String> = (0..k)
            .filter(|&j| counts[j] == 0)
            .map(|j| j.to_string())
            .collect();
        if !unused.is_empty() {
            let why = unused_reason(&cfg.options, report.repairs.len());
            warn(format!(
                "state{} {} unused on the training data, {why}",
                if unused.len() == 1 { "" } else { "s" },
                unused.join(", ")
            ));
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

#[cfg(test)]
mod tests {
    use super::unused_reason;
    use lfm_kernel::FitOptions;

    /// The summary's reason for an unused state names what actually happened: repairs off,
    /// exhausted, not triggered, or (variable-length segments) not acting in that stage.
    #[test]
    fn unused_states_are_explained_by_the_fit_that_left_them() {
        let fixed = FitOptions::new();
        assert!(unused_reason(&fixed, 1).contains("after 1 repair;"));
        assert!(unused_reason(&fixed.clone().repair_share(0.0), 0).contains("--repair-share 0"));
        let max = fixed.get_max_repairs();
        assert!(unused_reason(&fixed, max).contains("--max-repairs"));
        let variable = FitOptions::new().segment_lengths(5, 40);
        let why = unused_reason(&variable, 0);
        assert!(why.contains("EM over segmentations"), "{why}");
        assert!(!why.contains("  "), "{why}");
        // one number is the fixed-length model
        let same = FitOptions::new().segment_lengths(10, 10);
        assert!(!unused_reason(&same, 0).contains("segmentations"));
    }
}
