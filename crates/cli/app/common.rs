//! What the subcommands share: the input flags turned into [`ReadOptions`], reading with a
//! report on stderr, the model file, and the thread pool.

use std::path::{Path, PathBuf};

use crate::error::CliError;
use crate::output::Output;
use lfm_kernel::io::{FileKind, Inputs, ReadOptions, SkipFrames, read_inputs};
use lfm_kernel::{FirstPoint, HmmLfm};

use super::args::InputArgs;

/// `n` and the word, plural unless `n` is 1: `plural(1, "state")` is "1 state".
pub fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        format!("1 {word}")
    } else {
        format!("{n} {word}s")
    }
}

/// `; N missing values (P %)` when there are any, for the lines that describe the data.
pub fn missing_note(n_missing: usize, n_data: usize) -> String {
    if n_missing == 0 {
        return String::new();
    }
    format!(
        "; {} ({:.1} % of the values)",
        plural(n_missing, "missing value"),
        100.0 * n_missing as f64 / n_data.max(1) as f64
    )
}

/// Prints a note for the user on stderr.
pub fn note(message: impl std::fmt::Display) {
    eprintln!("hmmlfm: {message}");
}

/// Prints a warning on stderr.
pub fn warn(message: impl std::fmt::Display) {
    eprintln!("hmmlfm: warning: {message}");
}

/// The validated input flags.
pub fn read_options(a: InputArgs) -> Result<ReadOptions, CliError> {
    if !(a.amc_rate > 0.0 && a.amc_rate.is_finite()) {
        return Err(CliError::usage(format!(
            "--amc-rate {}: expected a positive rate in Hz",
            a.amc_rate
        )));
    }
    if let Some(hz) = a.resample
        && !(hz > 0.0 && hz.is_finite())
    {
        return Err(CliError::usage(format!(
            "--resample {hz}: expected a positive rate in Hz"
        )));
    }
    let selection = a.columns.or(a.joints);
    if let Some(sel) = &selection
        && let Some(bad) = sel.iter().find(|s| s.trim().is_empty())
    {
        return Err(CliError::usage(format!(
            "--columns/--joints: empty name {bad:?} in the list"
        )));
    }
    Ok(ReadOptions {
        selection: selection.map(|v| v.into_iter().map(|s| s.trim().to_string()).collect()),
        asf: a.asf,
        skip_frames: a.skip_frames.unwrap_or(SkipFrames::None),
        resample: a.resample,
        amc_rate: a.amc_rate,
    })
}

/// Whether any input is an AMC file.
pub fn any_amc(files: &[PathBuf]) -> bool {
    files.iter().any(|f| FileKind::of(f) == FileKind::Amc)
}

/// Reads the inputs, prints the readers' warnings and what every sequence gives (frames,
/// segments, trailing frames dropped), and refuses a sequence shorter than one segment.
pub fn load_inputs(
    files: &[PathBuf],
    read: &ReadOptions,
    (segment_len, max_len): (usize, usize),
) -> Result<Inputs, CliError> {
    let inputs = read_inputs(files, read)?;
    for w in &inputs.warnings {
        warn(w);
    }
    for s in &inputs.sequences {
        let t = s.trajectory.n_frames();
        let n = s.trajectory.n_segments(segment_len);
        let skipped = match (s.skipped, s.resampled) {
            (0, None) => String::new(),
            (k, None) => format!(" after skipping {k}"),
            (0, Some(hz)) => format!(" after resampling at {hz} Hz"),
            (k, Some(hz)) => format!(" after skipping {k} and resampling at {hz} Hz"),
        };
        if n == 0 {
            return Err(CliError::in_file(
                &s.name,
                format!("{t} frames{skipped}, fewer than one segment of {segment_len} frames"),
            ));
        }
        if max_len > segment_len {
            note(format!(
                "{}: {}{skipped}, in segments of {segment_len}-{max_len} frames{}",
                s.name,
                plural(t, "frame"),
                missing_note(s.trajectory.n_missing(), s.trajectory.as_slice().len())
            ));
            continue;
        }
        let trailing = t - (n * (segment_len - 1) + 1);
        note(format!(
            "{}: {}{skipped} -> {} of {segment_len}; {} dropped{}",
            s.name,
            plural(t, "frame"),
            plural(n, "segment"),
            plural(trailing, "trailing frame"),
            missing_note(s.trajectory.n_missing(), s.trajectory.as_slice().len())
        ));
    }
    Ok(inputs)
}

/// Reads a model, optionally switching its first-point mode.
pub fn load_model(path: &Path, first_point: Option<FirstPoint>) -> Result<HmmLfm, CliError> {
    let model = lfm_kernel::io::read_model(path)?;
    Ok(match first_point {
        Some(fp) if fp != model.emission().first_point() => model.with_first_point(fp),
        _ => model,
    })
}

/// The model's outputs as the default selection, and a check that the inputs have as many.
pub fn inputs_for_model(
    model: &HmmLfm,
    files: &[PathBuf],
    mut read: ReadOptions,
) -> Result<Inputs, CliError> {
    if read.selection.is_none() {
        read.selection = Some(model.outputs().to_vec());
    }
    let inputs = load_inputs(files, &read, model.segment_lengths())?;
    if inputs.outputs.len() != model.outputs().len() {
        return Err(CliError::usage(format!(
            "the inputs give {} outputs ({}), the model has {} ({})",
            inputs.outputs.len(),
            inputs.outputs.join(", "),
            model.outputs().len(),
            model.outputs().join(", ")
        )));
    }
    Ok(inputs)
}

/// Runs `f` in a rayon pool of `threads` threads (the global pool without a number).
pub fn in_pool<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> T + Send,
) -> Result<T, CliError> {
    match threads {
        None => Ok(f()),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| CliError::internal(format!("cannot start {n} threads: {e}")))?;
            Ok(pool.install(f))
        }
    }
}

/// The prologue of `segment` and `score`: refuses an output that is the model file, loads the
/// model (in `first_point` mode if given), reads the inputs with the model's outputs, and
/// refuses an output that is one of the files read.
///
/// # Errors
/// As [`load_model`] and [`inputs_for_model`], and an output path equal to an input.
pub fn model_and_inputs(
    output: &Output,
    model_path: &Path,
    first_point: Option<FirstPoint>,
    files: &[PathBuf],
    read: ReadOptions,
) -> Result<(HmmLfm, Inputs), CliError> {
    output.check_destination([model_path])?;
    let model = load_model(model_path, first_point)?;
    let inputs = inputs_for_model(&model, files, read)?;
    output.check_destination(inputs.files_read.iter().map(PathBuf::as_path))?;
    Ok((model, inputs))
}
