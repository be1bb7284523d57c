//! The whole cycle with this crate alone: read a CSV with the crate's reader, fit, segment,
//! predict one output from the others, save the model as JSON.
//! `cargo run --release -p hmmlfm-lfm-kernel --example cycle -- examples/synthetic.csv m.json`

#![allow(clippy::print_stdout)]

use lfm_kernel::io::{ReadOptions, read_inputs, save_model};
use lfm_kernel::{FitOptions, HmmLfm, LfmError, Trajectory};

fn main() -> Result<(), LfmError> {
    let mut args = std::env::args().skip(1);
    let data = args.next().unwrap_or("examples/synthetic.csv".into());
    let out = std::path::PathBuf::from(args.next().unwrap_or("model.json".into()));
    let inputs = read_inputs(&[data], &ReadOptions::default())?;
    let names = inputs.outputs.clone();
    let ys: Vec<Trajectory> = inputs.sequences.into_iter().map(|s| s.trajectory).collect();
    let options = FitOptions::new().seed(1).outputs(Some(names.clone()));
    let (model, report) = HmmLfm::fit(&ys, &options, |_| {})?;
    let (end, ll) = (report.termination, report.log_likelihood);
    println!(
        "fit: {end} after {} iterations, log-likelihood {ll:.2}",
        report.iterations
    );
    let path = model.segment(&ys[0])?;
    println!("sequence 0, Viterbi states: {:?}", path.states);
    // segment 2 of sequence 0 in its Viterbi state: output 0 predicted from the other outputs
    let (em, d) = (model.emission(), ys[0].n_outputs());
    let (s, chi) = (em.segment_len(), em.sample_locations());
    let frame = |i: usize| ys[0].frame(2 * (s - 1) + i);
    let mut seen = Vec::new();
    for (i, &t) in chi.iter().enumerate() {
        seen.extend((1..d).map(|o| (t, o, frame(i)[o])));
    }
    let (mean, var) = model.predict(path.states[2], frame(0), &seen, chi)?;
    for (i, t) in chi.iter().enumerate().step_by(6) {
        let (m, sd, y) = (mean[i * d], var[i * d].sqrt(), frame(i)[0]);
        println!("t = {t:.2}: {} = {m:.3} ± {sd:.3} (data {y:.3})", names[0]);
    }
    save_model(&model, &out)?;
    println!("model written to {}", out.display());
    Ok(())
}
