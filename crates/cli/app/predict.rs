//! `hmmlfm predict model.json FILES… [--missing NAME,…]`: the predictive mean and standard
//! deviation of every frame and output.

use std::path::PathBuf;

use crate::error::CliError;
use crate::output::{Format, Output, PredictResult, predictions_csv, predictions_json};
use lfm_kernel::FirstPoint;
use lfm_kernel::io::ReadOptions;
use rayon::prelude::*;

use super::args::PredictArgs;
use super::common::{in_pool, inputs_for_model, load_inputs, load_model, note, read_options};

/// The validated configuration of `predict`.
pub struct Config {
    model: PathBuf,
    files: Vec<PathBuf>,
    missing: Vec<String>,
    read: ReadOptions,
    output: Output,
    format: Format,
    first_point: Option<FirstPoint>,
    threads: Option<usize>,
}

impl Config {
    /// Validates the flags.
    pub fn new(a: PredictArgs) -> Result<Self, CliError> {
        let output = Output::from_arg(a.output.as_deref());
        let missing: Vec<String> = a.missing.iter().map(|s| s.trim().to_string()).collect();
        if let Some(bad) = missing.iter().find(|s| s.is_empty()) {
            return Err(CliError::usage(format!(
                "--missing: empty name {bad:?} in the list"
            )));
        }
        Ok(Self {
            model: a.model,
            files: a.files,
            missing,
            read: read_options(a.input)?,
            format: Format::choose(a.format.map(Into::into), &output),
            output,
            first_point: a.first_point.map(Into::into),
            threads: a.threads,
        })
    }
}

/// Runs `predict`.
pub fn run(cfg: Config) -> Result<(), CliError> {
    // the names are checked against the model before any file is read
    cfg.output.check_destination([cfg.model.as_path()])?;
    let model = load_model(&cfg.model, cfg.first_point)?;
    let missing = missing_indices(&cfg.missing, model.outputs())?;
    let inputs = if missing.is_empty() {
        inputs_for_model(&model, &cfg.files, cfg.read.clone())?
    } else {
        // the unobserved outputs need not be in the files: read the observed ones (or, given
        // every output, ignore the missing ones' values)
        let d = model.outputs().len();
        let observed: Vec<usize> = (0..d).filter(|o| !missing.contains(o)).collect();
        let mut read = cfg.read.clone();
        if read.selection.is_none() {
            read.selection = Some(
                observed
                    .iter()
                    .map(|&o| model.outputs()[o].clone())
                    .collect(),
            );
        }
        let mut inputs = load_inputs(&cfg.files, &read, model.segment_lengths())?;
        let n = inputs.outputs.len();
        if n == observed.len() && n != d {
            for s in &mut inputs.sequences {
                let t = &s.trajectory;
                let mut wide = vec![0.0; t.n_frames() * d];
                for f in 0..t.n_frames() {
                    for (j, &o) in observed.iter().enumerate() {
                        wide[f * d + o] = t.frame(f)[j];
                    }
                }
                s.trajectory = lfm_kernel::Trajectory::new(d, wide)
                    .map_err(|e| CliError::from_lfm(&s.name, &e))?;
            }
        } else if n != d {
            return Err(CliError::usage(format!(
                "the inputs give {n} outputs ({}); expected the {} observed ones ({}) or all {d} \
                 of the model ({})",
                inputs.outputs.join(", "),
                observed.len(),
                observed
                    .iter()
                    .map(|&o| model.outputs()[o].as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                model.outputs().join(", ")
            )));
        }
        inputs
    };
    cfg.output
        .check_destination(inputs.files_read.iter().map(PathBuf::as_path))?;
    if !missing.is_empty() && !model.emission().has_start() {
        super::common::warn(
            "the model has no learned start (--start none, joint mode or an old file): a \
             missing output's first frame is taken as 0 with no uncertainty, so its level is \
             only right for data that starts at 0",
        );
    }
    let results = in_pool(cfg.threads, || {
        inputs
            .sequences
            .par_iter()
            .map(|q| {
                let p = model
                    .predict_outputs(&q.trajectory, &missing)
                    .map_err(|e| CliError::from_lfm(&q.name, &e))?;
                Ok(PredictResult {
                    sequence: q.name.clone(),
                    prediction: p,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()
    })??;
    let names: Vec<String> = missing
        .iter()
        .map(|&o| model.outputs()[o].clone())
        .collect();
    let bytes = match cfg.format {
        Format::Csv => predictions_csv(&results, model.outputs()),
        Format::Json => predictions_json(&results, model.outputs(), &names),
    };
    cfg.output.write(&bytes)?;
    note(format!(
        "predicted {} frame{} of {} sequence{} ({}; {} mode, the data's units)",
        results
            .iter()
            .map(|r| r.prediction.n_frames())
            .sum::<usize>(),
        if results
            .iter()
            .map(|r| r.prediction.n_frames())
            .sum::<usize>()
            == 1
        {
            ""
        } else {
            "s"
        },
        results.len(),
        if results.len() == 1 { "" } else { "s" },
        if names.is_empty() {
            "every output observed".to_string()
        } else {
            format!("unobserved: {}", names.join(", "))
        },
        model.emission().first_point()
    ));
    Ok(())
}

/// The model's indices of the `--missing` names.
pub fn missing_indices(names: &[String], outputs: &[String]) -> Result<Vec<usize>, CliError> {
    let mut idx = Vec::with_capacity(names.len());
    for name in names {
        let Some(o) = outputs.iter().position(|x| x == name) else {
            return Err(CliError::usage(format!(
                "--missing {name}: not an output of the model (its outputs: {})",
                outputs.join(", ")
            )));
        };
        if idx.contains(&o) {
            return Err(CliError::usage(format!("--missing {name}: named twice")));
        }
        idx.push(o);
    }
    if idx.len() == outputs.len() {
        return Err(CliError::usage(format!(
            "--missing: every output of the model ({}) is missing; at least one must be observed",
            outputs.join(", ")
        )));
    }
    Ok(idx)
}
