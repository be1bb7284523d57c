//! `hmmlfm select FILES… --states 2:6 [--forces 1:3] [--folds K] [--criterion heldout|bic]`:
//! fit every grid point, compare them, write the chosen model and the table.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use lfm_kernel::io::ReadOptions;
use lfm_kernel::select::{SelectProgress, TaskResult};
use lfm_kernel::{Criterion, FitOptions, Plan, Trajectory};

use crate::error::CliError;
use crate::output::{Format, Output, selection_csv, selection_json};

use super::args::SelectArgs;
use super::common::{in_pool, load_inputs, note, plural, read_options, warn};
use super::fit::{check_amc_selection, fit_options};

/// The validated configuration of `select`.
pub struct Config {
    files: Vec<PathBuf>,
    read: ReadOptions,
    options: FitOptions,
    states: Vec<usize>,
    forces: Vec<usize>,
    folds: Option<usize>,
    criterion: Criterion,
    output: Output,
    table: Option<Output>,
    threads: Option<usize>,
}

impl Config {
    /// Validates the flags.
    pub fn new(a: SelectArgs) -> Result<Self, CliError> {
        let threads = a.train.threads;
        // the grid's first point stands in for the state and force counts; each fit sets its own
        let options = fit_options(a.states.0[0], a.forces.0[0], a.train)?;
        let read = read_options(a.input)?;
        check_amc_selection(&read, &a.files)?;
        let output = Output::from_arg(a.output.as_deref());
        let table = a.table.as_deref().map(|p| Output::from_arg(Some(p)));
        if let (Some(Output::File(t)), Output::File(o)) = (&table, &output)
            && crate::output::same_destination(t, o)
        {
            return Err(CliError::usage(format!(
                "--table {}: the same file as -o; give the table its own name",
                t.display()
            )));
        }
        if matches!(table, Some(Output::Stdout)) {
            return Err(CliError::usage(
                "--table -: the table goes to a file (stdout carries the model unless -o is given)",
            ));
        }
        if a.folds.is_some() && a.criterion == Criterion::Bic {
            warn(
                "--folds has no effect with --criterion bic (every point is fitted to all the data)",
            );
        }
        Ok(Self {
            files: a.files,
            read,
            options,
            states: a.states.0,
            forces: a.forces.0,
            folds: a.folds,
            criterion: a.criterion,
            output,
            table,
            threads,
        })
    }
}

/// One line about a finished fit.
fn describe(r: &TaskResult) -> String {
    let what = match r.task.fold {
        Some(_) => format!(
            "held-out log-likelihood {:.4} per frame ({} frames)",
            r.heldout_per_frame(),
            r.heldout_frames
        ),
        None => format!("BIC {:.3}", r.bic),
    };
    format!(
        "{}: {what}; states used {} of {}, {} ({:.1} s)",
        r.task,
        r.states_used,
        r.task.states,
        ended(r),
        r.seconds
    )
}

/// "converged after 20 iterations", "reached --max-iter (100 iterations)", ….
fn ended(r: &TaskResult) -> String {
    match r.termination {
        lfm_kernel::Termination::MaxIterations => {
            format!("reached --max-iter ({})", plural(r.iterations, "iteration"))
        }
        other => format!("{other} after {}", plural(r.iterations, "iteration")),
    }
}

/// The table on stderr.
fn print_table(s: &lfm_kernel::select::Summary, folds: usize) {
    let head = match s.criterion {
        Criterion::HeldOut => format!("held-out per frame (mean ± sd, {folds} folds)"),
        Criterion::Bic => "BIC".to_string(),
    };
    note(format!(
        "{:>6} {:>6}  {head:<40} {:>11} {:>9} {:>9}",
        "states", "forces", "states used", "converged", "time"
    ));
    for (i, r) in s.rows.iter().enumerate() {
        let score = match r.sd {
            Some(sd) => format!("{:.4} ± {sd:.4}", r.score),
            None => format!("{:.3}", r.score),
        };
        note(format!(
            "{:>6} {:>6}  {score:<40} {:>11} {:>9} {:>8.1}s{}",
            r.states,
            r.forces,
            format!("{} of {}", r.states_used, r.states),
            format!("{} of {}", r.converged, r.fits),
            r.seconds,
            if i == s.best { "  <- chosen" } else { "" }
        ));
    }
}

/// Runs `select`.
pub fn run(cfg: Config) -> Result<(), CliError> {
    let start = Instant::now();
    let s = cfg.options.get_segment_len();
    let inputs = load_inputs(
        &cfg.files,
        &cfg.read,
        (s, cfg.options.get_max_segment_len().unwrap_or(s)),
    )?;
    let read_files = || inputs.files_read.iter().map(PathBuf::as_path);
    cfg.output.check_destination(read_files())?;
    if let Some(t) = &cfg.table {
        t.check_destination_of("--table", read_files())?;
    }
    let options = cfg.options.clone().outputs(Some(inputs.outputs.clone()));
    let trajectories: Vec<Trajectory> = inputs
        .sequences
        .iter()
        .map(|s| s.trajectory.clone())
        .collect();
    let n = trajectories.len();
    let folds = cfg.folds.unwrap_or(lfm_kernel::select::default_folds(n));
    let plan = Plan::new(&cfg.states, &cfg.forces, folds, cfg.criterion, n)
        .map_err(|e| CliError::from_lfm("", &e))?;
    let tasks = plan.tasks().len() + usize::from(cfg.criterion == Criterion::HeldOut);
    note(format!(
        "selecting among {} ({} x {}) on {} by {}: {}",
        plural(plan.points().len(), "grid point"),
        plural_list(&plan.states, "state"),
        plural_list(&plan.forces, "force"),
        plural(n, "sequence"),
        match cfg.criterion {
            Criterion::HeldOut =>
                format!("{folds}-fold cross-validation (sequence i held out in fold i mod {folds})"),
            Criterion::Bic => "BIC".to_string(),
        },
        plural(tasks, "fit")
    ));

    let terminal = std::io::stderr().is_terminal();
    let bar = ProgressBar::with_draw_target(
        Some(tasks as u64),
        if terminal {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("[{elapsed_precise}] {bar:24} fit {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    if terminal {
        bar.enable_steady_tick(Duration::from_millis(250));
    }
    let lines = Mutex::new(());
    let observer = |p: &SelectProgress<'_>| {
        let line = format!("hmmlfm: fit {}/{}: {}", p.done, p.total, describe(p.result));
        let _guard = lines
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if terminal {
            bar.println(line);
        } else {
            eprintln!("{line}");
        }
        bar.inc(1);
    };
    let selection = in_pool(cfg.threads, || {
        lfm_kernel::select(&trajectories, &options, &plan, observer)
    })?;
    bar.finish_and_clear();
    let selection = selection.map_err(|e| CliError::from_lfm("select", &e))?;
    let summary = &selection.summary;
    print_table(summary, folds);
    let row = &summary.rows[summary.best];
    if !summary.uses_all_states {
        warn(format!(
            "no grid point used all its states in every fit; chose the best, {} x {}, which \
             used {} (try fewer states)",
            plural(row.states, "state"),
            plural(row.forces, "force"),
            row.states_used
        ));
    }
    let c = &selection.chosen;
    note(format!(
        "chosen: {} x {}; fitted to all {}: log-likelihood {:.6}, BIC {:.3}, states used {} \
         of {}, {}",
        plural(row.states, "state"),
        plural(row.forces, "force"),
        plural(n, "sequence"),
        c.train_log_likelihood,
        c.bic,
        c.states_used,
        row.states,
        ended(c)
    ));
    if c.states_used < row.states {
        warn(format!(
            "the chosen model's fit to all the data uses {} of its {} states",
            c.states_used, row.states
        ));
    }
    cfg.output
        .write(lfm_kernel::io::model_json(&selection.model).as_bytes())?;
    if let Some(t) = &cfg.table {
        let bytes = match Format::choose(None, t) {
            Format::Csv => selection_csv(summary, &selection.results),
            Format::Json => selection_json(&plan, summary, &selection.results, c),
        };
        t.write_of("--table", &bytes)?;
    }
    note(format!(
        "time {:.1} s; model written to {}{}",
        start.elapsed().as_secs_f64(),
        cfg.output
            .path()
            .map_or("stdout".to_string(), |p| p.display().to_string()),
        cfg.table
            .as_ref()
            .and_then(|t| t.path())
            .map_or(String::new(), |p| format!(
                "; table written to {}",
                p.display()
            ))
    ));
    Ok(())
}

/// "2–6 states", "1 force", "2, 3, 5 states".
fn plural_list(v: &[usize], word: &str) -> String {
    let contiguous = v.windows(2).all(|w| w[1] == w[0] + 1);
    match v {
        [one] => plural(*one, word),
        [a, .., b] if contiguous => format!("{a}–{b} {word}s"),
        _ => format!(
            "{} {word}s",
            v.iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}
