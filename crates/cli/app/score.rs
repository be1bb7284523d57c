//! `hmmlfm score model.json FILES…`: the log-likelihood of every sequence.

use std::path::PathBuf;

use hmmlfm::CliError;
use hmmlfm::input::ReadOptions;
use hmmlfm::output::{Format, Output, ScoreResult, scores_csv, scores_json};
use lfm_kernel::FirstPoint;
use rayon::prelude::*;

use super::args::ScoreArgs;
use super::common::{in_pool, model_and_inputs, note, read_options};

/// The validated configuration of `score`.
pub struct Config {
    model: PathBuf,
    files: Vec<PathBuf>,
    read: ReadOptions,
    output: Output,
    format: Format,
    first_point: Option<FirstPoint>,
    threads: Option<usize>,
}

impl Config {
    /// Validates the flags.
    pub fn new(a: ScoreArgs) -> Result<Self, CliError> {
        let output = Output::from_arg(a.output.as_deref());
        Ok(Self {
            model: a.model,
            files: a.files,
            read: read_options(a.input)?,
            format: Format::choose(a.format.map(Into::into), &output),
            output,
            first_point: a.first_point.map(Into::into),
            threads: a.threads,
        })
    }
}

/// Runs `score`.
pub fn run(cfg: Config) -> Result<(), CliError> {
    let (model, inputs) = model_and_inputs(
        &cfg.output,
        &cfg.model,
        cfg.first_point,
        &cfg.files,
        cfg.read.clone(),
    )?;
    let s = model.emission().segment_len();
    let results = in_pool(cfg.threads, || {
        inputs
            .sequences
            .par_iter()
            .map(|q| {
                let ll = model
                    .score(&q.trajectory)
                    .map_err(|e| CliError::from_lfm(&q.name, &e))?;
                Ok(ScoreResult {
                    sequence: q.name.clone(),
                    segments: q.trajectory.n_segments(s),
                    log_likelihood: ll,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()
    })??;
    let bytes = match cfg.format {
        Format::Csv => scores_csv(&results),
        Format::Json => scores_json(&results),
    };
    cfg.output.write(&bytes)?;
    let total: f64 = results.iter().map(|r| r.log_likelihood).sum();
    note(format!(
        "total log-likelihood {total:.6} over {} sequence{} ({} segments, {} mode, model units)",
        results.len(),
        if results.len() == 1 { "" } else { "s" },
        results.iter().map(|r| r.segments).sum::<usize>(),
        model.emission().first_point()
    ));
    Ok(())
}
