//! `hmmlfm classify --model NAME=MODEL.json … FILES…`: the model that explains each sequence
//! best, with the likelihoods and the posterior over the models.

use std::collections::HashMap;
use std::path::PathBuf;

use crate::error::CliError;
use crate::output::{ClassifyResult, Confusion, Format, Output, classes_csv, classes_json};
use lfm_kernel::HmmLfm;
use lfm_kernel::io::ReadOptions;
use rayon::prelude::*;

use super::args::ClassifyArgs;
use super::common::{in_pool, inputs_for_model, load_model, note, read_options};

/// The validated configuration of `classify`.
pub struct Config {
    names: Vec<String>,
    paths: Vec<PathBuf>,
    files: Vec<PathBuf>,
    class_prior: Option<Vec<f64>>,
    labels: Option<PathBuf>,
    read: ReadOptions,
    output: Output,
    format: Format,
    threads: Option<usize>,
}

impl Config {
    /// Validates the flags: model names once each, a class prior for every model or none.
    pub fn new(a: ClassifyArgs) -> Result<Self, CliError> {
        let output = Output::from_arg(a.output.as_deref());
        let (names, paths): (Vec<String>, Vec<PathBuf>) = a.models.into_iter().unzip();
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(CliError::usage(format!(
                    "--model {n}: the name is given twice; each class needs its own name"
                )));
            }
        }
        let class_prior = if a.class_prior.is_empty() {
            None
        } else {
            let mut p = vec![None; names.len()];
            for (name, v) in &a.class_prior {
                let Some(i) = names.iter().position(|n| n == name) else {
                    return Err(CliError::usage(format!(
                        "--class-prior {name}={v}: {name} is not a --model name ({})",
                        names.join(", ")
                    )));
                };
                if p[i].replace(*v).is_some() {
                    return Err(CliError::usage(format!(
                        "--class-prior {name}: given twice"
                    )));
                }
            }
            if let Some(i) = p.iter().position(Option::is_none) {
                return Err(CliError::usage(format!(
                    "--class-prior: no prior for {}; give one for every model or none",
                    names[i]
                )));
            }
            Some(p.into_iter().map(|v| v.expect("checked")).collect())
        };
        Ok(Self {
            names,
            paths,
            files: a.files,
            class_prior,
            labels: a.labels,
            read: read_options(a.input)?,
            format: Format::choose(a.format.map(Into::into), &output),
            output,
            threads: a.threads,
        })
    }
}

/// Runs `classify`.
pub fn run(cfg: Config) -> Result<(), CliError> {
    let mut own: Vec<&std::path::Path> = cfg.paths.iter().map(PathBuf::as_path).collect();
    if let Some(l) = &cfg.labels {
        own.push(l);
    }
    cfg.output.check_destination(own)?;
    let models: Vec<HmmLfm> = cfg
        .paths
        .iter()
        .map(|p| load_model(p, None))
        .collect::<Result<_, _>>()?;
    for i in 1..models.len() {
        if let Some(how) = lfm_kernel::classify::difference(&models[i], &models[0]) {
            return Err(CliError::usage(format!(
                "--model {}={}: its model cannot be compared with --model {}={}: it has {how}; \
                 fit the models with the same outputs and flags",
                cfg.names[i],
                cfg.paths[i].display(),
                cfg.names[0],
                cfg.paths[0].display()
            )));
        }
    }
    let inputs = inputs_for_model(&models[0], &cfg.files, cfg.read.clone())?;
    cfg.output
        .check_destination(inputs.files_read.iter().map(PathBuf::as_path))?;
    let labels = match &cfg.labels {
        Some(path) => Some(read_labels(
            path,
            &inputs
                .sequences
                .iter()
                .map(|s| s.name.clone())
                .collect::<Vec<_>>(),
            &cfg.names,
        )?),
        None => None,
    };
    let refs: Vec<&HmmLfm> = models.iter().collect();
    let prior = cfg.class_prior.as_deref();
    let results = in_pool(cfg.threads, || {
        inputs
            .sequences
            .par_iter()
            .map(|q| {
                let c = lfm_kernel::classify(&refs, &q.trajectory, prior)
                    .map_err(|e| CliError::from_lfm(&q.name, &e))?;
                Ok(ClassifyResult {
                    sequence: q.name.clone(),
                    true_label: labels.as_ref().and_then(|l| l.get(&q.name).copied()),
                    classification: c,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()
    })??;
    let confusion = labels
        .as_ref()
        .map(|_| Confusion::of(&results, cfg.names.len()));
    let bytes = match cfg.format {
        Format::Csv => classes_csv(&results, &cfg.names, labels.is_some()),
        Format::Json => classes_json(&results, &cfg.names, confusion.as_ref()),
    };
    cfg.output.write(&bytes)?;
    let mut counts = vec![0usize; cfg.names.len()];
    for r in &results {
        counts[r.classification.label] += 1;
    }
    note(format!(
        "classified {} sequence{}: {}",
        results.len(),
        if results.len() == 1 { "" } else { "s" },
        cfg.names
            .iter()
            .zip(&counts)
            .map(|(n, c)| format!("{n} {c}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    if let Some(c) = &confusion {
        let width = cfg.names.iter().map(String::len).max().unwrap_or(1).max(4);
        let line = |first: &str, cells: Vec<String>| {
            format!(
                "  {first:width$}  {}",
                cells
                    .iter()
                    .map(|v| format!("{v:>width$}"))
                    .collect::<Vec<_>>()
                    .join("  ")
            )
        };
        note("confusion matrix (rows: true label, columns: chosen):");
        note(line("", cfg.names.clone()));
        for (n, row) in cfg.names.iter().zip(&c.counts) {
            note(line(n, row.iter().map(usize::to_string).collect()));
        }
        note(format!(
            "accuracy {} of {} labelled sequences = {:.3}",
            c.right, c.total, c.accuracy
        ));
    }
    Ok(())
}

/// `--labels`: CSV `sequence,label`, every sequence one of `sequences` at most once and every
/// label one of `names`.
fn read_labels(
    path: &std::path::Path,
    sequences: &[String],
    names: &[String],
) -> Result<HashMap<String, usize>, CliError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::in_file(&shown, format!("cannot read the labels: {e}")))?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| CliError::in_file(&shown, format!("line 1: {e}")))?
        .clone();
    let col = |name: &str| {
        header.iter().position(|h| h == name).ok_or_else(|| {
            CliError::in_file(
                &shown,
                format!("line 1: no `{name}` column; expected the header sequence,label"),
            )
        })
    };
    let (cs, cl) = (col("sequence")?, col("label")?);
    let mut out = HashMap::new();
    for (i, rec) in reader.records().enumerate() {
        let rec = rec.map_err(|e| CliError::in_file(&shown, format!("line {}: {e}", i + 2)))?;
        let line = rec.position().map_or(i as u64 + 2, csv::Position::line);
        let (seq, label) = (rec.get(cs).unwrap_or(""), rec.get(cl).unwrap_or(""));
        if !sequences.iter().any(|s| s == seq) {
            return Err(CliError::in_file(
                &shown,
                format!(
                    "line {line}: sequence {seq:?} is not one of the inputs (they are named as \
                     given: {})",
                    sequences
                        .iter()
                        .take(3)
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", ")
                        + if sequences.len() > 3 { ", …" } else { "" }
                ),
            ));
        }
        let Some(k) = names.iter().position(|n| n == label) else {
            return Err(CliError::in_file(
                &shown,
                format!(
                    "line {line}: label {label:?} is not a --model name ({})",
                    names.join(", ")
                ),
            ));
        };
        if out.insert(seq.to_string(), k).is_some() {
            return Err(CliError::in_file(
                &shown,
                format!("line {line}: sequence {seq:?} is labelled twice"),
            ));
        }
    }
    Ok(out)
}
