//! `hmmlfm score model.json FILES…`: the log-likelihood of every sequence.

use std::path::PathBuf;

use crate::error::CliError;
use crate::output::{
    Format, Output, ScoreResult, ScoreTotal, SegmentScore, scores_csv, scores_json,
};
use lfm_kernel::FirstPoint;
use lfm_kernel::io::ReadOptions;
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
    per_segment: bool,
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
            per_segment: a.per == Some(super::args::PerArg::Segment),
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
    let results = in_pool(cfg.threads, || {
        inputs
            .sequences
            .par_iter()
            .map(|q| {
                let fail = |e: lfm_kernel::LfmError| CliError::from_lfm(&q.name, &e);
                let details = model.score_details(&q.trajectory).map_err(fail)?;
                let per_segment = if cfg.per_segment {
                    if let Some(d) = model.durations() {
                        return Err(CliError::usage(format!(
                            "--per segment needs fixed-length segments; the model's segments \
                             have {}-{} frames",
                            d.min, d.max
                        )));
                    }
                    let path = model.segment(&q.trajectory).map_err(fail)?;
                    Some(
                        details
                            .per_segment
                            .iter()
                            .enumerate()
                            .map(|(n, &ll)| SegmentScore {
                                segment: n,
                                start_frame: path.start_frames[n],
                                end_frame: path.end_frames[n],
                                state: path.states[n],
                                log_likelihood: ll,
                            })
                            .collect(),
                    )
                } else {
                    None
                };
                Ok(ScoreResult {
                    sequence: q.name.clone(),
                    segments: details.n_segments,
                    frames: details.n_frames,
                    values: details.n_values,
                    log_likelihood: details.log_likelihood,
                    per_frame: details.per_frame(),
                    per_segment,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()
    })??;
    let bytes = match cfg.format {
        Format::Csv => scores_csv(&results),
        Format::Json => scores_json(&results),
    };
    cfg.output.write(&bytes)?;
    let total = ScoreTotal::of(&results);
    note(format!(
        "total log-likelihood {:.6} over {} sequence{} ({} segments, {} values; {:.6} per frame; \
         {} mode, the data's units)",
        total.log_likelihood,
        results.len(),
        if results.len() == 1 { "" } else { "s" },
        results.iter().map(|r| r.segments).sum::<usize>(),
        total.values,
        total.log_likelihood / total.frames as f64,
        model.emission().first_point()
    ));
    Ok(())
}
