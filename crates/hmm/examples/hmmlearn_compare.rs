//! Times forward–backward and Viterbi of a Gaussian HMM read from text files; used by
//! `benches/compare_hmmlearn.py` (which writes the files and runs hmmlearn on the same data).
//!
//! Usage: `hmmlearn_compare MODEL DATA REPEATS [PATH_OUT]`
//!
//! - `MODEL`: whitespace-separated numbers: `K D`, then `π` (K), `A` (K rows of K), the means
//!   (K rows of D), the covariances (K blocks of D rows of D).
//! - `DATA`: `T` rows of `D` numbers.
//! - `PATH_OUT`: if given, the Viterbi path is written there, one state per line.
//!
//! Prints `key value` lines: log-likelihoods and the median wall time (ms) of `REPEATS` runs of
//! each operation, each including the emission log-likelihoods. Thread count: set
//! `RAYON_NUM_THREADS` (only the emission evaluation runs in parallel for one sequence).
#![allow(clippy::print_stdout)]

use std::error::Error;
use std::hint::black_box;
use std::time::Instant;

use hmm::{GaussianEmission, Hmm, Pairwise, RowMatrix};

fn numbers(path: &str) -> Result<Vec<f64>, Box<dyn Error>> {
    let text = std::fs::read_to_string(path)?;
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|e| format!("{path}: {t:?}: {e}").into())
        })
        .collect()
}

fn median_ms(repeats: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        return Err("usage: hmmlearn_compare MODEL DATA REPEATS [PATH_OUT]".into());
    }
    let repeats: usize = args[3].parse()?;
    let m = numbers(&args[1])?;
    let (k, d) = (m[0] as usize, m[1] as usize);
    let mut it = m[2..].iter().copied();
    let mut take = |n: usize| -> Vec<f64> { it.by_ref().take(n).collect() };
    let pi = take(k);
    let a = RowMatrix::from_vec(k, k, take(k * k))?;
    let means = RowMatrix::from_vec(k, d, take(k * d))?;
    let covs: Vec<RowMatrix> = (0..k)
        .map(|_| RowMatrix::from_vec(d, d, take(d * d)))
        .collect::<Result<_, _>>()?;
    let model = Hmm::new(pi, a, GaussianEmission::new(&means, &covs)?)?;
    let flat = numbers(&args[2])?;
    let data: Vec<Vec<f64>> = flat.chunks_exact(d).map(<[f64]>::to_vec).collect();

    let ll = model.score(&data)?;
    let post = model.posteriors(&data, Pairwise::Summed)?;
    let vit = model.viterbi(&data)?;
    println!("threads {}", rayon::current_num_threads());
    println!("n_steps {}", data.len());
    println!("log_likelihood {ll:.17e}");
    println!("fb_log_likelihood {:.17e}", post.log_likelihood);
    println!("viterbi_log_probability {:.17e}", vit.log_probability);
    let emission_ms = median_ms(repeats, || {
        black_box(model.log_likelihoods(black_box(&data)).unwrap());
    });
    let score_ms = median_ms(repeats, || {
        black_box(model.score(black_box(&data)).unwrap());
    });
    let fb_ms = median_ms(repeats, || {
        black_box(model.posteriors(black_box(&data), Pairwise::None).unwrap());
    });
    let fb_xi_ms = median_ms(repeats, || {
        black_box(
            model
                .posteriors(black_box(&data), Pairwise::Summed)
                .unwrap(),
        );
    });
    let viterbi_ms = median_ms(repeats, || {
        black_box(model.viterbi(black_box(&data)).unwrap());
    });
    println!("emission_ms {emission_ms:.3}");
    println!("score_ms {score_ms:.3}");
    println!("fb_ms {fb_ms:.3}");
    println!("fb_xi_ms {fb_xi_ms:.3}");
    println!("viterbi_ms {viterbi_ms:.3}");
    if let Some(path) = args.get(4) {
        let text: String = vit.states.iter().map(|s| format!("{s}\n")).collect();
        std::fs::write(path, text)?;
    }
    Ok(())
}
