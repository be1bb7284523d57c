//! The whole cycle with this crate alone: read `examples/synthetic.csv` with the crate's
//! reader, fit, segment, predict, save the model as JSON.
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example cycle -- examples/synthetic.csv model.json
//! ```

#![allow(clippy::print_stdout)]

use std::path::PathBuf;

use lfm_kernel::io::{ReadOptions, read_inputs, save_model};
use lfm_kernel::{FitOptions, HmmLfm, LfmError, Trajectory};

fn main() -> Result<(), LfmError> {
    let mut args = std::env::args().skip(1);
    let data = PathBuf::from(args.next().unwrap_or("examples/synthetic.csv".into()));
    let out = PathBuf::from(args.next().unwrap_or("model.json".into()));
    let inputs = read_inputs(&[data], &ReadOptions::default())?;
    let ys: Vec<Trajectory> = inputs
        .sequences
        .iter()
        .map(|s| s.trajectory.clone())
        .collect();
    let options = FitOptions::new()
        .seed(1)
        .outputs(Some(inputs.outputs.clone()));
    let (model, report) = HmmLfm::fit(&ys, &options, |_| {})?;
    println!(
        "fit: {} after {} iterations, log-likelihood {:.2}",
        report.termination, report.iterations, report.log_likelihood
    );
    let path = model.segment(&ys[0])?;
    println!("sequence 0, Viterbi states: {:?}", path.states);
    // predict segment 2 of sequence 0 from its first frame, in its Viterbi state
    let (s, d) = (model.emission().segment_len(), ys[0].n_outputs());
    let start = ys[0].frame(2 * (s - 1)).to_vec();
    let chi = model.emission().sample_locations().to_vec();
    let (mean, var) = model.predict(path.states[2], &start, &[], &chi)?;
    for (i, t) in chi.iter().enumerate().step_by(6) {
        let actual = ys[0].frame(2 * (s - 1) + i);
        println!(
            "t = {t:.2}: {} = {:.3} ± {:.3} (data {:.3})",
            inputs.outputs[0],
            mean[i * d],
            var[i * d].sqrt(),
            actual[0]
        );
    }
    save_model(&model, &out)?;
    println!("model written to {}", out.display());
    Ok(())
}
