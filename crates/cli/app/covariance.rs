//! `hmmlfm covariance model.json [--state K] [--conditional] [--correlation]`: each state's
//! covariance of one segment.

use crate::error::CliError;
use crate::output::{Format, Output, covariances_csv, covariances_json};

use super::args::CovarianceArgs;
use super::common::{load_model, note};

/// The covariance (or correlation) matrices of `state` or of every state, with their states.
///
/// # Errors
/// A state out of range (usage), a matrix that cannot be computed (naming `path`).
pub fn state_matrices(
    model: &lfm_kernel::HmmLfm,
    path: &std::path::Path,
    state: Option<usize>,
    conditional: bool,
    correlation: bool,
) -> Result<Vec<(usize, lfm_kernel::SegmentCovariance)>, CliError> {
    let k = model.n_states();
    let states: Vec<usize> = match state {
        Some(s) if s >= k => {
            return Err(CliError::usage(format!(
                "--state {s}: the model has {k} state{} (0 … {})",
                if k == 1 { "" } else { "s" },
                k - 1
            )));
        }
        Some(s) => vec![s],
        None => (0..k).collect(),
    };
    let name = path.display().to_string();
    let mut mats = Vec::with_capacity(states.len());
    for &s in &states {
        let c = model
            .segment_covariance(s, conditional)
            .map_err(|e| CliError::from_lfm(&name, &e))?;
        mats.push((s, if correlation { c.to_correlation() } else { c }));
    }
    Ok(mats)
}

/// Runs `covariance`.
pub fn run(a: CovarianceArgs) -> Result<(), CliError> {
    let output = Output::from_arg(a.output.as_deref());
    let format = Format::choose(a.format.map(Into::into), &output);
    output.check_destination([a.model.as_path()])?;
    let model = load_model(&a.model, None)?;
    let mats = state_matrices(&model, &a.model, a.state, a.conditional, a.correlation)?;
    let bytes = match format {
        Format::Csv => covariances_csv(&mats, model.outputs()),
        Format::Json => covariances_json(&mats, model.outputs(), a.conditional, a.correlation),
    };
    output.write(&bytes)?;
    let n = mats.first().map_or(0, |(_, c)| c.dim());
    note(format!(
        "{} {n} × {n} {} matri{} ({}; the data's {}units)",
        mats.len(),
        if a.correlation {
            "correlation"
        } else {
            "covariance"
        },
        if mats.len() == 1 { "x" } else { "ces" },
        if a.conditional {
            "after the first sample, given it"
        } else {
            "every sample"
        },
        if a.correlation { "" } else { "squared " }
    ));
    Ok(())
}
