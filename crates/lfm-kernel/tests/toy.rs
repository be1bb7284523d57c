//! The HMM-LFM model against the original code on the toy set (`shared/vectors/model/toy/`):
//! likelihoods, Viterbi paths, emission densities, posteriors and one E-step's update.

#![allow(clippy::print_stderr, clippy::needless_range_loop)]

use crate::common;

use common::*;
use hmm::{BaumWelchParams, Pairwise};
use lfm_kernel::{FirstPoint, HmmLfm, MStepOptions, Trajectory};

fn read_csv(path: &std::path::Path) -> Vec<Trajectory> {
    let text = std::fs::read_to_string(path).expect("read train.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(header[0], "sequence");
    let mut seqs: Vec<Vec<Vec<f64>>> = Vec::new();
    for line in lines {
        let cells: Vec<f64> = line
            .split(',')
            .map(|c| c.parse().expect("number"))
            .collect();
        let s = cells[0] as usize;
        if seqs.len() <= s {
            seqs.resize(s + 1, Vec::new());
        }
        seqs[s].push(cells[2..].to_vec());
    }
    seqs.iter()
        .map(|rows| Trajectory::from_rows(rows).expect("trajectory"))
        .collect()
}

fn load(shared: &std::path::Path) -> (HmmLfm, Vec<Trajectory>) {
    let dir = shared.join("vectors/model/toy");
    let json = std::fs::read_to_string(dir.join("model_pretrained.json")).expect("read model");
    let model = HmmLfm::from_json(&json).expect("pretrained model loads");
    (model, read_csv(&dir.join("train.csv")))
}

fn reference(shared: &std::path::Path, name: &str) -> serde_json::Value {
    let p = shared.join("vectors/model/toy").join(name);
    serde_json::from_str(&std::fs::read_to_string(p).expect("read reference")).expect("json")
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

#[test]
fn joint_mode_matches_the_original_code() {
    let Some(shared) = shared_dir() else { return };
    let (model, seqs) = load(&shared);
    assert_eq!(model.emission().first_point(), FirstPoint::Joint);
    let r = reference(&shared, "reference_train.json");
    let ll_ref = vec_f(&r["loglik_per_sequence"]);
    let mut worst: f64 = 0.0;
    for (i, t) in seqs.iter().enumerate() {
        let ll = model.score(t).expect("score");
        worst = worst.max(rel(ll, ll_ref[i]));
        assert!(
            rel(ll, ll_ref[i]) <= 1e-8,
            "sequence {i}: {ll} vs {}",
            ll_ref[i]
        );
        let path = model.segment(t).expect("viterbi");
        assert_eq!(
            path.states,
            vec_u(&r["viterbi"][i]),
            "Viterbi path of sequence {i}"
        );
    }
    eprintln!("joint: worst per-sequence log-likelihood relative error {worst:.2e}");

    // first sequence: emission log-densities, γ and per-step ξ
    let fs = &r["first_sequence"];
    let em = model.emission_log_densities(&seqs[0]).expect("emission");
    let em_ref = mat_f(&fs["emission_logpdf"]);
    let post = model
        .forward_backward(&seqs[0], Pairwise::PerStep)
        .expect("posteriors");
    let g_ref = mat_f(&fs["gamma"]);
    let xi = post.xi.expect("per-step xi");
    let xi_ref = fs["xi"].as_array().expect("xi");
    for n in 0..20 {
        for k in 0..3 {
            let (a, b) = (em.row(n)[k], em_ref[n][k]);
            assert!(rel(a, b) <= 1e-8, "emission [{n}][{k}]: {a} vs {b}");
            let (a, b) = (post.gamma.row(n)[k], g_ref[n][k]);
            assert!((a - b).abs() <= 1e-8, "gamma [{n}][{k}]: {a} vs {b}");
        }
    }
    for n in 0..19 {
        let m = mat_f(&xi_ref[n]);
        for j in 0..3 {
            for k in 0..3 {
                let (a, b) = (xi.row(n)[j * 3 + k], m[j][k]);
                assert!((a - b).abs() <= 1e-8, "xi [{n}][{j}][{k}]: {a} vs {b}");
            }
        }
    }
}

#[test]
fn one_e_step_update_of_pi_and_a_matches_the_original_code() {
    let Some(shared) = shared_dir() else { return };
    let (model, seqs) = load(&shared);
    let r = reference(&shared, "reference_train.json");
    let u = &r["one_estep_update_from_pretrained"];
    // One Baum–Welch iteration whose emission M-step may not move (0 L-BFGS iterations):
    // only π and A change.
    let (pi, a, em) = model.hmm().clone().into_parts();
    let hmm0 = hmm::Hmm::new(
        pi,
        a,
        em.with_m_step(MStepOptions {
            max_iter: 0,
            ..MStepOptions::default()
        }),
    )
    .expect("model");
    let bw = BaumWelchParams::new().max_iter(1).build().expect("params");
    let (fitted, report) = bw.fit(hmm0, &seqs, |_| {}).expect("fit");
    assert_eq!(report.iterations, 1);
    for (k, (&a, b)) in fitted
        .initial_probs()
        .iter()
        .zip(vec_f(&u["initial_probs"]))
        .enumerate()
    {
        assert!((a - b).abs() <= 1e-10, "pi[{k}]: {a} vs {b}");
    }
    let a_ref = mat_f(&u["transition_matrix"]);
    for j in 0..3 {
        for k in 0..3 {
            let (a, b) = (fitted.transition_matrix().row(j)[k], a_ref[j][k]);
            assert!((a - b).abs() <= 1e-10, "A[{j}][{k}]: {a} vs {b}");
        }
    }
}

#[test]
fn condition_mode_matches_the_numpy_reference() {
    let Some(shared) = shared_dir() else { return };
    let (model, seqs) = load(&shared);
    let model = model.with_first_point(FirstPoint::Condition);
    let r = reference(&shared, "reference_train_condition.json");
    let ll_ref = vec_f(&r["loglik_per_sequence"]);
    for (i, t) in seqs.iter().enumerate() {
        let ll = model.score(t).expect("score");
        assert!(
            rel(ll, ll_ref[i]) <= 1e-8,
            "sequence {i}: {ll} vs {}",
            ll_ref[i]
        );
        assert_eq!(
            model.segment(t).expect("viterbi").states,
            vec_u(&r["viterbi"][i]),
            "sequence {i}"
        );
    }
    let em = model.emission_log_densities(&seqs[0]).expect("emission");
    let em_ref = mat_f(&r["first_sequence_emission_logpdf"]);
    // A single segment's log-density can be near zero (here 28 for a density over 76
    // entries), where a relative error means little; its natural scale is the number of
    // entries it covers. The reference was computed from the original code's K (accurate to
    // ~1e-13 of max|K|), and state 0 (l = 180) is ill-conditioned, so agreement is measured as
    // |Δ| ≤ 1e-8 · max(|ref|, S·D).
    let scale_sd = 80.0;
    let mut worst: f64 = 0.0;
    for n in 0..20 {
        for k in 0..3 {
            let (a, b) = (em.row(n)[k], em_ref[n][k]);
            let e = (a - b).abs() / b.abs().max(scale_sd);
            worst = worst.max(e);
            assert!(e <= 1e-8, "emission [{n}][{k}]: {a} vs {b}");
        }
    }
    eprintln!("condition: worst emission error {worst:.2e} (relative to max(|ref|, S·D))");
}

#[test]
fn json_round_trip_is_exact() {
    let Some(shared) = shared_dir() else { return };
    let (model, seqs) = load(&shared);
    let again = HmmLfm::from_json(&model.to_json()).expect("round trip");
    assert_eq!(again.to_json(), model.to_json());
    assert_eq!(
        again.score(&seqs[1]).unwrap().to_bits(),
        model.score(&seqs[1]).unwrap().to_bits()
    );
}
