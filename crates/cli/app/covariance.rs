//! `hmmlfm covariance model.json [--state K] [--conditional] [--correlation]`: each state's
//! covariance of one segment.

use crate::error::CliError;
use crate::output::{Format, Output, covariances_csv, covariances_json};

use super::args::CovarianceArgs;
use super::common::{load_model, note};

/// Runs `covariance`.
pub fn run(a: CovarianceArgs) -> Result<(), CliError> {
    let output = Output::from_arg(a.output.as_deref());
    let format = Format::choose(a.format.map(Into::into), &output);
    output.check_destination([a.model.as_path()])?;
    let model = load_model(&a.model, None)?;
    let k = model.n_states();
    let states: Vec<usize> = match a.state {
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
    let name = a.model.display().to_string();
    let mut mats = Vec::with_capacity(states.len());
    for &s in &states {
        let c = model
            .segment_covariance(s, a.conditional)
            .map_err(|e| CliError::from_lfm(&name, &e))?;
        mats.push((s, if a.correlation { c.to_correlation() } else { c }));
    }
    let bytes = match format {
        Format::Csv => covariances_csv(&mats, model.outputs()),
        Format::Json => covariances_json(&mats, model.outputs(), a.conditional, a.correlation),
    };
    output.write(&bytes)?;
    let n = mats.first().map_or(0, |(_, c)| c.dim());
    note(format!(
        "{} {n} × {n} {} matri{} ({}; the data's {}units)",
        states.len(),
        if a.correlation {
            "correlation"
        } else {
            "covariance"
        },
        if states.len() == 1 { "x" } else { "ces" },
        if a.conditional {
            "after the first sample, given it"
        } else {
            "every sample"
        },
        if a.correlation { "" } else { "squared " }
    ));
    Ok(())
}
