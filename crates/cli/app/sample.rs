//! `hmmlfm sample model.json --segments N`: draw trajectories and their states.

use std::path::PathBuf;

use crate::error::CliError;
use crate::output::{Output, samples_csv};

use super::args::SampleArgs;
use super::common::{load_model, note, plural};

/// The validated configuration of `sample`.
pub struct Config {
    model: PathBuf,
    segments: usize,
    sequences: usize,
    seed: u64,
    output: Output,
}

impl Config {
    /// Validates the flags.
    pub fn new(a: SampleArgs) -> Result<Self, CliError> {
        Ok(Self {
            model: a.model,
            segments: a.segments,
            sequences: a.sequences,
            seed: a.seed,
            output: Output::from_arg(a.output.as_deref()),
        })
    }
}

/// The seed of sequence `i`: `seed·1000003 + i` (wrapping).
pub fn sequence_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(i as u64)
}

/// Runs `sample`.
pub fn run(cfg: Config) -> Result<(), CliError> {
    cfg.output.check_destination([cfg.model.as_path()])?;
    let model = load_model(&cfg.model, None)?;
    let samples = (0..cfg.sequences)
        .map(|i| {
            model
                .sample_segments(cfg.segments, sequence_seed(cfg.seed, i))
                .map_err(|e| CliError::from_lfm(&format!("sequence {i}"), &e))
        })
        .collect::<Result<Vec<_>, _>>()?;
    cfg.output.write(&samples_csv(model.outputs(), &samples))?;
    let frames: Vec<usize> = samples.iter().map(|(t, _)| t.n_frames()).collect();
    let (lo, hi) = (
        frames.iter().copied().min().unwrap_or(0),
        frames.iter().copied().max().unwrap_or(0),
    );
    note(format!(
        "sampled {} of {} ({} frames each, outputs {})",
        plural(cfg.sequences, "sequence"),
        plural(cfg.segments, "segment"),
        if lo == hi {
            lo.to_string()
        } else {
            format!("{lo}-{hi}")
        },
        model.outputs().join(", ")
    ));
    Ok(())
}
