//! Classification by model likelihoods (`lfm_kernel::classify`): the likelihoods are each
//! model's score, the posterior is Bayes' rule on them, and models that would score different
//! values are refused.

use crate::common;

use common::thesis::generating_model;
use lfm_kernel::{FirstPoint, HmmLfm, LfmError, classify};

/// The generating model with every spring multiplied by `factor`.
fn stiffer(factor: f64) -> HmmLfm {
    let mut json: serde_json::Value = serde_json::from_str(&generating_model().to_json()).unwrap();
    for st in json["states"].as_array_mut().unwrap() {
        for b in st["spring"].as_array_mut().unwrap() {
            *b = serde_json::json!(b.as_f64().unwrap() * factor);
        }
    }
    HmmLfm::from_json(&json.to_string()).unwrap()
}

#[test]
fn the_posterior_is_bayes_rule_on_the_scores_and_picks_the_generating_model() {
    let (a, b) = (generating_model(), stiffer(4.0));
    let models = [&a, &b];
    let mut right = 0;
    for (truth, m) in models.iter().enumerate() {
        for seed in 0..8 {
            let (y, _) = m.sample(6, 40 + seed).unwrap();
            let c = classify(&models, &y, None).unwrap();
            right += usize::from(c.label == truth);
            for (i, model) in models.iter().enumerate() {
                assert_eq!(c.log_likelihood[i], model.score(&y).unwrap());
                let d = model.score_details(&y).unwrap();
                assert_eq!(c.per_frame[i], d.per_frame());
                assert_eq!(c.n_frames, d.n_frames);
            }
            assert!((c.posterior.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }
    assert!(right >= 15, "{right} of 16 right");
    // against a nearly identical model the log-odds are finite: they are the log-likelihood
    // ratio, and a prior of 3 : 1 adds ln 3
    let close = stiffer(1.02);
    let pair = [&a, &close];
    let odds = |c: &lfm_kernel::Classification| (c.posterior[0] / c.posterior[1]).ln();
    let mut checked = 0;
    for seed in 0..8 {
        let (y, _) = a.sample(2, 70 + seed).unwrap();
        let c = classify(&pair, &y, None).unwrap();
        let lr = c.log_likelihood[0] - c.log_likelihood[1];
        if lr.abs() < 30.0 {
            checked += 1;
            assert!((odds(&c) - lr).abs() < 1e-9);
            let w = classify(&pair, &y, Some(&[3.0, 1.0])).unwrap();
            assert!((odds(&w) - lr - 3f64.ln()).abs() < 1e-9);
        }
    }
    assert!(checked >= 4, "only {checked} moderate ratios");
}

#[test]
fn models_that_score_different_values_are_refused() {
    let a = generating_model();
    let mut json: serde_json::Value = serde_json::from_str(&a.to_json()).unwrap();
    json["outputs"] = serde_json::json!(["a", "b", "c", "d"]);
    let renamed = HmmLfm::from_json(&json.to_string()).unwrap();
    let joint = generating_model().with_first_point(FirstPoint::Joint);
    let (y, _) = a.sample(3, 1).unwrap();
    for (other, expected) in [
        (&renamed, "outputs a, b, c, d"),
        (&joint, "first-point mode"),
    ] {
        let e = classify(&[&a, other], &y, None).unwrap_err();
        assert!(matches!(e, LfmError::InvalidOption(_)), "{e}");
        assert!(e.to_string().contains("models[1]"), "{e}");
        assert!(e.to_string().contains(expected), "{e}");
    }
    assert!(classify(&[], &y, None).is_err());
    for prior in [&[1.0][..], &[1.0, -1.0], &[1.0, f64::NAN]] {
        let e = classify(&[&a, &a], &y, Some(prior)).unwrap_err();
        assert!(e.to_string().contains("class_prior"), "{e}");
    }
}
