//! `hmmlfm segment model.json FILES…`: the Viterbi state of every segment, optionally with
//! the posterior state probabilities.

use std::path::PathBuf;

use crate::error::CliError;
use crate::output::{Format, Output, SegmentResult, segmentation_csv, segmentation_json};
use lfm_kernel::FirstPoint;
use lfm_kernel::io::ReadOptions;
use rayon::prelude::*;

use super::args::SegmentArgs;
use super::common::{in_pool, model_and_inputs, note, read_options};

/// The validated configuration of `segment`.
pub struct Config {
    model: PathBuf,
    files: Vec<PathBuf>,
    read: ReadOptions,
    output: Output,
    format: Format,
    posteriors: bool,
    first_point: Option<FirstPoint>,
    threads: Option<usize>,
}

impl Config {
    /// Validates the flags.
    pub fn new(a: SegmentArgs) -> Result<Self, CliError> {
        let output = Output::from_arg(a.output.as_deref());
        Ok(Self {
            model: a.model,
            files: a.files,
            read: read_options(a.input)?,
            format: Format::choose(a.format.map(Into::into), &output),
            output,
            posteriors: a.posteriors,
            first_point: a.first_point.map(Into::into),
            threads: a.threads,
        })
    }
}

/// Runs `segment`.
pub fn run(cfg: Config) -> Result<(), CliError> {
    let (model, inputs) = model_and_inputs(
        &cfg.output,
        &cfg.model,
        cfg.first_point,
        &cfg.files,
        cfg.read.clone(),
    )?;
    let posteriors = cfg.posteriors;
    let results = in_pool(cfg.threads, || {
        inputs
            .sequences
            .par_iter()
            .map(|s| {
                let seg = model
                    .segment(&s.trajectory)
                    .map_err(|e| CliError::from_lfm(&s.name, &e))?;
                let post = if posteriors {
                    let g = model
                        .posteriors(&s.trajectory)
                        .map_err(|e| CliError::from_lfm(&s.name, &e))?;
                    Some(g.to_rows())
                } else {
                    None
                };
                Ok(SegmentResult {
                    sequence: s.name.clone(),
                    states: seg.states,
                    log_probability: seg.log_probability,
                    start_frames: seg.start_frames,
                    end_frames: seg.end_frames,
                    posteriors: post,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()
    })??;
    let bytes = match cfg.format {
        Format::Csv => segmentation_csv(&results, model.n_states()),
        Format::Json => segmentation_json(&results),
    };
    cfg.output.write(&bytes)?;
    let mut counts = vec![0usize; model.n_states()];
    for z in results.iter().flat_map(|r| &r.states) {
        counts[*z] += 1;
    }
    note(format!(
        "segmented {} sequence{} ({} segments; per state: {}) in {} mode",
        results.len(),
        if results.len() == 1 { "" } else { "s" },
        counts.iter().sum::<usize>(),
        counts
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        model.emission().first_point()
    ));
    Ok(())
}
